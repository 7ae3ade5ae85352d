"""A four-layer strided CNN: the `cpu` preset's image backbone, far cheaper than ResNet-18
(docs/speed.md)."""

from __future__ import annotations

import torch
from torch import nn

from nerfrl.models.encoders.resnet import norm_layer


def conv_out(size: int, kernel: int, stride: int, pad: int) -> int:
    """Output length of a convolution along one axis."""
    return (size + 2 * pad - kernel) // stride + 1


def widths(width: int) -> tuple[int, int, int, int]:
    """The four layers' channels for a first layer of `width`: (w, 2w, 4w, 4w)."""
    return width, 2 * width, 4 * width, 4 * width


class ConvNet(nn.Module):
    """4x4 stride-2 convolutions (`width` = 32: 32, 64, 128, 128 channels) with ReLU: a 64x64
    view becomes a 4x4 map whose cells still say where in the image an object is. The arithmetic
    grows with width squared (docs/speed.md times each width). `norm`: batch | group | none.

    x: [B, 3, H, W] -> [B, 4 width, H/16, W/16].
    """

    def __init__(self, norm: str = "none", in_channels: int = 3, width: int = 32) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = in_channels
        self.channels = widths(width)
        self.early_channels = self.channels[1]  # the stride-4 map `stages` also returns
        for i, c in enumerate(self.channels):
            if i == 2:
                self.split = len(layers)
            layers.append(nn.Conv2d(c_in, c, 4, 2, 1, bias=norm == "none"))
            if norm != "none":
                layers.append(norm_layer(norm, c))
            layers.append(nn.ReLU())
            c_in = c
        self.net = nn.Sequential(*layers)

    def map_size(self, h: int, w: int) -> tuple[int, int, int]:
        """(channels, rows, cols) of the output map for an h x w input."""
        for _ in self.channels:
            h, w = conv_out(h, 4, 2, 1), conv_out(w, 4, 2, 1)
        return self.channels[-1], h, w

    def stages(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the stride-4 map [B, 2 width, H/4, W/4], the last map). NCHW throughout: GroupNorm on
        channels-last maps costs more than the convolutions gain (docs/speed.md)."""
        early = self.net[: self.split](x.contiguous())
        return early, self.net[self.split :](early)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(x)[1]
