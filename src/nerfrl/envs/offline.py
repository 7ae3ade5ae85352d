"""The paper's offline data-collection policies (no trained policy needed, App. D), one per env.

Each sampler drives an environment and yields (episode, step) once per sample, leaving the
environment in the configuration to record.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

MAX_EPISODE = 200  # offline trajectories are cut after this many steps
PUSH_EPISODE = 25  # push restarts with a new box this often: ~40 box configurations per 1000
Sampler = Iterator[tuple[int, int]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def mug_samples(env, rng: np.random.Generator, count: int) -> Sampler:
    """Independent configurations: new shapes, mug uniformly in its box, no mug-hook contact."""
    for i in range(count):
        env.build(env.sample_shape())
        lo, hi = env.bounds()
        while not env.place(rng.uniform(lo, hi)):
            pass
        env._hangs = env.hangs()
        yield i, 0


def push_samples(env, rng: np.random.Generator, count: int) -> Sampler:
    """Pusher moves in random directions biased towards the box; a new box (shape, colour, pose)
    once it falls off or after PUSH_EPISODE steps, so a dataset covers many box configurations
    rather than long pushes of a few."""
    done, episode = 0, -1
    while done < count:
        env.reset(seed=int(rng.integers(2**31)))
        episode += 1
        direction = None
        for step in range(PUSH_EPISODE):
            if done == count:
                return
            yield episode, step
            done += 1
            pusher = env.data.mocap_pos[0, :2].copy()
            towards = _unit(env.box_pos[:2] - pusher)
            if direction is None:
                direction = _unit(towards + rng.normal(size=2))
            nxt = pusher + direction * env.step_size
            if np.any(nxt < env.pusher_lo[:2]) or np.any(nxt > env.pusher_hi[:2]):
                direction = _unit(towards + rng.normal(size=2))
            env._apply_action(direction * env.step_size)
            if env._failed():
                break


def door_samples(env, rng: np.random.Generator, count: int) -> Sampler:
    """Random handle, opening and end-effector height; the end-effector moves in a random
    horizontal direction until it is stuck or leaves its box, then a new configuration."""
    from nerfrl.envs.door import MAX_OPENING

    done, episode = 0, -1
    while done < count:
        env.build(env.sample_shape())
        env.set_config(rng.uniform(0.0, 0.8 * MAX_OPENING), env.free_pusher_position(rng))
        episode += 1
        angle = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        for step in range(MAX_EPISODE):
            if done == count:
                return
            yield episode, step
            done += 1
            nxt = env.data.mocap_pos[0] + direction * env.step_size
            if np.any(nxt < env.pusher_lo) or np.any(nxt > env.pusher_hi):
                break
            env._apply_action(direction * env.step_size)
            if env.blocked:
                break


SAMPLERS = {
    "mug": mug_samples,
    "push": push_samples,
    "door": door_samples,
    "door-parts": door_samples,
}
