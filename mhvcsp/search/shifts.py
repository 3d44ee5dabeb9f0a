"""Exactness of the integer shift: the grid translations that are not one.

`place_mhv` quantises a translation to ``2**-20`` voxel; a grid translation is then an exact
integer shift of B placed at ``(0, 0)`` unless rounding lands differently, which is checked
here (it practically never happens; such translations are decided by the reference). The test
is per axis and per index, so it is made once over the union of the windows and cut to each
rotation's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constraints import KeyProblem
from .stage import union_of_windows

__all__ = ["OffGrid", "prepare"]


@dataclass(frozen=True, eq=False)
class OffGrid:
    """Per axis, the translation indices (over every window) that are not exact shifts."""

    i: np.ndarray              # (n,) int64
    j: np.ndarray

    def within(self, window) -> tuple[np.ndarray, np.ndarray] | None:
        """The off-grid indices of `window` ``(i0, i1, j0, j1)`` per axis, or None if none."""
        i0, i1, j0, j1 = window
        bi = self.i[(self.i >= i0) & (self.i <= i1)]
        bj = self.j[(self.j >= j0) & (self.j <= j1)]
        if not len(bi) and not len(bj):
            return None
        return bi, bj

    @staticmethod
    def fix(problem: KeyProblem, k: int, cand: np.ndarray, off, window) -> np.ndarray:
        """`cand` with the translations on an off-grid index decided by the reference
        instead, sorted by ``(i, j)``."""
        i0, i1, j0, j1 = window
        bi, bj = set(off[0].tolist()), set(off[1].tolist())
        keep = [not (a in bi or b in bj) for a, b in cand.tolist()]
        cand = cand[np.array(keep, dtype=bool)] if len(cand) else cand
        extra = []
        for a in range(i0, i1 + 1):
            for b in range(j0, j1 + 1):
                if (a in bi or b in bj) and problem.check(problem.grid_pose(a, b, k))[0]:
                    extra.append((a, b))
        if extra:
            cand = np.concatenate([cand, np.array(extra, dtype=np.int64)])
        # the candidates are in (i, j) order, the extra ones not
        return cand[np.lexsort((cand[:, 1], cand[:, 0]))] if len(cand) else cand


def prepare(problem: KeyProblem, s: int, windows) -> OffGrid:
    span = union_of_windows(windows)
    spans = ((0, -1), (0, -1)) if span is None else ((span[0], span[1]), (span[2], span[3]))
    ca = problem.grid_origin
    p = problem.pitch
    step = float(problem.step_xy)
    bad = []
    for axis, (lo, hi) in enumerate(spans):
        idx = np.arange(lo, hi + 1)
        d = (ca[axis] + idx * step) / p
        q = np.round(d * (1 << 20)).astype(np.int64)
        sh = q >> 20
        fr = q - (sh << 20)
        q0 = int(np.round(ca[axis] / p * (1 << 20)))
        fr0 = q0 - ((q0 >> 20) << 20)
        wrong = (fr != fr0) | (sh - (q0 >> 20) != idx * s)
        bad.append(idx[wrong])
    return OffGrid(bad[0], bad[1])
