"""The placement search (METHOD.md section 6): every grid pose of B that satisfies a key segment.

`search` is exhaustive over the pose grid (translations ``C^A_xy + (i, j) step_xy``, rotations
``k step_deg``) inside the window where A and the placed B can touch, and exact at voxel
resolution: its solution group is the set of grid poses for which the reference
``KeyProblem.check`` holds, no more and no fewer. How it gets there fast is in
`mhvcsp.search.cascade` (the driver) and its stages; who runs the rotations in
`mhvcsp.search.executors`; the memory it needs in `mhvcsp.search.memory`. The slow reference
search it is tested against is in the tests (tests/search_reference.py).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .result import SearchResult, SolutionGroup, Window

__all__ = ["search", "search_many", "SearchResult", "SolutionGroup", "Window", "explain_survivors",
           "DEFAULT_MAX_MEMORY"]

DEFAULT_MAX_MEMORY = 4 * 2**30


def explain_survivors(problem, survivors) -> str | None:
    """For an empty group: the stage that removed the last poses, how many, and what to relax."""
    if not survivors or survivors[-1][1] > 0:
        return None
    names = [n for n, _ in survivors]
    counts = [c for _, c in survivors]
    if counts[0] == 0:
        return ("the window is empty: A and the placed B never come within reach (their bounding "
                "boxes do not touch at any rotation, e.g. their heights differ); check the key "
                "segment frames and parts, or give a larger Window")
    last = max(i for i, c in enumerate(counts) if c > 0)
    stage = names[last + 1]
    removed = counts[last]
    by_name = {c.name: c for c in problem.constraints}
    advice = by_name[stage].advice() if stage in by_name else "relax it"
    return f"{stage} removed the last {removed} poses; {advice}"


def relative_of_grid_poses(problem, i: np.ndarray, j: np.ndarray, k: np.ndarray):
    """`KeyProblem.relative_arrays` of the grid poses ``(i, j, k) (n,)``, sorted by `k`.

    The same values, computed with fewer transcendental functions (all of them elementwise):
    B's facing is rotated once per rotation index rather than once per solution, and ``L`` and
    ``theta_A``, which depend on the translation only, once per cell of the box of ``(i, j)``
    when that box has fewer cells than there are solutions.
    """
    from ..geometry.placement import relative_placement
    from ..geometry.rigid import rotation_2d

    step = float(problem.step_xy)
    ca = np.asarray(problem.A.root, dtype=np.float64)
    o = np.asarray(problem.grid_origin, dtype=np.float64)
    if len(k) == 0:
        x = o[0] + i * step
        y = o[1] + j * step
        return problem.relative_arrays(x, y, k * float(problem.step_deg) % 360.0)
    new = np.flatnonzero(np.diff(k)) + 1
    first = np.concatenate([[0], new])
    uk = k[first]
    fb = rotation_2d(uk * float(problem.step_deg) % 360.0) @ np.asarray(problem.B.facing,
                                                                        dtype=np.float64)
    counts = np.diff(np.append(first, len(k)))
    i_lo, i_hi, j_lo, j_hi = int(i.min()), int(i.max()), int(j.min()), int(j.max())
    if (i_hi - i_lo + 1) * (j_hi - j_lo + 1) >= len(k):
        x = o[0] + i * step
        y = o[1] + j * step
        return relative_placement(ca, problem.A.facing, np.stack([x, y], -1),
                                  np.repeat(fb, counts, axis=0))
    # d = C'^B - C^A exactly as relative_placement forms it: (origin + i step) - C^A
    di = (o[0] + np.arange(i_lo, i_hi + 1, dtype=np.int64) * step) - ca[0]
    dj = (o[1] + np.arange(j_lo, j_hi + 1, dtype=np.int64) * step) - ca[1]
    dt = np.stack(np.broadcast_arrays(di[:, None], dj[None, :]), axis=-1)
    L_t, ta_t, _ = relative_placement(np.zeros(2), problem.A.facing, dt, problem.A.facing)
    cell = (i - i_lo) * (j_hi - j_lo + 1) + (j - j_lo)
    # theta_B = signed_angle_deg(F'^B, -d), its arithmetic component by component (the same
    # operations on the same values, so the same bits): -d of a pose is (-di[i], -dj[j]), F'^B
    # that of its rotation; in blocks, so that the temporaries stay small (fresh memory is
    # slow to fault in)
    tb = np.empty(len(k))
    rot = np.repeat(np.arange(len(uk)), counts)
    fb0, fb1, ndi, ndj = fb[:, 0].copy(), fb[:, 1].copy(), -di, -dj
    for lo in range(0, len(k), _BLOCK):
        sl = slice(lo, lo + _BLOCK)
        r = rot[sl]
        u0, u1 = fb0[r], fb1[r]
        v0, v1 = ndi[i[sl] - i_lo], ndj[j[sl] - j_lo]
        ang = np.degrees(np.arctan2(u0 * v1 - u1 * v0, u0 * v0 + u1 * v1))
        tb[sl] = np.where(ang <= -180.0, 180.0, ang)
    return L_t.reshape(-1)[cell], ta_t.reshape(-1)[cell], tb


_BLOCK = 1 << 15


def search(
    problem,
    *,
    workers: int | None = None,
    client=None,
    window: Window | None = None,
    max_memory: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SearchResult:
    """The solution group of one key segment.

    Parameters
    ----------
    problem : mhvcsp.constraints.KeyProblem
        The two actors' volumes, the constraints and the grid steps.
    workers : int, optional
        Local processes; ``None`` uses every core, ``1`` runs in this process.
    client : distributed.Client or str, optional
        A Dask client or a scheduler address; the rotations then run on its workers (needs the
        ``distributed`` extra).
    window : Window, optional
        Explicit translation index ranges (and rotations) instead of the automatic window
        (every placement where the bounding boxes, grown by the contact tolerance, can touch).
    max_memory : int, optional
        Bytes; the estimated need is checked before any work and above it `ResourceError` says
        what to change. Default 4 GiB.
    progress : callable(done, total), optional
        Called as rotations finish.

    Returns
    -------
    SearchResult
        Solutions sorted by rotation index, then ``i``, then ``j``; survivors after the window
        and after each constraint in the order applied (bounds, interaction, fidelity,
        visibility, others); an explanation when the group is empty.
    """
    from ..constraints import KeyProblem
    from ..parallel import default_workers

    if not isinstance(problem, KeyProblem):
        raise TypeError(f"search needs a KeyProblem, got {type(problem).__name__}")
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise ValueError(f"workers must be a positive number of processes, got {workers!r}")
    if window is not None and not isinstance(window, Window):
        raise TypeError("window must be a mhvcsp.search.Window(i=(lo, hi), j=(lo, hi)) or None")
    n_workers = default_workers() if workers is None else int(workers)
    limit = DEFAULT_MAX_MEMORY if max_memory is None else int(max_memory)
    held = 1 if client is not None else n_workers
    return _search(problem, held=held, run_workers=n_workers, client=client, window=window,
                   limit=limit, progress=progress)


def _search(problem, *, held: int, run_workers: int, client, window, limit: int,
            progress, floor_checked: bool = False, keep: list | None = None) -> SearchResult:
    """`search` once its options are checked: memory judged for `held` worker processes,
    rotations evaluated by `run_workers` processes (or `client`); `floor_checked` when the
    caller has already checked `memory.memory_floor`; `keep`, a list, receives the
    preparation."""
    from . import cascade, memory
    from .executors import run_rotations

    t0 = time.perf_counter()
    # a lower bound from the problem alone first: a huge request is refused before `prepare`
    if not floor_checked:
        memory.check_memory_floor(problem, window=window, workers=held, max_memory=limit)
    prep = cascade.prepare(problem, window=window)
    memory.check_memory(prep, workers=held, max_memory=limit)
    if keep is not None:
        keep.append(prep)
    results = run_rotations(prep, workers=run_workers, client=client, progress=progress)
    return collect(problem, prep, results, t0)


def collect(problem, prep, results, t0: float) -> SearchResult:
    """The `SearchResult` of `problem` from its rotations' `results` (`run_rotations` of
    `prep`), timed from `t0` (``time.perf_counter``)."""
    counts = np.zeros(len(prep.stage_names), dtype=np.int64)
    ii, jj = [], []
    for r in results:
        counts += np.asarray(r.counts, dtype=np.int64)
        ii.append(r.i)
        jj.append(r.j)
    i = np.concatenate(ii) if ii else np.zeros(0, np.int64)
    j = np.concatenate(jj) if jj else np.zeros(0, np.int64)
    # each rotation's k and phi once, repeated over its solutions (the same values)
    uk = np.array([r.k for r in results], dtype=np.int64)
    lens = np.array([len(r.i) for r in results], dtype=np.int64)
    k = np.repeat(uk, lens)
    o = problem.grid_origin
    step = float(problem.step_xy)
    x = o[0] + i * step
    y = o[1] + j * step
    phi = np.repeat(uk * float(problem.step_deg) % 360.0, lens)
    L, ta, tb = relative_of_grid_poses(problem, i, j, k)
    group = SolutionGroup(x, y, phi, L, ta, tb, k, i, j)
    survivors = tuple((name, int(c)) for name, c in zip(prep.stage_names, counts))
    status = "ok" if len(group) else "empty"
    return SearchResult(
        name=problem.name, status=status, group=group, survivors=survivors,
        seconds=time.perf_counter() - t0,
        explanation=explain_survivors(problem, survivors) if status == "empty" else None,
    )


def _search_one(index: int, held: int, limit: int, folder: str, prepared: bool = False):
    """`_search` of problem `index` of the `forked_pool` payload, in a worker: the result
    without its group, and the group handed over through shared memory
    (`mhvcsp.search.handoff`); or the whole result and None when the group does not fit there.
    With `prepared`, the result's ``prepared`` is the grid-independent part of its preparation
    (`mhvcsp.search.cascade.shared_part`) handed over the same way (`handoff.hand_over_object`;
    None when it does not fit), for the sub-grid refinement."""
    from ..parallel import inherited
    from .cascade import shared_part
    from .handoff import hand_back, hand_over_object

    kept: list = []
    result = _search(inherited()[index], held=held, run_workers=1, client=None, window=None,
                     limit=limit, progress=None, floor_checked=True, keep=kept)
    if prepared and kept:
        import dataclasses

        try:
            result = dataclasses.replace(result, prepared=hand_over_object(shared_part(kept.pop()),
                                                                           folder))
        except OSError:   # no room in shared memory: refinement prepares again
            pass
    return hand_back(result, folder)


def search_many(
    problems,
    *,
    workers: int | None = None,
    client=None,
    max_memory: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    prepared: bool = False,
) -> list[SearchResult]:
    """`search` of several key segments; the same results, in the same order.

    With local worker processes and at least two problems, whole key segments run side by side,
    one per process (no serial preparation, no fork per key), when the largest of them fit in
    memory together; otherwise, and with a Dask `client`, one after the other with their
    rotations spread as `search` does. Memory is judged per key exactly as `search` judges it
    with `workers` processes, so what is refused does not depend on the way chosen.
    `progress(done, total)` is called as key segments finish. With `prepared`, the results of
    keys run side by side hold in ``prepared`` (`SearchResult`) the grid-independent part of
    their preparation (`mhvcsp.search.cascade.Kept`), which `mhvcsp.search.refine.refine`
    takes instead of making it again.
    """
    from ..constraints import KeyProblem
    from ..parallel import default_workers
    from . import memory

    problems = list(problems)
    for p in problems:
        if not isinstance(p, KeyProblem):
            raise TypeError(f"search_many needs KeyProblems, got {type(p).__name__}")
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise ValueError(f"workers must be a positive number of processes, got {workers!r}")
    n_workers = default_workers() if workers is None else int(workers)
    limit = DEFAULT_MAX_MEMORY if max_memory is None else int(max_memory)
    n_procs = min(n_workers, len(problems))
    side_by_side = client is None and n_procs >= 2
    if side_by_side:
        # memory_floor is per_worker * workers + kept cells: one call gives both figures
        floors = [memory.memory_floor(p, workers=1)[:2] for p in problems]
        alone = [b for b, _ in floors]
        with_all = [(b - 16 * c) * n_workers + 16 * c for b, c in floors]
        side_by_side = (max(with_all) <= limit
                        and sum(sorted(alone)[-n_procs:]) <= limit)
    if not side_by_side:
        out = []
        for n, p in enumerate(problems):
            out.append(search(p, workers=n_workers, client=client, max_memory=limit))
            if progress is not None:
                progress(n + 1, len(problems))
        return out
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    from ..parallel import forked_pool
    from .handoff import handoff_folder, take_back

    # largest first, so that the last key to finish is a small one
    order = sorted(range(len(problems)), key=lambda i: (-alone[i], i))
    results: dict[int, SearchResult] = {}
    failed: dict[int, BaseException] = {}
    with handoff_folder() as folder, forked_pool(n_procs, problems) as pool:
        futures = {pool.submit(_search_one, i, n_workers, limit, folder, prepared): i for i in order}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                results[i] = take_back(fut.result())
            except BrokenProcessPool:   # a worker died: forked_pool says so, at once
                raise
            except Exception as exc:   # raised below, the first key's in script order
                failed[i] = exc
            if progress is not None:
                progress(len(results) + len(failed), len(problems))
    if failed:
        raise failed[min(failed)]
    return [results[i] for i in range(len(problems))]
