"""Mug on hook: the virtual drop decides the reward; moves into collision are not executed."""

from __future__ import annotations

import numpy as np

from nerfrl.envs import make
from nerfrl.envs.mug import HOOK_XY, POST_R


def _env():
    env = make("mug", res=16, views=1, single_shape=True)
    env.reset(seed=0)
    return env


def test_hanging_mug_is_rewarded() -> None:
    env = _env()
    assert env.place(env.hang_target())
    _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
    assert reward == 1.0 and terminated and info["success"]
    np.testing.assert_allclose(env._state(), env.hang_target(), atol=1e-9)  # mug is kinematic


def test_mug_below_the_hook_or_on_the_floor_is_not() -> None:
    env = _env()
    below = env.hang_target() - [0.0, 0.0, 0.05]
    assert env.place(below)
    assert not env.hangs()
    h = env.shape_params[0]
    assert env.place(np.array([-0.12, -0.1, h / 2 + 0.001]))  # standing on the floor
    assert not env.hangs()
    assert env.place(np.array([-0.12, -0.1, 0.2]))  # in free air
    _, reward, terminated, _, _ = env.step(np.zeros(3, np.float32))
    assert reward == 0.0 and not terminated


def test_moves_into_the_hook_are_reverted() -> None:
    env = _env()
    r = env.shape_params[1]
    start = np.array([HOOK_XY[0] + r + POST_R + 0.004, HOOK_XY[1], 0.1])  # right of the post
    assert env.place(start)
    env.step(np.array([-1.0, 0.0, 0.0], np.float32))  # 1 cm to the left: into the post
    np.testing.assert_allclose(env._state(), start)
    env.step(np.array([-0.3, 0.0, 0.0], np.float32))  # 3 mm: still free
    np.testing.assert_allclose(env._state(), start - [0.003, 0.0, 0.0], atol=1e-9)
    env.step(np.array([1.0, 0.0, 0.0], np.float32))  # away from it
    np.testing.assert_allclose(env._state(), start + [0.007, 0.0, 0.0], atol=1e-9)


def test_keypoints() -> None:
    env = _env()
    kp = env._keypoints()
    r, reach = env.shape_params[1:3]
    np.testing.assert_allclose(kp[0], env._state())
    # the opening's centre lies between the wall (x = r) and the handle's outer bar
    assert r < kp[1, 0] - kp[0, 0] < r + reach
    np.testing.assert_allclose(kp[1], env.mug_pos + env.opening_offset())
    assert np.isclose(kp[2, 0] - kp[0, 0], r + reach)
    np.testing.assert_allclose(kp[3], env.pole()[1])
