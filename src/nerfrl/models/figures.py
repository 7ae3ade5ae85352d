"""The pretraining figures: sample grids (targets, reconstructions, each object alone), the loss
curve and the time-to-quality plot of the representation report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from nerfrl.models.data import Batch


def save_grid(path: Path, batch: Batch, images: dict[str, Tensor]) -> None:
    """Rows per sample: input views (masked targets), reconstructions, each object alone."""
    rows = []
    for b in range(batch.images.shape[0]):
        rows.append(batch.target[b])
        if "recon" in images:
            rows.append(images["recon"][b])
        if "objects" in images:
            rows.extend(images["objects"][b])
    grid = torch.cat([torch.cat(list(r), 1) for r in rows], 0)  # [rows*H, V*W, 3]
    arr = (grid.cpu().numpy() * 255).round().clip(0, 255).astype(np.uint8)
    scale = max(1, 256 // arr.shape[1] * 2)
    Image.fromarray(arr).resize((arr.shape[1] * scale, arr.shape[0] * scale), Image.NEAREST).save(
        path
    )


def plot_loss(path: Path, steps: list[int], losses: list[float]) -> None:
    """Training loss against step (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, losses, lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.set_yscale("log" if min(losses) > 0 else "linear")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_quality(path: Path, rows: list[dict[str, float]]) -> None:
    """Time to quality: loss-region PSNR gain over the mean image (a contrastive objective: its
    held-out top-1 accuracy), each object's mean MLP probe R^2 (held-out episodes) and each
    object's share of the region's error against steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
    if "psnr_region_gain" in rows[0]:
        axes[0].plot(steps, [r["psnr_region_gain"] for r in rows], "o-", ms=3)
        axes[0].axhline(0, color="grey", lw=0.8, ls="--")
    axes[0].set(xlabel="step", ylabel="loss-region PSNR - mean image (dB)")
    if "val_accuracy" in rows[0]:
        axes[0].plot(steps, [r["val_accuracy"] for r in rows], "o-", ms=3)
        axes[0].axhline(rows[0]["val_chance"], color="grey", lw=0.8, ls="--")
        axes[0].set(ylabel="held-out top-1 accuracy (dashed: chance)", ylim=(0, 1))
    probe = "mlp" if any(k.startswith("mlp_") for k in rows[0]) else "linear"
    objects = sorted({k.split("_")[1] for k in rows[0] if k.startswith(f"{probe}_")} - {"r2"})
    for obj in objects:
        keys = [k for k in rows[0] if k.startswith(f"{probe}_{obj}_")]
        mean = [float(np.mean([max(r[k], -1.0) for k in keys])) for r in rows]
        names = ", ".join(k.split("_", 2)[2] for k in keys)
        axes[1].plot(steps, mean, "o-", ms=3, label=f"{obj} ({names})")
    axes[1].set(xlabel="step", ylabel=f"{probe} probe R^2, mean per object")
    axes[1].set_ylim(-1, 1)
    if objects:
        axes[1].legend(fontsize=7)
    shares = [k for k in rows[0] if k.startswith("error_share_")]
    for k in shares:
        axes[2].plot(steps, [r[k] for r in rows], "o-", ms=3, label=k[len("error_share_") :])
    ious = [k for k in rows[0] if k.startswith("iou_") and k != "iou_mean"]
    for k in ious:
        axes[2].plot(steps, [r[k] for r in rows], "s--", ms=3, label=f"IoU {k[4:]}")
    axes[2].set(xlabel="step", ylabel="share of the region's error; IoU")
    axes[2].set_ylim(0, 1)
    if shares or ious:
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
