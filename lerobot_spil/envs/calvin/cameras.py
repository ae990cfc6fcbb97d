"""The two CALVIN cameras rendered offscreen with mujoco.Renderer.

`static` is calvin_env's fixed camera (200×200, vertical fov 10°), `gripper` the camera on the hand (84×84, fov
75°); both are named cameras in the MJCF. The fast path (default) switches off shadows, reflections and the skybox
renders without multisampling and tessellates round shapes coarsely: on a CPU (Mesa llvmpipe) a 200×200 frame
then takes ~1.5 ms of CPU instead of ~30 ms (the shadow map alone is a 2048² render).
"""

from __future__ import annotations

import mujoco
import numpy as np

CAMERA_NAMES = ("static", "gripper")


def as_hw(size: int | tuple[int, int], name: str) -> tuple[int, int]:
    """(height, width) from an int (square) or a pair; rejects non-positive sizes naming the camera."""
    hw = (size, size) if isinstance(size, int | np.integer) else tuple(size)
    if len(hw) != 2 or not all(isinstance(v, int | np.integer) and v > 0 for v in hw):
        raise ValueError(f"{name}_size must be a positive int or (height, width) of positive ints, got {size!r}")
    return int(hw[0]), int(hw[1])


class CameraRig:
    """One offscreen renderer per camera; `render(data)` returns {"static": (H,W,3) uint8, "gripper": (h,w,3)}."""

    def __init__(self, model: mujoco.MjModel, sizes: dict[str, tuple[int, int]], fast: bool = True) -> None:
        for name in sizes:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
                raise ValueError(f"camera {name!r} is not in the model; expected one of {list(CAMERA_NAMES)}")
        # the offscreen buffer must hold the largest image
        model.vis.global_.offheight = max(model.vis.global_.offheight, *(h for h, _ in sizes.values()))
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, *(w for _, w in sizes.values()))
        quality = model.vis.quality
        if fast:
            # no multisampling, and coarser tessellation of capsules/cylinders/spheres and box faces: on llvmpipe
            # the default 28 slices x 16 stacks and 4x4 quads per box face cost more than the pixels do
            quality.offsamples, quality.numslices, quality.numstacks, quality.numquads = 0, 10, 5, 1
        else:
            quality.offsamples = max(quality.offsamples, 4)
        self.fast = fast
        self._renderers: dict[str, mujoco.Renderer] = {}
        for name, (h, w) in sizes.items():
            renderer = mujoco.Renderer(model, height=h, width=w)
            flags = renderer.scene.flags
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                         mujoco.mjtRndFlag.mjRND_SKYBOX):
                flags[flag] = not fast
            self._renderers[name] = renderer

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        images = {}
        for name, renderer in self._renderers.items():
            renderer.update_scene(data, camera=name)
            images[name] = renderer.render()
        return images

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
