"""The two bundled mocap sources: clip naming, and the canonical joints of every bundled ASF
subject checked against the ASF bone definitions (docs/motion.md)."""

from __future__ import annotations

import numpy as np
import pytest

import recogpose_core as rc
import recogpose_core._data as data
from recogpose_core import InputError
from recogpose_plugins.motion import AsfAmcSource
from recogpose_plugins.motion._asf_amc import parse_asf

# ------------------------------------------------------------------ naming


def _fake_mocap(tmp_path, monkeypatch):
    mocap = tmp_path / "mocap"
    asf = mocap / "cmu_asfamc"
    asf.mkdir(parents=True)
    for name in ("walk_01.bvh", "run_01.bvh"):
        (mocap / name).write_text("HIERARCHY\n")
    for name in ("07.asf", "07_01.amc", "07_02.amc", "127_03.amc", "127.asf"):
        (asf / name).write_text(":version 1.10\n")
    monkeypatch.setattr(data, "MOCAP_DIR", mocap)
    monkeypatch.setattr(data, "ASF_AMC_DIR", asf)
    return mocap, asf


def test_bundled_names_of_both_sources(tmp_path, monkeypatch):
    mocap, asf = _fake_mocap(tmp_path, monkeypatch)
    assert data.list_bundled_clips(source="bvh") == ("run_01", "walk_01")
    assert data.list_bundled_clips(source="asf_amc") == ("cmu_07_01", "cmu_07_02", "cmu_127_03")
    assert data.list_bundled_clips() == ("run_01", "walk_01", "cmu_07_01", "cmu_07_02", "cmu_127_03")
    assert data.bundled_clip_path("bundled:cmu_07_02") == asf / "07_02.amc"
    assert data.bundled_clip_path("cmu_127_03.amc") == asf / "127_03.amc"
    assert data.bundled_clip_path("walk_01.bvh") == mocap / "walk_01.bvh"
    with pytest.raises(ValueError, match="source must be one of bvh, asf_amc"):
        data.list_bundled_clips(source="c3d")


@pytest.mark.parametrize("name", ["cmu_07", "cmu_07_03", "07_01", "cmu_07_01.bvh", "walk_01.amc",
                                  "cmu_asfamc/07_01", "../cmu_07_01", "cmu_"])
def test_unknown_bundled_name_lists_the_available(tmp_path, monkeypatch, name):
    _fake_mocap(tmp_path, monkeypatch)
    with pytest.raises(InputError, match=r"no bundled clip .*available: run_01, walk_01, cmu_07_01, cmu_07_02"):
        data.bundled_clip_path(name)


def test_bundled_asf_clips_read_with_their_subject_skeleton():
    names = rc.list_bundled_clips(source="asf_amc")
    subjects = {n.split("_")[1] for n in names}
    assert len(subjects) >= 4 and all(n.startswith("cmu_") for n in names)
    clip = AsfAmcSource().read(rc.bundled_clip_path("bundled:cmu_09_01"))
    assert clip.fps == 120.0 and len(clip) == 148 and clip.source.endswith("09.asf)")


def test_commands_accept_bundled_asf_clips():
    from recogpose_registry._cmd_library import resolve_clip
    from recogpose_registry._cmd_synth import read_motion
    from recogpose_registry._config import load_preset

    assert resolve_clip("bundled:cmu_07_01") == rc.ASF_AMC_DIR / "07_01.amc"
    assert len(read_motion("bundled:cmu_02_03")) == 173
    default, bvh = load_preset("recogpose").model_dump(), load_preset("recogpose-bvh").model_dump()
    clips = default["library"].pop("clips")
    assert set(clips) < {f"bundled:{n}" for n in rc.list_bundled_clips(source="asf_amc")}
    assert {c.split("_")[1] for c in clips} == {"02", "05", "07", "09", "127"}
    assert default["library"].pop("skeleton") == "cmu_asf"
    assert bvh["library"].pop("clips") == load_preset("howe2008").library.clips
    assert bvh["library"].pop("skeleton") == "cmu_bvh"
    for key, asf_value, bvh_value in (("pelvis_row", 0.40, 0.35), ("scale", 0.42, 0.44)):  # the ASF body is taller
        assert (default["library"]["renderer"].pop(key), bvh["library"]["renderer"].pop(key)) == (asf_value, bvh_value)
    assert bvh == default  # the BVH preset changes the library clips, skeleton and view only


def test_library_build_from_a_bundled_asf_clip(tmp_path):
    from recogpose_registry.cli import main

    cfg = tmp_path / "asf.toml"
    cfg.write_text('extends = "demo"\n[library]\nclips = ["bundled:cmu_09_02"]\nd_l = 12.0\nn_views = 2\n')
    assert main(["library", "build", "--config", str(cfg), "--out", str(tmp_path / "lib"), "--quiet"]) == 0
    lib = rc.PoseLibrary.open(tmp_path / "lib")
    assert lib.clip_names == ("09_02",) and lib.n_poses > 0 and lib.n_views == 2


# ------------------------------------------------------------------ joint check

_TORSO = ("lowerback", "upperback", "thorax")
_ARM = ("{s}clavicle", "{s}humerus", "{s}radius", "{s}wrist", "{s}hand", "{s}fingers")
_LEG = ("{s}hipjoint", "{s}femur", "{s}tibia", "{s}foot", "{s}toes")

# canonical joint -> the chain of ASF bones from the root whose end it is (docs/motion.md):
# the base of the neck is the end of the thorax bone, the wrist the end of the forearm
# (lradius + lwrist, the bone that carries the forearm twist), the shoulder the end of the
# clavicle, and so on.
ASF_CHAINS: dict[str, tuple[str, ...]] = {
    "pelvis": (),
    "thorax": _TORSO,
    "neck": _TORSO + ("lowerneck",),
    "head": _TORSO + ("lowerneck", "upperneck", "head"),
}
for _s in ("l", "r"):
    for _joint, _n in (("shoulder", 2), ("elbow", 3), ("wrist", 5), ("hand", 7)):
        ASF_CHAINS[f"{_s}_{_joint}"] = _TORSO + tuple(b.format(s=_s) for b in _ARM[:_n - 1])
    for _joint, _n in (("hip", 1), ("knee", 2), ("ankle", 3), ("toe", 5)):
        ASF_CHAINS[f"{_s}_{_joint}"] = tuple(b.format(s=_s) for b in _LEG[:_n])


def _asf_subjects():
    return sorted(p.stem for p in rc.ASF_AMC_DIR.glob("*.asf"))


def test_every_canonical_joint_has_an_asf_chain():
    assert set(ASF_CHAINS) == set(rc.CANONICAL_JOINTS)


@pytest.mark.parametrize("subject", _asf_subjects())
def test_canonical_joints_sit_where_the_asf_bones_put_them(subject):
    path = rc.ASF_AMC_DIR / f"{subject}.asf"
    skel = parse_asf(path.read_text(), where=path.name)
    scale = 2.54 / skel.length_unit
    bones = {b.name: b for b in skel.bones}
    parent = {b.name: (skel.bones[p].name if p >= 0 else "root") for b, p in zip(skel.bones, skel.parents)}
    rest = AsfAmcSource().read(path).canonical[0]
    pelvis = rest[rc.joint_index("pelvis")]
    np.testing.assert_allclose(pelvis, skel.root_position * scale, atol=1e-9)
    for joint, chain in ASF_CHAINS.items():
        # the chain follows the ASF hierarchy from the root
        assert [parent[b] for b in chain] == ["root", *chain][:len(chain)], (joint, chain)
        # at rest every dof is zero, so each bone adds length * direction (world axes)
        want = pelvis + scale * sum((bones[b].length * bones[b].direction for b in chain), np.zeros(3))
        np.testing.assert_allclose(rest[rc.joint_index(joint)], want, atol=1e-9, err_msg=joint)
    # the base of the neck: lowerback + upperback + thorax (near collinear, straight up)
    torso = np.linalg.norm(rest[rc.joint_index("thorax")] - pelvis)
    summed = scale * sum(bones[b].length for b in _TORSO)
    assert 0.98 * summed <= torso <= summed and 30.0 < torso < 40.0
    forearm = np.linalg.norm(rest[rc.joint_index("l_wrist")] - rest[rc.joint_index("l_elbow")])
    np.testing.assert_allclose(forearm, scale * (bones["lradius"].length + bones["lwrist"].length))


def test_bvh_skeleton_has_the_short_torso():
    from recogpose_plugins.motion import BvhSource

    # DMGNN conversion: the thorax bone has zero length, the neck base is 23.3 cm above the hips
    c = BvhSource().read(rc.bundled_clip_path("walk_01")).canonical
    torso = np.linalg.norm(c[:, rc.joint_index("thorax")] - c[:, rc.joint_index("pelvis")], axis=-1)
    assert (np.abs(torso - 23.28) < 0.05).all()
