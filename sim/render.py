"""One-pass RGB-D rendering for software OpenGL.

``mujoco.Renderer`` draws the scene once for colour and again for depth. Reading both buffers of
one draw halves the cost of an RGB-D camera on llvmpipe, where each draw is ~8 ms. Built on
MuJoCo's public rendering API (GLContext, MjrContext, mjv_updateScene, mjr_render,
mjr_readPixels); the depth conversion is the one ``mujoco.Renderer`` uses (reversed-Z).
"""

from __future__ import annotations

import mujoco
import numpy as np

_OFF_FLAGS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
              mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG)


class RgbdRenderer:
    """Renders named cameras of ``model``: colour (H, W, 3) uint8 and optionally z-depth (H, W) metres."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 10000) -> None:
        self.model, self.width, self.height = model, width, height
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        # Read depth as 1 = near, 0 = far (reversed Z, better precision far away), as mujoco.Renderer does.
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        for flag in _OFF_FLAGS:  # software GL: nothing that costs fill rate and buys nothing
            self._scene.flags[flag] = 0
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        extent = model.stat.extent
        near, far = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._c = float(np.float32(-0.5) * c - np.float32(0.5))   # reversed-Z perspective terms
        self._d = float(np.float32(-0.5) * d)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)

    def render(self, data: mujoco.MjData, camera: str, depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """``(rgb (H, W, 3) uint8, depth_m (H, W) float64 | None)``, top row first; new arrays."""
        self._gl.make_current()
        self._cam.fixedcamid = self.model.camera(camera).id
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth if depth else None, self._rect, self._con)
        rgb = np.flipud(self._rgb).copy()  # OpenGL rows run bottom-up
        if not depth:
            return rgb, None
        z = self._d / (np.flipud(self._depth).astype(np.float64) + self._c)
        return rgb, z

    def close(self) -> None:
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._con = None
