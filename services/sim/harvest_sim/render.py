"""Headless MuJoCo rendering of one camera: RGB + metric depth in one pass, and a geom-id segmentation pass.

Why not ``mujoco.Renderer``: it renders depth and segmentation in separate passes and recreates buffers on
every call; the sim needs RGB and depth of the *same* pass (aligned like a D415 with align-to-colour) and a
cheap geom-id image for visible masks. MUJOCO_GL selects EGL (the default, set in ``harvest_sim/__init__``) or
OSMesa; both are CPU-only here.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


class SceneRenderer:
    """Offscreen renderer bound to one model and one named camera."""

    def __init__(
        self, model, camera: str, width: int, height: int, shadows: bool = False, max_geoms: int = 20000
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.width, self.height = width, height
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.camera_id < 0:
            raise ValueError(f"camera {camera!r} not in the model")
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=max_geoms)
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        # Reversed Z (1 at near, 0 at far) keeps float depth precise far away; _linear_depth assumes it.
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self.shadows = shadows
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)
        extent = model.stat.extent
        self.near_m = float(model.vis.map.znear * extent)
        self.far_m = float(model.vis.map.zfar * extent)

    @property
    def shadows(self) -> bool:
        return bool(self._scene.flags[self._mj.mjtRndFlag.mjRND_SHADOW])

    @shadows.setter
    def shadows(self, value: bool) -> None:
        self._scene.flags[self._mj.mjtRndFlag.mjRND_SHADOW] = bool(value)

    def _update(self, data, segment: bool) -> None:
        mj = self._mj
        self._gl.make_current()
        mj.mjv_updateScene(self.model, data, self._opt, None, self._cam, mj.mjtCatBit.mjCAT_ALL, self._scene)
        self._scene.flags[mj.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = segment

    def render_rgb_depth(self, data, with_depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """RGB uint8 HxWx3 (top row first) and planar depth in metres (inf where nothing was hit)."""
        mj = self._mj
        self._update(data, segment=False)
        mj.mjr_render(self._rect, self._scene, self._ctx)
        mj.mjr_readPixels(self._rgb, self._depth if with_depth else None, self._rect, self._ctx)
        rgb = np.flipud(self._rgb).copy()
        if not with_depth:
            return rgb, None
        return rgb, self._linear_depth(np.flipud(self._depth))

    def _linear_depth(self, zbuf: np.ndarray) -> np.ndarray:
        # MuJoCo renders with reversed Z: window depth 1 at the near plane, 0 at the far plane.
        near, far = self.near_m, self.far_m
        z = zbuf.astype(np.float64)
        c = -0.5 * (-(far + near) / (far - near)) - 0.5
        d = -0.5 * (-(2.0 * far * near) / (far - near))
        depth = d / (z + c)
        depth[(z <= 0.0) | (depth >= far * 0.999)] = np.inf
        return depth.astype(np.float32)

    def render_segmentation(self, data) -> np.ndarray:
        """int32 HxW geom id of the surface seen at each pixel, -1 where the ray hits nothing."""
        mj = self._mj
        self._update(data, segment=True)
        mj.mjr_render(self._rect, self._scene, self._ctx)
        mj.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        seg = np.flipud(self._rgb).astype(np.int32)
        segid = seg[..., 0] + (seg[..., 1] << 8) + (seg[..., 2] << 16)  # scene geom index + 1, 0 = none
        ngeom = self._scene.ngeom
        lut = np.full(ngeom + 1 + 1, -1, dtype=np.int32)
        geoms = self._scene.geoms
        for i in range(ngeom):
            g = geoms[i]
            if g.objtype == mj.mjtObj.mjOBJ_GEOM and g.segid >= 0:
                lut[g.segid + 1] = g.objid
        segid = np.where(segid <= ngeom, segid, 0)
        return lut[segid]

    def upload_textures(self, texids) -> None:
        """Send textures whose pixels changed in ``model.tex_data`` to the GPU (the context copied them once)."""
        self._gl.make_current()
        for t in texids:
            self._mj.mjr_uploadTexture(self.model, self._ctx, int(t))

    def close(self) -> None:
        if self._gl is not None:
            self._ctx.free()
            self._gl.free()
            self._gl = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
