"""Stage `eval`: test a trained policy, optionally with perturbed masks, and record GIF rollouts.

The policy is never retrained; mask perturbations (paper appendix, "Mask Perturbations") change
the masks fed to the frozen encoder, never the images. Test episodes use env seeds
TEST_SEED_BASE + TEST_SEED_STRIDE * seed + i (nerfrl.rl.seeds), disjoint from the training-time
evaluation seeds that chose the best checkpoint. `shapes` picks the split the test episodes draw
their shapes from, whatever the policy trained on: "all" (the default) is every shape, as before
the split existed (the envs of every policy trained on `all`); "train" / "test" tests on one
side of the env's held-out region.
Artifact: eval.json, episodes.csv and videos/episode_*.gif (views side by side; under
mask perturbation a row shows the views cut to the perturbed masks the encoder received; for
NeRF encoders a last row shows the decoder's reconstruction from the current latent).
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

from nerfrl.errors import ConfigError, check_fields
from nerfrl.names import MASK_PERTURBATIONS, SHAPE_SPLITS

VERSION = 2  # 2: the convnet runs NCHW (latents equal to float rounding)
INPUTS: dict[str, str] = {"policy": "ppo"}
"""The frozen encoder and its pretrain artifact come as the policy's lineage ("policy.encoder",
"policy.encoder.pretrain"); state policies have none."""
SUMMARY = ("checkpoint", "mask_perturb", "episodes", "shapes")


@dataclass(frozen=True)
class Config:
    """Evaluation of one ppo artifact."""

    episodes: int = 30
    """Test rollouts (paper: 30)."""
    checkpoint: str = "best"
    """"best" (highest training-time eval success), "last", or a step number."""
    mask_perturb: str = "none"
    """"none", "low" (2 patches) or "high" (6 patches) per object per view."""
    patch_frac: float = 0.125
    """Patch side as a fraction of the image height: 8 px at 64 px (the paper gives no size;
    chosen so that, as in its figures, a mug keeps its outline while a small pusher can vanish)."""
    video: int = 0
    """Number of test rollouts written as GIFs (views side by side)."""
    seed: int = 0
    """Offsets the test seeds and seeds the perturbation patches."""
    shapes: str = "all"
    """The shapes the test episodes draw, whatever the policy trained on: train, test (the
    env's held-out region) or all (every shape, as before the split)."""
    n_envs: int = 2
    """Parallel environments (worker processes)."""
    device: str = "auto"
    """Where the encoder runs ("auto" = cuda when available); excluded from the id."""

    LATE_FIELDS: ClassVar[frozenset[str]] = frozenset({"shapes"})

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("episodes", "patch_frac", "n_envs"),
            nonnegative=("video", "seed"),
            fraction=("patch_frac",),
            choices={"mask_perturb": MASK_PERTURBATIONS, "shapes": SHAPE_SPLITS},
        )


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {"episodes": 4, "video": 1},
    "cpu": {"video": 2},
    "paper": {},
}


def check(cfg: Config, inputs: dict[str, Path]) -> None:
    """Before anything is built: masks to perturb, shapes to split, and the checkpoint asked
    for."""
    from nerfrl.rl.policy import PolicyInfo
    from nerfrl.rl.ppo import select_checkpoint

    info = PolicyInfo.read(Path(inputs["policy"]))
    if cfg.mask_perturb != "none" and info.state is not None:
        raise ConfigError("mask perturbations need an encoder policy (state policies see no masks)")
    if cfg.shapes != "all" and info.env_kwargs.get("single_shape"):
        raise ConfigError(
            f"eval: shapes = {cfg.shapes!r} splits the shapes of the multi-shape env; this "
            "policy's env is the single-shape one: use shapes = all"
        )
    if info.state != "random":
        select_checkpoint(Path(inputs["policy"]), cfg.checkpoint)


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Roll the policy out on the test seeds and summarise success with a 95% Wilson interval."""
    from nerfrl.models.device import resolve_device
    from nerfrl.rl.evaluate import (
        PERTURBATIONS,
        MaskPerturbation,
        Summary,
        test_rollouts,
        write_gif,
    )
    from nerfrl.rl.policy import PolicyInfo, make_featurizer
    from nerfrl.rl.ppo import NerfrlEnvFn, make_vec_env, one_torch_thread, select_checkpoint
    from nerfrl.rl.seeds import TEST_SEED_BASE, TEST_SEED_STRIDE
    from nerfrl.rl.wrapper import EncodingVecEnv

    ppo_dir = Path(inputs["policy"])
    info = PolicyInfo.read(ppo_dir)
    kwargs = {**info.env_kwargs, "shapes": cfg.shapes}
    encoder_dir = Path(inputs["policy.encoder"]) if "policy.encoder" in inputs else None
    n_patches = PERTURBATIONS[cfg.mask_perturb]
    perturb = MaskPerturbation(n_patches, cfg.patch_frac, cfg.seed) if n_patches else None
    featurizer = make_featurizer(
        info.env,
        info.state,
        kwargs,
        encoder_dir,
        str(resolve_device(cfg.device)),
        info.normalize,
        perturb,
    )
    keep = ("images",) if cfg.video else ()
    keys = tuple(dict.fromkeys(featurizer.keys + keep))
    env_fn = NerfrlEnvFn(info.env, tuple(sorted(kwargs.items())), keys)
    venv = EncodingVecEnv(make_vec_env(env_fn, cfg.n_envs), featurizer, keep)
    step, policy = 0, None
    if info.state != "random":
        step, policy = select_checkpoint(ppo_dir, cfg.checkpoint)
    try:
        with one_torch_thread():
            recon = None
            if cfg.video and encoder_dir is not None and "policy.encoder.pretrain" in inputs:
                from nerfrl.models.frozen import reconstructor

                recon = reconstructor(Path(inputs["policy.encoder.pretrain"]), encoder_dir)
            first = TEST_SEED_BASE + TEST_SEED_STRIDE * cfg.seed
            eps, frames = test_rollouts(
                venv,
                policy,
                first,
                cfg.episodes,
                cfg.video,
                cfg.mask_perturb != "none",
                cfg.seed,
                recon,
            )
    finally:
        venv.close()
    if cfg.video:
        (out_dir / "videos").mkdir()
        for i, fr in frames.items():
            write_gif(fr, out_dir / "videos" / f"episode_{i:03d}.gif")
    with (out_dir / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["seed", "success", "ret", "length"])
        writer.writeheader()
        writer.writerows(asdict(e) for e in eps)
    summary = Summary.of(eps)
    metrics = {
        **asdict(summary),
        "checkpoint_step": step,
        "mask_perturb": cfg.mask_perturb,
        "shapes": cfg.shapes,
        "method": info.method,
        "env": info.env,
    }
    (out_dir / "eval.json").write_text(json.dumps(metrics, indent=1))
    return metrics
