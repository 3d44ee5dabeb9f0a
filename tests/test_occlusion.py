"""Occlusion by the viewer's own volume: a raised forearm in front of the eyes hides what a plain
cone test accepts. The ray definition (`Visibility.holds`: free depths of the cone's rays
against the own labelled surface), the sampled-segment check (`sees_reference` with `own`) and
the search's visibility stage agree, in both directions (A viewing B, B viewing A)."""
from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic_shapes import actor, box, identity, problem
from mhvcsp.constraints import Visibility, own_free_depths, sees_reference
from mhvcsp.geometry.placement import Pose
from mhvcsp.search import Window, search
from mhvcsp.volumes.mhv import MHV

P = 0.02
STEP = 2 * P
WINDOW = Window(i=(20, 30), j=(-14, 14))


@functools.cache
def _shim(name: str):
    """A Python entry point of the helper `cones.<name>`, which the kernels call and which is
    compiled without one (`cones._callee`): a compiled function calling it."""
    from numba import njit

    from mhvcsp.search import cones

    fn = getattr(cones, name)

    @njit
    def call(*args):
        return fn(*args)
    return call


def _pair(forearm_a: bool, forearm_b: bool):
    """A's eye at (0, 0, 1.6) looking +x, B's at (1, 0, 1.6) looking -x, each inside a head box
    of 0.2 m. A raised forearm is a slab 0.30..0.34 m in front of the eye, 0.24 m wide and
    0.4 m high: from the eye it covers about 19.4 deg on each side of the gaze."""
    parts_a = {"body": [box((-5, -5, 75), (5, 5, 85))]}
    if forearm_a:
        parts_a["forearm"] = [box((15, -6, 70), (17, 6, 90))]
    parts_b = {"body": [box((45, -5, 75), (55, 5, 85))]}
    if forearm_b:
        parts_b["forearm"] = [box((33, -6, 70), (35, 6, 90))]
    A = actor("A", parts_a, pitch=P, eye=(0.0, 0.0, 1.6), gaze=(1, 0, 0))
    B = actor("B", parts_b, pitch=P, eye=(1.0, 0.0, 1.6), gaze=(-1, 0, 0))
    return A, B


def _sampled(vis: Visibility, pr, pose: Pose, own_grow: int = 0) -> tuple[bool, bool]:
    """(A sees B, B sees A) by the sampled-segment check, the own volumes grown (1) or shrunk
    (-1) by one voxel."""
    (apex_a, axis_a), (apex_b, axis_b) = vis.cones(pr, pose)
    a, b = pr.A.whole, pr.placed(None, pose)
    out = []
    for apex, axis, target, own in ((apex_a, axis_a, b, a), (apex_b, axis_b, a, b)):
        if own_grow:
            own = MHV.from_frames([_grown(own.ijk.astype(np.int64), own_grow)], pitch=P)
        out.append(sees_reference(apex, axis, half_angle=vis.half_angle,
                                  max_range=vis.max_range, target=target, own=own,
                                  clearance=vis.clearance))
    return out[0], out[1]


def _grown(voxels: np.ndarray, step: int) -> np.ndarray:
    ax = np.array([-1, 0, 1])
    nb = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    if step > 0:
        return np.unique((voxels[:, None, :] + nb[None]).reshape(-1, 3), axis=0)
    have = {tuple(v) for v in voxels.tolist()}
    keep = [v for v in voxels.tolist()
            if all((v[0] + a, v[1] + b, v[2] + c) in have for a, b, c in nb.tolist())]
    return np.array(keep, dtype=np.int64).reshape(-1, 3)


def test_free_depths_of_the_forearm():
    """Closed form: every ray of a 12 deg cone meets the slab at 0.30 m / cos(theta)."""
    A, B = _pair(True, False)
    vis = Visibility(half_angle=12.0, occlusion=True)
    pr = problem(A, B, [vis])
    free = own_free_depths(pr, vis, "A")
    dirs = free.directions()
    assert len(dirs) == len(free.free) > 100
    assert np.allclose(free.free, 0.30 / dirs[:, 0], atol=1e-5)
    # each ray's own direction falls in its own bin
    assert np.array_equal(free.bins(dirs), np.arange(len(dirs)))


@pytest.mark.parametrize("half", [12.0, 40.0])
def test_raised_forearm_hides_b_from_a(half):
    A, B = _pair(True, False)
    plain, occl = Visibility(half_angle=half), Visibility(half_angle=half, occlusion=True)
    pr = problem(A, B, [occl])
    pose = identity(pr)                       # B straight ahead, 1 m away: behind the forearm
    assert plain.holds(pr, pose)
    assert occl.sees(pr, pose) == (False, True)
    assert _sampled(occl, pr, pose) == (False, True)
    assert "B is hidden or outside A's cone" in occl.explain(pr, pose)
    # B stepped 0.5 m aside: 26.6 deg off A's gaze, past the forearm's 21.8 deg edge
    aside = Pose(pose.x, pose.y + 0.5, 0.0)
    expect = half > 26.6 + 6.0                # B's 0.1 m half-width at 1.1 m: about 5 deg
    assert occl.holds(pr, aside) == expect
    assert _sampled(occl, pr, aside) == (expect, expect)


def test_raised_forearm_hides_a_from_b():
    """The other direction: B's own forearm, B placed (turned by 0 and by 360 - 2 deg)."""
    A, B = _pair(False, True)
    occl = Visibility(half_angle=12.0, occlusion=True)
    pr = problem(A, B, [occl])
    for phi in (0.0, 358.0):
        pose = Pose(identity(pr).x, identity(pr).y, phi)
        assert Visibility(half_angle=12.0).holds(pr, pose)
        assert occl.sees(pr, pose) == (True, False)
        assert _sampled(occl, pr, pose) == (True, False)
    assert "A is hidden or outside B's cone" in occl.explain(pr, identity(pr))


@pytest.mark.parametrize("forearms", [(True, False), (False, True), (True, True)])
def test_search_with_occlusion_matches_the_reference(forearms):
    """The fast stage against `Visibility.holds` on every pose of a window where the forearms
    decide some poses (they remove some of the plain cone test's poses, not all)."""
    A, B = _pair(*forearms)
    occl = Visibility(half_angle=40.0, occlusion=True)
    pr = problem(A, B, [occl], step_xy=STEP, step_deg=30.0)
    res = search(pr, window=WINDOW, workers=1)
    ref = {(k, i, j) for k in range(pr.n_rotations)
           for i in range(WINDOW.i[0], WINDOW.i[1] + 1)
           for j in range(WINDOW.j[0], WINDOW.j[1] + 1)
           if occl.holds(pr, pr.grid_pose(i, j, k))}
    assert res.group.keys() == ref
    plain = search(problem(A, B, [Visibility(half_angle=40.0)], step_xy=STEP, step_deg=30.0),
                   window=WINDOW, workers=1)
    assert ref and ref < plain.group.keys()


def test_a_memo_covers_every_voxel_b_can_reach():
    """The stage's `cones.SeenTable` (from B's columns, not its voxels) holds every grid voxel of
    B placed at every pose of the window, and its box is the one B's voxels give: their
    largest distance from the pivot about the grid origin, shifted by the window, two voxels
    to spare, z-bricks of their layers."""
    from mhvcsp.search import cascade, cones
    from mhvcsp.search.visibility import VisibilityStage

    A, B = _pair(True, True)
    pr = problem(A, B, [Visibility(half_angle=40.0, occlusion=True)], step_xy=STEP,
                 step_deg=30.0)
    prep = cascade.prepare(pr, window=WINDOW)
    table = next(st for st in prep.stages if isinstance(st, VisibilityStage)).seen_a
    b = pr.B.whole
    r = float(np.sqrt((((b.ijk[:, :2] + 0.5) * P - np.asarray(pr.pivot)[:2]) ** 2).sum(1)).max())
    o = np.asarray(pr.grid_origin)[:2]
    lo = np.floor((o - r) / P).astype(np.int64) - 2 + np.array([WINDOW.i[0], WINDOW.j[0]]) * 2
    hi = np.ceil((o + r) / P).astype(np.int64) + 2 + np.array([WINDOW.i[1], WINDOW.j[1]]) * 2
    zb = b.ijk[:, 2] // cones.BRICK
    assert tuple(table.lo) == (lo[0], lo[1], zb.min())
    assert table.shape == (hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, zb.max() - zb.min() + 1)
    for k in range(pr.n_rotations):
        for i, j in ((WINDOW.i[0], WINDOW.j[0]), (WINDOW.i[1], WINDOW.j[1]),
                     (WINDOW.i[0], WINDOW.j[1]), (WINDOW.i[1], WINDOW.j[0])):
            ijk = pr.placed(None, pr.grid_pose(i, j, k)).ijk.astype(np.int64)
            cell = np.concatenate([ijk[:, :2], ijk[:, 2:] // cones.BRICK], axis=1) - table.lo
            assert (cell >= 0).all() and (cell < np.array(table.shape)).all()


def test_rays_and_sampled_segments_agree_but_at_the_silhouette():
    """Over the window, the ray definition and the sampled-segment check give the same answer
    wherever growing or shrinking the own volume by one voxel does not change the latter."""
    A, B = _pair(True, True)
    occl = Visibility(half_angle=40.0, occlusion=True)
    pr = problem(A, B, [occl], step_xy=STEP, step_deg=90.0)
    n = differ = 0
    for k in range(pr.n_rotations):
        for i in range(WINDOW.i[0], WINDOW.i[1] + 1, 2):
            for j in range(WINDOW.j[0], WINDOW.j[1] + 1):
                pose = pr.grid_pose(i, j, k)
                rays, seg = occl.sees(pr, pose), _sampled(occl, pr, pose)
                n += 1
                if rays != seg:
                    differ += 1
                    grown, shrunk = _sampled(occl, pr, pose, 1), _sampled(occl, pr, pose, -1)
                    for v in range(2):
                        if rays[v] != seg[v]:
                            assert grown[v] != shrunk[v], (k, i, j, v)
    assert differ <= n // 10


def _random_viewer(rng, own_ijk, p, tilt):
    """An eye at voxel (2.1, 2.0, 1.9) looking along +x (tilted by up to `tilt` in y and z),
    a random half-angle, and its free depths against the own voxels `own_ijk`."""
    from mhvcsp.geometry.rays import free_depths
    from mhvcsp.volumes.surface import labelled_surface

    own = MHV.from_occupancy(own_ijk, np.ones((len(own_ijk), 1), bool), pitch=p)
    apex = np.array([2.1, 2.0, 1.9]) * p
    axis = np.array([1.0, rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt)])
    axis /= np.linalg.norm(axis)
    half = float(rng.choice([15.0, 40.0, 70.0]))
    return apex, axis, half, free_depths(apex, axis, labelled_surface(own), half_angle=half,
                                         pitch=p, clearance=0.05)


def _random_own_viewer(seed):
    """`_random_viewer` of a random own volume at 0.02 m: ``(rng, p, apex, axis, half, free,
    coarse_free(free), K)``."""
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    p = 0.02
    own_ijk = np.unique(rng.integers(0, 14, (int(rng.integers(20, 200)), 3))
                        + np.array([4, -7, -7]), axis=0)
    apex, axis, half, free = _random_viewer(rng, own_ijk, p, 0.5)
    return rng, p, apex, axis, half, free, cones.coarse_free(free), free.start.shape[0] - 2


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_seen_table_kernel_equals_per_voxel_test(seed):
    """A's memo kernel (`cones.any_seen_from_table`) against the tree kernel and against testing
    every shifted voxel centre (in the cone and nearer than its ray's free depth), on a random
    own volume in front of the eye and a random target; the memo covers part of the grid (and
    is reused by a second batch of queries), then all of it."""
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    p = 0.02
    own_ijk = np.unique(np.concatenate([rng.integers(0, 4, (40, 3)),
                                        rng.integers(0, 12, (int(rng.integers(1, 60)), 3))
                                        + np.array([6, -6, -6])]), axis=0)
    apex, axis, half, free = _random_viewer(rng, own_ijk, p, 0.3)
    coarse = cones.coarse_free(free)
    tgt = np.unique(rng.integers(0, int(rng.integers(3, 20)), (int(rng.integers(1, 300)), 3))
                    + np.array([10, -8, -8]), axis=0)
    tree = cones.tree_of_voxels(tgt, p)
    cos_half, half_rad, rmax = float(np.cos(np.radians(half))), float(np.radians(half)), -1.0
    part = cones.SeenTable(np.array([5, -12, -2], np.int64), (20, 14, 3))
    whole = cones.SeenTable(np.array([-4, -24, -2], np.int64), (50, 50, 4))
    reused = part.memo()
    for table, tab in [(part, reused), (part, reused), (whole, whole.memo())]:
        nq = 40
        shifts = np.zeros((nq, 3), np.int64)
        shifts[:, :2] = rng.integers(-12, 12, (nq, 2))
        got = cones.any_seen_from_table(*tree.arrays(), cones.all_open(), shifts, p, apex, axis,
                                        cos_half, half_rad, rmax, free.basis, free.delta, free.start,
                                        free.free, *coarse, tab, table.lo)
        tree_ans = cones.any_seen_in_cone_tree(
            *tree.arrays(), shifts, p, np.repeat(apex[None], nq, axis=0), axis, cos_half,
            half_rad, rmax, free.basis, free.delta, free.start, free.free, *coarse)
        want = []
        for q in range(nq):
            c = (tgt + shifts[q] + 0.5) * p
            v = c - apex                       # written out as the kernels' sums
            d = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
            inside = (v[:, 0] * axis[0] + v[:, 1] * axis[1] + v[:, 2] * axis[2]
                      >= cos_half * d - 1e-12)
            want.append(bool((inside & free.seen(c, apex=apex)).any()))
        np.testing.assert_array_equal(got, tree_ans)
        np.testing.assert_array_equal(got, np.array(want))
    assert (tab & 255).any() == got.any()      # the whole grid covered: the memo answered


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_seen_table_holds_the_per_voxel_answers_of_the_layers_it_knows(seed):
    """What A's memo kernel leaves in its memo: a layer marked tested holds the per-voxel
    answer (in the cone and nearer than its ray's free depth), and an entry stops at its first
    seen layer, so a cell may know some layers only; reused by later queries (tall targets,
    entries of many layers), the kernel still answers as testing every shifted voxel."""
    from mhvcsp.search import cones

    rng, p = np.random.default_rng(seed), 0.02
    apex, axis, half, free = _random_viewer(
        rng, np.unique(rng.integers(0, 8, (int(rng.integers(20, 120)), 3)) + [4, -4, -4],
                       axis=0), p, 0.3)
    cos_half, half_rad = float(np.cos(np.radians(half))), float(np.radians(half))
    cols = rng.integers(0, 12, (int(rng.integers(1, 40)), 2)) + np.array([10, -6])
    tgt = np.unique(np.concatenate([np.column_stack([np.repeat(c[None], h, 0),
                                                     np.arange(h) + z0])
                                    for c, h, z0 in zip(cols, rng.integers(1, 20, len(cols)),
                                                        rng.integers(-12, 4, len(cols)))]),
                    axis=0)
    tree = cones.tree_of_voxels(tgt, p)
    table = cones.SeenTable(np.array([-4, -24, -3], np.int64), (50, 50, 5))
    tab = table.memo()
    for _ in range(3):
        nq = 60
        shifts = np.zeros((nq, 3), np.int64)
        shifts[:, :2] = np.cumsum(rng.integers(-1, 2, (nq, 2)), axis=0)
        got = cones.any_seen_from_table(*tree.arrays(), cones.all_open(), shifts, p, apex, axis,
                                        cos_half, half_rad, -1.0, free.basis, free.delta,
                                        free.start, free.free, *cones.coarse_free(free), tab,
                                        table.lo)
        want = [_seen_centres((tgt + shifts[q] + 0.5) * p, apex, axis, cos_half, free).any()
                for q in range(nq)]
        np.testing.assert_array_equal(got, np.array(want))
    x, y, z = np.nonzero(tab >> 8)
    for layer in range(cones.BRICK):
        known = ((tab[x, y, z] >> (8 + layer)) & 1).astype(bool)
        ijk = np.column_stack([x, y, z * cones.BRICK + layer])[known] + \
            table.lo * np.array([1, 1, cones.BRICK])
        bits = ((tab[x, y, z] >> layer) & 1).astype(bool)[known]
        if len(ijk):
            np.testing.assert_array_equal(
                bits, _seen_centres((ijk + 0.5) * p, apex, axis, cos_half, free))


def _seen_centres(c: np.ndarray, apex, axis, cos_half: float, free) -> np.ndarray:
    """Per centre ``c (n, 3)``: inside the cone (written out as the kernels' sums) and nearer
    than its ray's free depth."""
    v = c - apex
    d = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    inside = v[:, 0] * axis[0] + v[:, 1] * axis[1] + v[:, 2] * axis[2] >= cos_half * d - 1e-12
    return inside & free.seen(c, apex=apex)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_tree_kernel_along_a_walk_of_the_apex_equals_per_voxel_test(seed):
    """B's kernel (`cones.any_seen_in_cone_tree`) on queries whose apex walks in small steps
    (as the search's translations do: the witness, the earlier ones and the last brick answer
    most, the last brick walked from the entry after the witness's) against testing every
    voxel centre, on a dense random target (bricks of many entries) behind a random own
    volume."""
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    p = 0.02
    own_ijk = np.unique(rng.integers(0, 10, (int(rng.integers(60, 300)), 3))
                        + np.array([4, -5, -5]), axis=0)
    apex0, axis, half, free = _random_viewer(rng, own_ijk, p, 0.3)
    coarse = cones.coarse_free(free)
    n = int(rng.integers(50, 1500))
    tgt = np.unique(rng.integers(0, 24, (n, 3)) + np.array([16, -12, -12]), axis=0)
    tree = cones.tree_of_voxels(tgt, p)
    nq = 200
    steps = rng.uniform(-0.6, 0.6, (nq, 3)) * p
    steps[:, 0] = 0.0
    apexes = apex0 + np.cumsum(steps, axis=0)
    cos_half, half_rad = float(np.cos(np.radians(half))), float(np.radians(half))
    got = cones.any_seen_in_cone_tree(
        *tree.arrays(), np.zeros((nq, 3), np.int64), p, apexes, axis, cos_half, half_rad, -1.0,
        free.basis, free.delta, free.start, free.free, *coarse)
    c = (tgt + 0.5) * p
    want = []
    for q in range(nq):
        v = c - apexes[q]                  # written out as the kernels' sums
        d = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
        inside = (v[:, 0] * axis[0] + v[:, 1] * axis[1] + v[:, 2] * axis[2]
                  >= cos_half * d - 1e-12)
        want.append(bool((inside & free.seen(c, apex=apexes[q])).any()))
    np.testing.assert_array_equal(got, np.array(want))
    # the plain kernel holds wherever this one does (the occlusion filter's first test)
    plain = cones.any_in_cone_tree(*tree.arrays(), np.zeros((nq, 3), np.int64), p, apexes,
                                   axis, cos_half, half_rad, -1.0)
    assert not (got & ~plain).any()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_entry_hit_is_the_middle_of_the_first_run_of_seen_voxels(seed):
    """`cones._entry_hit` (its voxel loop tests scalars, the ray's lookup only between the
    bounds) against `_voxel_seen` voxel by voxel: the middle of the first run of accepted
    voxels, a run counted up to 64 voxels, or -1; with and without occlusion, with the free
    depth bounds of the entry (`_free_range`) and without; without occlusion also the plain
    kernel's `_run_in_cone`."""
    from mhvcsp.search import cones

    entry_hit, free_range = _shim("_entry_hit"), _shim("_free_range")
    run_in_cone = _shim("_run_in_cone")
    rng, p, apex, axis, half, free, (cmin, cmax, pad, G), K = _random_own_viewer(seed)
    cos_half = float(np.cos(np.radians(half)))
    a, x = tuple(apex), tuple(axis)
    basis = tuple(tuple(r) for r in free.basis)
    for _ in range(20):
        n = int(rng.integers(1, 120))
        vz = np.sort(rng.choice(np.arange(-40, 90), n, replace=False)).astype(np.int64)
        entries = np.array([[int(rng.integers(0, 30)), int(rng.integers(-15, 15)), 0, n]],
                           dtype=np.int64)
        rmax = float(rng.choice([-1.0, 0.3]))
        tables = [(np.zeros(1, np.int64), np.zeros(0))]
        tables.append((free.start, free.free))
        for start, fr in tables:
            bounds = [(0.0, np.inf)]
            if len(fr):
                ez = (0.5 * (vz[0] + vz[-1]) + 0.5) * p
                ex = (entries[0, 0] + 0.5) * p
                ey = (entries[0, 1] + 0.5) * p
                er = 0.5 * (vz[-1] - vz[0]) * p * (1 + 1e-12)
                bounds.append(free_range(ex, ey, ez, er, a, basis, free.delta, K, cmin, cmax,
                                         pad, G))
            for near, far in bounds:
                seen = [cones._voxel_seen(0, v, 0, 0, 0, entries, vz, p, a, x, cos_half, rmax,
                                          basis, free.delta, start, fr) for v in range(n)]
                want = -1
                for v in range(n):
                    if seen[v]:
                        w = v + 1
                        while w < n and w < v + 64 and seen[w]:
                            w += 1
                        want = (v + w - 1) // 2
                        break
                got = entry_hit(0, 0, 0, 0, entries, vz, p, a, x, cos_half, rmax, basis,
                                free.delta, start, fr, near, far)
                assert got == want, (near, far, seen)
                if not len(fr):     # the plain kernel's own loop
                    assert run_in_cone(0, 0, 0, 0, entries, vz, p, a, x, cos_half,
                                       rmax) == want


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_free_range_bounds_the_free_depth_of_every_direction_into_the_sphere(seed):
    """`cones._free_range` (the brick bounds the kernels skip, accept and shortcut with) holds
    the free depth of the ray of every direction from the apex into the sphere, at spheres of
    every angular size (the inverse sines bounded from above below 0.5, exact above), the
    test directions drawn on the sphere's surface as well as inside it."""

    free_range, free_depth = _shim("_free_range"), _shim("_free_depth")
    rng, p, apex, axis, _half, free, (cmin, cmax, pad, G), K = _random_own_viewer(seed)
    for _ in range(20):
        d = rng.normal(size=3)
        d = axis + rng.uniform(0, 1.5) * d / np.linalg.norm(d)
        dist = rng.uniform(0.05, 0.6)
        c = apex + dist * d / np.linalg.norm(d)
        rho = dist * float(rng.choice([0.01, 0.1, 0.45, 0.55, 0.9]))
        lo, hi = free_range(c[0], c[1], c[2], rho, apex, free.basis, free.delta, K, cmin,
                            cmax, pad, G)
        u = rng.normal(size=(300, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        r = rho * np.where(np.arange(300) < 150, 1 - 1e-12, rng.uniform(0, 1, 300) ** (1 / 3))
        for q in c + u * r[:, None]:
            v = q - apex
            f = free_depth(v[0], v[1], v[2], free.basis, free.delta, free.start,
                                 free.free)
            assert lo <= f <= hi, (c, rho, q, lo, f, hi)


def _head_and_blobs(rng, p: float, size: int, count: int, spread: int, blobs: int) -> MHV:
    """A random own volume: a head of 7^3 voxels about the origin and 1 to ``blobs - 1`` random
    blobs (up to `size` voxels across, `count` voxels) within `spread` voxels."""
    head = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    parts = [rng.integers(0, int(rng.integers(2, size)), (int(rng.integers(5, count)), 3))
             + rng.integers(-spread, spread, 3) for _ in range(int(rng.integers(1, blobs)))]
    ijk = np.unique(np.concatenate([head] + parts), axis=0)
    return MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=p)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_free_depths_cast_only_rays_that_can_hit_and_agree_with_casting_all(seed):
    """`free_depths` casts only the rays that can meet a ball about a kept own voxel beyond
    the clearance (`conerays.rays_reaching`); its table is bit for bit that of casting every
    ray, on random own volumes (a head about the eye, blobs in and beside the cone) at random
    half-angles, gazes and clearances; and it casts fewer rays than all."""
    from unittest import mock

    from mhvcsp.geometry import rays
    from mhvcsp.volumes.surface import labelled_surface

    rng = np.random.default_rng(seed)
    p = 0.02
    own = _head_and_blobs(rng, p, 8, 80, 25, 5)
    surface = labelled_surface(own)
    apex = (np.array([0.5, 0.5, 0.5]) + rng.uniform(-0.4, 0.4, 3)) * p
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    kw = dict(half_angle=float(rng.choice([10.0, 40.0, 75.0])), pitch=p,
              max_range=float(rng.choice([0.3, 2.0])),
              clearance=float(rng.choice([0.0, 0.05, 0.16])))
    cast = []
    real = rays._rays_to_cast

    def counted(*a):
        out = real(*a)
        cast.append(len(out))
        return out
    with mock.patch.object(rays, "_rays_to_cast", counted):
        got = rays.free_depths(apex, axis, surface, **kw)
    with mock.patch.object(rays, "_rays_to_cast", lambda *a: None):
        want = rays.free_depths(apex, axis, surface, **kw)
    np.testing.assert_array_equal(got.start, want.start)
    np.testing.assert_array_equal(got.free.view(np.uint64), want.free.view(np.uint64))
    if kw["clearance"] > 0.15:          # the head lies within it: it reaches no ray
        assert cast and (cast[0] < len(got.free) or np.isfinite(got.free).all())


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_free_depths_of_an_mhv_are_those_of_its_whole_labelled_surface(seed):
    """`free_depths` of an own `MHV` (`rays._own_cone_scene`: the exposed faces looked up only
    for the voxels a cheap bound keeps, the exact ball test on those) against the scene of its
    whole labelled surface: the same balls (voxels kept) and a table bit for bit the same, on
    random own volumes at random half-angles (89 degrees and up skip the bound), gazes,
    ranges and apexes inside, beside and far from the volume."""
    from mhvcsp.geometry import rays
    from mhvcsp.volumes.surface import labelled_surface

    rng = np.random.default_rng(seed)
    p = 0.02
    own = _head_and_blobs(rng, p, 9, 120, 20, 6)
    apex = (np.array([0.5, 0.5, 0.5]) + rng.uniform(-1.0, 1.0, 3)
            * float(rng.choice([0.4, 8.0, 30.0]))) * p
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = float(rng.choice([5.0, 25.0, 40.0, 70.0, 89.5]))
    reach = None if rng.random() < 0.5 else float(rng.uniform(0.05, 0.6))
    unit = rays.cone_basis(axis)[0]
    fast = rays._cone_scene(own, apex, unit, half, reach)
    slow = rays._cone_scene(labelled_surface(own), apex, unit, half, reach)
    assert fast.n_faces == slow.n_faces
    np.testing.assert_array_equal(fast.balls[0], slow.balls[0])
    np.testing.assert_array_equal(fast.bounds, slow.bounds)
    np.testing.assert_array_equal(fast.origin, slow.origin)
    kw = dict(half_angle=half, pitch=p, max_range=reach, clearance=float(rng.choice([0.0, 0.05])))
    got = rays.free_depths(apex, axis, own, **kw)
    want = rays.free_depths(apex, axis, labelled_surface(own), **kw)
    np.testing.assert_array_equal(got.start, want.start)
    np.testing.assert_array_equal(got.free.view(np.uint64), want.free.view(np.uint64))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_near_cone_keeps_the_voxels_of_the_per_voxel_bound(seed):
    """`rays._near_cone` (blocks of sorted rows culled by a ball about their box, then the exact
    test) keeps exactly the rows that the bound written out per voxel keeps, in order, on random
    own volumes (tall columns and scattered voxels, so blocks within a column, across columns
    and across ``i``), apexes inside and outside, half-angles and ranges."""
    import math

    from mhvcsp.geometry import rays

    rng = np.random.default_rng(seed)
    p = 0.02
    own = _head_and_blobs(rng, p, 30, 400, 20, 6)
    apex = rng.uniform(-25.0, 25.0, 3) * p
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = float(rng.choice([2.0, 20.0, 40.0, 70.0, 88.0]))
    reach = None if rng.random() < 0.5 else float(rng.uniform(0.02, 0.6))
    radius = math.sqrt(3.0) / 2.0 * p
    cos_half = math.cos(math.radians(half))
    c = (own.ijk + 0.5) * p - apex
    d = np.sqrt(c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1] + c[:, 2] * c[:, 2])
    dot = c[:, 0] * axis[0] + c[:, 1] * axis[1] + c[:, 2] * axis[2]
    want = (d <= radius + 1e-6) | (dot >= d * cos_half - 2.0 * radius - 1e-6)
    if reach is not None:
        want &= d - radius <= reach + 1e-6
    got = rays._near_cone(own, apex, axis, cos_half, radius, reach)
    np.testing.assert_array_equal(got, np.flatnonzero(want))


def test_ring_directions_are_the_per_ray_formula():
    """`rays._ring_directions` (trigonometry once per ring) gives, bit for bit, ray ``j`` of ring
    ``k`` at ``cos(k delta) axis + sin(k delta) (cos(psi) u + sin(psi) v)``, ``psi = (j + (k mod
    2) / 2) 2 pi / m_k``, for all rays and for a subset."""
    from mhvcsp.geometry import rays

    rng = np.random.default_rng(3)
    basis = rays.cone_basis(rng.normal(size=3))
    delta, m = rays.cone_rings(40.0, rays.cone_spacing(0.01, 1.5))
    k = np.repeat(np.arange(len(m)), m)
    j = np.arange(len(k)) - np.repeat(np.cumsum(m) - m, m)
    psi = (j + 0.5 * (k % 2)) * (2.0 * np.pi / m[k])
    st = np.sin(k * delta)
    want = (np.cos(k * delta)[:, None] * basis[0] + (st * np.cos(psi))[:, None] * basis[1]
            + (st * np.sin(psi))[:, None] * basis[2])
    np.testing.assert_array_equal(rays._ring_directions(basis, delta, m), want)
    some = np.sort(rng.choice(len(k), 500, replace=False))
    np.testing.assert_array_equal(rays._ring_directions(basis, delta, m, some), want[some])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_coarse_free_is_the_min_and_max_per_ring_block_and_sector_run(seed):
    """`cones.coarse_free` against loops: level ``L`` of ``cmin``/``cmax`` is the smallest and
    largest free depth of the rays of ring block ``b`` whose azimuth ``psi`` lies in sectors
    ``s .. s + 2**L - 1`` (circularly), ``inf``/0 where there is none, and ``pad`` is ``pi``
    over the block's smallest ray count, on random tables (misses as ``inf``)."""
    from mhvcsp.geometry import rays
    from mhvcsp.search import cones

    rng = np.random.default_rng(seed)
    delta, m = rays.cone_rings(float(rng.uniform(5.0, 60.0)), float(rng.uniform(0.02, 0.2)))
    start = np.append(0, np.cumsum(m)).astype(np.int64)
    free = rng.uniform(0.1, 2.0, int(start[-1]))
    free[rng.random(len(free)) < 0.3] = np.inf
    table = rays.FreeDepths(np.zeros(3), np.eye(3), delta, start, free, 0.0)
    G, sectors = int(rng.integers(1, 5)), int(rng.choice([8, 12, 128]))
    lo, hi, pad, g = cones.coarse_free(table, rings=G, sectors=sectors)
    K = len(m) - 1
    nb = (K + G) // G
    assert g == G and lo.shape == hi.shape == (sectors.bit_length(), nb, sectors)
    cell_lo = np.full((nb, sectors), np.inf)
    cell_hi = np.zeros((nb, sectors))
    for k in range(K + 1):
        for j in range(m[k]):
            s = int(np.floor((j + 0.5 * (k % 2)) * (2.0 * np.pi / m[k]) / (2.0 * np.pi)
                             * sectors)) % sectors
            f = free[start[k] + j]
            cell_lo[k // G, s] = min(cell_lo[k // G, s], f)
            cell_hi[k // G, s] = max(cell_hi[k // G, s], f)
    for L in range(lo.shape[0]):
        run = (np.arange(sectors)[:, None] + np.arange(1 << L)) % sectors
        np.testing.assert_array_equal(lo[L], cell_lo[:, run].min(axis=2))
        np.testing.assert_array_equal(hi[L], cell_hi[:, run].max(axis=2))
    np.testing.assert_array_equal(pad, [np.pi / m[b * G:(b + 1) * G].min() for b in range(nb)])
