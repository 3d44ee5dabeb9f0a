"""Eq. 16 as the paper writes it, solved exactly by dynamic programming (METHOD.md 7, eq. 16-18).

The objective over the chain of key segments ``i = 0..I-1`` is

``sum_{i<I-1} |dC^A_i - dC'^A_i|^2 + |dC^B_i - dC'^B_i|^2
+ lam sum_{i<I} (|F^A_i - F'^A_i|^2 + |F^B_i - F'^B_i|^2)``

with ``dC_i = C_{i+1} - C_i`` in the ground plane (z is never edited). The facing term is a
*unary* term of every segment, including the last one, so that a chain of one key segment still
prefers the pose that turns B least. The anchored actor's terms are zero by construction.

The chain is solved exactly. Stage ``i + 1`` of the DP needs, for every solution ``k``,
``min_j V_i[j] + |a_j - b_k|^2`` with ``a_j = P_i[j] + dC_i`` and ``b_k = P_{i+1}[k]`` (``P``
the moving actor's edited roots); with ``|a - b|^2 = |a|^2 + |b|^2 - 2 a.b`` one BLAS product
of ``(k, 3) x (3, j)`` gives the whole cost matrix, processed in column chunks of bounded memory.
Solutions that share an edited root interact with their neighbours identically, so only the
one with the lowest unary cost (lowest index on ties) can be optimal: ``reduce=True`` keeps
just those, which is exact and, for anchor A, collapses the many angles of each grid point.
"""
from __future__ import annotations

import numpy as np

from .objective import Choice, ChoiceProblem, Objective, make_choice, prepare

__all__ = ["CHUNK_BYTES", "paper_objective", "choose_paper", "choose_loop"]

CHUNK_BYTES = 2**20  # blocks that stay in cache are fastest (measured)
# OpenBLAS threads a GEMM once m*n*k >= 65536 * 4; for this k = 3 product on a shared machine the
# threaded version measured 10-20x slower than single-threaded blocks, so blocks stay below it.
_SINGLE_THREAD_GEMM = 65536 * 4 - 1


def paper_objective(prob: ChoiceProblem, indices: np.ndarray) -> Objective:
    """Eq. 16's terms for one solution per key segment (`indices` (I,) int64), directly."""
    prob.check_indices(indices)
    _, _, ra, rb, fa, fb = prob.edited(indices)

    def disp(orig, edited):
        d = np.diff(orig[:, :2], axis=0) - np.diff(edited[:, :2], axis=0)
        return float(np.sum(d**2))

    return Objective(
        displacement_A=disp(prob.roots_A, ra),
        displacement_B=disp(prob.roots_B, rb),
        facing_A=float(np.sum((prob.facings_A - fa) ** 2)),
        facing_B=float(np.sum((prob.facings_B - fb) ** 2)),
        lam=prob.lam,
    )


def _reduce(roots: np.ndarray, unary: np.ndarray) -> np.ndarray:
    """Sorted indices of the best solution (min unary, then lowest index) per distinct root."""
    n = roots.shape[0]
    order = np.lexsort((np.arange(n), unary, roots[:, 1], roots[:, 0]))
    r = roots[order]
    first = np.ones(n, dtype=bool)
    first[1:] = np.any(r[1:] != r[:-1], axis=1)
    return np.sort(order[first])


def _stage_min(values: np.ndarray, a: np.ndarray, b: np.ndarray, chunk_bytes: int):
    """For every ``k``: ``min_j values[j] + |a_j - b_k|^2`` and its lowest argmin ``j``."""
    origin = b.mean(axis=0) if b.shape[0] else np.zeros(2)
    a = a - origin
    b = b - origin
    lhs = np.empty((a.shape[0], 3))
    lhs[:, :2] = -2.0 * a
    lhs[:, 2] = values + np.einsum("ij,ij->i", a, a)
    rhs = np.ones((b.shape[0], 3))
    rhs[:, :2] = b
    bb = np.einsum("ij,ij->i", b, b)
    best = np.empty(b.shape[0])
    arg = np.empty(b.shape[0], dtype=np.int64)
    n = max(1, a.shape[0])
    step = max(1, min(int(chunk_bytes // (8 * n)), _SINGLE_THREAD_GEMM // (3 * n)))
    lhs_t = np.ascontiguousarray(lhs.T)
    for lo in range(0, b.shape[0], step):
        hi = min(lo + step, b.shape[0])
        m = rhs[lo:hi] @ lhs_t  # (k, j), contiguous along j
        idx = np.argmin(m, axis=1)
        arg[lo:hi] = idx
        best[lo:hi] = m[np.arange(hi - lo), idx] + bb[lo:hi]
    return best, arg


def choose_paper(prob: ChoiceProblem, *, reduce: bool = True,
                 chunk_bytes: int = CHUNK_BYTES) -> tuple[np.ndarray, list[int]]:
    """Indices (I,) int64 minimising eq. 16 exactly, and the group sizes after the reduction.

    Exact ties go to the lowest index: at the last key segment, then backwards.
    """
    n_keys = len(prob.poses)
    kept: list[np.ndarray] = []
    stage_roots: list[np.ndarray] = []
    stage_unary: list[np.ndarray] = []
    for i in range(n_keys):
        roots, unary = prob.stage(i)
        rows = _reduce(roots, unary) if reduce else np.arange(roots.shape[0])
        kept.append(rows)
        stage_roots.append(roots[rows])
        stage_unary.append(unary[rows])
    values = stage_unary[0]
    back: list[np.ndarray] = []
    for i in range(n_keys - 1):
        a = stage_roots[i] + prob.displacement(i)
        best, arg = _stage_min(values, a, stage_roots[i + 1], int(chunk_bytes))
        values = best + stage_unary[i + 1]
        back.append(arg)
    local = np.empty(n_keys, dtype=np.int64)
    local[-1] = int(np.argmin(values))
    for i in range(n_keys - 2, -1, -1):
        local[i] = back[i][local[i + 1]]
    indices = np.array([kept[i][local[i]] for i in range(n_keys)], dtype=np.int64)
    return indices, [k.shape[0] for k in kept]


def choose_loop(groups, roots_A, roots_B, facings_A, facings_B, *, lam: float = 1.0, anchor: str = "A") -> Choice:
    """The same DP as `choose_solutions` with plain Python loops and no reduction (reference)."""
    prob = prepare(groups, roots_A, roots_B, facings_A, facings_B, lam=lam, anchor=anchor)
    n_keys = len(prob.poses)
    stages = [prob.stage(i) for i in range(n_keys)]
    values = list(stages[0][1])
    back = []
    for i in range(n_keys - 1):
        d = prob.displacement(i)
        prev = stages[i][0]
        nxt, unary = stages[i + 1]
        new, arg = [], []
        for k in range(nxt.shape[0]):
            bx, by = nxt[k]
            best, best_j = np.inf, -1
            for j in range(prev.shape[0]):
                ex = d[0] - (bx - prev[j, 0])
                ey = d[1] - (by - prev[j, 1])
                c = values[j] + ex * ex + ey * ey
                if c < best:
                    best, best_j = c, j
            new.append(best + unary[k])
            arg.append(best_j)
        values = new
        back.append(arg)
    idx = [int(np.argmin(values))]
    for i in range(n_keys - 2, -1, -1):
        idx.append(back[i][idx[-1]])
    indices = np.array(idx[::-1], dtype=np.int64)
    return make_choice(prob, indices, [p.shape[0] for p in prob.poses], paper_objective)
