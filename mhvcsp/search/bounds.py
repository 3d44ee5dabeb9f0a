"""The bounds stage: analytic, on ``(L, theta_A, theta_B)`` over the whole window at once.

Vectorised with the functions of the reference (`relative_placement` and `signed_angle`);
poses within rounding distance of an interval end are decided by the reference's own scalar
path, so the result is the reference's to the bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constraints import Bounds, KeyProblem
from ..geometry.rigid import rotation_2d, signed_angle_deg
from .stage import Candidates, Rotation, Setup, union_of_windows

__all__ = ["BoundsStage", "prepare", "offsets"]

_NEAR = {"L": 1e-9, "theta_A": 1e-7, "theta_B": 1e-7}


def offsets(problem: KeyProblem, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
    """``(ni, nj, 2)``: ``C'^B - C^A`` of the grid translations, as the reference computes it."""
    ca = problem.A.root
    o = problem.grid_origin
    step = float(problem.step_xy)
    x = o[0] + np.arange(i0, i1 + 1, dtype=np.int64)[:, None] * step
    y = o[1] + np.arange(j0, j1 + 1, dtype=np.int64)[None, :] * step
    return np.stack(np.broadcast_arrays(x - ca[0], y - ca[1]), axis=-1)


def _test(ok, near, val, rng, key) -> None:
    lo, hi = rng
    ok &= (val >= lo) & (val <= hi)
    tol = _NEAR[key] * np.maximum(1.0, np.abs(val))
    near |= (np.abs(val - lo) <= tol) | (np.abs(val - hi) <= tol)


def _translation_grid(problem: KeyProblem, bounds: Bounds, span) -> np.ndarray:
    """``(ni, nj) bool``: the L and theta_A bounds over the translations of `span` (they do not
    depend on the rotation)."""
    i0, i1, j0, j1 = span
    d = offsets(problem, i0, i1, j0, j1)
    ok = np.ones(d.shape[:2], dtype=bool)
    near = np.zeros(d.shape[:2], dtype=bool)
    if bounds.L is not None:
        _test(ok, near, np.hypot(d[..., 0], d[..., 1]), bounds.L, "L")
    if bounds.theta_A is not None:
        _test(ok, near, signed_angle_deg(np.asarray(problem.A.facing, float)[:2], d),
              bounds.theta_A, "theta_A")
    for a, b in zip(*np.nonzero(near)):
        L, ta, _ = problem.relative(problem.grid_pose(int(a) + i0, int(b) + j0, 0))
        ok[a, b] = all(rng is None or rng[0] <= v <= rng[1]
                       for rng, v in ((bounds.L, L), (bounds.theta_A, ta)))
    return ok


@dataclass(frozen=True, eq=False)
class BoundsStage:
    constraint: Bounds
    grid_lo: tuple[int, int]             # (i0, j0) of `grid`
    grid: np.ndarray | None              # L and theta_A over the union of the windows
    name: str = "bounds"
    nbytes: int = 0
    window_bytes_per_cell: int = 16      # the (ni, nj, 2) offsets

    def mask(self, problem: KeyProblem, k: int, window) -> np.ndarray:
        """``(ni, nj) bool`` over the window of rotation `k`: the bounds hold."""
        bounds = self.constraint
        i0, i1, j0, j1 = window
        if self.grid is None:
            ok = np.ones((i1 - i0 + 1, j1 - j0 + 1), dtype=bool)
        else:
            gi, gj = self.grid_lo
            ok = self.grid[i0 - gi:i1 - gi + 1, j0 - gj:j1 - gj + 1].copy()
        if bounds.theta_B is not None:
            d = offsets(problem, i0, i1, j0, j1)
            phi = np.array([k * float(problem.step_deg)]) % 360.0
            fb = (rotation_2d(phi) @ np.asarray(problem.B.facing, dtype=np.float64))[0]
            okb = np.ones(ok.shape, dtype=bool)
            near = np.zeros(ok.shape, dtype=bool)
            _test(okb, near, signed_angle_deg(fb, -d), bounds.theta_B, "theta_B")
            for a, b in zip(*np.nonzero(near & ok)):
                okb[a, b] = bounds.holds(problem, problem.grid_pose(int(a) + i0, int(b) + j0, k))
            ok &= okb
        return ok

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        i0, _, j0, _ = rotation.window
        keep = self.mask(rotation.problem, rotation.k, rotation.window)
        if candidates.listed is None:
            return candidates.with_mask(candidates.mask & keep)
        cand = candidates.listed
        return candidates.with_list(cand[keep[cand[:, 0] - i0, cand[:, 1] - j0]])


def prepare(setup: Setup, bounds: Bounds) -> BoundsStage:
    span = union_of_windows(setup.windows)
    if (bounds.L is None and bounds.theta_A is None) or span is None:
        return BoundsStage(bounds, (0, 0), None)
    return BoundsStage(bounds, (span[0], span[2]),
                       _translation_grid(setup.problem, bounds, span))
