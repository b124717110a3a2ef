"""LibraryRenderer ``pyrender``: the body model's meshes rendered with OpenGL (EGL, headless).

One orthographic, zero-pitch view per call (section 2.2). The part-id map comes from
pyrender's segmentation pass (``RenderFlags.SEG``: flat colours, no multisampling, so every
pixel carries exactly one part's code), the depth from the same pass's depth buffer.
"""

from __future__ import annotations

import numpy as np

from recogpose_core import LibraryRenderer, NotBuiltError, RenderedView

from ._gl import import_pyrender, release_offscreen_renderer
from ._view import RenderParams, ViewSetup

__all__ = ["PyrenderRenderer"]

# The camera sits on the view's +z axis; the clipping planes keep camera z in [-300, 300]
# units (a standing body is ~250 units tall, a running stride reaches ~120 units from the
# pelvis), and the 24-bit depth buffer still resolves ~4e-5 units.
_CAM_Z = 400.0
_ZNEAR = 100.0
_ZFAR = 700.0


class PyrenderRenderer(LibraryRenderer):
    """Mesh renderer of the body model through pyrender/EGL (reference renderer)."""

    name = "pyrender"

    class Params(RenderParams):
        """Params of the ``pyrender`` library renderer (see :class:`RenderParams`)."""

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._view = ViewSetup(self.params)
        self._gl = None

    @property
    def body_model(self):
        """The :class:`recogpose_core.BodyModel` drawn."""
        return self._view.model

    # An OffscreenRenderer (an OpenGL context) is neither picklable nor shareable across
    # processes: drop it when pickled, recreate lazily on first render.
    def __getstate__(self):
        state = dict(self.__dict__)
        state["_gl"] = None
        return state

    def _context(self):
        if self._gl is None:
            pyrender = import_pyrender()
            s = self._view.size
            try:
                renderer = pyrender.OffscreenRenderer(s, s)
            except Exception as exc:
                raise NotBuiltError(
                    f"pyrender could not create an offscreen EGL context ({type(exc).__name__}: {exc}); "
                    "install an EGL driver (Debian: libegl1 libgl1-mesa-dri) or use the 'raster' renderer"
                ) from None
            scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[1.0, 1.0, 1.0])
            half = s / (2.0 * self._view.scale)
            cam = pyrender.OrthographicCamera(xmag=half, ymag=half, znear=_ZNEAR, zfar=_ZFAR)
            # pixel centre i sits at u = i (see _view): shift the symmetric camera accordingly
            c = self._view.center
            cam_pose = np.eye(4)
            cam_pose[0, 3] = ((s - 1) / 2.0 - c[0]) / self._view.scale
            cam_pose[1, 3] = (c[1] - (s - 1) / 2.0) / self._view.scale
            cam_pose[2, 3] = _CAM_Z
            scene.add(cam, pose=cam_pose)
            self._gl = {"pyrender": pyrender, "renderer": renderer, "scene": scene, "nodes": {}}
        return self._gl

    def close(self) -> None:
        """Release the OpenGL context (it is recreated if the renderer is used again).

        Only this renderer's EGL context is destroyed (``release_offscreen_renderer``), not
        the display other renderers in the process share.
        """
        gl, self._gl = self._gl, None
        if gl is not None:
            release_offscreen_renderer(gl["renderer"])

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def _place_parts(self, frames_cam, lengths):
        gl = self._context()
        pyrender, scene, nodes = gl["pyrender"], gl["scene"], gl["nodes"]
        model = self._view.model
        for k in range(model.n_parts):
            key = round(float(lengths[k]), 6)
            node_key = nodes.get(k)
            if node_key is None or node_key[1] != key:
                if node_key is not None:
                    scene.remove_node(node_key[0])
                verts, faces = model.local_mesh(k, key)
                mesh = pyrender.Mesh([pyrender.Primitive(positions=verts, indices=faces, mode=4)])
                node = scene.add(mesh, pose=frames_cam[k])
                nodes[k] = (node, key)
            else:
                scene.set_pose(node_key[0], pose=frames_cam[k])
        return {nodes[k][0]: k + 1 for k in range(model.n_parts)}

    def _draw(self, frames_cam, lengths):
        """Segmentation pass: colour (part id + 1 in red) and pyrender's depth buffer.

        If another piece of code in the process terminated the shared EGL display (pyrender's
        own ``OffscreenRenderer.delete()`` does), this renderer's context is gone: it is
        dropped and recreated once.
        """
        for attempt in (0, 1):
            seg_map = self._place_parts(frames_cam, lengths)
            gl = self._gl
            try:
                return gl["renderer"].render(gl["scene"], flags=gl["pyrender"].RenderFlags.SEG, seg_node_map=seg_map)
            except Exception as exc:
                if attempt or type(exc).__name__ != "GLError":
                    raise
                lost = getattr(gl["renderer"], "_platform", None)
                if not hasattr(lost, "_egl_display"):
                    raise
                lost._egl_context = None  # its display is already gone: nothing to free
                lost._egl_display = None
                self._gl = None

    def render(self, pose, *, azimuth_deg, previous=None) -> RenderedView:
        """Render one view: silhouette, part ids, depth and (with ``previous``) flow.

        Parameters
        ----------
        pose : ndarray of shape (20, 3)
            Canonical joints, body frame, units.
        azimuth_deg : float
        previous : ndarray of shape (20, 3), optional
            Predecessor pose in the same body frame.

        Returns
        -------
        RenderedView
            (S, S) maps, ``S = size``; depth is camera-frame z in units (NaN on background).
        """
        frames_cam, lengths = self._view.camera_frames(pose, azimuth_deg)
        color, zbuf = self._draw(frames_cam, lengths)
        part_id = color[..., 0].astype(np.int16) - 1
        fg = zbuf > 0
        # pyrender linearizes the depth buffer with the *perspective* formula even for an
        # orthographic camera: undo it (d = 2nf / (f + n - z_ndc (f - n))) and apply the
        # orthographic one (distance = n + (z_ndc + 1) (f - n) / 2  =  f + n - n f / d).
        dist = _ZFAR + _ZNEAR - _ZNEAR * _ZFAR / np.where(fg, zbuf, 1.0)
        depth = np.where(fg, _CAM_Z - dist, np.nan).astype(np.float32)
        part_id[~fg] = -1
        flow = None
        if previous is not None:
            flow = self._view.flow(part_id, depth, frames_cam, previous, azimuth_deg)
        return RenderedView(
            silhouette=fg, part_id=part_id, depth=depth, scale=self._view.scale,
            center=self._view.center.copy(), flow=flow,
        )
