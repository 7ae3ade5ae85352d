"""Neural-field 3D CNN encoder (Driess et al. 2022): pixel-aligned features fused on a 3D grid."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models.encoders.image import select_masks
from nerfrl.models.nerf import project


def workspace_grid(workspace: Tensor, n: int) -> Tensor:
    """Cell centres of an n^3 grid over the box. workspace: [2, 3] -> [n^3, 3], x slowest."""
    lo, hi = workspace[0], workspace[1]
    axes = [lo[i] + (hi[i] - lo[i]) * (torch.arange(n) + 0.5) / n for i in range(3)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


class FieldEncoder(nn.Module):
    """z_j = E_3DCNN(phi[I, M_j](X)): 2D features of each masked view are sampled at the grid
    points' projections, averaged over the views that see them (plus the visible fraction), and
    a 3D CNN turns the feature grid into the latent.
    """

    def __init__(
        self,
        objects: int,
        res: tuple[int, int] | list[int],
        workspace: list[list[float]],
        latent: int = 64,
        compositional: bool = True,
        grid: int = 40,
        features: int = 32,
        views: tuple[int, ...] | list[int] | None = None,
        use_masks: bool = True,
    ) -> None:
        super().__init__()
        self.res = (int(res[0]), int(res[1]))
        self.compositional = compositional
        self.use_masks = use_masks
        self.grid = grid
        self.views = None if views is None else tuple(int(v) for v in views)
        self.m_lat = objects if compositional else 1
        self.k = latent if compositional else latent * objects
        self.register_buffer(
            "points", workspace_grid(torch.tensor(workspace, dtype=torch.float32), grid)
        )
        f = features
        self.cnn2d = nn.Sequential(
            nn.Conv2d(4, f, 3, 1, 1),
            nn.ReLU(),
            nn.Conv2d(f, f, 3, 2, 1),
            nn.ReLU(),
            nn.Conv2d(f, f, 3, 1, 1),
            nn.ReLU(),
            nn.Conv2d(f, f, 3, 1, 1),
        )
        self.cnn3d = nn.Sequential(
            nn.Conv3d(f + 1, 32, 3, 2, 1),
            nn.ReLU(),
            nn.Conv3d(32, 64, 3, 2, 1),
            nn.ReLU(),
            nn.Conv3d(64, 64, 3, 2, 1),
            nn.ReLU(),
            nn.AdaptiveAvgPool3d(4),
            nn.Flatten(),
            nn.Linear(64 * 64, 256),
            nn.ReLU(),
            nn.Linear(256, self.k),
        )

    def feature_grid(self, images: Tensor, masks: Tensor, cameras: Tensor) -> Tensor:
        """images [B, V, H, W, 3]; masks [B, V, m', H, W]; cameras [B, V, 3, 4]
        -> fused features [B, m', F + 1, G, G, G] (mean over visible views, visible fraction).
        """
        b, v, mm, h, w = masks.shape
        x = torch.cat([images[:, :, None] * masks[..., None], masks[..., None]], -1)
        fmap = self.cnn2d(x.reshape(b * v * mm, h, w, 4).permute(0, 3, 1, 2))
        pix, depth = project(cameras, self.points.expand(b, v, -1, 3))  # [B, V, P, 2], [B, V, P]
        size = torch.tensor([w, h], device=pix.device, dtype=pix.dtype)
        uv = pix / size * 2.0 - 1.0  # align_corners=False: -1 is the left edge of pixel 0
        vis = ((depth > 0) & (uv.abs() <= 1.0).all(-1)).to(fmap.dtype)  # [B, V, P]
        uv = uv[:, :, None].expand(b, v, mm, -1, 2).reshape(b * v * mm, 1, -1, 2)
        sampled = F.grid_sample(fmap, uv.to(fmap.dtype), align_corners=False)
        sampled = sampled.reshape(b, v, mm, fmap.shape[1], -1)  # [B, V, m', F, P]
        wv = vis[:, :, None, None]
        count = wv.sum(1)
        fused = (sampled * wv).sum(1) / count.clamp_min(1.0)
        out = torch.cat([fused, (count / v).expand(-1, mm, -1, -1)], 2)
        g = self.grid
        return out.reshape(b, mm, -1, g, g, g)

    def forward(self, images: Tensor, masks: Tensor, cameras: Tensor) -> Tensor:
        """images [B, V, H, W, 3] in [0, 1]; masks [B, V, m, H, W]; cameras [B, V, 3, 4]
        -> latents [B, m', k].
        """
        if self.views is not None:
            images, masks, cameras = (x[:, list(self.views)] for x in (images, masks, cameras))
        m = select_masks(masks, self.compositional, self.use_masks)
        grid = self.feature_grid(images, m, cameras)
        b, mm = grid.shape[:2]
        return self.cnn3d(grid.flatten(0, 1)).reshape(b, mm, self.k)
