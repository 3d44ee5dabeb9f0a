"""Fidelity: forbidden pairs of parts never occupy the same voxel at the same frame."""
from __future__ import annotations

from typing import TYPE_CHECKING

from dataclasses import dataclass, field


from ..errors import ScriptError
from ..geometry.placement import Pose
from .constraint import frame_masks, part_words, voxel_rows

if TYPE_CHECKING:
    from .problem import KeyProblem

__all__ = ['Fidelity']


@dataclass(frozen=True)
class Fidelity:
    """Forbidden pairs of volumes never share a voxel at the same frame (eq. 15).

    Attributes
    ----------
    pairs : tuple of (A part, B part)
        Part names (``None`` or ``"*"`` for the whole actor).
    """

    pairs: tuple = (("body", "body"),)
    name: str = field(default="fidelity", init=False)

    def __post_init__(self) -> None:
        pairs = tuple(tuple(p) for p in self.pairs)
        if not pairs or any(len(p) != 2 for p in pairs):
            raise ScriptError(
                f"forbid must be a non-empty list of [A part, B part] pairs, got {self.pairs!r}")
        object.__setattr__(self, "pairs", pairs)

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, str]:
        for pa, pb in self.pairs:
            a = problem.A.part(pa)
            b = problem.placed(pb, pose)
            a_rows = voxel_rows(a)
            ma, mb = frame_masks(a), frame_masks(b)
            for ib, v in enumerate(b.ijk.tolist()):
                ia = a_rows.get(tuple(v))
                if ia is not None and ma[ia] & mb[ib]:
                    both = ma[ia] & mb[ib]
                    frame = (both & -both).bit_length() - 1
                    n = sum(1 for jb, w in enumerate(b.ijk.tolist())
                            if a_rows.get(tuple(w)) is not None
                            and (ma[a_rows[tuple(w)]] & mb[jb]) >> frame & 1)
                    return False, (
                        f"fidelity: A's {part_words(pa)} and B's {part_words(pb)} both occupy "
                        f"voxel {tuple(v)} at frame {frame}, where they share {n} voxel"
                        f"{'s' if n != 1 else ''} = {n * a.pitch ** 3 * 1e6:g} cm^3")
        return True, "fidelity holds: no forbidden pair ever overlaps at the same frame"

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: for every pair and frame, ``V'^A_t`` and placed ``V'^B_t`` are disjoint."""
        return self._evaluate(problem, pose)[0]

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        return self._evaluate(problem, pose)[1]

    def describe(self) -> str:
        pairs = ", ".join(f"A {pa or '*'} / B {pb or '*'}" for pa, pb in self.pairs)
        return f"fidelity: these volumes never overlap at the same frame: {pairs}"

    def advice(self) -> str:
        return "remove pairs from forbid (e.g. allow sword against sword) or drop fidelity"


