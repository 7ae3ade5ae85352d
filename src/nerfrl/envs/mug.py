"""Mug on hook: translate a mug so that its handle hangs on a hook (paper Sec. 5.1, App. D.1).

The non-convex mug is built from convex pieces (a ring of boxes for the wall, a disc for the
bottom, three boxes for the handle) so the handle can really hang on the hook's pole. During
control the mug is kinematic; the sparse reward comes from a virtual drop on a copy of the state.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from nerfrl.envs.scene import NerfrlEnv, _f, toward

WALL = 0.004  # wall thickness
BOTTOM = 0.005  # bottom thickness
RING = 16  # wall boxes
HT = 0.003  # handle bar half thickness (x / z)
HW = 0.006  # handle bar half width (y)
HOOK_XY = np.array([0.0, 0.08])  # hook post position
POST_R = 0.008
TILT = np.deg2rad(10.0)  # the pole rises towards its tip
POLE_DIR = np.array([0.0, -np.cos(TILT), np.sin(TILT)])  # from post to tip
DROP_FALL = 0.09  # a handle drop of more than this (m) means the mug fell off
DROP_STEPS = (150, 100)  # physics steps before / after the upward kick
KICK = 0.3  # upward velocity (m/s) of the kick
MUG_GEOM = 'rgba=".85 .85 .9 1" friction="0.6 0.005 0.0001"'


class MugEnv(NerfrlEnv):
    """Shape parameters: mug height, radius, handle reach, handle height, handle centre height
    (relative to the mug centre), pole length, pole height, pole radius (metres)."""

    objects: ClassVar[tuple[str, ...]] = ("mug", "hook")
    workspace: ClassVar = ((-0.22, -0.2, 0.0), (0.16, 0.17, 0.34))
    action_dim: ClassVar[int] = 3
    step_size: ClassVar[float] = 0.01
    max_steps: ClassVar[int] = 100
    n_keypoints: ClassVar[int] = 4
    state_dim: ClassVar[int] = 3
    shape_dim: ClassVar[int] = 8
    default_shape: ClassVar[tuple[float, ...]] = (
        0.09,
        0.0375,
        0.035,
        0.045,
        0.0,
        0.08,
        0.17,
        0.0055,
    )
    camera_target: ClassVar[tuple[float, float, float]] = (-0.03, -0.01, 0.13)
    camera_radius: ClassVar[float] = 0.45
    timestep: ClassVar[float] = 0.004  # only the virtual drop is simulated
    episode_attrs: ClassVar[tuple[str, ...]] = ("_hangs",)
    mug_lo: ClassVar[np.ndarray] = np.array([-0.17, -0.15, 0.0])
    mug_hi: ClassVar[np.ndarray] = np.array([0.06, 0.12, 0.28])

    def _sample_shape(self, rng: np.random.Generator) -> np.ndarray:
        height, radius = rng.uniform(0.07, 0.11), rng.uniform(0.03, 0.045)
        reach, handle_h = rng.uniform(0.025, 0.045), rng.uniform(0.035, 0.06)
        zc = rng.uniform(-1.0, 1.0) * (height / 2 - handle_h / 2 - HT - 0.003)
        pole = [rng.uniform(0.06, 0.1), rng.uniform(0.14, 0.2), rng.uniform(0.004, 0.007)]
        return np.array([height, radius, reach, handle_h, zc, *pole])

    @staticmethod
    def in_test_region(shape: np.ndarray) -> bool:
        """A long handle on a thick pole (handle reach > 3.9 cm, pole radius > 5.8 mm; about
        12% of the shapes). Where the pole must go (the handle opening's centre) and how thick
        it is are both seen in training, their combination never; the gap either side of the pole
        in the opening (11-15 mm) lies inside the training range (4-17 mm), so the split tests
        the unseen shape, not a tighter fit."""
        return bool(shape[2] > 0.039 and shape[7] > 0.0058)

    def _body_xml(self, shape: np.ndarray) -> str:
        h, r, reach, hh, zc, pl, pz, pr = shape
        seg = r * np.tan(np.pi / RING) + 0.0005  # tangential half width: the ring closes
        wall = "\n".join(
            f'<geom type="box" size="{WALL / 2} {seg:.6g} {h / 2:.6g}" '
            f'pos="{_f((r - WALL / 2) * np.array([np.cos(a), np.sin(a), 0.0]))}" '
            f'euler="0 0 {a:.6g}" {MUG_GEOM}/>'
            for a in 2 * np.pi * np.arange(RING) / RING
        )
        bar_x, bar_half = (r - WALL + r + reach) / 2, (reach + WALL) / 2
        post = np.array([*HOOK_XY, pz])
        tip = post + pl * POLE_DIR
        return f"""
<geom name="floor" type="plane" size="1 1 0.1" rgba=".5 .45 .4 1"/>
<body name="mug" pos="0 0 {h / 2 + 0.05:.6g}">
  <freejoint/>
{wall}
  <geom type="cylinder" size="{r:.6g} {BOTTOM / 2}" pos="0 0 {-h / 2 + BOTTOM / 2:.6g}"
        {MUG_GEOM}/>
  <geom type="box" size="{bar_half:.6g} {HW} {HT}" pos="{bar_x:.6g} 0 {zc + hh / 2:.6g}"
        {MUG_GEOM}/>
  <geom type="box" size="{bar_half:.6g} {HW} {HT}" pos="{bar_x:.6g} 0 {zc - hh / 2:.6g}"
        {MUG_GEOM}/>
  <geom type="box" size="{HT} {HW} {hh / 2 + HT:.6g}" pos="{r + reach:.6g} 0 {zc:.6g}"
        {MUG_GEOM}/>
</body>
<body name="hook">
  <geom name="base" type="cylinder" size="0.04 0.005" pos="{HOOK_XY[0]} {HOOK_XY[1]} 0.005"
        rgba=".35 .25 .2 1"/>
  <geom type="cylinder" size="{POST_R} {(pz + 0.03) / 2:.6g}"
        pos="{HOOK_XY[0]} {HOOK_XY[1]} {(pz + 0.03) / 2:.6g}" rgba=".35 .25 .2 1"/>
  <geom type="capsule" size="{pr:.6g}" fromto="{_f(post)} {_f(tip)}" rgba=".35 .25 .2 1"/>
</body>"""

    def _on_build(self) -> None:
        self.mug_geoms = self.geoms_of("mug")
        self.mug_body = self.model.body("mug").id
        self.ground_geoms = np.isin(
            np.arange(self.model.ngeom), [self.model.geom("floor").id, self.model.geom("base").id]
        )
        self.drop_data = mujoco.MjData(self.model)

    # --- geometry -------------------------------------------------------------------------
    @property
    def mug_pos(self) -> np.ndarray:
        return self.data.qpos[:3].copy()

    def pole(self) -> tuple[np.ndarray, np.ndarray]:
        """Pole start (at the post) and tip [3]."""
        pl, pz = self.shape_params[5], self.shape_params[6]
        post = np.array([*HOOK_XY, pz])
        return post, post + pl * POLE_DIR

    def opening_offset(self) -> np.ndarray:
        """Centre of the handle opening relative to the mug centre [3]."""
        r, reach, zc = self.shape_params[1], self.shape_params[2], self.shape_params[4]
        return np.array([r + (reach - HT) / 2, 0.0, zc])

    def hang_target(self) -> np.ndarray:
        """Mug centre with the pole through the middle of the handle opening."""
        post, _ = self.pole()
        return post + 0.55 * self.shape_params[5] * POLE_DIR - self.opening_offset()

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box the mug centre stays in (its bottom never below the floor)."""
        lo = self.mug_lo.copy()
        lo[2] = self.shape_params[0] / 2 + 0.001
        return lo, self.mug_hi

    # --- kinematic control ----------------------------------------------------------------
    def place(self, pos: np.ndarray) -> bool:
        """Put the (upright) mug at `pos`; returns False (and keeps it there) on collision."""
        d = self.data
        d.qpos[:3] = pos
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        return self.penetration(self.mug_geoms) <= 1e-4

    def _init_config(self, rng: np.random.Generator) -> None:
        lo, hi = self.bounds()
        while True:
            if self.place(rng.uniform(lo, hi)) and not self.hangs():
                self._hangs = False
                return

    def _restore(self, state: np.ndarray, keypoints: np.ndarray) -> None:
        """The mug is upright at `state` (its centre) whenever a sample is recorded."""
        self.place(state[:3])
        self._hangs = self.hangs()

    def _apply_action(self, delta: np.ndarray) -> None:
        old = self.mug_pos
        lo, hi = self.bounds()
        if not self.place(np.clip(old + delta, lo, hi)):
            self.place(old)
        self._hangs = self.hangs()

    def hangs(self) -> bool:
        """Virtual drop: release the mug on a copy of the state, let it fall, kick it upwards,
        let it settle. It hangs if its handle dropped less than DROP_FALL (a hanging mug swings
        about the hook, so its centre may sink further) and it does not touch the ground.

        Cases whose outcome is certain are answered without simulating: a mug (upright, as
        during control) standing within 1 cm of the floor lands on it, and one not above any
        raised part of the hook falls straight down.
        """
        h, r, reach = self.shape_params[:3]
        p = self.data.qpos[:3]
        if p[2] - h / 2 < 0.01:
            return False
        _, tip = self.pole()
        hook_r = max(POST_R, self.shape_params[7]) + 0.005
        if (
            p[0] + r + reach + HT < HOOK_XY[0] - hook_r
            or p[0] - r > HOOK_XY[0] + hook_r
            or p[1] + r < tip[1] - hook_r
            or p[1] - r > HOOK_XY[1] + hook_r
        ):
            return False
        m, dd = self.model, self.drop_data
        dd.qpos[:] = self.data.qpos
        dd.qvel[:] = 0.0
        dd.time = 0.0
        mujoco.mj_kinematics(m, dd)
        z0 = self._handle_z(dd)
        for i, steps in enumerate(DROP_STEPS):
            if i == 1:
                dd.qvel[2] += KICK
            for k in range(0, steps, 25):
                mujoco.mj_step(m, dd, nstep=25)
                if z0 - self._handle_z(dd) > DROP_FALL:
                    return False
                if k >= 25 and np.abs(dd.qvel).max() < 1e-3:
                    break  # at rest
        con = dd.contact
        on_ground = (self.mug_geoms[con.geom1] & self.ground_geoms[con.geom2]) | (
            self.mug_geoms[con.geom2] & self.ground_geoms[con.geom1]
        )
        return not bool(on_ground.any())

    def _handle_z(self, d: mujoco.MjData) -> float:
        """Height of the handle opening's centre."""
        b = self.mug_body
        return float(d.xpos[b, 2] + d.xmat[b].reshape(3, 3)[2] @ self.opening_offset())

    def _success(self) -> bool:
        return self._hangs

    def _keypoints(self) -> np.ndarray:
        """Mug centre, the handle opening's centre (what must go onto the pole), the handle's
        outer point (with the opening: the reach) and the pole tip."""
        p = self.mug_pos
        r, reach, _, zc = self.shape_params[1:5]
        return np.stack([p, p + self.opening_offset(), p + [r + reach, 0.0, zc], self.pole()[1]])

    def _state(self) -> np.ndarray:
        return self.mug_pos

    @staticmethod
    def probe_targets(state: np.ndarray, keypoints: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The mug's position; the hook's pole tip (keypoint 3), which the report skips when the
        hook does not move across the dataset."""
        tip = keypoints[:, 3]
        return {
            "mug": {"x": state[:, 0], "y": state[:, 1], "z": state[:, 2]},
            "hook": {"tip_x": tip[:, 0], "tip_y": tip[:, 1], "tip_z": tip[:, 2]},
        }

    def oracle_action(self) -> np.ndarray:
        """Get in front of the pole tip, line the handle opening up with the pole, slide on."""
        p = self.mug_pos
        _, r, reach, hh, _, pl, _, pr = self.shape_params
        target = self.hang_target()
        post, tip = self.pole()
        rel = p - target
        off_line = np.linalg.norm(rel - (rel @ POLE_DIR) * POLE_DIR)
        s = (post[1] - p[1]) / np.cos(TILT)  # pole coordinate at the handle's y
        q = post + s * POLE_DIR - (p + self.opening_offset())
        threaded = (
            0.0 <= s <= pl
            and abs(q[0]) < (reach - HT) / 2 - pr - 0.001
            and abs(q[2]) < hh / 2 - HT - pr - 0.001
        )
        clear_y = tip[1] - r - pr - 0.01
        if threaded or off_line < 0.003:
            goal = target
        elif p[1] < clear_y:
            goal = target + ((target[1] - clear_y + 0.005) / np.cos(TILT)) * POLE_DIR
        else:
            above = p[2] > post[2] + s * POLE_DIR[2]
            goal = p + np.array([0.0, -0.02, 0.01 if above else -0.006])
        return toward(goal - p, self.step_size)
