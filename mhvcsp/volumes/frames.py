"""Per-frame voxels of an actor's parts, kept compactly as z runs (what the whole-timeline
overlap check and the path NLP's body proxies need, METHOD.md section 8).

A frame's voxels (`mhvcsp.volumes.voxel`, capture coordinates, metres, z up) are stored as
*runs*: rows ``(i, j, k0, k1)`` int32, every voxel ``(i, j, k)`` with ``k0 <= k <= k1``, sorted
by ``(i, j, k0)``. A body of 80 000 voxels at 10 mm is about 3 000 runs. `frame_voxels` also
returns the frame's root exactly as `mhvcsp.volumes.mhv.frame_roots` computes it (the centroid
of the union of the parts' voxels), so one voxelisation serves the roots, the check and the NLP.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..parallel import forked_map
from .voxel import union_moments, voxelize, voxelize_arrays

if TYPE_CHECKING:
    from ..inputs.sequence import Actor

__all__ = ["FrameVoxels", "runs_of", "voxels_of_runs", "frame_voxels"]


def runs_of(ijk: np.ndarray, *, is_sorted: bool = False) -> np.ndarray:
    """(n, 4) int32 runs ``(i, j, k0, k1)`` of unique voxel indices ``(m, 3)``, in any order
    (or already lexicographic, `is_sorted`, as the voxeliser and the MHVs give them)."""
    v = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0:
        return np.zeros((0, 4), np.int32)
    if not is_sorted:
        v = v[np.lexsort((v[:, 2], v[:, 1], v[:, 0]))]
    brk = np.ones(len(v), bool)
    brk[1:] = (v[1:, 0] != v[:-1, 0]) | (v[1:, 1] != v[:-1, 1]) | (v[1:, 2] != v[:-1, 2] + 1)
    start = np.flatnonzero(brk)
    stop = np.r_[start[1:], len(v)] - 1
    return np.c_[v[start], v[stop, 2]].astype(np.int32)


def voxels_of_runs(runs: np.ndarray) -> np.ndarray:
    """(m, 3) int32 voxel indices of runs ``(n, 4)``, in run order."""
    r = np.asarray(runs, dtype=np.int64).reshape(-1, 4)
    n = r[:, 3] - r[:, 2] + 1
    if len(r) == 0:
        return np.zeros((0, 3), np.int32)
    row = np.repeat(np.arange(len(r)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + r[row, 2]
    return np.c_[r[row, 0], r[row, 1], k].astype(np.int32)


@dataclass(frozen=True, eq=False)
class FrameVoxels:
    """One source frame of one actor: its root and each part's voxel runs.

    Attributes
    ----------
    frame : int
        Source frame.
    root : (3,) float
        Metres, the centroid of the union of the parts' voxels (METHOD.md section 0).
    runs : dict[str, (n, 4) int32]
        Per part, voxel runs in capture coordinates.
    pitch : float
        Voxel edge, metres.
    """

    frame: int
    root: np.ndarray
    runs: dict
    pitch: float

    def voxels(self, part: str | None = None) -> np.ndarray:
        """(m, 3) int32 voxels of `part` (None: the union of every part)."""
        if part is not None:
            return voxels_of_runs(self.runs[part])
        if len(self.runs) == 1:
            return voxels_of_runs(next(iter(self.runs.values())))
        from .voxel import union_voxels

        return union_voxels([voxels_of_runs(r) for r in self.runs.values()])


def _part_voxelizer(seq, pitch: float, label: str):
    if hasattr(seq, "arrays"):
        return lambda f: voxelize_arrays(*seq.arrays(f), pitch, name=f"{label} frame {f}")
    return lambda f: voxelize(seq[f], pitch, name=f"{label} frame {f}")


def frame_voxels(actor: "Actor", frames: Sequence[int], *, pitch: float,
                 workers: int | None = None) -> dict[int, FrameVoxels]:
    """``{frame: FrameVoxels}`` of the distinct given source frames of `actor`, voxelised on
    `workers` forked processes (the result does not depend on it)."""
    from ..errors import MeshError

    name = str(getattr(actor, "name", ""))
    parts = dict(actor.parts)
    of = {p: _part_voxelizer(s, float(pitch), f"actor {name}/{p}") for p, s in parts.items()}

    def one(f: int) -> FrameVoxels:
        vox = {p: v(f) for p, v in of.items()}
        count, sums = union_moments(list(vox.values()))
        if count == 0:
            raise MeshError(f"actor {name!r} frame {f}: no voxel centre lies inside the mesh at "
                            f"pitch {pitch:g} m; use a finer [grid] voxel or check the frame")
        return FrameVoxels(frame=int(f), root=(sums / count + 0.5) * float(pitch),
                           runs={p: runs_of(v, is_sorted=True) for p, v in vox.items()},
                           pitch=float(pitch))

    distinct = list(dict.fromkeys(int(f) for f in np.asarray(frames).reshape(-1)))
    return dict(zip(distinct, forked_map(one, distinct, workers)))
