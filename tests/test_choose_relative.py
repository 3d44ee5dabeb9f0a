"""The relative (frame-invariant) DP objective: exact against brute force, invariant to capture yaw."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mhvcsp.choose import _prepare, choose_solutions
from mhvcsp.choose_relative import relative_bruteforce, relative_objective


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
                              objective="relative", step_xy=step)
    prob = _prepare(groups, ra, rb, fa, fb, lam, anchor)
    brute = relative_bruteforce(prob)
    assert choice.cost == pytest.approx(relative_objective(prob, brute).total, abs=1e-9)


def test_grid_and_dense_transitions_agree():
    rng = np.random.default_rng(7)
    step = 0.02
    groups = _groups(rng, 4, 60, step)
    ra, rb = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    fa, fb = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    grid = choose_solutions(groups, ra, rb, fa, fb, objective="relative", step_xy=step)
    dense = choose_solutions(groups, ra, rb, fa, fb, objective="relative", step_xy=None)
    assert grid.cost == pytest.approx(dense.cost, abs=1e-9)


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
