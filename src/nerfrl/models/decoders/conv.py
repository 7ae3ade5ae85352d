"""Deconvolution decoder baseline: I = D_deconv(g_MLP(mean_j z_j), K) (Li et al. 2022 style)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models.data import Batch
from nerfrl.models.decoders.base import Decoder
from nerfrl.models.encoders.image import mlp, normalise_cameras


class ConvDecoder(Decoder):
    """Mean of the object latents -> g_MLP -> concat flattened target camera -> 4x4 feature map ->
    stride-2 transposed convolutions up to the image size -> linear RGB.

    The output is linear (clamped to [0, 1] only in `reconstruct`): the targets I o M are mostly
    black, and a sigmoid output saturates there, so training stalled at the all-black image
    (see docs/representation.md)."""

    reconstructs = True

    def __init__(self, latent: int, res: tuple[int, int] | list[int], hidden: int = 256) -> None:
        super().__init__()
        self.res = (int(res[0]), int(res[1]))
        self.g = mlp([latent, hidden, hidden])
        self.fc = nn.Linear(hidden + 12, 256 * 16)
        ups = max(1, math.ceil(math.log2(max(self.res) / 4)))
        chans = [256] + [max(32, 256 >> (i + 1)) for i in range(ups)]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.ConvTranspose2d(a, b, 4, 2, 1), nn.ReLU()]
        self.deconv = nn.Sequential(*layers, nn.Conv2d(chans[-1], 3, 3, 1, 1))

    def decode(self, z: Tensor, cameras: Tensor) -> Tensor:
        """z [B, m, k]; cameras [B, V, 3, 4] -> images [B, V, H, W, 3]."""
        b, v = cameras.shape[:2]
        feat = self.g(z.mean(1))[:, None].expand(b, v, -1)
        x = torch.cat([feat, normalise_cameras(cameras, self.res)], -1).reshape(b * v, -1)
        img = self.deconv(torch.relu(self.fc(x)).reshape(b * v, 256, 4, 4))
        if img.shape[-2:] != self.res:
            img = F.interpolate(img, size=self.res, mode="bilinear", align_corners=False)
        return img.permute(0, 2, 3, 1).reshape(b, v, *self.res, 3)

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """||I^i o M_tot - D(z, K^i)||^2 over all pixels of every input view."""
        z = encoder(batch.images, batch.masks, batch.cameras)
        mse = (self.decode(z, batch.cameras).float() - batch.target).pow(2).mean()
        return mse, {"mse": float(mse.detach())}

    @torch.no_grad()
    def reconstruct(self, z: Tensor, cameras: Tensor) -> Tensor:
        """[B, V, H, W, 3] images at the given cameras, in [0, 1]."""
        return self.decode(z, cameras).clamp(0, 1)

    def after_step(self, encoder: nn.Module) -> None:
        """No state besides the weights."""
