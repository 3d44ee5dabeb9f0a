"""The compiled core of `mhvcsp.geometry.placement.place_columns`: which target column copies which
source column under a rigid motion of the ground plane (docs/internals.md "Placing B").

Kept apart so that `mhvcsp.constraints` imports numba only when a volume is placed.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["column_targets", "column_boxes", "dense_targets", "sparse_targets"]

_INT_MAX = np.iinfo(np.int64).max   # module constants: numba freezes them, no iinfo typed
_INT_MIN = np.iinfo(np.int64).min


@njit(cache=True, nogil=True, inline="always")
def _targets_of(cols, q, r00, r01, r10, r11, f0, f1, c0, c1, found):
    """The targets of source column `q`, written to ``found (9, 2)`` in ``(i, j)`` order;
    returns how many: the 3 x 3 columns around its forward image that map back into it."""
    h0 = 0.5 - f0
    h1 = 0.5 - f1
    u = cols[q, 0] + 0.5 - c0
    v = cols[q, 1] + 0.5 - c1
    bi = np.floor(r00 * u + r01 * v + f0)
    bj = np.floor(r10 * u + r11 * v + f1)
    m = 0
    for a in range(-1, 2):
        ci = bi + np.float64(a)
        du = ci + h0
        for b in range(-1, 2):
            cj = bj + np.float64(b)
            dv = cj + h1
            if (np.floor(r00 * du + r10 * dv + c0) == cols[q, 0]
                    and np.floor(r01 * du + r11 * dv + c1) == cols[q, 1]):
                found[m, 0] = np.int64(ci)
                found[m, 1] = np.int64(cj)
                m += 1
    return m


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _stable_order(key):
    """``np.argsort(key, kind="mergesort")`` of ``key (m,) int64`` (the stable order, so the
    same permutation), by a bottom-up merge sort: NumPy's argsort compiles several seconds."""
    m = key.shape[0]
    order = np.arange(m)
    spare = np.empty(m, dtype=np.int64)
    width = 1
    while width < m:
        for lo in range(0, m, 2 * width):
            mid = min(lo + width, m)
            hi = min(lo + 2 * width, m)
            a = lo
            b = mid
            for o in range(lo, hi):
                if a < mid and (b >= hi or key[order[a]] <= key[order[b]]):
                    spare[o] = order[a]
                    a += 1
                else:
                    spare[o] = order[b]
                    b += 1
        order, spare = spare, order
        width *= 2
    return order


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _forward_images(cols, r00, r01, r10, r11, f0, f1, c0, c1, fwd):
    """Each source column's forward image ``fwd (n, 2)`` (written; the column holding the
    image of its centre, the expression `_targets_of` inverts) and their box
    ``(i_lo, i_hi, j_lo, j_hi)``."""
    i_lo = j_lo = _INT_MAX
    i_hi = j_hi = _INT_MIN
    for q in range(cols.shape[0]):
        u = cols[q, 0] + 0.5 - c0
        v = cols[q, 1] + 0.5 - c1
        fwd[q, 0] = np.int64(np.floor(r00 * u + r01 * v + f0))
        fwd[q, 1] = np.int64(np.floor(r10 * u + r11 * v + f1))
        i_lo = min(i_lo, fwd[q, 0])
        i_hi = max(i_hi, fwd[q, 0])
        j_lo = min(j_lo, fwd[q, 1])
        j_hi = max(j_hi, fwd[q, 1])
    return i_lo, i_hi, j_lo, j_hi


def column_targets(cols: np.ndarray, r00: float, r01: float, r10: float, r11: float, f0: float,
                   f1: float, c0: float, c1: float, s0: int, s1: int) -> tuple:
    """Target columns of source columns ``cols (n, 2) float64`` (voxel indices ``i, j``),
    shifted by whole columns ``(s0, s1)``.

    Each source column is mapped forward, ``floor(R (col + 0.5 - c) + f)``, and the 3 x 3
    target columns around it are kept when the inverse map of their centre,
    ``floor(R^T (t + 0.5 - f) + c)``, falls back in the column. Every expression is evaluated
    in the same order as the NumPy formulation it replaces, so the result is bit-identical.

    Returns ``(target (m, 2) int64, col (m,) int64)`` sorted by target ``(i, j)`` (stable for
    equal targets, which the inverse map excludes, so the order is lexicographic).

    When the source columns fill a good part of their box (a body's footprint: every call of
    the paper and demo edits), the targets are found the other way round, with the same
    expressions (`dense_targets`); else column by column and sorted (`sparse_targets`, a
    kernel of its own compiled where first needed).
    """
    target, col, done = dense_targets(cols, r00, r01, r10, r11, f0, f1, c0, c1, s0, s1)
    if done:
        return target, col
    return sparse_targets(cols, r00, r01, r10, r11, f0, f1, c0, c1, s0, s1)


@ahead("(float64[:, ::1], float64, float64, float64, float64, float64, float64, float64, float64, "
       "int64, int64)")
@njit(cache=True, nogil=True)
def dense_targets(cols, r00, r01, r10, r11, f0, f1, c0, c1, s0, s1):
    """``(target, col, True)`` of `column_targets` when the source columns ``cols (n, 2)`` fill
    a good part of their box ``[lo_i, hi_i] x [lo_j, hi_j]`` (or there are none); else
    ``(empty, empty, False)`` (`sparse_targets` then answers).

    By the inverse map alone: every target column beside a forward image whose centre maps
    back into a source column (looked up in a dense grid of the box), row by row, so in
    ``(i, j)`` order without a sort. The same targets as the forward test: a target whose
    centre maps back into column ``q`` lies within ``sqrt(2) / 2`` of ``q``'s forward image,
    so among the 3 x 3 columns `_targets_of` tests, and the test (``du = t + h0``,
    ``floor(r00 du + r10 dv + c0)``...) is the same expression; every target maps back into
    one column only. (One kernel: a callee's code is optimised and code-generated again in
    its caller.)
    """
    n = cols.shape[0]
    lo_i = hi_i = lo_j = hi_j = np.int64(0)
    if n > 0:
        lo_i = hi_i = np.int64(cols[0, 0])
        lo_j = hi_j = np.int64(cols[0, 1])
        for q in range(1, n):
            lo_i = min(lo_i, np.int64(cols[q, 0]))
            hi_i = max(hi_i, np.int64(cols[q, 0]))
            lo_j = min(lo_j, np.int64(cols[q, 1]))
            hi_j = max(hi_j, np.int64(cols[q, 1]))
    if n == 0 or (hi_i - lo_i + 1) * (hi_j - lo_j + 1) > 16 * n + 4096:
        # one return of the empty arrays: none to map (done) or too sparse for the scan
        return np.empty((0, 2), dtype=np.int64), np.empty(0, dtype=np.int64), n == 0
    ni = hi_i - lo_i + 1
    nj = hi_j - lo_j + 1
    grid = np.empty(ni * nj, dtype=np.int64)
    for cell in range(ni * nj):
        grid[cell] = -1
    for q in range(n):
        grid[(np.int64(cols[q, 0]) - lo_i) * nj + (np.int64(cols[q, 1]) - lo_j)] = q
    # a target lies within one column of its source's forward image: per target row, the
    # span of the forward images of the rows beside it, one column wider each side
    fwd = np.empty((n, 2), dtype=np.int64)
    bi_lo, bi_hi, _, _ = _forward_images(cols, r00, r01, r10, r11, f0, f1, c0, c1, fwd)
    row0 = bi_lo - 1
    nrows = bi_hi - bi_lo + 3
    span = np.empty((nrows, 2), dtype=np.int64)
    for row in range(nrows):   # loops, not slice assignments: they compile numba's broadcast
        span[row, 0] = _INT_MAX
        span[row, 1] = _INT_MIN
    for q in range(n):
        for row in range(fwd[q, 0] - 1 - row0, fwd[q, 0] + 2 - row0):
            span[row, 0] = min(span[row, 0], fwd[q, 1] - 1)
            span[row, 1] = max(span[row, 1], fwd[q, 1] + 1)
    cap = 0
    for row in range(nrows):
        if span[row, 0] > span[row, 1]:   # no forward image beside it
            span[row, 0] = 0
            span[row, 1] = -1
        cap += span[row, 1] - span[row, 0] + 1
    h0 = 0.5 - f0
    h1 = 0.5 - f1
    target = np.empty((cap, 2), dtype=np.int64)
    col = np.empty(cap, dtype=np.int64)
    m = 0
    for row in range(nrows):
        du = np.float64(row0 + row) + h0
        for t in range(span[row, 0], span[row, 1] + 1):
            dv = np.float64(t) + h1
            si = np.int64(np.floor(r00 * du + r10 * dv + c0)) - lo_i
            sj = np.int64(np.floor(r01 * du + r11 * dv + c1)) - lo_j
            if 0 <= si < ni and 0 <= sj < nj:
                q = grid[si * nj + sj]
                if q >= 0:
                    target[m, 0] = row0 + row + s0
                    target[m, 1] = t + s1
                    col[m] = q
                    m += 1
    return target[:m], col[:m], True


@ahead("(float64[:, ::1], float64, float64, float64, float64, float64, float64, float64, float64, "
       "int64, int64)", stage="sparse")
@njit(cache=True, nogil=True)
def sparse_targets(cols, r00, r01, r10, r11, f0, f1, c0, c1, s0, s1):
    """`column_targets` of any source columns ``cols (n, 2)``, column by column: the 3 x 3
    target columns around each forward image tested (`_targets_of`), then sorted by target
    (through a dense grid of the targets' box when they fill a good part of it, else a stable
    merge sort). For the sparse footprints `dense_targets` declines: its stage (``"sparse"``)
    is compiled ahead by ``mhvcsp warm`` only, in an edit where first called."""
    n = cols.shape[0]
    ti = np.empty(9 * n, dtype=np.int64)
    tj = np.empty(9 * n, dtype=np.int64)
    tc = np.empty(9 * n, dtype=np.int64)
    found = np.empty((9, 2), dtype=np.int64)
    m = 0
    for q in range(n):
        for w in range(_targets_of(cols, q, r00, r01, r10, r11, f0, f1, c0, c1, found)):
            ti[m] = found[w, 0]
            tj[m] = found[w, 1]
            tc[m] = q
            m += 1
    target = np.empty((m, 2), dtype=np.int64)
    col = np.empty(m, dtype=np.int64)
    if m == 0:
        return target, col
    lo_i = hi_i = ti[0]
    lo_j = hi_j = tj[0]
    for r in range(1, m):   # loops, not .min()/.max(): they compile several times slower
        lo_i = min(lo_i, ti[r])
        hi_i = max(hi_i, ti[r])
        lo_j = min(lo_j, tj[r])
        hi_j = max(hi_j, tj[r])
    ni = hi_i - lo_i + 1
    nj = hi_j - lo_j + 1
    if ni * nj <= 16 * m + 1024:
        # counting sort through a dense grid of the targets' box
        grid = np.full(ni * nj, -1, dtype=np.int64)
        unique = True
        for r in range(m):
            cell = (ti[r] - lo_i) * nj + (tj[r] - lo_j)
            if grid[cell] >= 0:
                unique = False
                break
            grid[cell] = r
        if unique:
            w = 0
            for cell in range(ni * nj):
                r = grid[cell]
                if r >= 0:
                    target[w, 0] = ti[r] + s0
                    target[w, 1] = tj[r] + s1
                    col[w] = tc[r]
                    w += 1
            return target, col
    key = np.empty(m, dtype=np.int64)
    for r in range(m):
        key[r] = (ti[r] - lo_i) * nj + (tj[r] - lo_j)
    order = _stable_order(key)
    for w in range(m):
        r = order[w]
        target[w, 0] = ti[r] + s0
        target[w, 1] = tj[r] + s1
        col[w] = tc[r]
    return target, col


@ahead("(float64[:, ::1], float64[:, ::1], float64[:, ::1], float64, float64)")
@njit(cache=True, nogil=True)
def column_boxes(cols, rot, frac, c0, c1):
    """The box of `column_targets` of ``cols (n, 2) float64`` under each of several motions:
    rotation ``rot[m] = (r00, r01, r10, r11)`` and fraction ``frac[m] = (f0, f1)``, without the
    targets themselves. Returns ``(len(rot), 4) int64`` ``(i_lo, i_hi, j_lo, j_hi)`` of the
    targets, ``i_lo > i_hi`` when there is none; the same tests as `column_targets`
    (`_targets_of`), so the same targets."""
    nm = rot.shape[0]
    n = cols.shape[0]
    out = np.empty((nm, 4), dtype=np.int64)
    found = np.empty((9, 2), dtype=np.int64)
    fwd = np.empty((n, 2), dtype=np.int64)
    for k in range(nm):
        r00 = rot[k, 0]
        r01 = rot[k, 1]
        r10 = rot[k, 2]
        r11 = rot[k, 3]
        f0 = frac[k, 0]
        f1 = frac[k, 1]
        # a target lies within one column of its source's forward image: only the columns
        # whose image is within two of the images' box edges can hold the box's edges, unless
        # none of them has a target there (then every column is tested)
        mi_lo, mi_hi, mj_lo, mj_hi = _forward_images(cols, r00, r01, r10, r11, f0, f1, c0, c1,
                                                     fwd)
        i_lo = j_lo = _INT_MAX
        i_hi = j_hi = _INT_MIN
        for every in range(2):
            for q in range(n):
                edge = (fwd[q, 0] <= mi_lo + 2 or fwd[q, 0] >= mi_hi - 2
                        or fwd[q, 1] <= mj_lo + 2 or fwd[q, 1] >= mj_hi - 2)
                if edge == (every == 1):   # the second pass: the columns the first left
                    continue
                for w in range(_targets_of(cols, q, r00, r01, r10, r11, f0, f1, c0, c1,
                                           found)):
                    i_lo = min(i_lo, found[w, 0])
                    i_hi = max(i_hi, found[w, 0])
                    j_lo = min(j_lo, found[w, 1])
                    j_hi = max(j_hi, found[w, 1])
            if (i_lo <= mi_lo + 2 and i_hi >= mi_hi - 2 and j_lo <= mj_lo + 2
                    and j_hi >= mj_hi - 2):
                break
        out[k, 0] = i_lo
        out[k, 1] = i_hi
        out[k, 2] = j_lo
        out[k, 3] = j_hi
    return out
