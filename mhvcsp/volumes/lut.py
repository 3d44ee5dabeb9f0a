"""The compiled kernels that unite voxel sets, most over a dense lookup table of their box.

A table ``lut`` is a flat int array over the box ``lo + [0, shape)`` (cell order is
lexicographic ``(i, j, k)``). Voxels are ``(m, 3) int32`` indices inside the box.
`add_frame` numbers cells at first sight as it records a frame's voxels, `sort_rows` puts
its rows in cell order (so the voxels come out sorted), `add_moments` counts and sums the
voxels not yet flagged; `merge_rows` unites two sorted MHVs' rows without a table, `centroid`
is their voxel centres' mean. Used by `mhvcsp.volumes.voxel` (moments) and
`mhvcsp.volumes.mhv` (MHVs from per-frame voxels, unions, roots).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["cell", "add_frame", "sort_rows", "merge_rows", "centroid", "add_moments",
           "frame_sums"]


@njit(cache=True, nogil=True, inline="always")
def cell(vox, q, lo, s1, s2):
    return ((vox[q, 0] - lo[0]) * s1 + (vox[q, 1] - lo[1])) * s2 + (vox[q, 2] - lo[2])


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


@ahead("(int32[::1], int64[::1], int64[::1], int32[::1], int32[::1], uint64[:, ::1], int64, "
       "int32[:, ::1], int32[::1], int32[::1], uint64[:, ::1], int32[::1])")
@njit(cache=True, nogil=True)
def sort_rows(lut, lo, shape, t_start, t_end, bits, e_t, ijk, ts, te, frames, count):
    """The rows of `add_frame` in cell (= lexicographic) order, written into ``ijk (n, 3)
    int32, ts, te (n,) int32, frames (n, w) uint64`` and ``count (n,) int32`` (frames
    occupied), their frame masks closed by `e_t` frames in the word
    (`mhvcsp.volumes.closing._close_word`, bit for bit; the caller passes ``e_t > 0`` only for
    one-word masks whose every ``t_end + e_t`` is below 64). Returns the rows whose count is
    not ``t_end - t_start + 1`` (the arrays made here and returned: 0.63 CPU-s to compile,
    this 0.48)."""
    w = bits.shape[1]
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
    return bad


@ahead("(int32[:, ::1], int32[::1], int32[::1], uint64[:, ::1], int32[:, ::1], int32[::1], "
       "int32[::1], uint64[:, ::1], int32[:, ::1], int32[::1], int32[::1], uint64[:, ::1])")
@njit(cache=True, nogil=True)
def merge_rows(ijk_a, start_a, end_a, frames_a, ijk_b, start_b, end_b, frames_b,
               ijk, t_start, t_end, frames):
    """The union of two MHVs' rows (voxels ``(n, 3)`` int32 each lexicographically sorted and
    unique, first and last frames, frame masks ``(n, w)``), merged in order into the last
    four arrays (room for ``n_a + n_b`` rows): a voxel of both gets the earlier start, the
    later end and the OR of the masks.

    Returns the number of rows written, or -1 (the rows then incomplete) when the merged
    voxels do not increase strictly, that is when a side is not sorted and unique. The
    arrays are the caller's and each side's row copied in its own branch (returned arrays and
    callees for the copy and the order made it 0.8-1.0 CPU-s to compile, this 0.5; the
    source arrays chosen into one variable cost reference counts in the loop, 7x slower)."""
    na = ijk_a.shape[0]
    nb = ijk_b.shape[0]
    w = frames.shape[1]
    p = 0
    q = 0
    r = 0
    while p < na or q < nb:
        c = -1 if q == nb else 1
        if p < na and q < nb:
            for d in range(3):
                x = ijk_a[p, d] - ijk_b[q, d]
                if x != 0:
                    c = -1 if x < 0 else 1
                    break
                c = 0
        if c <= 0:
            ijk[r, 0] = ijk_a[p, 0]
            ijk[r, 1] = ijk_a[p, 1]
            ijk[r, 2] = ijk_a[p, 2]
            t_start[r] = start_a[p]
            t_end[r] = end_a[p]
            for x in range(w):
                frames[r, x] = frames_a[p, x]
            p += 1
            if c == 0:   # the voxel of both: b's row joins a's
                t_start[r] = min(t_start[r], start_b[q])
                t_end[r] = max(t_end[r], end_b[q])
                for x in range(w):
                    frames[r, x] |= frames_b[q, x]
                q += 1
        else:
            ijk[r, 0] = ijk_b[q, 0]
            ijk[r, 1] = ijk_b[q, 1]
            ijk[r, 2] = ijk_b[q, 2]
            t_start[r] = start_b[q]
            t_end[r] = end_b[q]
            for x in range(w):
                frames[r, x] = frames_b[q, x]
            q += 1
        if r > 0 and (ijk[r, 0], ijk[r, 1], ijk[r, 2]) <= (ijk[r - 1, 0], ijk[r - 1, 1], ijk[r - 1, 2]):
            return -1
        r += 1
    return r


@ahead("(int32[:, ::1], float64)")
@njit(cache=True, nogil=True)
def centroid(ijk, pitch):
    """(3,) float, metres: the mean of the voxel centres ``(ijk + 0.5) * pitch`` of voxels
    (n >= 1, 3) int32, summed row after row as NumPy's ``centers.mean(axis=0)`` sums them
    (bit for bit), without the (n, 3) array of centres."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for q in range(ijk.shape[0]):
        s0 += (np.float64(ijk[q, 0]) + 0.5) * pitch
        s1 += (np.float64(ijk[q, 1]) + 0.5) * pitch
        s2 += (np.float64(ijk[q, 2]) + 0.5) * pitch
    out = np.empty(3)
    n = ijk.shape[0]
    out[0] = s0 / n
    out[1] = s1 / n
    out[2] = s2 / n
    return out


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
