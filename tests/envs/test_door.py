"""Door: the opening threshold, a pusher that cannot go through the door, pushing the handle."""

from __future__ import annotations

import numpy as np

from nerfrl.envs import make
from nerfrl.envs.door import FACE_Y, OPEN_THRESHOLD, PUSHER_R


def _env(opening: float, pusher) -> object:
    env = make("door", res=16, views=1)
    env.reset(seed=0)
    env.build(np.array([0.0, 0.13, 0.03, 0.06, 0.04]))
    env.set_config(opening, np.array(pusher, float))
    return env


def test_opening_threshold() -> None:
    env = _env(OPEN_THRESHOLD + 0.005, [0.0, -0.2, 0.1])
    _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
    assert reward == 1.0 and terminated and info["success"]
    env = _env(OPEN_THRESHOLD - 0.01, [0.0, -0.2, 0.1])
    _, reward, terminated, _, _ = env.step(np.zeros(3, np.float32))
    assert reward == 0.0 and not terminated
    np.testing.assert_allclose(env._state(), [0.0, -0.2, 0.1, OPEN_THRESHOLD - 0.01], atol=1e-3)


def test_pusher_cannot_pass_through_the_door() -> None:
    env = _env(0.0, [0.05, -0.05, 0.2])  # in front of the panel, above the handle
    for _ in range(5):
        env.step(np.array([0.0, 1.0, 0.0], np.float32))
    # stopped at the face (radius 0.015, at most 8 mm overlap) and reports it
    assert FACE_Y - PUSHER_R < env.data.mocap_pos[0, 1] < FACE_Y - PUSHER_R + 0.0081
    assert env.blocked and env.opening < 0.005


def test_pushing_the_handle_opens_the_door() -> None:
    # handle's left face at x = -0.015; pusher level with the handle, left of it
    env = _env(0.0, [-0.06, FACE_Y - 0.02, 0.13])
    for _ in range(4):
        env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert env.opening > 0.02
    kp = env._keypoints()
    np.testing.assert_allclose(kp[0], [env.opening, FACE_Y - 0.04, 0.13], atol=1e-6)
    np.testing.assert_allclose(kp[4], env.data.mocap_pos[0])


def test_door_parts_splits_the_door_mask_into_panel_and_handle() -> None:
    """door-parts is door with the handle an object of its own: the same episode gives the same
    images, state and keypoints, and its panel and handle masks are a partition of door's door
    mask, through a push that moves the handle with the door."""
    door, parts = make("door", res=32, views=2), make("door-parts", res=32, views=2)
    for env in (door, parts):  # the end-effector left of the handle, level with it
        env.reset(seed=3)
        env.build(np.array([0.0, 0.13, 0.03, 0.06, 0.04]))
        env.set_config(0.0, np.array([-0.06, FACE_Y - 0.02, 0.13]))
    a, b = door._obs(), parts._obs()
    action = np.array([1.0, 0.0, 0.0], np.float32)
    for _ in range(6):
        for key in ("images", "state", "keypoints"):
            np.testing.assert_array_equal(a[key], b[key])
        panel, handle = b["masks"][:, 0], b["masks"][:, 1]
        assert handle.any() and not (panel & handle).any()
        np.testing.assert_array_equal(panel | handle, a["masks"][:, 0])
        np.testing.assert_array_equal(b["masks"][:, 2], a["masks"][:, 1])
        a, *_ = door.step(action)
        b, *_ = parts.step(action)
    assert parts.opening > 0.02  # the push moved the door, and the handle with it
    targets = parts.probe_targets(b["state"][None], b["keypoints"][None])
    assert {k: sorted(v) for k, v in targets.items()} == {
        "door": ["opening"],
        "handle": ["x", "y", "z"],
        "pusher": ["x", "y", "z"],
    }


def test_the_box_holds_every_object_and_ends_just_behind_the_panel() -> None:
    """The cameras see the door from the front only: the box must contain every object and end a
    few millimetres behind the panel, where nothing can be seen."""
    from nerfrl.envs.geometry import object_geometry

    for name in ("door", "door-parts"):
        env = make(name, res=32)
        lo, hi = (np.array(w) for w in env.workspace)
        rng = np.random.default_rng(0)
        for seed in range(3):
            env.reset(seed=seed)
            for _ in range(20):
                env.step(rng.uniform(-1, 1, env.action_dim))
                for obj, geo in object_geometry(env).items():
                    v = np.concatenate([p.mesh.vertices for p in geo.parts])
                    assert (v >= lo - 1e-6).all() and (v <= hi + 1e-6).all(), (name, obj)
        door = np.concatenate([p.mesh.vertices for p in object_geometry(env)["door"].parts])
        assert 0 < hi[1] - door[:, 1].max() <= 0.005 + 1e-9  # the panel's back face
        env.close()
