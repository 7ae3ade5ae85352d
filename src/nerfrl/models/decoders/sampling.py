"""Which pixels a NeRF decoder trains on: a density over each image's pixels, then draws from it.

Training rays come from the loss region, the union mask dilated by `dilate` pixels (the authors:
29 px at 180 px), and a `1 - fg_fraction` share from the rest of the pixels whose ray crosses the
workspace box. How the region's rays are spread (`balance`):
- "pixels": by area (the paper's);
- "objects": every object's own mask (grown by one pixel) and the region as a whole get an equal
  share, so a 15-pixel end-effector is supervised as often as a door.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nerfrl.models import nerf
from nerfrl.models.decoders.config import SamplingConfig
from nerfrl.names import BALANCES


@dataclass(frozen=True)
class PixelSampler:
    """Draws training pixels: `fg_fraction` of the `rays` from the loss region (spread by
    `balance`, module docstring), the rest from the other pixels whose ray crosses the box."""

    rays: int
    fg_fraction: float
    dilate: int
    balance: str

    def __post_init__(self) -> None:
        if self.balance not in BALANCES:
            raise ValueError(f"unknown balance {self.balance!r}; valid: {', '.join(BALANCES)}")

    @classmethod
    def of(cls, cfg: SamplingConfig) -> PixelSampler:
        """The sampler a pretrain Config describes."""
        return cls(cfg.rays, cfg.fg_fraction, cfg.dilate, cfg.balance)

    def region(self, masks: Tensor, hit: Tensor) -> tuple[Tensor, Tensor]:
        """The loss region and the density its rays are drawn from.

        masks [B, m, H, W]; hit [B, H*W] (the pixel's ray crosses the box) -> region [B, H*W]
        in {0, 1}, density [B, H*W] (rows sum to 1, or 0 without a region).
        """
        region = nerf.grow(masks.float(), self.dilate).flatten(2).amax(1) * hit
        density = region / region.sum(1, keepdim=True).clamp_min(1)
        if self.balance == "pixels":
            return region, density
        own = nerf.grow(masks.float(), 1).flatten(2) * hit[:, None]
        own = own / own.sum(2, keepdim=True).clamp_min(1)
        shares = torch.cat([own, density[:, None]], 1)
        present = (shares.sum(2) > 0).float().sum(1, keepdim=True).clamp_min(1)
        return region, shares.sum(1) / present

    def __call__(
        self, masks: Tensor, cameras: Tensor, lo: Tensor, hi: Tensor, rays: int = 0
    ) -> Tensor:
        """masks [B, m, H, W]; cameras [B, 3, 4]; the box lo, hi [3]; rays: per row (0:
        `self.rays`) -> pixel indices [B, rays] (row-major H x W)."""
        h, w = masks.shape[-2:]
        pix = nerf.pixel_centres(h, w, masks.device)
        o, d = nerf.camera_rays(cameras, pix.expand(masks.shape[0], -1, 2))
        hit = nerf.ray_box(o, d, lo, hi)[2].float()
        fg, fg_density = self.region(masks, hit)
        bg = (1.0 - fg) * hit
        n_fg, n_bg = fg.sum(1, keepdim=True), bg.sum(1, keepdim=True)
        f = torch.where(n_bg > 0, torch.full_like(n_fg, self.fg_fraction), torch.ones_like(n_fg))
        f = torch.where(n_fg > 0, f, torch.zeros_like(f))
        weights = f * fg_density + (1 - f) * bg / n_bg.clamp_min(1)
        weights = torch.where(weights.sum(1, keepdim=True) > 0, weights, torch.ones_like(weights))
        return torch.multinomial(weights, rays or self.rays, replacement=True)
