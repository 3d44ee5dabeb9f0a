"""Fast paths of the interaction stage and of the per-rotation costs against obvious ones."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.constraints import Interaction, KeyProblem
from mhvcsp.constraints.dictionary import interaction_type
from mhvcsp.volumes.mhv import MHV
from mhvcsp.search import bits, cascade, columns, interaction, kernels, memory
from mhvcsp.tolerances import Tolerances

from test_search import _placed_columns, _problem_strategy, actor, assert_exact

P = 0.01
PER_FRAME = [interaction_type("lateral&lateral", m) for m in ("always", "sometimes")]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_voxel_runs_equal_field_runs(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((int(rng.integers(1, 8)), int(rng.integers(1, 70)),
                      int(rng.integers(1, 5)))) < 0.4
    org = rng.integers(-5, 5, 3)
    want_runs, want_start, z0 = bits.field_runs(occ, org)
    vox = np.argwhere(occ) + org
    vox = np.concatenate([vox, vox[: len(vox) // 3]])[rng.permutation(len(vox) + len(vox) // 3)]
    got_runs, got_start = bits.voxel_runs(vox, z0, occ.shape[2])
    np.testing.assert_array_equal(got_runs, want_runs)
    np.testing.assert_array_equal(got_start, want_start)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_column_runs_equal_runs_of_each_bucket(seed, n_groups):
    """Runs of (group, layer) buckets: the y-runs of each bucket's (x, y) set, in (x, y0)
    order; target columns copy shuffled source columns; layers outside [z0, z0 + nz) dropped."""
    rng = np.random.default_rng(seed)
    vox = np.unique(rng.integers([-3, -6, -2, 0], [4, 30, 6, n_groups],
                                 (int(rng.integers(1, 200)), 4)), axis=0)
    txy, src, col_start, vz, vg = _placed_columns(vox)
    # the same voxels read through a permuted source table
    perm = rng.permutation(len(src))
    lens = np.diff(col_start)
    new_start = np.concatenate([[0], np.cumsum(lens[perm])]).astype(np.int64)
    order = np.concatenate([np.arange(col_start[p], col_start[p + 1]) for p in perm])
    tsrc = np.argsort(perm).astype(np.int64)
    z0, nz = int(rng.integers(-3, 2)), int(rng.integers(1, 6))
    runs, start = bits.column_runs(txy, tsrc, new_start, np.ascontiguousarray(vz[order]),
                                   np.ascontiguousarray(vg[order]), n_groups, z0, nz)
    assert start.shape == (n_groups * nz + 1,) and start[-1] == len(runs)
    for g in range(n_groups):
        for z in range(nz):
            cells = sorted({(x, y) for x, y, zz, gg in vox.tolist() if gg == g and zz == z0 + z})
            want = []
            for x, y in cells:
                if want and want[-1][0] == x and want[-1][2] + 1 == y:
                    want[-1][2] = y
                else:
                    want.append([x, y, y])
            b = g * nz + z
            assert runs[start[b]:start[b + 1]].tolist() == want
    # the fast path from per-column layer bit sets: the same arrays
    colbits = bits.column_layer_bits(new_start, np.ascontiguousarray(vz[order]),
                                     np.ascontiguousarray(vg[order]), n_groups, z0, nz)
    fast_runs, fast_start = bits.layer_runs(txy, tsrc, *colbits, nz)
    np.testing.assert_array_equal(fast_runs, runs)
    np.testing.assert_array_equal(fast_start, start)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3))
def test_layer_runs_equal_column_runs_over_several_words(seed, n_groups):
    """`bits.layer_runs` of `bits.column_layer_bits` is `bits.column_runs` when the layers
    span several 64-bit words, columns are tall and rows of y are long (runs cross columns)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    vox = np.unique(np.stack([rng.integers(0, 4, n), rng.integers(-2, 40, n),
                              rng.integers(-5, 200, n), rng.integers(0, n_groups, n)], 1),
                    axis=0)
    txy, src, col_start, vz, vg = _placed_columns(vox)
    keep = rng.random(len(src)) < 0.9       # a part: some target columns left out
    txy, src = np.ascontiguousarray(txy[keep]), np.ascontiguousarray(src[keep])
    z0, nz = int(rng.integers(-8, 20)), int(rng.integers(1, 190))
    want = bits.column_runs(txy, src, col_start, vz, vg, n_groups, z0, nz)
    got = bits.layer_runs(txy, src, *bits.column_layer_bits(col_start, vz, vg, n_groups, z0, nz),
                          nz)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.booleans())
def test_meet_frames_equals_brute_force(seed, s, every):
    """Per frame t: translations where a B voxel of frame t lands on an A voxel of frame t;
    AND (every) or OR over the frames, within the incoming mask."""
    rng = np.random.default_rng(seed)
    tau = int(rng.integers(1, 6))
    z0, nz = -1, 5
    a_sets = [np.unique(rng.integers([-4, -4, z0], [5, 5, z0 + nz], (int(rng.integers(0, 25)), 3)),
                        axis=0) for _ in range(tau)]
    b = np.unique(rng.integers(-3, 4, (int(rng.integers(1, 25)), 3)), axis=0)
    b_occ = rng.random((len(b), tau)) < 0.5
    # B's voxels once per frame (group = frame), as the interaction stage's _frame_columns gives them
    v, t = np.nonzero(b_occ)
    txy, src, col_start, vz, vg = _placed_columns(np.concatenate([b[v], t[:, None]], 1))
    b_runs, b_start = bits.column_runs(txy, src, col_start, vz, vg, tau, z0, nz)
    a_runs, a_start, n = [], np.zeros((tau, nz + 1), np.int64), 0
    for f in range(tau):
        r, st_ = bits.voxel_runs(a_sets[f], z0, nz)
        a_runs.append(r)
        a_start[f] = st_ + n
        n += len(r)
    a_runs = np.concatenate(a_runs)
    win_lo = rng.integers(-6, 0, 2)
    ni, nj = int(rng.integers(1, 12)), int(rng.integers(1, 100))
    mask = rng.random((ni, nj)) < 0.8
    out = bits.meet_frames(bits.mask_to_bits(mask), a_runs, a_start, z0, b_runs, b_start, z0,
                           nz, every, s, win_lo)
    got = bits.bits_to_mask(out, nj)
    per = np.zeros((tau, ni, nj), dtype=bool)
    for f in range(tau):
        aset = set(map(tuple, a_sets[f].tolist()))
        for (x, y, z) in b[b_occ[:, f]].tolist():
            for ti in range(ni):
                for tj in range(nj):
                    if (x + s * (ti + win_lo[0]), y + s * (tj + win_lo[1]), z) in aset:
                        per[f, ti, tj] = True
    want = mask & (per.all(axis=0) if every else per.any(axis=0))
    np.testing.assert_array_equal(got, want)


def test_mask_bits_roundtrip():
    rng = np.random.default_rng(3)
    for nj in (1, 63, 64, 65, 130):
        m = rng.random((5, nj)) < 0.5
        np.testing.assert_array_equal(bits.bits_to_mask(bits.mask_to_bits(m), nj), m)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 200), st.integers(0, 6))
def test_bits_to_list_equals_nonzero_of_mask(seed, nj, ni):
    rng = np.random.default_rng(seed)
    m = rng.random((ni, nj)) < rng.random()
    lo = rng.integers(-50, 50, 2)
    got = bits.bits_to_list(bits.mask_to_bits(m), lo)
    ii, jj = np.nonzero(m)
    np.testing.assert_array_equal(got, np.stack([ii + lo[0], jj + lo[1]], 1).reshape(-1, 2))
    full = bits.full_bits(ni, nj)
    np.testing.assert_array_equal(full, bits.mask_to_bits(np.ones((ni, nj), bool)))


def _per_frame_problems():
    @st.composite
    def problems(draw):
        base = draw(_problem_strategy(interaction=True))
        inter = [c for c in base.constraints if isinstance(c, Interaction)][0]
        itype = draw(st.sampled_from(PER_FRAME))
        cons = tuple(Interaction(itype, parts=c.parts, tol=c.tol) if c is inter else c
                     for c in base.constraints)
        return KeyProblem("pf", base.A, base.B, cons, step_xy=base.step_xy,
                          step_deg=base.step_deg)
    return problems()


@settings(max_examples=20, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(problem=_per_frame_problems())
def test_per_frame_modes_match_reference_and_old_kernel(problem, monkeypatch):
    """The per-frame meet (auto) against the reference, and against votes + the verification
    kernel (the previous path) survivor for survivor."""
    fast = assert_exact(problem)
    monkeypatch.setattr(interaction, "INTERACTION_METHOD", "votes")
    from mhvcsp.search import search

    old = search(problem, workers=1)
    assert old.survivors == fast.survivors
    assert old.group.keys() == fast.group.keys()


@pytest.mark.parametrize("mode", ["always", "sometimes"])
def test_per_frame_closed_form(mode):
    """Two unit voxels, each occupied at one frame only: touching in space is not enough.

    A occupies (0, 0, 0) at frame 0 and (5, 0, 0) at frame 1; B's (0, 0, 0) at frame 1 only.
    With e_c = 0 and no rotation that matters (step 360), B at translation (i, j) meets A's
    frame-1 voxel at i = 5, j = 0 only; A's frame-0 voxel is met in space at (0, 0) but at no
    common frame. "sometimes" keeps exactly (5, 0); "always" keeps none.
    """
    a_frames = [np.array([[0, 0, 0]]), np.array([[5, 0, 0]])]
    b_frames = [np.zeros((0, 3), int), np.array([[0, 0, 0]])]
    A = actor("A", {"body": a_frames})
    B = actor("B", {"body": b_frames}, facing=(-1.0, 0.0))
    prob = KeyProblem("cf", A, B, (Interaction(interaction_type("lateral&lateral", mode),
                                               tol=Tolerances(contact=0.0)),),
                      step_xy=P, step_deg=360.0)
    from mhvcsp.search import search

    res = search(prob, workers=1)
    # roots: A's at x = 3 p (mean of the two centres), B's at its voxel's centre 0.5 p, y equal.
    # Target voxel x samples source floor(x + 0.5 - 3 - i + 0.5) = x - 2 - i (internals.md), so
    # B's voxel lands at x = 2 + i: on A's frame-1 voxel at i = 3, its frame-0 one at i = -2
    keys = {(int(i), int(j)) for i, j in zip(res.group.i, res.group.j)}
    assert keys == (set() if mode == "always" else {(3, 0)})
    assert res.survivors[0] == ("window", 6)   # i = -2 .. 3 reaches both A voxels
    assert_exact(prob)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problem_strategy())
def test_interaction_fields_equal_their_definitions(problem):
    """The dilated group field (ORed in the narrowest word type, then uint64 words), the vote
    counts per layer and group and the voting lists (made when first asked for) against their
    definitions: field cell ``c`` has the bit of A group ``g`` when a voxel of that group lies
    at ``c - d`` for a contact offset ``d``; the lists hold the cells of each (layer, group)."""
    c = next((c for c in problem.constraints if isinstance(c, Interaction)), None)
    if c is None:
        c = Interaction(interaction_type("lateral&lateral", "sometimes"))
    data, _ = interaction._interaction_data(problem, c)
    a = problem.A.part(c.parts[0])
    if len(a) == 0:
        return
    offsets = c.tol.contact_offsets(problem.pitch).astype(np.int64)
    # the A groups as the stage makes them: classes of (t_start, t_end) with the same partners
    b = problem.B.part(c.parts[1])
    ca, inv_a = interaction.unique_rows_inverse(np.stack([a.t_start, a.t_end], 1).astype(np.int64))
    cb, _ = interaction.unique_rows_inverse(np.stack([b.t_start, b.t_end], 1).astype(np.int64))
    ok = np.asarray(c.type.pairs_ok(ca[:, None, 0], ca[:, None, 1], cb[None, :, 0],
                                    cb[None, :, 1], tau=problem.tau, frames_tol=c.tol.frames),
                    dtype=bool)
    rows, group_of_ca = interaction.unique_rows_inverse(ok.astype(np.uint8))
    groups = group_of_ca[inv_a]
    m = len(rows)
    want = np.zeros(data.gfield.shape, dtype=np.uint64)
    for v, g in zip(a.ijk.astype(np.int64), groups):
        for d in offsets:
            x, y, z = v + d - data.org
            want[x, y, z, g // 64] |= np.uint64(1) << np.uint64(g % 64)
    np.testing.assert_array_equal(data.gfield, want)
    nz = want.shape[2]
    has = [((want[..., g // 64] >> np.uint64(g % 64)) & np.uint64(1)).astype(bool)
           for g in range(m)]
    counts = np.array([[h[:, :, z].sum() for h in has] for z in range(nz)], dtype=np.float64)
    np.testing.assert_array_equal(data.vote_counts, counts)
    assert data.a_z0 == int(data.org[2])
    lgs = data.layer_group_start
    assert lgs.shape == (nz, m + 1)
    np.testing.assert_array_equal(np.diff(lgs, axis=1), counts.astype(np.int64))
    for z in range(nz):
        for g in range(m):
            xs, ys = np.nonzero(has[g][:, :, z])
            cells = np.stack([xs + data.org[0], ys + data.org[1]], 1)
            np.testing.assert_array_equal(data.a_xy[lgs[z, g]:lgs[z, g + 1]], cells)
    assert data.nbytes >= data.gfield.nbytes + data.a_xy.nbytes + lgs.nbytes


def test_group_words_of_many_groups():
    """Group bits past the first word: 70 groups take a uint64 word, then a byte for the 6 left;
    `_group_bit` reads bit ``g % 64`` of word ``g // 64``."""
    assert [interaction._word_dtype(70 - 64 * w) for w in range(2)] == [np.uint64, np.uint8]
    assert interaction._word_dtype(16) is np.uint16 and interaction._word_dtype(17) is np.uint32
    words = [np.zeros((2, 1, 1), np.uint64), np.zeros((2, 1, 1), np.uint8)]
    words[0][0, 0, 0] = np.uint64(1) << np.uint64(63)
    words[1][1, 0, 0] = np.uint8(1 << 5)
    assert interaction._group_bit(words, 63)[:, 0, 0].tolist() == [True, False]
    assert interaction._group_bit(words, 69)[:, 0, 0].tolist() == [False, True]
    assert not interaction._group_bit(words, 64).any()


# --- memory: refused before the preparation ------------------------------------------------------
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problem_strategy(), st.booleans(), st.integers(1, 3))
def test_memory_floor_is_below_the_estimate(problem, explicit, workers):
    from mhvcsp.search import Window

    window = Window(i=(-4, 3), j=(-2, 5), rotations=(0, 1, 7)) if explicit else None
    floor, cells, n_rot = memory.memory_floor(problem, window=window, workers=workers)
    prep = cascade.prepare(problem, window=window)
    est, exact_cells = memory.estimate_memory(prep, workers=workers)
    assert n_rot == len(prep.rotations)
    assert 0 < floor <= est
    assert cells <= exact_cells
    if explicit:
        assert cells == exact_cells


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-40, 40), st.integers(-40, 40)), min_size=1, max_size=300),
       st.floats(0.0, 360.0))
def test_row_ends_give_the_widths_of_all_columns(cells, phi_deg):
    """`memory.row_ends` keeps the ends of every row of sorted columns: the floor's rotated
    extents over them are those over all the columns, bit for bit (the floor then needs no
    convex hull)."""
    cols = np.unique(np.array(cells, dtype=np.int64), axis=0)
    ends = memory.row_ends(cols)
    assert set(map(tuple, ends.tolist())) <= set(map(tuple, cols.tolist()))
    assert set(np.unique(cols[:, 0]).tolist()) == set(ends[:, 0].tolist())
    phi = np.radians(np.array([phi_deg, 0.0, 90.0, 74.0]))
    c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]

    def extents(pts):
        pts = pts.astype(np.float64)
        u = c * pts[None, :, 0] - sn * pts[None, :, 1]
        v = sn * pts[None, :, 0] + c * pts[None, :, 1]
        return np.concatenate([u.min(axis=1), u.max(axis=1), v.min(axis=1), v.max(axis=1)])

    assert extents(ends).tobytes() == extents(cols).tobytes()


def test_huge_request_refused_before_prepare(monkeypatch):
    """0.01 degree steps: 36,000 rotations, refused from the problem alone (prepare would place
    B 36,000 times first)."""
    from mhvcsp.constraints import Fidelity
    from mhvcsp.errors import ResourceError
    from mhvcsp.search import search
    from test_search import sword_pair

    def no_prepare(*args, **kwargs):
        raise AssertionError("prepare was called")

    monkeypatch.setattr(cascade, "prepare", no_prepare)
    A, B = sword_pair()
    prob = KeyProblem("huge", A, B, (Fidelity(),), step_xy=P, step_deg=0.01)
    with pytest.raises(ResourceError, match=r"GiB \(36000 rotations.*step_deg"):
        search(prob, workers=1, max_memory=2**20)
    # under the limit the request goes on to prepare
    with pytest.raises(AssertionError, match="prepare was called"):
        search(prob, workers=1, max_memory=2**40)


# --- visibility: cone trees --------------------------------------------------------------------
def _random_cone(rng, n):
    apexes = rng.uniform(-0.05, 0.15, (n, 3))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = float(rng.choice([5.0, 20.0, 45.0, 80.0, 90.0, 100.0, 135.0]))
    rmax = float(rng.choice([-1.0, 0.05, 0.12]))
    return apexes, axis, float(np.cos(np.radians(half))), float(np.radians(half)), rmax


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_cone_tree_equals_plain_kernel(seed):
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    ijk = np.unique(rng.integers(-3, int(rng.integers(2, 40)), (n, 3)), axis=0)
    tree = cones.tree_of_voxels(ijk, P)
    nq = 60
    shifts = np.zeros((nq, 3), np.int64)
    shifts[:, :2] = rng.integers(-10, 10, (nq, 2))
    apexes, axis, cos_half, half, rmax = _random_cone(rng, nq)
    if rng.random() < 0.5:   # coherent queries: one apex, as for A's cone
        apexes[:] = apexes[0]
    got = cones.any_in_cone_tree(*tree.arrays(), shifts, P, apexes, axis, cos_half, half, rmax)
    want = np.array([kernels.any_centre_in_cone_apex(ijk + shifts[q], P, apexes[q:q + 1], axis,
                                                     cos_half, rmax)[0] for q in range(nq)])
    np.testing.assert_array_equal(got, want)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_bricks_are_the_boxes_of_their_voxels(seed):
    """Each brick lists exactly its voxels, and its sphere is the box of their centres."""
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 600))
    ijk = np.unique(rng.integers(-20, int(rng.integers(-15, 30)), (n, 3)), axis=0)
    index, centre, radius, start, e0, e1 = cones._bricks_of_columns(ijk, P)
    seen = np.zeros(len(ijk), dtype=int)
    for b in range(len(index)):
        rows = np.concatenate([np.arange(e0[e], e1[e]) for e in range(start[b], start[b + 1])])
        seen[rows] += 1
        want = np.flatnonzero((ijk // cones.BRICK == index[b]).all(axis=1))
        np.testing.assert_array_equal(np.sort(rows), want)
        c = (ijk[rows].astype(np.float64) + 0.5) * P
        lo, hi = c.min(axis=0), c.max(axis=0)
        np.testing.assert_array_equal(centre[b], (lo + hi) / 2)
        assert radius[b] == np.linalg.norm((hi - lo)[None], axis=1)[0] / 2 * (1 + 1e-12)
    assert (seen == 1).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 360.0))
def test_placed_source_bricks_equal_plain_kernel(seed, phi):
    """B's bricks moved rigidly and grown bound the placed voxels: same answers as testing every
    placed voxel centre."""
    from mhvcsp.geometry.placement import Pose, place_mhv
    from mhvcsp.geometry.rigid import rotation_2d
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 500))
    ijk = np.unique(rng.integers(0, int(rng.integers(2, 30)), (n, 3)), axis=0)
    b = MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=P, facing=(1.0, 0.0))
    cols = columns.columns_of(b, None)
    pivot = np.array([rng.uniform(0, 0.3), rng.uniform(0, 0.3), 0.0])
    pose = Pose(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), phi)
    placed = place_mhv(cols.footprint, pivot=pivot, pose=pose)
    ptxy = np.ascontiguousarray(placed.ijk[:, :2], dtype=np.int64)
    psrc = placed.t_start.astype(np.int64)

    sb = cones.source_bricks(cols.ijk, cols.col_start, P)
    tree = sb.placed(ptxy, psrc, rotation_2d(pose.phi), pivot[:2], np.array([pose.x, pose.y]))
    vox = columns.expand(ptxy, psrc, cols)
    np.testing.assert_array_equal(
        np.sort(vox.view("i8,i8,i8").ravel()),
        np.sort(place_mhv(b, pivot=pivot, pose=pose).ijk.astype(np.int64).view(
            "i8,i8,i8").ravel()))
    nq = 60
    shifts = np.zeros((nq, 3), np.int64)
    shifts[:, :2] = rng.integers(-8, 8, (nq, 2))
    apexes, axis, cos_half, half, rmax = _random_cone(rng, nq)
    apexes[:, :2] += np.array([pose.x, pose.y])
    got = cones.any_in_cone_tree(*tree.arrays(), shifts, P, apexes, axis, cos_half, half, rmax)
    want = np.array([kernels.any_centre_in_cone(vox, shifts[q:q + 1], P, apexes[q], axis,
                                                cos_half, rmax)[0] for q in range(nq)])
    np.testing.assert_array_equal(got, want)
    # the lazy tree: the same answers, and every brick a query opened holds what `placed` wrote
    lazy_tree, lazy = sb.placed_lazy(ptxy, psrc, rotation_2d(pose.phi), pivot[:2],
                                     np.array([pose.x, pose.y]))
    np.testing.assert_array_equal(lazy_tree.b_start, tree.b_start)
    np.testing.assert_array_equal(
        cones.any_in_placed_tree(*lazy_tree.arrays(), lazy, shifts, P, apexes, axis, cos_half,
                                 half, rmax), want)
    for bi in np.flatnonzero(lazy[0]):
        sl = slice(tree.b_start[bi], tree.b_start[bi + 1])
        np.testing.assert_array_equal(lazy_tree.entries[sl], tree.entries[sl])
    assert lazy[0].any() or not want.any()   # a hit opened its brick
    # the spheres really bound the placed centres (not only the answers agree), and the bricks
    # hold every placed voxel once
    listed = []
    for bi in range(len(tree.b_radius)):
        for x, y, v0, v1 in tree.entries[tree.b_start[bi]:tree.b_start[bi + 1]].tolist():
            v = np.stack([np.full(v1 - v0, x), np.full(v1 - v0, y), tree.vz[v0:v1]], 1)
            listed.append(v)
            c = (v + 0.5) * P
            assert (np.linalg.norm(c - tree.b_centre[bi], axis=1) <= tree.b_radius[bi]).all()
    np.testing.assert_array_equal(
        np.sort(np.concatenate(listed).astype(np.int64).view("i8,i8,i8").ravel()),
        np.sort(vox.view("i8,i8,i8").ravel()))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1.0, 2.0, 7.5, 90.0]))
def test_relative_per_rotation_equals_relative_arrays(seed, step_deg):
    from mhvcsp.search import relative_of_grid_poses
    from test_search import sword_pair

    rng = np.random.default_rng(seed)
    A, B = sword_pair()
    prob = KeyProblem("rel", A, B, (), step_xy=P, step_deg=step_deg)
    n = int(rng.integers(0, 300))
    half = int(rng.integers(1, 50))   # small boxes take the per-cell table of L and theta_A
    k = np.sort(rng.integers(0, prob.n_rotations, n))
    i = rng.integers(-half, half, n)
    j = rng.integers(-half, half, n) + int(rng.integers(-5, 5))
    import mhvcsp.search as search_pkg

    block, search_pkg._BLOCK = search_pkg._BLOCK, int(rng.integers(1, 64))   # several blocks
    try:
        got = relative_of_grid_poses(prob, i, j, k)
    finally:
        search_pkg._BLOCK = block
    want = prob.relative_arrays(A.root[0] + i * P, A.root[1] + j * P, k * step_deg % 360.0)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
