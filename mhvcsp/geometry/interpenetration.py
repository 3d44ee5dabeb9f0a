"""How much of one rigidly placed actor lies inside another, at one frame (METHOD.md section 8).

Both tests sample the first actor by the centres of its voxels (`mhvcsp.volumes.voxel`, exact
solid voxelisation of that frame's mesh in its capture coordinates, pitch ``p``), map them by
the two frames' rigid transforms into the second actor's capture coordinates, and count those
inside the second actor; the overlap volume is ``count * p**3``:

- `voxel_overlap`: inside = the voxel of the second actor's own voxelisation that holds the
  mapped centre is occupied (nearest-cell resampling: an error of at most half a voxel at the
  surface, none inside);
- `ray_overlap`: inside = a ray along +z from the mapped centre crosses the second actor's mesh
  an odd number of times (Embree; unstructured, non-watertight meshes by parity).

Only the first actor's voxel runs whose column can reach the second actor's bounding box are
expanded, so frames far apart cost microseconds.
"""
from __future__ import annotations

import numpy as np

__all__ = ["mapping", "candidate_points", "voxel_overlap", "is_flat", "mhv_overlap", "ray_overlap",
           "parity_inside", "inside_runs"]


def mapping(transform_a, transform_b) -> np.ndarray:
    """(4, 4) float: ``T_b^-1 T_a``, from the first actor's capture coordinates to the second's."""
    return np.linalg.solve(np.asarray(transform_b, float), np.asarray(transform_a, float))


def candidate_points(runs_a: np.ndarray, pitch: float, to_b: np.ndarray,
                     lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """(n, 3) float: centres of the first actor's voxels (runs ``(r, 4)``) mapped by `to_b`
    ``(4, 4)`` that fall in the box ``[lo_b, hi_b]`` (metres, the second actor's coordinates)."""
    r, k0, k1 = _runs_near(runs_a, pitch, to_b, lo_b, hi_b)
    if len(r) == 0:
        return np.zeros((0, 3))
    R, t = to_b[:3, :3], to_b[:3, 3]
    n = k1 - k0 + 1
    row = np.repeat(np.arange(len(r)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + k0[row]
    ijk = np.c_[r[row, :2], k]
    p = (ijk + 0.5) * pitch
    out = p @ R.T + t
    inside = np.all((out >= lo_b) & (out <= hi_b), axis=1)
    return out[inside]


def _runs_near(runs_a, pitch: float, to_b, lo_b, hi_b) -> tuple:
    """``(runs (r, 4) int64, k0 (r,), k1 (r,))``: the runs whose mapped column can reach the
    box ``[lo_b, hi_b]``, each cut to the rows ``k0..k1`` that can (a voxel of margin)."""
    r = np.asarray(runs_a, dtype=np.int64).reshape(-1, 4)
    empty = np.zeros(0, np.int64)
    if len(r) == 0:
        return r, empty, empty
    R, t = to_b[:3, :3], to_b[:3, 3]
    col = (r[:, :2] + 0.5) * pitch
    xy = col @ R[:2, :2].T + t[:2]
    reach = 0.75 * pitch  # a column's mapped centre vs the box, with its voxels' half diagonal
    near = np.all((xy >= lo_b[:2] - reach) & (xy <= hi_b[:2] + reach), axis=1)
    z0 = (r[:, 2] + 0.5) * pitch + t[2]
    z1 = (r[:, 3] + 0.5) * pitch + t[2]
    near &= (z1 >= lo_b[2] - reach) & (z0 <= hi_b[2] + reach)
    r = r[near]
    if len(r) == 0:
        return r, empty, empty
    k0 = np.maximum(r[:, 2], np.floor((lo_b[2] - t[2]) / pitch - 1).astype(np.int64))
    k1 = np.minimum(r[:, 3], np.ceil((hi_b[2] - t[2]) / pitch + 1).astype(np.int64))
    keep = k1 >= k0
    return r[keep], k0[keep], k1[keep]


def _boxes_meet(lo_a, hi_a, pitch: float, to_b, lo_b, hi_b) -> bool:
    """Whether the voxel index box ``[lo_a, hi_a]`` mapped by `to_b` ``(4, 4)`` can meet the
    index box ``[lo_b, hi_b]`` (a voxel of margin)."""
    corners = np.array([[x, y, z] for x in (lo_a[0], hi_a[0] + 1) for y in (lo_a[1], hi_a[1] + 1)
                        for z in (lo_a[2], hi_a[2] + 1)], float) * pitch
    moved = corners @ to_b[:3, :3].T + to_b[:3, 3]
    lo = np.asarray(lo_b, float) * pitch - pitch
    hi = (np.asarray(hi_b, float) + 1) * pitch + pitch
    return bool(np.all(moved.max(0) >= lo) and np.all(moved.min(0) <= hi))


def _runs_box(runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(runs, dtype=np.int64).reshape(-1, 4)
    lo = np.array([r[:, 0].min(), r[:, 1].min(), r[:, 2].min()])
    hi = np.array([r[:, 0].max(), r[:, 1].max(), r[:, 3].max()])
    return lo, hi


def inside_runs(pts: np.ndarray, runs_b: np.ndarray, pitch: float) -> np.ndarray:
    """(n,) bool: the voxel holding each point (metres, the second actor's coordinates) is in
    one of the runs ``(r, 4)`` (sorted by ``(i, j, k0)``, as `mhvcsp.volumes.frames` keeps them)."""
    r = np.asarray(runs_b, dtype=np.int64).reshape(-1, 4)
    q = np.floor(np.asarray(pts, float) / pitch).astype(np.int64)
    if len(r) == 0 or len(q) == 0:
        return np.zeros(len(q), bool)
    lo = np.array([r[:, 0].min(), r[:, 1].min(), r[:, 2].min()])
    span_j = int(r[:, 1].max() - lo[1] + 1)
    span_k = int(r[:, 3].max() - lo[2] + 2)
    col_r = (r[:, 0] - lo[0]) * span_j + (r[:, 1] - lo[1])
    key_r = col_r * span_k + (r[:, 2] - lo[2])
    ok = (q[:, 0] >= lo[0]) & (q[:, 1] >= lo[1]) & (q[:, 1] - lo[1] < span_j) & (q[:, 2] >= lo[2]) \
        & (q[:, 2] - lo[2] < span_k)
    col_q = (q[:, 0] - lo[0]) * span_j + (q[:, 1] - lo[1])
    key_q = col_q * span_k + (q[:, 2] - lo[2])
    run = np.searchsorted(key_r, key_q, side="right") - 1
    run = np.maximum(run, 0)
    return ok & (col_r[run] == col_q) & (q[:, 2] >= r[run, 2]) & (q[:, 2] <= r[run, 3])


def voxel_overlap(runs_a: np.ndarray, transform_a, runs_b: np.ndarray, transform_b,
                  pitch: float) -> int:
    """Voxels of the first actor (runs ``(r, 4)`` int, capture coordinates) whose placed centre
    lies in an occupied voxel of the second (runs); transforms ``(4, 4)`` into the scene."""
    if len(runs_b) == 0 or len(runs_a) == 0:
        return 0
    lo_i, hi_i = _runs_box(runs_b)
    to_b = mapping(transform_a, transform_b)
    if not _boxes_meet(*_runs_box(runs_a), pitch, to_b, lo_i, hi_i):
        return 0
    if is_flat(to_b):
        return _flat_overlap(runs_a, pitch, to_b, lo_i * pitch, (hi_i + 1) * pitch, runs_b)
    pts = candidate_points(runs_a, pitch, to_b, lo_i * pitch, (hi_i + 1) * pitch)
    if len(pts) == 0:
        return 0
    return int(np.count_nonzero(inside_runs(pts, runs_b, pitch)))


def is_flat(to_b: np.ndarray) -> bool:
    """Whether a (4, 4) rigid mapping only turns about z and shifts (the edits of METHOD.md:
    z is never edited), exactly: then a voxel column maps onto a column."""
    r = to_b[:3, :3]
    return bool(r[2, 0] == 0.0 and r[2, 1] == 0.0 and r[0, 2] == 0.0 and r[1, 2] == 0.0
                and r[2, 2] == 1.0)


def _flat_overlap(runs_a, pitch: float, to_b, lo_b, hi_b, runs_b) -> int:
    """`voxel_overlap` under a flat mapping (`is_flat`), column by column: the culling of
    `candidate_points` per run, each run's column centre mapped by the same product (a
    voxel's x and y do not depend on its z: the z terms are exact zeros), then the voxels of
    each column counted against the second actor's runs (`overlapkernel.column_overlap`,
    z and cells as `candidate_points` and `inside_runs` compute them). The same count."""
    from .overlapkernel import column_overlap

    r, k0, k1 = _runs_near(runs_a, pitch, to_b, lo_b, hi_b)
    if len(r) == 0:
        return 0
    R, t = to_b[:3, :3], to_b[:3, 3]
    p = (np.c_[r[:, :2], k0] + 0.5) * pitch
    out = p @ R.T + t
    inside = np.all((out[:, :2] >= lo_b[:2]) & (out[:, :2] <= hi_b[:2]), axis=1)
    q = np.floor(out[inside, :2] / pitch).astype(np.int64)
    return int(column_overlap(np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1]),
                              k0[inside], k1[inside], float(t[2]), float(pitch),
                              float(lo_b[2]), float(hi_b[2]),
                              np.require(runs_b, np.int32, ['C', 'W'])))   # the declared type


def mhv_overlap(mhv_a, transform_a, mhv_b, transform_b) -> np.ndarray:
    """(tau,) int: per frame of a key segment, voxels of MHV `mhv_a` whose placed centre lies
    in a voxel of `mhv_b` occupied at the same frame (both MHVs in capture coordinates, one
    rigid transform each for the whole segment)."""
    from ..volumes.mhv import unpack_frames

    tau = mhv_a.tau
    if len(mhv_a) == 0 or len(mhv_b) == 0:
        return np.zeros(tau, np.int64)
    pitch = mhv_a.pitch
    lo_i, hi_i = mhv_b.bounds
    to_b = mapping(transform_a, transform_b)
    if not _boxes_meet(mhv_a.bounds[0], mhv_a.bounds[1], pitch, to_b, lo_i, hi_i):
        return np.zeros(tau, np.int64)
    ijk = np.asarray(mhv_a.ijk)
    # whole columns first (ijk is lexicographic, so a column's voxels are contiguous)
    new_col = np.ones(len(ijk), bool)
    new_col[1:] = (ijk[1:, 0] != ijk[:-1, 0]) | (ijk[1:, 1] != ijk[:-1, 1])
    first = np.flatnonzero(new_col)
    count = np.diff(np.r_[first, len(ijk)])
    xy = (ijk[first, :2] + 0.5) * pitch @ to_b[:2, :2].T + to_b[:2, 3]
    reach = 0.75 * pitch
    near = np.all((xy >= lo_i[:2] * pitch - reach) & (xy <= (hi_i[:2] + 1) * pitch + reach), axis=1)
    if not near.any():
        return np.zeros(tau, np.int64)
    f, c = first[near], count[near]
    rows = np.repeat(f - np.cumsum(c) + c, c) + np.arange(int(c.sum()))
    pts = (ijk[rows].astype(np.float64) + 0.5) * pitch @ to_b[:3, :3].T + to_b[:3, 3]
    q = np.floor(pts / pitch).astype(np.int64)
    ok = np.all((q >= lo_i) & (q <= hi_i), axis=1)
    ia = rows[ok]
    q = q[ok]
    if len(ia) == 0:
        return np.zeros(tau, np.int64)
    shape = hi_i - lo_i + 1
    kb = np.asarray(mhv_b.ijk, np.int64) - lo_i
    kb = (kb[:, 0] * shape[1] + kb[:, 1]) * shape[2] + kb[:, 2]  # sorted: ijk is lexicographic
    d = q - lo_i
    ka = (d[:, 0] * shape[1] + d[:, 1]) * shape[2] + d[:, 2]
    pos = np.minimum(np.searchsorted(kb, ka), len(kb) - 1)
    hit = kb[pos] == ka
    both = mhv_a.frames[ia[hit]] & mhv_b.frames[pos[hit]]
    return unpack_frames(both, tau).sum(axis=0).astype(np.int64)


def parity_inside(scene, points: np.ndarray, *, max_rounds: int = 64) -> np.ndarray:
    """(n,) bool: an odd number of crossings along +z from each point (`RayScene` of a mesh)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    count = np.zeros(len(pts), np.int64)
    active = np.arange(len(pts))
    origin = pts.copy()
    up = np.array([0.0, 0.0, 1.0])
    eps = 1e-5  # metres past each hit (Embree's float32 near a metre is ~1e-7)
    for _ in range(max_rounds):
        if len(active) == 0:
            break
        face, dist = scene.first_hit(origin[active], up)
        hit = face >= 0
        active = active[hit]
        count[active] += 1
        origin[active, 2] += dist[hit] + eps
    return (count % 2) == 1


def ray_overlap(runs_a: np.ndarray, transform_a, mesh_b, transform_b, pitch: float,
                scene=None) -> int:
    """Voxels of the first actor whose placed centre is inside the second actor's mesh by ray
    parity; `mesh_b` is ``(vertices (v, 3), faces (f, 3))`` in its capture coordinates (or give
    a prebuilt `mhvcsp.geometry.rays.RayScene` of it as `scene`)."""
    vertices = np.asarray(mesh_b[0], dtype=float)
    if len(vertices) == 0 or len(runs_a) == 0:
        return 0
    lo, hi = vertices.min(0), vertices.max(0)
    pts = candidate_points(runs_a, pitch, mapping(transform_a, transform_b), lo, hi)
    if len(pts) == 0:
        return 0
    if scene is None:
        from .rays import RayScene

        scene = RayScene((vertices, np.asarray(mesh_b[1])))
    return int(np.count_nonzero(parity_inside(scene, pts)))
