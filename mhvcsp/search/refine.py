"""Sub-grid refinement (METHOD.md section 7): one key segment searched again on a finer grid.

The fine grid has ``factor`` times the resolution of the key's grid in x, y and rotation:
translations ``C^A_xy + (I, J) step_xy / factor`` and rotations ``K step_deg / factor``. A
translation step must stay a whole number of voxels (the search places B by integer shifts), so
the fine grid is searched as ``factor**2`` grids of the coarse pitch, each offset by
``(a, b) step_xy / factor`` (``I = factor i + a``), sharing one preparation
(`mhvcsp.search.cascade.with_offset`). Like the search it is exact: the refined group is every
fine grid pose of the region for which the reference ``KeyProblem.check`` holds.

The region is what the choice leaves open: the fine poses within one coarse step (Euclidean, in
x, y and rotation steps alike) of one of the key's equally good poses, a union of balls
(`FineRegion`). Only
its cells are evaluated, per offset grid and fine rotation, so the cost follows the cells of
the region rather than its box; the per-rotation work (B placed, its runs and cones) is paid
once per offset grid and fine rotation.
"""
from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np

from .result import SearchResult, SolutionGroup, Window

__all__ = ["FACTOR", "FineRegion", "fine_region", "fine_problem", "refine"]

FACTOR = 4
"""Fine steps per coarse step (a quarter of ``step_xy`` and of ``step_deg``)."""


@functools.lru_cache(maxsize=4096)
def _stencil(f: int, dK: int, a: int, b: int) -> np.ndarray:
    """``(n, 2)`` coarse steps ``(di, dj)`` of the offset grid ``(a, b)`` whose fine poses
    ``(f di + a, f dj + b)`` lie within ``f`` fine steps of a pose ``dK`` fine rotations away."""
    r2 = f * f - dK * dK
    return np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)
                     if (f * di + a) ** 2 + (f * dj + b) ** 2 <= r2], dtype=np.int64).reshape(-1, 2)


@dataclasses.dataclass(frozen=True)
class FineRegion:
    """The fine grid poses within one coarse step of the coarse grid poses ``(k, i, j)``:
    ``(K, I, J)`` with ``dK**2 + (I - factor i)**2 + (J - factor j)**2 <= factor**2`` for
    some of them, ``dK`` the distance of ``K`` from ``factor k`` around the circle of
    ``factor n_rot`` fine rotations (Euclidean in grid steps, x, y and rotation alike, as the
    margin rule measures; the union of one ball around each pose, not their box). `coarse`
    holds the distinct poses ``(k mod n_rot, i, j)``, sorted."""

    coarse: tuple[tuple[int, int, int], ...]
    n_rot: int
    factor: int = FACTOR

    @functools.cached_property
    def _array(self) -> np.ndarray:
        return np.asarray(self.coarse, dtype=np.int64).reshape(-1, 3)

    def _dK(self, K) -> np.ndarray:
        """Fine rotation steps from fine rotation(s) `K` to each coarse pose's rotation."""
        f, n_fine = self.factor, self.factor * self.n_rot
        d = (np.asarray(K, dtype=np.int64)[..., None] - f * self._array[:, 0]) % n_fine
        return np.minimum(d, n_fine - d)

    @property
    def rotations(self) -> tuple[int, ...]:
        """The fine rotations ``K`` (``0 <= K < factor n_rot``) with poses in the region."""
        f, n_fine = self.factor, self.factor * self.n_rot
        ks = np.unique(self._array[:, 0])
        return tuple(int(r) for r in np.unique(
            ((f * ks)[:, None] + np.arange(-f, f + 1)[None, :]) % n_fine))

    @property
    def i(self) -> tuple[int, int]:
        """Inclusive range of the fine ``I`` (the region's box)."""
        c = self._array[:, 1]
        return int(self.factor * (c.min() - 1)), int(self.factor * (c.max() + 1))

    @property
    def j(self) -> tuple[int, int]:
        """Inclusive range of the fine ``J`` (the region's box)."""
        c = self._array[:, 2]
        return int(self.factor * (c.min() - 1)), int(self.factor * (c.max() + 1))

    def cells(self, K: int, a: int, b: int):
        """The region at fine rotation `K` on the offset grid ``(a, b)`` (fine ``I = factor i
        + a``, ``J = factor j + b``): ``(window, mask)``, the inclusive coarse index box
        ``(i0, i1, j0, j1)`` and the ``(ni, nj) bool`` mask over it, or None if empty."""
        f = self.factor
        dK = self._dK(K)
        near = dK <= f
        if not near.any():
            return None
        pts = [self._array[near & (dK == d), None, 1:] + _stencil(f, int(d), a, b)[None]
               for d in np.unique(dK[near]).tolist()]
        pts = np.concatenate([p.reshape(-1, 2) for p in pts])
        if not len(pts):
            return None
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mask = np.zeros((hi[0] - lo[0] + 1, hi[1] - lo[1] + 1), dtype=bool)
        mask[pts[:, 0] - lo[0], pts[:, 1] - lo[1]] = True
        return (int(lo[0]), int(hi[0]), int(lo[1]), int(hi[1])), mask

    def contains(self, K, I, J) -> np.ndarray:
        """Whether fine poses ``(K, I, J)`` (arrays of one shape) lie in the region (bool)."""
        f = self.factor
        K, I, J = np.broadcast_arrays(*(np.asarray(v, dtype=np.int64) for v in (K, I, J)))
        c = self._array
        d2 = (self._dK(K) ** 2 + (I[..., None] - f * c[:, 1]) ** 2
              + (J[..., None] - f * c[:, 2]) ** 2)
        return (d2 <= f * f).any(axis=-1)

    @property
    def poses(self) -> int:
        """Fine grid poses in the region."""
        f = self.factor
        return sum(int(c[1].sum()) for K in self.rotations for a in range(f) for b in range(f)
                   if (c := self.cells(K, a, b)) is not None)


def fine_region(k, i, j, n_rot: int, *, factor: int = FACTOR) -> FineRegion:
    """The fine region within one coarse step of the coarse grid poses ``(k, i, j) (n,)``."""
    k, i, j = (np.asarray(v, dtype=np.int64).reshape(-1) for v in (k, i, j))
    if len(k) == 0 or not len(k) == len(i) == len(j):
        raise ValueError("fine_region needs one or more poses (k, i, j) of equal length")
    if isinstance(factor, bool) or int(factor) < 1:
        raise ValueError(f"factor must be a whole number >= 1, got {factor!r}")
    n_rot = int(n_rot)
    poses = np.unique(np.stack([k % n_rot, i, j], axis=1), axis=0)
    return FineRegion(coarse=tuple((int(a), int(b), int(c)) for a, b, c in poses),
                      n_rot=n_rot, factor=int(factor))


def fine_problem(problem, a: int, b: int, factor: int = FACTOR):
    """`problem` on the fine grid offset by ``(a, b)`` fine steps: the coarse translation step,
    the fine rotation step."""
    from ..constraints import KeyProblem

    step = float(problem.step_xy)
    return KeyProblem(problem.name, problem.A, problem.B, problem.constraints,
                      step_xy=step, step_deg=float(problem.step_deg) / factor,
                      grid_offset=(problem.grid_offset[0] + a * step / factor,
                                   problem.grid_offset[1] + b * step / factor))


def refine(problem, region: FineRegion) -> SearchResult:
    """The solution group of `problem` on the fine grid of `region`, exact.

    The group's ``k, i, j`` are fine indices (``phi = k step_deg / factor``, B's root at
    ``C^A_xy + (i, j) step_xy / factor``), rows sorted by them. Each offset grid is evaluated
    per fine rotation on the region's cells only (`FineRegion.cells`); the survivors are summed
    over the offset grids, the window's count being the region's poses.
    """
    from . import cascade, collect, explain_survivors

    t0 = time.perf_counter()
    f = region.factor
    (I0, I1), (J0, J1) = region.i, region.j
    # coarse indices covering the box for every offset a in 0..f-1: I = f i' + a
    win = Window(i=(-((f - 1 - I0) // f), I1 // f), j=(-((f - 1 - J0) // f), J1 // f),
                 rotations=region.rotations)
    base = None
    cols: dict[str, list] = {c: [] for c in ("x", "y", "phi", "L", "theta_A", "theta_B", "k",
                                             "i", "j")}
    survivors = None
    for a in range(f):
        for b in range(f):
            sub = fine_problem(problem, a, b, f)
            if base is None:
                base = prep = cascade.prepare(sub, window=win)
            else:
                prep = cascade.with_offset(base, sub)
            results = []
            for K in prep.rotations:
                cells = region.cells(K, a, b)
                if cells is not None and prep.windows[K] is not None:
                    results.append(cascade.evaluate_rotation(prep, K, cells))
            r = collect(sub, prep, results, t0)
            for c in cols:
                v = getattr(r.group, c)
                cols[c].append(f * v + (a if c == "i" else b) if c in ("i", "j") else v)
            counts = np.array([n for _, n in r.survivors], dtype=np.int64)
            survivors = counts if survivors is None else survivors + counts
    out = {c: np.concatenate(v) for c, v in cols.items()}
    order = np.lexsort((out["j"], out["i"], out["k"]))
    group = SolutionGroup(*(out[c][order] for c in ("x", "y", "phi", "L", "theta_A", "theta_B",
                                                    "k", "i", "j")))
    survivors = tuple((n, int(c)) for (n, _), c in zip(r.survivors, survivors))
    status = "ok" if len(group) else "empty"
    return SearchResult(name=problem.name, status=status, group=group, survivors=survivors,
                        seconds=time.perf_counter() - t0,
                        explanation=explain_survivors(problem, survivors)
                        if status == "empty" else None)
