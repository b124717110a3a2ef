"""The pose library on disk: format, writer and memory-mapped reader (section 2.2).

A library is one directory::

    <library>/
        manifest.json          format name + version, build parameters, body model, renderer,
                               feature configs, source clips (sha256), counts, cm_per_unit,
                               and the sha256 / shape / dtype of every array file
        poses.npy              (P, 20, 3) float32  canonical joints, body frame, units
        prev_poses.npy         (P, 20, 3) float32  predecessor at the library fps, same frame
        facing_deg.npy         (P,) float32        world pelvis facing of the source frame
        clip_index.npy         (P,) int16          index into manifest["clips"]
        frame_index.npy        (P,) int32          frame in the clip resampled to manifest fps
        azimuths_deg.npy       (A,) float32        view azimuths
        boundary_points.npy    (E, n, 2) float32   n evenly spaced boundary points per view,
                                                   camera-frame units (x right, y up, pelvis
                                                   at the origin), topmost first, clockwise
        chain_codes.npy        (C,) uint8          Freeman chain codes of all views, concatenated
        chain_offsets.npy      (E + 1,) int64      view e's code is chain_codes[o[e]:o[e+1]]
        chain_start.npy        (E, 2) int32        first contour pixel (x, y) in the rendered view
        view_scale.npy         (E,) float32        pixels per unit of the rendered view
        view_center.npy        (E, 2) float32      pixel of the pelvis in the rendered view
        desc_<feature>.npy     (E, ...) float32    one per Feature (its ``describe`` output)
        nbr_indptr.npy         (P + 1,) int64      neighbour lists, CSR over poses:
        nbr_indices.npy        (N,) int32          all poses q != p with D_psi(p, q) < d_n
        nbr_dist.npy           (N,) float32        (eq 7), their distances
        part_lowres.npy        (E, s, s) int8      body part id on a low-resolution grid, -1 off
        depth_lowres.npy       (E, s, s) float16   camera-frame z (units) there, NaN off body

Entry id ``e = pose * n_views + view`` (view ``v`` is azimuth ``azimuths_deg[v]``). The
low-resolution grid is the same for every entry: pixel ``(j, i)`` (column, row) is the
camera-frame point ``X = (j - c) / scale``, ``Y = (c - i) / scale`` with ``scale`` and
``c = center`` stored in ``manifest["lowres"]`` (the flow term of eq 15 renders flow from it).

The directory is written atomically (staging directory, then rename) and opened read-only,
memory-mapped; a library of another format version or with a missing/corrupt array is refused
with :class:`~recogpose_core.LibraryError`.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import uuid
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, Mapping

import numpy as np
import pydantic

from ._errors import LibraryError
from ._outdir import replace_folder, write_bytes_atomic
from ._geometry import mirror_los, rotation_y, wrap_degrees
from ._skeleton import CANONICAL_JOINTS

__all__ = [
    "LIBRARY_FORMAT",
    "LIBRARY_FORMAT_VERSION",
    "MANIFEST_NAME",
    "LibraryManifest",
    "PoseLibrary",
    "write_library",
    "finalize_library",
    "is_library_dir",
    "library_array_specs",
    "sha256_file",
]

LIBRARY_FORMAT = "recogpose-library"
"""Value of ``manifest["format"]``."""

LIBRARY_FORMAT_VERSION = 1
"""The one ``manifest["format_version"]`` this code reads and writes."""

MANIFEST_NAME = "manifest.json"


# ---------------------------------------------------------------------- the typed manifest

_Positive = pydantic.confloat(gt=0, allow_inf_nan=False)


class _Record(pydantic.BaseModel):
    """A manifest record: typed where the code reads it; other keys are kept as written."""

    model_config = pydantic.ConfigDict(extra="allow", frozen=True, strict=True)


class LibraryBuildParams(_Record):
    """``params``: the settings the library was built with (docs/library.md)."""

    d_n: _Positive
    fps: _Positive
    d_l: _Positive | None = None
    n_views: pydantic.conint(ge=1) | None = None  # the arrays hold the counts (PoseLibrary.n_views)
    n_points: pydantic.conint(ge=3) | None = None
    skeleton: str = "cmu_bvh"  # the standard skeleton the poses are normalized to (STANDARD_SKELETONS)
    lowres_size: pydantic.conint(ge=1) | None = None
    lowres_margin: float | None = None
    chunk_poses: int | None = None


class LowresGrid(_Record):
    """``lowres``: the low-resolution part/depth grid of the flow term (eq 15)."""

    size: pydantic.conint(ge=1)
    scale: _Positive
    center: pydantic.conlist(float, min_length=2, max_length=2)
    half_extent_units: float | None = None


class StageRecord(_Record):
    """The plugin and params of a stage the library was built with."""

    plugin: str
    params: dict[str, Any] = {}


class FeatureRecord(StageRecord):
    """``features.<key>``: a feature's plugin, params and descriptor shape."""

    shape: list[pydantic.conint(ge=0)]


class ClipRecord(_Record):
    """``clips[i]``: a source motion clip."""

    name: str
    n_selected: pydantic.conint(ge=0) | None = None
    n_frames: int | None = None
    n_frames_resampled: int | None = None
    fps: float | None = None
    sha256: str | None = None


class ArrayRecord(_Record):
    """``arrays.<file>``: checksum, shape and dtype of one array file."""

    sha256: str
    shape: list[pydantic.conint(ge=0)]
    dtype: str | None = None
    bytes: int | None = None


class MassProperties(_Record):
    """``mass_properties``: the body model's segment masses, centres and inertias (eq 13)."""

    masses: list[float]
    centres_of_mass: list[list[float]]
    inertias: list[list[list[float]]] | list[list[float]]


class LibraryManifest(_Record):
    """``manifest.json`` of a pose library, validated when the library opens.

    Read it through :attr:`PoseLibrary.info` (or the library's own properties: ``n_points``,
    ``fps``, ``d_n``, ``cm_per_unit``, ...), never by string keys.
    """

    format: Literal["recogpose-library"]
    format_version: int
    params: LibraryBuildParams
    cm_per_unit: _Positive
    lowres: LowresGrid
    features: dict[str, FeatureRecord]
    arrays: dict[str, ArrayRecord]
    clips: list[ClipRecord]
    renderer: StageRecord | None = None
    body_model: dict[str, Any] | None = None
    mass_properties: MassProperties | None = None
    config_source: str | None = None
    config_toml: str | None = None
    recogpose_version: str | None = None
    created_utc: str | None = None
    build_report: dict[str, Any] = {}


def _manifest_error(mpath: Path, exc: pydantic.ValidationError) -> LibraryError:
    clauses = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(x) for x in err.get("loc", ()))
        if err.get("type") == "missing":
            clauses.append(f"lacks {loc}")
        else:
            clauses.append(f"{loc} = {err.get('input')!r} is not valid ({err.get('msg')})")
    return LibraryError(f"{mpath}: " + "; ".join(clauses) + f"; the library is corrupt, {_REBUILD}")

_NJ = len(CANONICAL_JOINTS)

# name -> (shape with symbolic dims, dtype). Symbols: P poses, A views, E = P*A entries,
# n boundary points, C chain length, N neighbour pairs, s low-res size.
_BASE_SPECS: dict[str, tuple[tuple, str]] = {
    "poses": (("P", _NJ, 3), "float32"),
    "prev_poses": (("P", _NJ, 3), "float32"),
    "facing_deg": (("P",), "float32"),
    "clip_index": (("P",), "int16"),
    "frame_index": (("P",), "int32"),
    "azimuths_deg": (("A",), "float32"),
    "boundary_points": (("E", "n", 2), "float32"),
    "chain_codes": (("C",), "uint8"),
    "chain_offsets": (("E+1",), "int64"),
    "chain_start": (("E", 2), "int32"),
    "view_scale": (("E",), "float32"),
    "view_center": (("E", 2), "float32"),
    "nbr_indptr": (("P+1",), "int64"),
    "nbr_indices": (("N",), "int32"),
    "nbr_dist": (("N",), "float32"),
    "part_lowres": (("E", "s", "s"), "int8"),
    "depth_lowres": (("E", "s", "s"), "float16"),
}

_REBUILD = "rebuild it with `recogpose library build --config FILE --out DIR`"

_FINITE_ARRAYS = ("poses", "prev_poses", "facing_deg", "azimuths_deg", "view_scale", "view_center", "nbr_dist")
"""Arrays checked for NaN and infinity when a library is opened (not depth_lowres: NaN off the
body by design); a NaN pose would otherwise fail deep in tracking as if the video were at fault."""


def library_array_specs(feature_shapes: Mapping[str, tuple[int, ...]] | None = None) -> dict[str, tuple[tuple, str]]:
    """Shape/dtype of every array file of the format.

    Parameters
    ----------
    feature_shapes : mapping of str to tuple of int, optional
        Descriptor shape of each feature (without the leading E); adds ``desc_<name>``.

    Returns
    -------
    dict of str to (shape, dtype)
        Shapes use the symbols ``P, A, E, E+1, P+1, n, C, N, s`` (see the module docstring).
    """
    specs = dict(_BASE_SPECS)
    for name, shape in (feature_shapes or {}).items():
        specs[f"desc_{name}"] = (("E",) + tuple(int(d) for d in shape), "float32")
    return specs


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _resolve_dims(shapes: Mapping[str, tuple[int, ...]], specs) -> dict[str, int]:
    """Bind the symbolic dims of ``specs`` to the actual ``shapes``; ValueError on mismatch.

    A symbol takes the value most arrays agree on; the arrays that disagree are named.
    """
    problems = []
    seen: dict[str, list[tuple[str, int]]] = {}
    for name, (sym, _) in specs.items():
        if name not in shapes:
            problems.append(f"missing array {name!r}")
            continue
        shape = tuple(shapes[name])
        if len(shape) != len(sym) or any(isinstance(s, int) and s != a for s, a in zip(sym, shape)):
            problems.append(f"{name} must have shape {sym}, got {shape}")
            continue
        for s, a in zip(sym, shape):
            if not isinstance(s, int):
                key, extra = (s[:-2], 1) if s.endswith("+1") else (s, 0)
                seen.setdefault(key, []).append((name, a - extra))
    dims: dict[str, int] = {}
    for key, vals in seen.items():
        values = [v for _, v in vals]
        dims[key] = max(set(values), key=values.count)
        problems += [f"{n} has {key}={v} where the other arrays have {key}={dims[key]}"
                     for n, v in vals if v != dims[key]]
    if not problems and dims.get("E") != dims.get("P", 0) * dims.get("A", 0):
        problems.append(f"E = {dims.get('E')} entries must equal P * A = {dims.get('P')} * {dims.get('A')}")
    if problems:
        raise ValueError("inconsistent library arrays: " + "; ".join(problems))
    return dims


def finalize_library(staging, out, manifest: Mapping[str, Any], *, overwrite: bool = False) -> Path:
    """Checksum the arrays in ``staging``, write the manifest, and move it to ``out`` atomically.

    Parameters
    ----------
    staging : path
        Directory holding every ``<name>.npy`` of :func:`library_array_specs` (on the same
        file system as ``out``).
    out : path
        Final library directory; must not exist unless ``overwrite``.
    manifest : mapping
        Everything of the manifest except ``format``, ``format_version``, ``arrays`` and
        ``counts`` (filled in here). Must hold ``features`` (name -> config with ``shape``).
    overwrite : bool, keyword-only
        Replace an existing library at ``out``.

    Returns
    -------
    Path of the library.
    """
    staging, out = Path(staging), Path(out)
    if out.exists() and not overwrite:
        raise LibraryError(f"library output {out} already exists; remove it, choose another --out, or pass --overwrite (overwrite=True from Python)")
    features = dict(manifest.get("features", {}))
    specs = library_array_specs({k: tuple(v["shape"]) for k, v in features.items()})
    arrays_meta = {}
    shapes = {}
    for name, (_, dtype) in specs.items():
        f = staging / f"{name}.npy"
        if not f.is_file():
            raise LibraryError(f"cannot finalize library: {f.name} was not written")
        arr = np.load(f, mmap_mode="r")
        if arr.dtype != np.dtype(dtype):
            raise LibraryError(f"cannot finalize library: {f.name} has dtype {arr.dtype}, expected {dtype}")
        shapes[name] = arr.shape
        arrays_meta[f.name] = {"sha256": sha256_file(f), "shape": list(arr.shape), "dtype": dtype,
                               "bytes": f.stat().st_size}
        del arr
    try:
        dims = _resolve_dims(shapes, specs)
    except ValueError as exc:
        raise LibraryError(f"cannot finalize library: {exc}") from None
    full = dict(manifest)
    full["format"] = LIBRARY_FORMAT
    full["format_version"] = LIBRARY_FORMAT_VERSION
    full["counts"] = {"n_poses": dims["P"], "n_views": dims["A"], "n_entries": dims["E"],
                      "n_points": dims["n"], "n_neighbour_pairs": dims["N"], "chain_length": dims["C"],
                      "lowres_size": dims["s"]}
    full["arrays"] = arrays_meta
    write_bytes_atomic(staging / MANIFEST_NAME, (json.dumps(full, indent=2, sort_keys=False) + "\n").encode("utf-8"))
    replace_folder(staging, out)
    return out


def is_library_dir(path) -> bool:
    """True if ``path`` is a folder whose ``manifest.json`` names the recogpose library format.

    The test ``overwrite`` uses before it replaces a folder: only a library is replaced by a
    library.
    """
    try:
        manifest = json.loads((Path(path) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("format") == LIBRARY_FORMAT


def write_library(out, *, arrays: Mapping[str, np.ndarray], manifest: Mapping[str, Any],
                  overwrite: bool = False) -> Path:
    """Write a complete library from in-memory arrays, atomically.

    Parameters
    ----------
    out : path
        Library directory to create.
    arrays : mapping of str to ndarray
        Every array of :func:`library_array_specs` (converted to the format's dtypes).
    manifest : mapping
        See :func:`finalize_library`.
    overwrite : bool, keyword-only

    Returns
    -------
    Path
    """
    out = Path(out)
    features = dict(manifest.get("features", {}))
    specs = library_array_specs({k: tuple(v["shape"]) for k, v in features.items()})
    unknown = sorted(set(arrays) - set(specs))
    if unknown:
        raise ValueError(f"unknown library arrays {unknown}; a desc_<name> array needs manifest['features'][name]")
    _resolve_dims({k: np.shape(v) for k, v in arrays.items()}, specs)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.with_name(f"{out.name}.tmp-{uuid.uuid4().hex[:8]}")
    staging.mkdir()
    try:
        for name, (_, dtype) in specs.items():
            np.save(staging / f"{name}.npy", np.ascontiguousarray(arrays[name], dtype=dtype))
        return finalize_library(staging, out, manifest, overwrite=overwrite)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _as_index(values, n: int, what: str) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype.kind not in "iu":
        if a.size == 0:
            a = a.astype(np.int64)
        else:
            raise ValueError(f"{what} must be integers, got dtype {a.dtype}")
    a = a.astype(np.int64, copy=False)
    if a.size and (a.min() < 0 or a.max() >= n):
        raise ValueError(f"{what} out of range: valid ids are 0..{n - 1}, got {a.min()}..{a.max()}")
    return a


class PoseLibrary:
    """A pose library opened read-only (memory-mapped arrays).

    Open with :meth:`open`. Entry ``e`` is pose ``e // n_views`` seen at azimuth
    ``azimuths_deg[e % n_views]``.
    """

    def __init__(self, path: Path, manifest: dict, arrays: dict[str, np.ndarray], *, info: LibraryManifest):
        self._path = path
        self._info = info
        self._manifest = manifest
        self._a = arrays
        self._descriptors = MappingProxyType(
            {k[len("desc_"):]: v for k, v in arrays.items() if k.startswith("desc_")}
        )

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, path, *, mmap: bool = True, verify: bool = True) -> "PoseLibrary":
        """Open a library directory.

        Parameters
        ----------
        path : path
            The library directory (holding ``manifest.json``).
        mmap : bool, keyword-only
            Memory-map the arrays read-only (default); False loads them into memory.
        verify : bool, keyword-only
            Check the sha256 of every array file against the manifest (default). Presence,
            shape and dtype are always checked.

        Raises
        ------
        LibraryError
            Not a library, another format version, a missing, malformed or corrupt array.
        """
        path = Path(path)
        mpath = path / MANIFEST_NAME
        partial = path.with_name(path.name + ".partial")
        hint = f" (an unfinished build is in {partial}: rerun the same build to resume it)" if partial.exists() else ""
        if not path.is_dir():
            raise LibraryError(f"pose library {path} does not exist (or is not a directory){hint}; {_REBUILD}")
        if not mpath.is_file():
            raise LibraryError(f"{path} is not a pose library: no {MANIFEST_NAME}{hint}")
        try:
            manifest = json.loads(mpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LibraryError(f"{mpath} is not valid JSON ({exc}); the library is corrupt, {_REBUILD}") from None
        if not isinstance(manifest, dict) or manifest.get("format") != LIBRARY_FORMAT:
            got = manifest.get("format") if isinstance(manifest, dict) else None
            raise LibraryError(f"{path} is not a recogpose pose library (manifest format {got!r}, expected {LIBRARY_FORMAT!r})")
        version = manifest.get("format_version")
        if version != LIBRARY_FORMAT_VERSION:
            age = "an older" if isinstance(version, int) and version < LIBRARY_FORMAT_VERSION else "a newer" if isinstance(version, int) else "an unknown"
            raise LibraryError(
                f"pose library {path} has {age} format version {version!r}; this recogpose reads format "
                f"version {LIBRARY_FORMAT_VERSION} only: {_REBUILD}"
            )
        try:
            info = LibraryManifest.model_validate(manifest)
        except pydantic.ValidationError as exc:
            raise _manifest_error(mpath, exc) from None
        try:
            specs = library_array_specs({k: tuple(v.shape) for k, v in info.features.items()})
        except ValueError as exc:
            raise LibraryError(f"{mpath}: {exc}; the library is corrupt, {_REBUILD}") from None
        listed = {k: v.model_dump() for k, v in info.arrays.items()}
        arrays = {}
        for name, (_, dtype) in specs.items():
            fname = f"{name}.npy"
            f = path / fname
            meta = listed.get(fname)
            if meta is None or not f.is_file():
                raise LibraryError(f"pose library {path} is incomplete: {fname} is missing; {_REBUILD}")
            if verify and sha256_file(f) != meta.get("sha256"):
                raise LibraryError(f"pose library {path} is corrupt: checksum mismatch in {fname}; {_REBUILD}")
            try:
                arr = np.load(f, mmap_mode="r" if mmap else None, allow_pickle=False)
            except (ValueError, OSError) as exc:
                raise LibraryError(f"pose library {path} is corrupt: cannot read {fname} ({exc}); {_REBUILD}") from None
            if arr.dtype != np.dtype(dtype) or list(arr.shape) != list(meta.get("shape", [])):
                raise LibraryError(
                    f"pose library {path} is corrupt: {fname} has {arr.dtype}{list(arr.shape)}, manifest says "
                    f"{meta.get('dtype')}{meta.get('shape')}; {_REBUILD}"
                )
            if not mmap:
                arr.flags.writeable = False
            arrays[name] = arr
        try:
            _resolve_dims({k: v.shape for k, v in arrays.items()}, specs)
        except ValueError as exc:
            raise LibraryError(f"pose library {path} is corrupt: {exc}; {_REBUILD}") from None
        for name in _FINITE_ARRAYS:
            if not np.isfinite(arrays[name]).all():
                raise LibraryError(f"pose library {path} is corrupt: {name}.npy holds NaN or infinite values; {_REBUILD}")
        return cls(path, manifest, arrays, info=info)

    def __repr__(self) -> str:
        return f"PoseLibrary({str(self._path)!r}, poses={self.n_poses}, views={self.n_views}, entries={self.n_entries})"

    # ------------------------------------------------------------------ sizes and metadata
    @property
    def path(self) -> Path:
        return self._path

    @property
    def info(self) -> LibraryManifest:
        """The typed, validated ``manifest.json``."""
        return self._info

    @property
    def manifest(self) -> Mapping[str, Any]:
        """``manifest.json`` as written (read-only view); code reads :attr:`info` instead."""
        return MappingProxyType(self._manifest)

    @property
    def fps(self) -> float:
        """Frame rate (Hz) the clips were resampled to (``prev_poses`` are one frame earlier)."""
        return float(self._info.params.fps)


    @property
    def n_poses(self) -> int:
        """|L|, the number of selected poses P."""
        return int(self._a["poses"].shape[0])

    @property
    def n_views(self) -> int:
        """n_A, the number of azimuths A."""
        return int(self._a["azimuths_deg"].shape[0])

    @property
    def n_entries(self) -> int:
        """E = P * A."""
        return self.n_poses * self.n_views

    @property
    def n_points(self) -> int:
        """Boundary points per view ``n``."""
        return int(self._a["boundary_points"].shape[1])

    @property
    def cm_per_unit(self) -> float:
        """Centimetres per body-frame unit (converts output poses to cm)."""
        return float(self._info.cm_per_unit)

    @property
    def skeleton(self) -> str:
        """Name of the standard skeleton the poses are normalized to (``STANDARD_SKELETONS``)."""
        return self._info.params.skeleton

    @property
    def d_n(self) -> float:
        """Radius of the stored neighbour lists (units, D_psi of eq 7)."""
        return float(self._info.params.d_n)

    @property
    def clip_names(self) -> tuple[str, ...]:
        """Source clip names, indexed by :attr:`clip_index`."""
        return tuple(c.name for c in self._info.clips)

    @property
    def lowres_scale(self) -> float:
        """Pixels per unit of the low-resolution part/depth grid."""
        return float(self._info.lowres.scale)

    @property
    def lowres_center(self) -> np.ndarray:
        """(2,) float64: pixel ``(cx, cy)`` of the pelvis on the low-resolution grid."""
        return np.asarray(self._info.lowres.center, dtype=np.float64)

    def lowres_maps(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """The low-resolution maps of the flow term (eq 15) and their grid.

        Returns
        -------
        part_lowres : ndarray of shape (E, s, s), int8
            Body part id (``BodyModel.part_names``), -1 off the body.
        depth_lowres : ndarray of shape (E, s, s), float16
            Camera-frame z (units, toward the camera), NaN off the body.
        scale : float
            Low-res pixels per unit.
        center : ndarray of shape (2,), float64
            Low-res pixel ``(cx, cy)`` of the pelvis: pixel ``(col, row)`` shows the camera
            point ``X = (col - cx) / scale``, ``Y = (cy - row) / scale``.
        """
        return self._a["part_lowres"], self._a["depth_lowres"], self.lowres_scale, self.lowres_center

    # ------------------------------------------------------------------ arrays
    # (plain array properties are attached below the class: poses, prev_poses, ...)

    @property
    def descriptors(self) -> Mapping[str, np.ndarray]:
        """Feature name -> (E, ...) float32 descriptor array (``Feature.describe`` of each view)."""
        return self._descriptors

    @property
    def feature_configs(self) -> Mapping[str, Mapping[str, Any]]:
        """Feature name -> ``{"plugin", "params", "shape"}`` used at build time."""
        return MappingProxyType(self._manifest["features"])

    def chain(self, entry: int) -> np.ndarray:
        """Freeman chain code (K,) uint8 of one entry's rendered silhouette boundary."""
        e = int(_as_index(entry, self.n_entries, "entry"))
        o = self._a["chain_offsets"]
        return self._a["chain_codes"][o[e] : o[e + 1]]

    def contour_units(self, entry: int) -> np.ndarray:
        """Boundary pixels of one entry reconstructed from its chain code, in view units.

        Returns
        -------
        ndarray of shape (K, 2), float64
            Camera-frame ``(x, y)`` units (y up, pelvis at the origin), clockwise on screen
            from the topmost pixel.
        """
        from ._boundary import chain_to_contour

        e = int(_as_index(entry, self.n_entries, "entry"))
        px = chain_to_contour(self.chain(e), self._a["chain_start"][e]).astype(np.float64)
        s = float(self._a["view_scale"][e])
        c = self._a["view_center"][e].astype(np.float64)
        return np.stack([(px[:, 0] - c[0]) / s, (c[1] - px[:, 1]) / s], axis=-1)

    # ------------------------------------------------------------------ entries and poses
    def entry_pose(self, entries) -> np.ndarray:
        """Pose id of each entry: ``e // n_views`` (int64, same shape)."""
        return _as_index(entries, self.n_entries, "entries") // self.n_views

    def entry_view(self, entries) -> np.ndarray:
        """View (azimuth) index of each entry: ``e % n_views`` (int64, same shape)."""
        return _as_index(entries, self.n_entries, "entries") % self.n_views

    def entry_id(self, poses, views) -> np.ndarray:
        """Entry ids ``pose * n_views + view`` (broadcasting), int64."""
        p = _as_index(poses, self.n_poses, "poses")
        v = _as_index(views, self.n_views, "views")
        return p * self.n_views + v

    def entries_of(self, pose_ids) -> np.ndarray:
        """All entries (every view) of the given poses, ``(K * A,)`` int64, pose-major."""
        p = _as_index(pose_ids, self.n_poses, "pose_ids").ravel()
        return (p[:, None] * self.n_views + np.arange(self.n_views)).ravel()

    def joints_camera(self, entries, mirrored=None, *, previous: bool = False) -> np.ndarray:
        """Canonical joints of entries in their view's camera frame (units).

        The body-frame pose is rotated by the view azimuth (as :func:`to_camera`, vectorized
        over entries); where
        ``mirrored`` is True the mirror LOS-inverse (:func:`mirror_los`, section 2.3) is taken.

        Parameters
        ----------
        entries : array_like of shape (K,), int
        mirrored : array_like of shape (K,), bool, optional
            Default all False.
        previous : bool, keyword-only
            The entries' predecessors at the library fps (``prev_poses``) instead of their poses,
            seen from the same view and mirrored with them.

        Returns
        -------
        ndarray of shape (K, 20, 3), float64
            Camera frame: x right, y up, z toward the camera, pelvis at the origin (of ``poses``;
            a predecessor's pelvis is where that pose had it).
        """
        e = _as_index(entries, self.n_entries, "entries").ravel()
        mir = np.zeros(e.shape, bool) if mirrored is None else np.asarray(mirrored, dtype=bool).ravel()
        if mir.shape != e.shape:
            raise ValueError(f"mirrored must have shape {e.shape} like entries, got {mir.shape}")
        poses = np.asarray(self._a["prev_poses" if previous else "poses"][e // self.n_views], dtype=np.float64)
        # to_camera(points, a) = points @ rotation_y(a).T, for every entry's own azimuth at once
        rot = self._view_rotations()[e % self.n_views]
        out = np.einsum("kab,kjb->kja", rot, poses)
        if mir.any():
            out[mir] = mirror_los(out[mir])
        return out

    def _view_rotations(self) -> np.ndarray:
        """(A, 3, 3) float64: ``rotation_y`` of every view azimuth (cached)."""
        rot = self.__dict__.get("_rot")
        if rot is None:
            rot = self.__dict__["_rot"] = rotation_y(np.asarray(self._a["azimuths_deg"], dtype=np.float64)).reshape(-1, 3, 3)
        return rot

    def facing_camera(self, entries, mirrored=None) -> np.ndarray:
        """Pelvis facing of entries relative to the camera, degrees in [-180, 180).

        0 = facing the camera, 90 = facing image right (as :class:`PoseTrack`). A view at
        azimuth ``a`` faces ``a``; its mirror LOS-inverse faces ``180 - a``.

        Returns
        -------
        ndarray of shape (K,), float64
        """
        e = _as_index(entries, self.n_entries, "entries").ravel()
        a = np.asarray(self._a["azimuths_deg"], dtype=np.float64)[e % self.n_views]
        if mirrored is not None:
            mir = np.asarray(mirrored, dtype=bool).ravel()
            if mir.shape != e.shape:
                raise ValueError(f"mirrored must have shape {e.shape} like entries, got {mir.shape}")
            a = np.where(mir, 180.0 - a, a)
        return wrap_degrees(a)

    def neighbours(self, pose_ids, *, radius: float | None = None) -> np.ndarray:
        """Poses within ``radius`` (D_psi, eq 7) of any of ``pose_ids``, for local search.

        Parameters
        ----------
        pose_ids : array_like of int
        radius : float, keyword-only
            Strict bound ``D_psi < radius``; at most the library's :attr:`d_n` (default).

        Returns
        -------
        ndarray of shape (K,), int64
            Sorted unique pose ids, including the query poses themselves.
        """
        ids = np.unique(_as_index(pose_ids, self.n_poses, "pose_ids").ravel())
        r = self.d_n if radius is None else float(radius)
        if r > self.d_n + 1e-9:
            raise ValueError(
                f"radius {r} exceeds the library's neighbour-list radius d_n = {self.d_n}; "
                f"rebuild the library with a larger d_n"
            )
        indptr = self._a["nbr_indptr"]
        starts, ends = indptr[ids], indptr[ids + 1]
        lens = ends - starts
        total = int(lens.sum())
        if total == 0:
            return ids
        # positions of every neighbour of every query pose, without a Python loop
        seg_first = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
        pos = seg_first + np.arange(total)
        nb = self._a["nbr_indices"][pos]
        keep = self._a["nbr_dist"][pos] < r
        return np.union1d(ids, nb[keep].astype(np.int64))


def _array_property(name: str, doc: str) -> property:
    def get(self):
        return self._a[name]

    get.__name__ = name
    get.__doc__ = doc
    return property(get)


_ARRAY_DOCS = {
    "poses": "(P, 20, 3) float32: canonical joints of each pose, body frame, units.",
    "prev_poses": "(P, 20, 3) float32: each pose's predecessor at the library fps, in the pose's body frame.",
    "facing_deg": "(P,) float32: world pelvis facing of the source frame (degrees).",
    "clip_index": "(P,) int16: source clip of each pose (index into ``clip_names``).",
    "frame_index": "(P,) int32: frame of each pose in its clip resampled to the library fps.",
    "azimuths_deg": "(A,) float32: view azimuths (degrees).",
    "boundary_points": "(E, n, 2) float32: evenly spaced boundary points per entry, camera-frame units, y up, topmost first, clockwise on screen.",
    "chain_codes": "(C,) uint8: all entries' Freeman chain codes, concatenated (see ``chain``).",
    "chain_offsets": "(E + 1,) int64: entry e's chain code is ``chain_codes[o[e]:o[e + 1]]``.",
    "chain_start": "(E, 2) int32: first contour pixel (x, y) of each entry in its rendered view.",
    "view_scale": "(E,) float32: pixels per unit of each rendered view.",
    "view_center": "(E, 2) float32: pixel of the pelvis in each rendered view.",
    "nbr_indptr": "(P + 1,) int64: CSR row pointer of the neighbour lists.",
    "nbr_indices": "(N,) int32: neighbour pose ids (D_psi < d_n, eq 7).",
    "nbr_dist": "(N,) float32: D_psi of each neighbour pair (units).",
    "part_lowres": "(E, s, s) int8: body part id on the low-resolution grid, -1 off the body.",
    "depth_lowres": "(E, s, s) float16: camera-frame z (units, toward the camera) on the low-resolution grid, NaN off the body.",
}
assert set(_ARRAY_DOCS) == set(_BASE_SPECS)
for _name, _doc in _ARRAY_DOCS.items():
    setattr(PoseLibrary, _name, _array_property(_name, _doc))
del _name, _doc
