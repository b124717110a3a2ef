"""Offscreen pyrender (EGL) rendering of the actor, and compositing into a video frame."""

from __future__ import annotations

import cv2
import numpy as np

from .._gl import import_pyrender, release_offscreen_renderer
from ._camera import Camera
from ._person import ACTOR_PART_NAMES, PersonModel

__all__ = ["ActorRenderer", "ground_shadow", "composite"]

# light that casts the ground shadow: a high sun from one side (world direction of travel, unit)
SHADOW_LIGHT = np.array([0.55, -1.0, 0.35]) / np.linalg.norm([0.55, -1.0, 0.35])


class ActorRenderer:
    """Renders the actor's parts at given part-to-world transforms from a fixed camera.

    Parameters
    ----------
    person : PersonModel
    camera : Camera
    image_size : (int, int)
        ``(width, height)``.

    Notes
    -----
    pyrender's window coordinates put pixel centres at half-integers; the OpenCV-convention
    principal point (integer centres) is therefore passed as ``cx + 0.5``, ``cy + 0.5``.
    The colour image is shaded by a key and a fill directional light plus ambient light.
    """

    def __init__(self, person: PersonModel, camera: Camera, *, image_size: tuple[int, int]):
        pyrender = import_pyrender()
        import trimesh

        self._pr = pyrender
        w, h = image_size
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.32, 0.32, 0.32])
        self.nodes = []
        for v, f, c in zip(person.vertices, person.faces, person.colors):
            tm = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=c, process=False)
            mesh = pyrender.Mesh.from_trimesh(tm, smooth=True)
            self.nodes.append(self.scene.add(mesh, pose=np.eye(4)))
        K = camera.K
        cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=10.0, zfar=1e5)
        self.scene.add(cam, pose=camera.gl_pose())
        # key light from above and behind the camera's right shoulder, weaker fill from the
        # left: directions of travel given in OpenCV camera axes (x right, z forward)
        for cam_dir, down, intensity in (((-0.4, 0.0, 1.0), 0.9, 3.2), ((0.8, 0.0, 0.3), 0.4, 1.1)):
            d = camera.R.T @ np.asarray(cam_dir, float)
            d = d * np.array([1.0, 0.0, 1.0])
            d = d / np.linalg.norm(d) + np.array([0.0, -down, 0.0])
            d /= np.linalg.norm(d)
            z = -d  # pyrender lights shine along their node's -z
            x = np.cross([0.0, 1.0, 0.0], z)
            x /= np.linalg.norm(x)
            pose = np.eye(4)
            pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
            self.scene.add(pyrender.DirectionalLight(color=[1.0, 0.97, 0.92], intensity=intensity), pose=pose)
        self.seg_map = {n: (k + 1, 0, 0) for k, n in enumerate(self.nodes)}
        self.renderer = pyrender.OffscreenRenderer(w, h)

    def render(self, frames_world: np.ndarray):
        """Render one frame.

        Parameters
        ----------
        frames_world : ndarray of shape (15, 4, 4)
            Part-to-world transforms (:func:`~recogpose_core.synth._person.part_frames`).

        Returns
        -------
        color : ndarray (H, W, 3) uint8, RGB, black on background
        depth : ndarray (H, W) float32, camera z in cm, 0 on background
        part_id : ndarray (H, W) int16, index into :data:`ACTOR_PART_NAMES`, -1 on background
        """
        if frames_world.shape != (len(ACTOR_PART_NAMES), 4, 4):
            raise ValueError(f"frames_world must have shape ({len(ACTOR_PART_NAMES)}, 4, 4), got {frames_world.shape}")
        for node, T in zip(self.nodes, frames_world):
            self.scene.set_pose(node, T)
        color, depth = self.renderer.render(self.scene)
        seg, _ = self.renderer.render(self.scene, flags=self._pr.RenderFlags.SEG, seg_node_map=self.seg_map)
        part_id = seg[..., 0].astype(np.int16) - 1
        part_id[depth <= 0] = -1
        return np.ascontiguousarray(color[..., :3]), depth.astype(np.float32), part_id

    def close(self):
        """Free the offscreen renderer (without terminating the process-wide EGL display)."""
        release_offscreen_renderer(self.renderer)


def ground_shadow(person: PersonModel, frames_world: np.ndarray, camera: Camera, *,
                  ground_y: float, image_size: tuple[int, int], blur_px: float) -> np.ndarray:
    """Soft shadow of the actor on the ground plane, as a darkening weight image.

    Every part is flattened onto the plane ``y = ground_y`` along :data:`SHADOW_LIGHT`; the
    shadow of a convex part is the convex hull of its flattened, projected vertices. The
    union is blurred with a Gaussian of ``blur_px``.

    Returns
    -------
    ndarray of shape (H, W), float32 in [0, 1]
    """
    w, h = image_size
    acc = np.zeros((h, w), np.uint8)
    L = SHADOW_LIGHT
    for v, T in zip(person.vertices, frames_world):
        X = v @ T[:3, :3].T + T[:3, 3]
        X = X - ((X[:, 1] - ground_y) / L[1])[:, None] * L
        cam = camera.to_camera(X)
        if np.any(cam[:, 2] <= 1.0):
            continue
        uv = camera.project_camera(cam)
        hull = cv2.convexHull(np.round(uv * 4).astype(np.int32))
        cv2.fillConvexPoly(acc, hull, 255, lineType=cv2.LINE_AA, shift=2)
    out = acc.astype(np.float32) / 255.0
    if blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_px)
    return out


def composite(plate: np.ndarray, color_rgb: np.ndarray, mask: np.ndarray, shadow: np.ndarray, *,
              shadow_strength: float, gain: float, optics_blur_px: float, noise_sigma: float,
              rng: np.random.Generator) -> np.ndarray:
    """One video frame: shadowed plate, the actor over it, lens blur, gain, sensor noise.

    Parameters
    ----------
    plate : ndarray (H, W, 3) float32, BGR in [0, 255]
    color_rgb : ndarray (H, W, 3) uint8
    mask : ndarray (H, W) bool
    shadow : ndarray (H, W) float32 in [0, 1]
    gain : float
        Global illumination gain of this frame (flicker).

    Returns
    -------
    ndarray (H, W, 3) uint8, BGR
    """
    img = plate * (1.0 - shadow_strength * shadow)[..., None]
    img = np.where(mask[..., None], color_rgb[..., ::-1].astype(np.float32), img)
    if optics_blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), optics_blur_px)
    img *= np.float32(gain)
    if noise_sigma > 0:
        img += np.float32(noise_sigma) * rng.standard_normal(size=img.shape, dtype=np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)
