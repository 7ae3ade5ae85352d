"""ResNet-18 (He et al. 2016) in plain torch: torchvision is not a dependency of nerfrl."""

from __future__ import annotations

import torch
from torch import nn


def norm_layer(kind: str, channels: int) -> nn.Module:
    """BatchNorm (the standard ResNet) or GroupNorm(32) (same parameters; a latent then does not
    depend on the other images of the batch, and train and eval mode compute the same thing)."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(32, channels)
    raise ValueError(f"unknown norm {kind!r}; valid: batch, group")


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int, norm: str = "batch") -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = norm_layer(norm, c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = norm_layer(norm, c_out)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), norm_layer(norm, c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.down(x))


class ResNet18(nn.Module):
    """Standard ResNet-18; `classes=None` drops the fc head and returns the 512-d pooled feature.

    x: [B, 3, H, W] -> [B, 512] (or [B, classes]).
    """

    feature_dim = 512

    def __init__(
        self, classes: int | None = None, in_channels: int = 3, norm: str = "batch"
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = norm_layer(norm, 64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths = (64, 128, 256, 512)
        layers: list[nn.Module] = []
        c_in = 64
        for i, c in enumerate(widths):
            stride = 1 if i == 0 else 2
            blocks = (BasicBlock(c_in, c, stride, norm), BasicBlock(c, c, 1, norm))
            layers.append(nn.Sequential(*blocks))
            c_in = c
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.fc: nn.Module = nn.Identity() if classes is None else nn.Linear(512, classes)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(torch.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(nn.functional.adaptive_avg_pool2d(x, 1), 1))
