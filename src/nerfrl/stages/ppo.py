"""Stage `ppo`: PPO (stable-baselines3 defaults) on frozen latents or on a state baseline.

Artifact: curve.csv / curve.json / curve.png (success rate, mean return and training episodes
at every evaluation point), checkpoints/step_*.zip, checkpoints.json (step, file, eval success),
ppo.json (rl.policy.PolicyInfo: config, method label, encoder names and spec, feature dim),
tensorboard/events.out.tfevents.* (SB3's rollout/ and train/ scalars and eval/ success with its
95% interval and return, written while it runs; `nerfrl board` shows them).

Resumable: a killed run's work folder keeps its last resume point (nerfrl.rl.resume), and
rerunning the same id goes on from there to the result an uninterrupted run gives.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

from nerfrl.errors import ConfigError, as_res, check_fields
from nerfrl.names import ENV_NAMES, SHAPE_SPLITS, STATES
from nerfrl.rl.seeds import MAX_PPO_SEED, TRAIN_SEED_STRIDE

VERSION = 3  # 3: the convnet runs NCHW (latents equal to float rounding)
INPUTS: dict[str, str] = {"encoder": "freeze"}
"""The encoder slot is optional: state runs (cfg.state set) get no inputs."""
SUMMARY = ("env", "state", "steps", "seed", "shapes")
RESUMABLE = True


@dataclass(frozen=True)
class Config:
    """PPO run; PPO hyperparameters are SB3's defaults, as in the paper."""

    env: str = "push"
    """Environment name (nerfrl.envs.ENVS)."""
    state: str | None = None
    """None: frozen-encoder latents; "keypoints": expert keypoints; "pose": obs["state"] of the
    single-shape variant; "random": no learning, uniform random actions at every eval point."""
    steps: int = 1_000_000
    """Environment steps (the paper does not state its budget; its plots run to about 1e6)."""
    seed: int = 0
    """Seeds PPO and the training envs (env seeds TRAIN_SEED_STRIDE * seed + j; training-time
    eval seeds EVAL_SEED_BASE + i: nerfrl.rl.seeds)."""
    n_envs: int = 2
    """Parallel environments (worker processes); changes results, so part of the id."""
    eval_every: int = 10_000
    """Environment steps between training-time evaluations."""
    eval_episodes: int = 30
    """Test rollouts per evaluation point (paper: 30)."""
    checkpoint_every: int = 50_000
    """Environment steps between checkpoints (paper: 50,000); one is also saved at the end."""
    views: int = 4
    """Camera views per observation; an encoder run takes its encoder's."""
    res: int | tuple[int, int] = 64
    """Image side in pixels or (height, width); an encoder run takes its encoder's."""
    single_shape: bool = False
    """The one-shape variant of the env; an encoder run takes its data's."""
    normalize: bool = False
    """Standardise latents with the frozen encoder's latent_stats (the paper does not)."""
    shapes: str = "all"
    """The shapes the training envs (and the training-time evaluations that choose the best
    checkpoint) draw: train, test (the env's held-out region, `in_test_region`) or all."""
    n_steps: int = 2048
    """SB3 PPO rollout length per env (SB3 default)."""
    batch_size: int = 64
    """SB3 PPO minibatch size (SB3 default)."""
    n_epochs: int = 10
    """SB3 PPO epochs over each rollout (SB3 default)."""
    learning_rate: float = 3e-4
    """SB3 PPO Adam learning rate, constant (SB3 default)."""
    ent_coef: float = 0.0
    """SB3 PPO entropy bonus coefficient (SB3 default)."""
    gamma: float = 0.99
    """Discount factor (SB3 default)."""
    gae_lambda: float = 0.95
    """GAE lambda (SB3 default)."""
    device: str = "auto"
    """Where the encoder runs ("auto" = cuda when available); excluded from the id."""

    LATE_FIELDS: ClassVar[frozenset[str]] = frozenset(
        {"n_epochs", "learning_rate", "ent_coef", "gamma", "gae_lambda", "shapes"}
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "res", as_res(self.res))  # square: an int, so old ids stay
        check_fields(
            self,
            positive=(
                "steps",
                "n_envs",
                "eval_every",
                "eval_episodes",
                "checkpoint_every",
                "views",
                "res",
                "n_steps",
                "n_epochs",
                "learning_rate",
            ),
            nonnegative=("seed",),
            choices={"env": ENV_NAMES, "state": (None, *STATES), "shapes": SHAPE_SPLITS},
        )
        if self.shapes != "all" and (self.single_shape or self.state == "pose"):
            raise ConfigError(
                f"ppo: shapes = {self.shapes!r} splits the shapes of the multi-shape env; a "
                "single-shape run (single_shape, state pose) has one shape: use shapes = all"
            )
        if not (0.0 <= self.ent_coef and 0.0 < self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0):
            raise ConfigError(
                f"ppo: ent_coef = {self.ent_coef}, gamma = {self.gamma}, "
                f"gae_lambda = {self.gae_lambda}; valid: ent_coef >= 0, "
                "0 < gamma <= 1, 0 <= gae_lambda <= 1"
            )
        if self.batch_size < 2 or self.seed >= MAX_PPO_SEED or self.n_envs > TRAIN_SEED_STRIDE:
            raise ConfigError(
                f"ppo: batch_size = {self.batch_size}, seed = {self.seed}, n_envs = "
                f"{self.n_envs}; valid: batch_size >= 2, seed < {MAX_PPO_SEED} and n_envs <= "
                f"{TRAIN_SEED_STRIDE} (disjoint env seeds)"
            )


def observation_of(data: Mapping[str, Any]) -> dict[str, Any]:
    """What an encoder run observes, from its encoder's dataset's collect parameters: the same
    views, resolution and shape variant the encoder was trained on (the CLI and experiment
    files both derive an encoder run's inputs here)."""
    return {
        "views": int(data["views"]),
        "res": as_res(data["res"]),
        "single_shape": bool(data.get("single_shape", False)),
    }


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        "steps": 2048,
        "eval_every": 1024,
        "eval_episodes": 5,
        "checkpoint_every": 1024,
        "n_steps": 256,
    },
    # standardised latents: PPO learns from them on more seeds (see docs/representation.md)
    "cpu": {"steps": 300_000, "eval_every": 30_000, "normalize": True},
    "paper": {},  # the defaults are the paper's
}


def check(cfg: Config, inputs: dict[str, Path]) -> None:
    """Before anything is built: the run can be what the config says."""
    from nerfrl.models.records import EncoderInfo

    encoder = inputs.get("encoder")
    check_config(cfg, None if encoder is None else EncoderInfo.read(Path(encoder)).spec)


def check_config(cfg: Config, spec: dict[str, Any] | None) -> None:
    """Fail early with a clear message when the run cannot be what the config says."""
    if cfg.state is None and spec is None:
        raise ConfigError("ppo needs an encoder input (--encoder ID) or a state kind (--state)")
    if cfg.state is not None and spec is not None:
        raise ConfigError("give either an encoder or a state kind, not both")
    if spec is not None:
        want = {"env": cfg.env, "views": cfg.views, "res": cfg.res}
        have = {"env": spec.get("env"), "views": spec.get("views"), "res": as_res(spec.get("res"))}
        bad = [f"{k}: config {want[k]} vs encoder {have[k]}" for k in want if want[k] != have[k]]
        if bad:
            raise ConfigError(
                "ppo config does not match the encoder's input spec: " + "; ".join(bad)
            )


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Train (or, for state="random", only evaluate) and write the learning curve."""
    from nerfrl.models.device import resolve_device
    from nerfrl.models.records import EncoderInfo
    from nerfrl.plots import plot_run
    from nerfrl.rl.policy import PolicyInfo, env_kwargs, make_featurizer, method_label
    from nerfrl.rl.ppo import NerfrlEnvFn, TrainSettings, random_curve, train, write_curve

    encoder_dir = Path(inputs["encoder"]) if "encoder" in inputs else None
    meta = None if encoder_dir is None else EncoderInfo.read(encoder_dir)
    spec = None if meta is None else meta.spec
    check_config(cfg, spec)
    kwargs = env_kwargs(cfg.views, cfg.res, cfg.single_shape, cfg.state, cfg.shapes)
    featurizer = make_featurizer(
        cfg.env, cfg.state, kwargs, encoder_dir, str(resolve_device(cfg.device)), cfg.normalize
    )
    env_fn = NerfrlEnvFn(cfg.env, tuple(sorted(kwargs.items())), featurizer.keys)
    s = TrainSettings.of(cfg)
    label = method_label(cfg.state, meta)
    encoder = (
        None
        if meta is None
        else {
            "encoder": meta.encoder,
            "decoder": meta.decoder,
            "spec": {k: v for k, v in meta.spec.items() if k != "cameras"},
        }
    )
    # first, so that `nerfrl board` can name the run while it trains
    PolicyInfo(asdict(cfg), label, encoder, featurizer.dim, kwargs).write(out_dir)
    if cfg.state == "random":
        result = random_curve(env_fn, featurizer, s, out_dir, cfg.n_envs)
    else:
        result = train(env_fn, featurizer, s, out_dir, cfg.n_envs)
    write_curve(result.curve, out_dir)
    plot_run(
        [p.step for p in result.curve],
        [p.success_rate for p in result.curve],
        [p.mean_return for p in result.curve],
        out_dir / "curve.png",
        f"{cfg.env}: {label} (seed {cfg.seed})",
    )
    (out_dir / "checkpoints.json").write_text(
        json.dumps([asdict(c) for c in result.checkpoints], indent=1)
    )
    success = [p.success_rate for p in result.curve]
    return {
        "final_success": success[-1],
        "best_success": max(success),
        "final_return": result.curve[-1].mean_return,
        "steps": result.steps,
        "steps_per_s": round(result.steps_per_s, 2),
        "seconds": round(result.seconds, 2),
        "resumed_from": result.resumed_from,
        "method": label,
    }
