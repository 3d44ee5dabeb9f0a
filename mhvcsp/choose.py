"""Choosing one solution per key segment by dynamic programming (METHOD.md 7, paper eq. 16-18).

Every key segment ``i`` has a solution group: poses ``(x, y, phi)`` of B in A's capture
coordinates (FORMATS.md, "Pose convention"). Each key segment receives one rigid edit per actor
(`mhvcsp.geometry.rigid`). With ``anchor="A"`` A's edit is the identity and B's edit is the pose's
placement, so B's edited root is ``C'^B_i = (x, y, C^B_i,z)`` and its edited facing
``F'^B_i = R(phi) F^B_i``. With ``anchor="B"`` B stays and A receives the inverse of that
placement, which leaves the relative placement of the pair unchanged.

The objective (eq. 16) over the chain of key segments ``i = 0..I-1`` is

``sum_{i<I-1} |dC^A_i - dC'^A_i|^2 + |dC^B_i - dC'^B_i|^2
+ lam sum_{i<I} (|F^A_i - F'^A_i|^2 + |F^B_i - F'^B_i|^2)``

with ``dC_i = C_{i+1} - C_i`` in the ground plane (z is never edited). The facing term is a
*unary* term of every segment, including the last one, so that a chain of one key segment still
prefers the pose that turns B least. The anchored actor's terms are zero by construction.

The chain is solved exactly. Stage ``i + 1`` of the DP needs, for every solution ``k``,
``min_j V_i[j] + |a_j - b_k|^2`` with ``a_j = P_i[j] + dC_i`` and ``b_k = P_{i+1}[k]`` (``P``
the moving actor's edited roots); with ``|a - b|^2 = |a|^2 + |b|^2 - 2 a.b`` one BLAS product
of ``(k, 3) x (3, j)`` gives the whole cost matrix, processed in column chunks of bounded memory.
Solutions that share an edited root interact with their neighbours identically, so only the
one with the lowest unary cost (lowest index on ties) can be optimal: ``reduce=True`` keeps
just those, which is exact and, for anchor A, collapses the many angles of each grid point.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .errors import MhvcspError
from .geometry.rigid import (
    apply_edit,
    apply_edit_to_facings,
    edit_from_pose,
    invert_edit,
    transform_4x4,
)

__all__ = [
    "EmptyGroupError",
    "Objective",
    "Choice",
    "choose_solutions",
    "choose_bruteforce",
    "choose_loop",
    "evaluate_choice",
    "as_poses",
]

_CHUNK_BYTES = 2**20  # blocks that stay in cache are fastest (measured)
# OpenBLAS threads a GEMM once m*n*k >= 65536 * 4; for this k = 3 product on a shared machine the
# threaded version measured 10-20x slower than single-threaded blocks, so blocks stay below it.
_SINGLE_THREAD_GEMM = 65536 * 4 - 1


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
        Relative objective only: ``{"tie", "optimum", "solutions", "spread_m", "spread_deg"}``,
        how many chain ends are within ``tie`` (m^2) of the optimal cost and how far they
        spread from their centre (metres, degrees). A large spread says the key segments leave the placement
        under-determined: add a key segment or bounds.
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
class _Problem:
    poses: list[np.ndarray]
    roots_A: np.ndarray  # (I, 3)
    roots_B: np.ndarray
    facings_A: np.ndarray  # (I, 2) unit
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


def _prepare(groups, roots_A, roots_B, facings_A, facings_B, lam, anchor) -> _Problem:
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
    return _Problem(poses, ra, rb, fa, fb, lam, anchor)


def _reduce(roots: np.ndarray, unary: np.ndarray) -> np.ndarray:
    """Sorted indices of the best solution (min unary, then lowest index) per distinct root."""
    n = roots.shape[0]
    order = np.lexsort((np.arange(n), unary, roots[:, 1], roots[:, 0]))
    r = roots[order]
    first = np.ones(n, dtype=bool)
    first[1:] = np.any(r[1:] != r[:-1], axis=1)
    return np.sort(order[first])


def _stage_min(values: np.ndarray, a: np.ndarray, b: np.ndarray, chunk_bytes: int):
    """For every ``k``: ``min_j values[j] + |a_j - b_k|^2`` and its lowest argmin ``j``."""
    origin = b.mean(axis=0) if b.shape[0] else np.zeros(2)
    a = a - origin
    b = b - origin
    lhs = np.empty((a.shape[0], 3))
    lhs[:, :2] = -2.0 * a
    lhs[:, 2] = values + np.einsum("ij,ij->i", a, a)
    rhs = np.ones((b.shape[0], 3))
    rhs[:, :2] = b
    bb = np.einsum("ij,ij->i", b, b)
    best = np.empty(b.shape[0])
    arg = np.empty(b.shape[0], dtype=np.int64)
    n = max(1, a.shape[0])
    step = max(1, min(int(chunk_bytes // (8 * n)), _SINGLE_THREAD_GEMM // (3 * n)))
    lhs_t = np.ascontiguousarray(lhs.T)
    for lo in range(0, b.shape[0], step):
        hi = min(lo + step, b.shape[0])
        m = rhs[lo:hi] @ lhs_t  # (k, j), contiguous along j
        idx = np.argmin(m, axis=1)
        arg[lo:hi] = idx
        best[lo:hi] = m[np.arange(hi - lo), idx] + bb[lo:hi]
    return best, arg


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
) -> Objective:
    """Eq. 16 evaluated directly for one solution index per key segment (the obvious formula)."""
    prob = _prepare(groups, roots_A, roots_B, facings_A, facings_B, lam, anchor)
    return _objective(prob, np.asarray(indices, dtype=np.int64))


def _edited(prob: _Problem, indices: np.ndarray):
    ea = np.empty((len(indices), 3))
    eb = np.empty((len(indices), 3))
    for i, j in enumerate(indices):
        a, b = prob.edits(i, np.array([j]))
        ea[i], eb[i] = a[0], b[0]
    ra = apply_edit(ea, prob.roots_A)
    rb = apply_edit(eb, prob.roots_B)
    fa = apply_edit_to_facings(ea, prob.facings_A)
    fb = apply_edit_to_facings(eb, prob.facings_B)
    return ea, eb, ra, rb, fa, fb


def _objective(prob: _Problem, indices: np.ndarray) -> Objective:
    if indices.shape != (len(prob.poses),):
        raise ValueError(f"indices must hold one solution per key segment ({len(prob.poses)}), got {indices.shape}")
    for i, j in enumerate(indices):
        if not 0 <= j < prob.poses[i].shape[0]:
            raise ValueError(f"key[{i}]: solution index {j} is outside its group of {prob.poses[i].shape[0]}")
    _, _, ra, rb, fa, fb = _edited(prob, indices)

    def disp(orig, edited):
        d = np.diff(orig[:, :2], axis=0) - np.diff(edited[:, :2], axis=0)
        return float(np.sum(d**2))

    return Objective(
        displacement_A=disp(prob.roots_A, ra),
        displacement_B=disp(prob.roots_B, rb),
        facing_A=float(np.sum((prob.facings_A - fa) ** 2)),
        facing_B=float(np.sum((prob.facings_B - fb) ** 2)),
        lam=prob.lam,
    )


def _make_choice(prob: _Problem, indices: np.ndarray, reduced_sizes, objective_fn=None,
                 equally_good: dict | None = None) -> Choice:
    ea, eb, ra, rb, fa, fb = _edited(prob, indices)
    obj = (objective_fn or _objective)(prob, indices)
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
    )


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
    chunk_bytes: int = _CHUNK_BYTES,
    objective: str = "paper",
    step_xy: float | None = None,
    tie: float | None = None,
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
        compares each key segment's edit with the next one's (`mhvcsp.choose_relative`); the
        choice for separately captured actors whose capture coordinates are unrelated.
    step_xy : float, optional
        The placement grid pitch; with anchor A it lets the relative objective use exact
        distance transforms instead of dense transitions.
    tie : float, optional
        Relative objective only (m^2, >= 0): chains within `tie` of the optimum count as equally
        good and the most central of them is taken (see `Choice.equally_good`). Default
        ``step_xy ** 2``: a total disagreement of one grid step is below what the grid
        resolves. Separately captured actors often leave a family of exact solutions (e.g. B
        free to turn about a contact); the lowest-index optimum would then be a corner of it.

    Returns
    -------
    Choice
        Exact ties are broken towards the lowest index: at the last key segment, then
        backwards; for the relative objective, near ties (`tie`) towards the centre.

    Raises
    ------
    EmptyGroupError
        A key segment's solution group is empty (a ``ValueError``).
    """
    prob = _prepare(groups, roots_A, roots_B, facings_A, facings_B, lam, anchor)
    if objective not in ("paper", "relative"):
        raise ValueError(f"objective must be 'paper' or 'relative', got {objective!r}")
    if objective == "relative":
        from .choose_relative import choose_relative, relative_objective

        if tie is None:
            tie = float(step_xy) ** 2 if step_xy else 0.0
        tie = float(tie)
        if not np.isfinite(tie) or tie < 0:
            raise ValueError(f"tie must be a finite cost >= 0 (m^2), got {tie}")
        indices, equally_good = choose_relative(prob, step_xy=step_xy, tie=tie)
        return _make_choice(prob, indices, [p.shape[0] for p in prob.poses], relative_objective,
                            equally_good)
    n_keys = len(prob.poses)
    kept: list[np.ndarray] = []
    stage_roots: list[np.ndarray] = []
    stage_unary: list[np.ndarray] = []
    for i in range(n_keys):
        roots, unary = prob.stage(i)
        rows = _reduce(roots, unary) if reduce else np.arange(roots.shape[0])
        kept.append(rows)
        stage_roots.append(roots[rows])
        stage_unary.append(unary[rows])
    values = stage_unary[0]
    back: list[np.ndarray] = []
    for i in range(n_keys - 1):
        a = stage_roots[i] + prob.displacement(i)
        best, arg = _stage_min(values, a, stage_roots[i + 1], int(chunk_bytes))
        values = best + stage_unary[i + 1]
        back.append(arg)
    local = np.empty(n_keys, dtype=np.int64)
    local[-1] = int(np.argmin(values))
    for i in range(n_keys - 2, -1, -1):
        local[i] = back[i][local[i + 1]]
    indices = np.array([kept[i][local[i]] for i in range(n_keys)], dtype=np.int64)
    return _make_choice(prob, indices, [k.shape[0] for k in kept])


def choose_loop(groups, roots_A, roots_B, facings_A, facings_B, *, lam: float = 1.0, anchor: str = "A") -> Choice:
    """The same DP as `choose_solutions` with plain Python loops and no reduction (reference)."""
    prob = _prepare(groups, roots_A, roots_B, facings_A, facings_B, lam, anchor)
    n_keys = len(prob.poses)
    stages = [prob.stage(i) for i in range(n_keys)]
    values = list(stages[0][1])
    back = []
    for i in range(n_keys - 1):
        d = prob.displacement(i)
        prev = stages[i][0]
        nxt, unary = stages[i + 1]
        new, arg = [], []
        for k in range(nxt.shape[0]):
            bx, by = nxt[k]
            best, best_j = np.inf, -1
            for j in range(prev.shape[0]):
                ex = d[0] - (bx - prev[j, 0])
                ey = d[1] - (by - prev[j, 1])
                c = values[j] + ex * ex + ey * ey
                if c < best:
                    best, best_j = c, j
            new.append(best + unary[k])
            arg.append(best_j)
        values = new
        back.append(arg)
    idx = [int(np.argmin(values))]
    for i in range(n_keys - 2, -1, -1):
        idx.append(back[i][idx[-1]])
    indices = np.array(idx[::-1], dtype=np.int64)
    return _make_choice(prob, indices, [p.shape[0] for p in prob.poses])


def choose_bruteforce(groups, roots_A, roots_B, facings_A, facings_B, *, lam: float = 1.0, anchor: str = "A") -> Choice:
    """Every combination evaluated at once (eq. 16 on the full product grid); for tiny inputs.

    Both actors' edited roots and facings come straight from the edits, not from the DP's
    reduced stage description, and the lowest flat index of the product wins ties.
    """
    prob = _prepare(groups, roots_A, roots_B, facings_A, facings_B, lam, anchor)
    sizes = [p.shape[0] for p in prob.poses]
    n_keys = len(sizes)
    if int(np.prod(sizes, dtype=float)) > 2_000_000:
        raise ValueError(f"brute force over {sizes} solutions is too large; use choose_solutions")
    edited = []
    for i in range(n_keys):
        ea, eb = prob.edits(i)
        edited.append((
            apply_edit(ea, prob.roots_A[i])[:, :2], apply_edit(eb, prob.roots_B[i])[:, :2],
            apply_edit_to_facings(ea, prob.facings_A[i]), apply_edit_to_facings(eb, prob.facings_B[i]),
        ))

    def axis(values, i):  # put a per-solution vector of key i on axis i of the product grid
        shape = [1] * n_keys
        shape[i] = sizes[i]
        return values.reshape(shape)

    total = np.zeros([1] * n_keys)
    for i in range(n_keys):
        ra, rb, fa, fb = edited[i]
        unary = np.sum((prob.facings_A[i] - fa) ** 2, 1) + np.sum((prob.facings_B[i] - fb) ** 2, 1)
        total = total + prob.lam * axis(unary, i)
    for i in range(n_keys - 1):
        for k, roots in ((0, prob.roots_A), (1, prob.roots_B)):
            d = roots[i + 1, :2] - roots[i, :2]
            for c in range(2):
                e = d[c] - (axis(edited[i + 1][k][:, c], i + 1) - axis(edited[i][k][:, c], i))
                total = total + e**2
    best = np.unravel_index(int(np.argmin(total)), total.shape)
    return _make_choice(prob, np.array(best, dtype=np.int64), sizes)
