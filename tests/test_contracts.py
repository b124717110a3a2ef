"""Contract of every registered stage class, found through the real plugin manager.

Each class (built-in or from any installed distribution) must construct with its default
params, reject an unknown param with ConfigError, document its params and itself in one
line, and return the right type from its main method on tiny synthetic input made here.
Plugins registered later join automatically.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import recogpose_core as core
from recogpose_core import (
    STAGE_BASES,
    CandidatePool,
    ConfigError,
    Flow,
    Frame,
    Mask,
    MotionClip,
    Observation,
    PoseTrack,
    RenderedView,
    StageParams,
)
from recogpose_registry import load_catalog

CATALOG = load_catalog()
ENTRIES = list(CATALOG)


def _ids(entries):
    return [f"{e.kind}:{e.name}" for e in entries]


def _of_kind(kind):
    return [e for e in ENTRIES if e.kind == kind]


def test_the_paper_plugins_are_registered():
    for kind, name in [("segmenter", "howe_graphcut"), ("flow_estimator", "krause"), ("feature", "turning_angle"),
                       ("feature", "half_chamfer"), ("feature", "flow_moments"), ("retriever", "rank_fusion"),
                       ("chainer", "momentum_viterbi"), ("smoother", "lowpass"), ("motion_source", "bvh"),
                       ("library_renderer", "pyrender")]:
        assert (kind, name) in CATALOG, f"{kind} {name!r} is not registered"


# ------------------------------------------------------------------ generic contract

@pytest.mark.parametrize("entry", ENTRIES, ids=_ids(ENTRIES))
def test_constructs_with_default_params(entry):
    stage = entry.cls()
    assert isinstance(stage, STAGE_BASES[entry.kind])
    assert type(stage).kind == entry.kind and type(stage).name == entry.name
    assert isinstance(stage.params, entry.cls.Params) and issubclass(entry.cls.Params, StageParams)
    assert stage.params == entry.cls.Params()
    assert entry.cls.from_params({}).params == stage.params
    for field_name, field in entry.cls.Params.model_fields.items():
        assert not field.is_required(), f"{entry.name}.Params.{field_name} needs a default (the paper's value)"
        assert field.description, f"{entry.name}.Params.{field_name} needs a description"
    with pytest.raises(Exception):  # params are frozen
        stage.params.__setattr__(next(iter(entry.cls.Params.model_fields), "x"), None)


@pytest.mark.parametrize("entry", ENTRIES, ids=_ids(ENTRIES))
def test_rejects_an_unknown_param(entry):
    with pytest.raises(ConfigError) as info:
        entry.cls(not_a_param_xyz=1)
    msg = str(info.value)
    assert "not_a_param_xyz" in msg and "\n" not in msg


@pytest.mark.parametrize("entry", ENTRIES, ids=_ids(ENTRIES))
def test_has_a_one_line_doc(entry):
    summary = entry.cls.summary()
    assert summary and "\n" not in summary and len(summary) <= 160, repr(summary)
    assert entry.summary == summary


# ------------------------------------------------------------------ tiny synthetic inputs

# A small CMU-named skeleton as ASF bones: (name, parent, vector), file units.
_BONES = []
for _s, _x in (("l", 1.0), ("r", -1.0)):
    _BONES += [
        (f"{_s}hipjoint", "root", (9 * _x, -6, 0)), (f"{_s}femur", f"{_s}hipjoint", (0, -42, 0)),
        (f"{_s}tibia", f"{_s}femur", (0, -42, 0)), (f"{_s}foot", f"{_s}tibia", (0, -6, 10)),
        (f"{_s}toes", f"{_s}foot", (0, 0, 6)),
    ]
_BONES += [("thorax", "root", (0, 30, 0)), ("lowerneck", "thorax", (0, 8, 0)),
           ("upperneck", "lowerneck", (0, 8, 0)), ("head", "upperneck", (0, 18, 0))]
for _s, _x in (("l", 1.0), ("r", -1.0)):
    _BONES += [
        (f"{_s}clavicle", "thorax", (16 * _x, 0, 0)), (f"{_s}humerus", f"{_s}clavicle", (0, -28, 0)),
        (f"{_s}radius", f"{_s}humerus", (0, -25, 0)), (f"{_s}wrist", f"{_s}radius", (0, -3, 0)),
        (f"{_s}hand", f"{_s}wrist", (0, -8, 0)),
    ]
_N_FRAMES = 4


def _angle(frame, bone):
    """A small per-frame rotation (degrees) so the clip moves."""
    return 10.0 * np.sin(frame + len(bone)) if bone.endswith(("femur", "humerus")) else 0.0


def write_tiny_bvh(path):
    """A 4-frame BVH of the skeleton above (joint = start of the ASF bone of that name)."""
    vec = {n: v for n, _, v in _BONES}
    children = {}
    for n, p, _ in _BONES:
        children.setdefault(p, []).append(n)
    lines = ["HIERARCHY", "ROOT hips", "{", "  OFFSET 0 0 0",
             "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    order = []

    def joint(name, parent_vec, depth):
        pad = "  " * depth
        lines.extend([f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET {' '.join(map(str, parent_vec))}",
                      f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation"])
        order.append(name)
        kids = children.get(name, [])
        for kid in kids:
            joint(kid, vec[name], depth + 1)
        if not kids:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {' '.join(map(str, vec[name]))}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    for kid in children["root"]:
        joint(kid, (0, 0, 0), 1)
    lines += ["}", "MOTION", f"Frames: {_N_FRAMES}", "Frame Time: 0.0083333"]
    for f in range(_N_FRAMES):
        vals = [0.0, 95.0, 2.0 * f, 0.0, 0.0, 5.0 * f]
        for name in order:
            vals += [0.0, _angle(f, name), 0.0]
        lines.append(" ".join(f"{v:.4f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_tiny_asf_amc(directory, stem="tiny"):
    """``<stem>.asf`` + ``<stem>.amc`` of the same skeleton and motion; returns both paths."""
    asf = [":version 1.10", f":name {stem}", ":units", "  mass 1.0", "  length 1.0", "  angle deg",
           ":documentation", "  tiny synthetic skeleton for the contract test", ":root",
           "  order TX TY TZ RX RY RZ", "  axis XYZ", "  position 0 0 0", "  orientation 0 0 0", ":bonedata"]
    for i, (name, _, v) in enumerate(_BONES, start=1):
        v = np.asarray(v, float)
        length = float(np.linalg.norm(v))
        d = v / length
        asf += ["  begin", f"    id {i}", f"    name {name}", f"    direction {d[0]:.6f} {d[1]:.6f} {d[2]:.6f}",
                f"    length {length:.6f}", "    axis 0 0 0 XYZ", "    dof rx ry rz",
                "    limits (-180.0 180.0)", "           (-180.0 180.0)", "           (-180.0 180.0)", "  end"]
    children = {}
    for n, p, _ in _BONES:
        children.setdefault(p, []).append(n)
    asf += [":hierarchy", "  begin"] + [f"    {p} {' '.join(k)}" for p, k in children.items()] + ["  end"]
    amc = [f"#!OML:ASF {stem}.asf", ":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(_N_FRAMES):
        amc += [str(f + 1), f"root 0 95 {2.0 * f} 0 {5.0 * f} 0"]
        amc += [f"{name} {_angle(f, name):.4f} 0 0" for name, _, _ in _BONES]
    asf_path, amc_path = directory / f"{stem}.asf", directory / f"{stem}.amc"
    asf_path.write_text("\n".join(asf) + "\n")
    amc_path.write_text("\n".join(amc) + "\n")
    return asf_path, amc_path


def person_mask(h=120, w=80, *, shift=0, arm=0):
    """A person-like silhouette: head disc, torso ellipse, two legs, one arm out by ``arm`` px."""
    yy, xx = np.mgrid[:h, :w]
    cx = w // 2 + shift
    m = (yy - 18) ** 2 + (xx - cx) ** 2 < 8 ** 2
    m |= ((yy - 48) / 22.0) ** 2 + ((xx - cx) / 12.0) ** 2 < 1
    m |= (yy >= 62) & (yy < 110) & (np.abs(xx - (cx - 6)) < 4)
    m |= (yy >= 62) & (yy < 110) & (np.abs(xx - (cx + 6)) < 4)
    if arm:
        m |= (yy >= 34) & (yy < 39) & (xx >= cx) & (xx < cx + 12 + arm)
    return m


def synthetic_observation(index, mask, *, n_points=100):
    """Observation of a mask with its boundary and a rotational flow field, descriptors empty."""
    boundary = core.extract_boundary(mask, n_points=n_points)
    assert boundary is not None
    h, w = mask.shape
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    field = np.stack([1.0 + 0.03 * (yy - h / 2), -0.03 * (xx - w / 2)], axis=-1).astype(np.float32)
    return Observation(index=index, mask=Mask(index, mask), boundary=boundary, flow=Flow(index, field))


def textured(h, w, seed):
    rng = np.random.default_rng(seed)
    base = rng.integers(40, 200, size=(h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    return np.kron(base, np.ones((4, 4, 1), np.uint8))[:h, :w]


def synthetic_track(n=40):
    t = np.arange(n) / 30.0
    rest = np.zeros((15, 3))
    rest[1] = (0, 50, 0)
    rest[2] = (0, 80, 0)
    for k, (x, y) in enumerate([(18, 45), (22, 20), (24, -5)]):
        rest[3 + k] = (x, y, 0)
        rest[6 + k] = (-x, y, 0)
    for k, y in enumerate([-5, -50, -92]):
        rest[9 + k] = (10, y, 0)
        rest[12 + k] = (-10, y, 0)
    j3 = rest[None] + 5.0 * np.sin(2 * np.pi * t)[:, None, None] * np.array([0.0, 0.2, 1.0])
    valid = np.ones(n, bool)
    valid[18:21] = False
    j3 = np.where(valid[:, None, None], j3, np.nan)
    j2 = np.where(valid[:, None, None], 300 + 2 * j3[..., :2] * np.array([1, -1]), np.nan)
    return PoseTrack(fps=30.0, frame_index=np.arange(n), valid=valid, joints_3d=j3, joints_2d=j2,
                     facing_deg=np.where(valid, 10 * np.sin(t), np.nan))


# ------------------------------------------------------------------ per-kind main methods

@pytest.mark.parametrize("entry", _of_kind("motion_source"), ids=_ids(_of_kind("motion_source")))
def test_motion_source_reads_a_tiny_file(entry, tmp_path):
    exts = tuple(e.lower() for e in entry.cls.extensions)
    assert exts and all(e.startswith(".") for e in exts), f"{entry.name}.extensions must list suffixes"
    if ".bvh" in exts:
        path = write_tiny_bvh(tmp_path / "tiny.bvh")
    elif ".amc" in exts or ".asf" in exts:
        asf, amc = write_tiny_asf_amc(tmp_path)
        path = amc if ".amc" in exts else asf
    else:
        pytest.skip(f"the contract test has no tiny-file writer for {exts}; add one")
    clip = entry.cls().read(path)
    assert isinstance(clip, MotionClip)
    assert len(clip) == _N_FRAMES and clip.canonical.shape == (_N_FRAMES, 20, 3)
    assert np.isfinite(clip.canonical).all() and clip.fps > 0
    bad = tmp_path / f"broken{exts[0]}"
    bad.write_text("this is not a motion file\n")
    with pytest.raises(core.InputError):
        entry.cls().read(bad)


@pytest.mark.parametrize("entry", _of_kind("library_renderer"), ids=_ids(_of_kind("library_renderer")))
def test_library_renderer_renders_a_standing_pose(entry):
    pose = core.neutral_pose()
    renderer = entry.cls()
    view = renderer.render(pose, azimuth_deg=30.0)
    assert isinstance(view, RenderedView)
    assert view.silhouette.any() and view.flow is None
    assert (view.part_id[view.silhouette] >= 0).all() and (view.part_id[~view.silhouette] == -1).all()
    assert view.scale > 0
    moved = renderer.render(pose, azimuth_deg=30.0, previous=pose - np.array([0.5, 0.0, 0.0]))
    assert isinstance(moved, RenderedView) and moved.flow is not None
    assert moved.flow.shape == moved.silhouette.shape + (2,)
    assert np.abs(moved.flow[moved.silhouette]).max() > 0


@pytest.mark.parametrize("entry", _of_kind("segmenter"), ids=_ids(_of_kind("segmenter")))
def test_segmenter_gives_one_mask_per_frame(entry):
    h, w, n = 60, 80, 14
    bg = textured(h, w, 1)
    rng = np.random.default_rng(2)
    frames = []
    for i in range(n):
        img = np.clip(bg.astype(np.int16) + rng.integers(-3, 4, size=bg.shape), 0, 255).astype(np.uint8)
        if i >= n - 3:
            img[15:50, 10 + 8 * i - 8 * (n - 3): 26 + 8 * i - 8 * (n - 3)] = (20, 240, 30)
        frames.append(Frame(index=i, image=img, time=i / 25.0))
    masks = list(entry.cls().segment(iter(frames)))
    assert len(masks) == n
    for i, m in enumerate(masks):
        assert isinstance(m, Mask) and m.index == i and m.mask.shape == (h, w)
    assert not masks[-1].mask.all()


@pytest.mark.parametrize("entry", _of_kind("flow_estimator"), ids=_ids(_of_kind("flow_estimator")))
def test_flow_estimator_gives_a_flow_field(entry):
    h, w = 64, 80
    img = textured(h + 4, w + 4, 3)
    prev = Frame(index=4, image=img[2:2 + h, 2:2 + w].copy())
    cur = Frame(index=5, image=img[2:2 + h, 1:1 + w].copy())  # content moved 1 px right
    est = entry.cls()
    flow = est.estimate(prev, cur)
    assert isinstance(flow, Flow) and flow.index == 5 and flow.field.shape == (h, w, 2)
    roi = np.zeros((h, w), bool)
    roi[20:44, 30:50] = True
    flow = est.estimate(prev, cur, roi=Mask(5, roi))
    assert isinstance(flow, Flow) and flow.field.shape == (h, w, 2)
    valid = roi if flow.valid is None else flow.valid & roi
    assert np.isfinite(flow.field[valid]).all()


@pytest.mark.parametrize("entry", _of_kind("feature"), ids=_ids(_of_kind("feature")))
def test_feature_describes_and_measures(entry):
    feat = entry.cls()
    obs = [synthetic_observation(i, person_mask(shift=s, arm=a)) for i, (s, a) in enumerate([(0, 0), (3, 14), (-2, 6)])]
    descs = [feat.describe(o) for o in obs]
    for d in descs:
        assert isinstance(d, np.ndarray) and d.dtype == np.float32 and d.shape == descs[0].shape
        assert np.isfinite(d).all()
    library = np.stack(descs)
    dist = feat.distances(descs[0], library)
    assert isinstance(dist, np.ndarray) and dist.shape == (3,) and dist.dtype == np.float64
    assert np.isfinite(dist).all() and (dist >= 0).all()
    assert dist[0] <= 1e-6 * (1.0 + dist.max())  # a descriptor is at distance 0 from itself


@pytest.mark.parametrize("entry", _of_kind("smoother"), ids=_ids(_of_kind("smoother")))
def test_smoother_returns_a_track_of_the_same_frames(entry):
    track = synthetic_track()
    out = entry.cls().smooth(track)
    assert isinstance(out, PoseTrack) and len(out) == len(track)
    np.testing.assert_array_equal(out.frame_index, track.frame_index)
    np.testing.assert_array_equal(out.valid, track.valid)
    assert np.isfinite(out.joints_3d[out.valid]).all() and np.isnan(out.joints_3d[~out.valid]).all()
    assert out.fps == track.fps


# ------------------------------------------------------------------ retriever and chainer

@dataclasses.dataclass(frozen=True)
class TinyLibrary:
    library: object
    renderer: object
    features: dict


@pytest.fixture(scope="module")
def tiny_library(tmp_path_factory):
    """A few poses x 4 views, built with ``recogpose_core.build_library`` and the raster renderer."""
    build = core.build_library
    needed = [("motion_source", "bvh"), ("feature", "turning_angle"), ("feature", "half_chamfer"),
              ("feature", "flow_moments")]
    missing = [f"{k} {n}" for k, n in needed if (k, n) not in CATALOG]
    renderers = [n for n in ("raster", "pyrender") if ("library_renderer", n) in CATALOG]
    assert not missing and renderers, f"built-in plugins needed for a tiny library are not registered: {missing or 'a renderer'}"
    clip = CATALOG.get("motion_source", "bvh")().read(core.bundled_clip_path("walk_01"))
    k = min(len(clip), 48)
    short = MotionClip(name="walk_01_head", fps=clip.fps, joint_names=clip.joint_names, parents=clip.parents,
                       positions=clip.positions[:k], rotations=clip.rotations[:k], canonical=clip.canonical[:k],
                       source=clip.source)
    renderer = CATALOG.get("library_renderer", renderers[0])()
    features = {n: CATALOG.get("feature", n)() for n in ("turning_angle", "half_chamfer", "flow_moments")}
    lib = build([short], renderer=renderer, features=features, out=tmp_path_factory.mktemp("lib") / "tiny",
                d_l=2.0, d_n=12.0, n_views=4, fps=60.0, n_points=64, progress=False, workers=1)
    assert lib.n_poses >= 3, lib.n_poses
    return TinyLibrary(lib, renderer, features)


def library_observations(tiny, pose_ids, *, azimuth_deg=20.0):
    """Observations of library poses rendered at another azimuth (with rendered flow)."""
    lib = tiny.library
    out = []
    for i, p in enumerate(pose_ids):
        view = tiny.renderer.render(np.asarray(lib.poses[p], np.float64), azimuth_deg=azimuth_deg,
                                    previous=np.asarray(lib.prev_poses[p], np.float64))
        boundary = core.extract_boundary(view.silhouette, n_points=lib.n_points)
        base = Observation(index=i, mask=Mask(i, view.silhouette), boundary=boundary, flow=Flow(i, view.flow))
        desc = {n: f.describe(base) for n, f in tiny.features.items()}
        out.append(Observation(index=i, mask=base.mask, boundary=boundary, flow=base.flow, descriptors=desc))
    return out


@pytest.mark.parametrize("entry", _of_kind("retriever"), ids=_ids(_of_kind("retriever")))
def test_retriever_returns_a_candidate_pool(entry, tiny_library):
    lib = tiny_library.library
    retriever = entry.cls()
    obs = library_observations(tiny_library, [1, 2])
    pool = retriever.retrieve(obs[0], lib, features=tiny_library.features, previous=None)
    assert isinstance(pool, CandidatePool) and pool.index == 0 and len(pool) > 0
    assert ((pool.entries >= 0) & (pool.entries < lib.n_entries)).all()
    assert (pool.registration[:, 0] > 0).all() and np.isfinite(pool.q_frame).all()
    nxt = retriever.retrieve(obs[1], lib, features=tiny_library.features, previous=pool)
    assert isinstance(nxt, CandidatePool) and nxt.index == 1 and len(nxt) > 0


@pytest.mark.parametrize("entry", _of_kind("chainer"), ids=_ids(_of_kind("chainer")))
def test_chainer_links_pools_into_a_track(entry, tiny_library):
    assert ("retriever", "rank_fusion") in CATALOG, "the chainer contract uses the built-in rank_fusion retriever"
    lib = tiny_library.library
    retriever = CATALOG.get("retriever", "rank_fusion")()
    chainer = entry.cls()
    obs = library_observations(tiny_library, [0, 1, 2, 3])
    pools, kept, prev = [], [], None
    for o in obs:
        prev = retriever.retrieve(o, lib, features=tiny_library.features, previous=prev)
        pools.append(prev)
        kept.append(chainer.observe(o))
    h, w = obs[0].mask.mask.shape
    missing = Observation(index=4, mask=Mask(4, np.zeros((h, w), bool)))
    pools.append(None)
    kept.append(chainer.observe(missing))
    track = chainer.chain(pools, kept, lib, fps=60.0)
    assert isinstance(track, PoseTrack) and len(track) == 5
    assert track.valid[:4].all() and not track.valid[4]
    assert np.isfinite(track.joints_3d[:4]).all()
