"""Sub-grid refinement (METHOD.md section 7): one key segment searched again on a finer grid.

The fine grid has ``factor`` times the resolution of the key's grid in x, y and rotation:
translations ``C^A_xy + (I, J) step_xy / factor`` and rotations ``K step_deg / factor``. A
translation step must stay a whole number of voxels (the search places B by integer shifts), so
the fine grid is searched as ``factor**2`` grids of the coarse pitch, each offset by
``(a, b) step_xy / factor`` (``I = factor i + a``), sharing one preparation
(`mhvcsp.search.cascade.with_offset`). Like the search it is exact: the refined group is every
fine grid pose of the region for which the reference ``KeyProblem.check`` holds.

The region is what the choice leaves open: within one coarse step (in x, y and rotation) of
the key's equally good poses, i.e. the box of their translations grown by one coarse step and,
per pose, the rotations within one coarse step of its own.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .result import SearchResult, SolutionGroup, Window

__all__ = ["FACTOR", "FineRegion", "fine_region", "fine_problem", "offset_preparations",
           "refine", "estimated_seconds", "REFINE_COSTS"]

FACTOR = 4
"""Fine steps per coarse step (a quarter of ``step_xy`` and of ``step_deg``)."""


@dataclasses.dataclass(frozen=True)
class FineRegion:
    """Fine grid indices to search: ``I`` in ``i`` and ``J`` in ``j`` (inclusive), rotations
    ``K`` in `rotations` (``0 <= K < factor n_rot``)."""

    i: tuple[int, int]
    j: tuple[int, int]
    rotations: tuple[int, ...]
    factor: int = FACTOR

    @property
    def poses(self) -> int:
        """Fine grid poses in the region."""
        return (self.i[1] - self.i[0] + 1) * (self.j[1] - self.j[0] + 1) * len(self.rotations)


def fine_region(k, i, j, n_rot: int, *, factor: int = FACTOR) -> FineRegion:
    """The fine region within one coarse step of the coarse grid poses ``(k, i, j) (n,)``."""
    k, i, j = (np.asarray(v, dtype=np.int64).reshape(-1) for v in (k, i, j))
    if len(k) == 0 or not len(k) == len(i) == len(j):
        raise ValueError("fine_region needs one or more poses (k, i, j) of equal length")
    if isinstance(factor, bool) or int(factor) < 1:
        raise ValueError(f"factor must be a whole number >= 1, got {factor!r}")
    f = int(factor)
    n_fine = f * int(n_rot)
    ks = np.unique(k)
    rot = np.unique(((f * ks)[:, None] + np.arange(-f, f + 1)[None, :]) % n_fine)
    return FineRegion(i=(int(f * i.min() - f), int(f * i.max() + f)),
                      j=(int(f * j.min() - f), int(f * j.max() + f)),
                      rotations=tuple(int(r) for r in rot), factor=f)


REFINE_COSTS = (139e-6, 4.05e-9, 2.25e-11)
"""CPU seconds of `refine` per evaluation (an offset grid at a rotation): ``(fixed, per voxel
of A's interaction part, per pair of A's and B's columns)`` (`estimated_seconds`)."""


def _n_columns(mhv) -> int:
    """The number of ``(i, j)`` columns of `mhv` (sorted by ``(i, j, k)``)."""
    ijk = mhv.ijk
    n = len(ijk)
    if n == 0:
        return 0
    if ijk.dtype == np.int32 and ijk.flags.c_contiguous:
        # (i, j) of each row read in place as one int64 (a copy of them costs 6x more)
        key = ijk.view(np.uint8).reshape(n, 12)[:, :8].view(np.int64)[:, 0]
    else:
        key = np.ascontiguousarray(ijk[:, :2], dtype=np.int32).view(np.int64).reshape(n)
    return 1 + int(np.count_nonzero(key[1:] != key[:-1]))


def estimated_seconds(problem, region: FineRegion) -> float:
    """`refine`'s CPU seconds for `problem` over `region`, estimated from what is known before
    it runs, to order the keys (the dearest first): per evaluation (``factor**2`` offset grids
    times the region's rotations) a fixed part (B's column maps, the batched stages' calls), a
    part per voxel of A's interaction part (its dilated field's runs and the check of the
    candidates, nearly every fine pose being one: the whole body's costs most) and a part per
    pair of A's and B's columns (the fidelity stage's meets of the whole actors).
    `REFINE_COSTS` are the least-squares fit over the 9 paper keys (session 16): error 13 ms
    RMS, at most 23 ms, for 80-223 ms; left out of the fit in turn, 19 and 27 ms.
    The coarse search's seconds do not predict it (push-back's is the cheapest coarse search
    and one of the dearest refinements)."""
    from ..constraints import Interaction

    fixed, per_voxel, per_pair = REFINE_COSTS
    part_a = sum(len(problem.A.part(c.parts[0])) for c in problem.constraints
                 if isinstance(c, Interaction))
    pairs = _n_columns(problem.A.whole) * _n_columns(problem.B.whole)
    evaluations = region.factor ** 2 * len(region.rotations)
    return evaluations * (fixed + per_voxel * part_a + per_pair * pairs)


def fine_problem(problem, a: int, b: int, factor: int = FACTOR):
    """`problem` on the fine grid offset by ``(a, b)`` fine steps: the coarse translation step,
    the fine rotation step."""
    from ..constraints import KeyProblem

    step = float(problem.step_xy)
    return KeyProblem(problem.name, problem.A, problem.B, problem.constraints,
                      step_xy=step, step_deg=float(problem.step_deg) / factor,
                      grid_offset=(problem.grid_offset[0] + a * step / factor,
                                   problem.grid_offset[1] + b * step / factor))


def offset_preparations(problem, region: FineRegion, *, shared=None
                        ) -> tuple[list, list, list]:
    """``(offsets, problems, preps)``: the ``factor**2`` offset grids ``(a, b)`` of `region`,
    `problem` on each (`fine_problem`) and its preparation, windowed to the coarse indices
    whose fine ones ``I = factor i + a`` lie in the region (one `mhvcsp.search.cascade.prepare`,
    given `shared`, the coarse search's `mhvcsp.search.cascade.Shared`, when there is one; the
    others `mhvcsp.search.cascade.with_offset` of it)."""
    from . import cascade

    f = region.factor
    (I0, I1), (J0, J1) = region.i, region.j
    # coarse indices covering the box for every offset a in 0..f-1: I = f i' + a
    win = Window(i=(-((f - 1 - I0) // f), I1 // f), j=(-((f - 1 - J0) // f), J1 // f),
                 rotations=region.rotations)
    offsets = [(a, b) for a in range(f) for b in range(f)]
    subs = [fine_problem(problem, a, b, f) for a, b in offsets]
    base = cascade.prepare(subs[0], window=win, shared=shared)
    preps = [base] + [cascade.with_offset(base, sub, window=Window(
        i=(-((a - I0) // f), (I1 - a) // f), j=(-((b - J0) // f), (J1 - b) // f)))
        for (a, b), sub in zip(offsets[1:], subs[1:])]
    return offsets, subs, preps


def refine(problem, region: FineRegion, *, shared=None) -> SearchResult:
    """The solution group of `problem` on the fine grid of `region`, exact; `shared`: the
    grid-independent part of the coarse search's preparation (`mhvcsp.search.cascade.Shared`,
    taken from its result's ``prepared``), reused instead of made again.

    The group's ``k, i, j`` are fine indices (``phi = k step_deg / factor``, B's root at
    ``C^A_xy + (i, j) step_xy / factor``), rows sorted by them; survivors are summed over the
    offset grids (their windows cover the region's box with whole coarse steps, a little more
    than the region, and the poses outside it are dropped before their values are formed).
    Per rotation, B is placed at every offset grid's origin in one pass and the stages are
    applied to all offset grids together (`mhvcsp.search.finegrid`).
    """
    from . import cascade, explain_survivors, relative_of_grid_poses
    from .finegrid import OffsetPlacements, OffsetStages, evaluate_offsets

    t0 = time.perf_counter()
    f = region.factor
    (I0, I1), (J0, J1) = region.i, region.j
    offsets, subs, preps = offset_preparations(problem, region, shared=shared)
    base = preps[0]
    placements = OffsetPlacements(subs, base.b.tables[None].footprint)
    stages = OffsetStages(preps)
    results = [[] for _ in offsets]
    for k in base.rotations:
        if all(prep.windows[k] is None for prep in preps):
            results[0].append(cascade.evaluate_rotation(base, k))   # counts of nothing
            continue
        for o, r in enumerate(evaluate_offsets(stages, k, placements.maps(k))):
            results[o].append(r)
    survivors = np.zeros(len(base.stage_names), dtype=np.int64)
    for rs in results:
        for r in rs:
            survivors += r.counts
    cols = {c: [] for c in ("x", "y", "phi", "L", "theta_A", "theta_B", "k")}
    I_parts, J_parts = [], []
    for (a, b), sub, rs in zip(offsets, subs, results):
        none = np.zeros(0, np.int64)
        k = np.concatenate([none] + [np.full(len(r.i), r.k, np.int64) for r in rs])
        i = np.concatenate([none] + [r.i for r in rs])
        j = np.concatenate([none] + [r.j for r in rs])
        I, J = f * i + a, f * j + b
        keep = (I >= I0) & (I <= I1) & (J >= J0) & (J <= J1)
        k, i, j = k[keep], i[keep], j[keep]
        o = sub.grid_origin
        step = float(sub.step_xy)
        L, ta, tb = relative_of_grid_poses(sub, i, j, k)
        for c, v in zip(cols, (o[0] + i * step, o[1] + j * step,
                               k * float(sub.step_deg) % 360.0, L, ta, tb, k)):
            cols[c].append(v)
        I_parts.append(I[keep])
        J_parts.append(J[keep])
    cols = {c: np.concatenate(v) for c, v in cols.items()}
    I, J = np.concatenate(I_parts), np.concatenate(J_parts)
    # sorted by (k, I, J): one int64 key, each offset's rows already a sorted run (the
    # rotations in order, survivors in (i, j) order), which the stable sort merges
    nI, nJ = I1 - I0 + 1, J1 - J0 + 1
    order = np.argsort((cols["k"] * nI + (I - I0)) * nJ + (J - J0), kind="stable")
    group = SolutionGroup(*(cols[c][order] for c in ("x", "y", "phi", "L", "theta_A",
                                                       "theta_B", "k")), I[order], J[order])
    survivors = tuple((n, int(c)) for n, c in zip(base.stage_names, survivors))
    status = "ok" if len(group) else "empty"
    return SearchResult(name=problem.name, status=status, group=group, survivors=survivors,
                        seconds=time.perf_counter() - t0,
                        explanation=explain_survivors(problem, survivors)
                        if status == "empty" else None)
