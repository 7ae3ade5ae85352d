"""Dataset access: the Zarr group written by `collect` (README, "The artifact store"), split,
batches."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import zarr
from torch import Tensor


@dataclass(frozen=True)
class DataSpec:
    """What an encoder trained on this data expects as input."""

    env: str
    objects: tuple[str, ...]
    views: int
    res: tuple[int, int]
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]]
    perturbed: bool
    n: int


@dataclass(frozen=True)
class Dataset:
    """All arrays in memory (uint8 images / bool masks: a 10k-sample set fits in ~1 GB)."""

    spec: DataSpec
    images: np.ndarray  # uint8 [N, V, H, W, 3]
    masks: np.ndarray  # bool [N, V, m, H, W]
    cameras: np.ndarray  # float32 [N, V, 3, 4]
    episode: np.ndarray  # int64 [N]
    perturbed_images: np.ndarray | None = None
    perturbed_masks: np.ndarray | None = None
    perturbed_cameras: np.ndarray | None = None
    keypoints: np.ndarray | None = None  # float32 [N, K, 3] expert keypoints, when collected
    state: np.ndarray | None = None  # float32 [N, S] the env's state vector, when collected
    shape_params: np.ndarray | None = None  # float32 [N, P] each sample's object shapes


@dataclass(frozen=True)
class Batch:
    """Float tensors of B samples: images [B, V, H, W, 3] in [0, 1], masks [B, V, m, H, W],
    cameras [B, V, 3, 4]; the perturbed_* views when the dataset has them."""

    images: Tensor
    masks: Tensor
    cameras: Tensor
    perturbed_images: Tensor | None = None
    perturbed_masks: Tensor | None = None
    perturbed_cameras: Tensor | None = None

    @property
    def target(self) -> Tensor:
        """Reconstruction target I o M_tot: [B, V, H, W, 3]."""
        return self.images * self.masks.amax(2)[..., None]


def data_path(artifact: Path) -> Path:
    """The Zarr group inside a collect artifact (or the group itself)."""
    artifact = Path(artifact)
    return artifact / "data.zarr" if (artifact / "data.zarr").exists() else artifact


def read_spec(artifact: Path) -> DataSpec:
    """Group attributes as a DataSpec."""
    a = zarr.open_group(str(data_path(artifact)), mode="r").attrs
    lo, hi = a["workspace"]
    return DataSpec(
        env=str(a["env"]),
        objects=tuple(a["objects"]),
        views=int(a["views"]),
        res=(int(a["res"][0]), int(a["res"][1])),
        workspace=(tuple(map(float, lo)), tuple(map(float, hi))),
        perturbed=bool(a.get("perturbed_views", False)),
        n=int(a["n"]),
    )


def load(artifact: Path) -> Dataset:
    """Read the whole dataset into memory."""
    g = zarr.open_group(str(data_path(artifact)), mode="r")
    spec = read_spec(artifact)
    extra = {}
    if spec.perturbed and "perturbed_images" in g:
        extra = {k: np.asarray(g[k][:]) for k in ("perturbed_images", "perturbed_masks",
                                                 "perturbed_cameras")}  # fmt: skip
    return Dataset(
        spec=spec,
        images=np.asarray(g["images"][:]),
        masks=np.asarray(g["masks"][:]).astype(bool),
        cameras=np.asarray(g["cameras"][:], dtype=np.float32),
        episode=np.asarray(g["episode"][:], dtype=np.int64),
        keypoints=np.asarray(g["keypoints"][:], dtype=np.float32) if "keypoints" in g else None,
        state=np.asarray(g["state"][:], dtype=np.float32) if "state" in g else None,
        shape_params=np.asarray(g["shape_params"][:]) if "shape_params" in g else None,
        **extra,
    )


def split(episode: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/val sample indices split by episode, so near-identical consecutive frames of
    one trajectory never land on both sides. Keeps >= 1 episode in each side when possible."""
    eps = np.unique(episode)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(eps)
    n_val = min(max(1, round(len(eps) * val_fraction)), len(eps) - 1) if len(eps) > 1 else 0
    val_eps = perm[:n_val]
    is_val = np.isin(episode, val_eps)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def epoch_batches(indices: np.ndarray, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Shuffled batches covering every index once (the last one may be smaller)."""
    perm = rng.permutation(indices)
    return [perm[i : i + batch] for i in range(0, len(perm), batch)]


def _t(x: np.ndarray | None, device: torch.device, scale: float | None = None) -> Tensor | None:
    if x is None:
        return None
    t = torch.from_numpy(np.ascontiguousarray(x)).to(device)
    return t.float() / scale if scale else t.float()


def to_batch(ds: Dataset, idx: np.ndarray, device: torch.device | str = "cpu") -> Batch:
    """Samples `idx` as float tensors on `device`."""
    dev = torch.device(device)
    pert = ds.perturbed_images is not None
    return Batch(
        images=_t(ds.images[idx], dev, 255.0),
        masks=_t(ds.masks[idx], dev),
        cameras=_t(ds.cameras[idx], dev),
        perturbed_images=_t(ds.perturbed_images[idx], dev, 255.0) if pert else None,
        perturbed_masks=_t(ds.perturbed_masks[idx], dev) if pert else None,
        perturbed_cameras=_t(ds.perturbed_cameras[idx], dev) if pert else None,
    )


def write_synthetic(
    path: Path,
    n: int = 8,
    views: int = 4,
    res: int = 16,
    perturbed: bool = False,
    seed: int = 0,
) -> Path:
    """A mujoco-free dataset in the collect schema: two Lambertian spheres (red, blue) at random
    places in a 0.5 m workspace, ray-traced analytically with the camera convention; masks are
    the visible pixels of each sphere; two samples per episode. For tests and benchmarks."""
    from nerfrl.models import nerf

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
        g.create_array(k, data=a, chunks=(1, *a.shape[1:]))
    g.attrs.update(
        env="spheres", objects=["red", "blue"], views=views, res=[res, res],
        camera_names=[f"cam{v}" for v in range(views)], convention="P = K [R | t]",
        workspace=[lo.tolist(), hi.tolist()], single_shape=False, seed=seed, n=n,
        perturbed_views=perturbed,
    )  # fmt: skip
    return Path(path)
