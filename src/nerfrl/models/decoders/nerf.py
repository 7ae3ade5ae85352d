"""Latent-conditioned NeRF decoder f(x, z_j), composed over objects in 3D (global: m' = 1).

The decoder composes the parts: a field (`mlp`, `triplane`, optionally `posed`), the training
pixels (`sampling`), stratified samples and volume rendering (`models.nerf`), and the loss.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor, nn

from nerfrl.models import nerf
from nerfrl.models.data import Batch
from nerfrl.models.decoders.base import Decoder
from nerfrl.models.decoders.config import NerfConfig
from nerfrl.models.decoders.mlp import MlpField
from nerfrl.models.decoders.posed import PosedField
from nerfrl.models.decoders.sampling import PixelSampler
from nerfrl.models.decoders.triplane import TriplaneField

FIELD_CLASSES: dict[str, type[nn.Module]] = {"mlp": MlpField, "triplane": TriplaneField}
"""names.FIELDS -> the field class, built as cls(latent, cfg)."""


class NerfDecoder(Decoder):
    """D(z_1:m, K): rays from K clipped to the workspace box, `samples` stratified samples per
    ray, one field call for all objects, 3D composition, volume rendering. Background is black,
    as in the target I o M_tot.

    The loss renders the rays `sampler` draws from one random input view per scene (the paper's).
    `mask_weight` > 0 adds a silhouette term: each object's visible opacity (its share of the
    composed weights) against its mask, which tells each latent directly where its object is.
    """

    reconstructs: ClassVar[bool] = True
    renders_rays: ClassVar[bool] = True
    renders_objects: ClassVar[bool] = True
    has_field: ClassVar[bool] = True

    def __init__(
        self,
        latent: int,
        res: tuple[int, int] | list[int],
        workspace: list[list[float]],
        cfg: NerfConfig,
        chunk: int = 2048,
    ) -> None:
        super().__init__()
        self.sampler = PixelSampler.of(cfg)
        self.res = (int(res[0]), int(res[1]))
        self.samples, self.mask_weight, self.chunk = cfg.samples, cfg.mask_weight, chunk
        ws = torch.tensor(workspace, dtype=torch.float32)
        self.register_buffer("lo", ws[0])
        self.register_buffer("hi", ws[1])
        extent = float((ws[1] - ws[0]).max())
        self.sigma_scale = 10.0 / extent  # softplus(0) ~ opacity 1 - e^-7 across the box
        self.field = FIELD_CLASSES[cfg.field](latent, cfg)
        if cfg.pose:
            half = 0.5 * (ws[1] - ws[0])
            self.field = PosedField(self.field, latent, half / half.max())

    def box(self) -> tuple[Tensor, Tensor]:
        """The workspace box lo [3], hi [3] the field is read in."""
        return self.lo, self.hi

    def query(self, points: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """points [B, R, S, 3] world; z [B, m, k] -> sigma [B, m, R, S], rgb [B, m, R, S, 3]."""
        b, r, s, _ = points.shape
        x = (points - 0.5 * (self.lo + self.hi)) / (0.5 * (self.hi - self.lo))
        sigma, rgb = self.field(x.reshape(b, r * s, 3), z)
        m = z.shape[1]
        return sigma.reshape(b, m, r, s) * self.sigma_scale, rgb.reshape(b, m, r, s, 3)

    def render_rays(
        self, z: Tensor, origins: Tensor, dirs: Tensor, perturb: bool
    ) -> tuple[Tensor, Tensor]:
        """z [B, m, k]; origins, dirs [B, R, 3] -> colour [B, R, 3] of the composed scene and
        each object's visible opacity [B, m, R] (its share of the composed weights)."""
        near, far, _ = nerf.ray_box(origins, dirs, self.lo, self.hi)
        t, deltas = nerf.stratified_samples(near, far, self.samples, perturb)
        pts = origins[..., None, :] + t[..., None] * dirs[..., None, :]
        sigma, rgb = self.query(pts, z)  # composed and rendered in fp32 (cumsum under AMP)
        sigma = sigma.float().movedim(1, 0)  # [m, B, R, S]
        total, colour_3d = nerf.compose(sigma, rgb.float().movedim(1, 0))
        colour, weights, _ = nerf.volume_render(total, colour_3d, deltas)
        share = sigma / total.clamp_min(1e-10)
        return colour, (share * weights).sum(-1).movedim(0, 1)

    def sample_pixels(self, masks: Tensor, cameras: Tensor, rays: int = 0) -> Tensor:
        """Training pixels of one view per scene (`sampling.PixelSampler` in this box):
        masks [B, m, H, W]; cameras [B, 3, 4] -> indices [B, rays]."""
        return self.sampler(masks, cameras, self.lo, self.hi, rays)

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """||I^i o M_tot - D(z, K^i)||^2 on sampled rays of one random input view per scene
        (+ mask_weight x the silhouette error of every object's visible opacity)."""
        z = encoder(batch.images, batch.masks, batch.cameras)
        b, v, h, w, _ = batch.images.shape
        scene = torch.arange(b, device=z.device)
        view = torch.randint(v, (b,), device=z.device)
        cams = batch.cameras[scene, view]
        target = batch.target[scene, view].reshape(b, h * w, 3)
        masks = batch.masks[scene, view]  # [B, m, H, W]
        idx = self.sample_pixels(masks, cams)
        pix = nerf.pixel_centres(h, w, z.device)[idx]  # [B, R, 2]
        origins, dirs = nerf.camera_rays(cams, pix)
        colour, alpha = self.render_rays(z, origins, dirs, perturb=True)
        mse = (colour.float() - target.gather(1, idx[..., None].expand(-1, -1, 3))).pow(2).mean()
        metrics = {"mse": float(mse.detach())}
        if self.mask_weight <= 0:
            return mse, metrics
        if z.shape[1] == masks.shape[1]:
            truth = masks.flatten(2)
        else:  # a global latent renders the union
            truth = masks.amax(1, keepdim=True).flatten(2)
        truth = truth.gather(2, idx[:, None].expand(-1, truth.shape[1], -1))
        sil = (alpha - truth).pow(2).mean()
        metrics["silhouette"] = float(sil.detach())
        return mse + self.mask_weight * sil, metrics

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
            self.render_rays(zz, origins[:, i : i + per_ray], dirs[:, i : i + per_ray], False)[0]
            for i in range(0, h * w, per_ray)
        ]
        return torch.cat(chunks, 1).reshape(b, v, h, w, 3)

    @torch.no_grad()
    def render_objects(self, z: Tensor, cameras: Tensor) -> Tensor:
        """Each latent rendered alone: [B, m, V, H, W, 3]."""
        alone = [self.reconstruct(z[:, j : j + 1], cameras) for j in range(z.shape[1])]
        return torch.stack(alone, 1)
