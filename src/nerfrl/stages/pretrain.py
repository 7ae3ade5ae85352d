"""Stage `pretrain`: learn an encoder on a collected dataset (every encoder row of Table 1).

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from nerfrl.errors import check_fields
from nerfrl.names import BALANCES, CONDITIONS, FIELDS, LOADERS, MERGES, POSE_FRAMES

# 9: --pose-frame box; 8: --merge; 7: --keypoints, --loss-views, --lr-final; 6: --pose;
# 5: --field; 4: error shares, --report-geometry; 3: the report
VERSION = 9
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
    loss_views: int = 1  # views per scene the NeRF loss draws its rays from (paper: 1)
    samples: int = 100  # stratified samples per ray inside the workspace box
    hierarchical: bool = False  # paper: no hierarchical sampling
    importance: int = 0  # extra hierarchical samples (0: as many as `samples`)
    fg_fraction: float = 1.0  # share of rays from the dilated union mask (paper: only those)
    dilate: int = 2  # mask dilation radius in pixels
    latent: int = 64  # k per object (global: 64 * m)
    field: str = "mlp"  # NeRF field: mlp (the paper's) | triplane (z -> three feature planes)
    plane_res: int = 32  # triplane: each plane's side in cells (a power of two)
    plane_channels: int = 16  # triplane: feature channels per plane
    pose: bool = False  # each object's latent places its field: points read in a rigid frame of z
    pose_frame: str = "box"  # pose: the frame over the whole box | iso (largest half-extent only)
    width: int = 256  # NeRF MLP width (triplane: its point MLP's)
    depth: int = 8  # NeRF MLP layers (mlp field)
    freqs: int = 6  # positional-encoding frequencies (0: x itself, the authors' field)
    embed: int = 0  # NeRF: x -> Linear(embed) + ReLU before it meets z (0: none; authors: 64)
    grid: int = 40  # field encoder grid points per axis
    field_cube: float = 0.5  # side (m) of the grid's cube at the workspace centre; 0: workspace
    enc_res: int = 32  # ResNet-18 input resolution of the image encoder
    norm: str = "batch"  # image encoder CNN normalisation: batch | group | none
    cnn: str = "resnet18"  # image encoder backbone: resnet18 | convnet
    pool: str = "mean"  # image encoder CNN map -> feature: mean (global pooling) | flatten
    hidden: int = 256  # image encoder per-view feature width (the authors': 128)
    ray_inputs: bool = False  # image encoder: each masked pixel also gets its world ray (6 ch.)
    keypoints: int = 0  # image encoder: spatial-softmax keypoints per view (stride-4 map; 0: none)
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
    minutes: float = 0.0  # stop after this much training time (0: none; machine-dependent)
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
            positive=("batch", "lr", "lr_final", "rays", "loss_views", "samples", "latent",
                      "width", "depth", "hidden", "val_samples", "checkpoints", "grid",
                      "plane_channels"),
            nonnegative=("epochs", "importance", "dilate", "freqs", "embed", "field_cube",
                         "enc_res", "keypoints", "mask_weight", "warmup", "minutes", "curl_view",
                         "report_every", "report_geometry", "seed", "cache_mb"),
            fraction=("fg_fraction", "val_fraction", "ema"),
            choices={"cnn": ("resnet18", "convnet"), "pool": ("mean", "flatten"),
                     "condition": CONDITIONS, "balance": BALANCES, "merge": MERGES, "field": FIELDS,
                     "pose_frame": POSE_FRAMES, "plane_res": (8, 16, 32, 64, 128),
                     "loader": LOADERS},
        )  # fmt: skip
        validate(self.encoder, self.decoder, self.norm)


# tiny: a smoke test in minutes. cpu: what learns fastest on a 2-core CPU, measured (README,
# "Making NeRF supervision learn"): a strided CNN on the full-resolution masked views with its
# map flattened, the views concatenated (not averaged), GroupNorm, z in every layer of a small
# field, each object's rays balanced, a silhouette term, lr 1e-3 with warm-up, reports and
# checkpoints on the weights' average.
# paper: the authors' architecture and loss region.
PRESETS: dict[str, dict[str, object]] = {
    "tiny": {"epochs": 3, "rays": 64, "samples": 16, "width": 64, "depth": 3, "grid": 8,
             "field_cube": 0.0, "fg_fraction": 0.8, "lr": 1e-3, "val_samples": 8,
             "checkpoints": (1, 2)},
    "cpu": {"epochs": 6, "batch": 12, "lr": 1e-3, "warmup": 200, "ema": 0.99, "rays": 64,
            "samples": 32, "width": 128, "depth": 4, "freqs": 4, "condition": "every",
            "rgb_bias": 0.0, "cnn": "convnet", "pool": "flatten", "enc_res": 0, "norm": "group",
            "merge": "concat",
            "balance": "objects", "dilate": 10, "mask_weight": 1.0, "fg_fraction": 0.8,
            "field_cube": 0.0, "grid": 16, "report_every": 300, "report_geometry": 4,
            "checkpoints": (1, 2, 4, 6),
            # for collect's cpu sizes (door, push: 8000; mug: 4000) these epochs outlast the
            # README's runs, which stop at --minutes 28 (door) and 45 (push, mug)
            # door: the tri-plane field, +0.4 dB over the MLP field at 28 minutes, and 128 rays
            # a scene with the learning rate decayed to a tenth (README)
            # door: the door read in the frame its latent names too (+0.1 dB at equal steps from
            # step 1800, the end-effector a sharp sphere where it is; README)
            "door": {"field": "triplane", "width": 64, "rays": 128, "lr_final": 0.1, "pose": True},
            "push": {"epochs": 4, "checkpoints": (1, 2, 4)},
            # mug: the door's tri-plane field and learning-rate decay (+5.5 dB in 45 minutes of
            # one core against the MLP field's +4.75), the mug read in the frame its latent
            # names (+6.1 and +6.7 on two days; README)
            "mug": {"field": "triplane", "width": 64, "lr_final": 0.1, "epochs": 16,
                    "checkpoints": (4, 8, 16), "pose": True}},
    # the defaults are the paper's; this adds what only the authors' code says
    "paper": {"pool": "flatten", "enc_res": 0, "hidden": 128, "width": 300, "depth": 3,
              "freqs": 0, "embed": 64, "sigma_bias": 0.0, "rgb_bias": 0.0,
              # the authors' 29 px at 180 px, at the resolution the paper collect renders
              "mug": {"dilate": 29}, "push": {"dilate": 24}, "door": {"dilate": 24}},
}  # fmt: skip
for _entries in PRESETS.values():  # door-parts is door's scene with one more object
    if "door" in _entries:
        _entries["door-parts"] = _entries["door"]
# door-parts: 8 scenes a step, not 12 (1.7x the steps a minute on one core here; +8.5 dB in 28
# minutes where 12 scenes made +3.4 on the same seed; README)
PRESETS["cpu"]["door-parts"] = {**PRESETS["cpu"]["door"], "batch": 8}


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Train on inputs['data']; write checkpoints, loss curve, grids and the report."""
    from nerfrl.models.data import load
    from nerfrl.models.train import train

    metrics = train(cfg, load(Path(inputs["data"]), cfg.loader, cfg.cache_mb), out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics
