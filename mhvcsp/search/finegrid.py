"""Sub-grid refinement's placements: B's column map at every offset grid of one rotation at once.

The fine grid is searched as ``factor**2`` grids of the coarse pitch (`mhvcsp.search.refine`),
each placing B per rotation at its own grid origin. The origins differ by fractions of a voxel,
so every offset has its own column map; they share the rotation, the source columns and the
pivot, and are made here in one compiled pass per rotation (`offset_column_maps`) instead of
``factor**2`` calls of `mhvcsp.geometry.placement.place_columns`, each one the same as that
call's (`column_targets`, then the integer shift).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry.columnmap import column_targets
from ..jit import ahead
from .columns import Placer
from .kernels import columns_box

__all__ = ["offset_column_maps", "OffsetPlacements", "GivenPlacer"]


@ahead("(float64[:, ::1], float64, float64, float64, float64, float64[:, ::1], int64[:, ::1], "
       "float64, float64)", stage="refine")
@njit(cache=True, nogil=True)
def offset_column_maps(cols, r00, r01, r10, r11, frac, shift, c0, c1):
    """`column_targets` of source columns ``cols (n, 2)`` at each fraction ``frac (g, 2)``,
    shifted by ``shift (g, 2)`` voxels: what `place_columns` returns at each of ``g`` origins.

    Returns ``(target (m, 2) int64, col (m,) int64, start (g + 1,) int64)``: origin ``o``'s
    map is rows ``start[o]:start[o + 1]``.
    """
    g = frac.shape[0]
    none = np.int64(0)   # no whole-column shift there (added below); typed int64, not literal
    maps = []
    total = 0
    for o in range(g):
        t, c = column_targets(cols, r00, r01, r10, r11, frac[o, 0], frac[o, 1], c0, c1, none,
                              none)
        maps.append((t, c))
        total += t.shape[0]
    target = np.empty((total, 2), dtype=np.int64)
    col = np.empty(total, dtype=np.int64)
    start = np.zeros(g + 1, dtype=np.int64)
    q = 0
    for o in range(g):
        t, c = maps[o]
        for r in range(t.shape[0]):
            target[q, 0] = t[r, 0] + shift[o, 0]
            target[q, 1] = t[r, 1] + shift[o, 1]
            col[q] = c[r]
            q += 1
        start[o + 1] = q
    return target, col, start


class OffsetPlacements:
    """B's whole column map at every offset grid's origin, one rotation at a time.

    `problems` (one per offset grid, differing in ``grid_offset`` only) share B, its pivot and
    the rotation step; ``at(k)`` returns, per problem, ``(target (m, 2), col (m,), box (4,))``
    of B at rotation index `k`, grid translation ``(0, 0)``: `place_columns` of B's whole
    footprint at ``Pose(*problem.grid_origin[:2], k step_deg)``, and the box of its targets.
    """

    def __init__(self, problems, footprint) -> None:
        from ..geometry.placement import mhv_columns, split_cached

        p = float(footprint.pitch)
        first = problems[0]
        self.step_deg = float(first.step_deg)
        self.cols = mhv_columns(footprint)[2]
        pivot = np.asarray(first.pivot, dtype=np.float64)
        self.c = (float(pivot[0] / p), float(pivot[1] / p))
        splits = [split_cached(*(float(v) for v in pr.grid_origin[:2]), p) for pr in problems]
        self.shift = np.ascontiguousarray([s for s, _ in splits], dtype=np.int64)
        self.frac = np.ascontiguousarray([f for _, f in splits], dtype=np.float64)

    def at(self, k: int) -> list:
        from ..geometry.placement import Pose, rotation_of

        (r00, r01), (r10, r11) = rotation_of(Pose(0.0, 0.0, k * self.step_deg).phi)
        target, col, start = offset_column_maps(
            self.cols, float(r00), float(r01), float(r10), float(r11), self.frac, self.shift,
            *self.c)
        out = []
        for o in range(len(start) - 1):
            t = target[start[o]:start[o + 1]]
            out.append((t, col[start[o]:start[o + 1]], tuple(columns_box(t).tolist())))
        return out


class GivenPlacer(Placer):
    """A `Placer` whose whole-B column map ``placed = (target, col, box)`` is given (one of
    `OffsetPlacements.at`) instead of made by `place_columns`."""

    def __init__(self, problem, b, k: int, placed) -> None:
        super().__init__(problem, b, k)
        target, col, box = placed
        self._given = (target, col)
        self._memo["box"] = box

    def _place(self, fp):
        return self._given
