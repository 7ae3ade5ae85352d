"""Stage `pretrain`: learn an encoder on a collected dataset (every encoder row of Table 1).

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from nerfrl.errors import check_fields
from nerfrl.models.config import TrainConfig
from nerfrl.names import LOADERS

VERSION = 11  # bumped whenever one config would now build a different artifact
INPUTS: dict[str, str] = {"data": "collect"}
SUMMARY: tuple[str, ...] = ("encoder", "decoder", "epochs", "rays", "samples")


@dataclass(frozen=True)
class Config(TrainConfig):
    """Defaults are the paper's settings (Sec. 4, App. B) where it states them.

    The fields are declared in groups beside what each configures (`models.config`: the
    encoder, the decoder and its field, its rays, the optimisation, the report); this class adds
    how the data is read. One flat set of names all the same, so flags, experiment-file keys,
    presets and artifact ids name every field as before."""

    loader: str = "auto"  # memory | stream (Zarr) | auto: memory if it fits in half the free RAM
    cache_mb: float = 1024.0  # streaming: decompressed chunks kept in memory (not part of the id)

    def __post_init__(self) -> None:
        TrainConfig.__post_init__(self)
        check_fields(self, nonnegative=("cache_mb",), choices={"loader": LOADERS})


# The cpu preset's door entry (docs/representation.md: the posed tri-plane field, 128 rays a
# scene, the learning rate decayed to a tenth); door-parts takes it with 8 scenes a step.
_CPU_DOOR: dict[str, object] = {
    "field": "triplane",
    "width": 64,
    "rays": 128,
    "lr_final": 0.1,
    "pose": True,
    "steps": 3000,
}

# A preset block "decoder=NAME" applies to that decoder's runs (after the env's block).
PRESET_KEYS = ("decoder",)

# tiny: a smoke test in seconds. cpu: what learns most per step on a 2-core CPU, with step
# budgets (docs/representation.md). paper: the authors' architecture and loss region.
PRESETS: dict[str, dict[str, object]] = {
    "tiny": {
        "epochs": 3,
        "rays": 64,
        "samples": 16,
        "width": 64,
        "depth": 3,
        "grid": 8,
        "field_cube": 0.0,
        "fg_fraction": 0.8,
        "lr": 1e-3,
        "val_samples": 8,
        "checkpoints": (1, 2),
    },
    "cpu": {
        "epochs": 6,
        "batch": 12,
        "lr": 1e-3,
        "warmup": 200,
        "ema": 0.99,
        "rays": 64,
        "samples": 32,
        "width": 128,
        "depth": 4,
        "freqs": 4,
        "condition": "every",
        "rgb_bias": 0.0,
        "cnn": "convnet",
        "pool": "flatten",
        "enc_res": 0,
        "norm": "group",
        "merge": "concat",
        # width 8: door's policies learned best from it, and with it PPO meets bench_rl.py's
        # speed floor, though it reconstructs worse than width 32 (docs/speed.md, docs/rl.md)
        "cnn_width": 8,
        "balance": "objects",
        "dilate": 10,
        "mask_weight": 1.0,
        "fg_fraction": 0.8,
        "field_cube": 0.0,
        "report_every": 300,
        "report_geometry": 4,
        # comp.+field: a 16^3 grid of 16 features (the paper's: 40^3 of 32), cheap enough to
        # encode in the PPO loop on one core (docs/speed.md, bench_models.py)
        "grid": 16,
        "field_features": 16,
        "checkpoints": (1, 2, 4, 6),
        # each env's step budget: what its study's training minutes on one core bought
        # (docs/representation.md); CURL's steps are cheaper, so its budget is the NeRF's
        # core-minutes in CURL steps (docs/rl.md)
        "door": {**_CPU_DOOR, "decoder=curl": {"epochs": 50, "steps": 30000, "report_every": 3000}},
        # door-parts: 8 scenes a step, which make more steps a minute than 12 (docs/speed.md)
        "door-parts": {**_CPU_DOOR, "batch": 8},
        "push": {"epochs": 4, "checkpoints": (1, 2, 4), "steps": 2800},
        # mug: the door's posed tri-plane field and lr decay; CURL: the width-8 NeRF's
        # core-minutes (docs/rl.md)
        "mug": {
            "field": "triplane",
            "width": 64,
            "lr_final": 0.1,
            "epochs": 16,
            "checkpoints": (4, 8, 16),
            "pose": True,
            "steps": 4500,
            "decoder=curl": {"epochs": 140, "steps": 42000, "report_every": 4200},
        },
    },
    # the defaults are the paper's; this adds what only the authors' code says: its mask dilation
    # (29 px at 180 px) at the resolution the paper collect renders
    "paper": {
        "pool": "flatten",
        "enc_res": 0,
        "hidden": 128,
        "width": 300,
        "depth": 3,
        "freqs": 0,
        "embed": 64,
        "sigma_bias": 0.0,
        "rgb_bias": 0.0,
        "mug": {"dilate": 29},
        "push": {"dilate": 24},
        "door": {"dilate": 24},
        "door-parts": {"dilate": 24},
    },
}


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Train on inputs['data']; write checkpoints, loss curve, grids and the report."""
    from nerfrl.models.data import load
    from nerfrl.models.train import train

    metrics = train(cfg, load(Path(inputs["data"]), cfg.loader, cfg.cache_mb), out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics
