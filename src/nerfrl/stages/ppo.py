"""Stage `ppo`: PPO (stable-baselines3 defaults) on frozen latents or on a state baseline.

Artifact: curve.csv / curve.json / curve.png (success rate, mean return and training episodes
at every evaluation point), checkpoints/step_*.zip, checkpoints.json (step, file, eval success),
ppo.json (config, method label, encoder names and spec, feature dim) and, for encoder runs,
encoder_ref.json (the absolute frozen-encoder path, so `eval` can find it from this dir alone).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from nerfrl.rl.wrapper import Featurizer

VERSION = 1
INPUTS: dict[str, str] = {"encoder": "freeze"}
"""The encoder slot is optional: state runs (cfg.state set) get no inputs."""
SUMMARY = ("env", "state", "steps", "seed")
STATES = ("keypoints", "pose", "random")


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
    """Seeds PPO and the training envs (env seeds 1000 seed + j; eval seeds 10**6 + i)."""
    n_envs: int = 2
    """Parallel environments (worker processes); changes results, so part of the id."""
    eval_every: int = 10_000
    """Environment steps between training-time evaluations."""
    eval_episodes: int = 30
    """Test rollouts per evaluation point (paper: 30)."""
    checkpoint_every: int = 50_000
    """Environment steps between checkpoints (paper: 50,000); one is also saved at the end."""
    views: int = 4
    res: int = 64
    single_shape: bool = False
    normalize: bool = False
    """Standardise latents with the frozen encoder's latent_stats (the paper does not)."""
    n_steps: int = 2048
    """SB3 PPO rollout length per env (SB3 default); only a test-size knob."""
    batch_size: int = 64
    """SB3 PPO minibatch size (SB3 default); only a test-size knob."""
    device: str = "auto"
    """Where the encoder runs ("auto" = cuda when available); excluded from the id."""


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {"steps": 2048, "eval_every": 1024, "eval_episodes": 5, "checkpoint_every": 1024,
             "n_steps": 256, "batch_size": 64},
    "paper": {"steps": 1_000_000, "eval_every": 10_000, "eval_episodes": 30,
              "checkpoint_every": 50_000},
}


def _res(x: Any) -> tuple[int, int]:
    return (int(x), int(x)) if isinstance(x, int | float) else (int(x[0]), int(x[1]))


def method_label(state: str | None, meta: dict[str, Any] | None) -> str:
    """The paper's name of a representation: the state kind's, or the frozen encoder's."""
    if state is not None:
        return {"keypoints": "Keypoints", "pose": "Pose", "random": "Random"}[state]
    if meta is None:
        raise ValueError("an encoder run needs the frozen encoder's encoder.json")
    if "method" in meta:
        return str(meta["method"])
    from nerfrl.models import method_name

    return method_name(str(meta["encoder"]), str(meta["decoder"]))


def check_config(cfg: Config, spec: dict[str, Any] | None) -> None:
    """Fail early with a clear message when the run cannot be what the config says."""
    if cfg.state is not None and cfg.state not in STATES:
        raise ValueError(f"state must be one of {STATES} or None, got {cfg.state!r}")
    if cfg.state is None and spec is None:
        raise ValueError("ppo needs an encoder input (--encoder ID) or a state kind (--state)")
    if cfg.state is not None and spec is not None:
        raise ValueError("give either an encoder or a state kind, not both")
    if not 0 <= cfg.seed < 1000 or not 1 <= cfg.n_envs <= 1000:
        raise ValueError("seed must be in [0, 1000) and n_envs in [1, 1000] (disjoint env seeds)")
    if spec is not None:
        want = {"env": cfg.env, "views": cfg.views, "res": _res(cfg.res)}
        have = {"env": spec.get("env"), "views": spec.get("views"), "res": _res(spec.get("res"))}
        bad = [f"{k}: config {want[k]} vs encoder {have[k]}" for k in want if want[k] != have[k]]
        if bad:
            raise ValueError("ppo config does not match the encoder's input spec: "
                             + "; ".join(bad))


def env_kwargs(cfg: Config) -> dict[str, Any]:
    """Constructor keywords of the environment; pose implies the single-shape variant."""
    single = cfg.single_shape or cfg.state == "pose"
    return {"views": cfg.views, "res": cfg.res, "single_shape": single}


def build_featurizer(cfg: Config, encoder_dir: Path | None, device: str,
                     mask_transform: Any = None) -> Featurizer:
    """The policy input of a run: frozen latents, or the state baseline's vector."""
    import numpy as np

    from nerfrl.rl.wrapper import EncoderFeatures, StateFeatures

    if encoder_dir is None:
        import nerfrl.envs

        env = nerfrl.envs.make(cfg.env, **env_kwargs(cfg))
        space = env.observation_space
        env.close()
        key = "keypoints" if cfg.state == "keypoints" else "state"
        return StateFeatures(key, int(np.prod(space[key].shape)))
    from nerfrl.models.frozen import FrozenEncoder

    enc = FrozenEncoder.load(encoder_dir, device=device)
    mean = std = None
    if cfg.normalize:
        stats = np.load(encoder_dir / "latent_stats.npz")
        mean, std = stats["mean"].astype(np.float32), stats["std"].astype(np.float32)
    return EncoderFeatures(enc, mean, std, mask_transform)


def read_meta(encoder_dir: Path) -> dict[str, Any]:
    """encoder.json of a freeze artifact (encoder, decoder, method, spec, ...), no weights."""
    return json.loads((encoder_dir / "encoder.json").read_text())


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Train (or, for state="random", only evaluate) and write the learning curve."""
    from nerfrl.models.train import resolve_device
    from nerfrl.plots import plot_run
    from nerfrl.rl.ppo import NerfrlEnvFn, TrainSettings, random_curve, train, write_curve

    encoder_dir = Path(inputs["encoder"]).absolute() if "encoder" in inputs else None
    meta = None if encoder_dir is None else read_meta(encoder_dir)
    spec = None if meta is None else meta["spec"]
    check_config(cfg, spec)
    featurizer = build_featurizer(cfg, encoder_dir, str(resolve_device(cfg.device)))
    env_fn = NerfrlEnvFn(cfg.env, tuple(sorted(env_kwargs(cfg).items())), featurizer.keys)
    s = TrainSettings(cfg.steps, cfg.seed, cfg.eval_every, cfg.eval_episodes,
                      cfg.checkpoint_every, cfg.n_steps, cfg.batch_size)
    if cfg.state == "random":
        result = random_curve(env_fn, featurizer, s, cfg.n_envs)
    else:
        result = train(env_fn, featurizer, s, out_dir, cfg.n_envs)
    write_curve(result.curve, out_dir)
    label = method_label(cfg.state, meta)
    plot_run([p.step for p in result.curve], [p.success_rate for p in result.curve],
             [p.mean_return for p in result.curve], out_dir / "curve.png",
             f"{cfg.env}: {label} (seed {cfg.seed})")
    (out_dir / "checkpoints.json").write_text(
        json.dumps([asdict(c) for c in result.checkpoints], indent=1))
    encoder = None if meta is None else {
        "encoder": meta.get("encoder"), "decoder": meta.get("decoder"),
        "spec": {k: v for k, v in meta["spec"].items() if k != "cameras"}}
    info = {"config": asdict(cfg), "method": label, "encoder": encoder, "dim": featurizer.dim,
            "env_kwargs": env_kwargs(cfg)}
    (out_dir / "ppo.json").write_text(json.dumps(info, indent=1))
    if encoder_dir is not None:
        (out_dir / "encoder_ref.json").write_text(json.dumps({"path": str(encoder_dir)}))
    success = [p.success_rate for p in result.curve]
    return {"final_success": success[-1], "best_success": max(success),
            "final_return": result.curve[-1].mean_return, "steps": result.steps,
            "steps_per_s": round(result.steps_per_s, 2), "seconds": round(result.seconds, 2),
            "method": label}
