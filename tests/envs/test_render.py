"""The tiled renderer and the camera matrices against MuJoCo's own renderer and camera pose."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nerfrl.envs import make
from nerfrl.envs.render import tile_grid
from nerfrl.envs.scene import camera_matrices, camera_poses


def test_tile_grid() -> None:
    assert tile_grid(4, 64, 64) == (2, 2, 128, 128)
    assert tile_grid(8, 32, 48) == (3, 3, 96, 144)
    assert tile_grid(1, 20, 30) == (1, 1, 20, 30)


@pytest.mark.parametrize("name", ["push", "mug"])
def test_tiles_equal_naive_renderer(name: str) -> None:
    env = make(name, views=3, res=(40, 56))
    obs, _ = env.reset(seed=0)
    naive = mujoco.Renderer(env.model, 40, 56)
    for v, cam in enumerate(env.cam_ids):
        naive.update_scene(env.data, camera=cam)
        rgb = naive.render()
        assert np.abs(rgb.astype(int) - obs["images"][v]).mean() < 1.0
        naive.enable_segmentation_rendering()
        naive.update_scene(env.data, camera=cam)
        seg = naive.render()
        naive.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM, seg[..., 0], -1)
        obj = np.where(geom >= 0, env.geom_obj[np.maximum(geom, 0)], -1)
        for j in range(len(env.objects)):
            assert obs["masks"][v, j].sum() > 0
            np.testing.assert_array_equal(obs["masks"][v, j], obj == j)
    naive.close()
    env.close()


def test_camera_matrix_convention() -> None:
    env = make("push", views=4, res=(48, 64))
    env.reset(seed=0)
    m, d = env.model, env.data
    P = camera_matrices(m, d, env.cam_ids, 48, 64).astype(np.float64)
    for v, c in enumerate(env.cam_ids):
        M, p4 = P[v, :, :3], P[v, :, 3]
        np.testing.assert_allclose(-np.linalg.solve(M, p4), d.cam_xpos[c], atol=1e-5)
        axes = d.cam_xmat[c].reshape(3, 3)  # columns: camera x (right), y (up), z (backwards)
        centre = d.cam_xpos[c] - 0.4 * axes[:, 2]
        u = P[v] @ np.append(centre, 1.0)
        np.testing.assert_allclose(u[2], 0.4, atol=1e-5)  # depth along the optical axis
        np.testing.assert_allclose(u[:2] / u[2], [32.0, 24.0], atol=1e-3)  # image centre
        right = P[v] @ np.append(centre + 0.05 * axes[:, 0], 1.0)
        up = P[v] @ np.append(centre + 0.05 * axes[:, 1], 1.0)
        assert right[0] / right[2] > 32.0 and up[1] / up[2] < 24.0  # row 0 is the top
        # vertical field of view: the top edge of the image is fovy/2 above the axis
        half = np.tan(np.deg2rad(m.cam_fovy[c]) / 2) * 0.4
        top = P[v] @ np.append(centre + half * axes[:, 1], 1.0)
        np.testing.assert_allclose(top[1] / top[2], 0.0, atol=1e-3)
    env.close()


def test_camera_placement() -> None:
    target = np.array([0.1, -0.2, 0.05])
    poses = camera_poses(4, target, 0.5)
    for pos, xyaxes in poses:
        np.testing.assert_allclose(np.linalg.norm(pos - target), 0.5)
        elevation = np.rad2deg(np.arcsin((pos - target)[2] / 0.5))
        assert 59.9 < elevation < 70.1
        x, y = xyaxes[:3], xyaxes[3:]
        assert abs(x @ y) < 1e-9 and abs(x[2]) < 1e-9  # level horizon
        np.testing.assert_allclose(np.cross(x, y), (pos - target) / 0.5, atol=1e-9)
    az = [np.rad2deg(np.arctan2(*(p - target)[1::-1])) % 360 for p, _ in poses]
    np.testing.assert_allclose(az, [45, 135, 225, 315])
    perturbed = camera_poses(4, target, 0.5, perturbed=True)
    shift = [np.linalg.norm(a[0] - b[0]) for a, b in zip(poses, perturbed, strict=True)]
    assert all(0.01 < s < 0.1 for s in shift)
