"""What both forms of the choice share: the validated problem, the objective's terms, the result.

Every key segment ``i`` has a solution group: poses ``(x, y, phi)`` of B in A's capture
coordinates (FORMATS.md, "Pose convention"). Each key segment receives one rigid edit per actor
(`mhvcsp.geometry.rigid`). With ``anchor="A"`` A's edit is the identity and B's edit is the pose's
placement, so B's edited root is ``C'^B_i = (x, y, C^B_i,z)`` and its edited facing
``F'^B_i = R(phi) F^B_i``. With ``anchor="B"`` B stays and A receives the inverse of that
placement, which leaves the relative placement of the pair unchanged.

`prepare` validates the inputs once into a `ChoiceProblem`; `ChoiceProblem.edited` gives both
actors' edits, roots and facings for one solution per key segment, from which each objective
(`mhvcsp.choice.paper`, `mhvcsp.choice.relative`) computes its `Objective`, and `make_choice`
the `Choice`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import MhvcspError
from ..geometry.rigid import (
    apply_edit,
    apply_edit_to_facings,
    edit_from_pose,
    invert_edit,
    transform_4x4,
)

__all__ = ["EmptyGroupError", "Objective", "Choice", "ChoiceProblem", "as_poses", "prepare",
           "make_choice"]


class EmptyGroupError(MhvcspError, ValueError):
    """A key segment has no solution to choose from."""

    exit_code = 3


@dataclass(frozen=True)
class Objective:
    """The terms of eq. 16 for one choice.

    ``displacement_*`` are sums of squared changes of root displacements (m^2), ``facing_*``
    sums of squared changes of unit facings (unitless, not yet multiplied by ``lam``).
    """

    displacement_A: float
    displacement_B: float
    facing_A: float
    facing_B: float
    lam: float

    @property
    def total(self) -> float:
        return float(
            self.displacement_A + self.displacement_B + self.lam * (self.facing_A + self.facing_B)
        )

    def as_dict(self) -> dict[str, float]:
        return {
            "displacement_A": float(self.displacement_A),
            "displacement_B": float(self.displacement_B),
            "facing_A": float(self.facing_A),
            "facing_B": float(self.facing_B),
            "lambda": float(self.lam),
            "total": self.total,
        }


@dataclass(frozen=True, eq=False)
class Choice:
    """One chosen solution per key segment and the rigid edits that follow from it.

    Attributes
    ----------
    indices : (I,) int64
        Row of each key segment's solution group that was chosen.
    cost : float
        Value of eq. 16 at the choice (recomputed directly, not from the DP tables).
    poses : (I, 3) float
        The chosen poses ``(x, y, phi)``, metres and degrees.
    edits_A, edits_B : (I, 3) float
        Per key segment rigid edit ``(phi_deg, tx, ty)`` of each actor (`mhvcsp.geometry.rigid`).
    roots_A, roots_B : (I, 3) float
        Edited roots ``C'`` of each key segment, metres.
    facings_A, facings_B : (I, 2) float
        Edited unit facings ``F'``.
    objective : Objective
        The breakdown of ``cost``.
    anchor : str
        ``"A"`` or ``"B"``, the actor whose edits are the identity.
    group_sizes, reduced_sizes : (I,) int64
        Solutions per key segment before and after the exact reduction.
    equally_good : dict or None
        Relative objective only: ``{"tie", "optimum", "solutions", "poses", "spread_m",
        "spread_deg", "keys"}``: how many chain ends are within ``tie`` (m^2) of the optimal
        cost, how many poses the equally good chains pass through (all keys), how far those
        spread from their key's centre at most (metres, degrees), and per key ``{"poses",
        "spread_mm", "spread_deg"}``. A large spread says the key segments leave the
        placement under-determined: add a key segment or bounds. On the pose grid also
        ``"margin"``, the chosen chain's margin, and ``"margins"``, each key's (grid steps,
        METHOD.md 7).
    family : list of (m_i,) int64 or None
        Relative objective only: per key the sorted rows of its group that some chain within
        the tie passes through (the exact family, the chosen one included).
    """

    indices: np.ndarray
    cost: float
    poses: np.ndarray
    edits_A: np.ndarray
    edits_B: np.ndarray
    roots_A: np.ndarray
    roots_B: np.ndarray
    facings_A: np.ndarray
    facings_B: np.ndarray
    objective: Objective
    anchor: str
    group_sizes: np.ndarray
    reduced_sizes: np.ndarray
    equally_good: dict | None = None
    family: list | None = None

    @property
    def matrices_A(self) -> np.ndarray:
        """(I, 4, 4) float: A's edit of every key segment as homogeneous matrices."""
        return transform_4x4(self.edits_A)

    @property
    def matrices_B(self) -> np.ndarray:
        """(I, 4, 4) float: B's edit of every key segment as homogeneous matrices."""
        return transform_4x4(self.edits_B)

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def summary(self) -> dict:
        """JSON-ready summary: per key the chosen row, pose and both edits; the objective."""
        keys = [
            {
                "index": int(j),
                "x": float(p[0]), "y": float(p[1]), "phi": float(p[2]),
                "edit_A": [float(v) for v in ea],
                "edit_B": [float(v) for v in eb],
            }
            for j, p, ea, eb in zip(self.indices, self.poses, self.edits_A, self.edits_B)
        ]
        return {"anchor": self.anchor, "cost": float(self.cost), "objective": self.objective.as_dict(), "key": keys}


def as_poses(group: Any, *, key: int = 0) -> np.ndarray:
    """A solution group as an ``(n, 3)`` float array ``(x, y, phi_deg)``.

    Accepts an ``(n, 3)`` array-like or any object with ``.x``, ``.y`` and ``.phi`` arrays.
    """
    if all(hasattr(group, name) for name in ("x", "y", "phi")):
        cols = [np.asarray(getattr(group, name), dtype=float).reshape(-1) for name in "x y phi".split()]
        if not (cols[0].shape == cols[1].shape == cols[2].shape):
            raise ValueError(
                f"key[{key}]: the solution group's x, y and phi have different lengths "
                f"{[c.shape[0] for c in cols]}; pass equally long arrays"
            )
        poses = np.stack(cols, -1)
    else:
        poses = np.asarray(group, dtype=float)
        if poses.ndim == 1 and poses.shape[0] == 0:
            poses = poses.reshape(0, 3)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(
                f"key[{key}]: a solution group must be (n, 3) poses (x, y, phi) or have .x, .y, "
                f".phi, got shape {poses.shape}"
            )
    if poses.shape[0] == 0:
        raise EmptyGroupError(
            f"key[{key}] has an empty solution group, so no solution can be chosen; relax that "
            "key segment's constraints (see its survivors) and run the search again"
        )
    if not np.all(np.isfinite(poses)):
        raise ValueError(f"key[{key}]: the solution group holds NaN or infinite poses; fix the search output")
    return poses


@dataclass(frozen=True, eq=False)
class ChoiceProblem:
    """The validated input of a choice (made by `prepare`).

    Attributes
    ----------
    poses : list of (n_i, 3) float
        Every key segment's solution group ``(x, y, phi)``, metres and degrees.
    roots_A, roots_B : (I, 3) float
        Original roots ``C``, metres.
    facings_A, facings_B : (I, 2) float
        Original facings ``F``, unit.
    lam : float
        Facing weight, >= 0.
    anchor : str
        ``"A"`` or ``"B"``.
    """

    poses: list[np.ndarray]
    roots_A: np.ndarray
    roots_B: np.ndarray
    facings_A: np.ndarray
    facings_B: np.ndarray
    lam: float
    anchor: str

    @property
    def moving_roots(self) -> np.ndarray:
        return self.roots_B if self.anchor == "A" else self.roots_A

    def edits(self, i: int, rows: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Edits of A and of B, ``(n, 3)`` each, for solutions `rows` of key segment `i`."""
        p = self.poses[i][rows]
        placement = edit_from_pose(p[:, 0], p[:, 1], p[:, 2], self.roots_B[i])
        identity = np.zeros_like(placement)
        if self.anchor == "A":
            return identity, placement
        return invert_edit(placement), identity

    def moving_edits(self, i: int) -> np.ndarray:
        """Edits ``(n, 3)`` of the actor that moves (not the anchor) for key segment `i`."""
        p = self.poses[i]
        placement = edit_from_pose(p[:, 0], p[:, 1], p[:, 2], self.roots_B[i])
        return placement if self.anchor == "A" else invert_edit(placement)

    def stage(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Moving actor's edited roots ``(n, 2)`` and unary costs ``(n,)`` of key segment `i`."""
        p = self.poses[i]
        if self.anchor == "A":
            roots = p[:, :2].copy()
            facing = self.facings_B[i]
            phi = p[:, 2]
        else:
            ea, _ = self.edits(i)
            roots = apply_edit(ea, self.roots_A[i, :2])
            facing = self.facings_A[i]
            phi = -p[:, 2]
        # |F - R(phi) F|^2 = 2 - 2 cos(phi) for a unit F; computed from the rotated vector so that
        # it equals the direct evaluation bit for bit
        rotated = apply_edit_to_facings(np.stack([phi, 0 * phi, 0 * phi], -1), facing)
        unary = self.lam * np.sum((facing - rotated) ** 2, axis=1)
        return roots, unary

    def displacement(self, i: int) -> np.ndarray:
        """Original horizontal root displacement ``(2,)`` of the moving actor from i to i+1."""
        r = self.moving_roots
        return r[i + 1, :2] - r[i, :2]

    def edited(self, indices: np.ndarray):
        """Both actors after one solution per key segment (`indices` (I,) int).

        Returns ``(edits_A, edits_B, roots_A, roots_B, facings_A, facings_B)``: edits
        ``(I, 3)`` ``(phi_deg, tx, ty)``, edited roots ``(I, 3)`` metres, edited facings
        ``(I, 2)`` unit.
        """
        ea = np.empty((len(indices), 3))
        eb = np.empty((len(indices), 3))
        for i, j in enumerate(indices):
            a, b = self.edits(i, np.array([j]))
            ea[i], eb[i] = a[0], b[0]
        ra = apply_edit(ea, self.roots_A)
        rb = apply_edit(eb, self.roots_B)
        fa = apply_edit_to_facings(ea, self.facings_A)
        fb = apply_edit_to_facings(eb, self.facings_B)
        return ea, eb, ra, rb, fa, fb

    def check_indices(self, indices: np.ndarray) -> None:
        """Raise ValueError unless `indices` holds one valid row per key segment."""
        if indices.shape != (len(self.poses),):
            raise ValueError(f"indices must hold one solution per key segment ({len(self.poses)}), got {indices.shape}")
        for i, j in enumerate(indices):
            if not 0 <= j < self.poses[i].shape[0]:
                raise ValueError(f"key[{i}]: solution index {j} is outside its group of {self.poses[i].shape[0]}")


def prepare(groups, roots_A, roots_B, facings_A, facings_B, *, lam: float = 1.0,
            anchor: str = "A") -> ChoiceProblem:
    """Validate a choice's inputs (see `mhvcsp.choice.choose_solutions`); facings normalised."""
    if anchor not in ("A", "B"):
        raise ValueError(f"anchor must be 'A' or 'B', got {anchor!r}")
    lam = float(lam)
    if not np.isfinite(lam) or lam < 0:
        raise ValueError(f"lam (the facing weight of eq. 16) must be finite and >= 0, got {lam}")
    groups = list(groups)
    n_keys = len(groups)
    if n_keys == 0:
        raise ValueError("no key segments were given; pass one solution group per key segment")
    poses = [as_poses(g, key=i) for i, g in enumerate(groups)]

    def _arr(value, name, width):
        a = np.asarray(value, dtype=float)
        if a.ndim != 2 or a.shape[0] != n_keys or a.shape[1] < width:
            raise ValueError(
                f"{name} must be ({n_keys}, {width}) for {n_keys} key segments, got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} holds NaN or infinite values; fix the MHV roots/facings")
        return a

    ra = _arr(roots_A, "roots_A", 3)[:, :3].copy()
    rb = _arr(roots_B, "roots_B", 3)[:, :3].copy()
    fa = _arr(facings_A, "facings_A", 2)[:, :2].copy()
    fb = _arr(facings_B, "facings_B", 2)[:, :2].copy()
    for name, f in (("facings_A", fa), ("facings_B", fb)):
        norm = np.linalg.norm(f, axis=1)
        bad = np.flatnonzero(norm < 1e-12)
        if bad.size:
            raise ValueError(f"{name}[{bad[0]}] is a zero vector; a facing must be a non-zero 2-D direction")
        f /= norm[:, None]
    return ChoiceProblem(poses, ra, rb, fa, fb, lam, anchor)


def make_choice(prob: ChoiceProblem, indices: np.ndarray, reduced_sizes,
                objective: Callable[[ChoiceProblem, np.ndarray], Objective],
                equally_good: dict | None = None, family: list | None = None) -> Choice:
    """The `Choice` of `indices` (I,) int64, its cost evaluated by `objective(prob, indices)`."""
    ea, eb, ra, rb, fa, fb = prob.edited(indices)
    obj = objective(prob, indices)
    return Choice(
        indices=indices,
        cost=obj.total,
        poses=np.stack([prob.poses[i][j] for i, j in enumerate(indices)]),
        edits_A=ea,
        edits_B=eb,
        roots_A=ra,
        roots_B=rb,
        facings_A=fa,
        facings_B=fb,
        objective=obj,
        anchor=prob.anchor,
        group_sizes=np.array([p.shape[0] for p in prob.poses], dtype=np.int64),
        reduced_sizes=np.asarray(reduced_sizes, dtype=np.int64),
        equally_good=equally_good,
        family=family,
    )
