"""The one place that imports pyrender (headless OpenGL through EGL), and a safe release.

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

And every ``pyrender.OffscreenRenderer`` is released with :func:`release_offscreen_renderer`
instead of its ``delete()``: ``delete()`` calls ``eglTerminate`` on the process-wide EGL
display, which destroys the contexts of every *other* live renderer in the process too.

It lives in the core (not in the render plugin) so that core code (``recogpose_core.synth``)
and plugins share it without the core importing a plugin; ``recogpose_plugins.render._gl``
re-exports it.
"""

from __future__ import annotations

import os

import numpy as np

from ._errors import NotBuiltError

__all__ = ["import_pyrender", "release_offscreen_renderer"]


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


def release_offscreen_renderer(renderer) -> None:
    """Free a ``pyrender.OffscreenRenderer`` without terminating the shared EGL display.

    Frees the renderer's GL objects and destroys only its own EGL context (other renderers in
    the process keep working). For non-EGL platforms it falls back to ``delete()``.

    Parameters
    ----------
    renderer : pyrender.OffscreenRenderer
    """
    platform = getattr(renderer, "_platform", None)
    if type(platform).__name__ != "EGLPlatform" or getattr(platform, "_egl_display", None) is None:
        renderer.delete()
        return
    from OpenGL import EGL

    try:
        platform.make_current()
        renderer._renderer.delete()
    finally:
        EGL.eglMakeCurrent(platform._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
        if platform._egl_context is not None:
            EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
        # leave nothing for pyrender's own __del__ methods to terminate
        platform._egl_context = None
        platform._egl_display = None
