"""Ground-truth meshes: restored scenes, silhouettes against the renderer's masks, primitives."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nerfrl.envs import ENVS, make
from nerfrl.envs.geometry import (
    ObjectGeometry,
    object_geometry,
    occluder_geometry,
    part_of,
    rendered,
    sample_geometry,
)
from nerfrl.envs.offline import SAMPLERS
from nerfrl.models.mesh import raycast

NAMES = sorted(ENVS)
RES = 64
MIN_IOU: dict[str, list[float]] = {}  # per env and object, for the report at the end


def _recorded(name: str, count: int = 12, every: int = 5) -> list[dict[str, np.ndarray]]:
    """Samples as collect records them (the offline sampler, every `every`-th one, so push's box
    has been pushed and tilted and door's end-effector has moved)."""
    env = make(name, views=4, res=RES).unwrapped
    rng = np.random.default_rng(7)
    env.reset(seed=7)
    out = []
    for i, _ in enumerate(SAMPLERS[name](env, rng, count)):
        if i % every == every - 1:
            out.append({**env._obs(), "shape_params": env.shape_params.copy()})
    env.close()
    return out


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


@pytest.mark.parametrize("name", NAMES)
def test_restore_reproduces_the_recorded_sample(name: str) -> None:
    fresh = make(name, views=4, res=RES).unwrapped
    for rec in _recorded(name):
        fresh.restore(rec["shape_params"], rec["state"], rec["keypoints"])
        obs = fresh._obs()
        np.testing.assert_allclose(obs["keypoints"], rec["keypoints"], atol=1e-5)
        np.testing.assert_allclose(obs["state"], rec["state"], atol=1e-5)
        np.testing.assert_allclose(obs["cameras"], rec["cameras"], atol=1e-4)
        assert (obs["masks"] == rec["masks"]).mean() > 0.999
    fresh.close()


@pytest.mark.parametrize("name", NAMES)
def test_silhouettes_match_rendered_masks(name: str) -> None:
    """Ray-cast meshes of a restored sample against the masks the project's renderer draws of
    it, per object and view. The render's tessellation is raised for the comparison: at the
    envs' 16 slices x 4 stacks a sphere is drawn ~8% smaller in area than it is, which alone
    holds the door's 10-pixel end-effector to IoU 0.82-0.93 against its true shape."""
    fresh = make(name, views=4, res=RES).unwrapped
    for rec in _recorded(name):
        truth = sample_geometry(fresh, rec["shape_params"], rec["state"], rec["keypoints"])
        assert list(truth) == list(fresh.objects)
        fresh.model.vis.quality.numslices, fresh.model.vis.quality.numstacks = 64, 32
        fresh.renderer.set_model(fresh.model, fresh.cam_ids, fresh.geom_obj)
        _, masks = fresh.renderer.render(fresh.data)
        meshes = [g.mesh for g in truth.values()] + [occluder_geometry(fresh).mesh]
        for v, camera in enumerate(rec["cameras"]):
            owner = raycast(meshes, camera, RES, RES)[0]
            for j, obj in enumerate(fresh.objects):
                iou = _iou(owner == j, masks[v, j])
                MIN_IOU.setdefault(f"{name}/{obj}", []).append(iou)
                assert iou >= 0.9, (obj, v, iou, masks[v, j].sum())
    fresh.close()
    print({k: round(min(v), 3) for k, v in MIN_IOU.items() if k.startswith(name)})


def test_meshes_follow_the_state() -> None:
    """A moved object moves its mesh by the same displacement; the others stay."""
    env = make("door", views=1, res=16).unwrapped
    env.reset(seed=0)
    env.set_config(0.0, np.array([0.0, -0.2, 0.1]))
    before = object_geometry(env)
    env.set_config(0.1, np.array([0.05, -0.2, 0.1]))
    after = object_geometry(env)
    np.testing.assert_allclose(
        after["door"].mesh.vertices - before["door"].mesh.vertices,
        np.tile([0.1, 0.0, 0.0], (len(before["door"].mesh.vertices), 1)),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        after["pusher"].mesh.centroid - before["pusher"].mesh.centroid, [0.05, 0.0, 0.0], atol=1e-9
    )
    env.close()


PRIMITIVES = """<mujoco><compiler angle="radian"/>
<asset><mesh name="tet" vertex="0 0 0  .1 0 0  0 .1 0  0 0 .1"/></asset>
<worldbody>
<geom type="plane" size="1 1 .1"/>
<body pos=".1 .2 .3" euler=".3 -.5 1.1">
  <geom type="box" size=".03 .05 .02"/>
  <geom type="sphere" size=".04" pos=".2 0 0"/>
  <geom type="ellipsoid" size=".03 .05 .02" pos="0 .2 0"/>
  <geom type="cylinder" size=".03 .05" pos="0 0 .2"/>
  <geom type="capsule" size=".02 .04" pos=".2 .2 0"/>
  <geom type="mesh" mesh="tet" pos="0 .2 .2"/>
  <geom type="box" size=".01 .01 .01" group="3"/>
  <geom type="box" size=".01 .01 .01" rgba="1 1 1 0"/>
</body></worldbody></mujoco>"""


def test_primitives_match_their_solids() -> None:
    """Each geom's mesh has the solid's volume, sits where MuJoCo poses it, and the analytic
    `contains` agrees with the mesh's own inside test but for a sliver between the curved
    surface and its inscribed tessellation."""
    model = mujoco.MjModel.from_xml_string(PRIMITIVES)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert rendered(model).tolist() == [True] * 7 + [False, False]
    with pytest.raises(ValueError, match="PLANE"):
        part_of(model, data, 0)
    volumes = {
        "box": 8 * 0.03 * 0.05 * 0.02,
        "sphere": 4 / 3 * np.pi * 0.04**3,
        "ellipsoid": 4 / 3 * np.pi * 0.03 * 0.05 * 0.02,
        "cylinder": np.pi * 0.03**2 * 0.1,
        "capsule": np.pi * 0.02**2 * 0.08 + 4 / 3 * np.pi * 0.02**3,
        "mesh": 0.1**3 / 6,
    }
    rng = np.random.default_rng(0)
    for g in range(1, 7):
        part = part_of(model, data, g)
        assert part.mesh.is_watertight
        assert part.mesh.volume == pytest.approx(volumes[part.kind], rel=0.02), part.kind
        assert np.linalg.norm(part.mesh.bounds.mean(0) - data.geom_xpos[g]) < 0.06
        pts = part.mesh.bounds[0] + rng.random((1500, 3)) * np.ptp(part.mesh.bounds, 0)
        exact, tessellated = part.contains(pts), part.mesh.contains(pts)
        assert 0.1 < exact.mean() < 0.9
        assert (exact & ~tessellated).mean() < 0.01 and (tessellated & ~exact).mean() < 0.001
    # the tetrahedron keeps its vertices, posed by the body
    rot = data.xmat[1].reshape(3, 3)
    want = data.xpos[1] + (np.array([0, 0.2, 0.2]) + np.eye(4, 3, -1) * 0.1) @ rot.T
    got = part_of(model, data, 6).mesh.vertices
    np.testing.assert_allclose(np.sort(got, 0), np.sort(want, 0), atol=1e-6)


def test_surface_points_cover_only_the_union() -> None:
    """Two unit cubes overlapping by half: the union's surface is 8 of their 12 square units,
    and no sample lies inside the overlap."""
    xml = """<mujoco><worldbody><body>
    <geom type="box" size=".5 .5 .5" pos=".5 .5 .5"/>
    <geom type="box" size=".5 .5 .5" pos="1 .5 .5"/>
    </body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    solid = ObjectGeometry("boxes", (part_of(model, data, 0), part_of(model, data, 1)))
    pts = solid.surface_points(30000, seed=1)
    assert len(pts) / 30000 == pytest.approx(8 / 12, abs=0.02)
    inner = (pts > [0.51, 0.01, 0.01]) & (pts < 0.99)
    assert not inner.all(1).any()
    assert solid.contains(
        np.array([[0.75, 0.5, 0.5], [1.4, 0.5, 0.5], [1.6, 0.5, 0.5]])
    ).tolist() == [True, True, False]
