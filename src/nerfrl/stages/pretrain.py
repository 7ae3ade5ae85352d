"""Stage `pretrain`: learn an encoder on a collected dataset (every encoder row of Table 1).

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

VERSION = 2  # 2: image encoder ResNet-18 with BatchNorm by default (was GroupNorm)
INPUTS: dict[str, str] = {"data": "collect"}
SUMMARY: tuple[str, ...] = ("encoder", "decoder", "epochs", "rays", "samples")


@dataclass(frozen=True)
class Config:
    """Defaults are the paper's settings (Sec. 4, App. B) where it states them."""

    encoder: str = "image"  # image | field
    decoder: str = "comp-nerf"  # comp-nerf global-nerf comp-conv global-conv curl multi-curl
    epochs: int = 100
    batch: int = 3  # scenes per step (paper: 3, one random view each for NeRF decoders)
    lr: float = 1e-4  # Adam
    rays: int = 1024  # rays per scene per step
    samples: int = 100  # stratified samples per ray inside the workspace box
    hierarchical: bool = False  # paper: no hierarchical sampling
    importance: int = 0  # extra hierarchical samples (0: as many as `samples`)
    fg_fraction: float = 1.0  # share of rays from the dilated union mask (paper: only those)
    dilate: int = 2  # mask dilation radius in pixels
    latent: int = 64  # k per object (global: 64 * m)
    width: int = 256  # NeRF MLP width
    depth: int = 8  # NeRF MLP layers
    freqs: int = 6  # positional-encoding frequencies
    grid: int = 40  # field encoder grid points per axis
    field_cube: float = 0.5  # side (m) of the grid's cube at the workspace centre; 0: workspace
    enc_res: int = 32  # ResNet-18 input resolution of the image encoder
    norm: str = "batch"  # ResNet-18 normalisation of the image encoder: batch | group
    curl_view: int = 0  # the single view CURL encodes
    checkpoints: tuple[int, ...] = (10, 30, 100)  # kept epochs (those <= epochs) and the last
    val_fraction: float = 0.1  # episodes held out for validation
    val_samples: int = 8  # validation samples rendered for PSNR and grids
    amp: bool = True  # bf16/fp16 autocast (CUDA only)
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)


PRESETS: dict[str, dict[str, object]] = {
    "tiny": {"epochs": 3, "rays": 64, "samples": 16, "width": 64, "depth": 3, "grid": 8,
             "enc_res": 32, "field_cube": 0.0, "fg_fraction": 0.8, "lr": 1e-3, "val_samples": 2,
             "checkpoints": (1, 2)},
    "paper": {"epochs": 100, "batch": 3, "lr": 1e-4, "samples": 100, "hierarchical": False,
              "fg_fraction": 1.0, "grid": 40, "field_cube": 0.5, "latent": 64,
              "checkpoints": (10, 30, 100)},
}  # fmt: skip


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Train on inputs['data']; write checkpoints, loss curve, grids and data_ref.json."""
    from nerfrl.models import validate
    from nerfrl.models.data import load
    from nerfrl.models.train import train

    validate(cfg.encoder, cfg.decoder, cfg.norm)
    data_dir = Path(inputs["data"]).resolve()
    (out_dir / "data_ref.json").write_text(json.dumps({"data": str(data_dir)}))
    metrics = train(cfg, load(data_dir), out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics
