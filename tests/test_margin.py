"""The margin rule (METHOD.md 7): pose margins against brute force, and the choice it makes."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mhvcsp.choice import choose_solutions, prepare
from mhvcsp.choice.margin import capped_margins, group_margins, margins_of, pose_margins
from mhvcsp.choice.relative import relative_objective


def _brute_margins(i, j, k, n_rot):
    """Distance to every grid pose outside the group in a box wide enough to hold the nearest
    one (all rotations, circular difference), minimum per pose."""
    i, j, k = (np.asarray(v, dtype=np.int64) for v in (i, j, k % n_rot))
    reach = max(i.max() - i.min(), j.max() - j.min()) + 2
    x, y, r = np.meshgrid(np.arange(i.min() - reach, i.max() + reach + 1),
                          np.arange(j.min() - reach, j.max() + reach + 1), np.arange(n_rot),
                          indexing="ij")
    x, y, r = x.ravel(), y.ravel(), r.ravel()
    inside = {(a, b, c) for a, b, c in zip(i.tolist(), j.tolist(), k.tolist())}
    outside = np.array([(a, b, c) not in inside for a, b, c in zip(x.tolist(), y.tolist(), r.tolist())])
    x, y, r = x[outside], y[outside], r[outside]
    out = []
    for a, b, c in zip(i, j, k):
        dk = np.abs(r - c)
        dk = np.minimum(dk, n_rot - dk)
        out.append(np.sqrt(((x - a) ** 2 + (y - b) ** 2 + dk ** 2).min()))
    return np.array(out)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), n_rot=st.sampled_from([1, 2, 3, 5, 8, 12]),
       fill=st.floats(0.3, 1.0), span=st.integers(1, 7))
def test_margins_match_brute_force(seed, n_rot, fill, span):
    """Random groups, dense enough to leave deep poses; rotations from a random start class,
    so that many groups wrap around k = 0 and some span every rotation."""
    rng = np.random.default_rng(seed)
    box = rng.random((n_rot, span, span)) < fill
    box[0, 0, 0] = True
    k, i, j = np.nonzero(box)
    k = (k + int(rng.integers(0, n_rot))) % n_rot
    i, j = i + int(rng.integers(-5, 5)), j + int(rng.integers(-5, 5))
    brute = _brute_margins(i, j, k, n_rot)
    np.testing.assert_allclose(group_margins(i, j, k, n_rot), brute)
    for cap in (1.0, 1.5, 2.3):   # exact below the cap, the cap above it
        np.testing.assert_allclose(capped_margins(i, j, k, n_rot, cap), np.minimum(brute, cap))
    rows = rng.choice(len(i), min(5, len(i)), replace=False)
    np.testing.assert_allclose(margins_of(i, j, k, n_rot, rows), brute[rows])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), wraps=st.integers(-2, 2))
def test_margins_of_any_rotation_index_are_those_of_its_class(seed, wraps):
    """Rotation indices outside ``0..n_rot-1`` count as their class (``k % n_rot``)."""
    rng = np.random.default_rng(seed)
    n_rot = 6
    box = rng.random((n_rot, 5, 5)) < 0.7
    box[0, 0, 0] = True
    k, i, j = np.nonzero(box)
    rows = np.arange(len(i))
    far = k + wraps * n_rot * rng.integers(0, 3, len(k))
    np.testing.assert_array_equal(margins_of(i, j, far, n_rot, rows),
                                  margins_of(i, j, k, n_rot, rows))
    np.testing.assert_array_equal(capped_margins(i, j, far, n_rot, 1.5),
                                  capped_margins(i, j, k, n_rot, 1.5))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), off=st.sampled_from([0.0, 2e-5, 3e-4]))
def test_grid_indices_are_the_rounded_steps(seed, off):
    """`grid_indices` against ``round((v - lo) / step)`` column by column in NumPy, None
    when a pose is more than 1e-4 step off the grid; rotations wrapped into ``0..n_rot-1``."""
    from mhvcsp.choice.margin import grid_indices

    rng = np.random.default_rng(seed)
    n, step, deg = int(rng.integers(1, 50)), 0.01, 2.0
    poses = np.c_[rng.integers(-20, 20, (n, 2)) * step + 0.3, rng.integers(-200, 200, n) * deg]
    poses[rng.integers(0, n), int(rng.integers(0, 3))] += off * (deg if rng.random() < 0.5
                                                                  else step)
    out = grid_indices(poses, step, deg)
    cols = []
    for c, s_, lo in ((0, step, poses[:, 0].min()), (1, step, poses[:, 1].min()), (2, deg, 0.0)):
        u = (poses[:, c] - lo) / s_
        cols.append(None if np.max(np.abs(u - np.round(u))) > 1e-4 else
                    np.round(u).astype(np.int64))
    if any(c is None for c in cols):
        assert out is None
        return
    assert out[3] == 180
    for got, want in zip(out[:3], (cols[0], cols[1], cols[2] % 180)):
        assert got.dtype == np.int64 and np.array_equal(got, want)
    cells = grid_indices(poses, step, deg, cells=out[:2])
    assert all(np.array_equal(a, b) for a, b in zip(cells[:3], out[:3]))


def test_margins_wrap_around_the_rotation_axis():
    """A solid block over every rotation is as deep as its xy extent allows; over rotations
    178..182 degrees (classes 89, 90 and 0 ... of 180) the rotation axis limits it, across 0."""
    n_rot = 6
    k, i, j = np.meshgrid(np.arange(n_rot), np.arange(7), np.arange(7), indexing="ij")
    m = group_margins(i.ravel(), j.ravel(), k.ravel(), n_rot)
    assert m.max() == pytest.approx(4.0)     # the centre column, 4 steps from the xy border
    k, i, j = np.meshgrid([n_rot - 2, n_rot - 1, 0, 1, 2], np.arange(9), np.arange(9), indexing="ij")
    k, i, j = k.ravel(), i.ravel(), j.ravel()
    m = group_margins(i, j, k, n_rot)
    centre = (k == 0) & (i == 4) & (j == 4)  # the middle of the wrapped rotation run
    assert m[centre][0] == pytest.approx(3.0)
    np.testing.assert_allclose(m, _brute_margins(i, j, k, n_rot))


def test_pose_margins_from_metres_and_degrees():
    step, deg = 0.01, 2.0
    i, j = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    poses = np.c_[0.3 + i.ravel() * step, -1.2 + j.ravel() * step, np.full(25, 358.0)]
    m = pose_margins(poses, step, deg)
    assert m.max() == pytest.approx(1.0)     # a single rotation class: one step to its neighbour
    assert pose_margins(poses + [0.003, 0, 0], step, deg) is not None
    assert pose_margins(np.r_[poses, [[0.3045, -1.2, 358.0]]], step, deg) is None   # off grid


def _group_margins_brute(groups, step, deg):
    return [_brute_margins(np.round(g[:, 0] / step).astype(int), np.round(g[:, 1] / step).astype(int),
                           np.round(g[:, 2] / deg).astype(int), int(round(360 / deg))) for g in groups]


def _blob(rng, centre, step, deg, n):
    """A random blob of grid poses around `centre` (x, y metres, k class)."""
    ij = rng.integers(-3, 4, (n, 2))
    kk = rng.integers(-2, 3, n)
    poses = np.c_[centre[0] + ij[:, 0] * step, centre[1] + ij[:, 1] * step, (centre[2] + kk) * deg % 360]
    return np.unique(poses, axis=0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), n_keys=st.integers(1, 3))
def test_choice_takes_the_largest_margin_of_the_equally_good(seed, n_keys):
    """Brute force over every chain: of those within the tie of the optimum, the chosen one
    has the largest chain margin (and is within the tie)."""
    rng = np.random.default_rng(seed)
    step, deg = 0.05, 30.0
    roots_B = np.c_[rng.normal(size=(n_keys, 2)), np.ones(n_keys)]
    groups = [_blob(rng, (*roots_B[i, :2], int(rng.integers(0, 12))), step, deg, 14)
              for i in range(n_keys)]
    f = np.tile([1.0, 0.0], (n_keys, 1))
    ra = np.zeros((n_keys, 3))
    tie = 0.02
    choice = choose_solutions(groups, ra, roots_B, f, f, objective="relative", step_xy=step,
                              step_deg=deg, tie=tie)
    prob = prepare(groups, ra, roots_B, f, f)
    chains = list(itertools.product(*[range(len(g)) for g in groups]))
    cost = np.zeros(len(chains))
    idx = np.array(chains).reshape(len(chains), n_keys)
    for i in range(n_keys - 1):   # the relative objective's pair term, written out
        a, b = groups[i][idx[:, i]], groups[i + 1][idx[:, i + 1]]
        t = np.radians(a[:, 2])
        d = roots_B[i + 1, :2] - roots_B[i, :2]
        pred = a[:, :2] + np.c_[np.cos(t) * d[0] - np.sin(t) * d[1], np.sin(t) * d[0] + np.cos(t) * d[1]]
        cost += np.sum((b[:, :2] - pred) ** 2, axis=1) + 2 - 2 * np.cos(np.radians(b[:, 2]) - t)
    for c in rng.choice(len(chains), 5):   # the same as the objective itself
        assert cost[c] == pytest.approx(relative_objective(prob, idx[c]).total, abs=1e-9)
    good = [c for c, v in zip(chains, cost) if v <= cost.min() + tie + 1e-12]
    pose_m = _group_margins_brute(groups, step, deg)
    margins = {c: min(m[r] for m, r in zip(pose_m, c)) for c in good}
    best = max(margins.values())
    assert choice.cost <= cost.min() + tie + 1e-9
    assert choice.equally_good["margin"] == pytest.approx(best)
    assert min(m[r] for m, r in zip(pose_m, choice.indices)) == pytest.approx(best)
    if n_keys == 1:    # every pose is equally good: the deepest, then the smallest (i, j, k)
        g = groups[0]
        deepest = [c[0] for c in good if margins[c] == pytest.approx(best)]
        order = sorted(deepest, key=lambda r: (g[r, 0], g[r, 1], g[r, 2]))
        assert choice.indices[0] == order[0]


def test_single_key_disc_chooses_its_centre():
    """A disc of radius 6 steps over rotations 10..30 degrees: the deepest pose is its centre
    at 20 degrees (margin 6 from the rotation ends vs 6 from the rim: the centre wins)."""
    step, deg = 0.01, 2.0
    i, j, k = np.meshgrid(np.arange(-8, 9), np.arange(-8, 9), np.arange(5, 16), indexing="ij")
    keep = i ** 2 + j ** 2 <= 36
    poses = np.c_[1.0 + i[keep] * step, 2.0 + j[keep] * step, k[keep] * deg]
    f = np.array([[1.0, 0.0]])
    c = choose_solutions([poses], np.zeros((1, 3)), np.array([[1.0, 2.0, 1.0]]), f, f,
                         objective="relative", step_xy=step, step_deg=deg)
    np.testing.assert_allclose(c.poses[0], [1.0, 2.0, 20.0], atol=1e-9)
    assert c.equally_good["margin"] == pytest.approx(6.0)
    assert c.equally_good["solutions"] == len(poses)


def test_two_keys_prefer_the_deep_chain_over_the_central_one():
    """Two keys, B's captured roots 1 m apart; each group holds the exact constant placement
    family along x (11 poses, cost 0) plus, for the first key only, a thick block around its
    right end. Every chain along the line costs 0; the deepest chain sits at the block."""
    step, deg = 0.01, 10.0
    roots_B = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    xs = np.arange(-5, 6) * step
    line0 = np.c_[xs, np.zeros(11), np.zeros(11)]
    line1 = np.c_[1.0 + xs, np.zeros(11), np.zeros(11)]
    bi, bj, bk = np.meshgrid(np.arange(0, 11), np.arange(-5, 6), np.arange(-5, 6), indexing="ij")
    block = np.c_[bi.ravel() * step, bj.ravel() * step, bk.ravel() * deg % 360]
    g0 = np.unique(np.r_[line0, block], axis=0)
    g1 = np.unique(np.r_[line1, np.c_[1.0 + bi.ravel() * step, bj.ravel() * step,
                                      bk.ravel() * deg % 360]], axis=0)
    f = np.tile([1.0, 0.0], (2, 1))
    c = choose_solutions([g0, g1], np.zeros((2, 3)), roots_B, f, f, objective="relative",
                         step_xy=step, step_deg=deg)
    assert c.cost == pytest.approx(0.0, abs=1e-12)
    # the block spans x = 0..10 steps, y and k -5..5: its deepest poses have margin 6 at
    # x = 5 steps; the line's part outside the block has margin 1
    assert c.equally_good["margin"] == pytest.approx(6.0)
    np.testing.assert_allclose(c.poses[0], [0.05, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(c.poses[1], [1.05, 0.0, 0.0], atol=1e-9)


def _brute_leximin(groups, roots_B, step, deg, tie):
    """Every chain written out: of those within the tie, the largest sorted pose margins
    (smallest first), then the smallest grid indices ``(i, j, k)`` key after key."""
    from mhvcsp.choice.margin import grid_indices

    n_keys = len(groups)
    idx = np.array(list(itertools.product(*[range(len(g)) for g in groups]))).reshape(-1, n_keys)
    cost = np.zeros(len(idx))
    for i in range(n_keys - 1):
        a, b = groups[i][idx[:, i]], groups[i + 1][idx[:, i + 1]]
        t = np.radians(a[:, 2])
        d = roots_B[i + 1, :2] - roots_B[i, :2]
        pred = a[:, :2] + np.c_[np.cos(t) * d[0] - np.sin(t) * d[1], np.sin(t) * d[0] + np.cos(t) * d[1]]
        cost += np.sum((b[:, :2] - pred) ** 2, axis=1) + 2 - 2 * np.cos(np.radians(b[:, 2]) - t)
    pose_m = _group_margins_brute(groups, step, deg)
    cells = [np.stack(grid_indices(g, step, deg)[:3], axis=1) for g in groups]
    good = idx[cost <= cost.min() + tie + 1e-12]

    def key(c):
        vec = tuple(sorted(round(float(m[r]), 9) for m, r in zip(pose_m, c)))
        return tuple(-v for v in vec), tuple(tuple(cells[i][r]) for i, r in enumerate(c))

    return min((tuple(c) for c in good), key=key), pose_m, good


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n_keys=st.integers(1, 3))
def test_choice_is_the_leximin_chain_of_the_equally_good(seed, n_keys):
    """Brute force over every chain: the chosen chain is the one with the leximin-largest pose
    margins among those within the tie, then the smallest (i, j, k): exactly, not just one of
    the largest chain margin. The first group is thin (margin 1 nearly everywhere, like a
    contact key), so the smallest margin often ties and a later one decides (the rule of the
    largest smallest margin alone, then (i, j, k), got about 1 in 6 of these wrong)."""
    rng = np.random.default_rng(seed)
    step, deg = 0.05, 30.0
    roots_B = np.c_[rng.normal(size=(n_keys, 2)), np.ones(n_keys)]
    groups = [_blob(rng, (*roots_B[i, :2], int(rng.integers(0, 12))), step, deg, 80 if i else 10)
              for i in range(n_keys)]
    f = np.tile([1.0, 0.0], (n_keys, 1))
    tie = float(rng.choice([0.003, 0.02, 0.3]))
    choice = choose_solutions(groups, np.zeros((n_keys, 3)), roots_B, f, f, objective="relative",
                              step_xy=step, step_deg=deg, tie=tie)
    best, _, good = _brute_leximin(groups, roots_B, step, deg, tie)
    assert tuple(choice.indices) == best
    # the family is exact: every row some chain within the tie passes through, and only those
    for i, rows in enumerate(choice.family):
        np.testing.assert_array_equal(rows, np.unique(good[:, i]))
    assert choice.equally_good["poses"] == sum(len(np.unique(good[:, i])) for i in range(n_keys))


def test_the_second_smallest_margin_decides_when_the_smallest_ties():
    """Two keys, B's roots 1 m apart along x; both groups hold the constant placement family
    along x (11 poses). Key 0 is that line alone (margin 1 everywhere), so every chain's margin
    is 1; key 1 adds a thick block over the line's right part. The chain through the block's
    deepest line pose wins on the second smallest margin; by (i, j, k) alone the left end would."""
    step, deg = 0.01, 10.0
    roots_B = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    xs = np.arange(-5, 6) * step

    def line(x0):
        return np.c_[x0 + xs, np.zeros(11), np.zeros(11)]

    bi, bj, bk = np.meshgrid(np.arange(0, 6), np.arange(-3, 4), np.arange(-3, 4), indexing="ij")
    block = np.c_[1.0 + bi.ravel() * step, bj.ravel() * step, bk.ravel() * deg % 360]
    groups = [line(0.0), np.unique(np.r_[line(1.0), block], axis=0)]
    f = np.tile([1.0, 0.0], (2, 1))
    tie = 0.5 * step ** 2     # only the exact family along the line is equally good
    c = choose_solutions(groups, np.zeros((2, 3)), roots_B, f, f, objective="relative",
                         step_xy=step, step_deg=deg, tie=tie)
    assert c.equally_good["solutions"] == 11
    best, pose_m, _ = _brute_leximin(groups, roots_B, step, deg, tie)
    assert tuple(c.indices) == best
    margins = [m[r] for m, r in zip(pose_m, c.indices)]
    assert margins[0] == pytest.approx(1.0)
    # block x 0..5, y and k -3..3 on the line x -5..5: at x = 2 steps (x = -1 is off the block
    # beside the line) sqrt(10), at x = 3 only 3 (x = 6 is past the line's end)
    assert margins[1] == pytest.approx(np.sqrt(10.0))
    np.testing.assert_allclose(c.poses[0], [0.02, 0.0, 0.0], atol=1e-9)
    assert c.equally_good["margin"] == pytest.approx(1.0)


def test_near_any_holds_every_query_within_the_radius():
    """`leximin.near_any` (which members `equally_good_graph` asks the k-d tree about): True
    for every query within the radius of a point, exactly at it included, on a grid and off;
    False for those farther than twice the cell (3 x 3 cells of 1.01 radius) from every
    point."""
    from mhvcsp.choice.leximin import near_any

    rng = np.random.default_rng(3)
    h = 0.0025
    points = np.stack([np.arange(40) % 7, np.arange(40) // 7], 1) * h + 0.0101
    for radius in (h, 0.7 * h, 2.3 * h):
        q = np.concatenate([points + rng.uniform(-4 * h, 4 * h, points.shape),
                            points + [radius, 0.0], points - [0.0, radius],
                            rng.uniform(-0.01, 0.04, (400, 2))])
        d = np.sqrt(((q[:, None, :] - points[None, :, :]) ** 2).sum(-1)).min(axis=1)
        got = near_any(q, points, radius)
        assert got[d <= radius].all() and (d <= radius).sum() > 40
        assert not got[d > 2 * 1.01 * radius * np.sqrt(2) + 1e-9].any()
        assert not got.all()


def test_rotation_classes_of_a_sorted_group_and_of_any_other():
    """`leximin._classes`: every rotation's class holds its angle rounded to 1e-9 degrees in
    0..360, one class per distinct angle, in increasing order, whether the rotations come
    sorted (a search's group: found from their runs) or not."""
    from mhvcsp.choice.leximin import _classes

    rng = np.random.default_rng(3)
    values = np.array([0.0, -0.0, 2.0, 2.0 + 1e-13, 358.0, 360.0, -2.0, 720.0, 1e-10, 4.0])
    for trial in range(300):
        phi = rng.choice(values, int(rng.integers(1, 60)))
        if trial % 3:
            phi = np.sort(phi)
        angles, cls = _classes(phi)
        key = np.round(phi % 360.0, 9)
        assert cls.dtype == np.int64 and cls.shape == phi.shape
        np.testing.assert_array_equal(angles[cls], key)
        assert np.all(np.diff(angles) > 0)
        assert len(angles) == len(np.unique(key))


def test_equally_good_graph_of_a_sorted_group_and_of_a_shuffled_one():
    """`leximin.equally_good_graph` on groups sorted by rotation (a search's: the classes in
    order, one rotation turning all of a class's predicted positions) and on the same groups
    shuffled (sorted by class there), with one angle per class or several (each member turned
    alone): the same suffix costs and the same edges, weights bit for bit."""
    from mhvcsp.choice.leximin import equally_good_graph

    rng = np.random.default_rng(5)
    for trial in range(12):
        n_keys = int(rng.integers(2, 5))
        stages, prefix = [], []
        for _ in range(n_keys):
            n = int(rng.integers(20, 120))
            # 345 and 360 are classes -15 and 0 again: members of one class turned alone
            angles = np.arange(8) * 7.5 - 15.0
            phi = np.sort(rng.choice(np.r_[angles, 345.0, 360.0] if trial % 2 else angles, n))
            stages.append((rng.uniform(0.0, 0.05, (n, 2)), phi))
            prefix.append(rng.uniform(0.0, 1e-3, n))
        roots = rng.uniform(0.0, 0.02, (n_keys, 3))
        bound, lam = 1.5e-3, float(rng.choice([1e-4, 1e-3]))
        suffix, edges = equally_good_graph(stages, roots, prefix, bound, lam)
        perms = [rng.permutation(len(p)) for p in prefix]
        shuffled = [(pos[q], phi[q]) for (pos, phi), q in zip(stages, perms)]
        s2, e2 = equally_good_graph(shuffled, roots, [p[q] for p, q in zip(prefix, perms)],
                                    bound, lam)
        assert sum(len(a) for a, _, _ in edges) > 0 or trial % 4
        for i in range(n_keys):
            np.testing.assert_array_equal(s2[i], suffix[i][perms[i]])
        for i, ((a, b, w), (a2, b2, w2)) in enumerate(zip(edges, e2)):
            got = sorted(zip(perms[i][a2].tolist(), perms[i + 1][b2].tolist(), w2.tolist()))
            assert got == sorted(zip(a.tolist(), b.tolist(), w.tolist()))
