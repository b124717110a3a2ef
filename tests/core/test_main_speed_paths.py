"""Fast paths of the tracking process against their references, bit for bit (tiny synthetic inputs)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from recogpose_core import Flow, Mask
from recogpose_core.parallel import CompactArray, compact_array
from recogpose_core.silhouette import registered_image


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _flow_like(rng, h=37, w=53):
    field = np.zeros((h, w, 2), np.float32)
    field[9:21, 14:40] = rng.normal(size=(12, 26, 2)).astype(np.float32)
    field[10, 15] = (-0.0, np.nan)          # signed zero and a NaN inside the box survive
    field[20, 39] = (np.float32(1e-45), 0)  # a subnormal on the box's corner
    return field


@pytest.mark.parametrize("dtype", [np.bool_, np.uint8, np.float32, np.float64, np.int32])
def test_compact_array_roundtrip_bits(dtype):
    rng = np.random.default_rng(3)
    a = np.zeros((29, 41), dtype)
    a[5:11, 7:30] = rng.integers(0, 2 if dtype == np.bool_ else 200, size=(6, 23)).astype(dtype)
    c = pickle.loads(pickle.dumps(compact_array(a)))  # as it crosses the pipe
    out = c.expand()
    assert _same_bits(out, a)
    assert out.flags.c_contiguous and out.flags.writeable and out.flags.owndata


def test_compact_array_keeps_only_the_box():
    rng = np.random.default_rng(4)
    field = _flow_like(rng)
    c = compact_array(field)
    assert c.box == (9, 21, 14, 40)
    assert c.data.nbytes == 12 * 26 * 2 * 4
    assert _same_bits(c.expand(), field)
    # the -0.0 at the box's corner keeps the box: all-zero *bytes* only count as zero
    g = np.zeros((8, 8, 2), np.float32)
    g[7, 7, 1] = -0.0
    assert compact_array(g).box == (7, 8, 7, 8)
    assert _same_bits(compact_array(g).expand(), g)


def test_compact_array_bool_bits_packed():
    m = np.zeros((40, 30), bool)
    m[3:37, 2:29] = np.random.default_rng(5).random((34, 27)) > 0.4
    c = compact_array(m)
    assert c.data.dtype == np.uint8 and c.data.size == -(-34 * 27 // 8)
    assert _same_bits(c.expand(), m)


def test_compact_array_empty_and_full():
    z = np.zeros((6, 5, 2), np.float32)
    assert compact_array(z).box == (0, 0, 0, 0)
    assert _same_bits(compact_array(z).expand(), z)
    f = np.ones((6, 5), bool)
    assert compact_array(f).box == (0, 6, 0, 5)
    assert _same_bits(compact_array(f).expand(), f)
    e = np.zeros((0, 4), np.uint8)
    assert _same_bits(compact_array(e).expand(), e)


def test_compact_array_non_contiguous_input():
    rng = np.random.default_rng(6)
    base = rng.normal(size=(20, 30, 2)).astype(np.float32)
    base[:5] = 0
    view = base[:, ::2]  # strided
    assert _same_bits(compact_array(view).expand(), np.ascontiguousarray(view))


def test_compact_array_rejects_bad_input():
    with pytest.raises(ValueError):
        compact_array(np.zeros(5))
    with pytest.raises(ValueError):
        compact_array(np.empty((2, 2), object))


def test_pack_planes_roundtrip_mask_and_flow():
    from recogpose_core._pipeline import _pack_planes, _unpack_planes

    rng = np.random.default_rng(7)
    field = _flow_like(rng)
    valid = np.zeros(field.shape[:2], bool)
    valid[9:21, 14:40] = True
    flow = Flow(index=4, field=field, valid=valid)
    mask = Mask(index=4, mask=np.abs(field[..., 0]) > 0.5)
    for item in (mask, flow, Flow(index=2, field=field)):
        back = _unpack_planes(pickle.loads(pickle.dumps(_pack_planes(item))))
        assert type(back) is type(item) and back.index == item.index
        if isinstance(item, Mask):
            assert _same_bits(back.mask, item.mask)
        else:
            assert _same_bits(back.field, item.field)
            assert (back.valid is None) == (item.valid is None)
            if item.valid is not None:
                assert _same_bits(back.valid, item.valid)
    assert _pack_planes(None) is None and _unpack_planes(None) is None


def test_flow_boxes_come_back_through_shared_slots_bit_for_bit():
    """With ``ByteSlots`` the flow field's box travels in slot ``k`` (the pipe carries only where
    it is) and comes back bit for bit, also in a forked child; a field larger than a slot, and
    an all-zero field, travel as before; the slots refuse bad sizes."""
    import multiprocessing

    from recogpose_core._pipeline import _pack_planes, _unpack_planes
    from recogpose_core.parallel import ByteSlots

    rng = np.random.default_rng(9)
    field = _flow_like(rng)
    field[12, 20] = (-0.0, np.nan)  # -0.0 and NaN inside the box survive
    slots = ByteSlots(field.nbytes, depth=2)
    flows = [Flow(index=i, field=np.roll(field, i, axis=1)) for i in range(6)]
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue(maxsize=2)

    def child():
        for k, f in enumerate(flows):
            q.put(_pack_planes(f, slots=slots, k=k))

    p = ctx.Process(target=child)
    p.start()
    try:
        for k, f in enumerate(flows):
            packed = q.get(timeout=30)
            assert packed[2][0] == "slot"  # not pickled bytes
            back = _unpack_planes(packed, slots=slots, k=k)
            assert _same_bits(back.field, f.field) and not back.field.flags.writeable
    finally:
        p.join(timeout=30)
    small = ByteSlots(16, depth=1)
    big = _pack_planes(flows[0], slots=small, k=0)
    assert not isinstance(big[2], tuple) and _same_bits(_unpack_planes(big, slots=small, k=0).field, flows[0].field)
    zero = _pack_planes(Flow(index=0, field=np.zeros_like(field)), slots=slots, k=3)
    assert _same_bits(_unpack_planes(zero, slots=slots, k=3).field, np.zeros_like(field))
    with pytest.raises(ValueError, match="depth"):
        ByteSlots(8, depth=0)
    with pytest.raises(ValueError, match="nbytes"):
        ByteSlots(-1, depth=1)


def test_registered_image_matches_the_written_out_projection():
    rng = np.random.default_rng(8)
    joints = rng.normal(size=(3, 20, 3))
    reg = np.array([41.7, 300.25, 211.5])
    s, tx, ty = reg
    ref = np.stack([tx + s * joints[..., 0], ty - s * joints[..., 1]], axis=-1)
    assert _same_bits(registered_image(joints, reg), ref)
    # float32 registration and joints (a pool's dtype): the same bits as the two expressions
    j32, r32 = joints[0].astype(np.float32), reg.astype(np.float32)
    out = np.empty((20, 2), np.float64)
    out[:, 0] = r32[1] + r32[0] * j32[:, 0]
    out[:, 1] = r32[2] - r32[0] * j32[:, 1]
    got = np.empty((20, 2), np.float64)
    got[:] = registered_image(j32, r32)
    assert _same_bits(got, out)


def test_fresh_copy_equals_deepcopy():
    import copy

    from recogpose_core import Boundary
    from recogpose_core._pipeline import _fresh_copy, _pack_planes
    from recogpose_core._video import WorkingScale

    rng = np.random.default_rng(9)
    b = Boundary(contour=rng.integers(0, 50, (12, 2)).astype(np.int32), chain=rng.integers(0, 8, 12).astype(np.uint8),
                 points=rng.random((5, 2)).astype(np.float32))
    m = Mask(index=3, mask=rng.random((9, 7)) > 0.5)
    item = pickle.loads(pickle.dumps((3, None, _pack_planes(m), b, [1.5, {"a": np.arange(3.0)}], None,
                                      WorkingScale((20, 30), (10, 15)), 0.25)))
    ref, got = copy.deepcopy(item), _fresh_copy(item)
    assert pickle.dumps(ref) == pickle.dumps(got)
    assert got[3].points is not item[3].points and got[3].points.flags.owndata
    assert _same_bits(got[3].contour, item[3].contour) and got[6] == item[6]


def test_bench_speed_other_split_by_process():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_speed import other_cpu_ms

    rec = {"front": "process", "n_frames": 10, "cpu_s": 3.0, "main_cpu_s": 1.2, "front_cpu_s": 1.8,
           "stage_cpu_s": {"segment": 0.5, "flow": 0.1, "features": 0.05, "retrieve": 0.25, "startup_fit": 0.7,
                           "chain": 0.6, "smooth": 0.1}}
    assert other_cpu_ms(rec) == pytest.approx(70.0)
    assert other_cpu_ms(rec, "main") == pytest.approx(50.0)    # 1.2 - chain - smooth
    assert other_cpu_ms(rec, "front") == pytest.approx(20.0)   # 1.8 - segment, flow, features, retrieve, fit
    rec_thread = dict(rec, front="thread")
    assert np.isnan(other_cpu_ms(rec_thread, "main"))
