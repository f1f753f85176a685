"""PROBE: proprioceptive obstacle detection and estimation with legged robots.

Data flows envs → policies → data → orm → eval; ``recipes/`` chains them by the files they write.
"""
import ctypes.util as _ctypes_util
import os as _os

__version__ = "0.1.0"


def _choose_gl_backend() -> None:
    """Picks MuJoCo's OpenGL backend before dm_control is imported, unless the user chose one.

    Without a display, dm_control would try GLFW first and warn; headless machines render with
    EGL (a GPU) or OSMesa (CPU, Debian's libosmesa6), and simulation needs neither.
    """
    if "MUJOCO_GL" in _os.environ or _os.environ.get("DISPLAY"):
        return
    if _ctypes_util.find_library("EGL") and _os.path.exists("/dev/dri"):
        backend = "egl"
    elif _ctypes_util.find_library("OSMesa"):
        backend = "osmesa"
    else:
        backend = "disabled"
    _os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        _os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


_choose_gl_backend()
