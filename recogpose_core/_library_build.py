"""Building a pose library from motion capture (section 2.2).

Steps (:func:`build_library`):

1. every clip is resampled to the library rate ``fps`` (:func:`resample_clip`) and
   normalized (:func:`normalize_pose`: standard bone lengths, pelvis at the origin, yaw
   removed);
2. poses are selected per clip by the greedy rule of section 2.2 (a frame is kept when its
   D_psi, eq 7, to every pose kept so far from that clip exceeds ``d_l``;
   :func:`select_library_poses`). Frame 0 of a clip has no predecessor and is not a
   candidate, so every library pose has a real predecessor at ``fps`` for its rendered flow;
3. the predecessor (the previous frame at ``fps``) of each selected pose is expressed in the
   selected pose's body frame, including the pelvis translation and the change of yaw, so the
   renderer can render the flow from it to the pose;
4. every pose is rendered at ``n_views`` azimuths ``360 * v / n_views``; of each view the
   boundary is extracted (:func:`extract_boundary`: chain code and ``n_points`` evenly spaced
   points), an :class:`Observation` (silhouette, boundary, rendered :class:`Flow`) is made and
   every feature's ``describe`` is called on it; part ids and depth are sampled onto a fixed
   low-resolution grid (the flow term of eq 15);
5. neighbour lists of all poses (D_psi < ``d_n``, :func:`neighbour_lists`).

Work is cut into chunks (a range of poses, all their views) written atomically to
``<out>.partial/chunks/``; an interrupted build rerun with the same inputs resumes from the
chunks it finds (none is recomputed or duplicated). The finished library is assembled in the
partial directory and renamed to ``out`` only when complete.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import json
import os
import re
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ._boundary import extract_boundary
from ._errors import ConfigError, LibraryError, RecogposeError
from ._skeleton import CANONICAL_JOINTS
from ._executor import Executor, LocalExecutor
from ._library import (
    LIBRARY_FORMAT_VERSION,
    PoseLibrary,
    finalize_library,
    is_library_dir,
    library_array_specs,
    sha256_file,
)
from ._outdir import package_version
from ._pose import DEFAULT_SKELETON, STANDARD_SKELETONS
from ._stages import Feature, LibraryRenderer
from ._types import Flow, Mask, MotionClip, Observation

__all__ = ["build_library", "ClipSelection", "select_clip_poses", "predecessor_in_body_frame"]

MAX_CLIP_FRAMES = 1_000_000
"""Most frames of one clip after resampling to the library fps (a 70-minute clip at 240 fps);
more would exhaust memory before the pose selection starts."""

MAX_LIBRARY_ENTRIES = 50_000_000
"""Most entries (poses x views) of a library (about 150 GB of arrays)."""

_CHUNK_RE_FMT = "chunk_{:06d}.npz"
_NJ = len(CANONICAL_JOINTS)
_PLAN = "plan.json"


# --------------------------------------------------------------------------------------
# pose selection and predecessors
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClipSelection:
    """Poses selected from one clip (section 2.2).

    Attributes
    ----------
    name : str
    n_frames : int
        Frames of the clip at the library fps.
    frames : ndarray of shape (K,), int64
        Selected frame indices (at the library fps), increasing, all >= 1.
    poses : ndarray of shape (K, 20, 3), float64
        Body-frame poses (units).
    prev_poses : ndarray of shape (K, 20, 3), float64
        Predecessor (frame - 1) of each, in the selected pose's body frame.
    facing_deg : ndarray of shape (K,), float64
        World pelvis facing of the selected frames.
    """

    name: str
    n_frames: int
    frames: np.ndarray
    poses: np.ndarray
    prev_poses: np.ndarray
    facing_deg: np.ndarray


def predecessor_in_body_frame(prev_body, prev_facing, prev_pelvis, facing, pelvis, *, cm_per_unit: float):
    """Express predecessor poses in the body frame of the poses that follow them.

    With ``world = rotation_y(facing) @ body * cm_per_unit + pelvis`` (the inverse of
    :func:`normalize_pose`), the predecessor in the later pose's body frame is
    ``rotation_y(prev_facing - facing) @ prev_body
    + rotation_y(-facing) @ (prev_pelvis - pelvis) / cm_per_unit``.

    Parameters
    ----------
    prev_body : ndarray of shape (K, 20, 3)
        Normalized predecessor poses (units).
    prev_facing, facing : ndarray of shape (K,)
        World facing (degrees) of the predecessors and of the poses.
    prev_pelvis, pelvis : ndarray of shape (K, 3)
        World pelvis positions (cm).
    cm_per_unit : float
        Scale of this clip's skeleton (cm per unit).

    Returns
    -------
    ndarray of shape (K, 20, 3), float64
    """
    from ._geometry import rotation_y
    from ._pose import denormalize_pose

    facing = np.asarray(facing, dtype=np.float64)
    delta = (np.asarray(prev_pelvis, np.float64) - np.asarray(pelvis, np.float64)) / float(cm_per_unit)
    shift = np.einsum("kab,kb->ka", rotation_y(-facing).reshape(-1, 3, 3), delta.reshape(-1, 3))
    return denormalize_pose(prev_body, np.asarray(prev_facing, np.float64) - facing, pelvis=shift.reshape(delta.shape))


def select_clip_poses(clip: MotionClip, *, d_l: float, fps: float, skeleton: str | None = None) -> ClipSelection:
    """Resample, normalize and select the library poses of one clip (section 2.2).

    Parameters
    ----------
    clip : MotionClip
    d_l : float, keyword-only
        Selection threshold (units, eq 7).
    fps : float, keyword-only
        Library frame rate; the predecessor of a pose is the previous frame at this rate.
    skeleton : str, keyword-only, optional
        Standard skeleton the poses are normalized to (``recogpose_core.STANDARD_SKELETONS``).

    Returns
    -------
    ClipSelection
    """
    from ._pose import cm_per_unit, normalize_pose, resample_clip, resampled_length, select_library_poses

    n_frames = resampled_length(len(clip), clip.fps, fps)
    if n_frames > MAX_CLIP_FRAMES:
        raise ConfigError(
            f"clip {clip.name!r} ({len(clip)} frames at {clip.fps:g} fps) would have {n_frames:,} frames at "
            f"[library] fps = {fps:g}, more than {MAX_CLIP_FRAMES:,}; lower [library] fps or split the clip"
        )
    res = resample_clip(clip, fps)
    world = res.canonical
    if world.shape[0] < 2:
        raise LibraryError(
            f"clip {clip.name!r} has {world.shape[0]} frame(s) at {fps:g} fps; a library pose needs a "
            f"predecessor frame, so a clip needs at least 2 frames"
        )
    body, facing = normalize_pose(world, skeleton=skeleton)
    frames = select_library_poses(body[1:], d_l=d_l) + 1
    cpu = cm_per_unit([world], skeleton=skeleton)
    prev = predecessor_in_body_frame(
        body[frames - 1], facing[frames - 1], world[frames - 1, 0], facing[frames], world[frames, 0],
        cm_per_unit=cpu,
    )
    return ClipSelection(clip.name, int(world.shape[0]), frames, body[frames], prev, facing[frames])


# --------------------------------------------------------------------------------------
# per-view work (runs in the worker processes)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _LowresGrid:
    size: int
    scale: float  # low-res pixels per unit
    center: float  # pixel coordinate of the pelvis (both axes)

    @property
    def units(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame (X, Y) of every low-res pixel centre, (s, s) each."""
        j = np.arange(self.size, dtype=np.float64)
        x = (j - self.center) / self.scale
        y = (self.center - j) / self.scale
        return np.broadcast_to(x[None, :], (self.size,) * 2), np.broadcast_to(y[:, None], (self.size,) * 2)


class _Sampler:
    """Nearest-pixel sampling of a rendered view onto the low-resolution grid (cached)."""

    def __init__(self, grid: _LowresGrid):
        self.grid = grid
        self.X, self.Y = grid.units
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def index(self, shape, scale, center) -> tuple[np.ndarray, np.ndarray]:
        """``(flat, outside)``: (s*s,) flat pixel index of each grid cell in a view of ``shape``
        with ``scale``/``center``, and (s*s,) bool, True where the cell falls outside the view."""
        key = (shape, float(scale), float(center[0]), float(center[1]))
        hit = self._cache.get(key)
        if hit is None:
            u = np.rint(center[0] + scale * self.X).astype(np.int64)
            v = np.rint(center[1] - scale * self.Y).astype(np.int64)
            inside = (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
            flat = np.where(inside, np.clip(v, 0, shape[0] - 1) * shape[1] + np.clip(u, 0, shape[1] - 1), 0)
            hit = (flat.ravel(), ~inside.ravel())
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = hit
        return hit


_WORKER: dict[str, Any] = {}  # stage key -> (renderer, features), built once per process


def _make_stages(renderer_spec, feature_specs):
    rcls, rparams = renderer_spec
    renderer = rcls(rparams)
    features = {name: fcls(fparams) for name, (fcls, fparams) in feature_specs.items()}
    return renderer, features


def _stages_key(renderer_spec, feature_specs) -> str:
    def one(spec):
        return [f"{spec[0].__module__}.{spec[0].__qualname__}", spec[1]]

    return _fingerprint([one(renderer_spec), {k: one(v) for k, v in feature_specs.items()}])


def _render_chunk_job(task: dict, *, renderer_spec, feature_specs) -> dict:
    """Executor job: :func:`_render_chunk` with stages built once per worker process from their specs
    (``(class, params)``); the building process pre-seeds its own stages (serial runs use them)."""
    chunk_dir = Path(task["path"]).parent
    if not chunk_dir.is_dir():
        raise LibraryError(
            f"worker on host {socket.gethostname()!r} cannot see the build's chunk directory {chunk_dir}; "
            "every worker must see the library output at the same path (a shared file system, see "
            "docs/scale-out.md), or build with --executor local"
        )
    key = _stages_key(renderer_spec, feature_specs)
    stages = _WORKER.get(key)
    if stages is None:
        stages = _WORKER[key] = _make_stages(renderer_spec, feature_specs)
    return _render_chunk(task, *stages)


def _render_chunk(task: dict, renderer: LibraryRenderer, features: Mapping[str, Feature]) -> dict:
    """Render, describe and pack one chunk (poses ``task["p0"]:task["p1"]``, all views).

    Returns ``{"index", "entries", "seconds": {stage: CPU seconds}}``; the arrays go to
    ``task["path"]`` (written atomically).
    """
    poses, prevs, az = task["poses"], task["prev_poses"], task["azimuths"]
    n_points, grid = task["n_points"], task["grid"]
    sampler = _Sampler(grid)
    k, a = poses.shape[0], az.shape[0]
    m = k * a
    s = grid.size
    points = np.empty((m, n_points, 2), np.float32)
    chain_len = np.empty(m, np.int64)
    chains = []
    start = np.empty((m, 2), np.int32)
    vscale = np.empty(m, np.float32)
    vcenter = np.empty((m, 2), np.float32)
    part = np.empty((m, s, s), np.int8)
    depth = np.empty((m, s, s), np.float16)
    extent = np.empty(m, np.float32)
    desc: dict[str, np.ndarray] = {}
    shapes = task["feature_shapes"]
    for name, shape in shapes.items():
        desc[name] = np.empty((m,) + tuple(shape), np.float32)
    clock = time.process_time  # CPU time of this process: stage costs stay meaningful on a busy machine
    spent = dict.fromkeys(["render", "boundary", "pack"] + [f"feature:{n}" for n in shapes], 0.0)
    for i in range(k):
        t0 = clock()
        views = renderer.render_views(poses[i], az, previous=prevs[i])
        spent["render"] += clock() - t0
        for v, view in enumerate(views):
            e = i * a + v
            gid = (task["p0"] + i) * a + v
            t1 = clock()
            b = extract_boundary(view.silhouette, n_points=n_points)
            t2 = clock()
            spent["boundary"] += t2 - t1
            if b is None:
                raise LibraryError(
                    f"pose {task['p0'] + i} at azimuth {az[v]:g} renders an empty silhouette with "
                    f"{renderer.name!r}; check the renderer's image size/scale"
                )
            sc = float(view.scale)
            cx, cy = float(view.center[0]), float(view.center[1])
            lo, hi = b.contour.min(axis=0), b.contour.max(axis=0)
            _check_inside(lo, hi, view.silhouette.shape, renderer, task["p0"] + i, float(az[v]), sc, (cx, cy))
            points[e] = b.points  # pixels here, units after the loop
            chains.append(b.chain)
            chain_len[e] = b.chain.shape[0]
            start[e] = b.contour[0]
            vscale[e] = sc
            vcenter[e] = (cx, cy)
            extent[e] = max(cx - lo[0], hi[0] - cx, cy - lo[1], hi[1] - cy) / sc
            flat, outside = sampler.index(view.silhouette.shape, sc, (cx, cy))
            pid = view.part_id.ravel()[flat]
            pid[outside] = -1
            part[e] = pid.reshape(s, s)
            depth[e] = view.depth.ravel()[flat].reshape(s, s)
            t3 = clock()
            spent["pack"] += t3 - t2
            obs = Observation(
                index=gid,
                mask=Mask(gid, view.silhouette),
                boundary=b,
                flow=None if view.flow is None else Flow(gid, view.flow),
            )
            for name, feat in features.items():
                t4 = clock()
                d = np.asarray(feat.describe(obs), dtype=np.float32)
                spent[f"feature:{name}"] += clock() - t4
                if d.shape != tuple(shapes[name]):
                    raise LibraryError(
                        f"feature {name!r} returned a descriptor of shape {d.shape} for entry {gid}, "
                        f"but {tuple(shapes[name])} for the first entry; descriptors must have a fixed shape"
                    )
                desc[name][e] = d
    t5 = clock()
    # pixels -> camera-frame units (x right, y up, pelvis at the origin); no depth off the body
    points[..., 0] -= vcenter[:, None, 0]
    points[..., 1] -= vcenter[:, None, 1]
    points /= vscale[:, None, None]
    points[..., 1] *= -1.0
    depth[part < 0] = np.nan
    out = {
        "boundary_points": points,
        "chain_codes": np.concatenate(chains).astype(np.uint8),
        "chain_lengths": chain_len,
        "chain_start": start,
        "view_scale": vscale,
        "view_center": vcenter,
        "part_lowres": part,
        "depth_lowres": depth,
        "extent_units": extent,
    }
    for name, d in desc.items():
        out[f"desc_{name}"] = d
    _save_chunk(Path(task["path"]), out)
    spent["pack"] += clock() - t5
    return {"index": task["index"], "entries": m, "seconds": spent}


def _check_inside(lo, hi, shape, renderer, pose_id, azimuth, scale, center) -> None:
    """A silhouette touching the view's edge is clipped: refuse it (the library would be wrong).

    ``lo``, ``hi``: (2,) smallest and largest contour pixel ``(x, y)``.
    """
    h, w = shape
    if lo[0] > 0 and lo[1] > 0 and hi[0] < w - 1 and hi[1] < h - 1:
        return
    ext = np.maximum(np.abs(np.asarray(center) - lo), np.abs(hi - np.asarray(center))) / scale
    raise LibraryError(
        f"the silhouette of library pose {pose_id} at azimuth {azimuth:g} touches the edge of the {w}x{h} view "
        f"of renderer {renderer.name!r} (body reaches {ext[0]:.0f} x / {ext[1]:.0f} y units from the pelvis at "
        f"{scale:g} px/unit), so it would be clipped; lower the renderer's `scale` or raise its `size` in "
        f"[library.renderer]"
    )


def _mb(n: float) -> str:
    return f"{n / 2**20:.1f} MB"


@contextlib.contextmanager
def _writing(path: Path):
    """Turn an OSError while writing ``path`` into one line naming the file.

    A full disk (or quota) says how much is free and how to go on (the build resumes from
    its complete chunks); other errors keep the system's reason and get the file name.
    """
    try:
        yield
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            free = shutil.disk_usage(path.parent).free if path.parent.is_dir() else 0
            raise RecogposeError(
                f"disk full while writing {path} ({_mb(free)} free); free some space or build to another --out, "
                f"then rerun the same command to resume"
            ) from None
        if exc.filename is None:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise


def _save_chunk(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    try:
        with _writing(path), open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _per_entry_specs(feature_shapes: Mapping[str, tuple[int, ...]], *, entries: int, n_points: int,
                     lowres_size: int) -> dict[str, tuple[tuple[int, ...], str]]:
    """The library's per-entry arrays (leading dim ``E``, :func:`library_array_specs`) with their
    symbols bound to sizes: the arrays a chunk holds for its entries and the library concatenates."""
    sizes = {"E": int(entries), "n": int(n_points), "s": int(lowres_size)}
    return {name: (tuple(sizes.get(d, d) for d in sym), dtype)
            for name, (sym, dtype) in library_array_specs(feature_shapes).items() if sym[0] == "E"}


def _chunk_specs(entries: int, n_points: int, lowres_size: int,
                 feature_shapes: Mapping[str, tuple[int, ...]]) -> dict[str, tuple[tuple[int, ...] | None, str]]:
    """Shape and dtype of every array of a chunk file of ``entries`` views (None: any length)."""
    specs: dict[str, tuple[tuple[int, ...] | None, str]] = dict(
        _per_entry_specs(feature_shapes, entries=entries, n_points=n_points, lowres_size=lowres_size))
    m = int(entries)
    specs.update({"chain_codes": (None, "uint8"), "chain_lengths": ((m,), "int64"), "extent_units": ((m,), "float32")})
    return specs


def _chunk_problem(path: Path, specs: Mapping[str, tuple[tuple[int, ...] | None, str]]) -> str | None:
    """Why a chunk file cannot be reused, or None when it is complete.

    Every array is read in full (so the zip CRCs are checked) and compared with ``specs``
    (:func:`_chunk_specs`); the chain codes must add up to the chain lengths.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = sorted(set(specs) - set(z.files))
            if missing:
                return f"lacks {', '.join(missing)}"
            for name, (shape, dtype) in specs.items():
                a = z[name]
                if a.dtype != np.dtype(dtype) or (shape is not None and a.shape != shape):
                    return f"{name} is {a.dtype}{list(a.shape)}, expected {dtype}{list(shape or ['any'])}"
            if z["chain_codes"].shape[0] != int(z["chain_lengths"].sum()):
                return "its chain codes do not match its chain lengths"
    except Exception as exc:  # truncated, garbled (bad CRC), not a zip at all
        return f"unreadable ({type(exc).__name__}: {exc})"
    return None


def _read_shapes(path: Path, feature_names) -> tuple[dict[str, tuple[int, ...]], int] | None:
    """``(feature shapes, probe chain length)`` recorded by an interrupted build, or None when the
    file is missing, garbled or names other features (then the probe view is rendered again)."""
    try:
        rec = json.loads(path.read_text())
        shapes = {k: tuple(int(d) for d in v) for k, v in rec["shapes"].items()}
        chain_length = int(rec["chain_length"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return (shapes, chain_length) if set(shapes) == set(feature_names) else None


def _entry_bytes(n_points: int, lowres_size: int, feature_shapes, chain_length: int) -> int:
    """Bytes one entry takes in the library (its chunk takes about as much)."""
    per = n_points * 2 * 4 + 8 + 4 + 8 + 8 + lowres_size**2 * 3 + chain_length  # + chain offset
    return per + sum(4 * int(np.prod(v, dtype=np.int64)) for v in feature_shapes.values())


def _check_disk_space(partial: Path, *, out: Path, chunk_bytes: int, library_bytes: int) -> None:
    """Refuse a build whose remaining chunks and assembled library do not fit on the disk."""
    need = int(1.05 * (chunk_bytes + library_bytes)) + 2**16  # margin: zip headers, manifest, neighbour lists
    free = shutil.disk_usage(partial).free
    if need > free:
        raise RecogposeError(
            f"not enough disk space to build library {out}: it needs about {_mb(need)} ({_mb(chunk_bytes)} of "
            f"chunks to render, {_mb(library_bytes)} for the library) and {_mb(free)} is free there; free some "
            f"space or choose another --out"
        )


def _write_npy(path: Path, arr: np.ndarray) -> None:
    with _writing(path):
        np.save(path, arr)


def _close_quietly(fh) -> None:
    """Close a file whose data was flushed (success) or will be discarded (an error is raised)."""
    with contextlib.suppress(OSError):
        fh.close()


def _read_chunk(path: Path, partial: Path) -> dict[str, np.ndarray]:
    """All arrays of a chunk checked on resume or just rendered; unreadable now: say how to recover."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:
        raise LibraryError(
            f"chunk {path} of the unfinished build cannot be read ({type(exc).__name__}: {exc}); rerun the "
            f"build with --restart to render every chunk again (or delete {partial})"
        ) from None


# --------------------------------------------------------------------------------------
# the build
# --------------------------------------------------------------------------------------
def _stage_spec(stage) -> tuple[type, dict]:
    return type(stage), stage.params.model_dump(mode="json")


def _clip_record(clip: MotionClip, sel: ClipSelection) -> dict:
    src = Path(clip.source) if clip.source else None
    file_sha = sha256_file(src) if src is not None and src.is_file() else None
    data_sha = hashlib.sha256(np.ascontiguousarray(clip.canonical, dtype=np.float64).tobytes()).hexdigest()
    return {
        "name": clip.name,
        "source": str(clip.source),
        "sha256": file_sha,
        "data_sha256": data_sha,
        "fps": float(clip.fps),
        "n_frames": len(clip),
        "n_frames_resampled": sel.n_frames,
        "n_selected": int(sel.frames.shape[0]),
    }


def _body_model_record(renderer) -> dict:
    """BodyModelParams of the renderer (``manifest["body_model"]``) as plain JSON."""
    body = getattr(renderer, "body_model", None) or getattr(renderer, "body", None)
    params = getattr(body, "params", None)
    if params is None:
        params = getattr(renderer.params, "body_model", None) or getattr(renderer.params, "body", None)
    if params is None:
        from ._body import BodyModelParams

        params = BodyModelParams()
    return params.model_dump(mode="json") if hasattr(params, "model_dump") else dict(params)


def _mass_properties_record(body_params: dict) -> dict:
    """Masses, centres of mass and inertias of the body model's parts (eq 14), as JSON, so the
    chainer need not recompute them (0.7 s of convex hulls) every time it opens the library."""
    from ._body import BodyModel, BodyModelParams

    body = BodyModel(BodyModelParams.model_validate(body_params))
    return {"masses": body.masses.tolist(), "centres_of_mass": body.centres_of_mass.tolist(),
            "inertias": body.inertias.tolist()}


def _fingerprint(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def build_library(
    clips: Sequence[MotionClip],
    *,
    renderer: LibraryRenderer,
    features: Mapping[str, Feature],
    out,
    d_l: float = 4.0,
    d_n: float = 12.0,
    n_views: int = 36,
    fps: float = 60.0,
    n_points: int = 100,
    lowres_size: int = 32,
    lowres_margin: float = 12.0,
    chunk_poses: int = 8,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
    resume: bool = True,
    overwrite: bool = False,
    extra_manifest: Mapping[str, Any] | None = None,
    skeleton: str = "cmu_bvh",
) -> PoseLibrary:
    """Build a pose library (section 2.2) and open it.

    Parameters
    ----------
    clips : sequence of MotionClip
        Source motion capture (canonical joints in cm).
    renderer : LibraryRenderer, keyword-only
        Renders silhouette, part ids, depth and flow of each view. With ``workers > 1`` each
        worker constructs its own from ``(type(renderer), renderer.params)``.
    features : mapping of str to Feature, keyword-only
        Descriptors stored per view (``desc_<name>``), e.g. turning_angle, half_chamfer,
        flow_moments.
    out : path, keyword-only
        Library directory to create (atomically, at the end).
    d_l : float
        Selection threshold (units, eq 7; paper 4).
    d_n : float
        Neighbour-list radius (units; paper 12).
    n_views : int
        Azimuths ``n_A`` (paper 36), equally spaced from 0.
    fps : float
        Library frame rate; the rendered flow is from the previous frame at this rate.
    n_points : int
        Boundary points per view (``n`` of eq 8-9).
    lowres_size : int
        Side ``s`` of the low-resolution part/depth maps.
    lowres_margin : float
        Units added to the largest joint radius of any pose for the low-res window.
    chunk_poses : int
        Poses per chunk (the unit of resumable work).
    workers : int
        Processes rendering chunks in parallel (1 = in this process); used when no
        ``executor`` is given (a :class:`LocalExecutor` of ``workers``).
    executor : Executor, optional
        Runs the chunk jobs (:mod:`recogpose_core._executor`: local processes or Dask). Each
        worker builds its renderer and features once from ``(type, params)``; every chunk is
        written atomically, so a chunk lost with a worker is redone and the library is the
        same, bit for bit, whatever the executor. The caller keeps ownership (not closed here).
    progress : bool
        Show a tqdm progress bar (entries).
    resume : bool
        Reuse complete chunks of an interrupted build with the same inputs (else start over).
    overwrite : bool
        Replace an existing library at ``out``.
    extra_manifest : mapping, optional
        Extra JSON-able keys for the manifest (e.g. the resolved config).
    skeleton : str, keyword-only
        Standard skeleton the poses are normalized to (``recogpose_core.STANDARD_SKELETONS``:
        ``"cmu_bvh"``, the paper preset's, or ``"cmu_asf"``); recorded in ``params`` when
        not the default.

    Returns
    -------
    PoseLibrary
        The finished library, opened. ``manifest["build_report"]`` records |L| per clip,
        chunks total/reused, wall seconds (select, render, assemble) and the CPU seconds
        spent per stage (render, boundary, each feature, packing) in the rendered chunks.

    Raises
    ------
    LibraryError
        ``out`` exists (without ``overwrite``), a clip is too short, a view renders empty,
        a descriptor changes shape.
    """
    t_start = time.perf_counter()
    out = Path(out)
    _check_build_inputs(clips, renderer=renderer, features=features, out=out, overwrite=overwrite, d_l=d_l, d_n=d_n,
                        n_views=n_views, fps=fps, n_points=n_points, lowres_size=lowres_size,
                        chunk_poses=chunk_poses, workers=workers, skeleton=skeleton)
    sel = _select_poses(clips, d_l=d_l, fps=fps, n_views=n_views, skeleton=skeleton, progress=progress)
    # low-resolution window: the largest joint radius of any pose (any azimuth) plus a margin
    radius = float(max(np.hypot(sel.poses[..., 0], sel.poses[..., 2]).max(), np.abs(sel.poses[..., 1]).max()))
    half = radius + float(lowres_margin)
    grid = _LowresGrid(int(lowres_size), (lowres_size / 2.0) / half, (lowres_size - 1) / 2.0)
    renderer_spec = _stage_spec(renderer)
    feature_specs = {k: _stage_spec(f) for k, f in features.items()}
    feature_cfg = {k: {"plugin": f.name, "params": feature_specs[k][1]} for k, f in features.items()}
    params = {"d_l": float(d_l), "d_n": float(d_n), "n_views": int(n_views), "fps": float(fps),
              "n_points": int(n_points), "lowres_size": int(lowres_size), "lowres_margin": float(lowres_margin),
              "chunk_poses": int(chunk_poses)}
    if skeleton != DEFAULT_SKELETON:  # recorded when not the default, so older libraries keep their fingerprint
        params["skeleton"] = skeleton
    renderer_cfg = {"plugin": renderer.name, "params": renderer_spec[1]}
    fingerprint = _fingerprint({
        "format_version": LIBRARY_FORMAT_VERSION, "recogpose": package_version(), "params": params,
        "renderer": renderer_cfg,
        "features": feature_cfg, "clips": [r["data_sha256"] for r in sel.clip_records],
    })
    plan = _plan_chunks(out, sel, renderer=renderer, features=features, fingerprint=fingerprint, params=params,
                        n_points=n_points, lowres_size=lowres_size, chunk_poses=chunk_poses, grid=grid,
                        resume=resume, progress=progress)
    t_render = time.perf_counter()
    rendered = _render_chunks(plan, sel, renderer=renderer, features=features, renderer_spec=renderer_spec,
                              feature_specs=feature_specs, executor=executor, workers=workers, progress=progress)
    t_assemble = time.perf_counter()
    assembled, extent = _assemble_arrays(plan, sel, d_n=d_n, n_points=n_points, lowres_size=lowres_size)
    from ._pose import cm_per_unit

    body_record = _body_model_record(renderer)
    manifest = {
        "recogpose_version": package_version(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "params": params,
        "body_model": body_record,
        "mass_properties": _mass_properties_record(body_record),
        "renderer": renderer_cfg,
        "features": {k: dict(v, shape=list(plan.feature_shapes[k])) for k, v in feature_cfg.items()},
        "clips": sel.clip_records,
        "cm_per_unit": cm_per_unit(clips, skeleton=skeleton),
        "lowres": {"size": int(lowres_size), "scale": grid.scale, "center": [grid.center, grid.center],
                   "half_extent_units": half,
                   "max_silhouette_extent_units": float(extent.max()),
                   "entries_exceeding_window": int((extent > half).sum())},
        "azimuths": "360 * v / n_views, v = 0..n_views-1",
        "entry_id": "pose * n_views + view",
        "build_report": {
            "selected_per_clip": {r["name"]: r["n_selected"] for r in sel.clip_records},
            "n_poses": sel.n_poses, "n_entries": sel.n_entries, "chunks_total": plan.n_chunks,
            "chunks_reused": plan.reused,
            "workers": int(rendered.n_workers), "executor": rendered.executor, "seconds": round(time.perf_counter() - t_start, 3),
            "seconds_select": round(t_render - t_start, 3),
            "seconds_render": round(t_assemble - t_render, 3),
            "seconds_assemble": round(time.perf_counter() - t_assemble, 3),
            "cpu_seconds_by_stage": {k: round(v, 3) for k, v in rendered.cpu_by_stage.items()},
        },
    }
    if extra_manifest:
        manifest.update(dict(extra_manifest))
    with _writing(assembled / "manifest.json"):
        finalize_library(assembled, out, manifest, overwrite=overwrite)
    shutil.rmtree(plan.partial, ignore_errors=True)
    return PoseLibrary.open(out)


# the steps of build_library ------------------------------------------------------------

def _check_build_inputs(clips, *, renderer, features, out: Path, overwrite: bool, d_l, d_n, n_views, fps, n_points,
                        lowres_size, chunk_poses, workers, skeleton) -> None:
    """Refuse what cannot be built, before any work (one ConfigError or LibraryError)."""
    if not clips:
        raise ConfigError("build_library needs at least one motion clip")
    if not features:
        raise ConfigError("build_library needs at least one feature")
    bad = [type(c).__name__ for c in clips if not isinstance(c, MotionClip)]
    if bad:
        raise ConfigError(f"build_library: clips must be MotionClip objects (read them with a motion_source), got {bad}")
    for name, f in features.items():
        if not re.fullmatch(r"[A-Za-z0-9_\-]+", str(name)):
            raise ConfigError(f"feature name {name!r} must use letters, digits, '_' or '-' (it names desc_{name}.npy)")
        if not isinstance(f, Feature):
            raise ConfigError(f"feature {name!r} is a {type(f).__name__}, not a Feature stage")
    if not isinstance(renderer, LibraryRenderer):
        raise ConfigError(f"renderer must be a LibraryRenderer stage, got {type(renderer).__name__}")
    for name, val, ok in (("d_l", d_l, d_l >= 0), ("d_n", d_n, d_n > 0), ("n_views", n_views, n_views >= 1),
                          ("fps", fps, fps > 0), ("n_points", n_points, n_points >= 3),
                          ("lowres_size", lowres_size, 4 <= lowres_size <= 1024),
                          ("chunk_poses", chunk_poses, chunk_poses >= 1), ("workers", workers, workers >= 1)):
        if not ok:
            raise ConfigError(f"build_library: invalid {name} = {val!r}")
    if skeleton not in STANDARD_SKELETONS:
        raise ConfigError(f"build_library: unknown skeleton {skeleton!r}; known: {', '.join(STANDARD_SKELETONS)}")
    if out.exists() and not overwrite:
        raise LibraryError(f"library output {out} already exists; remove it, choose another --out, or pass --overwrite (overwrite=True from Python)")
    if out.exists() and not (out.is_dir() and (is_library_dir(out) or not any(out.iterdir()))):
        raise LibraryError(f"library output {out} exists and is not a pose library; --overwrite only replaces a "
                           "library: choose another --out")


@dataclass(frozen=True)
class _Selected:
    """Steps 1-3: the selected poses of every clip, their predecessors and the views."""

    poses: np.ndarray         # (P, 20, 3) float32
    prevs: np.ndarray         # (P, 20, 3) float32
    facing: np.ndarray        # (P,) float32
    clip_index: np.ndarray    # (P,) int16
    frame_index: np.ndarray   # (P,) int32
    azimuths: np.ndarray      # (A,) float32
    clip_records: list
    n_views: int

    @property
    def n_poses(self) -> int:
        return int(self.poses.shape[0])

    @property
    def n_entries(self) -> int:
        return self.n_poses * self.n_views


def _select_poses(clips, *, d_l: float, fps: float, n_views: int, skeleton: str, progress: bool) -> _Selected:
    """Steps 1-3 (section 2.2): resample, select poses at least d_L apart, their predecessors."""
    sels = [select_clip_poses(c, d_l=d_l, fps=fps, skeleton=skeleton) for c in clips]
    poses = np.concatenate([s.poses for s in sels]).astype(np.float32)
    n_poses = poses.shape[0]
    n_entries = n_poses * n_views
    if n_entries > MAX_LIBRARY_ENTRIES:
        raise ConfigError(
            f"the library would hold {n_poses:,} poses x {n_views} views = {n_entries:,} entries, more than "
            f"{MAX_LIBRARY_ENTRIES:,}; raise [library] d_l, lower n_views or use fewer clips"
        )
    if len(clips) > np.iinfo(np.int16).max:
        raise LibraryError(f"too many clips ({len(clips)}) for the int16 clip index")
    out = _Selected(
        poses=poses,
        prevs=np.concatenate([s.prev_poses for s in sels]).astype(np.float32),
        facing=np.concatenate([s.facing_deg for s in sels]).astype(np.float32),
        clip_index=np.concatenate([np.full(s.frames.shape[0], i, np.int16) for i, s in enumerate(sels)]),
        frame_index=np.concatenate([s.frames for s in sels]).astype(np.int32),
        azimuths=(np.arange(n_views, dtype=np.float64) * (360.0 / n_views)).astype(np.float32),
        clip_records=[_clip_record(c, s) for c, s in zip(clips, sels)],
        n_views=int(n_views),
    )
    if progress:
        for r in out.clip_records:
            print(f"  {r['name']}: |L| = {r['n_selected']} of {r['n_frames_resampled']} frames at {fps:g} fps")
        print(f"  total |L| = {n_poses} poses x {n_views} views = {n_entries} entries")
    return out


@dataclass(frozen=True)
class _ChunkPlan:
    """Step 4's plan: the partial folder, the chunks to render and the reused ones."""

    partial: Path
    chunk_dir: Path
    bounds: list
    tasks: list
    reused: int
    feature_shapes: dict

    @property
    def n_chunks(self) -> int:
        return len(self.bounds) - 1


def _plan_chunks(out: Path, sel: _Selected, *, renderer, features, fingerprint: str, params: dict, n_points: int,
                 lowres_size: int, chunk_poses: int, grid, resume: bool, progress: bool) -> _ChunkPlan:
    """Step 4, planning: the partial folder of this build (a resumed build's if the inputs are
    the same), the descriptor shapes, the chunks still to render; checks the disk space."""
    partial = out.with_name(out.name + ".partial")
    chunk_dir = partial / "chunks"
    plan_path = partial / _PLAN
    if partial.exists():
        same = False
        if resume and plan_path.is_file():
            try:
                same = json.loads(plan_path.read_text()).get("fingerprint") == fingerprint
            except (OSError, json.JSONDecodeError):
                same = False
        if not same:
            if progress and resume:
                print(f"  {partial} is from a build with other inputs: starting over")
            shutil.rmtree(partial)
    chunk_dir.mkdir(parents=True, exist_ok=True)
    if not plan_path.is_file():
        tmp = plan_path.with_name(_PLAN + ".tmp")
        with _writing(tmp):
            tmp.write_text(json.dumps({"fingerprint": fingerprint, "n_poses": sel.n_poses, "params": params}, indent=2))
        os.replace(tmp, plan_path)

    # descriptor shapes: recorded in the partial directory when resuming, else from one probe view
    shapes_path = partial / "feature_shapes.json"
    recorded = _read_shapes(shapes_path, features)
    if recorded is None:
        recorded = _probe_shapes(renderer, features, sel.poses[0], sel.prevs[0], float(sel.azimuths[0]), n_points)
        tmp = shapes_path.with_name(shapes_path.name + ".tmp")
        with _writing(tmp):
            tmp.write_text(json.dumps({"shapes": {k: list(v) for k, v in recorded[0].items()},
                                       "chain_length": recorded[1]}))
        os.replace(tmp, shapes_path)
    feature_shapes, probe_chain = recorded

    n_views = sel.n_views
    tasks, reused = [], 0
    bounds = list(range(0, sel.n_poses, chunk_poses)) + [sel.n_poses]
    for ci, (p0, p1) in enumerate(zip(bounds[:-1], bounds[1:])):
        path = chunk_dir / _CHUNK_RE_FMT.format(ci)
        if path.is_file():
            problem = _chunk_problem(path, _chunk_specs((p1 - p0) * n_views, n_points, lowres_size, feature_shapes))
            if problem is None:
                reused += 1
                continue
            if progress:
                print(f"  {path} {problem}: rendering it again")
        tasks.append({"index": ci, "p0": p0, "p1": p1, "poses": sel.poses[p0:p1].astype(np.float64),
                      "prev_poses": sel.prevs[p0:p1].astype(np.float64), "azimuths": sel.azimuths,
                      "n_points": int(n_points), "grid": grid, "path": str(path.absolute()),  # workers may run elsewhere
                      "feature_shapes": feature_shapes})
    per_entry_bytes = _entry_bytes(n_points, lowres_size, feature_shapes, probe_chain)
    _check_disk_space(partial, out=out,
                      chunk_bytes=per_entry_bytes * sum((t["p1"] - t["p0"]) * n_views for t in tasks),
                      library_bytes=per_entry_bytes * sel.n_entries + sel.n_poses * (2 * _NJ * 3 * 4 + 10))
    return _ChunkPlan(partial, chunk_dir, bounds, tasks, reused, dict(feature_shapes))


@dataclass(frozen=True)
class _Rendered:
    """Step 4's work: the executor's workers and description, CPU seconds per stage."""

    n_workers: int
    executor: str
    cpu_by_stage: dict


def _render_chunks(plan: _ChunkPlan, sel: _Selected, *, renderer, features, renderer_spec, feature_specs,
                   executor: Executor | None, workers: int, progress: bool) -> _Rendered:
    """Step 4, rendering: every planned chunk through the executor (each chunk written atomically)."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=sel.n_entries, unit="view", desc="library", leave=True)
        bar.update(sel.n_entries - sum((t["p1"] - t["p0"]) * sel.n_views for t in plan.tasks))  # reused chunks
    results = []
    own = executor is None
    if own:
        executor = LocalExecutor(workers=int(workers))
    n_workers, executor_desc = executor.n_workers, executor.describe()
    stages_key = _stages_key(renderer_spec, feature_specs)
    _WORKER[stages_key] = (renderer, dict(features))  # serial jobs run with the caller's stages
    job = functools.partial(_render_chunk_job, renderer_spec=renderer_spec, feature_specs=feature_specs)
    try:
        for res in executor.map(job, plan.tasks):
            results.append(res)
            if bar is not None:
                bar.update(res["entries"])
    except BaseException:
        if own:  # an error, SIGTERM or Ctrl-C: stop the workers now (their chunks are atomic)
            executor.abort()
        raise
    finally:
        if bar is not None:
            bar.close()
        _WORKER.pop(stages_key, None)
        if own:
            executor.close()
    cpu_by_stage: dict[str, float] = {}
    for r in results:
        for key, sec in r["seconds"].items():
            cpu_by_stage[key] = cpu_by_stage.get(key, 0.0) + sec
    return _Rendered(int(n_workers), executor_desc, cpu_by_stage)


def _assemble_arrays(plan: _ChunkPlan, sel: _Selected, *, d_n: float, n_points: int,
                     lowres_size: int) -> tuple[Path, np.ndarray]:
    """Step 5: the library's arrays from the poses and the chunks, in ``partial/library``;
    returns that folder and every entry's silhouette extent (units)."""
    from ._pose import neighbour_lists

    partial, chunk_dir, bounds, n_views = plan.partial, plan.chunk_dir, plan.bounds, sel.n_views
    n_entries, feature_shapes = sel.n_entries, plan.feature_shapes
    nb = neighbour_lists(sel.poses.astype(np.float64), d_n=d_n)
    assembled = partial / "library"
    if assembled.exists():
        shutil.rmtree(assembled)
    assembled.mkdir()
    try:
        specs = library_array_specs(feature_shapes)
        direct = {
            "poses": sel.poses, "prev_poses": sel.prevs, "facing_deg": sel.facing, "clip_index": sel.clip_index,
            "frame_index": sel.frame_index, "azimuths_deg": sel.azimuths,
            "nbr_indptr": np.asarray(nb.indptr, np.int64), "nbr_indices": np.asarray(nb.indices, np.int32),
            "nbr_dist": np.asarray(nb.distances, np.float32),
        }
        for name, arr in direct.items():
            _write_npy(assembled / f"{name}.npy", np.ascontiguousarray(arr, dtype=specs[name][1]))
        per_entry = _per_entry_specs(feature_shapes, entries=n_entries, n_points=n_points, lowres_size=lowres_size)
        lengths = np.empty(n_entries, np.int64)
        extent = np.empty(n_entries, np.float32)
        chain_tmp = assembled / "chain_codes.bin"
        with contextlib.ExitStack() as files:
            # plain sequential writes, not memory maps: a full disk is an OSError naming the file,
            # not a SIGBUS (writes into the holes of a sparse file fail only when the page is flushed)
            sinks = {}
            for name, (shape, dtype) in per_entry.items():
                path = assembled / f"{name}.npy"
                with _writing(path):
                    fh = open(path, "wb")
                    files.callback(_close_quietly, fh)
                    np.lib.format.write_array_header_1_0(
                        fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape})
                sinks[name] = (path, fh, np.dtype(dtype))
            with _writing(chain_tmp):
                chain_fh = open(chain_tmp, "wb")
                files.callback(_close_quietly, chain_fh)
            sinks["chain_codes"] = (chain_tmp, chain_fh, np.dtype(np.uint8))
            for ci, (p0, p1) in enumerate(zip(bounds[:-1], bounds[1:])):
                e0, e1 = p0 * n_views, p1 * n_views
                chunk = _read_chunk(chunk_dir / _CHUNK_RE_FMT.format(ci), partial)
                lengths[e0:e1] = chunk["chain_lengths"]
                extent[e0:e1] = chunk["extent_units"]
                for name in [*per_entry, "chain_codes"]:
                    path, fh, dtype = sinks[name]
                    with _writing(path):
                        fh.write(np.ascontiguousarray(chunk[name], dtype).tobytes())
            for path, fh, _ in sinks.values():
                with _writing(path):
                    fh.flush()
                    os.fsync(fh.fileno())
        offsets = np.zeros(n_entries + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        _write_npy(assembled / "chain_offsets.npy", offsets)
        codes = np.fromfile(chain_tmp, dtype=np.uint8)
        if codes.shape[0] != offsets[-1]:
            raise LibraryError(f"chain codes of the chunks in {chunk_dir} are inconsistent; rerun the build with --restart")
        _write_npy(assembled / "chain_codes.npy", codes)
        chain_tmp.unlink()
    except BaseException:  # a full disk, an unreadable chunk: free the space, keep the chunks
        shutil.rmtree(assembled, ignore_errors=True)
        raise

    return assembled, extent


def _probe_shapes(renderer, features, pose, prev, azimuth, n_points) -> tuple[dict[str, tuple[int, ...]], int]:
    """``(descriptor shape of every feature, chain length)`` of one probe view."""
    view = renderer.render(pose, azimuth_deg=azimuth, previous=prev)
    b = extract_boundary(view.silhouette, n_points=n_points)
    if b is None:
        raise LibraryError(f"the first library pose renders an empty silhouette with {renderer.name!r}")
    _check_inside(b.contour.min(axis=0), b.contour.max(axis=0), view.silhouette.shape, renderer, 0, azimuth,
                  float(view.scale), (float(view.center[0]), float(view.center[1])))
    obs = Observation(index=0, mask=Mask(0, view.silhouette), boundary=b,
                      flow=None if view.flow is None else Flow(0, view.flow))
    return {k: tuple(np.shape(f.describe(obs))) for k, f in features.items()}, int(b.chain.shape[0])
