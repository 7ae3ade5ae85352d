"""Latent-conditioned NeRF decoder f(x, z_j), composed over objects in 3D (global: m' = 1)."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl import nerf
from nerfrl.models.data import Batch


class LatentField(nn.Module):
    """(sigma, rgb) = f(gamma(x), z). The first layer is split as W_x gamma(x) + W_z z so z is
    projected once per object, not once per point; every other layer is a plain width x width
    matmul over all points of all objects of all scenes (one call).
    """

    def __init__(self, latent: int, width: int = 256, depth: int = 8, freqs: int = 6) -> None:
        super().__init__()
        self.freqs = freqs
        self.inp = nn.Linear(3 * (1 + 2 * freqs), width)
        self.lat = nn.Linear(latent, width, bias=False)
        self.hidden = nn.ModuleList(nn.Linear(width, width) for _ in range(depth - 1))
        self.out = nn.Linear(width, 4)
        nn.init.constant_(self.out.bias, -3.0)  # start nearly empty, not as a fog

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x: [B, P, 3] normalised to [-1, 1]; z: [B, m, k] -> sigma [B, m, P], rgb [B, m, P, 3]."""
        h = self.inp(nerf.positional_encoding(x, self.freqs))[:, None] + self.lat(z)[:, :, None]
        for layer in self.hidden:
            h = layer(torch.relu(h))
        out = self.out(torch.relu(h))
        return F.softplus(out[..., 0]), torch.sigmoid(out[..., 1:])

    def flops(self, points: int) -> int:
        """Multiply-add FLOPs of one forward over `points` rows (2 per MAC, matmuls only)."""
        macs = sum(m.in_features * m.out_features for m in [self.inp, *self.hidden, self.out])
        return 2 * macs * points


class NerfDecoder(nn.Module):
    """D(z_1:m, K): rays from K clipped to the workspace box, stratified (+ hierarchical) samples,
    one field call for all objects, 3D composition, volume rendering. Background is black, as in
    the target I o M_tot.
    """

    reconstructs = True

    def __init__(
        self,
        latent: int,
        res: tuple[int, int] | list[int],
        workspace: list[list[float]],
        rays: int = 1024,
        samples: int = 100,
        hierarchical: bool = False,
        importance: int = 0,
        fg_fraction: float = 1.0,
        dilate: int = 2,
        width: int = 256,
        depth: int = 8,
        freqs: int = 6,
        chunk: int = 2048,
    ) -> None:
        super().__init__()
        self.res = (int(res[0]), int(res[1]))
        self.rays, self.samples, self.chunk = rays, samples, chunk
        self.hierarchical, self.importance = hierarchical, importance or samples
        self.fg_fraction, self.dilate = fg_fraction, dilate
        ws = torch.tensor(workspace, dtype=torch.float32)
        self.register_buffer("lo", ws[0])
        self.register_buffer("hi", ws[1])
        extent = float((ws[1] - ws[0]).max())
        self.sigma_scale = 10.0 / extent  # softplus(0) ~ opacity 1 - e^-7 across the box
        self.field = LatentField(latent, width, depth, freqs)

    def query(self, points: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """points [B, R, S, 3] world; z [B, m, k] -> sigma [B, m, R, S], rgb [B, m, R, S, 3]."""
        b, r, s, _ = points.shape
        x = (points - 0.5 * (self.lo + self.hi)) / (0.5 * (self.hi - self.lo))
        sigma, rgb = self.field(x.reshape(b, r * s, 3), z)
        m = z.shape[1]
        return sigma.reshape(b, m, r, s) * self.sigma_scale, rgb.reshape(b, m, r, s, 3)

    def render_rays(self, z: Tensor, origins: Tensor, dirs: Tensor, perturb: bool) -> Tensor:
        """z [B, m, k]; origins, dirs [B, R, 3] -> colour [B, R, 3] of the composed scene."""
        near, far, _ = nerf.ray_box(origins, dirs, self.lo, self.hi)
        t, deltas = nerf.stratified_samples(near, far, self.samples, perturb)

        def shade(t: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor]:
            pts = origins[..., None, :] + t[..., None] * dirs[..., None, :]
            sigma, rgb = self.query(pts, z)  # composed and rendered in fp32 (cumsum under AMP)
            sigma, rgb = nerf.compose(sigma.float().movedim(1, 0), rgb.float().movedim(1, 0))
            colour, weights, _ = nerf.volume_render(sigma, rgb, deltas)
            return colour, weights

        colour, weights = shade(t, deltas)
        if self.hierarchical:
            t, deltas = nerf.hierarchical_samples(t, weights, near, far, self.importance, perturb)
            colour, _ = shade(t, deltas)
        return colour

    def sample_pixels(self, mask: Tensor, cameras: Tensor) -> Tensor:
        """Training pixels: `fg_fraction` of the rays from the dilated union mask, the rest from
        background pixels, all among pixels whose ray crosses the workspace box.

        mask: [B, H, W] union mask; cameras: [B, 3, 4] -> pixel indices [B, rays] (row-major).
        """
        h, w = self.res
        pix = nerf.pixel_centres(h, w, mask.device)
        o, d = nerf.camera_rays(cameras, pix.expand(mask.shape[0], -1, 2))
        hit = nerf.ray_box(o, d, self.lo, self.hi)[2].float()
        k = 2 * self.dilate + 1
        fg = F.max_pool2d(mask[:, None].float(), k, 1, self.dilate)[:, 0].flatten(1) * hit
        bg = (1.0 - fg) * hit
        n_fg, n_bg = fg.sum(1, keepdim=True), bg.sum(1, keepdim=True)
        f = torch.where(n_bg > 0, torch.full_like(n_fg, self.fg_fraction), torch.ones_like(n_fg))
        f = torch.where(n_fg > 0, f, torch.zeros_like(f))
        weights = f * fg / n_fg.clamp_min(1) + (1 - f) * bg / n_bg.clamp_min(1)
        weights = torch.where(weights.sum(1, keepdim=True) > 0, weights, torch.ones_like(weights))
        return torch.multinomial(weights, self.rays, replacement=True)

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """||I^i o M_tot - D(z, K^i)||^2 on sampled rays of one random input view per scene."""
        z = encoder(batch.images, batch.masks, batch.cameras)
        b, v, h, w, _ = batch.images.shape
        view = torch.randint(v, (b,), device=z.device)
        ar = torch.arange(b, device=z.device)
        cams = batch.cameras[ar, view]
        target = batch.target[ar, view].reshape(b, h * w, 3)
        idx = self.sample_pixels(batch.masks[ar, view].amax(1), cams)
        pix = nerf.pixel_centres(h, w, z.device)[idx]  # [B, R, 2]
        origins, dirs = nerf.camera_rays(cams, pix)
        colour = self.render_rays(z, origins, dirs, perturb=True)
        mse = (colour.float() - target.gather(1, idx[..., None].expand(-1, -1, 3))).pow(2).mean()
        return mse, {"mse": float(mse.detach())}

    @torch.no_grad()
    def reconstruct(self, z: Tensor, cameras: Tensor) -> Tensor:
        """Full images. z [B, m, k]; cameras [B, V, 3, 4] -> [B, V, H, W, 3] (deterministic)."""
        b, v = cameras.shape[:2]
        h, w = self.res
        pix = nerf.pixel_centres(h, w, z.device)
        origins, dirs = nerf.camera_rays(cameras.reshape(b * v, 3, 4), pix.expand(b * v, -1, 2))
        zz = z.repeat_interleave(v, 0)
        per_ray = max(1, self.chunk // max(1, v * b))
        chunks = [
            self.render_rays(zz, origins[:, i : i + per_ray], dirs[:, i : i + per_ray], False)
            for i in range(0, h * w, per_ray)
        ]
        return torch.cat(chunks, 1).reshape(b, v, h, w, 3)

    @torch.no_grad()
    def render_objects(self, z: Tensor, cameras: Tensor) -> Tensor:
        """Each latent rendered alone: [B, m, V, H, W, 3]."""
        alone = [self.reconstruct(z[:, j : j + 1], cameras) for j in range(z.shape[1])]
        return torch.stack(alone, 1)

    def after_step(self, encoder: nn.Module) -> None:
        """No state besides the weights."""
