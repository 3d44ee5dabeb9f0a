"""How deep a pose lies inside its solution group: the margin rule of METHOD.md section 7.

The *margin* of a grid pose of a solution group is its Euclidean distance, in grid steps, to
the nearest grid pose outside the group, one step of x, of y and of rotation counting alike,
the rotation axis circular (``n_rot = 360 / step_deg`` classes). Poses outside the search
window are outside the group. A chain's margin is the smallest margin of its poses.

`group_margins` computes it exactly with a squared Euclidean distance transform of the
group's dense ``(i, j, k)`` box over all ``n_rot`` rotations, padded by one empty row on
either side in x and y, separably (compiled): along x the nearest empty cell of each line,
then Felzenszwalb and Huttenlocher's lower envelope of parabolas along y and along the
rotation axis taken circularly (each line tripled, its middle kept: across the wrap the
nearest image is within one period).
`scipy.ndimage.distance_transform_edt` gives the same numbers on the non-circular part but
was 50-100x slower on the demo's 500k-pose groups (a feature transform over the whole box).
"""
from __future__ import annotations

import functools

import numba
import numpy as np

from ..jit import ahead
from .envelope import envelope_1d

__all__ = ["grid_indices", "group_margins", "capped_margins", "pose_margins"]


@ahead("(Array(float64, 1, 'A'), float64, float64, int64[::1])")
@numba.njit(cache=True)
def grid_cells(values, lo, step, out):
    """``out[n] = round((values[n] - lo) / step)``; False if some value is off the grid by
    more than 1e-4 step (one pass, no temporaries)."""
    for n in range(values.shape[0]):
        u = (values[n] - lo) / step
        r = np.rint(u)
        if abs(u - r) > 1e-4:
            return False
        out[n] = np.int64(r)
    return True


def grid_indices(poses: np.ndarray, step_xy: float, step_deg: float, *,
                 cells: tuple | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """``(i, j, k, n_rot)`` of poses ``(n, 3)`` ``(x, y, phi)`` (metres, degrees) on the grid.

    ``i, j`` (n,) int64 count steps of `step_xy` from the group's smallest x and y, ``k`` (n,)
    int64 in ``0..n_rot-1`` steps of `step_deg`. None when a pose is off the grid (by more
    than 1e-4 step) or `step_deg` does not divide 360. `cells`, ``(i, j)`` already known
    (the same convention), saves computing them again.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n_rot = int(round(360.0 / float(step_deg)))
    if n_rot < 1 or abs(n_rot * float(step_deg) - 360.0) > 1e-9 * 360.0:
        return None
    out = [] if cells is None else list(cells)
    for col, step, lo in ((0, step_xy, None), (1, step_xy, None), (2, step_deg, 0.0))[len(out):]:
        v = poses[:, col]
        r = np.empty(len(v), np.int64)
        if not grid_cells(v, (float(v.min()) if len(v) else 0.0) if lo is None else lo,
                           float(step), r):
            return None
        out.append(r)
    return out[0], out[1], _wrapped(out[2], n_rot), n_rot


def _wrapped(k: np.ndarray, n_rot: int) -> np.ndarray:
    """``k % n_rot`` (int64), without the division where every ``k`` is in range already."""
    return k if len(k) == 0 or (k.min() >= 0 and k.max() < n_rot) else k % n_rot




@numba.njit(cache=True)
def _squared_edt(box):
    """Squared distance of every cell of ``box (nx, ny, n_rot)`` (True inside) to the nearest
    False cell; the last axis circular, the x and y borders of the box must be False.

    Along x (the borders are empty) the distance is the nearest empty cell of the line, two
    sweeps; then parabola envelopes along y and, each line tripled, along the rotation axis.
    The rotation axis is the contiguous one."""
    nx, ny, n_rot = box.shape
    m = max(ny, 3 * n_rot)
    f = np.empty(m)
    d = np.empty(m)
    v = np.empty(m, np.int64)
    z = np.empty(m + 1)
    q = np.arange(m).astype(np.float64)
    arg = np.empty(m, np.int64)
    out = np.zeros((nx, ny, n_rot))
    for i in range(1, nx):
        for j in range(ny):
            for k in range(n_rot):
                if box[i, j, k]:
                    out[i, j, k] = out[i - 1, j, k] + 1.0
    for i in range(nx - 2, -1, -1):
        for j in range(ny):
            for k in range(n_rot):
                c = out[i + 1, j, k] + 1.0
                if c < out[i, j, k]:
                    out[i, j, k] = c
    for i in range(nx):
        for k in range(n_rot):
            inside = False
            for j in range(ny):
                x = out[i, j, k]
                f[j] = x * x
                inside |= x > 0.0
            if not inside:      # an empty line stays 0
                continue
            envelope_1d(f[:ny], q[:ny], d, arg, v, z)
            for j in range(ny):
                out[i, j, k] = d[j]
        for j in range(ny):
            inside = False
            for k in range(n_rot):
                inside |= out[i, j, k] > 0.0
            if not inside:
                continue
            for r in range(3 * n_rot):
                f[r] = out[i, j, r % n_rot]
            envelope_1d(f[:3 * n_rot], q[:3 * n_rot], d, arg, v, z)
            for k in range(n_rot):
                out[i, j, k] = d[n_rot + k]
    return out


def group_margins(i: np.ndarray, j: np.ndarray, k: np.ndarray, n_rot: int) -> np.ndarray:
    """(n,) float, grid steps: the margin of every pose ``(i, j, k)`` of one group (exact).

    ``i, j`` are translation indices (any origin), ``k`` rotation classes ``0..n_rot-1``
    (circular). Duplicate poses are allowed. See the module docstring.
    """
    i = np.asarray(i, dtype=np.int64).reshape(-1)
    j = np.asarray(j, dtype=np.int64).reshape(-1)
    k = np.asarray(k, dtype=np.int64).reshape(-1) % int(n_rot)
    if len(i) == 0:
        return np.zeros(0)
    i = i - i.min() + 1
    j = j - j.min() + 1
    box = np.zeros((int(i.max()) + 2, int(j.max()) + 2, int(n_rot)), dtype=np.bool_)
    box[i, j, k] = True
    return np.sqrt(_squared_edt(box)[i, j, k])


def _box(i, j, k, n_rot):
    """The group as a dense ``(nx, ny, n_rot)`` bool box with one empty row round x and y:
    ``(box, i0, j0, k)``, pose ``p``'s cell ``(i[p] - i0, j[p] - j0, k[p])`` (k wrapped)."""
    n_rot = int(n_rot)
    i = np.asarray(i, dtype=np.int64).reshape(-1)
    j = np.asarray(j, dtype=np.int64).reshape(-1)
    k = _wrapped(np.asarray(k, dtype=np.int64).reshape(-1), n_rot)
    i0, j0 = int(i.min()) - 1, int(j.min()) - 1
    nx, ny = int(i.max()) - i0 + 2, int(j.max()) - j0 + 2
    box = np.zeros(nx * ny * n_rot, dtype=np.bool_)
    flat = i * ny    # one flat index ((i - i0) ny + j - j0) n_rot + k: cheaper than three
    flat += j
    flat *= n_rot
    flat += k
    flat -= (i0 * ny + j0) * n_rot
    box[flat] = True
    return box.reshape(nx, ny, n_rot), i0, j0, k


def offsets_within(radius: float) -> np.ndarray:
    """(m, 3) int64 grid offsets ``0 < |o| <= radius``, nearest first."""
    return _ball(float(radius))[0].copy()


def _ball(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """`offsets_within` and their lengths ``(m,) float``; not to be written to: up to
    `BALL_CACHED` made once (every key's margins search the same balls)."""
    if radius <= BALL_CACHED:
        return _cached_ball(radius)
    o = _offsets_within(radius)
    return o, np.sqrt((o ** 2).sum(1).astype(np.float64))


BALL_CACHED = 32.0
"""Grid steps: the largest ball `_ball` keeps (137 thousand offsets, 4.4 MB)."""


@functools.lru_cache(maxsize=8)
def _cached_ball(radius: float) -> tuple[np.ndarray, np.ndarray]:
    o = _offsets_within(radius)
    return o, np.sqrt((o ** 2).sum(1).astype(np.float64))


def _offsets_within(radius: float) -> np.ndarray:
    r = int(np.floor(radius))
    g = np.arange(-r, r + 1)
    o = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d2 = (o ** 2).sum(1)
    keep = (d2 > 0) & (d2 <= radius * radius + 1e-9)
    o = o[keep]
    return o[np.argsort(d2[keep], kind="stable")]


@ahead("(boolean[:, :, ::1], int64[::1], int64[::1], int64[::1], int64[:, ::1], float64[::1], "
       "float64[::1])")
@numba.njit(cache=True)
def _first_outside_kernel(box, i, j, k, offsets, norms, out):
    nx, ny, n_rot = box.shape
    for p in range(i.shape[0]):
        out[p] = np.inf
        for o in range(offsets.shape[0]):
            x = i[p] + offsets[o, 0]
            y = j[p] + offsets[o, 1]
            if x < 0 or x >= nx or y < 0 or y >= ny or not box[x, y, (k[p] + offsets[o, 2]) % n_rot]:
                out[p] = norms[o]
                break


def _first_outside(box, i, j, k, offsets, norms=None) -> np.ndarray:
    """(n,) float: distance of the nearest offset (of `offsets`, nearest first; `norms` their
    lengths when known) that leaves the group from each pose, ``inf`` where none does."""
    out = np.empty(len(i))
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    if norms is None:
        norms = np.sqrt((offsets ** 2).sum(1).astype(np.float64))
    _first_outside_kernel(box, np.ascontiguousarray(i, dtype=np.int64),
                          np.ascontiguousarray(j, dtype=np.int64),
                          np.ascontiguousarray(k, dtype=np.int64), offsets,
                          np.ascontiguousarray(norms, dtype=np.float64), out)
    return out


def capped_margins(i: np.ndarray, j: np.ndarray, k: np.ndarray, n_rot: int,
                   cap: float) -> np.ndarray:
    """(n,) float: ``min(margin, cap)`` of every pose, by looking at the grid poses within
    `cap` of each (exact below `cap`); for a small `cap` far cheaper than `group_margins`."""
    box, i0, j0, k = _box(i, j, k, n_rot)
    return np.minimum(_first_outside(box, np.asarray(i, dtype=np.int64).reshape(-1) - i0,
                                     np.asarray(j, dtype=np.int64).reshape(-1) - j0, k,
                                     *_ball(float(cap))), cap)


def margins_of(i: np.ndarray, j: np.ndarray, k: np.ndarray, n_rot: int,
               rows: np.ndarray) -> np.ndarray:
    """(len(rows),) float: the exact margin of poses `rows` of the group ``(i, j, k)`` alone,
    searching ever larger balls around each (each ball's shell only: the poses left have
    every offset of the ball before inside the group)."""
    box, i0, j0, k = _box(i, j, k, n_rot)
    rows = np.asarray(rows, dtype=np.int64)
    # the rows' cells alone (the family: thousands of a group's hundreds of thousands)
    i = np.asarray(i, dtype=np.int64).reshape(-1)[rows] - i0
    j = np.asarray(j, dtype=np.int64).reshape(-1)[rows] - j0
    k = k[rows]
    out = np.full(len(rows), np.inf)
    radius, seen = 2.0, 0
    while np.isinf(out).any():
        todo = np.flatnonzero(np.isinf(out))
        offsets, norms = _ball(radius)    # nearest first: the last ball's come first
        out[todo] = _first_outside(box, i[todo], j[todo], k[todo], offsets[seen:],
                                   norms[seen:])
        seen = len(offsets)
        radius *= 2.0
    return out


def pose_margins(poses: np.ndarray, step_xy: float, step_deg: float) -> np.ndarray | None:
    """(n,) float: `group_margins` of a group given as poses ``(x, y, phi)``; None off grid."""
    idx = grid_indices(poses, step_xy, step_deg)
    if idx is None:
        return None
    return group_margins(*idx)
