"""Dense lookup tables over a box of voxels: the compiled kernels that unite voxel sets.

A table ``lut`` is a flat int array over the box ``lo + [0, shape)`` (cell order is
lexicographic ``(i, j, k)``). Voxels are ``(m, 3) int32`` indices inside the box. `mark_cells`
marks cells, `number_cells` numbers the marked ones 1.. in cell order (so the numbered voxels come
out sorted), and `merge_rows` and `add_moments` accumulate per numbered cell; `add_frame`
numbers cells at first sight as it accumulates a frame, `sort_rows` puts its rows in cell order. Used by
`mhvcsp.volumes.voxel` (unions, moments) and `mhvcsp.volumes.mhv` (MHVs from per-frame voxels).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["cell", "mark_cells", "number_cells", "add_frame", "sort_rows", "merge_rows",
           "add_moments"]


@njit(cache=True, nogil=True, inline="always")
def cell(vox, q, lo, s1, s2):
    return ((vox[q, 0] - lo[0]) * s1 + (vox[q, 1] - lo[1])) * s2 + (vox[q, 2] - lo[2])


@ahead("(int32[::1], int32[:, ::1], int64[::1], int64[::1])")
@njit(cache=True, nogil=True)
def mark_cells(lut, vox, lo, shape):
    """Mark the cells of voxels (m, 3) int32 in a lookup table of the box ``lo + [0, shape)``;
    the number of cells newly marked."""
    s1 = shape[1]
    s2 = shape[2]
    n = 0
    for q in range(vox.shape[0]):
        c = cell(vox, q, lo, s1, s2)
        if lut[c] == 0:
            lut[c] = -1
            n += 1
    return n


@ahead("(int32[::1], int64[::1], int64[::1], int64)")
@njit(cache=True, nogil=True)
def number_cells(lut, lo, shape, n):
    """Number the `n` marked cells 1.. in cell (= lexicographic) order; their indices (n, 3)."""
    ijk = np.empty((n, 3), np.int32)
    m = 0
    c = 0
    for i in range(shape[0]):
        for j in range(shape[1]):
            for k in range(shape[2]):
                if lut[c] != 0:
                    ijk[m, 0] = i + lo[0]
                    ijk[m, 1] = j + lo[1]
                    ijk[m, 2] = k + lo[2]
                    m += 1
                    lut[c] = m
                c += 1
    return ijk


@ahead("(int32[::1], int32[:, ::1], int64[::1], int64[::1], int64, int64, int32[::1], int32[::1], "
       "uint64[:, ::1])")
@njit(cache=True, nogil=True)
def add_frame(lut, vox, lo, shape, t, n, t_start, t_end, bits):
    """Record segment frame `t` (frames in increasing order) for voxels (m, 3) int32, each cell
    numbered at first sight: a cell not yet in the lookup table gets the next row (``n + 1``
    in the table, rows 0..n-1 taken), first frame `t` and empty frame bits; every voxel's row
    gets last frame `t` and frame bit `t`. Returns the number of rows now taken (`sort_rows`
    puts them in cell order; the arrays hold a row for every voxel that may come)."""
    s1 = shape[1]
    s2 = shape[2]
    w = bits.shape[1]
    word = t >> 6
    bit = np.uint64(1) << np.uint64(t & 63)
    for q in range(vox.shape[0]):
        c = cell(vox, q, lo, s1, s2)
        m = lut[c]
        if m == 0:
            n += 1
            m = n
            lut[c] = m
            t_start[m - 1] = t
            for x in range(w):
                bits[m - 1, x] = 0
        m -= 1
        t_end[m] = t
        bits[m, word] |= bit
    return n


@njit(cache=True, nogil=True, inline="always")
def _popcount(x):
    """Set bits of a uint64 (the SWAR sum, which LLVM lowers to one ``popcnt``)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@ahead("(int32[::1], int64[::1], int64[::1], int64, int32[::1], int32[::1], uint64[:, ::1], int64)")
@njit(cache=True, nogil=True)
def sort_rows(lut, lo, shape, n, t_start, t_end, bits, e_t):
    """The `n` rows of `add_frame` in cell (= lexicographic) order, their frame masks closed
    by `e_t` frames in the word (`mhvcsp.volumes.closing._close_word`, bit for bit; the
    caller passes ``e_t > 0`` only for one-word masks whose every ``t_end + e_t`` is below
    64): ``(ijk (n, 3) int32, t_start, t_end (n,) int32, frames (n, w) uint64, count (n,)
    int32 frames occupied, non_interval)``, the last the rows whose count is not
    ``t_end - t_start + 1``."""
    w = bits.shape[1]
    ijk = np.empty((n, 3), np.int32)
    ts = np.empty(n, np.int32)
    te = np.empty(n, np.int32)
    frames = np.empty((n, w), np.uint64)
    count = np.empty(n, np.int32)
    bad = 0
    r = 0
    c = 0
    for i in range(shape[0]):
        for j in range(shape[1]):
            for k in range(shape[2]):
                m = lut[c]
                if m != 0:
                    m -= 1
                    ijk[r, 0] = i + lo[0]
                    ijk[r, 1] = j + lo[1]
                    ijk[r, 2] = k + lo[2]
                    ts[r] = t_start[m]
                    te[r] = t_end[m]
                    occupied = 0
                    for x in range(w):
                        b = bits[m, x]
                        if e_t > 0:   # a dilation by e_t frames, then an erosion
                            d = b
                            for s in range(1, e_t + 1):
                                d |= b << np.uint64(s)
                            b = d
                            for s in range(1, e_t + 1):
                                b &= d >> np.uint64(s)
                        frames[r, x] = b
                        occupied += np.int64(_popcount(b))
                    count[r] = occupied
                    if occupied != t_end[m] - t_start[m] + 1:
                        bad += 1
                    r += 1
                c += 1
    return ijk, ts, te, frames, count, bad


@ahead("(int32[::1], int32[:, ::1], int64[::1], int64[::1], int32[::1], int32[::1], uint64[:, "
       "::1], int32[::1], int32[::1], uint64[:, ::1])")
@njit(cache=True, nogil=True)
def merge_rows(lut, vox, lo, shape, t_start, t_end, frames, out_start, out_end, out_frames):
    """Unite rows of an MHV into the numbered lookup table's rows: min start, max end, OR
    (`out_start`, `out_end` start at the int32 maximum and minimum)."""
    s1 = shape[1]
    s2 = shape[2]
    for q in range(vox.shape[0]):
        m = lut[cell(vox, q, lo, s1, s2)] - 1
        if t_start[q] < out_start[m]:
            out_start[m] = t_start[q]
        if t_end[q] > out_end[m]:
            out_end[m] = t_end[q]
        for w in range(frames.shape[1]):
            out_frames[m, w] |= frames[q, w]


@njit(cache=True, nogil=True)
def add_moments(flags, vox, lo, shape):
    """Count and index sums (int64) of the voxels (m, 3) int32 not yet flagged; flags them."""
    s1 = shape[1]
    s2 = shape[2]
    n = 0
    si = 0
    sj = 0
    sk = 0
    for q in range(vox.shape[0]):
        c = cell(vox, q, lo, s1, s2)
        if not flags[c]:
            flags[c] = True
            n += 1
            si += vox[q, 0]
            sj += vox[q, 1]
            sk += vox[q, 2]
    return n, si, sj, sk


# ---------------------------------------------------------------------------------------
# Python side
# ---------------------------------------------------------------------------------------

# (u, v, w) axes of the scans along z, x and y: cyclic, so the cross product keeps its sense.
