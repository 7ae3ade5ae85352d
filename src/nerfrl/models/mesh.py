"""What a latent knows in 3D: the surfaces a NeRF decoder's field holds for one sample's latents,
and how close they are to the true objects.

Each object's density sigma_j(x, z_j) is evaluated on a regular grid over the workspace box (the
only region the decoder ever renders; outside it nothing is drawn), a surface is extracted where
it crosses a level by marching cubes, and it is scored against ground truth
(`nerfrl.envs.geometry`): volumetric IoU of the occupied grid points, symmetric Chamfer distance
of surface samples and the error of the volume centroid.

The level: volume rendering turns density into opacity alpha = 1 - exp(-sigma delta) per ray
segment. The surface is put where a segment one grid cell long turns half opaque,
sigma = ln 2 / h, with h the geometric mean of the cell's sides. Denser levels drop thin parts a
render still shows; lighter ones keep haze a render fades out. The level is tied to the grid so
that a cell counts as occupied exactly when a ray crossing it would be stopped more than half.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree
from scipy.stats import qmc
from skimage.measure import marching_cubes
from torch import Tensor

from nerfrl.models import nerf
from nerfrl.models.decoders.base import Decoder

COMPOSED = "composed"  # name of the composed scene's mesh in files and reports
CAP = 1e-3  # cells between the box face and the cap of a solid it cuts


class Solid(Protocol):
    """Ground truth of one object (`nerfrl.envs.geometry.ObjectGeometry` is one)."""

    @property
    def mesh(self) -> trimesh.Trimesh: ...

    def contains(self, points: np.ndarray) -> np.ndarray: ...

    def surface_points(self, n: int, seed: int = 0) -> np.ndarray: ...


@dataclass(frozen=True)
class Grid:
    """res^3 points spanning the box lo..hi [3], corners included (anisotropic when the box is)."""

    lo: np.ndarray
    hi: np.ndarray
    res: int

    @property
    def spacing(self) -> np.ndarray:
        """Cell sides [3] (metres)."""
        return (self.hi - self.lo) / (self.res - 1)

    @property
    def level(self) -> float:
        """sigma = ln 2 / h: a ray segment one cell long reaches 50% opacity (module docstring)."""
        return math.log(2.0) / float(np.prod(self.spacing) ** (1 / 3))

    @cached_property
    def points(self) -> np.ndarray:
        """[res^3, 3], x-major (index [i, j, k] of a [res, res, res] array)."""
        axes = [np.linspace(a, b, self.res) for a, b in zip(self.lo, self.hi, strict=True)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


@dataclass(frozen=True)
class Surface:
    """One extracted surface: `mesh` (world metres, vertex colours from the field), `occupied`
    bool [res, res, res] (density above the level), whether the mesh is closed and a `note`
    that says why not, or where it was capped."""

    mesh: trimesh.Trimesh
    occupied: np.ndarray
    watertight: bool
    note: str


@dataclass(frozen=True)
class Extraction:
    """Every object's surface (keyed by object name, in latent order) and the composed scene's
    (the summed density, which is what renders), all at one `level` on one `grid`."""

    grid: Grid
    level: float
    objects: dict[str, Surface]
    composed: Surface

    @property
    def surfaces(self) -> dict[str, Surface]:
        """Objects, then the composed scene under COMPOSED."""
        return {**self.objects, COMPOSED: self.composed}


@torch.inference_mode()
def field_values(
    field: Decoder, z: Tensor, points: np.ndarray, chunk: int = 65536
) -> tuple[np.ndarray, np.ndarray]:
    """Density sigma [m, P] and colour rgb [m, P, 3] of every latent of z [m, k] at world
    points [P, 3], `chunk` points per call of the decoder's field (`has_field`)."""

    def call(p: Tensor) -> Tensor:  # [n, 3] -> [n, m, 4]
        sigma, rgb = field.query(p[None, :, None], z[None])
        return torch.cat([sigma[0, :, :, 0, None], rgb[0, :, :, 0]], -1).transpose(0, 1)

    if len(points) == 0:
        return np.zeros((z.shape[0], 0)), np.zeros((z.shape[0], 0, 3))
    pts = torch.as_tensor(points, dtype=torch.float32, device=field.box()[0].device)
    out = nerf.chunked(call, chunk)(pts).float().cpu().numpy().transpose(1, 0, 2)
    return out[..., 0], out[..., 1:]


def extract_surface(sigma: np.ndarray, grid: Grid, level: float) -> trimesh.Trimesh:
    """Surface where the density grid sigma [res, res, res] crosses `level`, in world metres;
    empty when it never does. Nothing is rendered outside the box, so a solid the box cuts is
    capped on the box's faces: one layer of padding whose density falls from each occupied
    boundary point so steeply that the crossing lies CAP cells outside it (a zero pad would put
    the cap up to a cell out). The mesh stays closed."""
    if not (sigma > level).any():
        return trimesh.Trimesh()
    edge = np.pad(sigma, 1, mode="edge")
    padded = np.where(edge > level, edge - (edge - level) / CAP, 0.0)
    padded[1:-1, 1:-1, 1:-1] = sigma
    verts, faces, _, _ = marching_cubes(
        padded, level, spacing=tuple(grid.spacing), allow_degenerate=False
    )
    # skimage winds the faces of a dense inside inwards
    return trimesh.Trimesh(verts + grid.lo - grid.spacing, faces[:, ::-1])


def _status(mesh: trimesh.Trimesh, occupied: np.ndarray) -> tuple[bool, str]:
    """(watertight, note) of an extracted mesh."""
    if mesh.is_empty:
        return False, "no surface: the density never exceeds the level"
    if not mesh.is_watertight:
        uses = np.bincount(mesh.edges_unique_inverse)
        return False, (
            f"not closed: {int((uses == 1).sum())} edges bound one face, "
            f"{int((uses > 2).sum())} more than two"
        )
    faces = [
        occupied[0],
        occupied[-1],
        occupied[:, 0],
        occupied[:, -1],
        occupied[..., 0],
        occupied[..., -1],
    ]
    if any(f.any() for f in faces):
        return True, "closed; capped where it meets the workspace boundary"
    return True, "closed"


def extract(
    field: Decoder,
    z: Tensor,
    objects: Sequence[str],
    res: int = 64,
    level: float | None = None,
    chunk: int = 65536,
) -> Extraction:
    """Surfaces of one sample's latents z [m, k] (named `objects`, in latent order) on a res^3
    grid over the field's box, at `level` (default: the grid's ln 2 / h). Vertex colours are the
    field's rgb there (the composed colour for the composed scene)."""
    if len(objects) != z.shape[0]:
        raise ValueError(f"{len(objects)} object names for {z.shape[0]} latents")
    lo, hi = (x.detach().cpu().double().numpy() for x in field.box())
    grid = Grid(lo, hi, res)
    level = grid.level if level is None else float(level)
    sigma = field_values(field, z, grid.points, chunk)[0].reshape(len(objects), res, res, res)
    fields = [*sigma, sigma.sum(0)]
    surfaces = []
    for j, s in enumerate(fields):
        mesh = extract_surface(s, grid, level)
        occupied = s > level
        if mesh.is_empty:
            surfaces.append(Surface(mesh, occupied, *_status(mesh, occupied)))
            continue
        verts = np.clip(mesh.vertices, grid.lo, grid.hi)
        if j < len(objects):  # an object's colour needs only its own latent
            rgb = field_values(field, z[j : j + 1], verts, chunk)[1][0]
        else:
            s_v, rgb_v = field_values(field, z, verts, chunk)
            rgb = nerf.compose(torch.from_numpy(s_v), torch.from_numpy(rgb_v))[1].numpy()
        rgba = np.concatenate([np.clip(rgb, 0.0, 1.0) * 255, np.full((len(verts), 1), 255)], 1)
        mesh.visual.vertex_colors = rgba.round().astype(np.uint8)
        surfaces.append(Surface(mesh, occupied, *_status(mesh, occupied)))
    return Extraction(grid, level, dict(zip(objects, surfaces[:-1], strict=True)), surfaces[-1])


def solid_centroid(
    solid: Solid, lo: np.ndarray, hi: np.ndarray, points: int = 2**16
) -> np.ndarray | None:
    """Volume centroid [3] of the part of `solid` inside the box lo..hi, from `points` Sobol
    points over its bounds (a regular grid aliases thin parts: at 64 cells a hook's 5 mm pole
    moved its centroid by 2-6 mm, Sobol points stay within 0.5 mm); None when none of it is
    inside."""
    a = np.maximum(solid.mesh.bounds[0], lo)
    b = np.minimum(solid.mesh.bounds[1], hi)
    if (b <= a).any():
        return None
    pts = a + qmc.Sobol(3, scramble=False).random(points) * (b - a)
    inside = solid.contains(pts)
    return pts[inside].mean(0) if inside.any() else None


def _centroid(surface: Surface, grid: Grid) -> np.ndarray | None:
    """Volume centroid of the extracted solid: the closed mesh's, else its occupied points'."""
    if surface.watertight and surface.mesh.volume > 0:
        return np.asarray(surface.mesh.center_mass)
    occupied = surface.occupied.reshape(-1)
    return grid.points[occupied].mean(0) if occupied.any() else None


def object_metrics(
    surface: Surface, truth: Solid, grid: Grid, samples: int = 20000, seed: int = 0
) -> dict[str, float]:
    """iou (occupied grid points vs points inside the truth), chamfer_mm (mean of the two mean
    nearest-neighbour distances between surface samples, truth restricted to the box) and
    centroid_mm (volume centroids). No surface: IoU 0 (it is defined: nothing was found),
    Chamfer and centroid NaN; no truth inside the box: all NaN."""
    nan = float("nan")
    inside = truth.contains(grid.points)
    occupied = surface.occupied.reshape(-1)
    union = int((inside | occupied).sum())
    iou = float((inside & occupied).sum() / union) if union else nan
    true_pts = truth.surface_points(samples, seed)
    true_pts = true_pts[((true_pts >= grid.lo) & (true_pts <= grid.hi)).all(1)]
    true_c = solid_centroid(truth, grid.lo, grid.hi)
    found_c = _centroid(surface, grid)
    if surface.mesh.is_empty or len(true_pts) == 0 or true_c is None or found_c is None:
        return {"iou": iou, "chamfer_mm": nan, "centroid_mm": nan}
    found_pts = trimesh.sample.sample_surface(surface.mesh, samples, seed=seed)[0]
    there = cKDTree(true_pts).query(found_pts)[0].mean()
    back = cKDTree(found_pts).query(true_pts)[0].mean()
    return {
        "iou": iou,
        "chamfer_mm": float(500.0 * (there + back)),
        "centroid_mm": float(1000.0 * np.linalg.norm(found_c - true_c)),
    }


def _mean(values: Sequence[float]) -> float:
    """Mean of the finite values; NaN when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def geometry_report(
    field: Decoder,
    latents: Tensor,
    scenes: Sequence[Mapping[str, Solid]],
    objects: Sequence[str],
    res: int = 64,
    level: float | None = None,
    samples: int = 20000,
) -> dict[str, float]:
    """Geometric accuracy over held-out samples: latents [N, m, k] and each sample's ground truth
    (object name -> Solid; a global latent is scored against one solid of all objects).

    Per object: iou_<o>, chamfer_mm_<o>, centroid_mm_<o> (means over the samples with a surface
    for the last two) and empty_<o> (share of samples without one); iou_mean, chamfer_mm_mean,
    centroid_mm_mean over objects."""
    if len(scenes) != latents.shape[0]:
        raise ValueError(f"{len(scenes)} scenes for {latents.shape[0]} latents")
    rows: dict[str, list[float]] = {}
    for z, truth in zip(latents, scenes, strict=True):
        ex = extract(field, z, objects, res, level)
        for obj, surface in ex.objects.items():
            for key, v in object_metrics(surface, truth[obj], ex.grid, samples).items():
                rows.setdefault(f"{key}_{obj}", []).append(v)
            rows.setdefault(f"empty_{obj}", []).append(float(surface.mesh.is_empty))
    out = {key: _mean(v) for key, v in rows.items()}
    for key in ("iou", "chamfer_mm", "centroid_mm"):
        out[f"{key}_mean"] = _mean([out[f"{key}_{obj}"] for obj in objects])
    return out


def write_meshes(extraction: Extraction, out_dir: Path) -> dict[str, dict[str, object]]:
    """<name>.ply and <name>.glb per object and for COMPOSED (empty surfaces get no file), and
    meshes.json: the level, grid and per mesh its files, faces, watertightness and note.
    Returns the meshes.json content."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    listing: dict[str, dict[str, object]] = {}
    for name, s in extraction.surfaces.items():
        files = [] if s.mesh.is_empty else [f"{name}.ply", f"{name}.glb"]
        for f in files:
            s.mesh.export(out_dir / f)
        listing[name] = {
            "files": files,
            "faces": len(s.mesh.faces),
            "watertight": s.watertight,
            "note": s.note,
        }
    g = extraction.grid
    (out_dir / "meshes.json").write_text(
        json.dumps(
            {
                "level": extraction.level,
                "grid": {"lo": g.lo.tolist(), "hi": g.hi.tolist(), "res": g.res},
                "meshes": listing,
            },
            indent=1,
        )
    )
    return listing


def pixel_rays(camera: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre of an h x w image, row-major, for P [3, 4] (in float64,
    `nerf.pixel_centres` and `nerf.camera_rays`): origins [h*w, 3], unit directions [h*w, 3]."""
    pix = nerf.pixel_centres(h, w).double()
    origins, dirs = nerf.camera_rays(torch.as_tensor(np.asarray(camera, np.float64)), pix)
    return origins.numpy(), dirs.numpy()


def raycast(
    meshes: Sequence[trimesh.Trimesh], camera: np.ndarray, h: int, w: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First surface hit through every pixel centre: which mesh (owner [h, w], -1 for none),
    which of its faces (face [h, w]) and |cos| of the angle between ray and face normal
    (shade [h, w]); owner == j is mesh j's visible mask, as a segmentation render draws it.
    Each mesh is cast on its own: trimesh culls triangles by the ray's box within the mesh's
    bounds, which stay tight per object and grow loose over a whole scene."""
    origins, dirs = pixel_rays(camera, h, w)
    depth = np.full(h * w, np.inf)
    owner, face, shade = np.full(h * w, -1), np.full(h * w, -1), np.zeros(h * w)
    for j, mesh in enumerate(meshes):
        if mesh.is_empty:
            continue
        tri, ray, loc = mesh.ray.intersects_id(
            origins, dirs, multiple_hits=False, return_locations=True
        )
        if len(ray) == 0:
            continue
        dist = ((loc - origins[ray]) * dirs[ray]).sum(1)
        near = dist < depth[ray]
        tri, ray = tri[near], ray[near]
        depth[ray], owner[ray], face[ray] = dist[near], j, tri
        shade[ray] = np.abs((mesh.face_normals[tri] * dirs[ray]).sum(1))
    return owner.reshape(h, w), face.reshape(h, w), shade.reshape(h, w)


def _picture(
    meshes: Sequence[trimesh.Trimesh],
    colours: Sequence[np.ndarray | None],
    camera: np.ndarray,
    h: int,
    w: int,
) -> np.ndarray:
    """Lambert-shaded image [h, w, 3] in [0, 1] on white: mesh j in colours[j] (rgb [3]), or in
    its own face colours when None."""
    owner, face, shade = raycast(meshes, camera, h, w)
    img = np.ones((h, w, 3))
    for j, (mesh, colour) in enumerate(zip(meshes, colours, strict=True)):
        hit = owner == j
        if not hit.any():  # an empty mesh (no surface) or one out of view
            continue
        base = colour if colour is not None else mesh.visual.face_colors[face[hit], :3] / 255.0
        img[hit] = base * (0.35 + 0.65 * shade[hit])[:, None]
    return img


def plot_meshes(
    extraction: Extraction,
    truth: Mapping[str, Solid],
    cameras: np.ndarray,
    size: tuple[int, int],
    path: Path,
    scale: int = 2,
) -> None:
    """PNG: per camera [V, 3, 4] (images of `size` (h, w), drawn `scale` x larger), the true
    objects, the extracted ones (one colour per object in both) and the composed extraction in
    the field's colours, ray-cast through the dataset's own cameras."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    names = list(extraction.objects)
    palette = [np.asarray(plt.get_cmap("tab10")(i)[:3]) for i in range(len(names))]
    h, w = size[0] * scale, size[1] * scale
    columns = [
        ("ground truth", [truth[n].mesh for n in names], palette),
        ("extracted", [extraction.objects[n].mesh for n in names], palette),
        ("extracted, composed, field colours", [extraction.composed.mesh], [None]),
    ]
    fig, axes = plt.subplots(
        len(cameras), len(columns), squeeze=False, figsize=(3 * len(columns), 3 * len(cameras))
    )
    for v, camera in enumerate(cameras):
        cam = np.diag([scale, scale, 1.0]) @ np.asarray(camera, np.float64)
        for c, (title, meshes, colours) in enumerate(columns):
            ax = axes[v, c]
            ax.imshow(_picture(meshes, colours, cam, h, w))
            ax.set_xticks([])
            ax.set_yticks([])
            if v == 0:
                ax.set_title(title, fontsize=9)
    fig.legend(
        handles=[Patch(color=p, label=n) for n, p in zip(names, palette, strict=True)],
        loc="lower center",
        ncol=len(names),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(
        f"surfaces at sigma = {extraction.level:.3g} / m on a {extraction.grid.res}^3 grid",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
