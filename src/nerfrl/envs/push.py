"""Planar pushing: a red pusher pushes a yellow box into the left region, a blue one into the
right region of the table (paper Sec. 5.1, App. D.2)."""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from nerfrl.envs.scene import NerfrlEnv, _f, box_corners, toward

TABLE_HALF = np.array([0.3, 0.2])  # table top x, y half extents (metres), top surface at z = 0
REGION_X = 0.12  # yellow succeeds at x < -REGION_X, blue at x > REGION_X
PUSHER_R = 0.02
PUSHER_HALF_H = 0.025
STIFF = 'solref="0.005 1" solimp="0.95 0.99 0.001"'  # hard contacts: little visible overlap
COLOURS = {0: "0.95 0.8 0.1 1", 1: "0.1 0.3 0.95 1"}  # 0 yellow (left), 1 blue (right)


class PushEnv(NerfrlEnv):
    """Shape parameters: box full extents (sx, sy, sz) in [0.03, 0.07] m and colour (0/1)."""

    objects: ClassVar[tuple[str, ...]] = ("box", "pusher")
    workspace: ClassVar = ((-0.3, -0.2, -0.005), (0.3, 0.2, 0.08))
    action_dim: ClassVar[int] = 2
    step_size: ClassVar[float] = 0.02
    max_steps: ClassVar[int] = 100
    n_keypoints: ClassVar[int] = 9
    state_dim: ClassVar[int] = 8
    shape_dim: ClassVar[int] = 4
    default_shape: ClassVar[tuple[float, ...]] = (0.05, 0.05, 0.05, 0.0)
    camera_target: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 0.0)
    camera_radius: ClassVar[float] = 0.5
    pusher_lo: ClassVar[np.ndarray] = np.array([-0.28, -0.18, PUSHER_HALF_H + 0.002])
    pusher_hi: ClassVar[np.ndarray] = np.array([0.28, 0.18, PUSHER_HALF_H + 0.002])

    def _sample_shape(self, rng: np.random.Generator) -> np.ndarray:
        return np.concatenate([rng.uniform(0.03, 0.07, 3), [float(rng.integers(2))]])

    @staticmethod
    def in_test_region(shape: np.ndarray) -> bool:
        """A box longer than 5.5 cm both ways on the table (sx, sy > 5.5 cm, any height or
        colour; about 14% of the shapes). The pusher must go round the box to get behind it,
        and every training box has a side of at most 5.5 cm, so no training box is this big
        whichever way it is turned."""
        return bool(shape[0] > 0.055 and shape[1] > 0.055)

    def _body_xml(self, shape: np.ndarray) -> str:
        half = shape[:3] / 2
        return f"""
<geom name="table" type="box" size="{_f(TABLE_HALF)} 0.02" pos="0 0 -0.02" rgba=".55 .5 .45 1"
      contype="1" conaffinity="1"/>
<body name="box" pos="0 0 {half[2]:.6g}">
  <freejoint/>
  <geom name="box" type="box" size="{_f(half)}" rgba="{COLOURS[int(shape[3])]}" contype="3"
        conaffinity="3" friction="0.5 0.005 0.0001" {STIFF}/>
</body>
<body name="pusher" mocap="true" pos="0 0 {self.pusher_lo[2]:.6g}">
  <geom name="pusher" type="cylinder" size="{PUSHER_R} {PUSHER_HALF_H}" rgba=".9 .1 .1 1"
        contype="2" conaffinity="2" friction="0.3 0.005 0.0001" {STIFF}/>
</body>"""

    def _on_build(self) -> None:
        self.box_body = self.model.body("box").id
        self.box_qpos = self.model.jnt_qposadr[self.model.body_jntadr[self.box_body]]
        self.pusher_geoms = self.geoms_of("pusher")

    def set_config(self, box_xy: np.ndarray, yaw: float, pusher_xy: np.ndarray) -> None:
        """Place box (resting on the table) and pusher."""
        q = self.box_qpos
        self.data.qpos[q : q + 3] = [box_xy[0], box_xy[1], self.shape_params[2] / 2]
        self.data.qpos[q + 3 : q + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.data.qvel[:] = 0.0
        self.data.mocap_pos[0, :2] = pusher_xy
        mujoco.mj_forward(self.model, self.data)

    def _init_config(self, rng: np.random.Generator) -> None:
        box = rng.uniform([-0.06, -0.08], [0.06, 0.08])
        while True:
            pusher = rng.uniform(self.pusher_lo[:2], self.pusher_hi[:2])
            if np.linalg.norm(pusher - box) > 0.08:
                break
        self.set_config(box, rng.uniform(0, 2 * np.pi), pusher)

    def _restore(self, state: np.ndarray, keypoints: np.ndarray) -> None:
        """The box's full pose: pushing tilts and lifts it a little, so its centre comes from the
        corner keypoints (the state holds only its xy) and its quaternion from the state."""
        q = self.box_qpos
        self.data.qpos[q : q + 3] = keypoints[:8].mean(0)
        self.data.qpos[q + 3 : q + 7] = state[4:8] / np.linalg.norm(state[4:8])
        self.data.qvel[:] = 0.0
        self.data.mocap_pos[0] = keypoints[8]

    def _apply_action(self, delta: np.ndarray) -> None:
        self.move_mocap(delta, self.pusher_lo, self.pusher_hi, self.pusher_geoms, tol=0.01)

    @property
    def box_pos(self) -> np.ndarray:
        return self.data.xpos[self.box_body].copy()

    def _success(self) -> bool:
        x = self.box_pos[0]
        return bool(x < -REGION_X if self.shape_params[3] == 0 else x > REGION_X)

    def _failed(self) -> bool:
        p = self.box_pos
        return bool(np.any(np.abs(p[:2]) > TABLE_HALF) or p[2] < -0.02)

    def _keypoints(self) -> np.ndarray:
        d = self.data
        corners = box_corners(
            d.xpos[self.box_body], d.xmat[self.box_body].reshape(3, 3), self.shape_params[:3] / 2
        )
        return np.concatenate([corners, d.mocap_pos[:1]])

    def _state(self) -> np.ndarray:
        d = self.data
        return np.concatenate(
            [d.mocap_pos[0, :2], d.xpos[self.box_body, :2], d.xquat[self.box_body]]
        )

    @staticmethod
    def probe_targets(state: np.ndarray, keypoints: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The pusher's xy; the box's xy and yaw (as cos/sin of twice the yaw: a box looks the
        same turned by 180 degrees). state [N, 8]: pusher xy, box xy, box quaternion (w x y z)."""
        w, x, y, z = state[:, 4], state[:, 5], state[:, 6], state[:, 7]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return {
            "pusher": {"x": state[:, 0], "y": state[:, 1]},
            "box": {
                "x": state[:, 2],
                "y": state[:, 3],
                "cos2yaw": np.cos(2 * yaw),
                "sin2yaw": np.sin(2 * yaw),
            },
        }

    def oracle_action(self) -> np.ndarray:
        """Get behind the box (going around it), then push it through its centre to the goal."""
        box, p = self.box_pos[:2], self.data.mocap_pos[0, :2].copy()
        goal = np.array([-0.2 if self.shape_params[3] == 0 else 0.2, 0.0])
        u = (goal - box) / max(np.linalg.norm(goal - box), 1e-9)
        n = np.array([-u[1], u[0]])
        reach = 0.5 * np.linalg.norm(self.shape_params[:2]) + PUSHER_R + 0.01
        rel = p - box
        along, side = rel @ u, rel @ n
        sgn = 1.0 if side >= 0 else -1.0
        if along < 0 and abs(side) < 0.3 * reach:
            target = box + 0.03 * u
        elif along <= -0.8 * reach:
            target = box - reach * u
        elif abs(side) < reach:
            target = box + sgn * 1.3 * reach * n + along * u
        else:
            target = box + sgn * 1.3 * reach * n - reach * u
        return toward(target - p, self.step_size)
