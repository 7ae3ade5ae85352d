"""Latent-conditioned NeRF decoder f(x, z_j), composed over objects in 3D (global: m' = 1)."""

from __future__ import annotations

from typing import Protocol

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models import nerf
from nerfrl.models.data import Batch
from nerfrl.models.decoders.posed import PosedField
from nerfrl.models.decoders.triplane import TriplaneField
from nerfrl.names import BALANCES, CONDITIONS


class FieldConfig(Protocol):
    """The pretrain Config fields that shape the field (their defaults and docs live there)."""

    field: str
    plane_res: int
    plane_channels: int
    width: int
    depth: int
    freqs: int
    condition: str
    sigma_bias: float
    rgb_bias: float
    embed: int
    pose: bool
    pose_frame: str


class NerfConfig(FieldConfig, Protocol):
    """... and those that shape the decoder's rays and loss."""

    rays: int
    loss_views: int
    samples: int
    hierarchical: bool
    importance: int
    fg_fraction: float
    dilate: int
    balance: str
    mask_weight: float


def colour_balanced(images: Tensor, masks: Tensor, hit: Tensor, levels: int = 4) -> Tensor:
    """Per object, a pixel density over its mask that gives every colour present (each channel
    quantised to `levels`) an equal share: a small part in a colour of its own (the door's
    handle) is drawn as often as the large part around it.

    images [B, H, W, 3] in [0, 1]; masks [B, m, H, W]; hit [B, H*W] -> [B, m, H*W], rows sum to
    1 (or 0 for an absent object)."""
    q = (images.clamp(0, 1) * (levels - 0.001)).long().flatten(1, 2)  # [B, HW, 3]
    code = (q[..., 0] * levels + q[..., 1]) * levels + q[..., 2]  # [B, HW]
    own = masks.float().flatten(2) * hit[:, None]  # [B, m, HW]
    bins = levels**3
    counts = torch.zeros(*own.shape[:2], bins, device=own.device)
    counts.scatter_add_(2, code[:, None].expand_as(own), own)
    present = (counts > 0).float().sum(2, keepdim=True).clamp_min(1)
    per_pixel = counts.gather(2, code[:, None].expand_as(own)).clamp_min(1e-6)
    return own / per_pixel / present


def edge_density(images: Tensor, masks: Tensor, hit: Tensor, step: float = 0.1) -> Tensor:
    """A pixel density over the edges of the target I o M: pixels whose 3x3 neighbourhood's
    colour spans more than `step` in some channel (silhouettes, a handle on its door).

    images [B, H, W, 3]; masks [B, m, H, W]; hit [B, H*W] -> [B, H*W], rows sum to 1 or 0."""
    target = (images * masks.amax(1)[..., None]).permute(0, 3, 1, 2)  # [B, 3, H, W]
    span = F.max_pool2d(target, 3, 1, 1) + F.max_pool2d(-target, 3, 1, 1)
    edges = (span.amax(1) > step).float().flatten(1) * hit
    return edges / edges.sum(1, keepdim=True).clamp_min(1)


class LatentField(nn.Module):
    """(sigma, rgb) = f(gamma(x), z). The first layer is split as W_x gamma(x) + W_z z so z is
    projected once per object, not once per point; every other layer is a plain width x width
    matmul over all points of all objects of all scenes (one call).

    condition="every" adds a projection of z to every hidden layer too (as in conditional
    occupancy networks): at initialisation z then moves the field as much as x does, instead of
    entering once beside a positional encoding that dwarfs it. `freqs=0` feeds x itself (the
    authors' field). `embed` > 0 first maps x through Linear(., embed) + ReLU before it meets z
    (the authors': 64). The output biases set the field a training run starts from: density
    `sigma_bias`, colour sigmoid(`rgb_bias`).
    """

    def __init__(self, latent: int, cfg: FieldConfig) -> None:
        super().__init__()
        if cfg.condition not in CONDITIONS:
            raise ValueError(f"unknown condition {cfg.condition!r}; "
                             f"valid: {', '.join(CONDITIONS)}")  # fmt: skip
        self.freqs, self.width, width, embed = cfg.freqs, cfg.width, cfg.width, cfg.embed
        d_x = 3 * (1 + 2 * cfg.freqs)
        self.embed = nn.Sequential(nn.Linear(d_x, embed), nn.ReLU()) if embed else nn.Identity()
        self.inp = nn.Linear(embed or d_x, width)
        self.every, self.film = cfg.condition in ("every", "film"), cfg.condition == "film"
        per_layer = 2 if self.film else 1  # film: a scale beside every shift
        self.lat = nn.Linear(latent, width * (cfg.depth * per_layer if self.every else 1),
                             bias=False)
        self.hidden = nn.ModuleList(nn.Linear(width, width) for _ in range(cfg.depth - 1))
        self.out = nn.Linear(width, 4)
        s, c = cfg.sigma_bias, cfg.rgb_bias
        with torch.no_grad():
            self.out.bias.copy_(torch.tensor([s, c, c, c]))

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x: [B, P, 3] normalised to [-1, 1], or [B, m, P, 3] per object (a posed field's);
        z: [B, m, k] -> sigma [B, m, P], rgb [B, m, P, 3]."""
        zs = self.lat(z)[:, :, None].split(self.width, -1)
        shifts, scales = (zs[0::2], zs[1::2]) if self.film else (zs, None)
        h = self.inp(self.embed(nerf.positional_encoding(x, self.freqs)))
        h = h[:, None] if x.dim() == 3 else h
        h = h * (1 + scales[0]) + shifts[0] if scales else h + shifts[0]
        for i, layer in enumerate(self.hidden):
            h = layer(torch.relu(h))
            if scales:
                h = h * (1 + scales[i + 1]) + shifts[i + 1]
            elif self.every:
                h = h + shifts[i + 1]
        out = self.out(torch.relu(h))
        return F.softplus(out[..., 0]), torch.sigmoid(out[..., 1:])

    def flops(self, points: int) -> int:
        """Multiply-add FLOPs of one forward over `points` rows (2 per MAC, matmuls only)."""
        layers = [m for m in self.modules() if isinstance(m, nn.Linear) and m is not self.lat]
        macs = sum(m.in_features * m.out_features for m in layers)
        return 2 * macs * points


FIELD_CLASSES: dict[str, type[nn.Module]] = {"mlp": LatentField, "triplane": TriplaneField}
"""names.FIELDS -> the field class, built as cls(latent, cfg)."""


class NerfDecoder(nn.Module):
    """D(z_1:m, K): rays from K clipped to the workspace box, stratified (+ hierarchical) samples,
    one field call for all objects, 3D composition, volume rendering. Background is black, as in
    the target I o M_tot.

    Training rays come from the loss region, the union mask dilated by `dilate` pixels (the
    authors: 29 px at 180 px), and a `1 - fg_fraction` share from the rest of the box's pixels.
    balance="objects" gives every object's own mask (grown by one pixel) and the region as a whole
    an equal share of those rays, so a 15-pixel end-effector is supervised as often as a door;
    "edges" adds a share on the target's colour edges (silhouettes, a handle's border); "colours"
    draws half of each object's share by inverse colour frequency (a handle in its own colour as
    often as the door around it).
    `mask_weight` > 0 adds a silhouette term: each object's visible opacity (its share of the
    composed weights) against its mask, which tells each latent directly where its object is.
    """

    reconstructs = True

    def __init__(self, latent: int, res: tuple[int, int] | list[int],
                 workspace: list[list[float]], cfg: NerfConfig, chunk: int = 2048) -> None:
        super().__init__()
        if cfg.balance not in BALANCES:
            raise ValueError(f"unknown balance {cfg.balance!r}; valid: {', '.join(BALANCES)}")
        self.res = (int(res[0]), int(res[1]))
        self.rays, self.samples, self.chunk = cfg.rays, cfg.samples, chunk
        self.loss_views = cfg.loss_views
        self.hierarchical, self.importance = cfg.hierarchical, cfg.importance or cfg.samples
        self.fg_fraction, self.dilate = cfg.fg_fraction, cfg.dilate
        self.balance, self.mask_weight = cfg.balance, cfg.mask_weight
        ws = torch.tensor(workspace, dtype=torch.float32)
        self.register_buffer("lo", ws[0])
        self.register_buffer("hi", ws[1])
        extent = float((ws[1] - ws[0]).max())
        self.sigma_scale = 10.0 / extent  # softplus(0) ~ opacity 1 - e^-7 across the box
        self.field = FIELD_CLASSES[cfg.field](latent, cfg)
        if cfg.pose:
            half = 0.5 * (ws[1] - ws[0])
            self.field = PosedField(self.field, latent, half / half.max(),
                                    stretch=cfg.pose_frame == "box")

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

        def shade(t: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor, Tensor]:
            pts = origins[..., None, :] + t[..., None] * dirs[..., None, :]
            sigma, rgb = self.query(pts, z)  # composed and rendered in fp32 (cumsum under AMP)
            sigma = sigma.float().movedim(1, 0)  # [m, B, R, S]
            total, colour_3d = nerf.compose(sigma, rgb.float().movedim(1, 0))
            colour, weights, _ = nerf.volume_render(total, colour_3d, deltas)
            share = sigma / total.clamp_min(1e-10)
            return colour, weights, (share * weights).sum(-1).movedim(0, 1)

        colour, weights, alpha = shade(t, deltas)
        if self.hierarchical:
            t, deltas = nerf.hierarchical_samples(t, weights, near, far, self.importance, perturb)
            colour, _, alpha = shade(t, deltas)
        return colour, alpha

    def sample_pixels(self, masks: Tensor, cameras: Tensor, images: Tensor | None = None,
                      rays: int = 0) -> Tensor:
        """Training pixels: `fg_fraction` of the rays from the loss region (per object unless
        balance="pixels"), the rest from other pixels whose ray crosses the workspace box.

        masks: [B, m, H, W] object masks; cameras: [B, 3, 4]; images [B, H, W, 3], which the
        "edges" and "colours" balances read (without them they draw as "objects"); rays: per
        row (0: `self.rays`) -> pixel indices [B, rays].
        """
        h, w = self.res
        pix = nerf.pixel_centres(h, w, masks.device)
        o, d = nerf.camera_rays(cameras, pix.expand(masks.shape[0], -1, 2))
        hit = nerf.ray_box(o, d, self.lo, self.hi)[2].float()
        grown = nerf.grow(masks.float(), self.dilate).flatten(2) * hit[:, None]
        fg = grown.amax(1)
        fg_density = fg / fg.sum(1, keepdim=True).clamp_min(1)
        if self.balance != "pixels":  # each object's own mask, and the region, one share each
            own = nerf.grow(masks.float(), 1).flatten(2) * hit[:, None]
            own = own / own.sum(2, keepdim=True).clamp_min(1)
            if self.balance == "colours" and images is not None:
                own = 0.5 * own + 0.5 * colour_balanced(images, masks, hit)
            shares = torch.cat([own, fg_density[:, None]], 1)
            if self.balance == "edges" and images is not None:
                shares = torch.cat([shares, edge_density(images, masks, hit)[:, None]], 1)
            present = (shares.sum(2) > 0).float().sum(1, keepdim=True).clamp_min(1)
            fg_density = shares.sum(1) / present
        bg = (1.0 - fg) * hit
        n_fg, n_bg = fg.sum(1, keepdim=True), bg.sum(1, keepdim=True)
        f = torch.where(n_bg > 0, torch.full_like(n_fg, self.fg_fraction), torch.ones_like(n_fg))
        f = torch.where(n_fg > 0, f, torch.zeros_like(f))
        weights = f * fg_density + (1 - f) * bg / n_bg.clamp_min(1)
        weights = torch.where(weights.sum(1, keepdim=True) > 0, weights, torch.ones_like(weights))
        return torch.multinomial(weights, rays or self.rays, replacement=True)

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """||I^i o M_tot - D(z, K^i)||^2 on sampled rays of `loss_views` random input views per
        scene (the paper: one), the scene's rays split among them (+ mask_weight x the
        silhouette error of every object's visible opacity)."""
        z = encoder(batch.images, batch.masks, batch.cameras)
        b, v, h, w, _ = batch.images.shape
        n = min(self.loss_views, v)
        if n == 1:
            view = torch.randint(v, (b, 1), device=z.device)
        else:  # n distinct views per scene
            view = torch.rand(b, v, device=z.device).argsort(1)[:, :n]
        ar = torch.arange(b, device=z.device)[:, None].expand(b, n).reshape(-1)
        view = view.reshape(-1)
        z = z.repeat_interleave(n, 0)
        cams = batch.cameras[ar, view]
        target = batch.target[ar, view].reshape(b * n, h * w, 3)
        masks = batch.masks[ar, view]  # [B n, m, H, W]
        idx = self.sample_pixels(masks, cams, batch.images[ar, view], -(-self.rays // n))
        pix = nerf.pixel_centres(h, w, z.device)[idx]  # [B n, R / n, 2]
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

    def after_step(self, encoder: nn.Module) -> None:
        """No state besides the weights."""
