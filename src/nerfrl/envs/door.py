"""Door opening: a red end-effector translated in 3 DoF slides a yellow door open by pushing on
its blue handle (paper Sec. 5.1, App. D.3)."""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from nerfrl.envs.scene import NerfrlEnv, _f, toward

DOOR_HALF = np.array([0.1, 0.01, 0.125])  # panel half extents; closed panel centred at x = 0
DOOR_Z = 0.005 + DOOR_HALF[2]  # panel centre height (5 mm above the floor)
FACE_Y = -DOOR_HALF[1]  # the front face, towards the end-effector
MAX_OPENING = 0.22
OPEN_THRESHOLD = 0.08  # success once the door slid this far (metres)
PUSHER_R = 0.015
STIFF = 'contype="2" conaffinity="2" solref="0.005 1" solimp="0.95 0.99 0.001"'  # hard contacts


class DoorEnv(NerfrlEnv):
    """Shape parameters (handle on the door's front face): x offset from the panel centre,
    centre height, width (x), height (z), depth (y), all in metres."""

    objects: ClassVar[tuple[str, ...]] = ("door", "pusher")
    # The box ends 5 mm behind the panel: the cameras see only the front half, so density behind
    # the panel is never observed, and a box reaching 20 mm further let the field smear the
    # panel back to its far side, semi-transparent (see docs/representation.md).
    workspace: ClassVar = ((-0.27, -0.27, 0.0), (0.34, DOOR_HALF[1] + 0.005, 0.3))
    action_dim: ClassVar[int] = 3
    step_size: ClassVar[float] = 0.02
    max_steps: ClassVar[int] = 80
    n_keypoints: ClassVar[int] = 5
    state_dim: ClassVar[int] = 4
    shape_dim: ClassVar[int] = 5
    default_shape: ClassVar[tuple[float, ...]] = (0.0, 0.13, 0.025, 0.06, 0.04)
    camera_target: ClassVar[tuple[float, float, float]] = (0.04, -0.1, 0.12)
    camera_radius: ClassVar[float] = 0.5
    camera_azimuths: ClassVar[tuple[float, float]] = (-180.0, 0.0)  # the front half
    episode_attrs: ClassVar[tuple[str, ...]] = ("blocked",)
    pusher_lo: ClassVar[np.ndarray] = np.array([-0.25, -0.25, 0.02])
    pusher_hi: ClassVar[np.ndarray] = np.array([0.3, 0.0, 0.28])

    def _sample_shape(self, rng: np.random.Generator) -> np.ndarray:
        width = rng.uniform(0.015, 0.04)
        height = rng.uniform(0.03, 0.1)
        x = rng.uniform(-1.0, 1.0) * (DOOR_HALF[0] - 0.005 - width / 2)
        z = rng.uniform(0.06 + height / 2, 0.22 - height / 2)
        return np.array([x, z, width, height, rng.uniform(0.03, 0.05)])

    @staticmethod
    def in_test_region(shape: np.ndarray) -> bool:
        """A handle centred high on the right of the panel (x > 3 cm, z > 15 cm; about 12% of
        the shapes). The end-effector must line up beside the handle before it pushes, so these
        shapes ask for a place to go that no training episode asks for, while training handles
        cover each coordinate alone (high ones on the left, ones on the right lower down) and
        the handles' sizes, hence how hard the push is, range as in training."""
        return bool(shape[0] > 0.03 and shape[1] > 0.15)

    def _body_xml(self, shape: np.ndarray) -> str:
        hx, hz, hw, hh, hd = shape
        handle = (
            f'<geom name="handle" type="box" size="{hw / 2:.6g} {hd / 2:.6g} {hh / 2:.6g}" '
            f'pos="{hx:.6g} {FACE_Y - hd / 2:.6g} {hz:.6g}" rgba=".15 .3 .9 1" {STIFF}/>'
        )
        if "handle" in self.objects:  # an object of its own: a body welded to the door
            handle = f'<body name="handle">{handle}</body>'
        return f"""
<geom name="floor" type="plane" size="1 1 0.1" rgba=".55 .55 .6 1" contype="1" conaffinity="1"/>
<body name="door" pos="0 0 0">
  <joint name="slide" type="slide" axis="1 0 0" range="0 {MAX_OPENING}" limited="true"
         damping="4" frictionloss="1"/>
  <geom name="panel" type="box" size="{_f(DOOR_HALF)}" pos="0 0 {DOOR_Z}" rgba=".95 .8 .15 1"
        {STIFF}/>
  {handle}
</body>
<body name="pusher" mocap="true" pos="0 -0.2 0.1">
  <geom name="pusher" type="sphere" size="{PUSHER_R}" rgba=".9 .1 .1 1" {STIFF}/>
</body>"""

    def _on_build(self) -> None:
        self.door_body = self.model.body("door").id
        self.pusher_geoms = self.geoms_of("pusher")

    @property
    def opening(self) -> float:
        return float(self.data.qpos[0])

    def set_config(self, opening: float, pusher: np.ndarray) -> None:
        """Set the door opening (metres) and the end-effector position."""
        self.data.qpos[0] = opening
        self.data.qvel[:] = 0.0
        self.data.mocap_pos[0] = pusher
        mujoco.mj_forward(self.model, self.data)

    def free_pusher_position(self, rng: np.random.Generator) -> np.ndarray:
        """A random end-effector position in front of the door and its handle."""
        lo = self.pusher_lo.copy()
        hi = self.pusher_hi.copy()
        hi[1] = FACE_Y - self.shape_params[4] - PUSHER_R - 0.01
        return rng.uniform(lo, hi)

    def _init_config(self, rng: np.random.Generator) -> None:
        self.set_config(rng.uniform(0.0, 0.02), self.free_pusher_position(rng))
        self.blocked = False

    def _restore(self, state: np.ndarray, keypoints: np.ndarray) -> None:
        self.set_config(state[3], state[:3])
        self.blocked = False

    def _apply_action(self, delta: np.ndarray) -> None:
        self.blocked = not self.move_mocap(
            delta, self.pusher_lo, self.pusher_hi, self.pusher_geoms, tol=0.008
        )

    def _success(self) -> bool:
        return self.opening >= OPEN_THRESHOLD

    def handle_box(self) -> tuple[np.ndarray, np.ndarray]:
        """World centre [3] and half extents [3] of the handle."""
        hx, hz, hw, hh, hd = self.shape_params
        centre = np.array([hx + self.opening, FACE_Y - hd / 2, hz])
        return centre, np.array([hw / 2, hd / 2, hh / 2])

    def _keypoints(self) -> np.ndarray:
        c, h = self.handle_box()
        front = c - [0.0, h[1], 0.0]
        return np.stack(
            [
                front,
                front + [-h[0], 0.0, h[2]],
                front + [h[0], 0.0, -h[2]],
                [self.opening, FACE_Y, DOOR_Z],
                self.data.mocap_pos[0],
            ]
        )

    def _state(self) -> np.ndarray:
        return np.concatenate([self.data.mocap_pos[0], [self.opening]])

    @staticmethod
    def probe_targets(state: np.ndarray, keypoints: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """What each object's latent should know: the door its opening and handle, the pusher
        its position (state [N, 4], keypoints [N, 5, 3] as collected)."""
        handle = keypoints[:, 0]
        return {
            "door": {
                "opening": state[:, 3],
                "handle_x": handle[:, 0],
                "handle_y": handle[:, 1],
                "handle_z": handle[:, 2],
            },
            "pusher": {"x": state[:, 0], "y": state[:, 1], "z": state[:, 2]},
        }

    def oracle_action(self) -> np.ndarray:
        """Back off in front of the handle, line up beside its left face, push it in +x."""
        c, h = self.handle_box()
        p = self.data.mocap_pos[0].copy()
        y_push = FACE_Y - max(h[1], PUSHER_R + 0.003)
        y_front = FACE_Y - 2 * h[1] - PUSHER_R - 0.01
        x_pre = c[0] - h[0] - PUSHER_R - 0.002
        lined_up = abs(p[2] - c[2]) < 0.006 and abs(p[0] - x_pre) < 0.006
        if abs(p[1] - y_push) < 0.004 and abs(p[2] - c[2]) < 0.006 and x_pre - 0.04 < p[0] < c[0]:
            target = np.array([x_pre + 0.03, y_push, c[2]])  # in contact: push
        elif lined_up:
            target = np.array([x_pre, y_push, c[2]])
        elif p[1] > y_front - 0.002:
            target = np.array([p[0], y_front - 0.01, p[2]])  # back off first
        else:
            target = np.array([x_pre, p[1], c[2]])
        return toward(target - p, self.step_size)
