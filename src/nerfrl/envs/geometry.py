"""Ground-truth surfaces of a scene: one trimesh per object in world coordinates, built from the
MuJoCo model's rendered geoms as they stand in `data`. They are what the shapes a latent decodes
to are scored against (`nerfrl.models.mesh`), so each object also answers inside/outside queries
and samples its outer surface exactly, which a concatenation of overlapping pieces cannot.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np
import trimesh

from nerfrl.envs.scene import NerfrlEnv

SECTIONS = 32  # circle segments of cylinders and capsules (0.5% radial error; MuJoCo draws 16)
COINCIDE = 1e-6  # metres: closer than this to another part's face is on it
SPHERE_SUBDIVISIONS = 3  # icosphere levels (642 vertices, 0.3% radial error)
KINDS = {
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}


@dataclass(frozen=True)
class Part:
    """One geom: `kind` (a KINDS value), MuJoCo's `size` [3], pose `pos` [3] and `rot` [3, 3]
    (local to world), and its closed surface `mesh` in world coordinates."""

    kind: str
    size: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    mesh: trimesh.Trimesh

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """bool [N]: which world points [N, 3] lie in the solid shrunk by `margin` metres
        (negative: grown; mesh geoms ignore it). Analytic for primitives: exact, and far faster
        than ray parity on the tessellation."""
        p = (np.asarray(points, np.float64) - self.pos) @ self.rot  # world -> local
        s = self.size - margin
        if self.kind == "box":
            return (np.abs(p) <= s).all(1)
        if self.kind == "sphere":
            return (p**2).sum(1) <= s[0] ** 2
        if self.kind == "ellipsoid":
            return ((p / s) ** 2).sum(1) <= 1.0
        radial = p[:, 0] ** 2 + p[:, 1] ** 2
        if self.kind == "cylinder":
            return (radial <= s[0] ** 2) & (np.abs(p[:, 2]) <= s[1])
        if self.kind == "capsule":
            excess = np.maximum(np.abs(p[:, 2]) - self.size[1], 0.0)
            return radial + excess**2 <= s[0] ** 2
        return self.mesh.contains(points)


@dataclass(frozen=True)
class ObjectGeometry:
    """An object's geoms. The solid is their union; `mesh` concatenates their surfaces (faces
    inside the union included), `surface_points` samples only the union's outer surface."""

    name: str
    parts: tuple[Part, ...]

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """All parts' surfaces as one mesh (world coordinates)."""
        return trimesh.util.concatenate([p.mesh for p in self.parts])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """bool [N]: which world points [N, 3] lie in any part."""
        inside = np.zeros(len(points), bool)
        for part in self.parts:
            inside |= part.contains(points)
        return inside

    def surface_points(self, n: int, seed: int = 0) -> np.ndarray:
        """About `n` points [n', 3] spread uniformly over the union's outer surface: area-weighted
        samples of every part, less those inside another part. Where two parts' faces coincide
        (a handle bar flush with another) only the first part's samples are kept."""
        points, faces = trimesh.sample.sample_surface(self.mesh, n, seed=seed)
        owner = np.repeat(np.arange(len(self.parts)), [len(p.mesh.faces) for p in self.parts])
        owner = owner[faces]
        keep = np.ones(len(points), bool)
        for k, part in enumerate(self.parts):
            other = owner != k
            inside = part.contains(points[other], COINCIDE)
            touch = (owner[other] > k) & part.contains(points[other], -COINCIDE)
            keep[other] &= ~(inside | touch)
        return points[keep]


def _primitive(kind: str, size: np.ndarray, model: mujoco.MjModel, geom: int) -> trimesh.Trimesh:
    """Surface of one geom in its own frame."""
    if kind == "box":
        return trimesh.creation.box(extents=2 * size)
    if kind == "sphere":
        return trimesh.creation.icosphere(SPHERE_SUBDIVISIONS, radius=size[0])
    if kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(SPHERE_SUBDIVISIONS)
        mesh.apply_scale(size)
        return mesh
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=SECTIONS)
    if kind == "capsule":
        return trimesh.creation.capsule(
            height=2 * size[1], radius=size[0], count=[SECTIONS // 2, SECTIONS]
        )
    mesh_id = model.geom_dataid[geom]
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    return trimesh.Trimesh(
        model.mesh_vert[v0 : v0 + nv].astype(np.float64),
        model.mesh_face[f0 : f0 + nf],
        process=False,
    )


def part_of(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> Part:
    """Geom `geom` posed as in `data` (after mj_forward or mj_kinematics)."""
    kind = KINDS.get(int(model.geom_type[geom]))
    if kind is None:
        name = mujoco.mjtGeom(int(model.geom_type[geom])).name
        raise ValueError(f"geom {geom} ({model.geom(geom).name!r}) has type {name}: no mesh")
    size = model.geom_size[geom].astype(np.float64)
    pos = data.geom_xpos[geom].astype(np.float64)
    rot = data.geom_xmat[geom].reshape(3, 3).astype(np.float64)
    mesh = _primitive(kind, size, model, geom)
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rot, pos
    mesh.apply_transform(transform)
    return Part(kind, size, pos, rot, mesh)


def rendered(model: mujoco.MjModel) -> np.ndarray:
    """bool [ngeom]: geoms the renderer draws (visible group under its default MjvOption, not
    fully transparent); the others never reach an image or a mask."""
    groups = np.asarray(mujoco.MjvOption().geomgroup, bool)
    return groups[np.clip(model.geom_group, 0, len(groups) - 1)] & (model.geom_rgba[:, 3] > 0)


def object_geometry(env: NerfrlEnv) -> dict[str, ObjectGeometry]:
    """Each object's rendered geoms as they stand now, keyed (and ordered) by `env.objects`."""
    drawn = rendered(env.model)
    return {
        obj: ObjectGeometry(
            obj,
            tuple(
                part_of(env.model, env.data, int(g))
                for g in np.flatnonzero(env.geoms_of(obj) & drawn)
            ),
        )
        for obj in env.objects
    }


def occluder_geometry(env: NerfrlEnv) -> ObjectGeometry:
    """Rendered geoms of no object (a table), which can hide objects from a camera. Planes are
    left out: infinite, they have no mesh, and every camera looks down on them."""
    m = env.model
    free = (env.geom_obj < 0) & rendered(m) & (m.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
    return ObjectGeometry(
        "occluders", tuple(part_of(m, env.data, int(g)) for g in np.flatnonzero(free))
    )


def sample_geometry(
    env: NerfrlEnv, shape_params: np.ndarray, state: np.ndarray, keypoints: np.ndarray
) -> dict[str, ObjectGeometry]:
    """Ground truth of one recorded sample (a dataset's `shape_params`, `state`, `keypoints`
    rows): `env` is rebuilt and posed as it was when the sample was rendered."""
    env.restore(shape_params, state, keypoints)
    return object_geometry(env)


def merged(geo: dict[str, ObjectGeometry]) -> dict[str, ObjectGeometry]:
    """One solid "scene" of every object: what a global latent is scored against."""
    return {"scene": ObjectGeometry("scene", tuple(p for g in geo.values() for p in g.parts))}
