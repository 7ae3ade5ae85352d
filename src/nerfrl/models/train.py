"""The pretraining loop: epochs over the training split, checkpoints, validation reports."""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nerfrl.errors import UserError
from nerfrl.models.board import PretrainBoard
from nerfrl.models.build import AutoEncoder, build_model, encoder_kwargs
from nerfrl.models.config import TrainConfig
from nerfrl.models.data import Batch, Dataset, epoch_batches, prefetch, split, to_batch
from nerfrl.models.device import resolve_device, set_threads
from nerfrl.models.figures import plot_loss, plot_quality, save_grid
from nerfrl.models.schedule import WeightAverage, lr_at, planned_steps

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


class TrainingTimeout(UserError):
    """A run outlasted its --max-minutes guard: it fails rather than keep a shortened result."""


def train(cfg: TrainConfig, ds: Dataset, out_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Train the encoder/decoder of `cfg` on `ds`, writing into out_dir:
    checkpoints/epoch_XXXX.pt + index.json, model.json, loss.csv/json/png, grids/epoch_XXXX.png,
    report.json/quality.png (the representation report at epoch 0, every `report_every` steps
    and every kept epoch). epochs=0 keeps the untrained encoder as the only checkpoint;
    steps > 0 stops after that many optimiser steps, keeping the epoch it stopped in. Nothing
    here reads the clock to decide what to compute, so one config gives one set of weights;
    max_minutes > 0 only aborts (TrainingTimeout, no artifact) a run that outlasts it.
    """
    from nerfrl.models.report import Reporter

    t0 = time.perf_counter()
    set_threads()
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train_idx, val_idx = split(ds.episode, cfg.val_fraction, cfg.seed)
    model = build_model(cfg, ds.spec).to(device)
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
        "encoder_kwargs": encoder_kwargs(cfg, ds.spec),
        "spec": {**ds.spec.__dict__},
    }
    (out_dir / "model.json").write_text(json.dumps(model_json, indent=1))
    (out_dir / "config.json").write_text(json.dumps(asdict(cfg), indent=1))
    board = PretrainBoard(out_dir)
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
        board.report(step, row)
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
        board.grid(step, epoch, grid_dir / f"epoch_{epoch:04d}.png")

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
                    loss, terms = model.loss(batch)
                opt.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()
                model.decoder.after_step(model.encoder)
                average.update(model)
                step += 1
                train_s += time.perf_counter() - t_step
                log.append((step, epoch, float(loss.detach())))
                board.step(step, log[-1][2], terms, opt.param_groups[0]["lr"], step / train_s)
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
    board.close()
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
