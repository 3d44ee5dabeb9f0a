"""The off-grid transition of the relative DP by nearest neighbours (`_tree_transition`) against
the dense one that compares every pair (`_dense_transition`), and the whole off-grid choice with
either (issue 18: a three-actor chain with 459,275 x 20,250 rows)."""
from __future__ import annotations

import numpy as np
import pytest

from mhvcsp.choice import choose_solutions, relative
from mhvcsp.choice.relative import _dense_transition, _tree_transition


def _stage(rng, n, spread=0.4, angles=8):
    pos = rng.normal(0.0, spread, (n, 2))
    phi = rng.integers(0, angles, n) * (360.0 / angles) + rng.choice([0.0, 0.3], n)
    return pos, phi


@pytest.mark.parametrize("seed", range(40))
def test_tree_transition_is_the_dense_one(seed):
    rng = np.random.default_rng(seed)
    na, nb = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    pa, phia = _stage(rng, na)
    pb, phib = _stage(rng, nb)
    values = rng.exponential(0.2, na) * rng.integers(0, 2, na)   # many exact zeros: ties
    values[rng.random(na) < 0.2] = np.inf
    lam = float(rng.choice([0.0, 0.5, 1.0, 3.0]))
    cutoff = float(rng.choice([np.inf, 0.3, 1.0]))
    best_d, _ = _dense_transition(values, pa, phia, pb, phib, lam)
    best_d[best_d >= cutoff] = np.inf
    best_t, arg_t = _tree_transition(values, pa, phia, pb, phib, lam, cutoff)
    best_t[best_t >= cutoff] = np.inf
    assert np.array_equal(np.isfinite(best_d), np.isfinite(best_t))
    fin = np.isfinite(best_d)
    np.testing.assert_allclose(best_t[fin], best_d[fin], rtol=1e-12, atol=1e-12)
    # the predecessor found achieves that cost (it may differ from the dense one on exact ties)
    a = arg_t[fin]
    turn = 2.0 - 2.0 * np.cos(np.radians(phia[a] - phib[fin]))
    cost = values[a] + ((pa[a] - pb[fin]) ** 2).sum(-1) + lam * turn
    np.testing.assert_allclose(cost, best_d[fin], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(12))
def test_off_grid_choice_is_the_same_with_the_tree(seed, monkeypatch):
    """Anchor B (off the grid): the optimum and the equally good family are the dense ones."""
    rng = np.random.default_rng(100 + seed)
    n_keys = int(rng.integers(2, 5))
    groups = []
    for _ in range(n_keys):
        n = int(rng.integers(3, 40))
        groups.append(np.column_stack([rng.integers(0, 6, n) * 0.05, rng.integers(0, 6, n) * 0.05,
                                       rng.integers(0, 8, n) * 45.0]))
        groups[-1] = np.unique(groups[-1], axis=0)
    roots_A = np.column_stack([rng.normal(0, 0.3, (n_keys, 2)), np.ones(n_keys)])
    roots_B = np.column_stack([rng.normal(0, 0.3, (n_keys, 2)), np.ones(n_keys)])
    fac = np.tile([1.0, 0.0], (n_keys, 1))
    tie = float(rng.choice([0.0, 1e-4, 0.01]))
    kw = dict(lam=1.0, anchor="B", objective="relative", tie=tie)
    dense = choose_solutions(groups, roots_A, roots_B, fac, fac, **kw)
    monkeypatch.setattr(relative, "DENSE_PAIRS", 0)
    tree = choose_solutions(groups, roots_A, roots_B, fac, fac, **kw)
    assert tree.cost == pytest.approx(dense.cost, rel=1e-12, abs=1e-12)
    if tie > 0:
        assert len(tree.family) == len(dense.family)
        for f, g in zip(tree.family, dense.family):
            assert np.array_equal(f, g)
