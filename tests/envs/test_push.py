"""Pushing: region rewards by colour, falling off the table, the pusher's kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from nerfrl.envs import make
from nerfrl.envs.push import REGION_X, TABLE_HALF

YELLOW, BLUE = 0.0, 1.0


def _env(colour: float, box=(0.0, 0.0), pusher=(0.0, 0.15)):
    env = make("push", res=16, views=1)
    env.reset(seed=0)
    env.build(np.array([0.05, 0.04, 0.05, colour]))
    env.set_config(np.array(box), 0.3, np.array(pusher))
    return env


@pytest.mark.parametrize(
    ("colour", "x", "success"),
    [
        (YELLOW, -0.2, True),
        (YELLOW, 0.2, False),
        (BLUE, 0.2, True),
        (BLUE, -0.2, False),
        (YELLOW, -REGION_X + 0.01, False),
        (BLUE, 0.0, False),
    ],
)
def test_region_reward(colour: float, x: float, success: bool) -> None:
    env = _env(colour, box=(x, 0.0))
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert reward == float(success) and info["success"] is success
    assert terminated is success and not truncated


def test_box_pushed_off_table_terminates_without_reward() -> None:
    env = _env(YELLOW, box=(0.0, TABLE_HALF[1] - 0.03), pusher=(0.0, TABLE_HALF[1] - 0.09))
    for _ in range(10):
        _, reward, terminated, _, _ = env.step(np.array([0.0, 1.0], np.float32))
        if terminated:
            break
    assert terminated and reward == 0.0
    assert env.box_pos[1] > TABLE_HALF[1]


def test_pusher_moves_one_step_and_pushes_the_box() -> None:
    env = _env(BLUE, box=(0.0, 0.0), pusher=(-0.15, 0.0))
    obs, *_ = env.step(np.array([1.0, -0.5], np.float32))
    np.testing.assert_allclose(obs["state"][:2], [-0.13, -0.01], atol=1e-6)
    for _ in range(8):
        obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    assert obs["state"][2] > 0.02  # box centre x moved right
    np.testing.assert_allclose(env.data.mocap_pos[0, 2], env.pusher_lo[2])  # stays in plane


def test_keypoints_are_box_corners_and_pusher() -> None:
    env = _env(YELLOW, box=(0.05, -0.02))
    kp = env._keypoints()
    np.testing.assert_allclose(kp[:8].mean(0), env.box_pos, atol=1e-6)
    edges = np.linalg.norm(kp[0] - kp[1:8], axis=1)
    assert np.isclose(edges.min(), 0.04, atol=1e-6)  # the shortest box side
    np.testing.assert_allclose(kp[8], env.data.mocap_pos[0])
    state = env._state()
    np.testing.assert_allclose(state[2:4], [0.05, -0.02], atol=1e-6)
    np.testing.assert_allclose(np.abs(state[4:]), [np.cos(0.15), 0, 0, np.sin(0.15)], atol=1e-6)
