"""Body model: shapes, frames, meshes and mass properties (section 2.2, eq 14)."""

import numpy as np
import pytest

from recogpose_core import (
    group_order,
    PART_JOINTS,
    PART_NAMES,
    BodyModel,
    BodyModelParams,
    ConfigError,
    InputError,
    mesh_mass_properties,
    neutral_pose,
    part_flow,
    project_orthographic,
    rotation_y,
)


def _walk_poses(n=40):
    """A smooth synthetic walking-like motion at the standard lengths (body frame)."""
    base = neutral_pose()
    out = []
    for t in np.linspace(0.0, 2 * np.pi, n):
        p = base.copy()
        # swing the legs and arms about the x axis in opposite phase
        for idx, chain, amp in (
            ((12, 13, 14, 15), 1.0, 0.45), ((16, 17, 18, 19), -1.0, 0.45),
            ((4, 5, 6, 7), -1.0, 0.35), ((8, 9, 10, 11), 1.0, 0.35),
        ):
            pivot = p[idx[0]].copy()
            a = chain * amp * np.sin(t)
            c, s = np.cos(a), np.sin(a)
            rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
            for j in idx[1:]:
                p[j] = pivot + (p[j] - pivot) @ rx.T
        out.append(p)
    return np.stack(out)


def _capsule(r, at0=0.0, at1=1.0):
    cap = {"width": r, "depth": r, "length": r}
    return {"proximal": dict(cap, at=at0), "distal": dict(cap, at=at1)}


def test_params_partial_override_keeps_defaults():
    default = BodyModelParams()
    p = BodyModelParams(thigh={"proximal": {"width": 20.0}})
    assert p.thigh.proximal.width == 20.0
    assert p.thigh.proximal.depth == default.thigh.proximal.depth
    assert p.thigh.distal == default.thigh.distal
    assert p.head == default.head
    assert BodyModelParams(**p.model_dump()) == p  # round-trips through a manifest/TOML dict


def test_bad_params_raise_config_error():
    with pytest.raises(ConfigError, match="thigh"):
        BodyModel({"thigh": {"proximal": {"width": -1.0}}})
    with pytest.raises(ConfigError, match="unknown key"):
        BodyModel({"tail": {}})


def test_bad_pose_raises_input_error():
    m = BodyModel()
    with pytest.raises(InputError, match=r"\(20, 3\)"):
        m.meshes(np.zeros((15, 3)))
    bad = neutral_pose()
    bad[3, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        m.part_frames(bad)


def test_part_joints_cover_bones():
    assert len(PART_NAMES) == len(PART_JOINTS) == 16
    for prox, dist in PART_JOINTS:
        assert 0 <= prox < 20 and 0 <= dist < 20 and prox != dist


def test_frames_orthonormal_origin_and_axis():
    m = BodyModel()
    poses = _walk_poses(12)
    f = m.part_frames(poses)
    assert f.shape == (12, 16, 4, 4)
    r = f[..., :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(f[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], f[..., 3, :].shape))
    prox = np.array([j[0] for j in PART_JOINTS])
    dist = np.array([j[1] for j in PART_JOINTS])
    np.testing.assert_allclose(f[..., :3, 3], poses[:, prox])
    bone = poses[:, dist] - poses[:, prox]
    bone /= np.linalg.norm(bone, axis=-1, keepdims=True)
    np.testing.assert_allclose(r[..., :, 1], bone, atol=1e-12)


def test_frames_rotate_with_the_pose_and_are_continuous():
    m = BodyModel()
    poses = _walk_poses(60)
    f = m.part_frames(poses)
    # equivariant: rotating the pose rotates every frame
    rot = rotation_y(37.0) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    f_rot = m.part_frames(poses @ rot.T)
    np.testing.assert_allclose(f_rot[..., :3, :3], rot @ f[..., :3, :3], atol=1e-9)
    # continuous: small pose steps give small frame steps (no axis flips)
    r = f[..., :3, :3]
    rel = np.einsum("tpji,tpjk->tpik", r[:-1], r[1:])
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert angle.max() < 10.0


def test_meshes_watertight_and_outward():
    m = BodyModel()
    meshes = m.meshes(_walk_poses(5)[2])
    assert len(meshes) == 16
    for verts, faces in meshes:
        assert verts.dtype == np.float64 and verts.shape[1] == 3
        assert faces.dtype == np.int32 and faces.shape[1] == 3
        # every directed edge appears once and its reverse once: closed, consistently oriented
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        directed = {tuple(x) for x in e.tolist()}
        assert len(directed) == e.shape[0]
        assert all((b, a) in directed for a, b in directed)
        mass, _, _ = mesh_mass_properties(verts, faces)
        assert mass > 0  # outward orientation


def test_mesh_mass_properties_unit_cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    from scipy.spatial import ConvexHull

    from recogpose_core._body import _hull_mesh

    verts, faces = _hull_mesh(v)
    assert ConvexHull(v).volume == pytest.approx(1.0)
    mass, centre, inertia = mesh_mass_properties(verts, faces, density=2.0)
    assert mass == pytest.approx(2.0)
    np.testing.assert_allclose(centre, 0.5)
    np.testing.assert_allclose(inertia, np.eye(3) * 2.0 / 6.0, atol=1e-12)


def test_capsule_mass_and_inertia_match_analytic():
    r, density = 6.0, 1.3
    m = BodyModel({"upper_arm": _capsule(r), "density": density})
    pose = neutral_pose()
    k = PART_NAMES.index("l_upper_arm")
    h = m.bone_lengths(pose)[k]
    props = m.mass_properties(pose)
    m_cyl = density * np.pi * r**2 * h
    m_hs = density * 2.0 / 3.0 * np.pi * r**3
    mass = m_cyl + 2 * m_hs
    i_axis = m_cyl * r**2 / 2 + 2 * m_hs * 2 * r**2 / 5
    i_perp = m_cyl * (h**2 / 12 + r**2 / 4) + 2 * m_hs * (2 * r**2 / 5 + h**2 / 4 + 3 * h * r / 8)
    assert props.masses[k] == pytest.approx(mass, rel=0.01)
    np.testing.assert_allclose(props.centres[k], [0, h / 2, 0], atol=0.01 * h)
    np.testing.assert_allclose(np.diag(props.inertias[k]), [i_perp, i_axis, i_perp], rtol=0.01)
    assert np.abs(props.inertias[k] - np.diag(np.diag(props.inertias[k]))).max() < 1e-3 * i_axis
    # the coarse rendering mesh is within ~1% too
    v, f = m.local_mesh(k, h)
    assert mesh_mass_properties(v, f, density=density)[0] == pytest.approx(mass, rel=0.015)


def test_ellipsoid_mass_and_inertia_match_analytic():
    w, ln, d = 5.0, 7.0, 3.0
    cap = {"width": w, "depth": d, "length": ln, "at": 0.5}
    m = BodyModel({"head": {"proximal": cap, "distal": cap}})
    k = PART_NAMES.index("head")
    pose = neutral_pose()
    length = m.bone_lengths(pose)[k]
    props = m.mass_properties(pose)
    mass = 4.0 / 3.0 * np.pi * w * ln * d
    assert props.masses[k] == pytest.approx(mass, rel=0.01)
    np.testing.assert_allclose(props.centres[k], [0, 0.5 * length, 0], atol=0.05)
    want = mass / 5.0 * np.array([ln**2 + d**2, w**2 + d**2, w**2 + ln**2])
    np.testing.assert_allclose(np.diag(props.inertias[k]), want, rtol=0.01)


def test_default_body_is_plausible():
    m = BodyModel()
    props = m.mass_properties()
    assert props.masses.shape == (16,) and props.inertias.shape == (16, 3, 3)
    assert props.centres.shape == (16, 3)
    np.testing.assert_array_equal(m.masses, props.masses)
    # left/right symmetric, torso heaviest, hands lightest
    np.testing.assert_allclose(props.masses[PART_NAMES.index("l_thigh")], props.masses[PART_NAMES.index("r_thigh")])
    assert props.masses[[PART_NAMES.index("chest"), PART_NAMES.index("abdomen")]].min() > props.masses.max() * 0.5
    assert PART_NAMES[int(np.argmin(props.masses))].endswith("hand")
    # inertia tensors are symmetric positive definite
    np.testing.assert_allclose(props.inertias, np.swapaxes(props.inertias, 1, 2), atol=1e-6)
    assert np.linalg.eigvalsh(props.inertias).min() > 0


def test_part_flow_rigid_motion():
    m = BodyModel()
    pose = neutral_pose()
    f_cur = m.part_frames(pose)
    shift = np.array([2.0, -1.0, 5.0])
    f_prev = m.part_frames(pose - shift)
    pid = np.full((3, 4), 2, dtype=np.int16)
    pid[0, 0] = -1
    pts = np.random.default_rng(0).normal(size=(3, 4, 3)) * 10

    def proj(q):
        return project_orthographic(q, scale=0.5, center=(10, 10))

    flow = part_flow(pid, pts, f_cur, f_prev, project=proj)
    assert flow.dtype == np.float32 and flow.shape == (3, 4, 2)
    np.testing.assert_allclose(flow[0, 0], 0.0)
    np.testing.assert_allclose(flow[pid >= 0], np.broadcast_to([1.0, 0.5], (11, 2)), atol=1e-5)
    with pytest.raises(ValueError, match="part_id"):
        part_flow(pid.astype(float), pts, f_cur, f_prev, project=proj)
    with pytest.raises(ValueError, match="frames"):
        part_flow(pid, pts, f_cur[:2], f_prev, project=proj)


def test_mass_properties_follow_the_reference_bone_lengths():
    pose = neutral_pose()
    default = BodyModel()
    longer = pose.copy()
    longer[[13, 14, 15]] += pose[13] - pose[12]  # l_thigh twice as long (knee, ankle, toe moved down)
    k = PART_NAMES.index("l_thigh")
    m_long = BodyModel(reference_pose=longer).masses
    assert m_long[k] > 1.5 * default.masses[k]
    np.testing.assert_allclose(np.delete(m_long, k), np.delete(default.masses, k))
    np.testing.assert_allclose(BodyModel(reference_pose=pose).masses, default.masses)


@pytest.mark.parametrize("n_groups", [1, 7, 300, 1 << 16, (1 << 16) + 5])
def test_group_order_is_the_stable_argsort(n_groups):
    rng = np.random.default_rng(n_groups)
    keys = rng.integers(0, n_groups, 5000)
    np.testing.assert_array_equal(group_order(keys, n_groups), np.argsort(keys, kind="stable"))
    assert group_order(keys[:0], n_groups).shape == (0,)
