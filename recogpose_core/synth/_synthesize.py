"""Render a mocap clip into an evaluation video with exact ground truth (section 3)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from .._errors import InputError
from .._partflow import part_flow
from .._pose import normalize_pose, resample_clip, set_bone_lengths
from .._skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS, HUMANEVA_INDEX, HUMANEVA_JOINTS, joint_index
from .._types import MotionClip
from .._video import VideoWriter
from ._camera import Camera, look_at_camera
from ._gt import pack_masked, write_ground_truth
from ._person import ACTOR_PART_NAMES, PersonModel, Wardrobe, build_person, part_frames
from ._render import ActorRenderer, composite, ground_shadow
from ._scene import bend_path
from ._spec import SynthSpec

__all__ = ["SynthResult", "Scene", "synthesize_clip", "prepare_scene", "prepare_motion", "default_background_path"]

_PELVIS = joint_index("pelvis")
_HEAD = joint_index("head")


@dataclass(frozen=True)
class SynthResult:
    """What :func:`synthesize_clip` wrote.

    Attributes
    ----------
    directory : Path
    video_path : Path
    n_frames : int
    spec : SynthSpec
        The resolved spec (every random choice filled in).
    n_frames_clipped : int
        Frames whose actor mask touches the image border (partly out of view).
    """

    directory: Path
    video_path: Path
    n_frames: int
    spec: SynthSpec
    n_frames_clipped: int


def default_background_path() -> Path:
    """The bundled background plate (per-pixel median of ``vtest.avi``, 656x490)."""
    return Path(str(resources.files("recogpose_core") / "data" / "background" / "vtest_median.png"))


ACTOR_REVISION = 3
"""Revision of the actor renderer recorded in gt.json; clips of an older one are re-rendered
(revision 2: consistent face winding, commit afcbb69; revision 3: the actor's trunk, arm and leg
proportions vary, ``SynthSpec.proportions``)."""


def flicker_gains(spec: SynthSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """Global illumination gain of each of ``n`` frames: two slow sines of random phase.

    Returns
    -------
    ndarray of shape (n,), float64, around 1 with amplitude ``spec.flicker``.
    """
    ph = rng.uniform(0, 2 * np.pi, 2)
    tt = np.arange(n) / spec.fps
    return 1.0 + spec.flicker * (0.6 * np.sin(2 * np.pi * 1.1 * tt + ph[0]) + 0.4 * np.sin(2 * np.pi * 3.7 * tt + ph[1]))


def _load_plate(spec: SynthSpec) -> np.ndarray:
    path = Path(spec.background) if spec.background else default_background_path()
    img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
    if img is None:
        raise InputError(f"background plate {str(path)!r} is missing or not an image; pass an existing "
                         f"image file as SynthSpec.background")
    w, h = spec.image_size
    if img.shape[:2] != (h, w):
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return img.astype(np.float32)


def prepare_motion(clip: MotionClip, spec: SynthSpec) -> np.ndarray:
    """The clip's canonical joints resampled, cropped, scaled and re-placed on the bent path.

    Parameters
    ----------
    clip : MotionClip
    spec : SynthSpec
        Resolved spec.

    Returns
    -------
    ndarray of shape (F, 20, 3), float64
        World cm, y up; the ground is not yet at ``y = 0``.
    """
    clip = resample_clip(clip, spec.fps)
    i0 = int(round(spec.start_s * spec.fps))
    i1 = len(clip) if spec.duration_s is None else min(len(clip), i0 + int(round(spec.duration_s * spec.fps)))
    if i1 - i0 < 2:
        raise InputError(f"clip {clip.name!r} has {len(clip)} frames at {spec.fps:g} Hz: nothing left from "
                         f"start_s={spec.start_s:g}; use a smaller start_s")
    heading = spec.camera_yaw_deg + spec.heading_deg
    radius = None if spec.turn_radius_m is None else spec.turn_radius_m * 100.0
    # a uniformly scaled subject (skeleton and path together, so the feet still plant)
    joints = clip.canonical[i0:i1] * spec.subject_scale
    if spec.proportions is not None:
        joints = scale_proportions(joints, spec.proportions)
    return bend_path(joints, heading_deg=heading, radius_cm=radius, turn=spec.turn)


_GROUPS = {"trunk": ("thorax", "neck", "head"),
           "arm": tuple(f"{s}_{j}" for s in "lr" for j in ("shoulder", "elbow", "wrist", "hand")),
           "leg": tuple(f"{s}_{j}" for s in "lr" for j in ("hip", "knee", "ankle", "toe"))}


def scale_proportions(joints, proportions) -> np.ndarray:
    """Canonical joints with the trunk, arm and leg bones scaled (directions kept).

    Parameters
    ----------
    joints : ndarray of shape (F, 20, 3)
        Canonical joints, any length unit.
    proportions : (float, float, float)
        Scale of the (trunk, arm, leg) bones; the pelvis stays where it is.

    Returns
    -------
    ndarray of shape (F, 20, 3), float64
    """
    j = np.asarray(joints, dtype=np.float64)
    factor = np.ones(len(CANONICAL_JOINTS))
    for k, group in zip(_GROUPS.values(), proportions):
        factor[[CANONICAL_JOINTS.index(n) for n in k]] = float(group)
    par = np.maximum(np.array(CANONICAL_PARENTS), 0)
    lengths = np.linalg.norm(j - j[:, par], axis=-1) * factor
    return set_bone_lengths(j, lengths, CANONICAL_PARENTS)


@dataclass(frozen=True)
class Scene:
    """The placed actor and camera of a clip, before rendering.

    Attributes
    ----------
    joints : ndarray (F, 20, 3) float64
        Canonical joints, world cm, ground plane at y = 0.
    frames_world : ndarray (F, 15, 4, 4) float64
        Actor part-to-world transforms.
    person : PersonModel
    camera : Camera
    """

    joints: np.ndarray
    frames_world: np.ndarray
    person: PersonModel
    camera: Camera


def prepare_scene(clip: MotionClip, spec: SynthSpec) -> Scene:
    """Place the motion, the actor and the camera of a clip (no rendering).

    The ground plane is put at ``y = 0`` under the actor's lowest shoe contacts; the camera
    (:func:`look_at_camera`) aims at the centre of the pelvis path's bounding box at the
    height of the body's middle (half the median head-top height), so the whole body is
    centred vertically.

    Parameters
    ----------
    clip : MotionClip
    spec : SynthSpec
        Resolved spec.

    Returns
    -------
    Scene
    """
    joints = prepare_motion(clip, spec)
    n = joints.shape[0]
    rng_look = np.random.default_rng([spec.seed, 1])
    person = build_person(joints, Wardrobe.random(rng_look), rng=rng_look)
    frames_world = part_frames(joints)
    low = np.full(n, np.inf)
    for v, T in zip(person.vertices, np.moveaxis(frames_world, 1, 0)):
        low = np.minimum(low, np.min(np.einsum("fj,vj->fv", T[:, 1, :3], v) + T[:, 1, 3][:, None], axis=1))
    ground = float(np.percentile(low, 5))
    joints = joints - np.array([0.0, ground, 0.0])
    frames_world = frames_world.copy()
    frames_world[:, :, 1, 3] -= ground
    pelvis = joints[:, _PELVIS]
    lo, hi = pelvis.min(axis=0), pelvis.max(axis=0)
    middle = 0.5 * float(np.median(joints[:, _HEAD, 1])) + 4.0
    target = np.array([(lo[0] + hi[0]) / 2, middle, (lo[2] + hi[2]) / 2])
    camera = look_at_camera(target=target, yaw_deg=spec.camera_yaw_deg, pitch_deg=spec.pitch_deg,
                            distance=spec.distance_m * 100.0, K=spec.intrinsics(), pan_deg=spec.pan_deg)
    return Scene(joints=joints, frames_world=frames_world, person=person, camera=camera)


def synthesize_clip(clip: MotionClip, out_dir, *, spec: SynthSpec | None = None, name: str | None = None,
                    progress: bool = False) -> SynthResult:
    """Render a mocap clip as an evaluation video with exact ground truth.

    The clip is resampled to ``spec.fps``, its straight path bent onto a circle (the
    subject turns relative to the camera), and a clothed actor (not the library body model,
    :mod:`~recogpose_core.synth._person`) is rendered with pyrender (EGL) under directional
    lights, over a real background plate with a soft ground shadow, lens blur, illumination
    flicker and Gaussian sensor noise, then compressed lossily (``spec.codec``).

    Ground truth (docs/formats.md): 15 HumanEva joints in world cm and their 2D projections,
    the camera ``(K, R, t)``, the exact foreground mask of the render, and the exact optical
    flow of the actor (each pixel unprojected with its depth, moved by its part's rigid motion
    from frame t-1 to t and reprojected: :func:`~recogpose_core._partflow.part_flow`).

    Parameters
    ----------
    clip : MotionClip
        Real mocap (any frame rate; canonical joints in world cm, y up).
    out_dir : str or os.PathLike
        Created if needed; receives ``video.mp4`` (or ``video.avi``), ``gt.npz``, ``gt.json``.
    spec : SynthSpec, optional
        Defaults to ``SynthSpec()``; ``None`` fields are drawn from ``spec.seed``.
    name : str, optional
        Clip name stored in the ground truth (default: the motion clip's name).
    progress : bool
        Show a tqdm bar over frames.

    Returns
    -------
    SynthResult

    Raises
    ------
    InputError
        Clip too short, missing background plate, or an unwritable output folder.
    """
    if not isinstance(clip, MotionClip):
        raise TypeError(f"synthesize_clip needs a MotionClip, got {type(clip).__name__}")
    spec = (spec or SynthSpec()).resolved()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output folder {str(out)!r} ({exc.strerror})") from None
    # gt.json marks a complete clip: drop a previous one before anything is replaced
    (out / "gt.json").unlink(missing_ok=True)
    w, h = spec.image_size
    scene = prepare_scene(clip, spec)
    joints, frames_world, person, camera = scene.joints, scene.frames_world, scene.person, scene.camera
    n = joints.shape[0]
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = camera.R, camera.t
    frames_cam = E @ frames_world

    plate = _load_plate(spec)
    rng_noise = np.random.default_rng([spec.seed, 2])
    gains = flicker_gains(spec, n, rng_noise)
    video_name = "video.mp4" if spec.codec == "mp4v" else "video.avi"

    masks, flows, parts = [], [], []
    renderer = ActorRenderer(person, camera, image_size=(w, h))
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=name or clip.name, unit="frame", leave=False)
    try:
        with VideoWriter(out / video_name, fps=spec.fps, fourcc=spec.codec) as vw:
            for i in it:
                color, depth, pid = renderer.render(frames_world[i])
                mask = pid >= 0
                shadow = ground_shadow(person, frames_world[i], camera, ground_y=0.0, image_size=(w, h),
                                       blur_px=spec.shadow_blur_px * w / 656.0)
                vw.write(composite(plate, color, mask, shadow, shadow_strength=spec.shadow_strength, gain=gains[i],
                                   optics_blur_px=spec.optics_blur_px, noise_sigma=spec.noise_sigma, rng=rng_noise))
                if i == 0:
                    flow = np.zeros((h, w, 2), np.float32)
                else:
                    flow = part_flow(pid, camera.unproject_depth(depth), frames_cam[i], frames_cam[i - 1],
                                     project=camera.project_camera)
                masks.append(mask)
                flows.append(flow)
                parts.append(pid.astype(np.int8))
    finally:
        renderer.close()

    packed, offsets, flow_values = pack_masked(masks, flows)
    part_values = np.concatenate([p[m] for m, p in zip(masks, parts)])
    _, facing = normalize_pose(joints)
    j3 = joints[:, list(HUMANEVA_INDEX)]
    clipped = int(sum(bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()) for m in masks))
    arrays = {
        "joints_3d": j3,
        "joints_2d": camera.project(j3),
        "canonical_3d": joints,
        "facing_deg": np.asarray(facing, dtype=np.float64),
        "masks_packed": packed,
        "fg_offsets": offsets,
        "flow_values": flow_values.astype(np.float32),
        "part_values": part_values,
        "flow_valid": np.arange(n) > 0,
    }
    meta = {
        "name": name or clip.name,
        "clip": {"name": clip.name, "source": clip.source, "fps": clip.fps},
        "fps": spec.fps,
        "n_frames": n,
        "image_size": [w, h],
        "video": video_name,
        "units": "cm",
        "joint_names": list(HUMANEVA_JOINTS),
        "part_names": list(ACTOR_PART_NAMES),
        "camera": {"K": camera.K.tolist(), "R": camera.R.tolist(), "t": camera.t.tolist(),
                   "yaw_deg": spec.camera_yaw_deg + spec.pan_deg, "pitch_deg": spec.pitch_deg,
                   "convention": "OpenCV: x_cam = R @ X_world + t; x right, y down, z forward; "
                                 "u = K[0,0] x/z + K[0,2], v = K[1,1] y/z + K[1,2]; integer pixel = centre"},
        "world": "y up, ground plane y = 0, centimetres",
        "n_frames_clipped": clipped,
        "spec": spec.model_dump(mode="json"),
        "actor_revision": ACTOR_REVISION,
    }
    write_ground_truth(out, arrays=arrays, meta=meta)
    return SynthResult(directory=out, video_path=out / video_name, n_frames=n, spec=spec, n_frames_clipped=clipped)


def synthesize_background(out_dir, *, spec: SynthSpec | None = None, seconds: float = 2.0) -> Path:
    """Write ``background.mp4``: the empty scene as the clip's camera records it.

    The same plate, lens blur, illumination flicker, sensor noise and codec as
    :func:`synthesize_clip` with the same ``spec``, without the actor or its shadow - like a
    recording made before the person walks in. ``recogpose track --background`` fits the
    segmenter's background model on it when the person never leaves part of the view (the
    paper's own-frames model assumes no pixel is covered in more than 40 % of the frames).

    Returns
    -------
    Path of the video written (atomically).
    """
    if seconds <= 0:
        raise InputError(f"background video length must be positive, got {seconds} s")
    spec = (spec or SynthSpec()).resolved()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plate = _load_plate(spec)
    w, h = spec.image_size
    n = max(1, int(round(seconds * spec.fps)))
    rng = np.random.default_rng([spec.seed, 3])
    gains = flicker_gains(spec, n, rng)
    empty = np.zeros((h, w), bool)
    blank = np.zeros((h, w, 3), np.uint8)
    shadow = np.zeros((h, w), np.float32)
    path = out / ("background.mp4" if spec.codec == "mp4v" else "background.avi")
    with VideoWriter(path, fps=spec.fps, fourcc=spec.codec) as vw:
        for i in range(n):
            vw.write(composite(plate, blank, empty, shadow, shadow_strength=0.0, gain=gains[i],
                               optics_blur_px=spec.optics_blur_px, noise_sigma=spec.noise_sigma, rng=rng))
    return path


def view_margins(scene: Scene, image_size: tuple[int, int]) -> np.ndarray:
    """How far inside the image the actor stays, per frame (no rendering).

    Parameters
    ----------
    scene : Scene
    image_size : (int, int)
        ``(width, height)``.

    Returns
    -------
    ndarray of shape (F, 4), float64
        Pixels between the projected actor vertices' bounding box and the left, top, right
        and bottom image borders; negative where the actor leaves the image.
    """
    w, h = image_size
    pts = np.concatenate([np.einsum("fij,vj->fvi", T[:, :3, :3], v) + T[:, None, :3, 3]
                          for v, T in zip(scene.person.vertices, np.moveaxis(scene.frames_world, 1, 0))], axis=1)
    uv = scene.camera.project(pts)
    return np.stack([uv[..., 0].min(1), uv[..., 1].min(1), (w - 1) - uv[..., 0].max(1), (h - 1) - uv[..., 1].max(1)], 1)
