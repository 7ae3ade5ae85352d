"""Moving one network's weights toward another's: CURL's momentum key encoder and the training
loop's weight average (`models.schedule.WeightAverage`) both do this."""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()
def move_toward(target: nn.Module, source: nn.Module, weight: float) -> None:
    """target's parameters <- lerp(target, source, weight); buffers are copied (BatchNorm's
    running statistics are averages already). The two modules have the same structure."""
    for pt, ps in zip(target.parameters(), source.parameters(), strict=True):
        pt.lerp_(ps.detach(), weight)
    for bt, bs in zip(target.buffers(), source.buffers(), strict=True):
        bt.copy_(bs)
