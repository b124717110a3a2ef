"""The one place that imports pyrender (headless OpenGL through EGL).

Every module of the project that needs pyrender calls :func:`import_pyrender` instead of
``import pyrender``, because two things must happen *before* pyrender (and PyOpenGL) is
first imported:

* ``PYOPENGL_PLATFORM=egl``: PyOpenGL picks its platform once, at import time. Without it,
  pyrender's ``OffscreenRenderer`` falls back to pyglet, which needs an X display; EGL
  renders headless (on a GPU, or on Mesa's software rasterizer on a CPU-only machine). A
  value the user already set (e.g. ``osmesa``) is kept.
* the NumPy 2 shim ``np.infty = np.inf``: pyrender 0.1.45, the last release, still refers to
  ``np.infty``, an alias NumPy 2 removed, so importing it on NumPy 2 fails with an
  AttributeError. Restoring the alias is the smallest fix and avoids pinning NumPy below 2.
"""

from __future__ import annotations

import os

import numpy as np

from recogpose_core import NotBuiltError

__all__ = ["import_pyrender"]


def import_pyrender():
    """Import and return the ``pyrender`` module, set up for headless EGL rendering.

    Returns
    -------
    module
        ``pyrender``.

    Raises
    ------
    NotBuiltError
        pyrender or its OpenGL stack cannot be imported.
    """
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # numpy-2 shim for pyrender 0.1.45 (see module docstring)
    try:
        import pyrender
    except Exception as exc:  # ImportError, or OpenGL platform errors raised at import
        raise NotBuiltError(
            f"pyrender cannot be imported ({type(exc).__name__}: {exc}); install pyrender and an "
            "EGL driver (Debian: libegl1 libgl1-mesa-dri), or use the 'raster' library renderer"
        ) from None
    return pyrender
