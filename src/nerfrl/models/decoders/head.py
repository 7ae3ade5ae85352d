"""The output layer every field ends in: features -> (density, colour)."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F


class FieldHead(nn.Linear):
    """Linear(width, 4) whose biases set the field a training run starts from: density
    softplus(`sigma_bias`), colour sigmoid(`rgb_bias`). A Linear itself, so a field's state_dict
    keys stay those of a plain Linear in its place."""

    def __init__(self, width: int, sigma_bias: float, rgb_bias: float) -> None:
        super().__init__(width, 4)
        with torch.no_grad():
            self.bias.copy_(torch.tensor([sigma_bias, rgb_bias, rgb_bias, rgb_bias]))

    @staticmethod
    def activate(raw: Tensor) -> tuple[Tensor, Tensor]:
        """raw [..., 4] -> sigma [...] >= 0 (softplus), rgb [..., 3] in (0, 1) (sigmoid)."""
        return F.softplus(raw[..., 0]), torch.sigmoid(raw[..., 1:])
