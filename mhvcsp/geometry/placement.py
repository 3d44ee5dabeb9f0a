"""Placing B: poses, the one placement of an MHV on the voxel grid, points and directions.

A pose (`Pose`) places B: rotation ``phi`` about the vertical through B's root, then B's root
lands at ``(x, y)``; z is kept (docs/internals.md "Placing B"). `place_mhv` is the one
implementation of that placement on the voxel grid; the search places through `place_columns`
directly (one map, not two). `relative_placement` gives ``(L, theta_A, theta_B)`` (METHOD.md
section 6).
"""
from __future__ import annotations

import functools
import math
import weakref
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..volumes.mhv import MHV
from ..volumes.surface import LabelledSurface, labelled_surface
from .columnmap import column_boxes, column_targets
from .rigid import rotation_2d, signed_angle_deg

__all__ = [
    "Pose", "place_mhv", "place_columns", "placed_column_boxes", "place_points", "place_vectors", "split_translation",
    "rotation_of", "relative_placement", "placed_surface", "place_surface_mesh",
]

_FRAC_BITS = 20  # translations are quantised to 2**-20 voxel so that shifts by k*p are exact


# ---------------------------------------------------------------------------------------------
# poses and the placement of B
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose:
    """A placement of B: its root lands at ``(x, y)`` (metres), rotated by ``phi`` degrees.

    ``phi`` is counter-clockwise seen from above, about the vertical axis through B's root, and
    is normalised to ``[0, 360)``.
    """

    x: float
    y: float
    phi: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "phi"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"pose {name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        phi = self.phi % 360.0
        object.__setattr__(self, "phi", 0.0 if phi == 360.0 else phi)


def split_translation(x: float, y: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Split a root position into whole voxels and a fraction: ``(x, y) / p = shift + frac``.

    Returns ``shift (2,) int64`` and ``frac (2,) float`` in ``[0, 1)``, the fraction quantised to
    ``2**-20`` voxel. Two positions that differ by ``k * p`` give the same fraction and shifts
    that differ by ``k``: `place_mhv` of the second is the first shifted by ``k`` voxels, exactly.
    """
    d = np.array([x, y], dtype=np.float64) / float(pitch)
    q = np.round(d * (1 << _FRAC_BITS)).astype(np.int64)
    shift = q >> _FRAC_BITS  # arithmetic shift: floor, also for negatives
    frac = (q - (shift << _FRAC_BITS)).astype(np.float64) / (1 << _FRAC_BITS)
    return shift, frac


@functools.lru_cache(maxsize=4096)
def split_cached(x: float, y: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """`split_translation`, cached and read-only (the search places at the same few grid
    origins again and again)."""
    shift, frac = split_translation(x, y, pitch)
    shift.setflags(write=False)
    frac.setflags(write=False)
    return shift, frac


_COLUMNS: "weakref.WeakKeyDictionary[MHV, tuple]" = weakref.WeakKeyDictionary()


def mhv_columns(mhv: MHV) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertical columns of a sorted MHV: first row, row count, ``(i, j)`` (float) of each, and
    the k index of every voxel (contiguous).

    Cached per MHV object, since the search places the same MHV at every rotation.
    """
    hit = _COLUMNS.get(mhv)
    if hit is None:
        n = len(mhv)
        key = np.ascontiguousarray(mhv.ijk[:, :2], dtype=np.int32).view(np.int64).reshape(n)
        new = np.ones(n, dtype=bool)
        np.not_equal(key[1:], key[:-1], out=new[1:])
        starts = np.flatnonzero(new)
        counts = np.diff(np.append(starts, n))
        hit = (starts, counts, mhv.ijk[starts, :2].astype(np.float64),
               np.ascontiguousarray(mhv.ijk[:, 2]))
        _COLUMNS[mhv] = hit
    return hit


@functools.lru_cache(maxsize=8192)
def rotation_of(phi: float) -> np.ndarray:
    """`rotation_2d` of one angle, cached (the search places at the same few angles again and
    again); read-only."""
    R = rotation_2d(phi)
    R.setflags(write=False)
    return R


def _checked_pivot(pivot) -> np.ndarray:
    pivot = np.asarray(pivot, dtype=np.float64).reshape(-1)
    if pivot.shape[0] < 2 or not np.all(np.isfinite(pivot[:2])):
        raise ValueError(f"pivot must be a finite (3,) point in metres, got {pivot!r}")
    return pivot


def place_columns(mhv: MHV, *, pivot: np.ndarray | Sequence[float],
                  pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """The column map of `place_mhv`: which source column every target column copies.

    Returns ``target (m, 2) int64`` voxel indices ``(i, j)`` of the placed columns, sorted, and
    ``column (m,) int64``: the source column of each, as its rank among the sorted distinct
    ``(i, j)`` of ``mhv.ijk``. `place_mhv` is this map followed by copying every source column's
    voxels to its targets (so there is one placement, docs/internals.md).
    """
    if not isinstance(mhv, MHV):
        raise TypeError(f"place_columns needs an MHV, got {type(mhv).__name__}")
    if not isinstance(pose, Pose):
        raise TypeError(f"place_columns needs a Pose, got {type(pose).__name__}; use "
                        "Pose(x, y, phi)")
    pivot = _checked_pivot(pivot)
    if len(mhv) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    p = mhv.pitch
    R = rotation_of(pose.phi)
    shift, frac = split_cached(pose.x, pose.y, float(p))
    c = pivot[:2] / p
    cols = mhv_columns(mhv)[2]
    (r00, r01), (r10, r11) = R
    return column_targets(cols, float(r00), float(r01), float(r10), float(r11), float(frac[0]),
                          float(frac[1]), float(c[0]), float(c[1]), int(shift[0]), int(shift[1]))


def placed_column_boxes(mhv: MHV, *, pivot: np.ndarray | Sequence[float],
                        poses: Sequence[Pose]) -> np.ndarray:
    """``(len(poses), 4) int64``: the box ``(i_lo, i_hi, j_lo, j_hi)`` of the target columns of
    `place_columns` at each pose (``i_lo > i_hi`` when there is none), in one compiled pass,
    without the targets: the same box as their min and max, to the bit."""
    if not isinstance(mhv, MHV):
        raise TypeError(f"placed_column_boxes needs an MHV, got {type(mhv).__name__}")
    pivot = _checked_pivot(pivot)
    n = len(poses)
    empty = np.tile(np.array([0, -1, 0, -1], dtype=np.int64), (n, 1))
    if len(mhv) == 0 or n == 0:
        return empty
    p = mhv.pitch
    rot = np.empty((n, 4), dtype=np.float64)
    frac = np.empty((n, 2), dtype=np.float64)
    shift = np.empty((n, 2), dtype=np.int64)
    for m, pose in enumerate(poses):
        if not isinstance(pose, Pose):
            raise TypeError(f"placed_column_boxes needs Poses, got {type(pose).__name__}")
        rot[m] = rotation_of(pose.phi).reshape(4)
        shift[m], frac[m] = split_translation(pose.x, pose.y, p)
    c = pivot[:2] / p
    box = column_boxes(mhv_columns(mhv)[2], rot, frac, float(c[0]), float(c[1]))
    none = box[:, 0] > box[:, 1]
    box[:, 0:2] += shift[:, 0:1]
    box[:, 2:4] += shift[:, 1:2]
    box[none] = empty[none]
    return box


def place_mhv(mhv: MHV, *, pivot: np.ndarray | Sequence[float], pose: Pose) -> MHV:
    """The MHV placed at `pose` on the same voxel grid (docs/internals.md "Placing B").

    Target voxel ``(i, j, k)`` takes the occupancy bits, ``t_start`` and ``t_end`` of source
    voxel ``(i_s, j_s, k)`` with ``(i_s, j_s) = floor(P^-1(centre_xy(i, j)) / p)``, where
    ``P(q) = R(phi) (q - pivot) + (x, y)`` in the ground plane (z kept). Each source column is
    mapped forward, the 3 x 3 target columns around its image are tested with the inverse map,
    and the matching ones copy the whole column (`place_columns`): every target column is
    produced once, by the column its centre falls in, so there are no holes and no duplicates.

    Parameters
    ----------
    mhv : MHV
        The volume to place (in its capture coordinates).
    pivot : (3,) float, metres
        The rotation centre, B's root ``C^B``; only x and y are used.
    pose : Pose
        Where the pivot lands and the rotation.

    Returns
    -------
    MHV
        Same pitch, ``tau`` and name; sorted voxels; facing rotated by ``phi``. The translation
        is quantised to ``2**-20`` voxel (see `split_translation`), so that poses differing by
        multiples of the pitch give exactly shifted results. Cost is linear in the voxels
        (a few times the cost of gathering its arrays once; columns are cached per MHV).
    """
    if not isinstance(mhv, MHV):
        raise TypeError(f"place_mhv needs an MHV, got {type(mhv).__name__}")
    if not isinstance(pose, Pose):
        raise TypeError(f"place_mhv needs a Pose, got {type(pose).__name__}; use Pose(x, y, phi)")
    pivot = _checked_pivot(pivot)
    p = mhv.pitch
    facing = rotation_of(pose.phi) @ np.asarray(mhv.facing, dtype=np.float64)
    if len(mhv) == 0:
        return MHV(pitch=p, tau=mhv.tau, ijk=mhv.ijk.copy(), t_start=mhv.t_start.copy(),
                   t_end=mhv.t_end.copy(), frames=mhv.frames.copy(), facing=facing,
                   name=mhv.name)
    starts, counts, _, k_column = mhv_columns(mhv)
    target, col_idx = place_columns(mhv, pivot=pivot, pose=pose)
    reps = counts[col_idx]
    total = int(reps.sum())
    src = np.repeat(starts[col_idx] - (np.cumsum(reps) - reps), reps)
    src += np.arange(total)
    out_ijk = np.empty((total, 3), dtype=np.int32)
    out_ijk[:, 0] = np.repeat(target[:, 0].astype(np.int32), reps)
    out_ijk[:, 1] = np.repeat(target[:, 1].astype(np.int32), reps)
    out_ijk[:, 2] = k_column.take(src)
    return MHV(pitch=p, tau=mhv.tau, ijk=out_ijk, t_start=mhv.t_start.take(src),
               t_end=mhv.t_end.take(src), frames=mhv.frames.take(src, axis=0), facing=facing,
               name=mhv.name)


def place_points(points: np.ndarray, *, pivot: np.ndarray | Sequence[float],
                 pose: Pose) -> np.ndarray:
    """Points ``(..., 3)`` metres placed like B: ``q' = R(phi)(q - pivot) + (x, y, pivot_z)``.

    z is unchanged. Use it for eyes, roots and mesh vertices.
    """
    q = np.asarray(points, dtype=np.float64)
    pivot = np.asarray(pivot, dtype=np.float64).reshape(-1)
    out = q.copy()
    R = rotation_2d(pose.phi)
    out[..., :2] = (q[..., :2] - pivot[:2]) @ R.T + np.array([pose.x, pose.y])
    return out


def place_vectors(vectors: np.ndarray, *, pose: Pose) -> np.ndarray:
    """Directions ``(..., 2)`` or ``(..., 3)`` rotated by ``phi`` about z (gaze, facing)."""
    v = np.asarray(vectors, dtype=np.float64)
    out = v.copy()
    out[..., :2] = v[..., :2] @ rotation_2d(pose.phi).T
    return out


def relative_placement(C_A, F_A, C_B_placed, F_B_placed):
    """The relative placement ``(L, theta_A, theta_B)`` of a pair (METHOD.md section 6).

    Parameters
    ----------
    C_A : (2,) or (3,) float, metres
        A's root.
    F_A : (2,) float
        A's facing (need not be unit).
    C_B_placed : (..., 2) or (..., 3) float, metres
        B's placed root(s).
    F_B_placed : (..., 2) float
        B's placed facing(s).

    Returns
    -------
    L : (...) float, metres
        Horizontal distance ``|C^A C'^B|``.
    theta_A : (...) float, degrees in (-180, 180]
        Signed angle from A's facing to ``C^A -> C'^B``.
    theta_B : (...) float, degrees in (-180, 180]
        Signed angle from B's placed facing to ``C'^B -> C^A``. Both angles are 0 when
        ``L = 0``.
    """
    ca = np.asarray(C_A, dtype=np.float64)[..., :2]
    cb = np.asarray(C_B_placed, dtype=np.float64)[..., :2]
    fa = np.asarray(F_A, dtype=np.float64)[..., :2]
    fb = np.asarray(F_B_placed, dtype=np.float64)[..., :2]
    d = cb - ca
    L = np.hypot(d[..., 0], d[..., 1])
    return L, signed_angle_deg(fa, d), signed_angle_deg(fb, -d)


def placed_surface(mhv: MHV, *, pivot, pose: Pose, frames_tol: int = 0) -> LabelledSurface:
    """The labelled surface of `mhv` placed at `pose` on the grid (`place_mhv`).

    This is the surface the constraints see: voxel-exact, unlike a rigidly moved mesh.
    """
    return labelled_surface(place_mhv(mhv, pivot=pivot, pose=pose), frames_tol=frames_tol)


def place_surface_mesh(surface: LabelledSurface, *, pivot, pose: Pose):
    """The surface mesh moved rigidly by `pose` (vertices via `place_points`).

    Face attributes are kept. Use it to show or ray-trace a placed actor without re-sampling
    the voxels; for constraint decisions use `placed_surface`.
    """
    mesh = surface.mesh.copy()
    mesh.vertices = place_points(surface.mesh.vertices, pivot=pivot, pose=pose)
    return mesh
