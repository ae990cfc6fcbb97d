"""The two CALVIN cameras rendered offscreen with MuJoCo's OpenGL renderer (one context for both).

`static` is calvin_env's fixed camera (200×200, vertical fov 10°), `gripper` the camera on the hand (84×84, fov
75°); both are named cameras in the MJCF. The fast path (default) switches off shadows, reflections and the skybox
renders without multisampling and tessellates round shapes coarsely: on a CPU (Mesa llvmpipe) a 200×200 frame
then takes ~1.5 ms of CPU instead of ~30 ms (the shadow map alone is a 2048² render).
"""

from __future__ import annotations

import os

# Mesa's llvmpipe rasterizes with one thread per core by default; for frames this small the hand-offs cost more
# than they save (measured on 2 cores: ~20% less wall time per step with one thread). Read when the first OpenGL
# context is made; set LP_NUM_THREADS yourself to choose otherwise.
os.environ.setdefault("LP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

CAMERA_NAMES = ("static", "gripper")


def as_hw(size: int | tuple[int, int], name: str) -> tuple[int, int]:
    """(height, width) from an int (square) or a pair; rejects non-positive sizes naming the camera."""
    hw = (size, size) if isinstance(size, int | np.integer) else tuple(size)
    if len(hw) != 2 or not all(isinstance(v, int | np.integer) and v > 0 for v in hw):
        raise ValueError(f"{name}_size must be a positive int or (height, width) of positive ints, got {size!r}")
    return int(hw[0]), int(hw[1])


class CameraRig:
    """All cameras rendered offscreen with one GL context; ``render(data)`` returns {"static": (H,W,3) uint8, ...}.

    The cameras share one offscreen buffer, side by side: each is drawn into its own viewport (its own
    ``MjvScene``, so the headlight follows that camera as with one ``mujoco.Renderer`` per camera: the pixels are
    the same), then the whole buffer is read back once. With Mesa's software rasterizer the read-back waits for the
    drawing to finish, and a context switch flushes it: one context and one read per frame instead of one per
    camera costs ~12% less CPU for CALVIN's two cameras.
    """

    def __init__(self, model: mujoco.MjModel, sizes: dict[str, tuple[int, int]], fast: bool = True) -> None:
        self._camera_ids = {}
        for name in sizes:
            camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if camera_id < 0:
                raise ValueError(f"camera {name!r} is not in the model; expected one of {list(CAMERA_NAMES)}")
            self._camera_ids[name] = camera_id
        # viewports side by side along x, bottom-aligned (OpenGL's origin is the lower left corner)
        self._rects, x = {}, 0
        for name, (h, w) in sizes.items():
            self._rects[name] = mujoco.MjrRect(x, 0, w, h)
            x += w
        self._height, self._width = max(h for h, _ in sizes.values()), x
        model.vis.global_.offheight = max(model.vis.global_.offheight, self._height)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self._width)
        quality = model.vis.quality
        if fast:
            # no multisampling, and coarser tessellation of capsules/cylinders/spheres and box faces: on llvmpipe
            # the default 28 slices x 16 stacks and 4x4 quads per box face cost more than the pixels do
            quality.offsamples, quality.numslices, quality.numstacks, quality.numquads = 0, 10, 5, 1
        else:
            quality.offsamples = max(quality.offsamples, 4)
        self.fast = fast
        self._model = model
        self._gl = mujoco.GLContext(self._width, self._height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._scenes: dict[str, mujoco.MjvScene] = {}
        for name in sizes:
            scene = mujoco.MjvScene(model, maxgeom=10000)
            for flag in (
                mujoco.mjtRndFlag.mjRND_SHADOW,
                mujoco.mjtRndFlag.mjRND_REFLECTION,
                mujoco.mjtRndFlag.mjRND_SKYBOX,
            ):
                scene.flags[flag] = not fast
            self._scenes[name] = scene
        self._buffer_rect = mujoco.MjrRect(0, 0, self._width, self._height)
        self._pixels = np.empty((self._height, self._width, 3), np.uint8)

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        if self._context is None:
            raise RuntimeError("CameraRig.render() called after close()")
        self._gl.make_current()
        for name, scene in self._scenes.items():
            self._camera.fixedcamid = self._camera_ids[name]
            mujoco.mjv_updateScene(
                self._model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value, scene
            )
            mujoco.mjr_render(self._rects[name], scene, self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._buffer_rect, self._context)
        image = self._pixels[::-1]  # read bottom row first
        images = {}
        for name, rect in self._rects.items():
            top = self._height - rect.height
            images[name] = np.ascontiguousarray(image[top:, rect.left : rect.left + rect.width])
        return images

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
            self._gl.free()
