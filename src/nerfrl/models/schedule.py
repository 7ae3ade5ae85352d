"""The optimisation's schedule: how many steps a run takes, the learning rate at each, and the
weight average that reports and checkpoints use."""

from __future__ import annotations

import copy

import torch

from nerfrl.models.averaging import move_toward
from nerfrl.models.config import OptimConfig


def planned_steps(epochs: int, per_epoch: int, steps: int) -> int:
    """The optimiser steps a run will take: every epoch's, or `steps` when that comes first."""
    return min(epochs * per_epoch, steps) if steps > 0 else epochs * per_epoch


def lr_at(cfg: OptimConfig, step: int, progress: float = 0.0) -> float:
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
        self.decay, self.updates = decay, 0
        self.model = copy.deepcopy(model).requires_grad_(False) if decay > 0 else model

    def update(self, model: torch.nn.Module) -> None:
        """Move the average toward `model`'s weights (buffers are copied)."""
        if self.model is model:
            return
        self.updates += 1
        move_toward(self.model, model, 1 - min(self.decay, 1 - 1 / self.updates))
