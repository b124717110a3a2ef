"""Tests of the pose-library format (recogpose_core._library) on small synthetic arrays."""

import json

import numpy as np
import pytest

from recogpose_core import LEFT_RIGHT_SWAP, LibraryError, mirror_los, rotation_y
from recogpose_core._library import (
    LIBRARY_FORMAT_VERSION,
    PoseLibrary,
    library_array_specs,
    write_library,
)


def _dpsi(a, b):
    return np.linalg.norm(a - b, axis=-1).max(axis=-1)


def synthetic_library(tmp_path, *, P=6, A=4, n=8, s=4, d_n=30.0, seed=0, name="lib"):
    rng = np.random.default_rng(seed)
    poses = rng.normal(scale=10.0, size=(P, 20, 3)).astype(np.float32)
    E = P * A
    lens = rng.integers(4, 9, size=E)
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    # brute-force neighbour CSR (excluding self)
    d = _dpsi(poses[:, None].astype(float), poses[None].astype(float))
    indptr, idx, dist = [0], [], []
    for p in range(P):
        q = np.flatnonzero((d[p] < d_n) & (np.arange(P) != p))
        idx.extend(q)
        dist.extend(d[p, q])
        indptr.append(len(idx))
    arrays = {
        "poses": poses,
        "prev_poses": poses + 0.5,
        "facing_deg": rng.uniform(-180, 180, P),
        "clip_index": np.zeros(P, np.int16),
        "frame_index": np.arange(P, dtype=np.int32) * 3,
        "azimuths_deg": np.arange(A) * (360.0 / A),
        "boundary_points": rng.normal(size=(E, n, 2)),
        "chain_codes": rng.integers(0, 8, size=offsets[-1]).astype(np.uint8),
        "chain_offsets": offsets,
        "chain_start": rng.integers(0, 50, size=(E, 2)),
        "view_scale": np.full(E, 2.0),
        "view_center": np.full((E, 2), 32.0),
        "desc_toy": rng.normal(size=(E, 3, 2)),
        "nbr_indptr": np.array(indptr, np.int64),
        "nbr_indices": np.array(idx, np.int32),
        "nbr_dist": np.array(dist, np.float32),
        "part_lowres": rng.integers(-1, 12, size=(E, s, s)).astype(np.int8),
        "depth_lowres": rng.normal(size=(E, s, s)).astype(np.float16),
    }
    manifest = {
        "features": {"toy": {"plugin": "toy", "params": {}, "shape": [3, 2]}},
        "params": {"d_l": 4.0, "d_n": d_n, "n_views": A, "fps": 60.0, "n_points": n},
        "clips": [{"name": "synthetic", "sha256": "0" * 64}],
        "cm_per_unit": 1.4,
        "lowres": {"size": s, "scale": 0.1, "center": [1.5, 1.5]},
    }
    path = write_library(tmp_path / name, arrays=arrays, manifest=manifest)
    return path, arrays


def test_round_trip_arrays_and_manifest(tmp_path):
    path, arrays = synthetic_library(tmp_path)
    lib = PoseLibrary.open(path)
    assert (lib.n_poses, lib.n_views, lib.n_entries, lib.n_points) == (6, 4, 24, 8)
    specs = library_array_specs({"toy": (3, 2)})
    for name, (_, dtype) in specs.items():
        got = lib.descriptors["toy"] if name == "desc_toy" else getattr(lib, name)
        assert got.dtype == np.dtype(dtype), name
        np.testing.assert_array_equal(got, np.asarray(arrays[name]).astype(dtype), err_msg=name)
    assert isinstance(lib.poses, np.memmap)
    assert not lib.poses.flags.writeable
    assert lib.cm_per_unit == 1.4 and lib.d_n == 30.0
    assert lib.manifest["format_version"] == LIBRARY_FORMAT_VERSION
    assert lib.manifest["counts"]["n_entries"] == 24
    np.testing.assert_array_equal(lib.chain(5), arrays["chain_codes"][arrays["chain_offsets"][5]:arrays["chain_offsets"][6]])
    # no staging directory is left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]
    # in-memory open gives the same data
    lib2 = PoseLibrary.open(path, mmap=False)
    np.testing.assert_array_equal(lib2.boundary_points, lib.boundary_points)


def test_entry_ids(tmp_path):
    lib = PoseLibrary.open(synthetic_library(tmp_path)[0])
    e = lib.entry_id([2, 5], [3, 1])
    assert e.tolist() == [11, 21]
    assert lib.entry_pose(e).tolist() == [2, 5] and lib.entry_view(e).tolist() == [3, 1]
    assert lib.entries_of([1]).tolist() == [4, 5, 6, 7]
    with pytest.raises(ValueError, match="out of range"):
        lib.entry_pose([24])


def test_neighbours_match_brute_force(tmp_path):
    path, arrays = synthetic_library(tmp_path, P=12, d_n=45.0, seed=3)
    lib = PoseLibrary.open(path)
    poses = arrays["poses"].astype(float)
    d = _dpsi(poses[:, None], poses[None])
    assert 0 < lib.nbr_indices.size < 12 * 11  # the radius actually discriminates
    for query in ([0], [3, 7], [1, 1, 2], list(range(12))):
        for radius in (None, 40.0, 30.0):
            r = 45.0 if radius is None else radius
            want = np.flatnonzero((d[query] < r).any(axis=0))
            got = lib.neighbours(query, radius=radius)
            np.testing.assert_array_equal(got, np.union1d(want, query))
    with pytest.raises(ValueError, match="exceeds the library's neighbour-list radius"):
        lib.neighbours([0], radius=50.0)


def test_joints_camera_and_mirror(tmp_path):
    path, arrays = synthetic_library(tmp_path)
    lib = PoseLibrary.open(path)
    entries = np.array([0, 5, 10, 23])
    mirrored = np.array([False, True, False, True])
    j = lib.joints_camera(entries, mirrored)
    assert j.shape == (4, 20, 3) and j.dtype == np.float64
    for k, e in enumerate(entries):
        p, v = divmod(int(e), 4)
        cam = arrays["poses"][p].astype(float) @ rotation_y(90.0 * v).T
        if mirrored[k]:
            cam = cam[list(LEFT_RIGHT_SWAP)] * np.array([1.0, 1.0, -1.0])
        np.testing.assert_allclose(j[k], cam, atol=1e-5)
    # mirroring twice is the identity; the mirror keeps x and y (same orthographic silhouette)
    np.testing.assert_allclose(mirror_los(j[1]), lib.joints_camera([5])[0], atol=1e-9)
    np.testing.assert_allclose(np.sort(j[1][:, :2], axis=0), np.sort(lib.joints_camera([5])[0][:, :2], axis=0))
    # facing: view a faces a, its mirror faces 180 - a
    np.testing.assert_allclose(lib.facing_camera(entries, mirrored), [0.0, 90.0, -180.0, -90.0])


def _rewrite_manifest(path, **changes):
    m = json.loads((path / "manifest.json").read_text())
    m.update(changes)
    (path / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("version,word", [(0, "older"), (LIBRARY_FORMAT_VERSION + 1, "newer")])
def test_wrong_format_version_refused(tmp_path, version, word):
    path, _ = synthetic_library(tmp_path)
    _rewrite_manifest(path, format_version=version)
    with pytest.raises(LibraryError) as info:
        PoseLibrary.open(path)
    msg = str(info.value)
    assert f"{word} format version {version}" in msg
    assert f"format version {LIBRARY_FORMAT_VERSION} only" in msg
    assert "recogpose library build" in msg


def test_corrupt_array_refused_naming_the_file(tmp_path):
    path, _ = synthetic_library(tmp_path)
    f = path / "boundary_points.npy"
    raw = bytearray(f.read_bytes())
    raw[-3] ^= 0x40  # flip one bit of the data
    f.write_bytes(bytes(raw))
    with pytest.raises(LibraryError, match=r"checksum mismatch in boundary_points\.npy.*recogpose library build"):
        PoseLibrary.open(path)
    PoseLibrary.open(path, verify=False)  # shapes are intact: opening without verification works


def test_missing_array_and_not_a_library(tmp_path):
    path, _ = synthetic_library(tmp_path)
    (path / "nbr_dist.npy").unlink()
    with pytest.raises(LibraryError, match=r"nbr_dist\.npy is missing"):
        PoseLibrary.open(path)
    with pytest.raises(LibraryError, match="does not exist"):
        PoseLibrary.open(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LibraryError, match="no manifest.json"):
        PoseLibrary.open(tmp_path / "empty")
    _rewrite_manifest(path, format="something-else")
    with pytest.raises(LibraryError, match="not a recogpose pose library"):
        PoseLibrary.open(path)


def test_writer_refuses_inconsistent_arrays_and_existing_output(tmp_path):
    path, arrays = synthetic_library(tmp_path)
    manifest = {"features": {"toy": {"plugin": "toy", "shape": [3, 2]}}, "params": {"d_n": 1.0, "fps": 60.0}, "clips": [],
                "cm_per_unit": 1.0, "lowres": {"size": 4, "scale": 1.0, "center": [1.5, 1.5]}}
    bad = dict(arrays, boundary_points=arrays["boundary_points"][:-1])
    with pytest.raises(ValueError, match="boundary_points has E=23"):
        write_library(tmp_path / "bad", arrays=bad, manifest=manifest)
    with pytest.raises(LibraryError, match="already exists"):
        write_library(path, arrays=arrays, manifest=manifest)
    write_library(path, arrays=arrays, manifest=dict(manifest, cm_per_unit=2.0), overwrite=True)
    assert PoseLibrary.open(path).cm_per_unit == 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]


# ----------------------------------------------------------------------------------------
# building (recogpose_core._library_build) with the real renderer and features
# ----------------------------------------------------------------------------------------
import dataclasses  # noqa: E402

from recogpose_core import Flow, Mask, Observation, extract_boundary, to_camera  # noqa: E402
from recogpose_core._data import bundled_clip_path  # noqa: E402
from recogpose_core._library_build import build_library, predecessor_in_body_frame, select_clip_poses  # noqa: E402
from recogpose_core._pose import cm_per_unit, normalize_pose, resample_clip, select_library_poses  # noqa: E402

N_VIEWS = 4
CHUNK = 3
RENDER_PARAMS = {"size": 64, "scale": 0.19}


def _renderer_class():
    try:
        from recogpose_plugins.render._raster import RasterRenderer

        return RasterRenderer
    except ImportError:  # before the raster renderer lands
        from recogpose_plugins.render._pyrender import PyrenderRenderer

        return PyrenderRenderer


def _features():
    from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle

    return {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer(), "flow_moments": FlowMoments()}


@pytest.fixture(scope="module")
def short_clip():
    from recogpose_plugins.motion import BvhSource

    clip = BvhSource().read(bundled_clip_path("walk_01"))
    n = 30  # 0.25 s at 120 Hz -> 15 frames at 60 Hz
    return dataclasses.replace(clip, positions=clip.positions[:n], rotations=clip.rotations[:n],
                               canonical=clip.canonical[:n])


def _build(clip, out, renderer=None, **kw):
    renderer = renderer or _renderer_class()(RENDER_PARAMS)
    return build_library([clip], renderer=renderer, features=_features(), out=out, n_views=N_VIEWS,
                         chunk_poses=CHUNK, n_points=40, progress=False, **kw)


@pytest.fixture(scope="module")
def built(tmp_path_factory, short_clip):
    out = tmp_path_factory.mktemp("built") / "lib"
    return _build(short_clip, out)


def _all_arrays(lib):
    return {k: np.asarray(v) for k, v in lib._a.items()}


def test_build_round_trip(built, short_clip):
    lib = PoseLibrary.open(built.path)
    res = resample_clip(short_clip, 60.0)
    body, facing = normalize_pose(res.canonical)
    frames = select_library_poses(body[1:], d_l=4.0) + 1
    assert lib.n_poses == frames.size >= 4 and lib.n_views == N_VIEWS
    np.testing.assert_array_equal(lib.frame_index, frames)
    np.testing.assert_allclose(lib.poses, body[frames], atol=1e-4)
    np.testing.assert_allclose(lib.facing_deg, facing[frames], atol=1e-3)
    np.testing.assert_allclose(lib.azimuths_deg, [0, 90, 180, 270])
    m = lib.manifest
    assert m["clips"][0]["n_selected"] == lib.n_poses and len(m["clips"][0]["sha256"]) == 64
    assert m["params"]["n_points"] == 40 and lib.n_points == 40
    assert m["features"]["turning_angle"]["shape"] == list(lib.descriptors["turning_angle"].shape[1:])
    assert m["cm_per_unit"] == pytest.approx(cm_per_unit([short_clip]))
    assert m["lowres"]["entries_exceeding_window"] == 0
    assert set(m["arrays"]) >= {"poses.npy", "desc_half_chamfer.npy", "depth_lowres.npy"}
    assert not (built.path.parent / "lib.partial").exists()

    # one entry re-rendered by hand matches what the library stored
    renderer, feats = _renderer_class()(RENDER_PARAMS), _features()
    e = 2 * N_VIEWS + 3
    p, v = divmod(e, N_VIEWS)
    view = renderer.render(lib.poses[p].astype(float), azimuth_deg=270.0, previous=lib.prev_poses[p].astype(float))
    b = extract_boundary(view.silhouette, n_points=40)
    units = np.stack([(b.points[:, 0] - view.center[0]) / view.scale,
                      (view.center[1] - b.points[:, 1]) / view.scale], -1)
    np.testing.assert_allclose(lib.boundary_points[e], units, atol=1e-4)
    np.testing.assert_array_equal(lib.chain(e), b.chain)
    np.testing.assert_array_equal(lib.chain_start[e], b.contour[0])
    # the contour rebuilt from the stored chain code is the boundary, in units
    np.testing.assert_allclose(lib.contour_units(e)[:, 0], (b.contour[:, 0] - view.center[0]) / view.scale, atol=1e-5)
    obs = Observation(index=e, mask=Mask(e, view.silhouette), boundary=b, flow=Flow(e, view.flow))
    for name, f in feats.items():
        np.testing.assert_allclose(lib.descriptors[name][e], f.describe(obs), atol=1e-5, err_msg=name)
    assert np.abs(lib.descriptors["flow_moments"]).sum() > 0  # the rendered flow is not empty
    # boundary points lie on the body: inside the joints' horizontal/vertical range
    cam = lib.joints_camera([e])[0]
    px = 1.0 / RENDER_PARAMS["scale"]  # one pixel, in units
    assert lib.boundary_points[e, :, 1].max() >= cam[:, 1].max() - px  # top of the head

    # low-res maps: part ids where the silhouette is, sampled at the grid's unit coordinates
    parts, depth, sc, c = lib.lowres_maps()
    rows, cols = np.nonzero(parts[e] >= 0)
    assert rows.size > 10
    u = np.rint(view.center[0] + view.scale * (cols - c[0]) / sc).astype(int)
    vv = np.rint(view.center[1] - view.scale * (c[1] - rows) / sc).astype(int)
    np.testing.assert_array_equal(parts[e][rows, cols], view.part_id[vv, u])
    np.testing.assert_allclose(depth[e][rows, cols], view.depth[vv, u], atol=0.1)
    assert np.isnan(depth[e][parts[e] < 0]).all()


def test_build_neighbour_lists(built):
    poses = np.asarray(built.poses, dtype=float)
    d = _dpsi(poses[:, None], poses[None])
    for p in range(built.n_poses):
        want = np.union1d(np.flatnonzero(d[p] < 12.0), [p])
        np.testing.assert_array_equal(built.neighbours([p]), want)
    np.testing.assert_allclose(built.nbr_dist, d[np.repeat(np.arange(built.n_poses), np.diff(built.nbr_indptr)),
                                                  built.nbr_indices], atol=1e-4)


def test_predecessor_in_body_frame(short_clip):
    res = resample_clip(short_clip, 60.0)
    world = res.canonical
    sel = select_clip_poses(short_clip, d_l=4.0, fps=60.0)
    t = sel.frames
    cpu = cm_per_unit([world])
    _, facing = normalize_pose(world)
    # back to world: rotation_y(facing_t) @ prev * cpu + pelvis_t is the world predecessor's pelvis
    back = to_camera(sel.prev_poses[:, 0], 0.0)  # (K, 3)
    from recogpose_core import rotation_y

    pel = np.einsum("kab,kb->ka", rotation_y(facing[t]), back) * cpu + world[t, 0]
    np.testing.assert_allclose(pel, world[t - 1, 0], atol=1e-6)
    # and its hip axis points the way the world predecessor's does
    hip = sel.prev_poses[:, 12] - sel.prev_poses[:, 16]
    hip_w = np.einsum("kab,kb->ka", rotation_y(facing[t]), hip)
    want = world[t - 1, 12] - world[t - 1, 16]
    cos = (hip_w[:, [0, 2]] * want[:, [0, 2]]).sum(-1) / (
        np.linalg.norm(hip_w[:, [0, 2]], axis=-1) * np.linalg.norm(want[:, [0, 2]], axis=-1))
    assert cos.min() > 0.999
    # a predecessor of a pose with itself is the pose
    same = predecessor_in_body_frame(sel.poses, sel.facing_deg, world[t, 0], sel.facing_deg, world[t, 0], cm_per_unit=cpu)
    np.testing.assert_allclose(same, sel.poses, atol=1e-9)


class _FailingRenderer:
    """Mixin: raises after ``budget`` rendered views (simulates a crash mid-build); counts the
    views, whether drawn by ``render`` or ``render_views`` (one calling the other counts once)."""

    budget = None
    calls = 0
    _inside = False

    def _count(self, n):
        if type(self)._inside:
            return False
        if self.budget is not None and type(self).calls + n > self.budget:
            raise RuntimeError("simulated crash")
        type(self).calls += n
        type(self)._inside = True
        return True

    def render(self, pose, *, azimuth_deg, previous=None):
        counted = self._count(1)
        try:
            return super().render(pose, azimuth_deg=azimuth_deg, previous=previous)
        finally:
            if counted:
                type(self)._inside = False

    def render_views(self, pose, azimuths, *, previous=None):  # a build renders a pose's views at once
        counted = self._count(len(azimuths))
        try:
            return super().render_views(pose, azimuths, previous=previous)
        finally:
            if counted:
                type(self)._inside = False


def test_interrupted_build_resumes_without_duplicates(tmp_path, built, short_clip):
    base = _renderer_class()
    Failing = type("Failing", (_FailingRenderer, base), {})
    per_chunk = CHUNK * N_VIEWS
    out = tmp_path / "lib"
    Failing.calls, Failing.budget = 0, 1 + 2 * per_chunk  # the shape probe + 2 chunks, then crash
    with pytest.raises(RuntimeError, match="simulated crash"):
        _build(short_clip, out, renderer=Failing(RENDER_PARAMS))
    chunks = sorted((tmp_path / "lib.partial" / "chunks").iterdir())
    assert [c.name for c in chunks] == ["chunk_000000.npz", "chunk_000001.npz"]
    assert not out.exists()
    with pytest.raises(LibraryError, match="unfinished build .* rerun the same build to resume"):
        PoseLibrary.open(out)

    Failing.calls, Failing.budget = 0, None
    lib = _build(short_clip, out, renderer=Failing(RENDER_PARAMS))
    n_chunks = -(-lib.n_poses // CHUNK)
    rendered = lib.n_entries - 2 * per_chunk  # only the missing chunks were rendered
    assert Failing.calls == rendered
    assert lib.manifest["build_report"]["chunks_reused"] == 2
    assert lib.manifest["build_report"]["chunks_total"] == n_chunks
    assert not (tmp_path / "lib.partial").exists()
    ref, got = _all_arrays(built), _all_arrays(lib)
    assert ref.keys() == got.keys()
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert lib.manifest["arrays"] == built.manifest["arrays"]  # byte-identical files


def test_build_refuses_existing_output_and_clipped_views(tmp_path, built, short_clip):
    with pytest.raises(LibraryError, match="already exists"):
        _build(short_clip, built.path)
    with pytest.raises(LibraryError, match="touches the edge.*lower the renderer's `scale`"):
        _build(short_clip, tmp_path / "clipped", renderer=_renderer_class()(size=64, scale=1.5))
    from recogpose_core import ConfigError

    r = _renderer_class()(RENDER_PARAMS)
    with pytest.raises(ConfigError, match="must use letters"):
        build_library([short_clip], renderer=r, features={"a/b": _features()["turning_angle"]}, out=tmp_path / "x")
    with pytest.raises(ConfigError, match="not a Feature"):
        build_library([short_clip], renderer=r, features={"f": object()}, out=tmp_path / "x")
    with pytest.raises(ConfigError, match="MotionClip"):
        build_library(["walk_01.bvh"], renderer=r, features=_features(), out=tmp_path / "x")
    with pytest.raises(ConfigError, match="invalid n_views"):
        build_library([short_clip], renderer=r, features=_features(), out=tmp_path / "x", n_views=0)
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.partial").exists()


def test_build_with_two_workers_matches_one(tmp_path, built, short_clip):
    lib = _build(short_clip, tmp_path / "lib2", workers=2)
    assert lib.manifest["build_report"]["workers"] == 2
    ref, got = _all_arrays(built), _all_arrays(lib)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)


def test_resume_recomputes_a_truncated_chunk(tmp_path, built, short_clip):
    base = _renderer_class()
    Failing = type("Failing", (_FailingRenderer, base), {})
    per_chunk = CHUNK * N_VIEWS
    out = tmp_path / "lib"
    Failing.calls, Failing.budget = 0, 1 + 2 * per_chunk
    with pytest.raises(RuntimeError):
        _build(short_clip, out, renderer=Failing(RENDER_PARAMS))
    chunk = tmp_path / "lib.partial" / "chunks" / "chunk_000001.npz"
    chunk.write_bytes(chunk.read_bytes()[:100])  # as if the disk filled up mid-write
    Failing.calls, Failing.budget = 0, None
    lib = _build(short_clip, out, renderer=Failing(RENDER_PARAMS))
    assert lib.manifest["build_report"]["chunks_reused"] == 1
    assert Failing.calls == lib.n_entries - per_chunk
    for k, v in _all_arrays(built).items():
        np.testing.assert_array_equal(_all_arrays(lib)[k], v, err_msg=k)
