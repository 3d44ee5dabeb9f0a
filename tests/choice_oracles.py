"""Brute-force oracles of the choice (`mhvcsp.choice`): every combination, for tiny inputs."""
from __future__ import annotations

import itertools

import numpy as np

from mhvcsp.choice.objective import Choice, ChoiceProblem, make_choice, prepare
from mhvcsp.choice.paper import paper_objective
from mhvcsp.choice.relative import relative_objective
from mhvcsp.geometry.rigid import apply_edit, apply_edit_to_facings


def choose_bruteforce(groups, roots_A, roots_B, facings_A, facings_B, *, lam: float = 1.0,
                      anchor: str = "A") -> Choice:
    """Every combination evaluated at once (eq. 16 on the full product grid); for tiny inputs.

    Both actors' edited roots and facings come straight from the edits, not from the DP's
    reduced stage description, and the lowest flat index of the product wins ties.
    """
    prob = prepare(groups, roots_A, roots_B, facings_A, facings_B, lam=lam, anchor=anchor)
    sizes = [p.shape[0] for p in prob.poses]
    n_keys = len(sizes)
    if int(np.prod(sizes, dtype=float)) > 2_000_000:
        raise ValueError(f"brute force over {sizes} solutions is too large; use choose_solutions")
    edited = []
    for i in range(n_keys):
        ea, eb = prob.edits(i)
        edited.append((
            apply_edit(ea, prob.roots_A[i])[:, :2], apply_edit(eb, prob.roots_B[i])[:, :2],
            apply_edit_to_facings(ea, prob.facings_A[i]), apply_edit_to_facings(eb, prob.facings_B[i]),
        ))

    def axis(values, i):  # put a per-solution vector of key i on axis i of the product grid
        shape = [1] * n_keys
        shape[i] = sizes[i]
        return values.reshape(shape)

    total = np.zeros([1] * n_keys)
    for i in range(n_keys):
        ra, rb, fa, fb = edited[i]
        unary = np.sum((prob.facings_A[i] - fa) ** 2, 1) + np.sum((prob.facings_B[i] - fb) ** 2, 1)
        total = total + prob.lam * axis(unary, i)
    for i in range(n_keys - 1):
        for k, roots in ((0, prob.roots_A), (1, prob.roots_B)):
            d = roots[i + 1, :2] - roots[i, :2]
            for c in range(2):
                e = d[c] - (axis(edited[i + 1][k][:, c], i + 1) - axis(edited[i][k][:, c], i))
                total = total + e**2
    best = np.unravel_index(int(np.argmin(total)), total.shape)
    return make_choice(prob, np.array(best, dtype=np.int64), sizes, paper_objective)


def relative_bruteforce(prob: ChoiceProblem) -> np.ndarray:
    """Indices minimising the relative objective over every combination (tiny inputs only)."""
    sizes = [p.shape[0] for p in prob.poses]
    if int(np.prod(sizes, dtype=float)) > 200_000:
        raise ValueError(f"brute force over {sizes} solutions is too large")
    best, best_idx = np.inf, None
    for combo in itertools.product(*[range(n) for n in sizes]):
        c = relative_objective(prob, np.array(combo)).total
        if c < best - 1e-15:
            best, best_idx = c, combo
    return np.array(best_idx, dtype=np.int64)
