"""Flow plugins: known sub-pixel shifts and rotations, the Flow convention, ROI restriction."""

import cv2
import numpy as np
import pytest

from recogpose_core import ConfigError, Flow, FlowEstimator, Frame, InputError, Mask
from recogpose_plugins.flow import DISFlow, FarnebackFlow, KrauseFlow, register_stage_classes

H, W = 180, 220
# (class, params, tolerance in px on a median shift): DIS "fast" runs fewer variational
# refinement iterations and is visibly less precise
PLUGINS = [
    (KrauseFlow, {}, 0.08),
    (DISFlow, {"preset": "fast"}, 0.15),
    (DISFlow, {"preset": "medium"}, 0.08),
    (FarnebackFlow, {}, 0.08),
]
IDS = ["krause", "dis-fast", "dis-medium", "farneback"]


def texture(seed=0, shape=(H, W)):
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)
    return (t - t.min()) / (t.max() - t.min()) * 230 + 10


def to_frame(gray, index, rng):
    noisy = np.clip(gray + rng.normal(0, 1.5, gray.shape), 0, 255).astype(np.uint8)
    return Frame(index=index, image=cv2.merge([noisy, noisy, noisy]))


def moved_pair(transform):
    """Frames whose true flow (on the current grid) is ``x - transform^-1(x)``.

    ``transform`` maps previous positions to current positions (2x3 affine).
    """
    rng = np.random.default_rng(1)
    prev = texture()
    cur = cv2.warpAffine(prev, transform, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    inv = cv2.invertAffineTransform(transform)
    px = inv[0, 0] * xx + inv[0, 1] * yy + inv[0, 2]
    py = inv[1, 0] * xx + inv[1, 1] * yy + inv[1, 2]
    gt = np.stack([xx - px, yy - py], -1)
    return to_frame(prev, 0, rng), to_frame(cur, 1, rng), gt


def interior(a, m=24):
    return a[m:-m, m:-m]


def test_hook_registers_the_three_estimators():
    classes = register_stage_classes()
    assert {(c.kind, c.name) for c in classes} == {
        ("flow_estimator", "krause"), ("flow_estimator", "dis"), ("flow_estimator", "farneback")
    }
    assert all(issubclass(c, FlowEstimator) for c in classes)


@pytest.mark.parametrize("cls,params,tol", PLUGINS, ids=IDS)
def test_recovers_subpixel_shift_with_the_flow_convention(cls, params, tol):
    d = (1.4, -0.7)  # the texture moves right and up
    prev, cur, gt = moved_pair(np.float32([[1, 0, d[0]], [0, 1, d[1]]]))
    flow = cls(**params).estimate(prev, cur)
    assert isinstance(flow, Flow) and flow.index == 1
    assert flow.field.shape == (H, W, 2) and flow.field.dtype == np.float32
    f = interior(flow.field)
    np.testing.assert_allclose(np.median(f.reshape(-1, 2), axis=0), d, atol=tol)
    epe = np.linalg.norm(f - interior(gt), axis=-1)
    assert epe.mean() < 2.5 * tol


@pytest.mark.parametrize("cls,params,tol", PLUGINS, ids=IDS)
def test_recovers_small_rotation(cls, params, tol):
    rot = cv2.getRotationMatrix2D((W / 2, H / 2), 3.0, 1.0).astype(np.float32)  # 3 deg
    prev, cur, gt = moved_pair(rot)
    flow = cls(**params).estimate(prev, cur)
    err = np.linalg.norm(interior(flow.field) - interior(gt), axis=-1)
    assert np.abs(interior(gt)).max() > 4  # a real rotation field: up to ~5 px at the corners
    assert np.mean(err) < 4 * tol
    # the curl has the sign of the true rotation
    fx, fy = flow.field[..., 0], flow.field[..., 1]
    curl = np.gradient(fy, axis=1) - np.gradient(fx, axis=0)
    true_curl = np.gradient(gt[..., 1], axis=1) - np.gradient(gt[..., 0], axis=0)
    assert np.sign(np.median(interior(curl))) == np.sign(np.median(true_curl)) != 0


@pytest.mark.parametrize("cls,params,tol", PLUGINS, ids=IDS)
def test_roi_restriction_same_answer_inside(cls, params, tol):
    prev, cur, gt = moved_pair(np.float32([[1, 0, 2.3], [0, 1, 1.1]]))
    roi = np.zeros((H, W), bool)
    roi[60:130, 90:140] = True
    est = cls(**params)
    full = est.estimate(prev, cur)
    part = est.estimate(prev, cur, roi=Mask(index=1, mask=roi))
    assert part.valid is not None and part.valid[roi].all()
    assert not part.valid[:40].any() and not part.valid[:, :70].any()
    assert not part.field[:, :60].any() and not part.field[:30].any()  # not computed outside the box
    diff = np.linalg.norm(part.field[roi] - full.field[roi], axis=-1)
    assert np.median(diff) < tol / 1.5 and diff.mean() < tol
    assert np.linalg.norm(part.field[roi] - gt[roi], axis=-1).mean() < 2.5 * tol


@pytest.mark.parametrize("cls", [KrauseFlow, DISFlow, FarnebackFlow])
def test_empty_roi_and_bad_input(cls):
    prev, cur, _ = moved_pair(np.float32([[1, 0, 1], [0, 1, 0]]))
    flow = cls().estimate(prev, cur, roi=Mask(index=1, mask=np.zeros((H, W), bool)))
    assert flow.valid is not None and not flow.valid.any() and not flow.field.any()
    small = Frame(index=1, image=np.zeros((H, W - 2, 3), np.uint8))
    with pytest.raises(InputError, match="differ in size"):
        cls().estimate(prev, small)
    with pytest.raises(InputError, match="roi"):
        cls().estimate(prev, cur, roi=Mask(index=1, mask=np.ones((10, 10), bool)))


def test_bad_params_are_config_errors():
    with pytest.raises(ConfigError, match="odd"):
        KrauseFlow(block=8)
    with pytest.raises(ConfigError, match="preset"):
        DISFlow(preset="turbo")
    with pytest.raises(ConfigError, match="unknown key"):
        FarnebackFlow(window=3)


def test_krause_recovers_large_motion_through_the_pyramid():
    d = (13.6, -9.3)
    prev, cur, gt = moved_pair(np.float32([[1, 0, d[0]], [0, 1, d[1]]]))
    f = interior(KrauseFlow().estimate(prev, cur).field, 32)
    np.testing.assert_allclose(np.median(f.reshape(-1, 2), axis=0), d, atol=0.1)


# ---------------------------------------------------------------- flow_moments feature


from recogpose_core import Observation, flow_moments, silhouette_scale  # noqa: E402
from recogpose_plugins.features._flow_moments import FlowMoments  # noqa: E402


def person_mask(shape=(H, W), cx=110, cy=90):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    body = ((xx - cx) / 22.0) ** 2 + ((yy - cy) / 60.0) ** 2 < 1
    arm = (np.abs(xx - (cx + 26)) < 5) & (yy > cy - 35) & (yy < cy + 15)
    return body | arm


def test_flow_moments_feature_describe_and_abstain():
    fm = FlowMoments()
    assert fm.size == 10 and fm.names[0] == "Mx10"
    assert FlowMoments(moments="absolute").size == 12
    m = person_mask()
    rng = np.random.default_rng(3)
    field = rng.normal(0, 1, (H, W, 2)).astype(np.float32)
    obs = Observation(index=4, mask=Mask(index=4, mask=m), flow=Flow(index=4, field=field))
    d = fm.describe(obs)
    assert d.dtype == np.float32 and d.shape == (10,)
    np.testing.assert_allclose(d, flow_moments(field, m, scale=silhouette_scale(m)), rtol=1e-6)
    # only where the flow is valid
    valid = np.zeros((H, W), bool)
    valid[:, :110] = True
    dv = fm.describe(Observation(index=4, mask=Mask(index=4, mask=m), flow=Flow(index=4, field=field, valid=valid)))
    np.testing.assert_allclose(dv, flow_moments(field, m & valid, scale=silhouette_scale(m)), rtol=1e-6)
    # first frame: no flow -> zero vector, and the feature abstains (every entry ties)
    z = fm.describe(Observation(index=0, mask=Mask(index=0, mask=m)))
    assert z.shape == (10,) and not z.any()
    lib = rng.normal(size=(7, 10)).astype(np.float32)
    assert not fm.distances(z, lib).any()
    np.testing.assert_allclose(fm.distances(d, lib), np.linalg.norm(lib - d, axis=1), rtol=1e-5)
    np.testing.assert_allclose(fm.score(d, fm.prepare(lib), rows=np.array([2, 5])), fm.distances(d, lib)[[2, 5]], rtol=1e-5)
    with pytest.raises(InputError, match="rebuild the library"):
        fm.distances(d, lib[:, :6])
    with pytest.raises(InputError, match="same frames"):
        fm.describe(Observation(index=4, mask=Mask(index=4, mask=m[:-1]), flow=Flow(index=4, field=field)))


def test_estimated_flow_moments_pick_the_true_motion():
    """Krause flow of a textured silhouette gives moments close to the exact flow's, so D_F
    ranks the true motion first among candidate motions."""
    rng = np.random.default_rng(5)
    bg = texture(9)
    fg = texture(10) * 0.6 + 60
    m_prev = person_mask()
    centre = np.array([110.0, 90.0])

    def motion(angle_deg, shift):
        return cv2.getRotationMatrix2D(tuple(centre), angle_deg, 1.0) + np.float64([[0, 0, shift[0]], [0, 0, shift[1]]])

    def exact_field(A, mask):
        yy, xx = np.mgrid[:H, :W].astype(np.float64)
        inv = cv2.invertAffineTransform(A)
        f = np.stack([xx - (inv[0, 0] * xx + inv[0, 1] * yy + inv[0, 2]), yy - (inv[1, 0] * xx + inv[1, 1] * yy + inv[1, 2])], -1)
        return (f * mask[..., None]).astype(np.float32)

    candidates = [(-4.0, (1.5, 0.5)), (4.0, (1.5, 0.5)), (0.0, (1.5, 0.5)), (-7.0, (-2.0, 0.0)), (-2.0, (0.0, -1.0))]
    truth = 0
    A = motion(*candidates[truth])
    fg_cur = cv2.warpAffine(fg, A, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    m_cur = cv2.warpAffine(m_prev.astype(np.uint8), A, (W, H), flags=cv2.INTER_NEAREST).astype(bool)
    prev = to_frame(np.where(m_prev, fg, bg), 0, rng)
    cur = to_frame(np.where(m_cur, fg_cur, bg), 1, rng)
    flow = KrauseFlow().estimate(prev, cur, roi=Mask(index=1, mask=m_cur))
    fm = FlowMoments()
    query = fm.describe(Observation(index=1, mask=Mask(index=1, mask=m_cur), flow=flow))
    lib = []
    for ang, sh in candidates:
        Ac = motion(ang, sh)
        mc = cv2.warpAffine(m_prev.astype(np.uint8), Ac, (W, H), flags=cv2.INTER_NEAREST).astype(bool)
        lib.append(fm.describe(Observation(index=1, mask=Mask(index=1, mask=mc), flow=Flow(index=1, field=exact_field(Ac, mc)))))
    d = fm.distances(query, np.array(lib))
    assert int(np.argmin(d)) == truth
    # close in absolute terms too: within 25 % of the norm of the true moments
    assert d[truth] < 0.25 * np.linalg.norm(lib[truth])


def test_block_matching_flow_on_gray_arrays():
    from recogpose_plugins.flow import block_matching_flow

    prev = texture(4)
    cur = cv2.warpAffine(prev, np.float32([[1, 0, -3.25], [0, 1, 2.5]]), (W, H), flags=cv2.INTER_CUBIC,
                         borderMode=cv2.BORDER_REFLECT)
    f = block_matching_flow(prev, cur)
    assert f.shape == (H, W, 2) and f.dtype == np.float32
    np.testing.assert_allclose(np.median(interior(f).reshape(-1, 2), axis=0), (-3.25, 2.5), atol=0.05)
    with pytest.raises(InputError, match="one shape"):
        block_matching_flow(prev, cur[:-1])


@pytest.mark.parametrize("margin", [0, 5])
def test_small_roi_margin_keeps_valid_inside_computed(margin):
    prev, cur, gt = moved_pair(np.float32([[1, 0, 0.8], [0, 1, 0.4]]))
    roi = np.zeros((H, W), bool)
    roi[60:130, 90:140] = True
    flow = KrauseFlow(roi_margin=margin).estimate(prev, cur, roi=Mask(index=1, mask=roi))
    ys, xs = np.nonzero(flow.valid)
    assert xs.min() == 90 - margin and xs.max() == 139 + margin
    assert np.linalg.norm(flow.field[roi] - gt[roi], axis=-1).mean() < 0.25
