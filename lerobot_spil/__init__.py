"""lerobot-spil: SPIL policies and a MuJoCo CALVIN benchmark as a LeRobot plugin.

Importing this package registers, in LeRobot's own registries:
- policies ``spil_skill_prior`` (stage 1), ``spil`` (stage 2) and ``hulc`` (the Table-I baseline),
- envs ``calvin`` and ``calvin_a`` … ``calvin_d``,
- robots ``calvin_sim`` and ``spil_franka_ee``.
"""

import os

# MuJoCo picks its OpenGL backend when it is first imported; on a headless machine only EGL (Mesa) works.
# Set MUJOCO_GL yourself (e.g. "glfw") before importing to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from lerobot_spil import envs, policies, robots  # noqa: E402, F401
from lerobot_spil.datasets import fast_frames  # noqa: E402

fast_frames.install()  # camera-free datasets of this schema: in-memory window reads (see fast_frames.py)

__version__ = "0.1.0"
