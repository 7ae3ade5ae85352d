"""Invariants every nerfrl environment must keep (parametrised over ENVS)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from nerfrl.envs import ENVS, GYM_IDS, make

NAMES = sorted(ENVS)


def _project(cameras: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(col,row) [V,N,2] and depth [V,N] of world points [N,3] under cameras [V,3,4]."""
    u = np.einsum(
        "vij,nj->vni", cameras.astype(np.float64), np.concatenate([pts, np.ones((len(pts), 1))], 1)
    )
    return u[..., :2] / u[..., 2:], u[..., 2]


def test_registry_matches_contract() -> None:
    from nerfrl.stages.collect import ENV_NAMES

    assert sorted(ENV_NAMES) == NAMES == ["door", "door-parts", "mug", "push"]
    assert {n: ENVS[n].objects for n in NAMES} == {
        "door": ("door", "pusher"),
        "door-parts": ("door", "handle", "pusher"),
        "mug": ("mug", "hook"),
        "push": ("box", "pusher"),
    }
    for name, gid in GYM_IDS.items():
        env = gym.make(gid, res=16)
        assert isinstance(env.unwrapped, ENVS[name])
        env.close()
    with pytest.raises(ValueError, match="door"):
        make("cartpole")


@pytest.mark.parametrize("name", NAMES)
def test_check_env(name: str) -> None:
    env = make(name, res=16, views=2)
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_observation_layout(name: str) -> None:
    cls = ENVS[name]
    env = make(name, views=3, res=(24, 40), perturbed_views=True)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["images"].shape == (6, 24, 40, 3) and obs["images"].dtype == np.uint8
    assert obs["masks"].shape == (6, len(cls.objects), 24, 40) and obs["masks"].dtype == bool
    assert obs["cameras"].shape == (6, 3, 4) and obs["cameras"].dtype == np.float32
    assert obs["keypoints"].shape == (cls.n_keypoints, 3)
    assert obs["state"].shape == (cls.state_dim,)
    assert info["shape_params"].shape == (cls.shape_dim,)
    # every object is seen in some view; the first views are the standard placement
    assert obs["masks"].any(axis=(0, 2, 3)).all()
    std = make(name, views=3, res=(24, 40))
    std_obs, _ = std.reset(seed=1)
    np.testing.assert_array_equal(std_obs["cameras"], obs["cameras"][:3])
    assert not np.allclose(obs["cameras"][:3], obs["cameras"][3:])
    lo, hi = np.array(cls.workspace)
    assert np.all(obs["keypoints"] >= lo - 1e-6) and np.all(obs["keypoints"] <= hi + 1e-6)
    env.close()
    std.close()


@pytest.mark.parametrize("name", NAMES)
def test_geoms_project_into_their_masks(name: str) -> None:
    """Points inside an object's convex pieces land in its mask unless another object hides
    them: checks camera matrices, the image row flip and the segmentation together."""
    env = make(name, res=64)
    hits = total = 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        u, depth = _project(obs["cameras"], env.data.geom_xpos)
        assert np.all(depth > 0)
        for g in np.flatnonzero(env.geom_obj >= 0):
            j = env.geom_obj[g]
            for v in range(len(u)):
                c, r = np.floor(u[v, g]).astype(int)
                if not (0 <= r < 64 and 0 <= c < 64):
                    continue
                if obs["masks"][v, :, r, c].any() and not obs["masks"][v, j, r, c]:
                    continue  # occluded by the other object
                total += 1
                hits += bool(obs["masks"][v, j, r, c])
    assert total > 20 and hits / total > 0.9


@pytest.mark.parametrize("name", NAMES)
def test_seeded_and_picklable(name: str) -> None:
    env = make(name, res=16)
    a, _ = env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    b, _ = make(name, res=16).reset(seed=3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    action = np.full(env.action_space.shape, 0.5, np.float32)
    x = env.step(action)[0]
    y = clone.step(action)[0]
    for k in x:
        np.testing.assert_array_equal(x[k], y[k])
    env.close()
    clone.close()


@pytest.mark.parametrize("name", NAMES)
def test_snapshot_resumes_bit_for_bit_in_another_env(name: str) -> None:
    """A killed PPO run resumes from env snapshots: a fresh env that resumes one must go on
    exactly as the original does, through the episode's end and the next reset."""
    env, other = make(name, res=16, views=2), make(name, res=16, views=2)
    env.reset(seed=3)
    other.reset(seed=99)  # a different episode, overwritten whole
    rng = np.random.default_rng(0)
    for a in rng.uniform(-1, 1, (4, *env.action_space.shape)):
        env.step(a)
    other.resume(env.snapshot())
    for k, a in enumerate(rng.uniform(-1, 1, (env.max_steps + 3, *env.action_space.shape))):
        x, y = env.step(a), other.step(a)
        for key in x[0]:
            np.testing.assert_array_equal(x[0][key], y[0][key], err_msg=f"{key} at step {k}")
        assert x[1:4] == y[1:4]
        if x[2] or x[3]:
            break
    assert x[2] or x[3]
    a, b = env.reset()[0], other.reset()[0]  # the generator went on from the same state
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    env.close()
    other.close()


@pytest.mark.parametrize("name", NAMES)
def test_state_only_observation_skips_rendering(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    full = make(name, res=16)
    lean = make(name, res=16, observe=("keypoints", "state"))
    assert list(lean.observation_space.spaces) == ["keypoints", "state"]

    def no_render(*_: object) -> None:
        raise AssertionError("a state-only env rendered")

    monkeypatch.setattr(lean.renderer, "render", no_render)
    a, b = full.reset(seed=5)[0], lean.reset(seed=5)[0]
    action = np.full(full.action_space.shape, 0.3, np.float32)
    for _ in range(3):  # same physics with and without rendering
        assert lean.observation_space.contains(b)
        for k in b:
            np.testing.assert_array_equal(a[k], b[k])
        a, b = full.step(action)[0], lean.step(action)[0]
    with pytest.raises(ValueError, match="unknown observation keys.*depth"):
        make(name, res=16, observe=("depth",))
    full.close()
    lean.close()


@pytest.mark.parametrize("name", NAMES)
def test_oracle_solves_random_does_not(name: str) -> None:
    env = make(name, res=16, views=1)
    results = {}
    for policy in ("oracle", "random"):
        env.action_space.seed(0)
        wins = []
        for ep in range(5):
            env.reset(seed=1000 + ep)
            steps, term, trunc = 0, False, False
            while not (term or trunc or steps > env.max_steps):
                act = env.oracle_action() if policy == "oracle" else env.action_space.sample()
                _, reward, term, trunc, info = env.step(act)
                steps += 1
                assert reward == float(info["success"]) and reward <= float(term)
            assert term or (trunc and steps == env.max_steps)
            wins.append(reward)
        results[policy] = np.mean(wins)
    assert results["oracle"] >= 0.6 and results["random"] <= 0.2
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_single_shape_keeps_shape(name: str) -> None:
    env = make(name, res=16, single_shape=True)
    shapes = [env.reset(seed=s)[1]["shape_params"] for s in range(3)]
    states = [env.reset(seed=s)[0]["state"] for s in range(3)]
    assert all(np.array_equal(shapes[0], s) for s in shapes)
    assert not np.allclose(states[0], states[1])
    multi = make(name, res=16)
    assert not np.allclose(
        multi.reset(seed=0)[1]["shape_params"], multi.reset(seed=1)[1]["shape_params"]
    )
    env.close()
    multi.close()
