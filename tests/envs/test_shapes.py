"""Shape splits: `train` never draws a shape of the env's held-out region, `test` draws only
those, both are `all`'s draws restricted to their side, and `all` draws what it always did."""

from __future__ import annotations

import numpy as np
import pytest

from nerfrl.envs import ENVS, make

NAMES = sorted(ENVS)
DRAWS = 300

# reset(seed=123)'s shape with shapes="all", printed by the code before the split existed
BEFORE_SPLIT = {
    "door": [
        -0.0441666982184791,
        0.10015745554058995,
        0.032058796581203586,
        0.03376747131615559,
        0.033518118021700606,
    ],
    "mug": [
        0.09729407452992574,
        0.03080731528203334,
        0.029407197455452228,
        0.039609295267466746,
        -0.01480616736919594,
        0.09248378026623094,
        0.1954006998816234,
        0.004829723193391319,
    ],
    "push": [0.05729407452992574, 0.03215284075208891, 0.03881439491090446, 0.0],
}
BEFORE_SPLIT["door-parts"] = BEFORE_SPLIT["door"]

# (a shape in the held-out region, one just outside it)
REGION_EDGES = {
    "door": ([0.04, 0.16, 0.02, 0.05, 0.04], [0.02, 0.16, 0.02, 0.05, 0.04]),
    "mug": (
        [0.09, 0.0375, 0.04, 0.045, 0.0, 0.08, 0.17, 0.006],
        [0.09, 0.0375, 0.04, 0.045, 0.0, 0.08, 0.17, 0.0055],
    ),
    "push": ([0.06, 0.06, 0.03, 1.0], [0.06, 0.05, 0.07, 1.0]),
}
REGION_EDGES["door-parts"] = REGION_EDGES["door"]


def _draws(name: str, shapes: str, seed: int = 0) -> np.ndarray:
    env = make(name, res=16, views=1, shapes=shapes)
    env.np_random = np.random.default_rng(seed)  # every split from the same generator state
    out = np.stack([env.sample_shape() for _ in range(DRAWS)])
    env.close()
    return out


@pytest.mark.parametrize("name", NAMES)
def test_splits_are_all_restricted_to_either_side_of_the_region(name: str) -> None:
    inside = ENVS[name].in_test_region
    every = _draws(name, "all")
    held = np.array([inside(s) for s in every])
    assert 0.05 < held.mean() < 0.3  # a region of its own, most shapes left to train on
    train, test = _draws(name, "train"), _draws(name, "test")
    assert not any(inside(s) for s in train)
    assert all(inside(s) for s in test)
    # rejection on the same generator: each split's draws are all's, the other side's skipped
    np.testing.assert_array_equal(train[: (~held).sum()], every[~held])
    np.testing.assert_array_equal(test[: held.sum()], every[held])
    assert len(np.unique(test, axis=0)) == DRAWS


@pytest.mark.parametrize("name", NAMES)
def test_region_edges(name: str) -> None:
    held, kept = REGION_EDGES[name]
    assert ENVS[name].in_test_region(np.array(held))
    assert not ENVS[name].in_test_region(np.array(kept))


@pytest.mark.parametrize("name", NAMES)
def test_all_draws_the_shapes_of_before_the_split(name: str) -> None:
    for kwargs in ({}, {"shapes": "all"}):
        env = make(name, res=16, views=1, **kwargs)
        _, info = env.reset(seed=123)
        assert env.shapes == "all"
        assert env.shape_params.tolist() == BEFORE_SPLIT[name]
        np.testing.assert_array_equal(info["shape_params"], np.float32(BEFORE_SPLIT[name]))
        env.close()


@pytest.mark.parametrize("name", NAMES)
def test_reset_and_oracle_on_test_shapes(name: str) -> None:
    """Episodes start from a test shape, and the held-out region is a task the oracle solves."""
    env, again = make(name, res=16, views=1, shapes="test"), make(name, res=16, shapes="test")
    wins = []
    for ep in range(4):
        _, info = env.reset(seed=2000 + ep)
        assert env.in_test_region(env.shape_params)
        np.testing.assert_array_equal(
            again.reset(seed=2000 + ep)[1]["shape_params"], info["shape_params"]
        )
        for _ in range(env.max_steps):
            _, reward, terminated, truncated, _ = env.step(env.oracle_action())
            if terminated or truncated:
                break
        wins.append(reward)
    assert np.mean(wins) >= 0.75
    env.close()
    again.close()


def test_invalid_splits() -> None:
    with pytest.raises(ValueError, match="shapes must be one of train, test, all, got 'val'"):
        make("door", res=16, shapes="val")
    with pytest.raises(ValueError, match="needs the multi-shape env"):
        make("mug", res=16, single_shape=True, shapes="test")
    env = make("push", res=16, single_shape=True, shapes="all")
    assert env.sample_shape().tolist() == list(env.default_shape)
    env.close()
