"""The paper's field: an MLP of a point's positional encoding and the object's latent."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from nerfrl.models import nerf
from nerfrl.models.decoders.config import DecoderConfig
from nerfrl.models.decoders.head import FieldHead
from nerfrl.names import CONDITIONS


class MlpField(nn.Module):
    """(sigma, rgb) = f(gamma(x), z). The first layer is split as W_x gamma(x) + W_z z so z is
    projected once per object, not once per point; every other layer is a plain width x width
    matmul over all points of all objects of all scenes (one call).

    condition="every" adds a projection of z to every hidden layer too (as in conditional
    occupancy networks): at initialisation z then moves the field as much as x does, instead of
    entering once beside a positional encoding that dwarfs it. `freqs=0` feeds x itself (the
    authors' field). `embed` > 0 first maps x through Linear(., embed) + ReLU before it meets z
    (the authors': 64).
    """

    def __init__(self, latent: int, cfg: DecoderConfig) -> None:
        super().__init__()
        if cfg.condition not in CONDITIONS:
            raise ValueError(f"unknown condition {cfg.condition!r}; valid: {', '.join(CONDITIONS)}")
        self.freqs, self.width, width, embed = cfg.freqs, cfg.width, cfg.width, cfg.embed
        d_x = 3 * (1 + 2 * cfg.freqs)
        self.embed = nn.Sequential(nn.Linear(d_x, embed), nn.ReLU()) if embed else nn.Identity()
        self.inp = nn.Linear(embed or d_x, width)
        self.every = cfg.condition == "every"
        self.lat = nn.Linear(latent, width * (cfg.depth if self.every else 1), bias=False)
        self.hidden = nn.ModuleList(nn.Linear(width, width) for _ in range(cfg.depth - 1))
        self.out = FieldHead(width, cfg.sigma_bias, cfg.rgb_bias)

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x: [B, P, 3] normalised to [-1, 1], or [B, m, P, 3] per object (a posed field's);
        z: [B, m, k] -> sigma [B, m, P], rgb [B, m, P, 3]."""
        shifts = self.lat(z)[:, :, None].split(self.width, -1)
        h = self.inp(self.embed(nerf.positional_encoding(x, self.freqs)))
        h = (h[:, None] if x.dim() == 3 else h) + shifts[0]
        for i, layer in enumerate(self.hidden):
            h = layer(torch.relu(h))
            if self.every:
                h = h + shifts[i + 1]
        return self.out.activate(self.out(torch.relu(h)))

    def flops(self, points: int) -> int:
        """Multiply-add FLOPs of one forward over `points` rows (2 per MAC, matmuls only)."""
        layers = [m for m in self.modules() if isinstance(m, nn.Linear) and m is not self.lat]
        macs = sum(m.in_features * m.out_features for m in layers)
        return 2 * macs * points
