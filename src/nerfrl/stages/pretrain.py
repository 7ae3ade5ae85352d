"""Stage `pretrain`: learn an encoder on a collected dataset (every encoder row of Table 1).

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from nerfrl.errors import check_fields
from nerfrl.names import BALANCES, CONDITIONS, FIELDS, LOADERS, MERGES

VERSION = 11  # bumped whenever one config would now build a different artifact
INPUTS: dict[str, str] = {"data": "collect"}
SUMMARY: tuple[str, ...] = ("encoder", "decoder", "epochs", "rays", "samples")


@dataclass(frozen=True)
class Config:
    """Defaults are the paper's settings (Sec. 4, App. B) where it states them."""

    encoder: str = "image"  # image (a CNN per masked view) | field (a 3D grid of pixel features)
    decoder: str = "comp-nerf"  # comp-nerf global-nerf comp-conv global-conv curl multi-curl
    epochs: int = 100  # passes over the training split (0: keep the untrained encoder)
    batch: int = 3  # scenes per step (paper: 3, one random view each for NeRF decoders)
    lr: float = 1e-4  # Adam learning rate
    rays: int = 1024  # rays per scene per step
    samples: int = 100  # stratified samples per ray inside the workspace box
    fg_fraction: float = 1.0  # share of rays from the dilated union mask (paper: only those)
    dilate: int = 2  # mask dilation radius in pixels
    latent: int = 64  # k per object (global: 64 * m)
    field: str = "mlp"  # NeRF field: mlp (the paper's) | triplane (z -> three feature planes)
    plane_res: int = 32  # triplane: each plane's side in cells (a power of two)
    plane_channels: int = 16  # triplane: feature channels per plane
    pose: bool = False  # each object's latent places its field: points read in a rigid frame of z
    width: int = 256  # NeRF MLP width (triplane: its point MLP's)
    depth: int = 8  # NeRF MLP layers (mlp field)
    freqs: int = 6  # positional-encoding frequencies (0: x itself, the authors' field)
    embed: int = 0  # NeRF: x -> Linear(embed) + ReLU before it meets z (0: none; authors: 64)
    grid: int = 40  # field encoder grid points per axis
    field_features: int = 32  # field encoder: 2D feature channels sampled at each grid point
    field_cube: float = 0.5  # side (m) of the grid's cube at the workspace centre; 0: workspace
    enc_res: int = 32  # ResNet-18 input resolution of the image encoder
    norm: str = "batch"  # image encoder CNN normalisation: batch | group | none
    cnn: str = "resnet18"  # image encoder backbone: resnet18 | convnet
    cnn_width: int = 32  # convnet: first layer's channels (then 2x, 4x, 4x); cost ~ its square
    pool: str = "mean"  # image encoder CNN map -> feature: mean (global pooling) | flatten
    hidden: int = 256  # image encoder per-view feature width (the authors': 128)
    merge: str = "mean"  # image encoder: views -> object by mean (the paper's) | concat (by view)
    condition: str = "input"  # z in the NeRF MLP: input (first layer) | every (layer) | film
    sigma_bias: float = -3.0  # NeRF density output bias at initialisation
    rgb_bias: float = -3.0  # NeRF colour output bias at initialisation (sigmoid: 0.05)
    balance: str = "pixels"  # region rays: pixels (by area) | objects (equal per object) | edges
    # (objects + the target's edges) | colours (objects, half by inverse colour frequency)
    mask_weight: float = 0.0  # weight of the per-object silhouette loss (paper: none)
    warmup: int = 0  # steps of linear learning-rate warm-up
    lr_final: float = 1.0  # learning rate at the end as a fraction of lr (exponential decay)
    ema: float = 0.0  # decay of the weight average that reports and checkpoints use (0: none)
    steps: int = 0  # stop after this many optimiser steps (0: all epochs); the lr decay ends there
    max_minutes: float = 0.0  # guard: fail, keeping no artifact, past this many training minutes
    curl_view: int = 0  # the single view CURL encodes
    checkpoints: tuple[int, ...] = (10, 30, 100)  # kept epochs (those <= epochs) and the last
    val_fraction: float = 0.1  # episodes held out for validation
    val_samples: int = 48  # held-out samples of the report, one per held-out episode if it can
    report_every: int = 0  # steps between representation reports (0: kept epochs only)
    report_geometry: int = 0  # held-out samples each report meshes against the true geometry
    amp: bool = True  # bf16/fp16 autocast (CUDA only)
    seed: int = 0  # initialisation, batches, rays and the train/val split
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)
    loader: str = "auto"  # memory | stream (Zarr) | auto: memory if it fits in half the free RAM
    cache_mb: float = 1024.0  # streaming: decompressed chunks kept in memory (not part of the id)

    def __post_init__(self) -> None:
        from nerfrl.models import validate

        check_fields(
            self,
            positive=(
                "batch",
                "lr",
                "lr_final",
                "rays",
                "samples",
                "latent",
                "width",
                "depth",
                "hidden",
                "val_samples",
                "checkpoints",
                "grid",
                "field_features",
                "plane_channels",
            ),
            nonnegative=(
                "epochs",
                "dilate",
                "freqs",
                "embed",
                "field_cube",
                "enc_res",
                "mask_weight",
                "warmup",
                "steps",
                "max_minutes",
                "curl_view",
                "report_every",
                "report_geometry",
                "seed",
                "cache_mb",
            ),
            fraction=("fg_fraction", "val_fraction", "ema"),
            choices={
                "cnn": ("resnet18", "convnet"),
                "cnn_width": (8, 16, 32, 64),
                "pool": ("mean", "flatten"),
                "condition": CONDITIONS,
                "balance": BALANCES,
                "merge": MERGES,
                "field": FIELDS,
                "plane_res": (8, 16, 32, 64, 128),
                "loader": LOADERS,
            },
        )
        validate(self.encoder, self.decoder, self.norm)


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
        # width 8: door PPO 0.93, 0.97 at 61,440 (width 32: 0.43, 0.80), probes 0.70 (0.65),
        # +4.20 dB (+5.10); PPO at 0.56-0.70 of keypoint PPO (width 32: 0.35; docs/speed.md)
        "cnn_width": 8,
        "balance": "objects",
        "dilate": 10,
        "mask_weight": 1.0,
        "fg_fraction": 0.8,
        "field_cube": 0.0,
        "report_every": 300,
        "report_geometry": 4,
        # comp.+field: a 16^3 grid of 16 features, 4.9 ms per observation on one core (the
        # paper's 40^3 of 32: 137 ms; bench_models.py)
        "grid": 16,
        "field_features": 16,
        "checkpoints": (1, 2, 4, 6),
        # each budget: the study's minutes at the steps/s it assumes (docs/speed.md)
        # door: 15 minutes of one core at ~3.3 steps/s (width 8); CURL makes 32 steps/s
        # there, so the NeRF's core-minutes are ten times the steps
        "door": {**_CPU_DOOR, "decoder=curl": {"epochs": 50, "steps": 30000, "report_every": 3000}},
        # door-parts: 8 scenes a step, 1.7x the steps a minute of 12 (docs/representation.md)
        "door-parts": {**_CPU_DOOR, "batch": 8},
        # push: 45 minutes at ~1.0 steps/s
        "push": {"epochs": 4, "checkpoints": (1, 2, 4), "steps": 2800},
        # mug: the door's posed tri-plane field and lr decay; 45 minutes at ~1.7 steps/s;
        # CURL: the width-8 NeRF's 17.6 minutes (42,000 steps: 16.6 minutes on one core)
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
