"""Built-in library renderers: ``pyrender`` (OpenGL/EGL meshes) and ``raster`` (numpy/OpenCV).

Both draw the same :class:`recogpose_core.BodyModel` under the library's orthographic view.
"""

from recogpose_core.hookspecs import hookimpl

from ._pyrender import PyrenderRenderer
from ._raster import RasterRenderer

__all__ = ["PyrenderRenderer", "RasterRenderer", "register_stage_classes"]


@hookimpl
def register_stage_classes():
    return [PyrenderRenderer, RasterRenderer]
