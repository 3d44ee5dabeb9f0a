"""`mhvcsp.geometry.placement.place_columns` (compiled) against the NumPy formulation it replaced, bit for bit."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.geometry.placement import Pose, place_columns, place_mhv, split_translation
from mhvcsp.geometry.rigid import rotation_2d
from mhvcsp.volumes.mhv import MHV

_OFF = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], dtype=np.float64)


def numpy_place(mhv: MHV, pivot, pose: Pose) -> MHV:
    """The previous `place_mhv`, verbatim in its arithmetic."""
    p = mhv.pitch
    R = rotation_2d(pose.phi)
    shift, frac = split_translation(pose.x, pose.y, p)
    c = np.asarray(pivot, dtype=np.float64)[:2] / p
    ijk = mhv.ijk
    new = np.ones(len(ijk), dtype=bool)
    new[1:] = np.any(ijk[1:, :2] != ijk[:-1, :2], axis=1)
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(ijk)))
    cols = ijk[starts, :2].astype(np.float64)
    (r00, r01), (r10, r11) = R
    u, v = cols[:, 0] + 0.5 - c[0], cols[:, 1] + 0.5 - c[1]
    ci = np.floor(r00 * u + r01 * v + frac[0])[:, None] + _OFF[:, 0]
    cj = np.floor(r10 * u + r11 * v + frac[1])[:, None] + _OFF[:, 1]
    du, dv = ci + (0.5 - frac[0]), cj + (0.5 - frac[1])
    hit = ((np.floor(r00 * du + r10 * dv + c[0]) == cols[:, :1])
           & (np.floor(r01 * du + r11 * dv + c[1]) == cols[:, 1:]))
    col_idx, which = np.nonzero(hit)
    target = np.stack([ci[col_idx, which], cj[col_idx, which]], axis=1).astype(np.int64)
    order = np.lexsort((target[:, 1], target[:, 0]))
    target, col_idx = target[order], col_idx[order]
    reps = counts[col_idx]
    total = int(reps.sum())
    src = np.repeat(starts[col_idx] - (np.cumsum(reps) - reps), reps) + np.arange(total)
    out = np.empty((total, 3), dtype=np.int32)
    out[:, 0] = np.repeat((target[:, 0] + shift[0]).astype(np.int32), reps)
    out[:, 1] = np.repeat((target[:, 1] + shift[1]).astype(np.int32), reps)
    out[:, 2] = ijk[src, 2]
    return MHV(pitch=p, tau=mhv.tau, ijk=out, t_start=mhv.t_start[src], t_end=mhv.t_end[src],
               frames=mhv.frames[src], facing=R @ mhv.facing, name=mhv.name)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1),
       st.one_of(st.floats(0.0, 360.0), st.sampled_from([0.0, 90.0, 180.0, 270.0, 45.0, 2.0])),
       st.sampled_from([0.01, 0.005, 0.02]))
def test_place_mhv_bit_identical_to_numpy(seed, phi, pitch):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    span = int(rng.integers(1, 40))
    ijk = np.unique(rng.integers(-span, span, (n, 3)), axis=0)
    occ = rng.random((len(ijk), 5)) < 0.6
    occ[:, 0] = True
    mhv = MHV.from_occupancy(ijk, occ, pitch=pitch, facing=(1.0, 0.3))
    pivot = rng.uniform(-1, 1, 3)
    pose = Pose(float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)), phi)
    got = place_mhv(mhv, pivot=pivot, pose=pose)
    want = numpy_place(mhv, pivot, pose)
    for name in ("ijk", "t_start", "t_end", "frames", "facing"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    target, col = place_columns(mhv, pivot=pivot, pose=pose)
    assert len(target) == len(np.unique(got.ijk[:, :2], axis=0))
    np.testing.assert_array_equal(target, np.unique(got.ijk[:, :2], axis=0))


def test_place_columns_empty_and_large_spread():
    empty = MHV.from_occupancy(np.zeros((0, 3), int), np.zeros((0, 2), bool), pitch=0.01)
    t, c = place_columns(empty, pivot=(0, 0, 0), pose=Pose(0.0, 0.0, 30.0))
    assert t.shape == (0, 2) and c.shape == (0,)
    # two far-apart columns: the dense counting sort falls back to a sort, same result
    far = MHV.from_occupancy(np.array([[0, 0, 0], [5000, -7000, 1]]), np.ones((2, 1), bool),
                             pitch=0.01)
    pose = Pose(1.0, 2.0, 33.0)
    got = place_mhv(far, pivot=(0.3, 0.1, 0), pose=pose)
    want = numpy_place(far, (0.3, 0.1, 0), pose)
    np.testing.assert_array_equal(got.ijk, want.ijk)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.01, 0.005]))
def test_placed_column_boxes_equal_box_of_place_columns(seed, pitch):
    """One compiled pass over several poses gives each pose's box of `place_columns` targets."""
    from mhvcsp.geometry.placement import placed_column_boxes

    rng = np.random.default_rng(seed)
    ijk = np.unique(rng.integers(-30, 30, (int(rng.integers(1, 300)), 3)), axis=0)
    mhv = MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=pitch)
    pivot = rng.uniform(-1, 1, 3)
    poses = [Pose(float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)),
                  float(rng.choice([rng.uniform(0, 360), 2.0 * rng.integers(0, 180)])))
             for _ in range(int(rng.integers(1, 8)))]
    boxes = placed_column_boxes(mhv, pivot=pivot, poses=poses)
    for pose, box in zip(poses, boxes):
        t, _ = place_columns(mhv, pivot=pivot, pose=pose)
        assert box.tolist() == [t[:, 0].min(), t[:, 0].max(), t[:, 1].min(), t[:, 1].max()]
    empty = MHV.from_occupancy(np.zeros((0, 3), int), np.zeros((0, 1), bool), pitch=pitch)
    assert (placed_column_boxes(empty, pivot=pivot, poses=poses).tolist()
            == [[0, -1, 0, -1]] * len(poses))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1),
       st.one_of(st.floats(0.0, 360.0), st.sampled_from([0.0, 90.0, 180.0, 270.0, 45.0, 2.0])))
def test_compact_and_sparse_footprints_bit_identical_to_numpy(seed, phi):
    """A body-like footprint (a filled blob with holes and stray columns, placed by the inverse
    scan) and the same spread far apart (placed by the forward test) against the NumPy
    formulation."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(-40, 40), np.arange(-40, 40), indexing="ij"), -1)
    g = g.reshape(-1, 2)
    r = rng.uniform(2, 30)
    keep = ((np.hypot(g[:, 0] - rng.uniform(-5, 5), g[:, 1] * rng.uniform(0.3, 1)) < r)
            & (rng.random(len(g)) < 0.95)) | (rng.random(len(g)) < 0.01)
    cols = g[keep] + rng.integers(-200, 200, 2)
    for spread in (1, 1000):
        ijk = np.concatenate([cols * spread, rng.integers(0, 5, (len(cols), 1))], axis=1)
        mhv = MHV.from_occupancy(ijk, np.ones((len(ijk), 2), bool), pitch=0.01)
        pivot = rng.uniform(-2, 2, 3)
        pose = Pose(float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)), phi)
        got = place_mhv(mhv, pivot=pivot, pose=pose)
        want = numpy_place(mhv, pivot, pose)
        np.testing.assert_array_equal(got.ijk, want.ijk)
