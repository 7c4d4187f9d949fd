"""The one default of `MUJOCO_GL`, MuJoCo's choice of OpenGL backend (it imports nothing heavy).

MuJoCo reads `MUJOCO_GL` once, when it is first imported, so this must run before anything
imports mujoco. EGL renders offscreen without a display; with Debian's Mesa EGL (`libegl1
libegl-mesa0 libgl1-mesa-dri`) it renders on the CPU (llvmpipe). Where libEGL is not installed
(some GPU servers), pointing MuJoCo at EGL would make its import fail, so the default is left
unset there.
"""

from __future__ import annotations

import ctypes.util
import os


def default_mujoco_gl() -> str | None:
    """Set `MUJOCO_GL=egl` unless it is set already or libEGL is not found; a user's value stays.

    Returns the value now in effect (None: unset, MuJoCo picks its own backend).
    """
    if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
    return os.environ.get("MUJOCO_GL")
