"""Resuming a killed PPO run where it stopped, bit for bit.

At every rollout boundary training writes RESUME_FILE into its work folder (a kill loses one
rollout at most): SB3's model (policy, optimizer, last observations, step count), the global
generators PPO draws from (torch: actions; numpy: minibatch order), every training env's snapshot
(physics, step count, generator, the episode's statistics) and the training callback's progress.
The ppo stage is resumable (its work folder outlives a kill), so rerunning the same id goes on
from there, and the run ends as an uninterrupted one does.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import random
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv

from nerfrl.store import RESUME_STATUS

RESUME_FILE = "resume.pkl"


class EpisodeMonitor(Monitor):
    """SB3's Monitor whose episode in progress (its rewards so far) travels with the env's
    snapshot, so a resumed run's episode returns go on as they would have."""

    def snapshot(self) -> dict[str, Any]:
        return {"rewards": list(self.rewards), "env": self.env.get_wrapper_attr("snapshot")()}

    def resume(self, snapshot: dict[str, Any]) -> None:
        """After a reset (a fresh worker's Monitor wants one before its first step)."""
        self.env.get_wrapper_attr("resume")(snapshot["env"])
        self.rewards = list(snapshot["rewards"])


def rng_states() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "random": random.getstate(),
    }


def set_rng_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["random"])


@dataclass(frozen=True)
class ResumePoint:
    """A PPO run stopped at a rollout boundary: everything its remaining steps depend on."""

    model: bytes
    """SB3's zip of the model, last observations and step count included."""
    rng: dict[str, Any]
    envs: list[Any]
    """One snapshot per training env, in order."""
    progress: dict[str, Any]
    """The training callback's state (curve and checkpoints so far, next eval, seconds)."""

    @classmethod
    def of(cls, model: PPO, progress: dict[str, Any]) -> ResumePoint:
        buf = io.BytesIO()
        model.save(buf)
        venv = model.get_env()
        assert venv is not None
        return cls(buf.getvalue(), rng_states(), venv.env_method("snapshot"), progress)

    def write(self, work: Path, total: int) -> None:
        """Atomically (a kill while writing keeps the previous point), with the store's
        one-line status of it beside (`nerfrl run` shows and prices what is left)."""
        tmp = work / f"{RESUME_FILE}.tmp"
        tmp.write_bytes(pickle.dumps(self, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(tmp, work / RESUME_FILE)
        status = json.dumps({"step": self.progress["num_timesteps"], "of": total})
        (work / f"{RESUME_STATUS}.tmp").write_text(status)
        os.replace(work / f"{RESUME_STATUS}.tmp", work / RESUME_STATUS)

    @staticmethod
    def read(work: Path) -> ResumePoint | None:
        """The point in `work`; None where there is none, or one this code cannot read (written
        by another version of it): the run then starts over, and says so."""
        path = work / RESUME_FILE
        if not path.is_file():
            return None
        try:
            point = pickle.loads(path.read_bytes())
        except Exception as e:  # noqa: BLE001 - any unreadable point means: start over
            point = e
        if not isinstance(point, ResumePoint):
            why = f"{point!r:.80}"
            print(f"ppo: cannot resume from {RESUME_FILE} ({why}); starting over", file=sys.stderr)
            return None
        return point

    def restore(self, venv: VecEnv) -> PPO:
        """The model over `venv` (fresh workers), its envs and generators where they were."""
        # force_reset=False: keep the saved last observations (SB3 drops them by default)
        model = PPO.load(io.BytesIO(self.model), env=venv, device="cpu", force_reset=False)
        venv.reset()  # consumes the seeds PPO.load gave; every env then takes its snapshot
        for i, snap in enumerate(self.envs):
            venv.env_method("resume", snap, indices=[i])
        set_rng_states(self.rng)  # last: PPO.load reseeded the global generators
        return model


def discard(work: Path) -> None:
    """A finished run's artifact holds no resume point (nor a half-written one)."""
    for name in (RESUME_FILE, RESUME_STATUS):
        (work / name).unlink(missing_ok=True)
        (work / f"{name}.tmp").unlink(missing_ok=True)
