"""Shared pieces of the nerfrl environments: MJCF assembly, camera placement and matrices, and
the base class that turns a per-task scene into a gymnasium environment with multi-view
RGB + mask observations."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import abc  # noqa: E402
from typing import Any, ClassVar  # noqa: E402

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from nerfrl.envs.render import MultiViewRenderer, tile_grid  # noqa: E402
from nerfrl.names import SHAPE_SPLITS  # noqa: E402

CONVENTION = (
    "cameras[v] = K [R | t] maps world points (metres) to u = depth * (col, row, 1); row 0 is the "
    "top image row, pixel (r, c) covers [c, c+1) x [r, r+1) with centre (c + 0.5, r + 0.5); "
    "depth > 0 in front of the camera"
)
FOVY = 60.0  # degrees, every view
OBS_KEYS = ("images", "masks", "cameras", "keypoints", "state")


def camera_poses(
    views: int,
    target: np.ndarray,
    radius: float,
    perturbed: bool = False,
    azimuths: tuple[float, float] = (0.0, 360.0),
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(position, xyaxes [6]) of `views` cameras looking at `target`.

    Azimuths (deg) are spread evenly over the middle of V equal sectors of `azimuths` (so 4
    views on the full circle sit at 45, 135, 225, 315 deg), elevations alternate 60 / 70 deg:
    the placement is deterministic for any V. Perturbed views shift azimuth, elevation,
    distance and look-at point by small fixed amounts.
    """
    poses = []
    a0, a1 = azimuths
    for i in range(views):
        az = np.deg2rad(a0 + (a1 - a0) * (i + 0.5) / views + (7.0 if perturbed else 0.0))
        el = np.deg2rad((60.0 if i % 2 == 0 else 70.0) - (4.0 if perturbed else 0.0))
        r = radius * (1.06 if perturbed else 1.0)
        look = target + (np.array([0.01, -0.01, 0.005]) if perturbed else 0.0)
        pos = look + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        fwd = (look - pos) / np.linalg.norm(look - pos)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        poses.append((pos, np.concatenate([right, up])))
    return poses


def cameras_xml(
    views: int,
    target: np.ndarray,
    radius: float,
    perturbed_views: bool,
    azimuths: tuple[float, float],
) -> str:
    """<camera> elements: `views` standard ones, then (optionally) `views` perturbed ones."""
    poses = camera_poses(views, target, radius, azimuths=azimuths)
    if perturbed_views:
        poses += camera_poses(views, target, radius, perturbed=True, azimuths=azimuths)
    return "\n".join(
        f'<camera name="view{i}" pos="{_f(p)}" xyaxes="{_f(ax)}" fovy="{FOVY}"/>'
        for i, (p, ax) in enumerate(poses)
    )


def visual_xml(n_tiles: int, height: int, width: int) -> str:
    """<visual>: no shadows, no multisampling (bench_envs.py's floor needs both off; docs/speed.md),
    coarse tessellation (at 64 px a 16-sided cylinder looks round, and fine meshes slow the mug's
    render), and an offscreen buffer big enough for the tiles."""
    _, _, bh, bw = tile_grid(n_tiles, height, width)
    return (
        f'<visual><quality shadowsize="0" offsamples="0" numslices="16" numstacks="4" '
        f'numquads="1"/>'
        f'<global offwidth="{max(bw, 64)}" offheight="{max(bh, 64)}"/>'
        f'<headlight ambient=".4 .4 .4" diffuse=".6 .6 .6"/></visual>'
    )


def camera_matrices(
    model: mujoco.MjModel, data: mujoco.MjData, cam_ids: list[int], height: int, width: int
) -> np.ndarray:
    """P = K [R | t] per camera, float32 [V,3,4], in the contract's convention.

    MuJoCo cameras look along -z with +y up; the image convention has +row downwards and depth
    along the optical axis, so the camera frame is flipped by diag(1,-1,-1). MuJoCo's fovy is the
    vertical field of view and pixels are square, so fx = fy.
    """
    out = np.empty((len(cam_ids), 3, 4), np.float64)
    for v, c in enumerate(cam_ids):
        f = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[c]) / 2.0)
        k = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
        r = np.diag([1.0, -1.0, -1.0]) @ data.cam_xmat[c].reshape(3, 3).T
        t = -r @ data.cam_xpos[c]
        out[v] = k @ np.concatenate([r, t[:, None]], axis=1)
    return out.astype(np.float32)


def scene_xml(
    body: str,
    *,
    n_views: int,
    height: int,
    width: int,
    target: np.ndarray,
    radius: float,
    perturbed_views: bool,
    timestep: float,
    azimuths: tuple[float, float],
) -> str:
    """Full MJCF around a task's worldbody content `body`."""
    n_tiles = n_views * (2 if perturbed_views else 1)
    return f"""<mujoco model="nerfrl">
<compiler angle="radian"/>
<option timestep="{timestep}"/>
{visual_xml(n_tiles, height, width)}
<worldbody>
<light pos="0 0 1.5" dir="0 0 -1" directional="true" diffuse=".5 .5 .5" castshadow="false"/>
{body}
{cameras_xml(n_views, target, radius, perturbed_views, azimuths)}
</worldbody>
</mujoco>"""


def _f(x: Any) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(x))


def toward(step: np.ndarray, step_size: float) -> np.ndarray:
    """Action in [-1, 1]^d that moves by `step` (metres), shortened (direction kept) to fit."""
    a = np.asarray(step, np.float64) / step_size
    return (a / max(1.0, float(np.abs(a).max()))).astype(np.float32)


def box_corners(center: np.ndarray, xmat: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The 8 corners [8,3] of a box with centre, rotation matrix [3,3] and half sizes [3]."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return center + (signs * half) @ xmat.T


class NerfrlEnv(gym.Env, metaclass=abc.ABCMeta):
    """Base class: builds the model from the task's XML at every reset, renders observations.

    Subclasses set the class attributes and implement `_sample_shape`, `in_test_region`,
    `_body_xml`, `_init_config`, `_restore`, `_apply_action`, `_success`, `_failed`,
    `_keypoints`, `_state`, `oracle_action`.

    `shapes` picks the split an episode's shape comes from: "all" draws `_sample_shape` as it
    is; "train" and "test" redraw (on the same generator, so deterministic per seed) until the
    shape falls outside / inside `in_test_region`, i.e. `_sample_shape`'s distribution restricted
    to that side.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    objects: ClassVar[tuple[str, ...]]
    workspace: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]]]
    action_dim: ClassVar[int]
    step_size: ClassVar[float]
    max_steps: ClassVar[int]
    n_keypoints: ClassVar[int]
    state_dim: ClassVar[int]
    shape_dim: ClassVar[int]
    default_shape: ClassVar[tuple[float, ...]]
    camera_target: ClassVar[tuple[float, float, float]]
    camera_radius: ClassVar[float] = 0.5
    camera_azimuths: ClassVar[tuple[float, float]] = (0.0, 360.0)
    timestep: ClassVar[float] = 0.002
    episode_attrs: ClassVar[tuple[str, ...]] = ()
    """Attributes a step sets besides the MuJoCo state, read by later steps or callers (a snapshot
    keeps them)."""

    def __init__(
        self,
        *,
        views: int = 4,
        res: int | tuple[int, int] = 64,
        single_shape: bool = False,
        perturbed_views: bool = False,
        render_mode: str | None = None,
        observe: tuple[str, ...] = OBS_KEYS,
        shapes: str = "all",
    ) -> None:
        if views < 1:
            raise ValueError(f"views must be >= 1, got {views}")
        if shapes not in SHAPE_SPLITS:
            raise ValueError(f"shapes must be one of {', '.join(SHAPE_SPLITS)}, got {shapes!r}")
        if single_shape and shapes != "all":
            raise ValueError(f"shapes = {shapes!r} needs the multi-shape env, not single_shape")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if unknown := sorted(set(observe) - set(OBS_KEYS)):
            raise ValueError(f"unknown observation keys {unknown}; choose from {list(OBS_KEYS)}")
        self.views, self.single_shape, self.perturbed_views = views, single_shape, perturbed_views
        self.shapes = shapes
        self.height, self.width = (res, res) if isinstance(res, int) else (int(res[0]), int(res[1]))
        self.render_mode = render_mode
        self.n_cams = views * (2 if perturbed_views else 1)
        v, h, w, m = self.n_cams, self.height, self.width, len(self.objects)
        spaces = {
            "images": gym.spaces.Box(0, 255, (v, h, w, 3), np.uint8),
            "masks": gym.spaces.Box(0, 1, (v, m, h, w), np.bool_),
            "cameras": gym.spaces.Box(-np.inf, np.inf, (v, 3, 4), np.float32),
            "keypoints": gym.spaces.Box(-np.inf, np.inf, (self.n_keypoints, 3), np.float32),
            "state": gym.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32),
        }
        # State-only policies (keypoints, pose) skip rendering: it is most of a step's cost.
        self.observe = tuple(k for k in OBS_KEYS if k in observe)
        self.observation_space = gym.spaces.Dict({k: spaces[k] for k in self.observe})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32)
        self.renderer = MultiViewRenderer(h, w, m)
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.shape_params = np.asarray(self.default_shape, np.float64)
        self.steps = 0

    # --- model building -------------------------------------------------------------------
    def build(self, shape_params: np.ndarray) -> None:
        """(Re)compile the model for these shape parameters and point the renderer at it."""
        self.shape_params = np.asarray(shape_params, np.float64)
        xml = scene_xml(
            self._body_xml(self.shape_params),
            n_views=self.views,
            height=self.height,
            width=self.width,
            target=np.asarray(self.camera_target),
            radius=self.camera_radius,
            perturbed_views=self.perturbed_views,
            timestep=self.timestep,
            azimuths=self.camera_azimuths,
        )
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.cam_ids = [self.model.camera(f"view{i}").id for i in range(self.n_cams)]
        self.geom_obj = self._geom_objects()
        self.renderer.set_model(self.model, self.cam_ids, self.geom_obj)
        self._on_build()
        mujoco.mj_forward(self.model, self.data)
        self.cameras = camera_matrices(self.model, self.data, self.cam_ids, self.height, self.width)

    def _geom_objects(self) -> np.ndarray:
        """Object index per geom: the object named by the geom's nearest body (itself or an
        ancestor) that carries an object's name, so a part can be an object inside another."""
        m = self.model
        body_obj = np.full(m.nbody, -1, np.int64)
        for b in range(1, m.nbody):
            node = b
            while node != 0 and m.body(node).name not in self.objects:
                node = m.body_parentid[node]
            if node != 0:
                body_obj[b] = self.objects.index(m.body(node).name)
        return body_obj[m.geom_bodyid]

    def geoms_of(self, obj: str) -> np.ndarray:
        """bool [ngeom]: which geoms belong to object `obj`."""
        return self.geom_obj == self.objects.index(obj)

    def _on_build(self) -> None:
        """Hook for subclasses to cache ids after a rebuild."""

    # --- gymnasium API --------------------------------------------------------------------
    def sample_shape(self) -> np.ndarray:
        """Shape parameters for the next episode from the `shapes` split (fixed ones in the
        single-shape variant)."""
        if self.single_shape:
            return np.asarray(self.default_shape, np.float64)
        while True:
            shape = self._sample_shape(self.np_random)
            if self.shapes == "all" or self.in_test_region(shape) == (self.shapes == "test"):
                return shape

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.build(self.sample_shape())
        self._init_config(self.np_random)
        mujoco.mj_forward(self.model, self.data)
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64).reshape(self.action_dim), -1.0, 1.0)
        self._apply_action(a * self.step_size)
        self.steps += 1
        success = self._success()
        terminated = success or self._failed()
        truncated = (not terminated) and self.steps >= self.max_steps
        return self._obs(), float(success), terminated, truncated, self._info(success)

    def _info(self, success: bool | None = None) -> dict[str, Any]:
        return {
            "success": bool(self._success() if success is None else success),
            "shape_params": self.shape_params.astype(np.float32),
        }

    def _obs(self) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        if "images" in self.observe or "masks" in self.observe:
            obs["images"], obs["masks"] = self.renderer.render(self.data)
        obs["cameras"] = self.cameras.copy()
        obs["keypoints"] = np.asarray(self._keypoints(), np.float32)
        obs["state"] = np.asarray(self._state(), np.float32)
        return {k: obs[k] for k in self.observe}

    def restore(self, shape_params: np.ndarray, state: np.ndarray, keypoints: np.ndarray) -> None:
        """Rebuild a recorded sample's scene from what `collect` stores of it (shape_params,
        state, keypoints): geometry, cameras and object poses as they were rendered, so the
        sample's ground truth (meshes, masks) can be recomputed without a stored MuJoCo state."""
        self.build(shape_params)
        self._restore(np.asarray(state, np.float64), np.asarray(keypoints, np.float64))
        mujoco.mj_forward(self.model, self.data)

    def snapshot(self) -> dict[str, Any]:
        """Everything the episode's next steps depend on: shape, MuJoCo's integration state
        (positions, velocities, mocap, warm start), the step count, the generator and
        `episode_attrs`. `resume` in a fresh env of the same kind goes on from here bit for bit,
        so a killed PPO run can resume where it stopped."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, physics, spec)
        return {
            "shape_params": self.shape_params.copy(),
            "physics": physics,
            "steps": self.steps,
            "rng": self.np_random.bit_generator.state,
            "attrs": {a: getattr(self, a) for a in self.episode_attrs},
        }

    def resume(self, snapshot: dict[str, Any]) -> None:
        """Continue the episode `snapshot` recorded (in this env or another of the same kind)."""
        self.build(snapshot["shape_params"])
        mujoco.mj_setState(
            self.model, self.data, snapshot["physics"], mujoco.mjtState.mjSTATE_INTEGRATION
        )
        mujoco.mj_forward(self.model, self.data)
        self.steps = snapshot["steps"]
        self.np_random.bit_generator.state = snapshot["rng"]
        for a, v in snapshot["attrs"].items():
            setattr(self, a, v)

    def render(self) -> np.ndarray | None:
        """First view's RGB image (rgb_array mode)."""
        if self.render_mode != "rgb_array":
            return None
        return self.renderer.render(self.data)[0][0]

    def close(self) -> None:
        self.renderer.close()

    # --- helpers for kinematic agents -----------------------------------------------------
    def penetration(self, geom_mask: np.ndarray) -> float:
        """Deepest penetration (metres, >= 0) of any current contact involving a geom with
        `geom_mask[g]` (bool [ngeom])."""
        con = self.data.contact
        if len(con.dist) == 0:
            return 0.0
        hit = geom_mask[con.geom1] | geom_mask[con.geom2]
        return float(max(0.0, -con.dist[hit].min())) if hit.any() else 0.0

    def move_mocap(
        self,
        delta: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        geom_mask: np.ndarray,
        tol: float,
        substeps: int = 2,
        inner: int = 10,
    ) -> bool:
        """Translate mocap body 0 by `delta` in `substeps` x `inner` physics steps.

        The kinematic agent pushes free objects through contacts; an increment that would push it
        deeper than `tol` into something that does not give way is reverted and the agent holds
        still for the rest of the action (physics keeps running). Returns False when blocked.
        """
        m, d = self.model, self.data
        inc = np.zeros(3)
        inc[: len(delta)] = np.asarray(delta) / (substeps * inner)
        free = True
        for _ in range(substeps * inner):
            prev = d.mocap_pos[0].copy()
            if free:
                d.mocap_pos[0] = np.clip(prev + inc, lo, hi)
            mujoco.mj_step(m, d)
            if free and self.penetration(geom_mask) > tol:
                d.mocap_pos[0] = prev
                free = False
        mujoco.mj_forward(m, d)
        return free

    # --- task interface -------------------------------------------------------------------
    @abc.abstractmethod
    def _sample_shape(self, rng: np.random.Generator) -> np.ndarray:
        """Random shape parameters [shape_dim]."""

    @staticmethod
    @abc.abstractmethod
    def in_test_region(shape: np.ndarray) -> bool:
        """Whether shape parameters [shape_dim] lie in the region held out of training: the
        `test` split's shapes, which the `train` split never draws."""

    @abc.abstractmethod
    def _body_xml(self, shape: np.ndarray) -> str:
        """Worldbody MJCF of the task's objects for these shape parameters."""

    @abc.abstractmethod
    def _init_config(self, rng: np.random.Generator) -> None:
        """Random initial configuration of the freshly built model."""

    @abc.abstractmethod
    def _restore(self, state: np.ndarray, keypoints: np.ndarray) -> None:
        """Pose the freshly built model as recorded in `state` [state_dim] and `keypoints`
        [n_keypoints, 3] (what `_state` and `_keypoints` returned)."""

    @abc.abstractmethod
    def _apply_action(self, delta: np.ndarray) -> None:
        """Execute a displacement (metres) of the agent."""

    @abc.abstractmethod
    def _success(self) -> bool:
        """Whether the current state earns the sparse reward."""

    def _failed(self) -> bool:
        """Whether the episode ended without success (an object left the scene)."""
        return False

    @abc.abstractmethod
    def _keypoints(self) -> np.ndarray:
        """Privileged keypoints [n_keypoints, 3]."""

    @abc.abstractmethod
    def _state(self) -> np.ndarray:
        """Privileged low-dimensional state [state_dim]."""

    @abc.abstractmethod
    def oracle_action(self) -> np.ndarray:
        """Scripted action in [-1, 1]^action_dim from privileged state."""
