"""PPO wiring: vectorised environments in worker processes, the encoding wrapper, evaluation during
training on fixed seeds, checkpoints and the learning curve.

The chain (what a reader needs to see in one place):
  env_fn() = EpisodeMonitor(FilterObservation(make(env, observe=keys), keys))   one per worker;
            observe= makes nerfrl envs render only if keys need images
  SubprocVecEnv([env_fn] * n_envs)   (DummyVecEnv for n_envs = 1)
  EncodingVecEnv(venv, featurizer)                                   batched encode, main process
  PPO("MlpPolicy", ...) with stable-baselines3 defaults (the paper changes none)
A run killed at any moment resumes from the last rollout boundary it saved (nerfrl.rl.resume).
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from nerfrl.errors import ConfigError
from nerfrl.rl.evaluate import Act, Summary, random_actor, run_episodes
from nerfrl.rl.resume import EpisodeMonitor, ResumePoint, discard
from nerfrl.rl.seeds import EVAL_SEED_BASE, TRAIN_SEED_STRIDE
from nerfrl.rl.wrapper import EncodingVecEnv, FeaturizedEnv, Featurizer

EnvFn = Callable[[], gym.Env]
TENSORBOARD = "tensorboard"
"""The folder of a ppo artifact holding its TensorBoard event files (`nerfrl board` reads it)."""


@dataclass(frozen=True)
class NerfrlEnvFn:
    """Picklable maker of one nerfrl environment that observes (renders, sends) only `keys`."""

    name: str
    kwargs: tuple[tuple[str, Any], ...]
    keys: tuple[str, ...]

    def __call__(self) -> gym.Env:
        import nerfrl.envs

        return filtered(
            nerfrl.envs.make(self.name, observe=self.keys, **dict(self.kwargs)), self.keys
        )


def filtered(env: gym.Env, keys: tuple[str, ...]) -> gym.Env:
    """Keep only `keys` of the dict observation (less pickling between processes), Monitor it."""
    return EpisodeMonitor(gym.wrappers.FilterObservation(env, list(keys)))


def make_vec_env(env_fn: EnvFn, n_envs: int, start_method: str = "forkserver") -> VecEnv:
    """Environments step in worker processes so the cores are busy while the main one encodes."""
    if n_envs == 1:
        return DummyVecEnv([env_fn])
    return SubprocVecEnv([env_fn] * n_envs, start_method=start_method)


@dataclass(frozen=True)
class FeaturizedEnvFn:
    """Picklable maker of one environment that computes its own features on one torch thread
    (the worker's core), for featurizers whose `in_workers` says so."""

    env_fn: EnvFn
    featurizer: Featurizer

    def __call__(self) -> gym.Env:
        import torch

        torch.set_num_threads(1)
        return FeaturizedEnv(self.env_fn(), self.featurizer.on_one_thread())


def featurized_vec_env(env_fn: EnvFn, featurizer: Featurizer, n_envs: int) -> VecEnv:
    """n_envs environments whose observations are features: computed in each worker where the
    featurizer asks for it, else batched in this process (`EncodingVecEnv`)."""
    if featurizer.in_workers:
        return make_vec_env(FeaturizedEnvFn(env_fn, featurizer), n_envs)
    return EncodingVecEnv(make_vec_env(env_fn, n_envs), featurizer)


@dataclass(frozen=True)
class TrainSettings:
    """What the training loop needs besides environments and features: the fields of the same
    names of the ppo stage's Config, which holds their defaults and docs (`of` copies them)."""

    steps: int
    seed: int
    eval_every: int
    eval_episodes: int
    checkpoint_every: int
    n_steps: int
    batch_size: int
    n_epochs: int
    learning_rate: float
    ent_coef: float
    gamma: float
    gae_lambda: float

    @classmethod
    def of(cls, cfg: Any) -> TrainSettings:
        """The settings of a config that has these fields (by name)."""
        return cls(**{f.name: getattr(cfg, f.name) for f in fields(cls)})


@dataclass(frozen=True)
class CurvePoint:
    """One training-time evaluation: `episodes` counts training episodes finished so far."""

    step: int
    success_rate: float
    mean_return: float
    episodes: int
    eval_episodes: int


@dataclass(frozen=True)
class Checkpoint:
    step: int
    path: str
    success_rate: float


@dataclass
class TrainResult:
    curve: list[CurvePoint]
    checkpoints: list[Checkpoint]
    steps: int
    seconds: float
    train_seconds: float
    """Time inside PPO.learn minus evaluations (no process start-up, no final checkpoint), over
    every attempt of a resumed run."""
    resumed_from: int = 0
    """The step a killed attempt's resume point held (0: one uninterrupted attempt)."""

    @property
    def steps_per_s(self) -> float:
        """Environment steps per second of training (rollouts and updates)."""
        return self.steps / max(self.train_seconds, 1e-9)


class _Progress:
    """A rich progress bar that tests can silence (plain step lines in a log file), plus a line
    per evaluation (above the bar on a terminal), so `nerfrl ppo ... 2> log` shows the curve."""

    def __init__(self, total: int, show: bool, start: int = 0) -> None:
        self.show, self.total, self.t0 = show, total, time.perf_counter()
        if show:
            from nerfrl.progress import progress_bar

            # in a log: a step line every tenth or minute between the evaluation lines
            self.bar = progress_bar(transient=True)
            self.task = self.bar.add_task("ppo", total=total, completed=start)
            self.bar.start()
            if start:
                self.bar.console.print(f"ppo: resuming at step {start}/{total}", highlight=False)

    def update(self, completed: int) -> None:
        if self.show:
            self.bar.update(self.task, completed=completed)

    def log(self, point: CurvePoint) -> None:
        if self.show:
            minutes = (time.perf_counter() - self.t0) / 60
            self.bar.console.print(
                f"ppo: step {point.step}/{self.total}, {minutes:.1f} min: success "
                f"{point.success_rate:.2f}, return {point.mean_return:.2f}",
                highlight=False,
            )

    def close(self) -> None:
        if self.show:
            self.bar.stop()


def tensorboard_logger(out_dir: Path) -> Logger:
    """SB3's logger writing TensorBoard event files into out_dir/tensorboard, flushed at every
    dump, so `nerfrl board` shows a run while it trains."""
    return configure(str(out_dir / TENSORBOARD), ["tensorboard"])


def log_eval(logger: Logger, step: int, summary: Summary) -> None:
    """One evaluation's success rate, its 95% Wilson interval and mean return, written at once."""
    logger.record("eval/success", summary.success_rate)
    logger.record("eval/success_low", summary.ci_low)
    logger.record("eval/success_high", summary.ci_high)
    logger.record("eval/return", summary.mean_return)
    logger.dump(step)


class EvalCheckpointCallback(BaseCallback):
    """Evaluates on the fixed seeds every eval_every steps and saves a checkpoint every
    checkpoint_every steps; every checkpoint carries the evaluation of its own step. At every
    rollout boundary it saves a resume point into `work`."""

    def __init__(
        self,
        eval_env: VecEnv,
        s: TrainSettings,
        work: Path,
        bar: _Progress,
        progress: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.eval_env, self.s, self.work, self.bar = eval_env, s, work, bar
        self.ckpt_dir = work / "checkpoints"
        self.curve: list[CurvePoint] = []
        self.checkpoints: list[Checkpoint] = []
        self.train_episodes = 0
        self.next_eval = s.eval_every
        self.next_ckpt = s.checkpoint_every
        self.seconds_before = 0.0
        """Training seconds (evaluations excluded) of the killed attempts this run resumes."""
        self.resumed_from = 0
        if progress is not None:
            self.curve = [CurvePoint(**p) for p in progress["curve"]]
            self.checkpoints = [Checkpoint(**c) for c in progress["checkpoints"]]
            self.train_episodes, self.next_eval = progress["train_episodes"], progress["next_eval"]
            self.next_ckpt, self.seconds_before = progress["next_ckpt"], progress["seconds"]
            self.resumed_from = progress["num_timesteps"]
        self.eval_seconds = 0.0
        self.t_start = time.perf_counter()

    def train_seconds(self) -> float:
        """Seconds of rollouts and updates so far, over every attempt."""
        return self.seconds_before + time.perf_counter() - self.t_start - self.eval_seconds

    def progress(self) -> dict[str, Any]:
        return {
            "num_timesteps": self.num_timesteps,
            "curve": [asdict(p) for p in self.curve],
            "checkpoints": [asdict(c) for c in self.checkpoints],
            "train_episodes": self.train_episodes,
            "next_eval": self.next_eval,
            "next_ckpt": self.next_ckpt,
            "seconds": self.train_seconds(),
        }

    def evaluate(self) -> CurvePoint:
        if self.curve and self.curve[-1].step == self.num_timesteps:
            return self.curve[-1]
        t = time.perf_counter()

        def act(obs: np.ndarray) -> np.ndarray:
            return self.model.predict(obs, deterministic=True)[0]

        eps = run_episodes(self.eval_env, act, EVAL_SEED_BASE, self.s.eval_episodes)
        summary = Summary.of(eps)
        point = CurvePoint(
            self.num_timesteps,
            summary.success_rate,
            summary.mean_return,
            self.train_episodes,
            summary.episodes,
        )
        self.curve.append(point)
        log_eval(self.logger, self.num_timesteps, summary)
        self.eval_seconds += time.perf_counter() - t
        self.bar.log(point)
        return point

    def checkpoint(self) -> None:
        if self.checkpoints and self.checkpoints[-1].step == self.num_timesteps:
            return
        point = self.evaluate()
        path = self.ckpt_dir / f"step_{self.num_timesteps:09d}.zip"
        self.model.save(path)
        self.checkpoints.append(Checkpoint(self.num_timesteps, path.name, point.success_rate))

    def _on_training_start(self) -> None:
        self.t_start = time.perf_counter()
        if not self.resumed_from:
            self.evaluate()

    def _on_rollout_start(self) -> None:
        if self.num_timesteps:
            ResumePoint.of(self.model, self.progress()).write(self.work, self.s.steps)

    def _on_step(self) -> bool:
        self.train_episodes += int(np.sum(self.locals["dones"]))
        if self.num_timesteps >= self.next_eval:
            self.evaluate()
            while self.next_eval <= self.num_timesteps:
                self.next_eval += self.s.eval_every
        if self.num_timesteps >= self.next_ckpt:
            self.checkpoint()
            while self.next_ckpt <= self.num_timesteps:
                self.next_ckpt += self.s.checkpoint_every
        self.bar.update(self.num_timesteps)
        return True


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """PPO's 64-wide MLPs run on one thread while the block runs: for layers that small one
    thread beats two OpenMP workers, and the env worker processes keep the cores. The frozen
    encoder takes all cores for its batched forward pass (FrozenEncoder.encode): on 2 cores this
    split keeps most of keypoint PPO's one-thread speed and all of encoder PPO's two-thread speed
    (docs/speed.md, "PPO with the encoder in the loop")."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train(
    env_fn: EnvFn,
    featurizer: Featurizer,
    s: TrainSettings,
    out_dir: Path,
    n_envs: int = 2,
    progress: bool = True,
) -> TrainResult:
    """PPO on features; writes checkpoints/ and TensorBoard event files (tensorboard/), and
    returns the learning curve. A resume point in out_dir (a killed run's) is gone on from."""
    t0 = time.perf_counter()
    point = ResumePoint.read(out_dir)
    if point is None:
        clear_attempt(out_dir)
    (out_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    venv = featurized_vec_env(env_fn, featurizer, n_envs)
    eval_env = featurized_vec_env(env_fn, featurizer, n_envs)
    logger = tensorboard_logger(out_dir)
    bar = _Progress(s.steps, progress, 0 if point is None else point.progress["num_timesteps"])
    try:
        with one_torch_thread():
            if point is None:
                model = PPO(
                    "MlpPolicy",
                    venv,
                    n_steps=s.n_steps,
                    batch_size=s.batch_size,
                    n_epochs=s.n_epochs,
                    learning_rate=s.learning_rate,
                    ent_coef=s.ent_coef,
                    gamma=s.gamma,
                    gae_lambda=s.gae_lambda,
                    seed=s.seed,
                    device="cpu",
                    verbose=0,
                )
                venv.seed(TRAIN_SEED_STRIDE * s.seed)
            else:
                model = point.restore(venv)
            model.set_logger(logger)
            callback = EvalCheckpointCallback(
                eval_env, s, out_dir, bar, None if point is None else point.progress
            )
            model.learn(
                total_timesteps=s.steps - model.num_timesteps,
                callback=callback,
                reset_num_timesteps=point is None,
            )
            learn_seconds = callback.train_seconds()
            callback.checkpoint()
        discard(out_dir)
    finally:
        logger.close()  # the event files are complete before the store hashes them
        bar.close()
        venv.close()
        eval_env.close()
    seconds = time.perf_counter() - t0
    return TrainResult(
        callback.curve,
        callback.checkpoints,
        int(model.num_timesteps),
        seconds,
        learn_seconds,
        callback.resumed_from,
    )


def clear_attempt(out_dir: Path) -> None:
    """What a killed attempt wrote before its first resume point (event files, checkpoints):
    a run that starts over starts from an empty folder."""
    for name in (TENSORBOARD, "checkpoints"):
        shutil.rmtree(out_dir / name, ignore_errors=True)


def random_curve(
    env_fn: EnvFn, featurizer: Featurizer, s: TrainSettings, out_dir: Path, n_envs: int = 2
) -> TrainResult:
    """The reference curve of uniform random actions, evaluated at the same points as training
    (its eval scalars go to TensorBoard event files as a trained run's do)."""
    t0 = time.perf_counter()
    clear_attempt(out_dir)
    eval_env = EncodingVecEnv(make_vec_env(env_fn, n_envs), featurizer)
    logger = tensorboard_logger(out_dir)
    steps = sorted({*range(0, s.steps, s.eval_every), s.steps})
    curve = []
    try:
        with one_torch_thread():
            for k, step in enumerate(steps):
                act: Act = random_actor(eval_env, s.seed * TRAIN_SEED_STRIDE + k)
                eps = run_episodes(eval_env, act, EVAL_SEED_BASE, s.eval_episodes)
                summary = Summary.of(eps)
                curve.append(
                    CurvePoint(step, summary.success_rate, summary.mean_return, 0, summary.episodes)
                )
                log_eval(logger, step, summary)
    finally:
        logger.close()
        eval_env.close()
    seconds = time.perf_counter() - t0
    return TrainResult(curve, [], s.steps, seconds, seconds)


def write_curve(curve: list[CurvePoint], out_dir: Path) -> None:
    """curve.csv and curve.json (the learning curve is part of the artifact)."""
    rows = [asdict(p) for p in curve]
    (out_dir / "curve.json").write_text(json.dumps(rows, indent=1))
    with (out_dir / "curve.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def read_curve(run_dir: Path) -> list[CurvePoint]:
    return [CurvePoint(**row) for row in json.loads((run_dir / "curve.json").read_text())]


def best_checkpoint(checkpoints: list[Checkpoint]) -> Checkpoint:
    """Highest training-time eval success (paper appendix); ties go to the later checkpoint."""
    return max(checkpoints, key=lambda c: (c.success_rate, c.step))


def select_checkpoint(ppo_dir: Path, which: str) -> tuple[int, Path]:
    """(step, path) of the requested checkpoint of a ppo artifact."""
    cks = [Checkpoint(**c) for c in json.loads((ppo_dir / "checkpoints.json").read_text())]
    if not cks:
        raise ConfigError(f"ppo {ppo_dir.name[:12]} has no checkpoints (a random-policy run?)")
    if which == "best":
        ck = best_checkpoint(cks)
    elif which == "last":
        ck = max(cks, key=lambda c: c.step)
    else:
        match = [c for c in cks if str(c.step) == which]
        if not match:
            raise ConfigError(
                f"no checkpoint at step {which}; valid: best, last, "
                f"{', '.join(str(c.step) for c in cks)}"
            )
        ck = match[0]
    return ck.step, ppo_dir / "checkpoints" / ck.path
