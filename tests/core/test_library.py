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
        "build": {"d_l": 4.0, "d_n": d_n, "n_views": A, "fps": 60.0, "n_points": n},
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
    manifest = {"features": {"toy": {"shape": [3, 2]}}, "build": {"d_n": 1.0}, "clips": [],
                "cm_per_unit": 1.0, "lowres": {"size": 4, "scale": 1.0, "center": [1.5, 1.5]}}
    bad = dict(arrays, boundary_points=arrays["boundary_points"][:-1])
    with pytest.raises(ValueError, match="boundary_points has E=23"):
        write_library(tmp_path / "bad", arrays=bad, manifest=manifest)
    with pytest.raises(LibraryError, match="already exists"):
        write_library(path, arrays=arrays, manifest=manifest)
    write_library(path, arrays=arrays, manifest=dict(manifest, cm_per_unit=2.0), overwrite=True)
    assert PoseLibrary.open(path).cm_per_unit == 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]
