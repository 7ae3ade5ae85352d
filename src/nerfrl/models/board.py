"""TensorBoard event files of a pretrain run, written into its work folder while it trains (so
`tensorboard --logdir` shows it live) and kept in its artifact; runtime output, not in the id."""

from __future__ import annotations

from pathlib import Path

import numpy as np

EVENTS = "tensorboard"
"""The event folder inside an artifact (as ppo's)."""
LOSS_EVERY = 10
"""Optimiser steps between loss scalars: a point every few seconds on a CPU."""


class PretrainBoard:
    """Loss terms, learning rate and steps/s every LOSS_EVERY steps; every report's numbers
    (PSNR and its gain, probe R^2, IoU, ...) under report/; each kept epoch's reconstruction
    grid as an image."""

    def __init__(self, out_dir: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(out_dir / EVENTS))

    def step(self, step: int, loss: float, terms: dict[str, float], lr: float, rate: float) -> None:
        if step % LOSS_EVERY and step > 1:  # the first step too: a curve from the start
            return
        self.writer.add_scalar("train/loss", loss, step)
        for k, v in terms.items():
            self.writer.add_scalar(f"train/{k}", float(v), step)
        self.writer.add_scalar("train/lr", lr, step)
        self.writer.add_scalar("train/steps_per_s", rate, step)

    def report(self, step: int, row: dict[str, float]) -> None:
        for k, v in row.items():
            if isinstance(v, int | float) and np.isfinite(v) and k != "step":
                self.writer.add_scalar(f"report/{k}", float(v), step)
        self.writer.flush()

    def grid(self, step: int, epoch: int, png: Path) -> None:
        from PIL import Image

        image = np.asarray(Image.open(png).convert("RGB"))
        self.writer.add_image(f"reconstructions/epoch_{epoch:04d}", image, step, dataformats="HWC")
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
