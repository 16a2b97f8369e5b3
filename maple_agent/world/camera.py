"""Offscreen RGB-D + instance-segmentation rendering of named MuJoCo cameras.

Two passes per frame: a segmentation pass whose colour buffer carries geom ids and
whose depth buffer gives metric depth, and a plain colour pass. Shadows and
reflections are off: they cost most of the frame on a software renderer and tell a
grasp network nothing.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from maple_agent.errors import RenderError
from maple_agent.types import CameraIntrinsics, CameraView, Pose

_CV_FROM_GL = np.diag([1.0, -1.0, -1.0])  # MuJoCo cameras look down -z with y up


def intrinsics_of(model: mujoco.MjModel, camera: str, width: int, height: int) -> CameraIntrinsics:
    camera_id = model.camera(camera).id
    f = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[camera_id]) / 2)
    return CameraIntrinsics(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)


def camera_pose(data: mujoco.MjData, camera: str) -> Pose:
    """Camera-to-world pose in OpenCV axes (x right, y down, z forward)."""
    cam = data.camera(camera)
    return Pose.from_matrix(cam.xpos.copy(), cam.xmat.reshape(3, 3) @ _CV_FROM_GL)


class CameraRig:
    """Renders any named camera of a compiled model into ``CameraView``s.

    The OpenGL context lives as long as the rig (a software renderer compiles its
    shaders per context, which costs more than a frame); ``bind`` points it at a new
    model after a reset. ``geom_instance`` maps a geom id to the anonymous instance
    number written to ``CameraView.instance_ids`` (0 for table, robot and background).
    """

    def __init__(self, width: int = 320, height: int = 240) -> None:
        self.width, self.height = width, height
        self.model: mujoco.MjModel | None = None
        self._context = None
        try:
            self._gl = mujoco.GLContext(width, height)
            self._gl.make_current()
        except Exception as error:  # the GL backends raise a zoo of types
            raise RenderError(self._no_gl_message(error)) from error
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._ids = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)

    @staticmethod
    def _no_gl_message(error: Exception) -> str:
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        return f"cannot create an offscreen OpenGL context with MUJOCO_GL={backend} ({error})"

    def bind(self, model: mujoco.MjModel, geom_instance: np.ndarray) -> None:
        """Render ``model`` from now on."""
        self._free_context()
        self.model = model
        self._lookup = np.concatenate([[0], np.asarray(geom_instance, dtype=np.int32)])
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self._gl.make_current()
        try:
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        except Exception as error:
            raise RenderError(self._no_gl_message(error)) from error
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        extent = model.stat.extent
        self._near = np.float32(model.vis.map.znear * extent)
        self._far = np.float32(model.vis.map.zfar * extent)

    def _metric_depth(self) -> np.ndarray:
        # Reversed-Z perspective depth buffer back to metres along the optical axis.
        near, far = self._near, self._far
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return (d / (self._zbuf.astype(np.float64) + c)).astype(np.float32)

    def render(self, data: mujoco.MjData, camera: str) -> CameraView:
        if self._context is None:
            raise RenderError("the camera rig is not bound to a model", hint="call bind(model, geom_instance) first")
        self._gl.make_current()
        self._camera.fixedcamid = self.model.camera(camera).id
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._ids, self._zbuf, self._rect, self._context)
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)

        segid = self._ids.astype(np.int32)
        segid = segid[..., 0] + (segid[..., 1] << 8) + (segid[..., 2] << 16)
        geom_of_segid = np.full(self._scene.ngeom + 1, -1, dtype=np.int64)
        for k in range(self._scene.ngeom):
            geom = self._scene.geoms[k]
            if geom.segid != -1 and geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                geom_of_segid[geom.segid + 1] = geom.objid
        instance = self._lookup[geom_of_segid[segid] + 1]
        return CameraView(
            name=camera,
            rgb=np.flipud(self._rgb).copy(),
            depth=np.flipud(self._metric_depth()).copy(),
            instance_ids=np.flipud(instance).astype(np.int32),
            intrinsics=intrinsics_of(self.model, camera, self.width, self.height),
            pose=camera_pose(data, camera),
        )

    def _free_context(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None

    def close(self) -> None:
        self._free_context()
        if self._gl is not None:
            self._gl.free()
            self._gl = None
