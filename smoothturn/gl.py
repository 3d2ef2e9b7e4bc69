"""MuJoCo's OpenGL backend (``MUJOCO_GL``) and the one message for when there is none.

Offscreen rendering needs a backend chosen *before* MuJoCo is imported: ``MUJOCO_GL=egl`` (GPU,
or Mesa's EGL) or ``MUJOCO_GL=osmesa`` (pure CPU; Debian's ``libosmesa6``). When ``MUJOCO_GL``
names a backend whose library is missing, ``import mujoco`` itself fails inside PyOpenGL
(``'NoneType' object has no attribute 'glGetError'``); :func:`import_mujoco` turns that into a
:class:`RenderError` with the fix, the same message as when no backend is set. This module
imports nothing heavy, so the CLI can call it before anything imports MuJoCo.
"""
from __future__ import annotations

import os

GL_HINT = ("set MUJOCO_GL=egl (GPU or Mesa EGL) or MUJOCO_GL=osmesa (CPU; Debian: apt-get install libosmesa6) "
           "before running")


class RenderError(RuntimeError):
    """Rendering is not possible here (no display, no GL backend); the message says what to do."""


def no_gl_message(exc: BaseException) -> str:
    """One line: no OpenGL backend, which ``MUJOCO_GL`` was tried and why it failed, and the fix."""
    gl = os.environ.get("MUJOCO_GL", "") or "unset"
    return f"no OpenGL backend for offscreen rendering (MUJOCO_GL={gl}: {type(exc).__name__}: {exc}); {GL_HINT}"


def import_mujoco():
    """``import mujoco``; RenderError (:func:`no_gl_message`) when ``MUJOCO_GL``'s library is missing."""
    try:
        import mujoco
    except Exception as exc:  # noqa: BLE001 — PyOpenGL fails with AttributeError, ImportError, OSError
        if not os.environ.get("MUJOCO_GL") or (isinstance(exc, ModuleNotFoundError) and exc.name == "mujoco"):
            raise
        raise RenderError(f"{no_gl_message(exc)}, or unset MUJOCO_GL for commands that do not render") from None
    return mujoco
