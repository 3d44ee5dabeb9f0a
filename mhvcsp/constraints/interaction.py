"""The interaction type of a key segment on two interest volumes (METHOD.md section 4, eq. 3-11)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from dataclasses import dataclass, field

import numpy as np

from ..errors import ScriptError
from ..geometry.placement import Pose
from ..tolerances import Tolerances
from .constraint import frame_masks, part_words, voxel_rows
from .dictionary import InteractionType

if TYPE_CHECKING:
    from .problem import KeyProblem

__all__ = ['Interaction', 'pair_failure']


def pair_failure(t: InteractionType, ta: tuple[int, int], tb: tuple[int, int], tau: int,
                  e: int) -> str:
    """Which part of the type's condition one contacting pair breaks, with its numbers."""
    if t.mode == "never":
        return f"t_start^A = {ta[0]} is not > t_end^B - e_t = {tb[1] - e}"
    out = []
    for side, label, (ts, te) in (("A", t.a, ta), ("B", t.b, tb)):
        if label.value == "start" and ts > e:
            out.append(f"t_start^{side} = {ts} > T_start + e_t = {e}")
        if label.value == "end" and te < tau - 1 - e:
            out.append(f"t_end^{side} = {te} < T_end - e_t = {tau - 1 - e}")
    return " and ".join(out)


def _gap(a, b) -> float | None:
    """Smallest distance between a voxel centre of `a` and one of `b`, metres (None if empty)."""
    from scipy.spatial import cKDTree

    if len(a) == 0 or len(b) == 0:
        return None
    return float(cKDTree(b.centers).query(a.centers, k=1)[0].min())


@dataclass(frozen=True)
class Interaction:
    """The key segment's interaction type on two interest volumes (eq. 3-11).

    Attributes
    ----------
    type : InteractionType
    parts : (str or None, str or None)
        Interest volumes of A and of B (part names); ``None`` is the whole actor.
    tol : Tolerances
        ``e_t`` and ``e_c``.
    """

    type: InteractionType
    parts: tuple = (None, None)
    tol: Tolerances = Tolerances()
    name: str = field(default="interaction", init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.type, InteractionType):
            raise TypeError("Interaction.type must be an InteractionType; use interaction_type()")
        parts = tuple(self.parts)
        if len(parts) != 2:
            raise ScriptError(f"parts must name two volumes [A part, B part], got {self.parts!r}")
        object.__setattr__(self, "parts", parts)

    def contact_pairs(self, problem: "KeyProblem", pose: Pose) -> list[tuple[int, int]]:
        """Reference contact set ``X``: pairs (A voxel row, placed B voxel row), sorted."""
        a = problem.A.part(self.parts[0])
        b = problem.placed(self.parts[1], pose)
        b_rows = voxel_rows(b)
        offsets = [tuple(d) for d in self.tol.contact_offsets(problem.pitch).tolist()]
        pairs = []
        for ia, (i, j, k) in enumerate(a.ijk.tolist()):
            for di, dj, dk in offsets:
                ib = b_rows.get((i + di, j + dj, k + dk))
                if ib is not None:
                    pairs.append((ia, ib))
        return pairs

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, str]:
        a = problem.A.part(self.parts[0])
        b = problem.placed(self.parts[1], pose)
        pairs = self.contact_pairs(problem, pose)
        e_c = self.tol.contact_radius(problem.pitch)
        if not pairs:
            gap = _gap(a, b)
            return False, (
                f"no contact (eq. 3): no voxel of A's {part_words(self.parts[0])} lies within "
                f"e_c = {e_c:g} m of B's placed {part_words(self.parts[1])}"
                + ("" if gap is None else f": the nearest voxel centres are {gap * 1000:.0f} mm "
                   f"apart, {(gap - e_c) * 1000:.0f} mm beyond e_c"))
        t = self.type
        if t.per_frame:
            ma, mb = frame_masks(a), frame_masks(b)
            covered = 0
            for ia, ib in pairs:
                covered |= ma[ia] & mb[ib]
            tau = problem.tau
            if t.mode == "sometimes":
                if covered == 0:
                    return False, (f"{t.label}: the {len(pairs)} contacting pairs are never "
                                   "occupied in both actors at the same frame")
                return True, f"{t.label} holds"
            missing = [f for f in range(tau) if not (covered >> f) & 1]
            if missing:
                return False, (f"{t.label}: at frame {missing[0]} (and {len(missing) - 1} more) "
                               "no contacting pair is occupied in both actors")
            return True, f"{t.label} holds"
        ia = np.array([p[0] for p in pairs])
        ib = np.array([p[1] for p in pairs])
        ok = t.pairs_ok(a.t_start[ia], a.t_end[ia], b.t_start[ib], b.t_end[ib],
                        tau=problem.tau, frames_tol=self.tol.frames)
        if ok.all():
            return True, f"{t.label} holds on all {len(pairs)} contacting pairs"
        bad = int(np.flatnonzero(~ok)[0])
        va, vb = ia[bad], ib[bad]
        why = pair_failure(t, (int(a.t_start[va]), int(a.t_end[va])),
                            (int(b.t_start[vb]), int(b.t_end[vb])), problem.tau, self.tol.frames)
        return False, (
            f"{t.label} needs {t.condition} (T_end = {problem.tau - 1}, e_t = "
            f"{self.tol.frames}), but {int((~ok).sum())} of {len(pairs)} pairs fail, e.g. A voxel "
            f"{tuple(a.ijk[va].tolist())} (t_start {a.t_start[va]}, t_end {a.t_end[va]}) with B "
            f"voxel {tuple(b.ijk[vb].tolist())} (t_start {b.t_start[vb]}, t_end {b.t_end[vb]}): "
            f"{why}")

    def contact_labels(self, problem: "KeyProblem", pose: Pose) -> dict:
        """Label pairs the two interest volumes' surfaces touch with at `pose`, for reports.

        ``{(Label of A, Label of B): voxel pairs}`` (`mhvcsp.geometry.rays.labelled_contact`), labels
        with this constraint's ``e_t``, contact with its ``e_c``.
        """
        from ..geometry.rays import labelled_contact
        from ..volumes.surface import labelled_surface

        a = labelled_surface(problem.A.part(self.parts[0]), frames_tol=self.tol.frames)
        b = labelled_surface(problem.placed(self.parts[1], pose), frames_tol=self.tol.frames)
        return labelled_contact(a, b, tol=self.tol)

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: contact exists and the type's condition holds (pairs or frames)."""
        return self._evaluate(problem, pose)[0]

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        return self._evaluate(problem, pose)[1]

    def describe(self) -> str:
        return (f"interaction {self.type.description}; on A's {part_words(self.parts[0])} and "
                f"B's {part_words(self.parts[1])}, e_t = {self.tol.frames} frames, e_c = "
                f"{'one voxel' if self.tol.contact is None else f'{self.tol.contact:g} m'}")

    def advice(self) -> str:
        return ("raise tolerance.frames or tolerance.contact, check the key segment frames, or "
                "choose another type or parts")


