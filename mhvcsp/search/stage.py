"""The one interface of the cascade's stages, and what they are given.

A stage is the prepared form of one constraint: made once per key problem by its module's
``prepare(setup, constraint)`` (`Setup`: what is known before any stage), immutable, and applied
per rotation by ``stage.filter(rotation, candidates)``, which returns the candidates that
survive it. The cascade (`mhvcsp.search.cascade`) applies the stages in order and counts the
survivors of each under ``stage.name``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol, runtime_checkable

import numpy as np

from ..constraints import KeyProblem
from .columns import ColumnsBuilder, Placer

__all__ = ["Stage", "Setup", "Rotation", "Candidates", "ReferenceStage", "union_of_windows"]


@runtime_checkable
class Stage(Protocol):
    """One constraint of the cascade, prepared."""

    name: str
    """The survivors table's name of what is left after this stage."""

    nbytes: int
    """Bytes the stage holds (for the memory estimate)."""

    window_bytes_per_cell: int
    """Bytes of working arrays per window cell it needs beyond the cascade's own."""

    def filter(self, rotation: "Rotation", candidates: "Candidates") -> "Candidates":
        """The candidates of `rotation` that satisfy the constraint."""
        ...


@dataclass(frozen=True, eq=False)
class Setup:
    """What a stage's preparation may read: the problem, the grid, every rotation's window, and
    the builder of B's column tables (where it registers the tables it needs)."""

    problem: KeyProblem
    s: int                                     # voxels per grid step
    windows: Mapping                           # k -> (i0, i1, j0, j1) or None
    b: ColumnsBuilder


def union_of_windows(windows: Mapping) -> tuple[int, int, int, int] | None:
    """``(i0, i1, j0, j1)`` covering every rotation's window, or None if all are empty."""
    ranges = [r for r in windows.values() if r is not None]
    if not ranges:
        return None
    return (min(r[0] for r in ranges), max(r[1] for r in ranges),
            min(r[2] for r in ranges), max(r[3] for r in ranges))


@dataclass(frozen=True, eq=False)
class Rotation:
    """One rotation under evaluation: its index, window and B placed there."""

    problem: KeyProblem
    k: int
    s: int
    window: tuple[int, int, int, int]          # inclusive (i0, i1, j0, j1)
    placer: Placer

    @property
    def win_lo(self) -> np.ndarray:
        return np.array([self.window[0], self.window[2]], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Candidates:
    """The translations of one rotation still alive: a boolean mask over the window until a
    stage lists them, then the ``(n, 2) int64`` list of grid indices ``(i, j)``, in ``(i, j)``
    order."""

    window: tuple[int, int, int, int]
    mask: np.ndarray | None = None             # (ni, nj) bool, while not listed
    bounded: bool = False                      # the mask may be other than all True
    listed: np.ndarray | None = None

    @classmethod
    def whole_window(cls, window: tuple[int, int, int, int]) -> "Candidates":
        i0, i1, j0, j1 = window
        return cls(window, mask=np.ones((i1 - i0 + 1, j1 - j0 + 1), dtype=bool))

    def __len__(self) -> int:
        return int(self.mask.sum()) if self.listed is None else len(self.listed)

    def as_list(self) -> np.ndarray:
        if self.listed is not None:
            return self.listed
        ii, jj = np.nonzero(self.mask)
        return np.stack([ii + self.window[0], jj + self.window[2]], axis=1).astype(np.int64)

    def as_mask(self) -> np.ndarray:
        """``(ni, nj) bool`` over the window (made from the list once listed)."""
        if self.listed is None:
            return self.mask
        i0, i1, j0, j1 = self.window
        mask = np.zeros((i1 - i0 + 1, j1 - j0 + 1), dtype=bool)
        mask[self.listed[:, 0] - i0, self.listed[:, 1] - j0] = True
        return mask

    def with_list(self, listed: np.ndarray) -> "Candidates":
        return Candidates(self.window, None, True, listed)   # not `replace`: it is slow

    def with_mask(self, mask: np.ndarray) -> "Candidates":
        return Candidates(self.window, mask, True, None)


@dataclass(frozen=True, eq=False)
class ReferenceStage:
    """Any other constraint value: its reference ``holds`` on the survivors, pose by pose."""

    constraint: object
    nbytes: int = 0
    window_bytes_per_cell: int = 0

    @property
    def name(self) -> str:
        return self.constraint.name

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        cand = candidates.as_list()
        problem = rotation.problem
        keep = [self.constraint.holds(problem, problem.grid_pose(int(a), int(b), rotation.k))
                for a, b in cand]
        return candidates.with_list(cand[np.array(keep, dtype=bool)] if len(cand) else cand)
