"""Building MHVs from meshes: closed-form times, swept volumes, roots, caching, warnings."""
from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from mhvcsp.errors import SegmentError
from mhvcsp.volumes.mhv import (
    MHV,
    NonIntervalWarning,
    build_actor_volumes,
    build_mhv,
    frame_roots,
    mean_facing,
    mhv_from_voxels,
)
from mhvcsp.volumes.voxel import union_voxels, voxel_centers, voxelize

P = 0.01
R = 0.1
BASE = trimesh.creation.icosphere(subdivisions=3, radius=R)
START = np.array([0.0123, 0.0047, 0.5])
STEP = np.array([0.013, 0.0, 0.0])


def ball_at(c):
    m = BASE.copy()
    m.apply_translation(c)
    return m


def inside_base(points):
    """Exact inside test of the convex base polyhedron (centred at the origin), whose
    vertices lie on the sphere of radius R."""
    n = BASE.face_normals
    d = np.einsum("ij,ij->i", n, BASE.triangles[:, 0])
    out = np.zeros(len(points), bool)
    near = np.flatnonzero(np.einsum("ij,ij->i", points, points) < R * R * (1 + 1e-9))
    out[near] = (points[near] @ n.T < d).all(axis=1)
    return out


@pytest.fixture(scope="module")
def moving():
    tau = 20
    centers = [START + t * STEP for t in range(tau)]
    return tau, centers, [ball_at(c) for c in centers]


def test_straight_line_times_are_exact(moving):
    tau, centers, meshes = moving
    mhv = build_mhv(meshes, range(tau), pitch=P, name="ball")
    assert mhv.tau == tau and mhv.non_interval == 0
    # closed form: voxel x is occupied at frame t iff its centre minus the ball centre is
    # inside the polyhedron; along a straight line that set of frames is one interval
    lo, hi = mhv.bounds
    grid = np.stack(np.meshgrid(*[np.arange(a - 1, b + 2) for a, b in zip(lo, hi)],
                                indexing="ij"), -1).reshape(-1, 3)
    c = voxel_centers(grid, P)
    occ = np.stack([inside_base(c - ct) for ct in centers], axis=1)
    ref = MHV.from_occupancy(grid, occ, pitch=P)
    assert np.array_equal(mhv.ijk, ref.ijk)
    assert np.array_equal(mhv.t_start, ref.t_start)
    assert np.array_equal(mhv.t_end, ref.t_end)
    assert np.array_equal(mhv.frames, ref.frames)
    # a voxel on the path: first and last frame its centre is inside
    on_path = np.floor((START + np.array([0.1, 0, 0])) / P).astype(int)
    x = voxel_centers(on_path[None], P)[0]
    t_in = [t for t in range(tau) if inside_base((x - centers[t])[None])[0]]
    row = np.flatnonzero((mhv.ijk == on_path).all(axis=1))[0]
    assert (mhv.t_start[row], mhv.t_end[row]) == (t_in[0], t_in[-1])


def test_swept_capsule_volume_and_root(moving):
    tau, centers, meshes = moving
    mhv = build_mhv(meshes, range(tau), pitch=P)
    L = np.linalg.norm(centers[-1] - centers[0])
    capsule = np.pi * R**2 * L + 4 / 3 * np.pi * R**3
    assert abs(len(mhv) * P**3 / capsule - 1) < 0.03
    assert np.allclose(mhv.root, (centers[0] + centers[-1]) / 2, atol=1e-3)


def test_frame_roots_follow_the_ball(moving):
    tau, centers, meshes = moving
    stick = [trimesh.creation.box(extents=(0.02, 0.02, 0.3)) for _ in range(tau)]
    for t, s in enumerate(stick):
        s.apply_translation(centers[t] + [0, 0, 0.1])
    actor = SimpleNamespace(name="A", parts={"body": meshes, "stick": stick},
                            head=SimpleNamespace(eye=np.zeros((tau, 3)), gaze=np.ones((tau, 3))))
    frames = [0, 3, 3, 7, 19]
    roots = frame_roots(SimpleNamespace(name="A", parts={"body": meshes}, head=None), frames,
                        pitch=P)
    assert roots.shape == (5, 3)
    assert np.allclose(roots, [centers[f] for f in frames], atol=5e-4)
    both = frame_roots(actor, frames, pitch=P)
    for f, r in zip(frames, both):
        u = union_voxels([voxelize(meshes[f], P), voxelize(stick[f], P)])
        assert np.allclose(r, voxel_centers(u, P).mean(axis=0))


def test_static_box_spans_the_whole_segment():
    box = trimesh.creation.box(bounds=[[0.0031, 0.0052, 0.0], [0.2012, 0.1023, 0.4]])
    tau = 70  # more than one 64-bit word of frame bits
    mhv = build_mhv([box], [0] * tau, pitch=P, name="box")
    assert len(mhv) == 20 * 9 * 40  # centres 0.005..0.195, 0.015..0.095, 0.005..0.395
    assert (mhv.t_start == 0).all() and (mhv.t_end == tau - 1).all()
    assert mhv.non_interval == 0
    assert mhv.occupancy.all()


def test_forth_and_back_is_not_one_interval():
    meshes = [ball_at(START + t * np.array([0.03, 0, 0])) for t in range(10)]
    frames = list(range(10)) + list(range(8, -1, -1))
    with pytest.warns(NonIntervalWarning, match="not one-directional"):
        mhv = build_mhv(meshes, frames, pitch=P, name="A/ball")
    assert mhv.non_interval > 0
    assert mhv.non_interval == MHV.from_occupancy(mhv.ijk, mhv.occupancy, pitch=P).non_interval
    # voxels of the start position are occupied at both ends
    row = np.flatnonzero((mhv.ijk == np.floor(START / P).astype(int)).all(axis=1))[0]
    assert mhv.t_start[row] == 0 and mhv.t_end[row] == len(frames) - 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_mhv(meshes, frames, pitch=P, non_interval_warn=None)


def test_actor_volumes_cache_each_source_frame_once(moving):
    tau, centers, meshes = moving
    loads = []

    class Seq:
        def __init__(self, ms, tag):
            self.ms, self.tag = ms, tag

        def __len__(self):
            return len(self.ms)

        def __getitem__(self, k):
            loads.append((self.tag, k))
            return self.ms[k]

    stick = [trimesh.creation.box(extents=(0.02, 0.02, 0.3)).apply_translation(c) for c in centers]
    gaze = np.tile([0.0, 2.0, 0.5], (tau, 1))
    gaze[::2] = [1.0, 0.0, 0.0]
    eye = np.arange(tau * 3, dtype=float).reshape(tau, 3)
    actor = SimpleNamespace(name="B", parts={"body": Seq(meshes, "body"),
                                             "sword": Seq(stick, "sword")},
                            head=SimpleNamespace(eye=eye, gaze=gaze))
    frames = [0, 0, 1, 1, 2, 4, 4, 4]
    vols = build_actor_volumes(actor, frames, pitch=P)
    assert sorted(loads) == sorted({(tag, f) for tag in ("body", "sword") for f in frames})
    assert list(vols.parts) == ["body", "sword"]
    assert vols.parts["sword"].name == "B/sword" and vols.name == "B"
    assert np.array_equal(vols.eye, eye[frames]) and np.array_equal(vols.gaze, gaze[frames])
    assert np.allclose(vols.parts["body"].facing, mean_facing(gaze[frames]))
    assert np.allclose(mean_facing(gaze[frames]), np.array([3, 1]) / np.hypot(3, 1))
    assert vols.tau == len(frames)
    body = build_mhv(meshes, frames, pitch=P)
    assert np.array_equal(vols.parts["body"].ijk, body.ijk)
    assert np.array_equal(vols.parts["body"].frames, body.frames)
    assert len(vols.whole) >= len(body)
    with pytest.raises(SegmentError, match="frame 20"):
        build_actor_volumes(actor, [0, 20], pitch=P)


def test_callable_source_and_bad_frames(moving):
    tau, centers, meshes = moving
    a = build_mhv(lambda k: meshes[k], [2, 3], pitch=P)
    b = build_mhv(meshes, [2, 3], pitch=P)
    assert np.array_equal(a.ijk, b.ijk) and np.array_equal(a.frames, b.frames)
    with pytest.raises(SegmentError, match="no frames"):
        build_mhv(meshes, [], pitch=P)
    with pytest.raises(SegmentError, match="-1"):
        build_mhv(meshes, [-1], pitch=P)
    with pytest.raises(TypeError):
        build_mhv(42, [0], pitch=P)


voxel_sets = st.lists(
    st.lists(st.tuples(*[st.integers(-3, 3)] * 3), max_size=12).map(
        lambda v: np.array(v, dtype=np.int64).reshape(-1, 3)),
    min_size=1, max_size=70,
)


@settings(max_examples=60, deadline=None)
@given(voxel_sets, st.data(), st.booleans(), st.sampled_from([np.int64, np.int32]),
       st.integers(0, 3))
def test_fast_builder_equals_from_frames(frame_sets, data, dense, dtype, e_t):
    # repeated frames as the same object, as build_mhv hands them on (int32 from voxelize)
    frame_sets = [a.astype(dtype) for a in frame_sets]
    order = data.draw(st.lists(st.integers(0, len(frame_sets) - 1), min_size=1, max_size=80))
    frames = [frame_sets[i] for i in order]
    import mhvcsp.volumes.mhv as mhv_module

    saved = mhv_module._DENSE_CELLS
    mhv_module._DENSE_CELLS = saved if dense else 0  # the sorting path for huge boxes
    try:
        fast = mhv_from_voxels(frames, pitch=0.02, facing=(0, 3), non_interval_warn=None,
                               e_t=e_t)
    finally:
        mhv_module._DENSE_CELLS = saved
    slow = MHV.from_frames(frames, pitch=0.02, facing=(0, 3), e_t=e_t)  # the obvious closing
    for attr in ("ijk", "t_start", "t_end", "frames", "facing"):
        assert np.array_equal(getattr(fast, attr), getattr(slow, attr)), attr
    assert fast.tau == slow.tau
    assert fast.non_interval == MHV.from_frames(frames, pitch=0.02, e_t=e_t).non_interval
    if any(len(a) for a in frames):   # any box holding the voxels gives the same MHV
        allv = np.concatenate(frames)
        grow = np.array(data.draw(st.lists(st.integers(0, 2), min_size=6, max_size=6)))
        box = (allv.min(axis=0) - grow[:3], allv.max(axis=0) + grow[3:])
        boxed = mhv_from_voxels(frames, pitch=0.02, facing=(0, 3), non_interval_warn=None,
                                e_t=e_t, box=box)
        for attr in ("ijk", "t_start", "t_end", "frames"):
            assert np.array_equal(getattr(boxed, attr), getattr(slow, attr)), attr
        assert boxed.non_interval == fast.non_interval


@pytest.mark.parametrize("tau", [60, 61, 62, 63, 64, 65])
@pytest.mark.parametrize("e_t", [1, 3])
def test_fast_builder_closing_at_the_word_end(tau, e_t):
    """The closing in `lut.sort_rows` (one word, every ``t_end + e_t < 64``) and after it
    (`close_bits`) where that does not hold: the obvious closing either way."""
    rng = np.random.default_rng(tau * 10 + e_t)
    cells = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3)], np.int32)
    frames = [cells[rng.random(len(cells)) < 0.6] for _ in range(tau)]
    fast = mhv_from_voxels(frames, pitch=0.02, non_interval_warn=None, e_t=e_t)
    slow = MHV.from_frames(frames, pitch=0.02, e_t=e_t)
    for attr in ("ijk", "t_start", "t_end", "frames"):
        assert np.array_equal(getattr(fast, attr), getattr(slow, attr)), attr
    assert fast.non_interval == MHV.from_frames(frames, pitch=0.02, e_t=e_t).non_interval


@pytest.mark.parametrize("shuffled", [False, True])
def test_union_on_bit_masks_matches_dense_union(shuffled):
    """`MHV.union` and `ActorVolumes.whole` (sorted rows merged, or sorted keys when some MHV's
    rows are not in order; OR of masks) equal the union of unpacked occupancies."""
    from mhvcsp.volumes.mhv import MHV, ActorVolumes

    rng = np.random.default_rng(3)
    for tau in (1, 64, 130):
        vols = []
        for n in (400, 300, 0, 50):
            ijk = np.unique(rng.integers(0, 12, (n, 3)), axis=0).reshape(-1, 3)
            occ = rng.random((len(ijk), tau)) < 0.3
            occ[:, 0] |= ~occ.any(axis=1)
            vols.append(MHV.from_occupancy(ijk, occ, pitch=0.01))
        if shuffled:   # rows out of order (not an MHV's contract, but the union copes)
            v = vols[1]
            order = rng.permutation(len(v))
            vols[1] = MHV(pitch=v.pitch, tau=v.tau, ijk=v.ijk[order], t_start=v.t_start[order],
                          t_end=v.t_end[order], frames=v.frames[order])
        ijk = np.concatenate([v.ijk for v in vols])
        occ = np.concatenate([v.occupancy for v in vols])
        keys, inv = np.unique(ijk, axis=0, return_inverse=True)
        merged = np.zeros((len(keys), tau), bool)
        np.logical_or.at(merged, inv.reshape(-1), occ)
        ref = MHV.from_occupancy(keys, merged, pitch=0.01)
        whole = ActorVolumes(name="A", parts=dict(zip("abcd", vols)), eye=np.zeros((tau, 3)),
                             gaze=np.tile([1.0, 0.0, 0.0], (tau, 1))).whole
        pair = vols[0].union(vols[1])
        keys2, inv2 = np.unique(np.concatenate([v.ijk for v in vols[:2]]), axis=0,
                                return_inverse=True)
        merged2 = np.zeros((len(keys2), tau), bool)
        np.logical_or.at(merged2, inv2.reshape(-1), np.concatenate([v.occupancy for v in vols[:2]]))
        ref2 = MHV.from_occupancy(keys2, merged2, pitch=0.01)
        for u, want in ((whole, ref), (pair, ref2)):
            for name in ("ijk", "t_start", "t_end", "frames"):
                np.testing.assert_array_equal(getattr(u, name), getattr(want, name))
                assert getattr(u, name).dtype == getattr(want, name).dtype


def test_frames_from_files_equal_frames_from_meshes(moving, tmp_path):
    """A `MeshSequence` of files is voxelised from its cached arrays, on threads: the MHVs and
    roots are those of the loaded meshes, one at a time, bit for bit."""
    from mhvcsp.inputs.sequence import MeshSequence, load_mesh
    from mhvcsp.synth import write_ply

    tau, centers, meshes = moving
    for t, m in enumerate(meshes):
        write_ply(tmp_path / f"ball_{t:04d}.ply", m.vertices * 1000.0, m.faces,
                  np.zeros((len(m.vertices), 3), np.uint8))
        stick = trimesh.creation.box(extents=(0.02, 0.3, 0.02))
        stick.apply_translation(centers[t] * [1, 1, -1] + [0, 0.1, 0.0])
        write_ply(tmp_path / f"stick_{t:04d}.ply", stick.vertices * 1000.0, stick.faces,
                  np.zeros((8, 3), np.uint8))
    seqs = {p: MeshSequence.from_source(str(tmp_path / f"{p}_{{frame:04d}}.ply"), units="mm",
                                        up="y") for p in ("ball", "stick")}
    loaded = {p: [load_mesh(s.path(k), units="mm", up="y") for k in range(tau)]
              for p, s in seqs.items()}
    frames = [0, 2, 2, 5, 9, 13, 19]
    head = SimpleNamespace(eye=np.zeros((tau, 3)), gaze=np.ones((tau, 3)))
    files = SimpleNamespace(name="A", parts={"body": seqs["ball"], "stick": seqs["stick"]},
                            head=head)
    plain = SimpleNamespace(name="A", parts={"body": loaded["ball"], "stick": loaded["stick"]},
                            head=head)
    a = build_actor_volumes(files, frames, pitch=P, workers=2)
    b = build_actor_volumes(plain, frames, pitch=P, workers=1)
    for part in ("body", "stick"):
        for attr in ("ijk", "t_start", "t_end", "frames"):
            x, y = getattr(a.parts[part], attr), getattr(b.parts[part], attr)
            assert x.dtype == y.dtype and np.array_equal(x, y), (part, attr)
    ra = frame_roots(files, frames, pitch=P, workers=2)
    rb = frame_roots(plain, frames, pitch=P, workers=1)
    assert ra.tobytes() == rb.tobytes()
    u = union_voxels([voxelize(loaded["ball"][5], P), voxelize(loaded["stick"][5], P)])
    assert np.array_equal(ra[3], (u.sum(axis=0, dtype=np.int64) / len(u) + 0.5) * P)


@pytest.mark.parametrize("dense", [True, False])
def test_whole_actor_is_the_union_of_its_parts_one_after_another(dense, monkeypatch):
    import mhvcsp.volumes.mhv as mhv_module
    from mhvcsp.volumes.mhv import ActorVolumes

    if not dense:
        monkeypatch.setattr(mhv_module, "_DENSE_CELLS", 0)
    rng = np.random.default_rng(5)
    tau = 70
    parts = {}
    for name, n, off in (("body", 500, 0), ("sword", 80, 9), ("glove", 0, 0), ("hat", 60, -4)):
        ijk = np.unique(rng.integers(off, off + 10, (n, 3)), axis=0).reshape(-1, 3)
        occ = rng.random((len(ijk), tau)) < 0.2
        occ[:, 3] |= ~occ.any(axis=1)
        parts[name] = MHV.from_occupancy(ijk, occ, pitch=P, name=f"A/{name}")
    gaze = np.tile([0.0, 1.0, 0.2], (tau, 1))
    whole = ActorVolumes(name="A", parts=parts, eye=np.zeros((tau, 3)), gaze=gaze).whole
    chained = parts["body"].union(parts["sword"]).union(parts["glove"]).union(parts["hat"])
    for attr in ("ijk", "t_start", "t_end", "frames"):
        x, y = getattr(whole, attr), getattr(chained, attr)
        assert x.dtype == y.dtype and np.array_equal(x, y), attr
    assert whole.name == "A" and np.allclose(whole.facing, [0.0, 1.0])


def _square_warning_on_odd(x):
    import warnings

    if x == 13 or x == 25:
        raise ValueError(f"item {x} is bad")
    if x % 2:
        warnings.warn(f"odd {x}", UserWarning, stacklevel=2)
    return x * x


def test_forked_map_is_the_plain_map_with_warnings_and_the_first_error_in_order():
    from mhvcsp.parallel import forked_map

    items = list(range(12))
    with pytest.warns(UserWarning) as record:
        assert forked_map(_square_warning_on_odd, items, 2) == [x * x for x in items]
    assert [str(w.message) for w in record] == [f"odd {x}" for x in items if x % 2]
    items = list(range(40))   # 13 and 25 fail, in chunks 5 and 1 of 8: 13 is reported
    with pytest.warns(UserWarning) as record, pytest.raises(ValueError, match="item 13 is bad"):
        forked_map(_square_warning_on_odd, items, 2)
    assert [str(w.message) for w in record] == [f"odd {x}" for x in range(13) if x % 2]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_bounds_are_the_plain_min_and_max(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 200))
    ijk = np.unique(rng.integers(-60, 60, (n, 3)), axis=0)
    m = MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=0.01, facing=(1.0, 0.0))
    got = m.bounds
    want = np.stack([ijk.min(axis=0), ijk.max(axis=0)]) if n else np.zeros((2, 3))
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int64 and m.bounds is got


def test_flicker_closing_on_a_sphere_with_dropped_frames():
    """A still sphere whose frame 7 is lost (re-meshing flicker): with e_t = 1 every voxel is
    occupied at all 20 frames again (t_start = 0, t_end = 19, one interval); two lost frames
    are longer than e_t = 1 and stay open, and e_t = 0 closes nothing."""
    tau = 20
    full = voxelize(ball_at(START), P)
    empty = np.zeros((0, 3), np.int32)
    frames = [empty if t == 7 else full for t in range(tau)]
    closed = mhv_from_voxels(frames, pitch=P, e_t=1)
    assert len(closed) == len(full)
    assert (closed.t_start == 0).all() and (closed.t_end == tau - 1).all()
    assert closed.occupancy.all() and closed.non_interval == 0
    with pytest.warns(NonIntervalWarning):
        raw = mhv_from_voxels(frames, pitch=P, e_t=0)
    assert raw.non_interval == len(full) and not raw.occupancy[:, 7].any()
    two = [empty if t in (7, 8) else full for t in range(tau)]
    with pytest.warns(NonIntervalWarning):
        still_open = mhv_from_voxels(two, pitch=P, e_t=1)
    assert still_open.non_interval == len(full)
    assert not still_open.occupancy[:, 7:9].any() and still_open.occupancy[:, 9:].all()
    assert mhv_from_voxels(two, pitch=P, e_t=2).occupancy.all()


def test_flicker_closing_keeps_the_closed_form_times_of_a_moving_sphere(moving):
    """The moving sphere with frame 7 lost and e_t = 2: every voxel whose closed-form interval
    spans frames 6..8 gets back exactly the occupancy of the complete capture."""
    tau, centers, meshes = moving
    vox = [voxelize(m, P) for m in meshes]
    complete = mhv_from_voxels(vox, pitch=P)
    lost = mhv_from_voxels([np.zeros((0, 3), np.int32) if t == 7 else v for t, v in enumerate(vox)],
                           pitch=P, e_t=2, non_interval_warn=None)
    assert complete.non_interval == 0 and lost.non_interval == 0
    spans = (complete.t_start <= 6) & (complete.t_end >= 8)
    keys = {tuple(r): n for n, r in enumerate(lost.ijk.tolist())}
    rows = np.array([keys[tuple(r)] for r in complete.ijk[spans].tolist()])
    np.testing.assert_array_equal(lost.frames[rows], complete.frames[spans])
    np.testing.assert_array_equal(lost.t_start[rows], complete.t_start[spans])
    np.testing.assert_array_equal(lost.t_end[rows], complete.t_end[spans])


def test_batched_actor_volumes_equal_separate_builds(moving):
    """`iter_actor_volumes` over several requests (one thread pool, MHV building overlapping
    the next request's voxelising) gives each request's separate `build_actor_volumes`, in
    order, bit for bit; a bad request fails before any work, naming its frame."""
    from mhvcsp.volumes.mhv import iter_actor_volumes

    tau, centers, meshes = moving
    stick = [trimesh.creation.box(extents=(0.02, 0.02, 0.3)).apply_translation(c) for c in centers]
    head = SimpleNamespace(eye=np.zeros((tau, 3)), gaze=np.tile([1.0, 0.5, 0.0], (tau, 1)))
    one = SimpleNamespace(name="A", parts={"body": meshes, "stick": stick}, head=head)
    two = SimpleNamespace(name="B", parts={"stick": stick}, head=head)
    requests = [(one, [0, 1, 1, 4], dict(pitch=P)), (two, [3, 2, 5], dict(pitch=P, e_t=1)),
                (one, [7, 9, 11, 13, 15], dict(pitch=P, name="C", e_t=2))]
    for workers in (1, 2, 3):
        got = list(iter_actor_volumes(requests, workers=workers))
        assert [g.name for g in got] == ["A", "B", "C"]
        for g, (actor, frames, opts) in zip(got, requests):
            want = build_actor_volumes(actor, frames, workers=1, **opts)
            assert list(g.parts) == list(want.parts)
            for part in want.parts:
                for attr in ("ijk", "t_start", "t_end", "frames", "facing"):
                    x, y = getattr(g.parts[part], attr), getattr(want.parts[part], attr)
                    assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (part, attr)
    with pytest.raises(SegmentError, match="frame 20"):
        iter_actor_volumes(requests + [(two, [1, 20], dict(pitch=P))]).__next__()


@pytest.mark.parametrize("window", [None, 1, 3, 100])
def test_ahead_keeps_order_and_raises_the_first_failure_in_order(window):
    import threading
    import time

    from mhvcsp.parallel import ahead

    started = []
    lock = threading.Lock()

    def fn(x):
        with lock:
            started.append(x)
        time.sleep(0.001 * (x % 3))
        if x in (7, 5) and window != 100:
            raise ValueError(f"bad {x}")
        return x * x

    items = list(range(12))
    with ahead(fn, items, 2, window=window) as results:
        if window == 100:
            assert list(results) == [x * x for x in items]
        else:
            assert [next(results) for _ in range(5)] == [x * x for x in range(5)]
            with pytest.raises(ValueError, match="bad 5"):
                next(results)
            if window is not None:   # never more than `window` items ahead of the consumer
                assert max(started) < 6 + window


@pytest.mark.parametrize("tau", [1, 5, 23, 60, 62, 64, 65, 130])
@pytest.mark.parametrize("e_t", [0, 1, 2, 5, 63, 70])
def test_closing_on_bits_equals_the_closing_frame_by_frame(tau, e_t):
    """`close_bits` (bit-parallel for a one-word voxel whose ``t_end + e_t`` stays in the word,
    frame by frame otherwise) against `close_occupancy`, the obvious closing, with the counts."""
    from mhvcsp.volumes.closing import close_bits, close_occupancy
    from mhvcsp.volumes.mhv import pack_frames

    rng = np.random.default_rng(1000 * tau + e_t)
    occ = rng.random((400, tau)) < rng.choice([0.15, 0.5, 0.9], size=(400, 1))
    occ[0] = False
    occ[0, [0, tau - 1]] = True          # the first and the last frame
    occ[1] = True
    occ = occ[occ.any(axis=1)]
    bits = pack_frames(occ, tau)
    t_start = np.argmax(occ, axis=1).astype(np.int32)
    t_end = (tau - 1 - np.argmax(occ[:, ::-1], axis=1)).astype(np.int32)
    closed, count = close_bits(bits, t_start, t_end, e_t)
    want = close_occupancy(occ, e_t)
    assert np.array_equal(closed, pack_frames(want, tau))
    assert np.array_equal(count, want.sum(axis=1))
    assert np.array_equal(bits, pack_frames(occ, tau))   # the input is not modified


@pytest.mark.parametrize("seed", range(6))
def test_root_is_the_mean_of_the_centres_bit_for_bit(seed):
    """`MHV.root` (`lut.centroid`, no array of centres) is ``centers.mean(axis=0)`` exactly."""
    rng = np.random.default_rng(seed)
    n = int(rng.choice([1, 2, 7, 1000, 250_000]))
    ijk = np.unique(rng.integers(-400, 400, (n, 3)), axis=0).astype(np.int32)
    m = MHV(pitch=float(rng.choice([0.01, 0.013, 0.02])), tau=1, ijk=ijk,
            t_start=np.zeros(len(ijk), np.int32), t_end=np.zeros(len(ijk), np.int32),
            frames=np.ones((len(ijk), 1), np.uint64))
    fast = m.root
    assert "centers" not in m.__dict__
    assert fast.tobytes() == m.centers.mean(axis=0).tobytes()
