"""NeRF building blocks as pure tensor functions: rays, box clipping, samplers, encoding, rendering.

Camera convention (the one `collect` stores): P = K [R | t] maps world points to
`depth * (col, row, 1)`; pixel (r, c) has its centre at (c + 0.5, r + 0.5). Rays are derived from
P alone.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.nn import functional as F


def pixel_centres(h: int, w: int, device: torch.device | str = "cpu") -> Tensor:
    """All pixel centres of an h x w image, row-major. -> [h*w, 2] as (col, row)."""
    rows, cols = torch.meshgrid(
        torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij"
    )
    return torch.stack([cols, rows], -1).reshape(-1, 2).float() + 0.5


def camera_rays(cameras: Tensor, pix: Tensor) -> tuple[Tensor, Tensor]:
    """Rays through continuous pixel coordinates.

    cameras: [..., 3, 4]; pix: [..., R, 2] as (col, row)
    -> origins [..., R, 3], unit dirs [..., R, 3].
    Centre C = -M^-1 p4, direction M^-1 (col, row, 1), for P = [M | p4].
    """
    m_inv = torch.linalg.inv(cameras[..., :3, :3])
    centre = -(m_inv @ cameras[..., :3, 3:]).squeeze(-1)
    homog = torch.cat([pix, torch.ones_like(pix[..., :1])], -1)
    dirs = torch.einsum("...ij,...rj->...ri", m_inv, homog)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    return centre.unsqueeze(-2).expand_as(dirs), dirs


def project(cameras: Tensor, points: Tensor) -> tuple[Tensor, Tensor]:
    """World points to pixels.

    cameras: [..., 3, 4]; points: [..., P, 3] -> pix [..., P, 2] (col, row), depth [..., P].
    """
    u = torch.einsum("...ij,...pj->...pi", cameras[..., :3], points) + cameras[..., None, :, 3]
    depth = u[..., 2]
    return u[..., :2] / depth.clamp_min(1e-8).unsqueeze(-1), depth


def ray_box(origins: Tensor, dirs: Tensor, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Slab-method intersection with an axis-aligned box, clipped to the half-line t >= 0.

    origins, dirs: [..., 3]; lo, hi: [3] -> near [...], far [...], hit [...] (bool).
    Missed rays get near = far = 0, so every sample of them has zero length.
    """
    inv = 1.0 / torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9), dirs)
    t0, t1 = (lo - origins) * inv, (hi - origins) * inv
    near = torch.minimum(t0, t1).amax(-1).clamp_min(0.0)
    far = torch.maximum(t0, t1).amin(-1)
    hit = far > near
    zero = torch.zeros_like(near)
    return torch.where(hit, near, zero), torch.where(hit, far, zero), hit


def stratified_samples(
    near: Tensor,
    far: Tensor,
    n: int,
    perturb: bool = True,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """One sample per equal bin of [near, far]; jittered in training, bin centres otherwise.

    near, far: [R] -> t [R, n], deltas [R, n] (the bin widths, summing to far - near).
    """
    frac = torch.linspace(0.0, 1.0, n + 1, device=near.device)
    edges = near[..., None] + (far - near)[..., None] * frac
    u = (
        torch.rand(edges[..., 1:].shape, device=near.device, generator=generator)
        if perturb
        else torch.full_like(edges[..., 1:], 0.5)
    )
    t = edges[..., :-1] + u * (edges[..., 1:] - edges[..., :-1])
    return t, edges[..., 1:] - edges[..., :-1]


def grow(masks: Tensor, radius: int) -> Tensor:
    """Square dilation by `radius` pixels: a row then a column max-pool, the same result as one
    (2r+1)^2 pool at a fifth of its cost for r = 10. masks [N, C, H, W] float -> same shape."""
    if radius <= 0:
        return masks
    k = 2 * radius + 1
    rows = F.max_pool2d(masks, (1, k), 1, (0, radius))
    return F.max_pool2d(rows, (k, 1), 1, (radius, 0))


def positional_encoding(x: Tensor, freqs: int) -> Tensor:
    """NeRF's gamma(x) = (x, sin(2^l pi x), cos(2^l pi x)), l < freqs.

    x: [..., d] -> [..., d (1 + 2 freqs)].
    """
    scales = (2.0 ** torch.arange(freqs, device=x.device, dtype=x.dtype)) * torch.pi
    xs = (x[..., None, :] * scales[:, None]).flatten(-2)
    return torch.cat([x, torch.sin(xs), torch.cos(xs)], -1)


def volume_render(sigma: Tensor, rgb: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Quadrature of C(r) = int T(a) sigma c da (Max 1995; Mildenhall et al. 2020, eq. 3).

    sigma: [..., S] >= 0; rgb: [..., S, 3]; deltas: [..., S]
    -> colour [..., 3] (black background), weights [..., S], opacity [..., ].
    alpha_i = 1 - exp(-sigma_i delta_i); T_i = prod_{j<i} (1 - alpha_j); w_i = T_i alpha_i.
    """
    tau = sigma * deltas
    alpha = 1.0 - torch.exp(-tau)
    transmittance = torch.exp(-torch.cumsum(tau, -1) + tau)  # exclusive cumulative sum
    weights = transmittance * alpha
    return (weights[..., None] * rgb).sum(-2), weights, weights.sum(-1)


def compose(sigma: Tensor, rgb: Tensor) -> tuple[Tensor, Tensor]:
    """Compose object fields in 3D: sigma = sum_j sigma_j, c = sum_j sigma_j c_j / sigma.

    sigma: [m, ...]; rgb: [m, ..., 3] -> sigma [...], rgb [..., 3]. Where sigma = 0 the colour
    is the plain mean (any value is invisible there; the guard only keeps gradients finite).
    """
    total = sigma.sum(0)
    weighted = (sigma[..., None] * rgb).sum(0)
    safe = total[..., None].clamp_min(1e-10)
    mean = rgb.mean(0)
    return total, torch.where(total[..., None] > 1e-10, weighted / safe, mean)


def chunked(fn: Callable[..., Tensor], chunk: int) -> Callable[..., Tensor]:
    """Wrap fn(*tensors) so it runs over dim 0 in pieces of `chunk` rows and concatenates."""

    def run(*xs: Tensor) -> Tensor:
        n = xs[0].shape[0]
        return torch.cat([fn(*(x[i : i + chunk] for x in xs)) for i in range(0, n, chunk)], 0)

    return run


def look_at(eye: Tensor, target: Tensor, focal: float, res: tuple[int, int]) -> Tensor:
    """Pinhole camera at `eye` looking at `target`, world up +z, principal point at the centre.

    eye, target: [3] -> P = K [R | t]: [3, 4] (camera x = image right, y = image down).
    """
    f = target - eye
    f = f / f.norm()
    up = torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype, device=eye.device)
    r = torch.linalg.cross(f, up)
    if r.norm() < 1e-6:  # looking straight up/down: any right vector will do
        r = torch.tensor([1.0, 0.0, 0.0], dtype=eye.dtype, device=eye.device)
    r = r / r.norm()
    d = torch.linalg.cross(f, r)
    rot = torch.stack([r, d, f])
    h, w = res
    k = torch.tensor([[focal, 0, w / 2], [0, focal, h / 2], [0, 0, 1]], dtype=eye.dtype)
    return k.to(eye.device) @ torch.cat([rot, -(rot @ eye)[:, None]], 1)
