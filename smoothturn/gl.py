"""MuJoCo's OpenGL backend (``MUJOCO_GL``) and the one message for when there is none.

Offscreen rendering needs a backend chosen *before* MuJoCo is imported: ``MUJOCO_GL=egl`` (GPU,
or Mesa's EGL) or ``MUJOCO_GL=osmesa`` (pure CPU; Debian's ``libosmesa6``). On a headless Linux
machine (no ``DISPLAY``/``WAYLAND_DISPLAY``) with ``MUJOCO_GL`` unset, :func:`import_mujoco`
picks the first of the two whose libraries load (:func:`choose_backend`), so that
``smoothturn play --video`` works without setting anything. When ``MUJOCO_GL`` names a backend
whose library is missing, ``import mujoco`` itself fails inside PyOpenGL (``'NoneType' object has
no attribute 'glGetError'``); :func:`import_mujoco` turns that into a :class:`RenderError` with the
fix, the same message as when no backend is set. This module imports nothing heavy, so the CLI can
call it before anything imports MuJoCo.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

GL_HINT = ("set MUJOCO_GL=egl (GPU or Mesa EGL) or MUJOCO_GL=osmesa (CPU; Debian: apt-get install libosmesa6) "
           "before running")


class RenderError(RuntimeError):
    """Rendering is not possible here (no display, no GL backend); the message says what to do."""


def no_gl_message(exc: BaseException) -> str:
    """One line: no OpenGL backend, which ``MUJOCO_GL`` was tried and why it failed, and the fix."""
    gl = os.environ.get("MUJOCO_GL", "") or "unset"
    return f"no OpenGL backend for offscreen rendering (MUJOCO_GL={gl}: {type(exc).__name__}: {exc}); {GL_HINT}"


#: Headless backends in the order tried, with the shared libraries each needs (PyOpenGL's names).
HEADLESS_BACKENDS = (("egl", ("EGL", "GL")), ("osmesa", ("OSMesa",)))


def _loads(lib: str) -> bool:
    path = ctypes.util.find_library(lib)
    if path is None:
        return False
    try:
        ctypes.CDLL(path)
    except OSError:
        return False
    return True


def choose_backend() -> str | None:
    """Set ``MUJOCO_GL`` to the first headless backend whose libraries load, when it is unset, there
    is no display, this is Linux and MuJoCo is not imported yet; returns the backend set, or None."""
    if (os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            or not sys.platform.startswith("linux") or "mujoco" in sys.modules):
        return None
    for backend, libs in HEADLESS_BACKENDS:
        if all(_loads(lib) for lib in libs):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def import_mujoco():
    """``import mujoco`` after :func:`choose_backend`; RenderError (:func:`no_gl_message`) when the
    ``MUJOCO_GL`` that the user set names a backend whose library is missing. A backend chosen here
    that fails to import is dropped again (MuJoCo then imports without one)."""
    chosen = choose_backend()
    try:
        import mujoco
    except Exception as exc:  # noqa: BLE001 — PyOpenGL fails with AttributeError, ImportError, OSError
        if chosen is not None:
            del os.environ["MUJOCO_GL"]
            os.environ.pop("PYOPENGL_PLATFORM", None)
            for name in [m for m in sys.modules if m.split(".")[0] in ("mujoco", "OpenGL")]:
                del sys.modules[name]
            import mujoco
            return mujoco
        if not os.environ.get("MUJOCO_GL") or (isinstance(exc, ModuleNotFoundError) and exc.name == "mujoco"):
            raise
        raise RenderError(f"{no_gl_message(exc)}, or unset MUJOCO_GL for commands that do not render") from None
    return mujoco
