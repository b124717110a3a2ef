"""Tests of the motion readers: BVH (cross-checked against pybvh) and ASF/AMC."""

from __future__ import annotations

import numpy as np
import pybvh  # independent third-party BVH parser with its own FK (test extra)
import pytest
from scipy.spatial.transform import Rotation

import recogpose_core as rc
from recogpose_core import CANONICAL_JOINTS, ConfigError, InputError
from recogpose_plugins.motion import AsfAmcSource, BvhSource, register_stage_classes
from recogpose_plugins.motion._asf_amc import parse_asf, read_asf_amc
from recogpose_plugins.motion._bvh import parse_bvh, read_bvh


# ---------------------------------------------------------------- helpers

def _bvh_text(hierarchy: str, frames: list[list[float]], frame_time: float = 0.0083333) -> str:
    lines = ["HIERARCHY", hierarchy.strip("\n"), "MOTION", f"Frames: {len(frames)}",
             f"Frame Time: {frame_time}"]
    lines += [" ".join(repr(float(v)) for v in row) for row in frames]
    return "\n".join(lines) + "\n"


CHAIN = """
ROOT hips
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT a
  {
    OFFSET 0 10 0
    CHANNELS %s
    JOINT b
    {
      OFFSET 5 0 0
      CHANNELS 4 Yrotation Xposition Yposition Zposition
      End Site
      {
        OFFSET 0 0 7
      }
    }
  }
}
"""


def _expected_chain(root, a_order, a_angles, b_rot_y, b_pos):
    """Independent FK of CHAIN with scipy rotations (intrinsic = BVH channel order)."""
    r_root = Rotation.from_euler("ZXY", root[3:], degrees=True).as_matrix()
    p_root = np.array([1, 2, 3]) + root[:3]
    r_a = Rotation.from_euler(a_order.upper(), a_angles, degrees=True).as_matrix() if a_order else np.eye(3)
    p_a = p_root + r_root @ [0, 10, 0]
    g_a = r_root @ r_a
    p_b = p_a + g_a @ (np.array([5, 0, 0]) + b_pos)
    g_b = g_a @ Rotation.from_euler("Y", b_rot_y, degrees=True).as_matrix()
    p_end = p_b + g_b @ [0, 0, 7]
    return np.stack([p_root, p_a, p_b, p_end])


# ---------------------------------------------------------------- cross-check

@pytest.mark.parametrize("clip", ["walk_02", "run_01"])
def test_fk_matches_pybvh_on_bundled_clip(clip):
    path = rc.bundled_clip_path(clip)
    ref = pybvh.read_bvh_file(path)
    ref_pos = ref.node_positions()  # (F, nodes incl. End Sites, 3), pybvh's own FK
    data = parse_bvh(path.read_text(), where=path.name)
    ours, _ = data.forward_kinematics()
    names = [n[:-4] if n.endswith("/end") else n for n in data.names]
    idx = [ref.node_index["EndSite" + n if e else n] for n, e in zip(names, data.is_end)]
    assert ours.shape == ref_pos.shape
    scale = np.abs(ref_pos).max()
    np.testing.assert_allclose(ours, ref_pos[:, idx], rtol=0, atol=1e-6 * scale)
    clip_obj = BvhSource().read(path)
    np.testing.assert_allclose(clip_obj.positions, ref_pos[:, [ref.node_index[n] for n in clip_obj.joint_names]],
                               rtol=0, atol=1e-6 * scale)


_BRANCHED = """
ROOT hips
{{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition {0}
  JOINT a
  {{
    OFFSET 0 10 2
    CHANNELS 3 {1}
    JOINT b
    {{
      OFFSET 5 1 0
      CHANNELS 3 {2}
      End Site
      {{
        OFFSET 0 0 7
      }}
    }}
  }}
  JOINT c
  {{
    OFFSET -4 -1 0
    CHANNELS 3 {3}
    End Site
    {{
      OFFSET 0 -9 1
    }}
  }}
}}
"""


@pytest.mark.parametrize("seed", range(4))
def test_rotation_orders_match_pybvh(tmp_path, seed):
    # random rotation orders on every joint and large angles, against pybvh's FK; pybvh
    # takes root position channels as absolute (our position_channels="replace")
    rng = np.random.default_rng(seed)
    perms = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    orders = [" ".join(f"{c}rotation" for c in perms[k]) for k in rng.integers(0, 6, 4)]
    path = tmp_path / "branched.bvh"
    path.write_text(_bvh_text(_BRANCHED.format(*orders), rng.uniform(-170, 170, (6, 15)).tolist()))
    ref = pybvh.read_bvh_file(path).node_positions()
    data = parse_bvh(path.read_text())
    ours, _ = data.forward_kinematics(position_channels="replace")
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
    added, _ = data.forward_kinematics()  # default: the root OFFSET (1, 2, 3) adds
    np.testing.assert_allclose(added, ref + [1.0, 2.0, 3.0], rtol=0, atol=1e-9)


def test_bundled_clip_canonical_mapping():
    clip = BvhSource().read(rc.bundled_clip_path("walk_01"))
    assert clip.fps == 120.0 and len(clip) == 343 and clip.positions.shape == (343, 27, 3)
    data = parse_bvh(rc.bundled_clip_path("walk_01").read_text())
    pos, _ = data.forward_kinematics()
    want = {"pelvis": "hips", "thorax": "lowerneck", "neck": "upperneck", "head": "head/end",
            "l_shoulder": "lhumerus", "r_elbow": "rradius", "l_wrist": "lhand",
            "l_hand": "lfingers/end", "r_hip": "rfemur", "l_knee": "ltibia", "r_ankle": "rfoot",
            "l_toe": "ltoes/end"}
    for cname, node in want.items():
        np.testing.assert_array_equal(clip.canonical[:, rc.joint_index(cname)], pos[:, data.names.index(node)])
    # y up, subject walks along +z, head above the pelvis, +x is the subject's left
    c = clip.canonical
    assert (c[:, rc.joint_index("head"), 1] > c[:, 0, 1] + 30).all()
    assert c[-1, 0, 2] - c[0, 0, 2] > 200
    assert np.median(c[:, rc.joint_index("l_hip"), 0] - c[:, rc.joint_index("r_hip"), 0]) > 10
    # local rotations are rotations
    r = clip.rotations.reshape(-1, 3, 3)
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)


# ---------------------------------------------------------------- parsing edge cases

@pytest.mark.parametrize("order", ["Xrotation Yrotation Zrotation", "Yrotation Zrotation Xrotation",
                                   "Zrotation Yrotation", "Xrotation", ""])
def test_channel_orders_subsets_position_channels_end_site(tmp_path, order):
    axes = "".join(c[0].lower() for c in order.split())
    hier = CHAIN % (f"{len(axes)} {order}" if axes else "0")
    rng = np.random.default_rng(len(axes))
    rows, expect = [], []
    for _ in range(3):
        root = rng.uniform(-90, 90, 6)
        a = rng.uniform(-90, 90, len(axes))
        by, bp = rng.uniform(-90, 90), rng.uniform(-3, 3, 3)
        rows.append(list(root) + list(a) + [by] + list(bp))
        expect.append(_expected_chain(root, axes, a, by, bp))
    p = tmp_path / "chain.bvh"
    p.write_text(_bvh_text(hier, rows))
    clip = read_bvh(p, joint_map={n: "hips" for n in CANONICAL_JOINTS})
    data = parse_bvh(p.read_text())
    assert data.names == ("hips", "a", "b", "b/end") and data.is_end == (False, False, False, True)
    pos, _ = data.forward_kinematics()
    np.testing.assert_allclose(pos, np.array(expect), atol=1e-9)
    np.testing.assert_allclose(clip.positions, np.array(expect)[:, :3], atol=1e-9)
    assert clip.joint_names == ("hips", "a", "b") and clip.parents == (-1, 0, 1)


def test_rest_pose_and_cm_per_unit(tmp_path):
    p = tmp_path / "chain.bvh"
    p.write_text(_bvh_text(CHAIN % "1 Yrotation", [[0.0] * 11]))
    clip = read_bvh(p, joint_map={n: "b/end" for n in CANONICAL_JOINTS}, cm_per_unit=2.54)
    np.testing.assert_allclose(clip.canonical[0, 0], np.array([6, 12, 10]) * 2.54)


def test_braces_on_joint_lines_and_names_with_spaces(tmp_path):
    text = ("HIERARCHY\nROOT my root {\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
            " End Site { OFFSET 0 1 0 }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n1 2 3\n4 5 6\n")
    d = parse_bvh(text)
    assert d.names == ("my root", "my root/end") and d.frame_time == 0.5
    pos, _ = d.forward_kinematics()
    np.testing.assert_allclose(pos[1], [[4, 5, 6], [4, 6, 6]])


def test_two_end_sites_under_one_joint():
    text = ("HIERARCHY\nROOT r\n{\n OFFSET 0 0 0\n CHANNELS 1 Yrotation\n"
            " End Site\n {\n OFFSET 1 0 0\n }\n End Site\n {\n OFFSET 0 0 2\n }\n}\n"
            "MOTION\nFrames: 1\nFrame Time: 0.01\n90\n")
    d = parse_bvh(text)
    assert d.names == ("r", "r/end", "r/end2")
    pos, _ = d.forward_kinematics()
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 0, -1], [2, 0, 0]], atol=1e-12)


@pytest.mark.parametrize("mutate, line, fragment", [
    (lambda t: t.replace("OFFSET 0 10 0", "OFSET 0 10 0"), 8, "expected 'OFFSET x y z', got 'OFSET 0 10 0'"),
    (lambda t: t.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), 8, "expected 'OFFSET x y z'"),
    (lambda t: t.replace("CHANNELS 1 Yrotation", "CHANNELS 1 Wrotation"), 9, "channel names"),
    (lambda t: t.replace("CHANNELS 1 Yrotation", "CHANNELS x Yrotation"), 9, "integer n"),
    (lambda t: t.replace("JOINT b", "JIONT b"), 10, "'JOINT name', 'End Site' or '}'"),
    (lambda t: t.replace("Frames: 2", "Frames: 3"), 25, "'Frames: 3' but the file has 2 frame lines"),
    (lambda t: t.replace("Frame Time: 0.0083333", "FrameTime 0.008"), 23, "expected 'Frame Time: seconds'"),
    (lambda t: t.rstrip("\n") + " 7.0\n", 25, "expected 11 channel values (the CHANNELS of the hierarchy), got 12"),
    (lambda t: t.replace("\n0.0 1.0", "\n0.0 abc", 1), 25, "expected 11 numbers"),
    (lambda t: t.replace("HIERARCHY", "HIERARCY"), 1, "expected 'HIERARCHY'"),
    (lambda t: t.split("MOTION")[0], 20, "expected 'MOTION'"),
])
def test_malformed_bvh_gives_line_numbers(tmp_path, mutate, line, fragment):
    text = _bvh_text(CHAIN % "1 Yrotation", [[0.0] * 10 + [1.0], [0.0, 1.0] + [0.0] * 9])
    p = tmp_path / "walk.bvh"
    p.write_text(mutate(text))
    with pytest.raises(InputError) as exc:
        BvhSource().read(p)
    msg = str(exc.value)
    assert msg.startswith(f"walk.bvh:{line}: "), msg
    assert fragment in msg, msg


def test_empty_and_binary_files(tmp_path):
    (tmp_path / "empty.bvh").write_text("")
    with pytest.raises(InputError, match=r"^empty.bvh:1: expected 'HIERARCHY' .*got 'end of file'"):
        BvhSource().read(tmp_path / "empty.bvh")
    (tmp_path / "noise.bvh").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match=r"^noise.bvh:1: expected 'HIERARCHY'"):
        BvhSource().read(tmp_path / "noise.bvh")


def test_missing_canonical_joints_message_and_joint_map_fix(tmp_path):
    p = tmp_path / "chain.bvh"
    p.write_text(_bvh_text(CHAIN % "1 Yrotation", [[0.0] * 11]))
    with pytest.raises(InputError) as exc:
        BvhSource().read(p)
    msg = str(exc.value)
    assert "chain.bvh: cannot map 19 canonical joint(s)" in msg
    assert "thorax <- lowerneck | thorax/end | thorax" in msg and "joint_map" in msg
    assert "The file's joints are: hips, a, b." in msg
    clip = BvhSource(joint_map={n: "a" for n in CANONICAL_JOINTS}).read(p)
    np.testing.assert_allclose(clip.canonical[0], np.broadcast_to([1, 12, 3], (20, 3)))
    assert clip.canonical.shape == (1, 20, 3)


def test_missing_file_and_bad_params(tmp_path):
    with pytest.raises(InputError, match="no such mocap file"):
        BvhSource().read(tmp_path / "nope.bvh")
    with pytest.raises(ConfigError, match="unknown canonical joint"):
        BvhSource(joint_map={"elbow": "lradius"})
    with pytest.raises(ConfigError, match="unknown canonical joint"):
        read_bvh(rc.bundled_clip_path("run_01"), joint_map={"elbow": "lradius"})
    with pytest.raises(ConfigError, match="cm_per_unit"):
        BvhSource(cm_per_unit=0)
    with pytest.raises(ConfigError, match="naming"):
        BvhSource(naming="vicon")


def _mixamo_bvh() -> str:
    out = []

    def joint(name, off, kids, depth, kw="JOINT"):
        ind = "  " * depth
        out.append(f"{ind}{kw} mixamorig:{name}\n{ind}{{\n{ind}  OFFSET {off[0]} {off[1]} {off[2]}")
        out.append(f"{ind}  CHANNELS 3 Zrotation Xrotation Yrotation")
        for k in kids:
            k(depth + 1)
        if not kids:
            out.append(f"{ind}  End Site\n{ind}  {{\n{ind}    OFFSET 0 5 0\n{ind}  }}")
        out.append(f"{ind}}}")

    def j(name, off, *kids):
        return lambda d: joint(name, off, kids, d)

    side = lambda s, x: [  # noqa: E731
        j(f"{s}UpLeg", (x, -5, 0), j(f"{s}Leg", (0, -40, 0), j(f"{s}Foot", (0, -40, 0), j(f"{s}ToeBase", (0, -5, 10))))),
    ]
    arm = lambda s, x: j(f"{s}Shoulder", (x / 4, 10, 0), j(f"{s}Arm", (x, 0, 0), j(f"{s}ForeArm", (2 * x, 0, 0),  # noqa: E731
                         j(f"{s}Hand", (2 * x, 0, 0), j(f"{s}HandMiddle1", (x / 2, 0, 0))))))
    spine = j("Spine", (0, 10, 0), j("Spine1", (0, 10, 0), j("Spine2", (0, 10, 0),
              j("Neck", (0, 10, 0), j("Head", (0, 8, 0))), arm("Left", 10), arm("Right", -10))))
    out.append("HIERARCHY")
    out.append("ROOT mixamorig:Hips\n{\n  OFFSET 0 100 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
    for k in side("Left", 10) + side("Right", -10) + [spine]:
        k(1)
    out.append("}")
    n = "\n".join(out).count("CHANNELS 3") * 3 + 6
    out.append(f"MOTION\nFrames: 1\nFrame Time: 0.033333\n{' '.join(['0'] * n)}\n")
    return "\n".join(out)


def test_mixamo_naming_auto(tmp_path):
    p = tmp_path / "mixamo.bvh"
    p.write_text(_mixamo_bvh())
    clip = BvhSource().read(p)
    c = clip.canonical[0]
    assert clip.fps == 30.0
    np.testing.assert_allclose(c[rc.joint_index("pelvis")], [0, 100, 0])
    np.testing.assert_allclose(c[rc.joint_index("l_hip")], [10, 95, 0])
    np.testing.assert_allclose(c[rc.joint_index("r_toe")], [-10, 15, 10])  # ToeBase End Site
    np.testing.assert_allclose(c[rc.joint_index("head")], [0, 153, 0])  # Head End Site
    np.testing.assert_allclose(c[rc.joint_index("l_hand")], [57.5, 140, 0])  # HandMiddle1
    with pytest.raises(InputError, match="'cmu' naming"):
        BvhSource(naming="cmu").read(p)


def test_registered_classes():
    classes = register_stage_classes()
    assert {(c.kind, c.name) for c in classes} == {("motion_source", "bvh"), ("motion_source", "asf_amc")}
    assert BvhSource.extensions == (".bvh",) and AsfAmcSource.extensions == (".asf", ".amc")


# ---------------------------------------------------------------- ASF / AMC

# (name, parent, direction, length, dof) of a CMU-named skeleton; axis 0 for the BVH twin
_BONES = [
    ("lhipjoint", "root", (1, -1, 0.3), 2.0, ()),
    ("lfemur", "lhipjoint", (0.3, -1, 0), 7.0, ("rx", "ry", "rz")),
    ("ltibia", "lfemur", (0.2, -1, 0), 7.0, ("rx",)),
    ("lfoot", "ltibia", (0, -0.3, 1), 1.5, ("rx", "rz")),
    ("ltoes", "lfoot", (0, 0, 1), 0.7, ("rx",)),
    ("rhipjoint", "root", (-1, -1, 0.3), 2.0, ()),
    ("rfemur", "rhipjoint", (-0.3, -1, 0), 7.0, ("rx", "ry", "rz")),
    ("rtibia", "rfemur", (-0.2, -1, 0), 7.0, ("rx",)),
    ("rfoot", "rtibia", (0, -0.3, 1), 1.5, ("rx", "rz")),
    ("rtoes", "rfoot", (0, 0, 1), 0.7, ("rx",)),
    ("lowerback", "root", (0, 1, -0.1), 2.0, ("rx", "ry", "rz")),
    ("upperback", "lowerback", (0, 1, 0), 2.0, ("rx", "ry", "rz")),
    ("thorax", "upperback", (0, 1, 0.05), 2.0, ("rx", "ry", "rz")),
    ("lowerneck", "thorax", (0, 1, 0.2), 1.5, ("rx", "ry", "rz")),
    ("upperneck", "lowerneck", (0, 1, 0), 1.5, ("rx", "ry", "rz")),
    ("head", "upperneck", (0, 1, 0), 1.5, ("rx", "ry", "rz")),
    ("lclavicle", "thorax", (1, 0.2, 0), 3.0, ("ry", "rz")),
    ("lhumerus", "lclavicle", (1, 0, 0), 5.0, ("rx", "ry", "rz")),
    ("lradius", "lhumerus", (1, 0, 0), 4.0, ("rx",)),
    ("lwrist", "lradius", (1, 0, 0), 2.0, ("ry",)),
    ("lhand", "lwrist", (1, 0, 0), 0.7, ("rx", "rz")),
    ("lfingers", "lhand", (1, 0, 0), 0.5, ("rx",)),
    ("rclavicle", "thorax", (-1, 0.2, 0), 3.0, ("ry", "rz")),
    ("rhumerus", "rclavicle", (-1, 0, 0), 5.0, ("rx", "ry", "rz")),
    ("rradius", "rhumerus", (-1, 0, 0), 4.0, ("rx",)),
    ("rwrist", "rradius", (-1, 0, 0), 2.0, ("ry",)),
    ("rhand", "rwrist", (-1, 0, 0), 0.7, ("rx", "rz")),
    ("rfingers", "rhand", (-1, 0, 0), 0.5, ("rx",)),
]


def _asf_text(axes=None) -> str:
    out = [":version 1.10", ":name test", ":units", "  mass 1.0", "  length 0.45", "  angle deg",
           ":documentation", "  written by the test", ":root", "   order TX TY TZ RX RY RZ",
           "   axis XYZ", "   position 0 0 0", "   orientation 0 0 0", ":bonedata"]
    for i, (name, _par, d, length, dof) in enumerate(_BONES):
        ax = (axes or {}).get(name, (0, 0, 0))
        out += ["  begin", f"     id {i + 1}", f"     name {name}",
                f"     direction {d[0]} {d[1]} {d[2]}", f"     length {length}",
                f"     axis {ax[0]} {ax[1]} {ax[2]}  XYZ"]
        if dof:
            out.append("     dof " + " ".join(dof))
            out.append("     limits " + "\n            ".join("(-180.0 180.0)" for _ in dof))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    kids: dict[str, list[str]] = {}
    for name, par, *_ in _BONES:
        kids.setdefault(par, []).append(name)
    out += [f"    {p} {' '.join(k)}" for p, k in kids.items()]
    out.append("  end")
    return "\n".join(out) + "\n"


def _motion(n_frames: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    root = np.column_stack([rng.uniform(-20, 20, (n_frames, 3)), rng.uniform(-60, 60, (n_frames, 3))])
    dofs = {name: rng.uniform(-70, 70, (n_frames, len(dof))) for name, _p, _d, _l, dof in _BONES if dof}
    return root, dofs


def _amc_text(root, dofs) -> str:
    out = ["# test motion", ":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(root.shape[0]):
        out.append(str(f + 1))
        out.append("root " + " ".join(f"{v:.6f}" for v in root[f]))
        out += [f"{n} " + " ".join(f"{v:.6f}" for v in vals[f]) for n, vals in dofs.items()]
    return "\n".join(out) + "\n"


def _twin_bvh(root, dofs) -> str:
    """The same skeleton and motion as BVH: offset = parent bone vector, dof 'rx ry rz' =
    channels 'Zrotation Yrotation Xrotation' (Acclaim applies the first dof first)."""
    vec = {n: np.asarray(d, float) / np.linalg.norm(d) * length for n, _p, d, length, _dof in _BONES}
    parent = {n: p for n, p, *_ in _BONES}
    dof = {n: d for n, _p, _d, _l, d in _BONES}
    kids: dict[str, list[str]] = {}
    for n, p, *_ in _BONES:
        kids.setdefault(p, []).append(n)
    out, cols = [], [root]

    def emit(name, depth):
        ind = "  " * depth
        off = vec[parent[name]] if parent[name] != "root" else np.zeros(3)
        chans = [{"rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation"}[d] for d in reversed(dof[name])]
        out.append(f"{ind}JOINT {name}\n{ind}{{\n{ind}  OFFSET {off[0]:.9f} {off[1]:.9f} {off[2]:.9f}")
        out.append(f"{ind}  CHANNELS {len(chans)} {' '.join(chans)}")
        if dof[name]:
            cols.append(dofs[name][:, ::-1])
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name not in kids:
            e = vec[name]
            out.append(f"{ind}  End Site\n{ind}  {{\n{ind}    OFFSET {e[0]:.9f} {e[1]:.9f} {e[2]:.9f}\n{ind}  }}")
        out.append(f"{ind}}}")

    out.append("ROOT root\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
    for k in kids["root"]:
        emit(k, 1)
    out.append("}")
    m = np.concatenate([cols[0][:, :3], cols[0][:, 3:][:, ::-1]] + cols[1:], axis=1)
    return _bvh_text("\n".join(out), m.tolist())


def test_asf_amc_equals_bvh_twin(tmp_path):
    root, dofs = _motion(5)
    (tmp_path / "07.asf").write_text(_asf_text())
    (tmp_path / "07_01.amc").write_text(_amc_text(root, dofs))
    (tmp_path / "twin.bvh").write_text(_twin_bvh(root, dofs))
    amc = AsfAmcSource().read(tmp_path / "07_01.amc")  # finds 07.asf by the CMU naming rule
    bvh = BvhSource(cm_per_unit=2.54 / 0.45).read(tmp_path / "twin.bvh")
    assert amc.joint_names == bvh.joint_names and amc.parents == bvh.parents
    assert len(amc) == 5 and amc.fps == 120.0
    np.testing.assert_allclose(amc.positions, bvh.positions, atol=1e-5)
    np.testing.assert_allclose(amc.canonical, bvh.canonical, atol=1e-5)
    np.testing.assert_allclose(amc.rotations, bvh.rotations, atol=1e-6)
    # lengths are in cm: 1 unit = 1 / 0.45 inch
    femur = amc.canonical[:, rc.joint_index("l_knee")] - amc.canonical[:, rc.joint_index("l_hip")]
    np.testing.assert_allclose(np.linalg.norm(femur, axis=1), 7.0 * 2.54 / 0.45)


def test_asf_axis_rotates_dofs_about_local_axes(tmp_path):
    # lradius axis (0, 0, 90): its local x is the world y, so rx = 90 turns it about world y
    (tmp_path / "s.asf").write_text(_asf_text(axes={"lradius": (0, 0, 90)}))
    root, dofs = _motion(1)
    root[:] = 0
    for v in dofs.values():
        v[:] = 0
    dofs["lradius"][:] = 90.0
    (tmp_path / "m.amc").write_text(_amc_text(root, dofs))
    clip = read_asf_amc(tmp_path / "m.amc", asf=tmp_path / "s.asf", cm_per_unit=1.0)
    c = clip.canonical[0]
    forearm = c[rc.joint_index("l_wrist")] - c[rc.joint_index("l_elbow")]  # lradius + lwrist
    np.testing.assert_allclose(forearm, [0, 0, -6.0], atol=1e-9)
    upper = c[rc.joint_index("l_elbow")] - c[rc.joint_index("l_shoulder")]
    np.testing.assert_allclose(upper, [5.0, 0, 0], atol=1e-9)  # parent unaffected


def test_asf_alone_gives_rest_pose_and_parsed_fields(tmp_path):
    # CMU-style details: other tools' sections, exponents, trailing blanks, comments
    text = _asf_text().replace(":units", ":namespace test_walk\n:units").replace(
        "direction 1 0 0\n", "direction 1 -4.48953e-011 1.43537e-026   \n").replace(
        ":hierarchy", "# the tree\n:hierarchy")
    (tmp_path / "s.asf").write_text(text)
    clip = AsfAmcSource().read(tmp_path / "s.asf")
    assert len(clip) == 1
    skel = parse_asf(_asf_text())
    b = skel.bones[skel.bone_index("lfoot")]
    assert b.dof == ("rx", "rz") and b.limits.shape == (2, 2)
    np.testing.assert_allclose(b.limits[0], np.deg2rad([-180, 180]))
    assert skel.length_unit == 0.45 and skel.root_order == ("tx", "ty", "tz", "rx", "ry", "rz")
    head = clip.canonical[0, rc.joint_index("head")]
    assert head[1] > clip.canonical[0, rc.joint_index("thorax"), 1]


@pytest.mark.parametrize("mutate, fragment", [
    (lambda t: t.replace("ltibia -", "ltibia 1 -", 1), "m.amc:{line}: expected 1 values for 'ltibia', got 2"),
    (lambda t: t.replace("lfoot ", "lfeet ", 1), "m.amc:{line}: unknown bone 'lfeet'"),
    (lambda t: t.replace("\n2\n", "\n3\n", 1), "m.amc:{line}: expected frame number 2, got '3'"),
    (lambda t: "\n".join(x for x in t.split("\n") if not x.startswith("rtoes")), "frame 1 has no values for rtoes"),
])
def test_malformed_amc(tmp_path, mutate, fragment):
    root, dofs = _motion(2)
    for v in dofs.values():
        v[:] = -1.0
    (tmp_path / "s.asf").write_text(_asf_text())
    text = mutate(_amc_text(root, dofs))
    (tmp_path / "m.amc").write_text(text)
    with pytest.raises(InputError) as exc:
        AsfAmcSource(asf=str(tmp_path / "s.asf")).read(tmp_path / "m.amc")
    msg = str(exc.value)
    if "{line}" in fragment:
        key = fragment.split("'")[1] if "frame number" not in fragment else "3"
        line = next(i for i, x in enumerate(text.split("\n"), 1)
                    if x.split() and (x.split()[0] == key or ("frame number" in fragment and x == "3")))
        fragment = fragment.format(line=line)
    assert fragment in msg, msg


@pytest.mark.parametrize("mutate, fragment", [
    (lambda t: t.replace("direction 0 0 1", "direction 0 0", 1), "expected 'direction x y z'"),
    (lambda t: t.replace("dof rx\n", "dof rx tx\n", 1), "only rotation dofs rx ry rz"),
    (lambda t: t.replace("    ltibia lfoot\n", ""), "bones missing from :hierarchy: lfoot"),
    (lambda t: t.replace("angle deg", "angle grad"), "expected 'angle deg' or 'angle rad'"),
    (lambda t: t.replace(":version 1.10", "version 1.10"), "s.asf:1: expected an ASF section"),
    (lambda t: t.replace("     length 7.0", "     lenght 7.0", 1), "unexpected 'lenght' in a bone"),
    (lambda t: t.replace("    root lhipjoint", "    root lhipjoint lhipjoint2"), "unknown bone 'lhipjoint2'"),
])
def test_malformed_asf(tmp_path, mutate, fragment):
    (tmp_path / "s.asf").write_text(mutate(_asf_text()))
    with pytest.raises(InputError, match="s.asf") as exc:
        AsfAmcSource().read(tmp_path / "s.asf")
    assert fragment in str(exc.value)


def test_amc_without_asf_names_the_fix(tmp_path):
    root, dofs = _motion(1)
    (tmp_path / "a_01.amc").write_text(_amc_text(root, dofs))
    with pytest.raises(InputError, match="pass the skeleton with the 'asf' param"):
        AsfAmcSource().read(tmp_path / "a_01.amc")
