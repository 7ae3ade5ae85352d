"""Mesh extraction and geometric accuracy on fields whose answer is known: balls of density."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from torch import Tensor

from nerfrl.models import nerf
from nerfrl.models.decoders.base import Decoder
from nerfrl.models.mesh import (
    COMPOSED,
    Extraction,
    Grid,
    extract,
    geometry_report,
    object_metrics,
    pixel_rays,
    plot_meshes,
    raycast,
    write_meshes,
)

LO, HI = np.array([-0.2, -0.2, 0.0]), np.array([0.2, 0.2, 0.3])
RES = 32
GRID = Grid(LO, HI, RES)
CELL = float(np.prod(GRID.spacing) ** (1 / 3))
CENTRE = np.array([0.01, -0.02, 0.15])
RADIUS = 0.08


class Balls(Decoder):
    """Latent z_j = (centre [3], grey level) is a ball of `radius` at that centre, in that grey;
    its density ramps linearly from 0 (two cells outside) through GRID.level (on the sphere)
    upwards, scaled by `scale`. As in a NeRF decoder, an object is known by its latent alone."""

    has_field = True

    def __init__(self, radius: float = RADIUS, scale: float = 1.0) -> None:
        super().__init__()
        self.register_buffer("lo", torch.tensor(LO, dtype=torch.float32))
        self.register_buffer("hi", torch.tensor(HI, dtype=torch.float32))
        self.radius, self.scale = radius, scale

    def box(self) -> tuple[Tensor, Tensor]:
        return self.lo, self.hi

    def query(self, points: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        d = (points[:, None] - z[:, :, None, None, :3]).norm(dim=-1)  # [B, m, R, S]
        sigma = self.scale * GRID.level * (1 + (self.radius - d) / (2 * CELL)).clamp_min(0)
        rgb = z[:, :, None, None, 3:4].expand(*sigma.shape, 3)
        return sigma, rgb


def latents(*centres: np.ndarray) -> Tensor:
    """z [m, 4] of balls at `centres`, object j in grey (j + 1) / 4."""
    return torch.tensor([[*c, (j + 1) / 4] for j, c in enumerate(centres)], dtype=torch.float32)


class Ball:
    """The true solid of a ball (the mesh.Solid interface)."""

    def __init__(self, centre: np.ndarray, radius: float = RADIUS) -> None:
        self.centre, self.radius = centre, radius
        self.mesh = trimesh.creation.icosphere(3, radius=radius).apply_translation(centre)

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - self.centre, axis=1) <= self.radius

    def surface_points(self, n: int, seed: int = 0) -> np.ndarray:
        d = np.random.default_rng(seed).normal(size=(n, 3))
        return self.centre + self.radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def _extract(z: Tensor, radius: float = RADIUS, scale: float = 1.0) -> Extraction:
    return extract(Balls(radius, scale), z, [f"o{j}" for j in range(len(z))], RES)


def test_level_makes_one_cell_half_opaque() -> None:
    assert 1 - math.exp(-GRID.level * CELL) == pytest.approx(0.5)


def test_a_ball_is_recovered() -> None:
    ex = _extract(latents(CENTRE))
    surface = ex.objects["o0"]
    assert surface.watertight and surface.note == "closed"
    assert surface.mesh.volume == pytest.approx(4 / 3 * np.pi * RADIUS**3, rel=0.03)
    m = object_metrics(surface, Ball(CENTRE), ex.grid)
    assert m["iou"] >= 0.95
    assert m["chamfer_mm"] < 1.5 * 1000 * CELL
    assert m["centroid_mm"] < 0.5
    np.testing.assert_allclose(surface.mesh.visual.vertex_colors[:, :3], 64, atol=1)


def test_a_shifted_ball_has_the_expected_errors() -> None:
    """The field's ball sits 30 mm off the truth: centroid error 30 mm, IoU of two balls."""
    shift = np.array([0.03, 0.0, 0.0])
    ex = _extract(latents(CENTRE + shift))
    m = object_metrics(ex.objects["o0"], Ball(CENTRE), ex.grid)
    assert m["centroid_mm"] == pytest.approx(30.0, abs=0.5)
    d, r = 0.03, RADIUS
    lens = np.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    assert m["iou"] == pytest.approx(lens / (2 * 4 / 3 * np.pi * r**3 - lens), abs=0.03)
    assert m["chamfer_mm"] > 10.0


def test_an_empty_field_gives_nan_not_a_crash(tmp_path: Path) -> None:
    ex = _extract(latents(CENTRE), scale=0.0)
    surface = ex.objects["o0"]
    assert surface.mesh.is_empty and not surface.watertight
    assert surface.note.startswith("no surface")
    m = object_metrics(surface, Ball(CENTRE), ex.grid)
    assert m["iou"] == 0.0 and math.isnan(m["chamfer_mm"]) and math.isnan(m["centroid_mm"])
    listing = write_meshes(ex, tmp_path)
    assert listing["o0"]["files"] == [] and not list(tmp_path.glob("*.ply"))
    report = geometry_report(
        Balls(scale=0.0), latents(CENTRE)[None], [{"o0": Ball(CENTRE)}], ["o0"], res=RES
    )
    assert report["empty_o0"] == 1.0 and math.isnan(report["chamfer_mm_mean"])
    assert report["iou_o0"] == 0.0


def test_a_ball_cut_by_the_box_is_capped() -> None:
    """Half the ball below the box floor: the mesh is closed on the floor, the solid a half."""
    ex = _extract(latents(np.zeros(3)))
    surface = ex.objects["o0"]
    assert surface.watertight and "capped" in surface.note
    assert surface.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-5)
    assert surface.mesh.volume == pytest.approx(2 / 3 * np.pi * RADIUS**3, rel=0.03)


def test_report_averages_objects_and_samples() -> None:
    """Two objects, two samples whose latents move object o1 by 0 and 20 mm off its truth."""
    a, b = np.array([-0.1, 0.0, 0.1]), np.array([0.1, 0.05, 0.15])
    field = Balls(radius=0.05)
    z = torch.stack([latents(a, b), latents(a, b + [0.0, 0.02, 0.0])])
    truth = [{"o0": Ball(a, 0.05), "o1": Ball(b, 0.05)}] * 2
    r = geometry_report(field, z, truth, ["o0", "o1"], res=RES)
    assert r["centroid_mm_o0"] < 0.5
    assert r["centroid_mm_o1"] == pytest.approx(10.0, abs=0.5)  # (0 + 20) / 2
    assert r["centroid_mm_mean"] == pytest.approx((r["centroid_mm_o0"] + r["centroid_mm_o1"]) / 2)
    assert r["iou_o0"] > r["iou_o1"] and r["empty_o0"] == r["empty_o1"] == 0.0
    with pytest.raises(ValueError, match="latents"):
        extract(field, z[0], ["o0"], RES)


def test_written_meshes_load_back(tmp_path: Path) -> None:
    a, b = np.array([-0.1, 0.0, 0.1]), np.array([0.1, 0.05, 0.15])
    ex = _extract(latents(a, b), radius=0.05)
    listing = write_meshes(ex, tmp_path)
    assert set(listing) == {"o0", "o1", COMPOSED}
    for name, surface in ex.surfaces.items():
        ply = trimesh.load(tmp_path / f"{name}.ply", force="mesh")
        glb = trimesh.load(tmp_path / f"{name}.glb", force="mesh")
        for back in (ply, glb):
            assert back.is_watertight
            assert back.volume == pytest.approx(surface.mesh.volume, rel=1e-4)
        np.testing.assert_array_equal(ply.visual.vertex_colors, surface.mesh.visual.vertex_colors)
    greys = {
        name: set(np.unique(s.mesh.visual.vertex_colors[:, 0]).tolist())
        for name, s in ex.surfaces.items()
    }  # each ball in its own latent's grey
    assert greys == {"o0": {64}, "o1": {128}, COMPOSED: {64, 128}}
    saved = json.loads((tmp_path / "meshes.json").read_text())
    assert saved["grid"]["res"] == RES and saved["meshes"]["o1"]["watertight"]
    assert ex.composed.mesh.volume == pytest.approx(
        ex.objects["o0"].mesh.volume + ex.objects["o1"].mesh.volume, rel=0.02
    )
    centre = torch.tensor([0.0, 0.0, 0.15], dtype=torch.float64)
    cams = np.stack(
        [
            nerf.look_at(
                centre + torch.tensor([0.8 * np.cos(t), 0.8 * np.sin(t), 0.4], dtype=torch.float64),
                centre,
                40.0,
                (32, 32),
            ).numpy()
            for t in (0.3, 2.0)
        ]
    )
    plot_meshes(
        ex, {"o0": Ball(a, 0.05), "o1": Ball(b, 0.05)}, cams, (32, 32), tmp_path / "meshes.png"
    )
    assert Image.open(tmp_path / "meshes.png").size[0] > 300


def test_pixel_rays_follow_the_camera_convention() -> None:
    """Same rays as the NeRF's, and a ball's ray-cast silhouette has its projected area."""
    eye, centre = (
        torch.tensor([0.6, -0.4, 0.5], dtype=torch.float64),
        torch.zeros(3, dtype=torch.float64),
    )
    cam = nerf.look_at(eye, centre, 30.0, (24, 32))
    o, d = pixel_rays(cam.numpy(), 24, 32)
    o_ref, d_ref = nerf.camera_rays(cam, nerf.pixel_centres(24, 32).double())
    np.testing.assert_allclose(o, o_ref.numpy(), atol=1e-9)
    np.testing.assert_allclose(d, d_ref.numpy(), atol=1e-9)
    ball, behind = Ball(np.zeros(3), 0.1), Ball(2 * eye.numpy(), 0.1)
    owner = raycast([behind.mesh, ball.mesh], cam.numpy(), 24, 32)[0]
    assert set(np.unique(owner).tolist()) == {-1, 1}
    dist = float(eye.norm())
    disc = np.pi * (30.0 * 0.1 / math.sqrt(dist**2 - 0.1**2)) ** 2
    assert (owner == 1).sum() == pytest.approx(disc, rel=0.15)
