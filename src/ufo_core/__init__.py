"""ufo core: contracts, registry, robot specs, motion data, simulation and the `ufo` command line.

Algorithms, robots and extra data formats are plugins; this package never imports one by name.
"""

import os as _os

__version__ = "0.1.0"

# MuJoCo picks its OpenGL platform when `mujoco` is first imported, so an offscreen default has to be in place
# before that: EGL on machines with an NVIDIA device, OSMesa elsewhere. A user's own MUJOCO_GL always wins.
if "MUJOCO_GL" not in _os.environ:
    _os.environ["MUJOCO_GL"] = "egl" if _os.path.exists("/dev/nvidia0") else "osmesa"
    if _os.environ["MUJOCO_GL"] == "osmesa":
        _os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
