"""The relative (frame-invariant) DP objective: exact against brute force, invariant to capture yaw."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from choice_oracles import relative_bruteforce
from mhvcsp.choice import choose_solutions, prepare
from mhvcsp.choice.relative import relative_objective


def _groups(rng, n_keys, n_max, step):
    groups = []
    for i in range(n_keys):
        origin = rng.normal(size=2)
        n = int(rng.integers(1, n_max + 1))
        ij = rng.integers(-4, 5, (n, 2))
        phi = rng.choice(np.arange(0, 360, 30.0), n)
        poses = np.c_[origin + ij * step, phi]
        groups.append(np.unique(poses, axis=0))
    return groups


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), n_keys=st.integers(2, 4), anchor=st.sampled_from(["A", "B"]),
       lam=st.sampled_from([0.0, 0.3, 1.0, 5.0]))
def test_relative_dp_matches_bruteforce(seed, n_keys, anchor, lam):
    rng = np.random.default_rng(seed)
    step = 0.05
    groups = _groups(rng, n_keys, 5, step)
    ra, rb = rng.normal(size=(n_keys, 3)), rng.normal(size=(n_keys, 3))
    fa, fb = rng.normal(size=(n_keys, 2)), rng.normal(size=(n_keys, 2))
    choice = choose_solutions(groups, ra, rb, fa, fb, lam=lam, anchor=anchor,
                              objective="relative", step_xy=step, tie=0.0)
    prob = prepare(groups, ra, rb, fa, fb, lam=lam, anchor=anchor)
    brute = relative_bruteforce(prob)
    best = relative_objective(prob, brute).total
    assert choice.cost == pytest.approx(best, abs=1e-9)
    assert choice.equally_good["solutions"] == 1
    # with a tolerance the choice may move to a more central chain, never beyond the tolerance
    tie = 0.1
    near = choose_solutions(groups, ra, rb, fa, fb, lam=lam, anchor=anchor,
                            objective="relative", step_xy=step, tie=tie)
    assert best - 1e-9 <= near.cost <= best + tie + 1e-9
    assert near.equally_good["solutions"] >= 1


def test_grid_and_dense_transitions_agree():
    rng = np.random.default_rng(7)
    step = 0.02
    groups = _groups(rng, 4, 60, step)
    ra, rb = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    fa, fb = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    grid = choose_solutions(groups, ra, rb, fa, fb, objective="relative", step_xy=step)
    dense = choose_solutions(groups, ra, rb, fa, fb, objective="relative", step_xy=None)
    assert grid.cost == pytest.approx(dense.cost, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_groups_sorted_by_rotation_give_the_same_choice(seed):
    """A search's groups come sorted by rotation (a fast path); any other order is the same."""
    rng = np.random.default_rng(seed)
    step = 0.02
    groups = _groups(rng, 3, 12, step)
    by_phi = [g[np.argsort(g[:, 2], kind="stable")] for g in groups]
    ra, rb = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    fa, fb = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    a = choose_solutions(groups, ra, rb, fa, fb, objective="relative", step_xy=step, tie=0.0)
    b = choose_solutions(by_phi, ra, rb, fa, fb, objective="relative", step_xy=step, tie=0.0)
    assert b.cost == pytest.approx(a.cost, abs=1e-12)
    prob = prepare(by_phi, ra, rb, fa, fb, lam=1.0, anchor="A")
    assert b.cost == pytest.approx(relative_objective(prob, relative_bruteforce(prob)).total,
                                   abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_grid_stage_of_a_sorted_group_is_that_of_any_order(seed):
    """`_GridStage.of` on rotations sorted (the classes found where phi changes, its order
    lent by `identity`) against the same poses shuffled (classes by `np.unique`): the same
    classes, each holding the same poses; rotations within 1e-9 degrees are one class."""
    from mhvcsp.choice.relative import _GridStage

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    phi = np.sort(rng.choice(np.arange(0, 360, 30.0), n) + rng.choice([0.0, 1e-11, -1e-11], n))
    pos = rng.integers(-5, 5, (n, 2)) * 0.02 + 0.1
    a = _GridStage.of(pos, phi, 0.02, np.arange(n + int(rng.integers(0, 3)), dtype=np.int64))
    perm = rng.permutation(n)
    if np.all(phi[perm][1:] >= phi[perm][:-1]):
        perm = perm[::-1]
    b = _GridStage.of(pos[perm], phi[perm], 0.02)
    np.testing.assert_array_equal(a.angles, np.unique(np.round(phi, 9)))
    np.testing.assert_array_equal(a.angles, b.angles)
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(a.order, np.arange(n))
    for c in range(len(a.angles)):
        rows_a = a.order[a.start[c]:a.start[c + 1]]
        rows_b = perm[b.order[b.start[c]:b.start[c + 1]]]
        assert sorted(rows_a.tolist()) == sorted(rows_b.tolist())


def test_constant_rigid_edit_costs_nothing_whatever_the_capture_yaw():
    """A chain of poses that all come from one rigid placement of B has zero relative cost,
    while the paper's literal objective charges it for B's capture yaw."""
    rng = np.random.default_rng(1)
    roots_B = np.c_[rng.normal(size=(3, 2)), np.ones(3)]
    phi = 250.0
    c, s = np.cos(np.radians(phi)), np.sin(np.radians(phi))
    moved = roots_B[:, :2] @ np.array([[c, -s], [s, c]]).T + [0.3, -0.2]
    true = [np.array([[x, y, phi]]) for x, y in moved]
    decoys = [np.array([[x + 0.4, y, 0.0]]) for x, y in moved[:1]] + [np.empty((0, 3))] * 2
    groups = [np.concatenate([t, d]) for t, d in zip(true, decoys)]
    roots_A = np.zeros((3, 3))
    f = np.tile([1.0, 0.0], (3, 1))
    rel = choose_solutions(groups, roots_A, roots_B, f, f, objective="relative", step_xy=None)
    assert rel.cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(rel.indices, [0, 0, 0])
    paper = choose_solutions(groups, roots_A, roots_B, f, f, objective="paper")
    assert paper.cost > 1.0


def _line_of_exact_solutions(n_shift: int, step: float):
    """Three key segments whose groups hold the same rigid placement of B shifted by -k..k
    steps along x: 2k+1 constant chains, all of cost 0."""
    rng = np.random.default_rng(3)
    roots_B = np.c_[rng.normal(size=(3, 2)), np.ones(3)]
    phi = 90.0
    c, s = np.cos(np.radians(phi)), np.sin(np.radians(phi))
    moved = roots_B[:, :2] @ np.array([[c, -s], [s, c]]).T + [0.3, -0.2]
    shifts = np.arange(-n_shift, n_shift + 1) * step
    groups = [np.c_[x + shifts, np.full(len(shifts), y), np.full(len(shifts), phi)]
              for x, y in moved]
    f = np.tile([1.0, 0.0], (3, 1))
    return groups, np.zeros((3, 3)), roots_B, f


def test_equally_good_chains_give_the_central_one():
    step = 0.01
    groups, roots_A, roots_B, f = _line_of_exact_solutions(5, step)
    exact = choose_solutions(groups, roots_A, roots_B, f, f, objective="relative",
                             step_xy=step, tie=0.0)
    central = choose_solutions(groups, roots_A, roots_B, f, f, objective="relative",
                               step_xy=step)   # default tie: one grid step squared
    assert exact.cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(exact.indices, [0, 0, 0])     # a corner of the family
    assert central.cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(central.indices, [5, 5, 5])   # the middle of -5..5
    eg = central.equally_good
    assert eg["solutions"] == 11
    assert eg["tie"] == pytest.approx(step ** 2)
    assert eg["spread_m"] == pytest.approx(5 * step)
    assert eg["spread_deg"] == pytest.approx(0.0, abs=1e-9)


def test_tie_is_validated():
    groups, roots_A, roots_B, f = _line_of_exact_solutions(1, 0.01)
    with pytest.raises(ValueError, match="tie"):
        choose_solutions(groups, roots_A, roots_B, f, f, objective="relative", tie=-1.0)
