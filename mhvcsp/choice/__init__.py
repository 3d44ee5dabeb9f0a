"""Choosing one solution per key segment (METHOD.md 7, paper eq. 16-18).

`choose_solutions` picks, from every key segment's solution group, the chain of poses that
minimises eq. 16 exactly: as the paper writes it (`mhvcsp.choice.paper`), or in its
frame-invariant form for separately captured actors (`mhvcsp.choice.relative`). What both share,
the validated problem, the objective's terms and the resulting `Choice`, is in
`mhvcsp.choice.objective`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .objective import (
    Choice,
    ChoiceProblem,
    EmptyGroupError,
    Objective,
    as_poses,
    make_choice,
    prepare,
)
from .paper import CHUNK_BYTES, choose_loop, choose_paper, paper_objective

__all__ = [
    "EmptyGroupError",
    "Objective",
    "Choice",
    "ChoiceProblem",
    "choose_solutions",
    "choose_loop",
    "evaluate_choice",
    "as_poses",
    "prepare",
]

_OBJECTIVES = ("paper", "relative")


def _check_objective(objective: str) -> None:
    if objective not in _OBJECTIVES:
        raise ValueError(f"objective must be 'paper' or 'relative', got {objective!r}")


def choose_solutions(
    groups,
    roots_A,
    roots_B,
    facings_A,
    facings_B,
    *,
    lam: float = 1.0,
    anchor: str = "A",
    reduce: bool = True,
    chunk_bytes: int = CHUNK_BYTES,
    objective: str = "paper",
    step_xy: float | None = None,
    step_deg: float | None = None,
    tie: float | None = None,
    allowed: Sequence[np.ndarray] | None = None,
) -> Choice:
    """Pick one solution per key segment minimising eq. 16 exactly, by dynamic programming.

    Parameters
    ----------
    groups : sequence of (n_i, 3) float, or objects with ``.x``, ``.y``, ``.phi``
        The solution group of every key segment in time order: poses ``(x, y, phi)`` of B in
        A's capture coordinates, metres and degrees.
    roots_A, roots_B : (I, 3) float
        The original MHV roots ``C`` of every key segment, metres, each actor in its own capture
        coordinates.
    facings_A, facings_B : (I, 2) float
        The original MHV facings ``F`` (normalised here).
    lam : float
        Weight of the facing term (``lambda`` of eq. 16), >= 0.
    anchor : {"A", "B"}
        The actor that stays where it was captured.
    reduce : bool
        Drop solutions that cannot be optimal (same edited root, higher unary cost); exact.
    chunk_bytes : int
        Memory bound of one block of a transition cost matrix. Blocks are also kept small
        enough that OpenBLAS multiplies them on one thread (measured far faster here).
    objective : {"paper", "relative"}
        ``"paper"``: eq. 16 as written (edited against original displacements and facings in
        each actor's own capture coordinates). ``"relative"``: its frame-invariant form, which
        compares each key segment's edit with the next one's (`mhvcsp.choice.relative`); the
        choice for separately captured actors whose capture coordinates are unrelated.
    step_xy : float, optional
        The placement grid pitch; with anchor A it lets the relative objective use exact
        distance transforms instead of dense transitions.
    step_deg : float, optional
        The grid's rotation step (degrees, dividing 360). With `step_xy` it gives the relative
        objective the margin rule (METHOD.md 7, `mhvcsp.choice.margin`): of the equally good
        chains the one whose poses lie deepest inside their groups is taken.
    tie : float, optional
        Relative objective only (m^2, >= 0): chains within `tie` of the optimum count as equally
        good; the margin rule (or, without the grid, the most central chain) picks among them
        (see `Choice.equally_good`). Default
        ``step_xy ** 2``: a total disagreement of one grid step is below what the grid
        resolves. Separately captured actors often leave a family of exact solutions (e.g. B
        free to turn about a contact); the lowest-index optimum would then be a corner of it.
    allowed : sequence of (n_i,) bool, optional
        Relative objective only: the solutions a chain may pass through (the others stay in
        the groups, so the margins are still measured against every solution). A scene uses it
        for the rows that can close a cycle of keys (`mhvcsp.choice.scene`).

    Returns
    -------
    Choice
        Exact ties are broken towards the lowest index: at the last key segment, then
        backwards; for the relative objective, near ties (`tie`) by the margin rule, then
        towards the smallest grid indices ``(i, j, k)`` key after key (off the grid: towards
        the centre).

    Raises
    ------
    EmptyGroupError
        A key segment's solution group is empty (a ``ValueError``).
    """
    prob = prepare(groups, roots_A, roots_B, facings_A, facings_B, lam=lam, anchor=anchor)
    _check_objective(objective)
    if objective == "relative":
        from .relative import choose_relative, relative_objective

        if tie is None:
            tie = float(step_xy) ** 2 if step_xy else 0.0
        tie = float(tie)
        if not np.isfinite(tie) or tie < 0:
            raise ValueError(f"tie must be a finite cost >= 0 (m^2), got {tie}")
        indices, equally_good, family = choose_relative(prob, step_xy=step_xy,
                                                        step_deg=step_deg, tie=tie,
                                                        allowed=allowed)
        return make_choice(prob, indices, [p.shape[0] for p in prob.poses], relative_objective,
                           equally_good, family)
    indices, reduced_sizes = choose_paper(prob, reduce=reduce, chunk_bytes=chunk_bytes)
    return make_choice(prob, indices, reduced_sizes, paper_objective)


def evaluate_choice(
    indices: Sequence[int],
    groups,
    roots_A,
    roots_B,
    facings_A,
    facings_B,
    *,
    lam: float = 1.0,
    anchor: str = "A",
    objective: str = "paper",
) -> Objective:
    """The objective evaluated directly (the obvious formula) for one solution index per key
    segment: eq. 16 as written (``objective="paper"``) or its frame-invariant form
    (``"relative"``, see `choose_solutions`)."""
    prob = prepare(groups, roots_A, roots_B, facings_A, facings_B, lam=lam, anchor=anchor)
    _check_objective(objective)
    indices = np.asarray(indices, dtype=np.int64)
    if objective == "relative":
        from .relative import relative_objective

        prob.check_indices(indices)
        return relative_objective(prob, indices)
    return paper_objective(prob, indices)
