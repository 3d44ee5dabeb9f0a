"""The slow, obviously correct search the fast one is tested against.

It asks the reference ``KeyProblem.check`` about every grid pose of the window (optionally grown
by a margin, to show that nothing outside the window can be a solution).
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["window_ranges", "reference_search", "reference_check", "time_reference"]


def window_ranges(problem, *, window=None) -> dict[int, tuple[int, int, int, int] | None]:
    """Per rotation index, the inclusive ``(i0, i1, j0, j1)`` the fast search uses (or None)."""
    from .cascade import _Placer, _window_ranges, prepare

    prep = prepare(problem, window=window)
    out = {}
    for k in prep.rotations:
        out[k] = _window_ranges(prep, _Placer(prep, k).boundary())
    return out


def reference_search(problem, *, window=None, margin: int = 0) -> set[tuple[int, int, int]]:
    """``{(k, i, j)}`` of every grid pose in the window (grown by `margin` cells) where
    ``problem.check`` holds. Slow: one reference evaluation per pose."""
    out = set()
    for k, rng in window_ranges(problem, window=window).items():
        if rng is None:
            if margin == 0:
                continue
            rng = (0, 0, 0, 0)
        i0, i1, j0, j1 = rng
        for i in range(i0 - margin, i1 + margin + 1):
            for j in range(j0 - margin, j1 + margin + 1):
                if problem.check(problem.grid_pose(i, j, k))[0]:
                    out.add((k, i, j))
    return out


def reference_check(problem, sample) -> np.ndarray:
    """``(n,) bool``: the reference verdict on grid poses ``sample (n, 3)`` of ``(k, i, j)``."""
    sample = np.asarray(sample, dtype=np.int64).reshape(-1, 3)
    return np.array([problem.check(problem.grid_pose(int(i), int(j), int(k)))[0]
                     for k, i, j in sample], dtype=bool)


def time_reference(problem, sample) -> tuple[np.ndarray, float]:
    """`reference_check` on `sample` and the seconds it took."""
    t0 = time.perf_counter()
    verdict = reference_check(problem, sample)
    return verdict, time.perf_counter() - t0
