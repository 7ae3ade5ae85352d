"""A mujoco-free dataset for the tests: two analytic spheres in the collect schema."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import zarr

from nerfrl.models import nerf


def write_synthetic(
    path: Path,
    n: int = 8,
    views: int = 4,
    res: int = 16,
    perturbed: bool = False,
    seed: int = 0,
    chunk: int = 1,
) -> Path:
    """A mujoco-free dataset in the collect schema: two Lambertian spheres (red, blue) at random
    places in a 0.5 m workspace, ray-traced analytically with the camera convention; masks are
    the visible pixels of each sphere; two samples per episode; `chunk` samples per Zarr chunk."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-0.25, -0.25, 0.0]), np.array([0.25, 0.25, 0.5])
    colours = np.array([[0.9, 0.2, 0.1], [0.1, 0.3, 0.9]])
    centre = torch.tensor((lo + hi) / 2, dtype=torch.float64)

    def cameras(jitter: float) -> np.ndarray:
        cams = []
        for v in range(views):
            a = 2 * np.pi * v / views + 0.3 + jitter * rng.standard_normal()
            eye = centre + torch.tensor([1.2 * np.cos(a), 1.2 * np.sin(a), 0.6])
            cams.append(nerf.look_at(eye, centre, 2.2 * res, (res, res)).numpy())
        return np.stack(cams).astype(np.float32)

    def render(cams: np.ndarray, c: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pix = nerf.pixel_centres(res, res).double()
        o, d = nerf.camera_rays(torch.from_numpy(cams).double(), pix.expand(views, -1, 2))
        o, d = o.numpy(), d.numpy()  # [V, P, 3]
        oc = o[:, :, None] - c  # [V, P, m, 3]
        b = (oc * d[:, :, None]).sum(-1)
        disc = b**2 - (oc**2).sum(-1) + r**2
        t = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        t = np.where(t > 0, t, np.inf)
        first = t.argmin(-1)
        hit = np.isfinite(t.min(-1))
        x = o + t.min(-1, keepdims=True).clip(max=1e3) * d
        normal = (x - c[first]) / r[first][..., None]
        light = np.array([0.3, 0.2, 0.93])
        shade = 0.35 + 0.65 * np.clip(normal @ light, 0, 1)
        img = np.where(hit[..., None], colours[first] * shade[..., None], 0.0)
        masks = np.stack([hit & (first == j) for j in range(2)], 1)  # [V, m, P]
        return (
            (img.reshape(views, res, res, 3) * 255).round().astype(np.uint8),
            masks.reshape(views, 2, res, res),
        )

    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("images", "masks", "cameras")}
    prow: dict[str, list[np.ndarray]] = {k: [] for k in ("images", "masks", "cameras")}
    state = []
    base = cameras(0.0)
    for _ in range(n):
        r = rng.uniform(0.06, 0.1, 2)
        c = rng.uniform(lo + 0.1, hi - 0.1, (2, 3))
        for dst, cams in ((rows, base), (prow, cameras(0.05))):
            if dst is prow and not perturbed:
                continue
            img, msk = render(cams, c, r)
            dst["images"].append(img)
            dst["masks"].append(msk)
            dst["cameras"].append(cams)
        state.append(np.concatenate([c.ravel(), r]).astype(np.float32))
    g = zarr.open_group(str(path), mode="w")
    arrays = {k: np.stack(v) for k, v in rows.items()}
    if perturbed:
        arrays |= {f"perturbed_{k}": np.stack(v) for k, v in prow.items()}
    arrays |= {
        "state": np.stack(state),
        "keypoints": np.stack(state)[:, :6].reshape(n, 2, 3),
        "shape_params": np.stack(state)[:, 6:],
        "episode": np.arange(n, dtype=np.int64) // 2,
        "step": np.arange(n, dtype=np.int64) % 2,
    }
    for k, a in arrays.items():
        g.create_array(k, data=a, chunks=(chunk, *a.shape[1:]))
    g.attrs.update(
        env="spheres",
        objects=["red", "blue"],
        views=views,
        res=[res, res],
        camera_names=[f"cam{v}" for v in range(views)],
        convention="P = K [R | t]",
        workspace=[lo.tolist(), hi.tolist()],
        single_shape=False,
        seed=seed,
        n=n,
        perturbed_views=perturbed,
    )
    return Path(path)
