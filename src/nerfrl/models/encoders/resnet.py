"""ResNet-18 (He et al. 2016) in plain torch: torchvision is not a dependency of nerfrl."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval


def norm_layer(kind: str, channels: int) -> nn.Module:
    """BatchNorm (the standard ResNet) or GroupNorm(32) (same parameters; the output then does
    not depend on the other images of the batch in training, but see ImageEncoder), or none."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(min(32, channels), channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r}; valid: batch, group, none")


class Conv(nn.Conv2d):
    """nn.Conv2d that, without autograd, runs inputs no larger than its kernel as one dense matmul.

    At the encoder's 32 px the last stages see 2x2 and 1x1 maps, where a padded 3x3 convolution
    spends most of its time on zeros; the dense [C_in*H*W, C_out*H'*W'] matrix of the same linear
    map is faster on CPU (results agree to float rounding; docs/speed.md). The matrix is built
    from the weights on first use and rebuilt when they change (their version counter), so frozen
    encoders pay once and training never uses it.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._dense: dict[tuple[object, ...], tuple[torch.Tensor, torch.Tensor, torch.Size]] = {}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        kh, kw = self.kernel_size
        if torch.is_grad_enabled() or h * w > kh * kw:
            return super().forward(x)
        weight, bias = self.weight, self.bias
        key = (
            h,
            w,
            x.dtype,
            weight.device,
            weight.data_ptr(),
            weight._version,
            None if bias is None else bias._version,
        )
        if key not in self._dense:
            n = self.in_channels * h * w
            basis = torch.eye(n, dtype=x.dtype, device=x.device).reshape(n, -1, h, w)
            out = F.conv2d(basis, weight.to(x.dtype), None, self.stride, self.padding)
            offset = torch.zeros(out[0].numel(), dtype=x.dtype, device=x.device)
            if bias is not None:
                offset = bias.to(x.dtype).repeat_interleave(out[0, 0].numel())
            self._dense = {key: (out.reshape(n, -1), offset, out.shape[1:])}
        matrix, offset, shape = self._dense[key]
        return torch.addmm(offset, x.flatten(1), matrix).reshape(x.shape[0], *shape)


def fuse_batchnorm(module: nn.Module) -> None:
    """Fold every BatchNorm of the ResNets inside `module` into the convolution before it, in
    place. For inference only (eval statistics become conv weights): the same function with one
    pass over memory less per layer. GroupNorm layers, which depend on the input, stay."""
    pairs = [(m, "conv1", "bn1") for m in module.modules() if isinstance(m, ResNet18 | BasicBlock)]
    pairs += [(m, "conv2", "bn2") for m in module.modules() if isinstance(m, BasicBlock)]
    pairs += [
        (m.down, "0", "1")
        for m in module.modules()
        if isinstance(m, BasicBlock) and isinstance(m.down, nn.Sequential)
    ]
    for parent, conv, bn in pairs:
        norm = getattr(parent, bn)
        if isinstance(norm, nn.BatchNorm2d):
            fused = fuse_conv_bn_eval(getattr(parent, conv).eval(), norm.eval())
            setattr(parent, conv, fused)
            setattr(parent, bn, nn.Identity())


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int, norm: str = "batch") -> None:
        super().__init__()
        self.conv1 = Conv(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = norm_layer(norm, c_out)
        self.conv2 = Conv(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = norm_layer(norm, c_out)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(
                Conv(c_in, c_out, 1, stride, bias=False), norm_layer(norm, c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.down(x))


class ResNet18(nn.Module):
    """Standard ResNet-18; `classes=None` drops the fc head and returns the 512-d pooled feature,
    or with pool="none" the last stage's map (the authors flatten it: where an object sits in the
    image is kept, not averaged away).

    x: [B, 3, H, W] -> [B, 512] (or [B, classes]; or [B, 512, ~H/32, ~W/32]).
    """

    feature_dim = 512
    early_channels = 64  # layer 1's stride-4 map, which `stages` also returns

    def __init__(
        self,
        classes: int | None = None,
        in_channels: int = 3,
        norm: str = "batch",
        pool: str = "mean",
    ) -> None:
        super().__init__()
        self.pool = pool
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

    def stages(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(layer 1's stride-4 map, layer 4's map)."""
        # The 3-channel stem runs channels-last: its conv and max-pool are faster that way on CPU
        # (the later stages are faster contiguous; docs/speed.md).
        x = x.contiguous(memory_format=torch.channels_last)
        early = self.layer1(self.maxpool(torch.relu(self.bn1(self.conv1(x)))).contiguous())
        return early, self.layer4(self.layer3(self.layer2(early)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stages(x)[1]
        if self.pool == "none":
            return x
        return self.fc(torch.flatten(nn.functional.adaptive_avg_pool2d(x, 1), 1))

    @staticmethod
    def map_size(h: int, w: int) -> tuple[int, int, int]:
        """(channels, rows, cols) of layer 4's map for an h x w input (5 x 7 at 150 x 200)."""
        for k, s, p in ((7, 2, 3), (3, 2, 1), (3, 2, 1), (3, 2, 1), (3, 2, 1)):
            h, w = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
        return 512, h, w
