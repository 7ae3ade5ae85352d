"""A latent-conditioned tri-plane field (as in EG3D, Chan et al. 2022): a small 2D conv decoder
turns each object's z into three axis-aligned feature planes once; a point's features are the
planes sampled at its projections, and a tiny MLP maps them to (sigma, rgb).

Why: the MLP field spends a width x width matmul per layer on every sample of every ray and has
to learn where things are from a global vector; here the per-point cost is a few bilinear taps
and a 2-layer MLP, and a plane cell holds what is at that place, so an object moving (the
end-effector, the door sliding) moves features instead of re-fitting the whole network.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models.decoders.config import DecoderConfig
from nerfrl.models.decoders.head import FieldHead

# The plane pairs, as indices into normalised (x, y, z): xy, xz, yz.
PAIRS = ((0, 1), (0, 2), (1, 2))


class TriplaneField(nn.Module):
    """(sigma, rgb) = MLP(sum over planes of P_p(z)[proj_p(x)]). z -> Linear to a 4x4 map of 128
    channels, then (upsample x2, conv 3x3, ReLU) until `plane_res`, then a 1x1 conv to three
    planes of `plane_channels`. The MLP is plane_channels -> width -> width -> 4."""

    def __init__(self, latent: int, cfg: DecoderConfig) -> None:
        super().__init__()
        res, c = cfg.plane_res, cfg.plane_channels  # res: a power of two >= 4
        self.c = c
        self.start = nn.Linear(latent, 128 * 16)
        ups, ch, size = [], 128, 4
        while size < res:
            nxt = max(c * 2, ch // 2)
            ups += [
                nn.Upsample(scale_factor=2, mode="bilinear"),
                nn.Conv2d(ch, nxt, 3, padding=1),
                nn.ReLU(),
            ]
            ch, size = nxt, size * 2
        self.up = nn.Sequential(*ups, nn.Conv2d(ch, 3 * c, 1))
        w = cfg.width
        self.mlp = nn.Sequential(
            nn.Linear(c, w),
            nn.ReLU(),
            nn.Linear(w, w),
            nn.ReLU(),
            FieldHead(w, cfg.sigma_bias, cfg.rgb_bias),
        )

    def planes(self, z: Tensor) -> Tensor:
        """z [B, m, k] -> planes [B * m, 3, C, R, R]."""
        h = torch.relu(self.start(z.flatten(0, 1))).reshape(-1, 128, 4, 4)
        # channels-last: the upsampling convolutions train faster on CPU (docs/speed.md)
        out = self.up(h.contiguous(memory_format=torch.channels_last)).contiguous()
        return out.reshape(out.shape[0], 3, self.c, *out.shape[-2:])

    def read(self, planes: Tensor, x: Tensor) -> Tensor:
        """Raw outputs at points: planes [N, 3, C, R, R]; x [N, P, 3] in [-1, 1] -> [N, P, 4]."""
        feats = torch.zeros(())
        for i, (u, v) in enumerate(PAIRS):
            grid = x[:, None, :, [u, v]]  # [N, 1, P, 2]: grid_sample's (x, y) = (col, row)
            feats = feats + F.grid_sample(
                planes[:, i], grid, mode="bilinear", padding_mode="border", align_corners=False
            )
        return self.mlp(feats[:, :, 0].transpose(1, 2))

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x: [B, P, 3] normalised to [-1, 1], or [B, m, P, 3] per object (a posed field's);
        z: [B, m, k] -> sigma [B, m, P], rgb [B, m, P, 3]."""
        b, m, p = z.shape[0], z.shape[1], x.shape[-2]
        xs = (x[:, None] if x.dim() == 3 else x).expand(b, m, p, 3).flatten(0, 1)
        return FieldHead.activate(self.read(self.planes(z), xs).reshape(b, m, p, 4))
