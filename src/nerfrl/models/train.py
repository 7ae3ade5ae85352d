"""The pretraining loop: epochs over the training split, checkpoints, validation, figures."""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from nerfrl.errors import ConfigError, UserError, check_device
from nerfrl.models import (
    AutoEncoder,
    ModelConfig,
    build_model,
    encoder_kwargs,
    stored_encoder_kwargs,
)
from nerfrl.models.averaging import move_toward
from nerfrl.models.data import Batch, Dataset, epoch_batches, prefetch, split, to_batch

# Decoder fields older pretrain artifacts predate, with the values those artifacts were built
# with (the pretrain version that added them on each line). Encoders are rebuilt from the
# constructor arguments stored in model.json, so their fields need no defaults here.
OLDER_DEFAULTS: dict[str, Any] = {
    "condition": "input",
    "sigma_bias": -3.0,
    "rgb_bias": -3.0,
    "balance": "pixels",
    "mask_weight": 0.0,
    "embed": 0,  # version 3
    "field": "mlp",
    "plane_res": 32,
    "plane_channels": 16,  # version 5
    "pose": False,  # version 6
}


def stretched_pose_frame(saved: dict[str, Any]) -> bool:
    """Whether a posed artifact's field reads points in the frame stretched over the box, from
    its config.json: version 9 names its `pose_frame`; versions 6-8 predate the field and read
    the unstretched frame; from version 10 the Config has neither `pose_frame` nor
    `hierarchical` (which every earlier config.json holds), and the frame is stretched."""
    if "pose_frame" in saved:
        return saved["pose_frame"] == "box"
    return "hierarchical" not in saved


# The report's numbers shown in progress lines and repeated for the untrained encoder.
HEADLINE = (
    "psnr_region",
    "psnr_full",
    "psnr_region_gain",
    "val_accuracy",
    "linear_r2_mean",
    "knn_r2_mean",
    "mlp_r2_mean",
    "iou_mean",
)


def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available, else cpu; a device this machine lacks is a ConfigError."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    check_device(device)
    return torch.device(device)


def set_threads() -> None:
    """Never more threads than the cores this process may run on (nor than already set: on a
    busy shared machine one thread is often faster than two spinning OpenMP workers)."""
    torch.set_num_threads(max(1, min(len(os.sched_getaffinity(0)), torch.get_num_threads())))


def checkpoint_epochs(wanted: tuple[int, ...], epochs: int) -> list[int]:
    """The requested epochs that will be reached, plus the last one."""
    return sorted({e for e in wanted if 0 < e <= epochs} | {epochs})


@torch.no_grad()
def evaluate(model: AutoEncoder, batch: Batch) -> tuple[dict[str, float], dict[str, Tensor]]:
    """Grid images for reconstructing decoders (the composed scene and each object alone);
    the validation InfoNCE loss and top-1 accuracy for contrastive ones."""
    model.eval()
    dec = model.decoder
    try:
        if not dec.reconstructs:
            _, metrics = model.loss(batch)
            return {f"val_{k}": v for k, v in metrics.items()}, {}
        z = model.encoder(batch.images, batch.masks, batch.cameras)
        images = {"recon": dec.reconstruct(z, batch.cameras).float().clamp(0, 1)}
        if dec.renders_objects and z.shape[1] > 1:
            images["objects"] = dec.render_objects(z, batch.cameras).float().clamp(0, 1)
        return {}, images
    finally:
        model.train()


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


class TrainingTimeout(UserError):
    """A run outlasted its --max-minutes guard: it fails rather than keep a shortened result."""


def planned_steps(epochs: int, per_epoch: int, steps: int) -> int:
    """The optimiser steps a run will take: every epoch's, or `steps` when that comes first."""
    return min(epochs * per_epoch, steps) if steps > 0 else epochs * per_epoch


def lr_at(cfg: Any, step: int, progress: float = 0.0) -> float:
    """Linear warm-up over `cfg.warmup` steps, then an exponential decay to `cfg.lr_final` x lr
    at the end of training (`progress` 0 -> 1; nerf-pytorch decays to 0.1x)."""
    warm = min(1.0, (step + 1) / cfg.warmup) if cfg.warmup > 0 else 1.0
    return cfg.lr * warm * cfg.lr_final ** min(1.0, progress)


class WeightAverage:
    """An exponential moving average of a model's weights (Polyak averaging), the copy that
    reports, grids and checkpoints use: at lr 1e-3 the held-out PSNR of the raw weights moves by
    up to a dB between steps a few apart. decay <= 0: the model itself. Until 1 / (1 - decay)
    updates it is the plain mean of the weights so far (decay 1 - 1 / t), so it never leans on
    the initialisation."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        import copy

        self.decay, self.updates = decay, 0
        self.model = copy.deepcopy(model).requires_grad_(False) if decay > 0 else model

    def update(self, model: torch.nn.Module) -> None:
        """Move the average toward `model`'s weights (buffers are copied)."""
        if self.model is model:
            return
        self.updates += 1
        move_toward(self.model, model, 1 - min(self.decay, 1 - 1 / self.updates))


def train(cfg: Any, ds: Dataset, out_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Train the encoder/decoder of `cfg` (a pretrain Config) on `ds`, writing into out_dir:
    checkpoints/epoch_XXXX.pt + index.json, model.json, loss.csv/json/png, grids/epoch_XXXX.png,
    report.json/quality.png (the representation report at epoch 0, every `report_every` steps
    and every kept epoch). epochs=0 keeps the untrained encoder as the only checkpoint;
    steps > 0 stops after that many optimiser steps, keeping the epoch it stopped in. Nothing
    here reads the clock to decide what to compute, so one config gives one set of weights;
    max_minutes > 0 only aborts (TrainingTimeout, no artifact) a run that outlasts it.
    """
    from nerfrl.models.report import Reporter

    mcfg: ModelConfig = cfg
    t0 = time.perf_counter()
    set_threads()
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train_idx, val_idx = split(ds.episode, cfg.val_fraction, cfg.seed)
    model = build_model(mcfg, ds.spec).to(device)
    average = WeightAverage(model, cfg.ema)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    amp = device.type == "cuda" and cfg.amp
    dtype = torch.bfloat16 if amp and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp and dtype == torch.float16)
    reporter = Reporter(
        ds,
        train_idx,
        val_idx,
        samples=cfg.val_samples,
        seed=cfg.seed,
        geometry=cfg.report_geometry if model.decoder.has_field else 0,
    )
    grid_batch = to_batch(ds, reporter.pick[:3], device)
    ckpt_dir, grid_dir = out_dir / "checkpoints", out_dir / "grids"
    ckpt_dir.mkdir(parents=True)
    grid_dir.mkdir()
    model_json = {
        "encoder": cfg.encoder,
        "decoder": cfg.decoder,
        "encoder_kwargs": encoder_kwargs(mcfg, ds.spec),
        "spec": {**ds.spec.__dict__},
    }
    (out_dir / "model.json").write_text(json.dumps(model_json, indent=1))
    (out_dir / "config.json").write_text(json.dumps(asdict(cfg), indent=1))
    wanted = checkpoint_epochs(tuple(cfg.checkpoints), cfg.epochs)
    log: list[tuple[int, int, float]] = []
    evals: dict[int, dict[str, float]] = {}
    rows: list[dict[str, float]] = []
    step, train_s = 0, 0.0

    def report(epoch: float) -> dict[str, float]:
        row = {
            "step": step,
            "epoch": epoch,
            "train_minutes": train_s / 60,
            **reporter(average.model, device),
        }
        if not model.decoder.reconstructs:
            row |= evaluate(average.model, to_batch(ds, reporter.pick, device))[0]
            row["val_chance"] = 1 / len(reporter.pick)  # top-1 of one positive among the batch
        rows.append(row)
        (out_dir / "report.json").write_text(json.dumps(rows, indent=1))
        if progress:
            shown = ", ".join(f"{k} {row[k]:.3g}" for k in HEADLINE if k in row)
            sys.stderr.write(f"report: step {step}, {row['train_minutes']:.1f} min: {shown}\n")
        return row

    def keep(epoch: int, row: dict[str, float]) -> None:
        evals[epoch] = row
        torch.save(
            {"model": average.model.state_dict(), "epoch": epoch, "metrics": row},
            ckpt_dir / f"epoch_{epoch:04d}.pt",
        )
        images = evaluate(average.model, grid_batch)[1]
        save_grid(grid_dir / f"epoch_{epoch:04d}.png", grid_batch, images)

    def budget_spent() -> bool:
        return 0 < cfg.steps <= step

    untrained = report(0)
    if cfg.epochs == 0:
        keep(0, untrained)
    from nerfrl.progress import progress_bar

    with progress_bar(disable=not progress, transient=True) as bar:
        per_epoch = -(-len(train_idx) // cfg.batch)
        total = planned_steps(cfg.epochs, per_epoch, cfg.steps)
        task = bar.add_task(f"pretrain {cfg.encoder}+{cfg.decoder}", total=total)
        for epoch in range(1, cfg.epochs + 1):
            batches = [
                idx
                for idx in epoch_batches(train_idx, cfg.batch, rng)
                if len(idx) > 1 or model.decoder.reconstructs
            ]  # InfoNCE needs negatives
            for _, batch in prefetch(batches, lambda idx: to_batch(ds, idx)):
                t_step = time.perf_counter()
                for group in opt.param_groups:
                    group["lr"] = lr_at(cfg, step, step / max(1, total))
                batch = batch.to(device)
                with torch.autocast(device.type, dtype=dtype, enabled=amp):
                    loss, _ = model.loss(batch)
                opt.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()
                model.decoder.after_step(model.encoder)
                average.update(model)
                step += 1
                train_s += time.perf_counter() - t_step
                log.append((step, epoch, float(loss.detach())))
                bar.advance(task)
                if cfg.report_every > 0 and step % cfg.report_every == 0:
                    report(step / per_epoch)
                if cfg.max_minutes > 0 and train_s > 60 * cfg.max_minutes:
                    raise TrainingTimeout(
                        f"pretrain passed --max-minutes {cfg.max_minutes:g} at "
                        f"step {step} of {total}; no artifact was written"
                    )
                if budget_spent():
                    break
            if epoch in wanted or budget_spent():
                keep(epoch, report(epoch) if rows[-1]["step"] != step else rows[-1])
            if budget_spent():
                break
    key, sign = ("psnr_region", 1.0) if model.decoder.reconstructs else ("val_infonce", -1.0)
    if key not in untrained:  # no held-out reconstructions (contrastive) nor probes
        key, sign = "step", 1.0
    best = max(evals, key=lambda e: sign * evals[e][key])
    last = max(evals)
    index = {
        "epochs": sorted(evals),
        "best": best,
        "last": last,
        "metric": key,
        "values": {str(e): evals[e] for e in sorted(evals)},
    }
    (ckpt_dir / "index.json").write_text(json.dumps(index, indent=1))
    plot_quality(out_dir / "quality.png", rows)
    with open(out_dir / "loss.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "epoch", "loss"])
        w.writerows(log)
    (out_dir / "loss.json").write_text(
        json.dumps({"step": [s for s, _, _ in log], "loss": [x for _, _, x in log]})
    )
    if log:
        plot_loss(out_dir / "loss.png", [s for s, _, _ in log], [x for _, _, x in log])
    final = evals[last]
    return {
        "final_loss": float(np.mean([x for *_, x in log[-10:]])) if log else float("nan"),
        "first_loss": log[0][2] if log else float("nan"),
        "steps": step,
        "train_minutes": train_s / 60,
        "seconds": time.perf_counter() - t0,
        "best_epoch": best,
        "train_samples": len(train_idx),
        "val_samples": len(val_idx),
        "val_episodes": len(np.unique(ds.episode[val_idx])),
        "loader": "stream" if ds.streamed else "memory",
        **(
            {
                "cache_peak_mb": ds.cache.peak_bytes / 2**20,
                "cache_hit_rate": ds.cache.hits / max(1, ds.cache.hits + ds.cache.misses),
            }
            if ds.cache
            else {}
        ),
        **{k: float(v) for k, v in final.items() if k not in ("step", "epoch")},
        **{f"untrained_{k}": untrained[k] for k in HEADLINE if k in untrained},
    }


def checkpoint_epoch(pretrain_dir: Path, which: str) -> int:
    """The epoch of checkpoint `which` ('best', 'last' or a kept epoch) of a pretrain artifact."""
    index = json.loads((pretrain_dir / "checkpoints" / "index.json").read_text())
    if which in ("best", "last"):
        return int(index[which])
    if which.isdigit() and int(which) in index["epochs"]:
        return int(which)
    raise ConfigError(f"checkpoint {which!r} not found; valid: best, last, {index['epochs']}")


def load_checkpoint(pretrain_dir: Path, which: str = "best") -> tuple[AutoEncoder, dict, int]:
    """Rebuild the model of a pretrain artifact and load checkpoint `which`
    ('best', 'last' or an epoch number). -> (model in eval mode on cpu, model.json, epoch)."""
    from nerfrl.models.data import DataSpec

    info = json.loads((pretrain_dir / "model.json").read_text())
    epoch = checkpoint_epoch(pretrain_dir, which)
    spec = DataSpec(
        **{
            **info["spec"],
            "objects": tuple(info["spec"]["objects"]),
            "res": tuple(info["spec"]["res"]),
        }
    )
    saved = json.loads((pretrain_dir / "config.json").read_text())
    cfg = SimpleNamespace(**{**OLDER_DEFAULTS, **saved})
    encoder_kw = stored_encoder_kwargs(info["encoder"], info["encoder_kwargs"])
    model = build_model(cfg, spec, encoder_kw)  # type: ignore[arg-type]
    if cfg.pose and not stretched_pose_frame(saved):
        model.decoder.field.stretch = False
    state = torch.load(pretrain_dir / "checkpoints" / f"epoch_{epoch:04d}.pt", map_location="cpu")
    model.load_state_dict(state["model"])
    return model.eval(), info, epoch
