"""pyrender import and release helpers for the render plugins.

Re-exports :func:`recogpose_core._gl.import_pyrender` (sets ``PYOPENGL_PLATFORM=egl`` if
unset and installs the NumPy 2 shim ``np.infty = np.inf`` before importing pyrender 0.1.45,
which still uses the removed alias) and :func:`recogpose_core._gl.release_offscreen_renderer`
(frees an ``OffscreenRenderer`` without ``eglTerminate``-ing the display shared by every
renderer in the process). The implementation is in the core so that core code and plugins
share one copy without the core importing a plugin; see that module for the reasons.
"""

from recogpose_core.body import import_pyrender, release_offscreen_renderer

__all__ = ["import_pyrender", "release_offscreen_renderer"]
