"""Headless OpenGL for MuJoCo, chosen before anything imports mujoco."""

from __future__ import annotations

import ctypes
import os
import sys


def choose_gl_backend() -> None:
    """Headless OpenGL for MuJoCo when the user chose none: EGL, else OSMesa."""
    if "MUJOCO_GL" in os.environ or not sys.platform.startswith("linux"):
        return
    for backend, libraries in (
        ("egl", ("libEGL.so.1", "libEGL.so")),
        ("osmesa", ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")),
    ):
        for library in libraries:
            try:
                ctypes.CDLL(library)
            except OSError:
                continue
            os.environ["MUJOCO_GL"] = backend
            return
    os.environ["MUJOCO_GL"] = "egl"  # neither found: let MuJoCo report the missing library
