"""The slow, obviously correct search the fast one is tested against (test-only oracle).

It borrows nothing from `mhvcsp.search`: its window is made here, from the bounding boxes of
A's whole MHV and of B's whole MHV placed by the reference placement (`place_mhv`) at each
rotation, within the contact reach ``e_c`` of the key's interactions, and it is always grown by
a margin; every grid pose in it is judged by the reference evaluation ``KeyProblem.check``.
"""
from __future__ import annotations

import math

import numpy as np

from mhvcsp.constraints import Interaction
from mhvcsp.geometry.placement import place_mhv

__all__ = ["contact_reach", "reference_windows", "reference_search", "in_windows",
           "reference_check"]


def contact_reach(problem) -> int:
    """Voxels: ``e_c`` of the key's interactions, rounded up (0 without an interaction)."""
    radii = [c.tol.contact_radius(problem.pitch) for c in problem.constraints
             if isinstance(c, Interaction)]
    return max((math.ceil(r / problem.pitch - 1e-9) for r in radii), default=0)


def reference_windows(problem, reach: int) -> dict[int, tuple[tuple[int, int, int, int], bool]]:
    """Per rotation index ``k``: ``((i0, i1, j0, j1), touching)``, the translations where the
    boxes of A and of the placed B come within `reach` voxels in x and y, and whether they do in
    z as well (B's heights do not depend on the pose)."""
    s = int(round(problem.step_xy / problem.pitch))
    a = problem.A.whole.ijk.astype(np.int64)
    a_lo, a_hi = a.min(axis=0), a.max(axis=0)
    out = {}
    for k in range(problem.n_rotations):
        b = place_mhv(problem.B.whole, pivot=problem.pivot,
                      pose=problem.grid_pose(0, 0, k)).ijk.astype(np.int64)
        b_lo, b_hi = b.min(axis=0), b.max(axis=0)
        # B at (i, j) is B at (0, 0) moved by (s i, s j) voxels
        i0 = -((b_hi[0] - a_lo[0] + reach) // s)
        i1 = (a_hi[0] + reach - b_lo[0]) // s
        j0 = -((b_hi[1] - a_lo[1] + reach) // s)
        j1 = (a_hi[1] + reach - b_lo[1]) // s
        touching = bool(b_lo[2] <= a_hi[2] + reach and b_hi[2] >= a_lo[2] - reach)
        out[k] = ((int(i0), int(i1), int(j0), int(j1)), touching)
    return out


def reference_search(problem, *, margin: int = 1) -> set[tuple[int, int, int]]:
    """``{(k, i, j)}`` of every grid pose where ``problem.check`` holds, over the window of
    `reference_windows` grown by `margin` cells on every side (also where the boxes do not meet
    in z). Slow: one reference evaluation per pose."""
    if margin < 1:
        raise ValueError("the reference window is always grown: margin must be >= 1")
    out = set()
    for k, ((i0, i1, j0, j1), _) in reference_windows(problem, contact_reach(problem)).items():
        for i in range(i0 - margin, i1 + margin + 1):
            for j in range(j0 - margin, j1 + margin + 1):
                if problem.check(problem.grid_pose(i, j, k))[0]:
                    out.add((k, i, j))
    return out


def in_windows(problem, poses) -> set[tuple[int, int, int]]:
    """The grid poses ``(k, i, j)`` of `poses` inside the windows of `reference_windows` where
    the boxes touch: the poses the search is asked about."""
    windows = reference_windows(problem, contact_reach(problem))
    out = set()
    for k, i, j in poses:
        (i0, i1, j0, j1), touching = windows[k]
        if touching and i0 <= i <= i1 and j0 <= j <= j1:
            out.add((k, i, j))
    return out


def reference_check(problem, sample) -> np.ndarray:
    """``(n,) bool``: the reference verdict on grid poses ``sample (n, 3)`` of ``(k, i, j)``."""
    sample = np.asarray(sample, dtype=np.int64).reshape(-1, 3)
    return np.array([problem.check(problem.grid_pose(int(i), int(j), int(k)))[0]
                     for k, i, j in sample], dtype=bool)
