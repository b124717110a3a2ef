"""Track file (JSON) round trip and readable errors (docs/formats.md, "Track file")."""

import json

import numpy as np
import pytest

from recogpose_core import HUMANEVA_JOINTS, InputError, PoseTrack, read_track, write_track


def _track(n=5, seed=0):
    rng = np.random.default_rng(seed)
    valid = np.ones(n, bool)
    valid[2] = False
    j3 = rng.normal(0, 30, size=(n, 15, 3))
    j3[:, 0] = 0.0
    j2 = rng.uniform(0, 600, size=(n, 15, 2))
    facing = rng.uniform(-180, 180, n)
    j3[~valid], j2[~valid], facing[~valid] = np.nan, np.nan, np.nan
    return PoseTrack(fps=60.0, frame_index=np.arange(10, 10 + n), valid=valid, joints_3d=j3, joints_2d=j2,
                     facing_deg=facing, diagnostics={"pool_size": np.arange(n, dtype=float)})


def test_round_trip(tmp_path):
    t = _track()
    p = tmp_path / "track.json"
    write_track(p, t, extra={"config": {"segmenter": {"plugin": "howe_graphcut"}}})
    r = read_track(p)
    assert r.fps == t.fps
    assert np.array_equal(r.frame_index, t.frame_index)
    assert np.array_equal(r.valid, t.valid)
    np.testing.assert_array_equal(r.joints_3d, t.joints_3d)   # JSON floats round-trip exactly
    np.testing.assert_array_equal(r.joints_2d, t.joints_2d)
    np.testing.assert_array_equal(r.facing_deg, t.facing_deg)
    np.testing.assert_array_equal(r.diagnostics["pool_size"], t.diagnostics["pool_size"])
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temporary file


def test_readable_with_plain_json(tmp_path):
    p = tmp_path / "track.json"
    write_track(p, _track())
    doc = json.loads(p.read_text())
    assert doc["format"] == "recogpose-track" and doc["version"] == 1
    assert doc["joint_names"] == list(HUMANEVA_JOINTS) and doc["fps"] == 60.0
    f0, f2 = doc["frames"][0], doc["frames"][2]
    assert f0["index"] == 10 and f0["valid"] is True
    assert np.asarray(f0["joints_3d"]).shape == (15, 3) and np.asarray(f0["joints_2d"]).shape == (15, 2)
    assert isinstance(f0["facing_deg"], float)
    assert f2 == {"index": 12, "valid": False, "joints_3d": None, "joints_2d": None, "facing_deg": None}
    assert doc["extra"]["diagnostics"]["pool_size"] == [0.0, 1.0, 2.0, 3.0, 4.0]


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="other"), "not a recogpose track file"),
    (lambda d: d.update(version=2), "version 2"),
    (lambda d: d.update(joint_names=d["joint_names"][::-1]), "joint_names"),
    (lambda d: d.update(fps=-1), "fps"),
    (lambda d: d.update(frames={}), "frames"),
    (lambda d: d["frames"][1].pop("index"), r"frames\[1\]"),
    (lambda d: d["frames"][1].update(valid="yes"), r"frames\[1\]: \"valid\""),
    (lambda d: d["frames"][3].update(joints_3d=[[0, 0]] * 15), r"frames\[3\].joints_3d must be a 15x3"),
    (lambda d: d["frames"][3].update(joints_3d="abc"), r"frames\[3\].joints_3d"),
    (lambda d: d["frames"][3].update(index=0), "strictly increasing"),
])
def test_malformed_files_give_input_error(tmp_path, mutate, message):
    p = tmp_path / "track.json"
    write_track(p, _track())
    doc = json.loads(p.read_text())
    mutate(doc)
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=message):
        read_track(p)


def test_missing_and_not_json(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_track(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_track(tmp_path / "bad.json")
    with pytest.raises(InputError, match="directory"):
        write_track(tmp_path / "no" / "track.json", _track())


def test_readable_by_another_process_without_recogpose(tmp_path):
    import subprocess
    import sys

    p = tmp_path / "track.json"
    write_track(p, _track())
    code = ("import json, sys; d = json.load(open(sys.argv[1])); "
            "v = [f for f in d['frames'] if f['valid']]; "
            "assert not [m for m in sys.modules if m.startswith('recogpose')]; "
            "print(len(d['frames']), len(v), len(v[0]['joints_3d']), d['joint_names'][0])")
    out = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["5", "4", "15", "pelvis"]
