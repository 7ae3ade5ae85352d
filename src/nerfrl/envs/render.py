"""Multi-view RGB + segmentation rendering of a MuJoCo scene into one tiled offscreen buffer.

All views are drawn into tiles of a single framebuffer and read back with one
`mjr_readPixels` per pass (RGB, then segmentation): one read-back per pass instead of one per
view is what makes 4 views cost about as much as one or two naive `mujoco.Renderer` calls.
The model's XML must enlarge the offscreen buffer to at least `tile_grid(V, H, W)`
(see `nerfrl.envs.scene.visual_xml`).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def tile_grid(views: int, height: int, width: int) -> tuple[int, int, int, int]:
    """(rows, cols, buffer_height, buffer_width) of the tile layout for `views` tiles."""
    cols = math.ceil(math.sqrt(views))
    rows = math.ceil(views / cols)
    return rows, cols, rows * height, cols * width


class MultiViewRenderer:
    """Renders `cam_ids` of a model into images [V,H,W,3] uint8 and object masks [V,m,H,W] bool.

    `geom_obj[g]` is the object index (0..m-1) of geom g, or -1 for geoms that belong to no
    object (table, floor). The GL context is created lazily on the first render, so the
    renderer (and the environment owning it) can be built in one process and used in another.
    """

    def __init__(self, height: int, width: int, n_objects: int) -> None:
        self.height, self.width, self.n_objects = height, width, n_objects
        self._gl: mujoco.GLContext | None = None
        self._con: mujoco.MjrContext | None = None
        self._model: mujoco.MjModel | None = None
        self._scene: mujoco.MjvScene | None = None
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam_ids: list[int] = []
        self._geom_obj = np.zeros(0, np.int64)
        self._lut: np.ndarray | None = None

    def set_model(self, model: mujoco.MjModel, cam_ids: list[int], geom_obj: np.ndarray) -> None:
        """Switch to a (re-built) model; GL resources are re-made on the next render."""
        self._free_model_resources()
        self._model, self._cam_ids, self._geom_obj = model, list(cam_ids), geom_obj
        rows, cols, bh, bw = tile_grid(len(cam_ids), self.height, self.width)
        if model.vis.global_.offheight < bh or model.vis.global_.offwidth < bw:
            raise ValueError(
                f"offscreen buffer {model.vis.global_.offwidth}x"
                f"{model.vis.global_.offheight} smaller than tiles {bw}x{bh}"
            )
        self._viewports = [
            mujoco.MjrRect(
                (i % cols) * self.width, (i // cols) * self.height, self.width, self.height
            )
            for i in range(len(cam_ids))
        ]
        self._full = mujoco.MjrRect(0, 0, bw, bh)
        self._rgb = np.empty((bh, bw, 3), np.uint8)

    def _ensure_gl(self) -> None:
        assert self._model is not None, "set_model first"
        if self._gl is None:
            _, _, bh, bw = tile_grid(len(self._cam_ids), self.height, self.width)
            self._gl = mujoco.GLContext(max(bw, 1), max(bh, 1))
        self._gl.make_current()
        if self._con is None:
            self._scene = mujoco.MjvScene(self._model, maxgeom=self._model.ngeom + 16)
            self._con = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_50)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
            self._lut = None

    def _pass(self, data: mujoco.MjData, segment: bool) -> np.ndarray:
        """Draw every view into its tile, read the whole buffer once; returns [V,H,W,3]."""
        scene, con = self._scene, self._con
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        for cam_id, viewport in zip(self._cam_ids, self._viewports, strict=True):
            self._cam.fixedcamid = cam_id
            mujoco.mjv_updateScene(
                self._model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            if segment and self._lut is None:
                self._lut = self._segment_lut()
                self._lut_u8 = np.full(256, -1, np.int8)
                self._lut_u8[: len(self._lut)] = self._lut[:256]
            mujoco.mjr_render(viewport, scene, con)
        mujoco.mjr_readPixels(self._rgb, None, self._full, con)
        tiles = np.empty((len(self._cam_ids), self.height, self.width, 3), np.uint8)
        for i, vp in enumerate(self._viewports):
            tile = self._rgb[vp.bottom : vp.bottom + self.height, vp.left : vp.left + self.width]
            tiles[i] = tile[::-1]  # OpenGL rows are bottom-up; row 0 of the image is the top
        return tiles

    def _segment_lut(self) -> np.ndarray:
        """Map segmentation colour id (segid + 1; 0 = background) to object index or -1."""
        scene = self._scene
        lut = np.full(scene.ngeom + 2, -1, np.int64)
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.segid >= 0:
                lut[g.segid + 1] = self._geom_obj[g.objid]
        return lut

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """images [V,H,W,3] uint8, masks [V,m,H,W] bool for the current `data`."""
        self._ensure_gl()
        images = self._pass(data, segment=False)
        seg = self._pass(data, segment=True)
        if len(self._lut) <= 256:  # every id fits the red byte
            obj = self._lut_u8[seg[..., 0]]
        else:
            s = seg.astype(np.int64)
            ids = s[..., 0] | (s[..., 1] << 8) | (s[..., 2] << 16)
            obj = self._lut[np.minimum(ids, len(self._lut) - 1)]  # [V,H,W]
        masks = obj[:, None] == np.arange(self.n_objects, dtype=obj.dtype)[None, :, None, None]
        return images, masks

    def _free_model_resources(self) -> None:
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
        self._con, self._scene, self._lut = None, None, None

    def __getstate__(self) -> dict:
        """GL objects never travel: the copy makes its own context on first render."""
        return {
            "size": (self.height, self.width, self.n_objects),
            "model": (self._model, self._cam_ids, self._geom_obj),
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(*state["size"])
        if state["model"][0] is not None:
            self.set_model(*state["model"])

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context."""
        self._free_model_resources()
        if self._gl is not None:
            self._gl.free()
            self._gl = None
