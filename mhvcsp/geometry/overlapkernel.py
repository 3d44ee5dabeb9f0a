"""The compiled column count behind `mhvcsp.geometry.interpenetration.voxel_overlap`.

Kept apart so that importing `mhvcsp.geometry.interpenetration` does not import numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["column_overlap"]


@njit(cache=True, nogil=True, inline="always")
def _first_run(runs_b, i, j):
    """Index of the first run of column ``(i, j)`` in `runs_b` (sorted by ``(i, j, k0)``), or
    of the first run after it where the column has none."""
    lo, hi = 0, runs_b.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        mi, mj = runs_b[mid, 0], runs_b[mid, 1]
        if mi < i or (mi == i and mj < j):
            lo = mid + 1
        else:
            hi = mid
    return lo


@ahead("(int64[::1], int64[::1], int64[::1], int64[::1], float64, float64, float64, float64, "
       "int32[:, ::1])")
@njit(cache=True, nogil=True)
def column_overlap(qi, qj, k0, k1, tz, pitch, zlo, zhi, runs_b):  # pragma: no cover - compiled
    """Voxels ``k0[r]..k1[r]`` of the columns ``r`` of the first actor, each column mapped (a
    turn about z and a shift) onto the second actor's cell column ``(qi[r], qj[r])``, whose
    centre ``z = (k + 0.5) pitch + tz`` lies in ``[zlo, zhi]`` and in a voxel of the second
    actor's runs ``(m, 4)`` (sorted by ``(i, j, k0)``): the cell ``floor(z / pitch)``, as
    `interpenetration.candidate_points` and `inside_runs` compute it, voxel by voxel."""
    count = 0
    m = runs_b.shape[0]
    for r in range(qi.shape[0]):
        i, j = qi[r], qj[r]
        s = _first_run(runs_b, i, j)
        e = s   # the column's runs are s..e-1
        while e < m and runs_b[e, 0] == i and runs_b[e, 1] == j:
            e += 1
        if s == e:
            continue
        for k in range(k0[r], k1[r] + 1):
            z = (k + 0.5) * pitch + tz
            if z < zlo or z > zhi:
                continue
            q = np.floor(z / pitch)
            while s < e and runs_b[s, 3] < q:
                s += 1
            if s == e:
                break
            if runs_b[s, 2] <= q:
                count += 1
    return count
