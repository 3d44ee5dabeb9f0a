"""The fast cascade: a key problem prepared once, then evaluated rotation by rotation.

B is placed per rotation as a column map (`mhvcsp.search.columns`); the grid translations are
exact integer shifts of it. Per rotation the window comes first (translations where the
bounding boxes can touch, within the contact reach), then the stages (`mhvcsp.search.stage`),
from the cheapest and most selective on:

1. bounds: analytic, on ``(L, theta_A, theta_B)`` (`mhvcsp.search.bounds`);
2. interaction: Minkowski differences of runs, or votes, over the whole window
   (`mhvcsp.search.interaction`);
3. fidelity: signature tiles, then column pairs, per candidate (`mhvcsp.search.fidelity`);
4. visibility: cone tests culled by bounding spheres (`mhvcsp.search.visibility`);
5. any other constraint value: its reference ``holds`` on the survivors.

The few translations that are not exact shifts are decided by the reference afterwards
(`mhvcsp.search.shifts`); what the search holds is judged in `mhvcsp.search.memory`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility
from . import bounds, fidelity, interaction, shifts, visibility
from .columns import BColumns, ColumnsBuilder, Placer, ReadOnlyMap, placed_boxes
from .result import Window, grid_steps
from .stage import Candidates, ReferenceStage, Rotation, Setup, Stage

__all__ = ["Prepared", "prepare", "evaluate_rotation", "RotationResult", "window_ranges",
           "with_offset", "Shared", "shared_part", "Kept"]

_STAGES = ((Bounds, bounds.prepare), (Interaction, interaction.prepare),
           (Fidelity, fidelity.prepare), (Visibility, visibility.prepare))
"""The stage of each constraint type, in the order they are applied (then any other)."""


@dataclass(frozen=True, eq=False)
class Prepared:
    """A key problem with everything that does not depend on the rotation computed once.

    Immutable: plain arrays, read-only maps and the problem itself, cheap to send to worker
    processes or Dask workers.
    """

    problem: KeyProblem
    s: int
    n_rot: int
    rotations: tuple[int, ...]
    window: Window | None
    reach: int
    b: BColumns                    # B's column tables
    stages: tuple[Stage, ...]      # in applied order
    off_grid: shifts.OffGrid
    windows: ReadOnlyMap           # k -> (i0, i1, j0, j1) or None

    @property
    def stage_names(self) -> tuple[str, ...]:
        """The survivors table's names: the window, then every stage."""
        return ("window",) + tuple(st.name for st in self.stages)


def _ordered(constraints) -> list:
    rank = {t: n for n, (t, _) in enumerate(_STAGES)}
    indexed = list(enumerate(constraints))
    indexed.sort(key=lambda ic: (rank.get(type(ic[1]), len(_STAGES)), ic[0]))
    return [c for _, c in indexed]


def window_ranges(problem: KeyProblem, s: int, reach: int, box: np.ndarray,
                  window: Window | None) -> tuple[int, int, int, int] | None:
    """Inclusive translation index ranges where A's box and B's placed box ``box (4,)``
    ``(i_lo, i_hi, j_lo, j_hi)`` (of its placed boundary columns, `columns.placed_boxes`;
    ``i_lo > i_hi``: empty) can touch within `reach` voxels, or None if empty."""
    if box[0] > box[1]:
        return None
    a_lo, a_hi = problem.A.whole.bounds
    b_lo, b_hi = problem.B.whole.bounds
    r = reach
    if int(b_lo[2]) > a_hi[2] + r or int(b_hi[2]) < a_lo[2] - r:
        return None
    blo = (int(box[0]), int(box[2]))
    bhi = (int(box[1]), int(box[3]))
    i0 = int(-((-(a_lo[0] - r - bhi[0])) // s))
    i1 = int((a_hi[0] + r - blo[0]) // s)
    j0 = int(-((-(a_lo[1] - r - bhi[1])) // s))
    j1 = int((a_hi[1] + r - blo[1]) // s)
    if window is not None:
        i0, i1 = window.i
        j0, j1 = window.j
    if i0 > i1 or j0 > j1:
        return None
    return i0, i1, j0, j1


def prepare(problem: KeyProblem, *, window: Window | None = None,
            shared: Shared | None = None) -> Prepared:
    """Precompute the fields of A and the column tables of B for `problem`; `shared`: the
    grid-independent part of a preparation of the same A, B and constraints on another grid
    (`shared_part`; the coarse search's, for sub-grid refinement), taken instead of made
    again when it was made for the same constraints (else ignored)."""
    if not isinstance(problem, KeyProblem):
        raise TypeError(f"search needs a KeyProblem, got {type(problem).__name__}")
    s, n_rot = grid_steps(problem.pitch, float(problem.step_xy), float(problem.step_deg),
                          name=problem.name)
    if window is not None and not isinstance(window, Window):
        raise TypeError("window must be a mhvcsp.search.Window(i=(lo, hi), j=(lo, hi)) or None")
    rotations = tuple(range(n_rot)) if window is None or window.rotations is None else tuple(
        k for k in window.rotations if 0 <= k < n_rot)
    ordered = _ordered(problem.constraints)
    reach = max((interaction.contact_reach(problem, c) for c in ordered
                 if isinstance(c, Interaction)), default=0)
    if shared is not None and shared.constraints != tuple(ordered):
        shared = None
    builder = ColumnsBuilder(problem)
    if shared is not None:
        for key, cols in shared.tables:   # in the order the stages made them: the same keys
            made = builder.part(key) if cols is None else builder.add(key[0], cols)
            if made != key:
                raise ValueError(f"prepare: B's table {key!r} of the shared preparation came "
                                 f"back as {made!r}")
    boxes = placed_boxes(problem, builder, rotations)
    windows = ReadOnlyMap({k: window_ranges(problem, s, reach, box, window)
                           for k, box in zip(rotations, boxes)})
    setup = Setup(problem, s, windows, builder)
    preparers = dict(_STAGES)
    if shared is None:
        stages = tuple(preparers[type(c)](setup, c) if type(c) in preparers
                       else ReferenceStage(c) for c in ordered)
    else:   # what depends on the grid made again: the bounds stage (and the reference stages)
        stages = tuple(visibility.for_setup(setup, st) if isinstance(
            st, visibility.VisibilityStage) else st if st is not None else bounds.prepare(
            setup, c) if isinstance(c, Bounds) else ReferenceStage(c)
            for c, st in zip(ordered, shared.stages))
    return Prepared(problem=problem, s=s, n_rot=n_rot, rotations=rotations, window=window,
                    reach=reach, b=builder.freeze(), stages=stages,
                    off_grid=shifts.prepare(problem, s, windows), windows=windows)


@dataclass(frozen=True, eq=False)
class Shared:
    """The part of a `Prepared` that does not depend on the grid (its step, offset, rotations
    and windows), made for the constraints `constraints` (in applied order): the interaction,
    fidelity and visibility stages (None for every other stage), which read the problem's A,
    B and constraints only (but for where the visibility stage's memo of A lies with
    occlusion, which `prepare` makes again: `mhvcsp.search.visibility.for_setup`), and B's
    column tables as ``tables``, ``(key, Columns or None)`` in the order
    they were made: None for a part's plain table (`ColumnsBuilder.part`, made again from B:
    it is most of the bytes and little of the time), the table itself for one a stage made
    (`ColumnsBuilder.add`, the interaction's grouped one)."""

    constraints: tuple
    tables: tuple
    stages: tuple


def shared_part(prep: Prepared) -> Shared:
    """`Shared` of `prep`."""
    out = []
    for st in prep.stages:
        plain = isinstance(st, (interaction.InteractionStage, fidelity.FidelityStage,
                                visibility.VisibilityStage))
        out.append(st if plain else None)
    tables = tuple((key, None if key is None or isinstance(key, str) else cols)
                   for key, cols in prep.b.tables.items())
    return Shared(constraints=tuple(_ordered(prep.problem.constraints)), tables=tables,
                  stages=tuple(out))


class Kept:
    """A `Shared` held for one later use: `take` returns it once (then None), so that what it
    holds (tens of MB a key) is let go once used."""

    def __init__(self, shared: Shared | None) -> None:
        self._shared = shared

    def take(self) -> Shared | None:
        shared, self._shared = self._shared, None
        return shared


def with_offset(prep: Prepared, problem: KeyProblem, *, window: Window | None = None) -> Prepared:
    """`prep` (made with an explicit `Window`) for `problem`, which differs from
    ``prep.problem`` in its ``grid_offset`` only; `window`: a translation window within
    ``prep.window`` to search instead of it (its rotations are ignored).

    The fields of A, B's column tables, the windows and the interaction, fidelity and
    visibility stages see a translation only as an integer shift of B placed at grid
    translation ``(0, 0)``, and that placement is made per rotation from ``problem``: they are
    shared, and the reference stages judge the poses of ``rotation.problem``. What depends on
    where the grid lies is made again: the bounds stage and the off-grid translations. Sub-grid refinement searches one grid per offset this way
    with one preparation.
    """
    old = prep.problem
    if (problem.A is not old.A or problem.B is not old.B or problem.constraints != old.constraints
            or problem.step_xy != old.step_xy or problem.step_deg != old.step_deg):
        raise ValueError("with_offset: the problems must differ in grid_offset only")
    if prep.window is None:
        raise ValueError("with_offset needs a problem prepared with an explicit Window")
    windows = prep.windows
    if window is not None:
        (i0, i1), (j0, j1) = window.i, window.j
        (pi0, pi1), (pj0, pj1) = prep.window.i, prep.window.j
        if not (pi0 <= i0 and i1 <= pi1 and pj0 <= j0 and j1 <= pj1):
            raise ValueError(f"with_offset: window {window} is not within {prep.window}")
        windows = ReadOnlyMap({k: None if r is None or i0 > i1 or j0 > j1 else (i0, i1, j0, j1)
                               for k, r in prep.windows.items()})
    setup = Setup(problem, prep.s, windows, None)
    stages = []
    for c, st in zip(_ordered(problem.constraints), prep.stages):
        stages.append(bounds.prepare(setup, c) if isinstance(c, Bounds) else st)
    return Prepared(problem=problem, s=prep.s, n_rot=prep.n_rot, rotations=prep.rotations,
                    window=prep.window if window is None else dataclasses.replace(
                        window, rotations=prep.window.rotations),
                    reach=prep.reach, b=prep.b, stages=tuple(stages),
                    off_grid=shifts.prepare(problem, prep.s, windows), windows=windows)


@dataclass(frozen=True, eq=False)
class RotationResult:
    """Survivors of one rotation: counts per stage and the solutions' grid indices."""

    k: int
    counts: tuple[int, ...]
    i: np.ndarray
    j: np.ndarray


def evaluate_rotation(prep: Prepared, k: int, *, placer: Placer | None = None
                      ) -> RotationResult:
    """Every stage of the cascade for rotation index `k`; exact on the grid. `placer`: B placed
    at `k` for ``prep.problem`` when the caller made it (sub-grid refinement places every
    offset grid of a rotation at once)."""
    rng = prep.windows[k]
    if rng is None:
        return RotationResult(k, (0,) * len(prep.stage_names), np.zeros(0, np.int64),
                              np.zeros(0, np.int64))
    rotation = Rotation(prep.problem, k, prep.s, rng,
                        Placer(prep.problem, prep.b, k) if placer is None else placer)
    candidates = Candidates.whole_window(rng)
    counts = [candidates.mask.size]
    off = prep.off_grid.within(rng)
    for stage in prep.stages:
        if counts[-1] == 0:
            counts.append(0)
            continue
        candidates = stage.filter(rotation, candidates)
        counts.append(len(candidates))
    cand = candidates.as_list()
    if off is not None:
        cand = prep.off_grid.fix(prep.problem, k, cand, off, rng)
    return RotationResult(k, tuple(counts), cand[:, 0].copy(), cand[:, 1].copy())
