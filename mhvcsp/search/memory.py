"""What a search will hold in memory: judged before any work, and refused with the fix.

`memory_floor` bounds the need from the problem alone (no placement, no field), so a huge
request is refused at once; `estimate_memory` is the estimate of a prepared problem.
"""
from __future__ import annotations

import numpy as np

from ..constraints import Bounds, Fidelity, Interaction, KeyProblem
from ..errors import ResourceError
from .columns import column_interior
from .interaction import contact_reach
from .result import Window, grid_steps

__all__ = ["estimate_memory", "check_memory", "memory_floor", "check_memory_floor", "row_ends"]


def estimate_memory(prep, *, workers: int = 1) -> tuple[int, int]:
    """``(bytes, window cells)`` of a `mhvcsp.search.cascade.Prepared`: fields held by each
    worker plus per-rotation working arrays."""
    sizes = [(r[1] - r[0] + 1) * (r[3] - r[2] + 1) for r in prep.windows.values()
             if r is not None]
    worst = max(sizes, default=0)
    cells = int(sum(sizes))
    per_cell = 8 * 2 + max((st.window_bytes_per_cell for st in prep.stages), default=0)
    fixed = sum(st.nbytes for st in prep.stages) + prep.b.nbytes
    per_worker = fixed + worst * per_cell
    # kept: the survivors of every rotation, at most every window cell (two int64 per pose)
    return int(per_worker * max(1, workers) + cells * 16), int(cells)


def _memory_error(name: str, est: int, n_rot: int, cells: int, workers: int,
                  max_memory: int) -> ResourceError:
    return ResourceError(
        f"key {name!r}: the search would need about {est / 2**30:.2f} GiB "
        f"({n_rot} rotations, {cells} window cells in all, {workers} worker(s)), over the limit "
        f"of {max_memory / 2**30:.2f} GiB; use a coarser grid.step_xy or grid.step_deg, a "
        "smaller window (bounds.L), fewer workers, or raise max_memory")


def check_memory(prep, *, workers: int, max_memory: int) -> int:
    est, cells = estimate_memory(prep, workers=workers)
    if est > max_memory:
        raise _memory_error(prep.problem.name, est, len(prep.rotations), cells, workers,
                            max_memory)
    return est


def memory_floor(problem: KeyProblem, *, window: Window | None = None,
                 workers: int = 1) -> tuple[int, int, int]:
    """``(bytes, window cells, rotations)``: a lower bound of `estimate_memory` from the problem
    alone, without `prepare` (no placement, no field), so a huge request is refused at once.

    Every term of `estimate_memory` is bounded from below: the fields by their boxes (MHV bounds
    grown by the contact reach) at one word per cell, B's column tables exactly, and each
    rotation's window by the width of B's placed footprint, which is at least the width of its
    rotated *interior* columns (all 8 neighbours present) less ``sqrt(2)`` voxels: the target
    grid has a centre within ``sqrt(2) / 2`` of every point, and around an interior column that
    point samples the column's 3 x 3 block, so it is placed.
    """
    s, n_rot = grid_steps(problem.pitch, float(problem.step_xy), float(problem.step_deg),
                          name=problem.name)
    rotations = (np.arange(n_rot) if window is None or window.rotations is None else np.array(
        [k for k in window.rotations if 0 <= k < n_rot], dtype=np.int64))
    A, B = problem.A, problem.B
    whole = B.whole
    w_b = whole.frames.shape[1]
    col_bytes: dict = {}
    fields = 0
    reach = 0
    has_bounds = False
    for c in problem.constraints:
        if isinstance(c, Bounds):
            has_bounds = True
        elif isinstance(c, Interaction):
            r = contact_reach(problem, c)
            reach = max(reach, r)
            a = A.part(c.parts[0])
            if len(a):
                lo, hi = a.bounds
                fields += int(np.prod((hi - lo + 1 + 2 * r).astype(float))) * 8
            col_bytes[("interaction", id(c))] = len(B.part(c.parts[1])) * (8 * w_b + 48)
        elif isinstance(c, Fidelity):
            for pa, pb in c.pairs:
                pb_key = None if pb in (None, "*") else pb
                col_bytes[pb_key] = len(B.part(pb)) * (8 * w_b + 48)
                a = A.part(pa)
                if len(a):
                    lo, hi = a.bounds
                    fields += (int(np.prod((hi - lo + 1).astype(float)))
                               * 8 * a.frames.shape[1])
    col_bytes[None] = len(whole) * (8 * w_b + 48)
    a_lo, a_hi = A.whole.bounds
    bz0, bz1 = int(whole.bounds[0][2]), int(whole.bounds[1][2])
    sizes = np.zeros(len(rotations), dtype=np.int64)
    if len(whole) and len(A.whole) and not (bz0 > a_hi[2] + reach or bz1 < a_lo[2] - reach):
        if window is not None:
            sizes[:] = (window.i[1] - window.i[0] + 1) * (window.j[1] - window.j[0] + 1)
        else:
            cols, interior = column_interior(whole)
            inner = row_ends(cols[interior]).astype(np.float64).reshape(-1, 2)
            phi = np.radians(rotations * float(problem.step_deg))
            c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]
            counts = []
            for axis in (0, 1):
                if len(inner):
                    u = (c * inner[None, :, 0] - sn * inner[None, :, 1] if axis == 0
                         else sn * inner[None, :, 0] + c * inner[None, :, 1])
                    width = np.floor(np.ptp(u, axis=1) - 1.5).clip(min=0)
                else:
                    width = np.zeros(len(rotations))
                d = (a_hi[axis] - a_lo[axis]) + 2 * reach + width
                counts.append(np.ceil((d + 2 - s) / s).clip(min=0))
            sizes = (counts[0] * counts[1]).astype(np.int64)
    cells = int(sizes.sum())
    per_cell = 8 * 4 if has_bounds else 8 * 2
    per_worker = fields + sum(col_bytes.values()) + int(sizes.max(initial=0)) * per_cell
    return int(per_worker * max(1, workers) + cells * 16), cells, len(rotations)


def row_ends(cols: np.ndarray) -> np.ndarray:
    """The first and last of every run of equal ``i`` of the columns ``cols (n, 2)``, sorted
    by ``(i, j)``: in every direction the widths of `memory_floor` take their extremes there
    (``c i - s j`` is monotone in ``j`` along a run, also as rounded), so the widths over
    these rows are those over all of them, bit for bit, from a few hundred rows instead of
    thousands (and without a convex hull, whose import alone cost more)."""
    if len(cols) < 3:
        return cols
    new = np.flatnonzero(np.diff(cols[:, 0])) + 1
    first = np.concatenate([[0], new])
    last = np.concatenate([new - 1, [len(cols) - 1]])
    return cols[np.unique(np.concatenate([first, last]))]


def check_memory_floor(problem: KeyProblem, *, window: Window | None, workers: int,
                       max_memory: int) -> int:
    """Refuse with `ResourceError` when even `memory_floor` is over `max_memory`."""
    est, cells, n_rot = memory_floor(problem, window=window, workers=workers)
    if est > max_memory:
        raise _memory_error(problem.name, est, n_rot, cells, workers, max_memory)
    return est
