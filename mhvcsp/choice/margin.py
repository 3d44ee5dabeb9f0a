"""How deep a pose lies inside its solution group: the margin rule of METHOD.md section 7.

The *margin* of a grid pose of a solution group is its Euclidean distance, in grid steps, to
the nearest grid pose outside the group, one step of x, of y and of rotation counting alike,
the rotation axis circular (``n_rot = 360 / step_deg`` classes). Poses outside the search
window are outside the group. A chain's margin is the smallest margin of its poses.

`group_margins` computes it exactly with one Euclidean distance transform
(`scipy.ndimage.distance_transform_edt`) of the group's dense ``(k, i, j)`` box padded by one
empty layer on every side. When the group leaves some rotation class empty, the box starts
just after the largest run of empty classes, so its padded rotation layers are empty classes
and nothing nearer lies across the wrap; when the group spans every rotation the box is tiled
along the rotation axis as far as any margin can reach (half the smaller xy extent), so the
distance across the wrap is the true circular one.
"""
from __future__ import annotations

import numpy as np

__all__ = ["grid_indices", "group_margins", "pose_margins"]


def grid_indices(poses: np.ndarray, step_xy: float, step_deg: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """``(i, j, k, n_rot)`` of poses ``(n, 3)`` ``(x, y, phi)`` (metres, degrees) on the grid.

    ``i, j`` (n,) int64 count steps of `step_xy` from the group's smallest x and y, ``k`` (n,)
    int64 in ``0..n_rot-1`` steps of `step_deg`. None when a pose is off the grid (by more
    than 1e-4 step) or `step_deg` does not divide 360.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n_rot = int(round(360.0 / float(step_deg)))
    if n_rot < 1 or abs(n_rot * float(step_deg) - 360.0) > 1e-9 * 360.0:
        return None
    out = []
    for col, step, lo in ((0, step_xy, None), (1, step_xy, None), (2, step_deg, 0.0)):
        v = poses[:, col]
        u = (v - (v.min() if lo is None else lo)) / float(step) if len(v) else v
        r = np.round(u)
        if len(v) and np.max(np.abs(u - r)) > 1e-4:
            return None
        out.append(r.astype(np.int64))
    return out[0], out[1], out[2] % n_rot, n_rot


def group_margins(i: np.ndarray, j: np.ndarray, k: np.ndarray, n_rot: int) -> np.ndarray:
    """(n,) float, grid steps: the margin of every pose ``(i, j, k)`` of one group (exact).

    ``i, j`` are translation indices (any origin), ``k`` rotation classes ``0..n_rot-1``
    (circular). Duplicate poses are allowed. See the module docstring.
    """
    from scipy.ndimage import distance_transform_edt

    i = np.asarray(i, dtype=np.int64).reshape(-1)
    j = np.asarray(j, dtype=np.int64).reshape(-1)
    k = np.asarray(k, dtype=np.int64).reshape(-1) % int(n_rot)
    if len(i) == 0:
        return np.zeros(0)
    i = i - i.min() + 1
    j = j - j.min() + 1
    nx, ny = int(i.max()) + 2, int(j.max()) + 2
    present = np.zeros(n_rot, dtype=bool)
    present[k] = True
    if present.all():
        # every pose is within (n - 1) / 2 steps of an empty xy pad layer of its own rotation
        reach = (min(nx, ny) - 1) // 2 + 1
        reps = -(-reach // n_rot)
        box = np.zeros((n_rot, nx, ny), dtype=bool)
        box[k, i, j] = True
        tiled = np.concatenate([box] * (2 * reps + 1), axis=0)
        d = distance_transform_edt(tiled)
        return d[k + reps * n_rot, i, j]
    classes = np.flatnonzero(present)
    gaps = np.diff(np.concatenate([classes, [classes[0] + n_rot]]))  # to the next present class
    after = int(classes[int(np.argmax(gaps))])                       # last class before the gap
    first = (after + int(gaps.max())) % n_rot                         # first class after it
    kk = (k - first) % n_rot + 1
    box = np.zeros((int(kk.max()) + 2, nx, ny), dtype=bool)
    box[kk, i, j] = True
    return distance_transform_edt(box)[kk, i, j]


def pose_margins(poses: np.ndarray, step_xy: float, step_deg: float) -> np.ndarray | None:
    """(n,) float: `group_margins` of a group given as poses ``(x, y, phi)``; None off grid."""
    idx = grid_indices(poses, step_xy, step_deg)
    if idx is None:
        return None
    return group_margins(*idx)
