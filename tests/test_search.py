"""The placement search against the reference: exact sets of grid poses on analytic shapes."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility
from mhvcsp.constraints.dictionary import ALL_TYPES, interaction_type
from mhvcsp.errors import ResourceError, ScriptError
from mhvcsp.volumes.mhv import MHV, ActorVolumes
from mhvcsp.search import SearchResult, SolutionGroup, Window, search
from search_reference import in_windows, reference_check, reference_search
from mhvcsp.tolerances import Tolerances

P = 0.01


def box(lo, size) -> np.ndarray:
    ax = [np.arange(a, a + n) for a, n in zip(lo, size)]
    return np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)


def ball(c, r) -> np.ndarray:
    g = box(np.asarray(c) - r, (2 * r + 1,) * 3)
    return g[((g - np.asarray(c)) ** 2).sum(1) <= r * r]


def moving(shape, start, move, tau, **kw) -> list[np.ndarray]:
    """Frames of `shape` ("box" or "ball") moving from `start` by `move` voxels over tau frames."""
    out = []
    for t in range(tau):
        at = np.round(np.asarray(start) + np.asarray(move) * t / max(tau - 1, 1)).astype(int)
        out.append(box(at, kw["size"]) if shape == "box" else ball(at, kw["r"]))
    return out


def actor(name, parts: dict, facing=(1.0, 0.0), gaze_z=0.0, rot90: int = 0,
          shift=(0, 0, 0)) -> ActorVolumes:
    """ActorVolumes from per-frame voxel lists; optionally rotated by quarter turns and shifted
    (exact grid maps of the whole input: voxel (i, j) -> (-j - 1, i) per quarter turn)."""
    def tf(v):
        v = np.asarray(v, dtype=np.int64).copy()
        for _ in range(rot90 % 4):
            v = np.stack([-v[:, 1] - 1, v[:, 0], v[:, 2]], 1)
        return v + np.asarray(shift)

    f = np.array(facing, dtype=float)
    for _ in range(rot90 % 4):
        f = np.array([-f[1], f[0]])
    mhvs = {n: MHV.from_frames([tf(v) for v in frames], pitch=P, facing=f, name=f"{name}/{n}")
            for n, frames in parts.items()}
    tau = next(iter(mhvs.values())).tau
    whole = list(mhvs.values())
    u = whole[0]
    for m in whole[1:]:
        u = u.union(m)
    eye = np.tile(u.root + [0.0, 0.0, 0.02], (tau, 1))
    gaze = np.tile([f[0], f[1], gaze_z], (tau, 1))
    gaze /= np.linalg.norm(gaze, axis=1, keepdims=True)
    return ActorVolumes(name, mhvs, eye, gaze)


def sword_pair(tau=4, rot90=(0, 0), shift=((0, 0, 0), (0, 0, 0))):
    A = actor("A", {"body": moving("box", (0, 0, 0), (1, 0, 0), tau, size=(3, 3, 8)),
                    "sword": moving("box", (3, 1, 5), (2, 0, -2), tau, size=(5, 1, 1))},
              rot90=rot90[0], shift=shift[0])
    B = actor("B", {"body": moving("box", (20, 5, 0), (-1, 0, 0), tau, size=(3, 3, 8)),
                    "sword": moving("box", (14, 6, 3), (-1, -2, 2), tau, size=(6, 1, 1))},
              facing=(-1.0, 0.0), rot90=rot90[1], shift=shift[1])
    return A, B


def assert_exact(problem, *, margin=1, workers=1):
    """The search's group is exactly the reference's on the window (the translations where the
    boxes of A and of the placed B come within the contact reach). With an interaction the
    reference finds nothing beyond it either: over the window grown by `margin`, the sets are
    equal; without one, poses off the window may satisfy the constraints and are not asked."""
    res = search(problem, workers=workers)
    ref = reference_search(problem, margin=margin)
    if not any(isinstance(c, Interaction) for c in problem.constraints):
        ref = in_windows(problem, ref)
    assert res.group.keys() == ref
    assert res.survivors[-1][1] == len(ref)
    return res


# --- exactness: every type, mode and constraint mix ------------------------------------------
@pytest.mark.parametrize("itype", ALL_TYPES, ids=lambda t: t.label)
def test_every_type_matches_reference(itype):
    A = actor("A", {"body": moving("ball", (0, 0, 4), (4, 0, 0), 5, r=2)})
    B = actor("B", {"body": moving("ball", (20, 3, 4), (-3, 0, 1), 5, r=2)}, facing=(-1, 0))
    prob = KeyProblem("k", A, B, (Interaction(itype, tol=Tolerances(frames=1)),
                                  Bounds(L=(0.0, 0.07))), step_xy=P, step_deg=45.0)
    res = assert_exact(prob)
    assert [n for n, _ in res.survivors] == ["window", "bounds", "interaction"]


def _problem_strategy(*, interaction: bool | None = None):
    """Random small problems; with or without an interaction (drawn unless `interaction`)."""
    @st.composite
    def problems(draw):
        tau = draw(st.integers(2, 5))

        def shape_frames(origin_x):
            kind = draw(st.sampled_from(["box", "ball"]))
            start = (origin_x + draw(st.integers(-2, 2)), draw(st.integers(-2, 2)),
                     draw(st.integers(0, 3)))
            move = tuple(draw(st.integers(-3, 3)) for _ in range(3))
            if kind == "box":
                size = tuple(draw(st.integers(1, 3)) for _ in range(3))
                return moving("box", start, move, tau, size=size)
            return moving("ball", start, move, tau, r=draw(st.integers(1, 2)))

        A = actor("A", {"body": shape_frames(0), "sword": shape_frames(3)},
                  facing=(1.0, draw(st.floats(-1, 1))), gaze_z=draw(st.floats(-0.5, 0.5)))
        B = actor("B", {"body": shape_frames(12), "sword": shape_frames(9)},
                  facing=(-1.0, draw(st.floats(-1, 1))), gaze_z=draw(st.floats(-0.5, 0.5)))
        cons = []
        if interaction or (interaction is None and draw(st.booleans())):
            parts = draw(st.sampled_from([(None, None), ("sword", "sword"), ("sword", "body"),
                                          ("body", None)]))
            tol = Tolerances(frames=draw(st.integers(0, 1)),
                             contact=draw(st.sampled_from([None, 0.0, 0.015])))
            cons.append(Interaction(draw(st.sampled_from(ALL_TYPES)), parts=parts, tol=tol))
        if draw(st.booleans()):
            cons.append(Fidelity(draw(st.sampled_from([(("body", "body"),),
                                                       (("body", "body"), ("sword", "body"))]))))
        if draw(st.booleans()):
            cons.append(Visibility(half_angle=draw(st.sampled_from([20.0, 45.0, 80.0])),
                                   max_range=draw(st.sampled_from([None, 0.12])),
                                   occlusion=draw(st.booleans())))
        if draw(st.booleans()):
            cons.append(Bounds(L=(0.0, draw(st.sampled_from([0.05, 0.1]))),
                               theta_B=draw(st.sampled_from([None, (-120.0, 60.0)]))))
        draw(st.randoms()).shuffle(cons)
        return KeyProblem("h", A, B, tuple(cons), step_xy=draw(st.sampled_from([P, 2 * P])),
                          step_deg=draw(st.sampled_from([60.0, 90.0, 120.0])))
    return problems()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problem_strategy())
def test_random_problems_match_reference(problem):
    assert_exact(problem)


def test_parts_fidelity_visibility_mix():
    A, B = sword_pair()
    prob = KeyProblem("mix", A, B, (
        Visibility(half_angle=40.0), Fidelity((("body", "body"), ("sword", "body"))),
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword"))),
        step_xy=P, step_deg=30.0)
    res = assert_exact(prob)
    assert [n for n, _ in res.survivors] == ["window", "interaction", "fidelity", "visibility"]
    counts = [c for _, c in res.survivors]
    assert counts == sorted(counts, reverse=True) and counts[-1] > 0


# --- invariance -------------------------------------------------------------------------------
def _relative_set(res, nd=6):
    g = res.group
    return {(round(a, nd), round(b, nd), round(c, nd)) for a, b, c in zip(g.L, g.theta_A,
                                                                            g.theta_B)}


def _sword_problem(A, B, step_deg=90.0):
    return KeyProblem("inv", A, B, (
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword")),
        Fidelity()), step_xy=P, step_deg=step_deg)


def test_invariance_quarter_turns_and_shifts():
    base = search(_sword_problem(*sword_pair()), workers=1)
    assert len(base.group) > 0
    for rot, shift in [((1, 0), ((0, 0, 0), (0, 0, 0))), ((0, 3), ((5, -7, 0), (0, 0, 0))),
                       ((2, 1), ((-3, 4, 0), (11, 2, 0)))]:
        moved = search(_sword_problem(*sword_pair(rot90=rot, shift=shift)), workers=1)
        assert _relative_set(moved) == _relative_set(base)


def test_invariance_general_rotation():
    """Quarter turns of the inputs at 30 degree steps: the placements at angles that are not
    quarter turns are resampled with other rounding (cos 120 is not -sin 30 to the bit), yet the
    solution group is the same, solution for solution (a voxel centre landing on a source
    voxel's boundary could tell them apart; none does here), so no tolerance is needed."""
    base = search(_sword_problem(*sword_pair(), step_deg=30.0), workers=1)
    assert len(base.group) > 0
    for rot in [(1, 2), (3, 1)]:
        moved = search(_sword_problem(*sword_pair(rot90=rot), step_deg=30.0), workers=1)
        assert len(moved.group) == len(base.group)
        assert moved.survivors == base.survivors
        assert _relative_set(moved) == _relative_set(base)


# --- executors ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_workers_and_dask_identical():
    distributed = pytest.importorskip("distributed")
    prob = _sword_problem(*sword_pair(), step_deg=30.0)
    one = search(prob, workers=1)
    two = search(prob, workers=2)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = search(prob, client=client)
    for other in (two, dask):
        assert other.survivors == one.survivors
        for name in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
            np.testing.assert_array_equal(getattr(other.group, name), getattr(one.group, name))


# --- explanation, resources, results ------------------------------------------------------------
def test_impossible_segment_is_explained():
    A, B = sword_pair()
    # the swords meet, but always with lateral voxels: end&end on a start-only B is impossible
    prob = KeyProblem("no", A, B, (
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword")),
        Visibility(half_angle=1.0, max_range=0.02)), step_xy=P, step_deg=90.0)
    res = search(prob, workers=1)
    assert res.status == "empty" and len(res.group) == 0
    assert res.survivors[1][1] > 0 and res.survivors[-1] == ("visibility", 0)
    assert res.explanation.startswith(f"visibility removed the last {res.survivors[1][1]} poses")
    assert "half_angle" in res.explanation
    assert reference_search(prob) == set()


def test_huge_request_raises_resource_error():
    A, B = sword_pair()
    prob = KeyProblem("big", A, B, (Fidelity(),), step_xy=P, step_deg=1.0)
    with pytest.raises(ResourceError, match="GiB.*step"):
        search(prob, workers=1, max_memory=10_000)


def test_grid_validation():
    A, B = sword_pair()
    prob = KeyProblem("bad", A, B, (Fidelity(),), step_xy=0.015, step_deg=90.0)
    with pytest.raises(ScriptError, match="multiple of grid.voxel"):
        search(prob, workers=1)


def test_explicit_window_and_csv_roundtrip(tmp_path):
    A, B = sword_pair()
    prob = _sword_problem(A, B)
    full = search(prob, workers=1)
    win = Window(i=(-3, 3), j=(-2, 2), rotations=(0, 1))
    part = search(prob, workers=1, window=win)
    inside = {p for p in full.group.keys() if p[0] in (0, 1) and -3 <= p[1] <= 3
              and -2 <= p[2] <= 2}
    assert part.group.keys() == inside
    assert part.survivors[0] == ("window", 2 * 7 * 5)
    path = tmp_path / "s.csv"
    full.group.to_csv(path)
    back = SolutionGroup.from_csv(path)
    np.testing.assert_array_equal(back.L, full.group.L)
    np.testing.assert_array_equal(back.phi, full.group.phi)
    assert isinstance(full, SearchResult) and full.to_json()["solutions"] == len(full.group)
    poses = full.group.poses()
    assert reference_check(prob, np.stack([full.group.k, full.group.i, full.group.j], 1)).all()
    assert len(poses) == len(full.group)


# --- fast paths against obvious ones ------------------------------------------------------------
def _placed_columns(vox: np.ndarray):
    """Unrotated columns of voxels ``(n, 4)`` of (x, y, z, group), as the kernels take them."""
    vox = vox[np.lexsort((vox[:, 2], vox[:, 1], vox[:, 0]))]
    new = np.ones(len(vox), dtype=bool)
    new[1:] = np.any(vox[1:, :2] != vox[:-1, :2], axis=1)
    starts = np.flatnonzero(new)
    col_start = np.append(starts, len(vox)).astype(np.int64)
    txy = np.ascontiguousarray(vox[starts, :2], dtype=np.int64)
    return (txy, np.arange(len(starts), dtype=np.int64), col_start,
            np.ascontiguousarray(vox[:, 2], dtype=np.int64),
            np.ascontiguousarray(vox[:, 3], dtype=np.int64))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(1, 2))
def test_runs_meet_equals_brute_force(seed, s, n_groups):
    from mhvcsp.search import bits

    rng = np.random.default_rng(seed)
    occ = rng.random((7, 9, 4)) < 0.3
    org = rng.integers(-5, 5, 3)
    a = np.argwhere(occ) + org
    b = np.unique(rng.integers(-4, 6, (int(rng.integers(1, 30)), 3)), axis=0)
    b = np.concatenate([b, rng.integers(0, n_groups, (len(b), 1))], axis=1)
    group = int(rng.integers(0, n_groups))
    win_lo = rng.integers(-8, 0, 2)
    ni, nj = int(rng.integers(1, 15)), int(rng.integers(1, 140))
    a_runs, a_start, a_z0 = bits.field_runs(occ, org)
    txy, src, col_start, vz, vg = _placed_columns(b)
    z0, nz = int(b[:, 2].min()) - 1, int(np.ptp(b[:, 2])) + 3
    b_runs, b_start = bits.column_runs(txy, src, col_start, vz, vg, n_groups, z0, nz)
    out = np.zeros((ni, bits.mask_words(nj)), dtype=np.uint64)
    bits.meet(out, a_runs, a_start, a_z0, b_runs, b_start, z0, nz, group, s, win_lo)
    got = bits.bits_to_mask(out, nj)
    want = np.zeros((ni, nj), dtype=bool)
    aset = set(map(tuple, a.tolist()))
    for x, y, z, g in b.tolist():
        if g != group:
            continue
        for ti in range(ni):
            for tj in range(nj):
                i, j = ti + win_lo[0], tj + win_lo[1]
                if (x + s * i, y + s * j, z) in aset:
                    want[ti, tj] = True
    np.testing.assert_array_equal(got, want)
    # every group against its own runs of A, OR-ed into the rows still alive (`meet_groups`)
    alive = rng.random(ni) < 0.7
    starts = np.zeros((n_groups, len(a_start)), dtype=np.int64)
    starts[group] = a_start
    out = np.zeros((ni, bits.mask_words(nj)), dtype=np.uint64)
    bits.meet_groups(out, alive, a_runs, starts, a_z0, b_runs, b_start, z0, nz, s, win_lo)
    np.testing.assert_array_equal(bits.bits_to_mask(out, nj), want & alive[:, None])


@pytest.mark.parametrize("method", ["votes", "runs"])
@settings(max_examples=10, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(problem=_problem_strategy(interaction=True))
def test_interaction_methods_match_reference(method, problem, monkeypatch):
    from mhvcsp.search import interaction

    monkeypatch.setattr(interaction, "INTERACTION_METHOD", method)
    assert_exact(problem)
