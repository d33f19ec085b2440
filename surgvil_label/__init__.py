"""surgvil-label: weak robot-action labels from surgical video."""

import os

# MuJoCo picks its OpenGL backend when it is first imported. The machines this runs on are
# headless, and EGL renders offscreen there; MUJOCO_GL=osmesa is the software fallback.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
