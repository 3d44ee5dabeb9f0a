"""What every constraint offers (`Constraint`), and the plain-Python helpers of their reference
evaluations: per-voxel frame masks as Python ints, voxel -> row dictionaries, part names in words.

Every constraint's ``holds(problem, pose)`` is the *reference*: plain Python sets and dicts of
voxel tuples, slow and obviously correct, against which the fast search (`mhvcsp.search`) is
tested. ``explain`` says in one sentence why a pose fails, ``advice`` what to relax when a
constraint removes the last poses.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from ..geometry.placement import Pose
from ..volumes.mhv import MHV

if TYPE_CHECKING:
    from .problem import KeyProblem

__all__ = ['Constraint', 'frame_masks', 'voxel_rows', 'part_words']


def frame_masks(mhv: MHV) -> list[int]:
    """Per voxel, the frame occupancy as one Python int (bit t = frame t)."""
    words = mhv.frames.astype(np.uint64)
    out = [0] * len(mhv)
    for w in range(words.shape[1]):
        for v, value in enumerate(words[:, w].tolist()):
            out[v] |= int(value) << (64 * w)
    return out


def voxel_rows(mhv: MHV) -> dict[tuple[int, int, int], int]:
    """Row of every voxel of `mhv`, keyed by its ``(i, j, k)`` tuple."""
    return {tuple(v): i for i, v in enumerate(mhv.ijk.tolist())}


def part_words(part: str | None) -> str:
    """A part name as the sentences of the explanations say it."""
    return "whole actor" if part in (None, "*") else f"part {part!r}"


@runtime_checkable
class Constraint(Protocol):
    """What every constraint value offers (frozen dataclasses below)."""

    name: str

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool: ...

    def explain(self, problem: "KeyProblem", pose: Pose) -> str: ...

    def describe(self) -> str: ...

    def advice(self) -> str: ...


