"""Test doubles for the RL tests: a tiny dict-observation env following the contract's observation
dict, and an encoder with the FrozenEncoder interface computed from the pixels by a fixed random
projection. Both are test-only; the real envs and encoders live in nerfrl.envs / nerfrl.models."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

V, RES, OBJECTS = 2, 16, ("agent", "goal")
TINY_PPO: dict[str, int] = dict(
    steps=128, eval_every=64, eval_episodes=2, checkpoint_every=64, n_steps=32, batch_size=32
)
"""PPO settings of a test-size run (a few seconds): ppo Config fields."""


def _blob(pos: np.ndarray, res: int) -> np.ndarray:
    """bool [res,res]: a 3x3 square at pos in [-1,1]^2."""
    m = np.zeros((res, res), dtype=bool)
    r, c = ((pos + 1.0) / 2.0 * (res - 3)).astype(int)
    m[r : r + 3, c : c + 3] = True
    return m


class TinyEnv(gym.Env):
    """A point agent moves towards a goal in [-1,1]^2; success within 0.3, 16 steps at most."""

    objects = OBJECTS

    def __init__(self, *, views: int = V, res: int = RES, max_steps: int = 16) -> None:
        self.views, self.res, self.max_steps = views, res, max_steps
        m = len(self.objects)
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Box(0, 255, (views, res, res, 3), np.uint8),
                "masks": gym.spaces.MultiBinary((views, m, res, res)),
                "cameras": gym.spaces.Box(-np.inf, np.inf, (views, 3, 4), np.float32),
                "keypoints": gym.spaces.Box(-np.inf, np.inf, (2, 3), np.float32),
                "state": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        masks = np.zeros((self.views, 2, self.res, self.res), dtype=bool)
        images = np.zeros((self.views, self.res, self.res, 3), dtype=np.uint8)
        for v in range(self.views):
            a = _blob(self.agent if v == 0 else self.agent[::-1], self.res)
            g = _blob(self.goal if v == 0 else self.goal[::-1], self.res)
            masks[v, 0], masks[v, 1] = a, g & ~a
            images[v][masks[v, 0]] = (255, 40, 10)
            images[v][masks[v, 1]] = (20, 160, 80)
        cameras = np.tile(np.eye(3, 4, dtype=np.float32), (self.views, 1, 1))
        kp = np.zeros((2, 3), np.float32)
        kp[0, :2], kp[1, :2] = self.agent, self.goal
        state = np.concatenate([self.agent, self.goal]).astype(np.float32)
        return {
            "images": images,
            "masks": masks,
            "cameras": cameras,
            "keypoints": kp,
            "state": state,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.agent = self.np_random.uniform(-1, 1, 2)
        self.goal = self.np_random.uniform(-1, 1, 2)
        self.t = 0
        return self._obs(), {"is_success": False}

    def snapshot(self) -> dict[str, Any]:
        """What a PPO resume point keeps of an episode (NerfrlEnv.snapshot's contract)."""
        return {
            "agent": self.agent.copy(),
            "goal": self.goal.copy(),
            "t": self.t,
            "rng": self.np_random.bit_generator.state,
        }

    def resume(self, snapshot: dict[str, Any]) -> None:
        self.agent, self.goal = snapshot["agent"].copy(), snapshot["goal"].copy()
        self.t = snapshot["t"]
        self.np_random.bit_generator.state = snapshot["rng"]

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        self.agent = np.clip(self.agent + 0.25 * np.clip(action, -1, 1), -1, 1)
        self.t += 1
        success = bool(np.linalg.norm(self.agent - self.goal) < 0.3)
        return (
            self._obs(),
            float(success),
            success,
            self.t >= self.max_steps,
            {"is_success": success},
        )


class ProjectionEncoder:
    """FrozenEncoder double: 4x4-pooled masked views projected by a fixed random matrix.

    encode: uint8 [N,V,H,W,3], bool [N,V,m,H,W], float32 [N,V,3,4] -> float32 [N, m*4].
    """

    def __init__(self, views: int = V, res: int = RES, m: int = 2, k: int = 4) -> None:
        self.m, self.k = m, k
        self.dim = m * k
        self.spec = {"env": "tiny", "objects": list(OBJECTS), "views": views, "res": [res, res]}
        f = views * 3 * (res // 4) ** 2
        self.proj = np.random.default_rng(0).normal(size=(f, k)).astype(np.float32) / np.sqrt(f)
        self.calls: list[dict[str, np.ndarray]] = []
        self.device, self.threads = "cpu", None

    def encode(self, images: np.ndarray, masks: np.ndarray, cameras: np.ndarray) -> np.ndarray:
        self.calls.append({"images": images.copy(), "masks": masks.copy()})
        n, v, h, w, _ = images.shape
        x = images.astype(np.float32) / 255.0
        out = []
        for j in range(self.m):
            xm = x * masks[:, :, j, :, :, None]
            pooled = xm.reshape(n, v, h // 4, 4, w // 4, 4, 3).mean(axis=(3, 5))
            out.append(pooled.reshape(n, -1) @ self.proj)
        return np.concatenate(out, axis=1).astype(np.float32)


def make_tiny(keys: tuple[str, ...]) -> gym.Env:
    """Module-level so functools.partial(make_tiny, keys) pickles into SubprocVecEnv workers."""
    from nerfrl.rl.ppo import filtered

    return filtered(TinyEnv(), keys)


@pytest.fixture
def encoder() -> ProjectionEncoder:
    return ProjectionEncoder()


def install_doubles(monkeypatch: pytest.MonkeyPatch, root: Path) -> tuple[ProjectionEncoder, Path]:
    """Make env "tiny" and a frozen-encoder directory loadable by the ppo/eval stages (in-process
    only, so runs using them need n_envs=1). Returns the spy encoder and its directory."""
    import json
    import sys
    import types

    import nerfrl.envs
    import nerfrl.stages.ppo

    monkeypatch.setattr(nerfrl.stages.ppo, "ENV_NAMES", (*nerfrl.stages.ppo.ENV_NAMES, "tiny"))
    real_make = nerfrl.envs.make
    monkeypatch.setattr(
        nerfrl.envs,
        "make",
        lambda name, **kw: TinyEnv() if name == "tiny" else real_make(name, **kw),
    )
    enc = ProjectionEncoder()
    frozen = types.ModuleType("nerfrl.models.frozen")
    frozen.FrozenEncoder = types.SimpleNamespace(load=lambda path, device="cpu": enc)
    monkeypatch.setitem(sys.modules, "nerfrl.models.frozen", frozen)
    enc_dir = root / "frozen"
    enc_dir.mkdir()
    meta = {"encoder": "image", "decoder": "comp-nerf", "spec": enc.spec}  # as `freeze` writes
    (enc_dir / "encoder.json").write_text(json.dumps(meta))
    np.savez(
        enc_dir / "latent_stats.npz",
        mean=np.zeros(enc.dim, np.float32),
        std=np.ones(enc.dim, np.float32),
    )
    return enc, enc_dir
