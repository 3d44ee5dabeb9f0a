"""Dense lookup tables over a box of voxels: the compiled kernels that unite voxel sets.

A table ``lut`` is a flat int array over the box ``lo + [0, shape)`` (cell order is
lexicographic ``(i, j, k)``). Voxels are ``(m, 3) int32`` indices inside the box. `mark_cells`
marks cells, `number_cells` numbers the marked ones 1.. in cell order (so the numbered voxels come
out sorted), and `add_frame`, `merge_rows` and `add_moments` accumulate per numbered cell. Used by
`mhvcsp.volumes.voxel` (unions, moments) and `mhvcsp.volumes.mhv` (MHVs from per-frame voxels).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["cell", "mark_cells", "number_cells", "add_frame", "merge_rows", "add_moments",
           "frame_sums"]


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


@ahead("(int32[::1], int32[:, ::1], int64[::1], int64[::1], int64, int32[::1], int32[::1], "
       "uint64[:, ::1], int32[::1])")
@njit(cache=True, nogil=True)
def add_frame(lut, vox, lo, shape, t, t_start, t_end, bits, count):
    """Record segment frame `t` (frames in increasing order) for voxels (m, 3) int32 of a
    numbered lookup table: first and last frame, frame bit, number of frames occupied."""
    s1 = shape[1]
    s2 = shape[2]
    word = t >> 6
    bit = np.uint64(1) << np.uint64(t & 63)
    for q in range(vox.shape[0]):
        m = lut[cell(vox, q, lo, s1, s2)] - 1
        if t_start[m] < 0:
            t_start[m] = t
        t_end[m] = t
        if bits[m, word] & bit == 0:
            bits[m, word] |= bit
            count[m] += 1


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


@ahead("(int32[:, ::1], int32[::1], int32[::1], uint64[:, ::1], int64[::1], int64[:, ::1])")
@njit(cache=True, nogil=True)
def frame_sums(ijk, t_start, t_end, frames, counts, sums):
    """Per frame ``t`` of an MHV (voxels ``ijk`` (n, 3), occupied frames ``t_start..t_end``
    (n,), bit masks ``frames`` (n, w)): into ``counts`` (tau + 1,) and ``sums`` (tau + 1, 3)
    int64, both zero, how many voxels are occupied at ``t < tau`` and the sum of their indices,
    exactly. Each voxel adds itself from ``t_start`` to ``t_end`` (a difference table, summed
    up), and one whose bits miss some of those frames takes itself back from them."""
    one = np.uint64(1)
    for n in range(ijk.shape[0]):
        a, b = t_start[n], t_end[n] + 1
        counts[a] += 1
        counts[b] -= 1
        for c in range(3):
            sums[a, c] += ijk[n, c]
            sums[b, c] -= ijk[n, c]
        for q in range(a >> 6, ((b - 1) >> 6) + 1):   # word q's frames of a..b-1 it lacks
            lo, hi = max(a - 64 * q, 0), min(b - 64 * q, 64)
            span = (one << np.uint64(hi - lo)) - one if hi - lo < 64 else ~np.uint64(0)
            missed = (span << np.uint64(lo)) & ~frames[n, q]
            if missed:
                for t in range(64 * q + lo, 64 * q + hi):
                    if (missed >> np.uint64(t - 64 * q)) & one:
                        counts[t] -= 1
                        counts[t + 1] += 1
                        for c in range(3):
                            sums[t, c] -= ijk[n, c]
                            sums[t + 1, c] += ijk[n, c]
    for t in range(1, counts.shape[0]):
        counts[t] += counts[t - 1]
        for c in range(3):
            sums[t, c] += sums[t - 1, c]


# ---------------------------------------------------------------------------------------
# Python side
# ---------------------------------------------------------------------------------------

# (u, v, w) axes of the scans along z, x and y: cyclic, so the cross product keeps its sense.
