"""Capsules and their signed distance field: evaluation, sampling on grids, meshing, voxels.

A capsule ``(ax, ay, az, bx, by, bz, r)`` (metres) is the set of points within ``r`` of the
segment ``ab`` (a sphere when ``a == b``); a shape is an ``(n, 7)`` array of capsules, their
union, or with a blend radius their smooth union. The synthetic humanoid (`mhvcsp.synth`) and
the generated BVH actors (`mhvcsp.bvh`) are made of them.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "transform_capsules",
    "capsule_distance",
    "capsule_sdf",
    "sdf_volume",
    "surface_mesh",
    "occupied_voxels",
]


def transform_capsules(caps: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Apply ``p -> R p + t`` to the end points of capsules ``(n, 7)``."""
    caps = np.asarray(caps, float)
    out = caps.copy()
    out[:, 0:3] = caps[:, 0:3] @ R.T + t
    out[:, 3:6] = caps[:, 3:6] @ R.T + t
    return out


def capsule_sdf(points: np.ndarray, caps: np.ndarray, *, blend: float = 0.0) -> np.ndarray:
    """Signed distance ``(m,)`` of points ``(m, 3)`` to the (smooth) union of capsules ``(n, 7)``.

    The slow obvious evaluation (every point against every capsule); `sdf_volume` is the fast
    one for grids.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    out = np.full(len(p), np.inf)
    for c in np.asarray(caps, float).reshape(-1, 7):
        d = capsule_distance(p[:, 0], p[:, 1], p[:, 2], c)
        out = _smin(out, d, blend) if blend > 0 else np.minimum(out, d)
    return out


def capsule_distance(px, py, pz, c) -> np.ndarray:
    """Signed distance of points ``(px, py, pz)`` (arrays of one broadcast shape, metres) to
    one capsule `c` ``(7,)``; an array of that shape."""
    ax, ay, az, bx, by, bz, rad = c
    bax, bay, baz = bx - ax, by - ay, bz - az
    pax, pay, paz = px - ax, py - ay, pz - az
    bb = bax * bax + bay * bay + baz * baz
    if bb < 1e-18:
        h = 0.0
    else:
        h = np.clip((pax * bax + pay * bay + paz * baz) / bb, 0.0, 1.0)
    dx, dy, dz = pax - h * bax, pay - h * bay, paz - h * baz
    return np.sqrt(dx * dx + dy * dy + dz * dz) - rad


def _smin(a, b, k):
    """Polynomial smooth minimum (blend radius `k`), exact min where ``|a - b| >= k``."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _bbox(caps: np.ndarray) -> np.ndarray:
    """(2, 3): the lowest and highest corner of the capsules' bounding box."""
    lo = np.minimum(caps[:, 0:3], caps[:, 3:6]) - caps[:, 6:7]
    hi = np.maximum(caps[:, 0:3], caps[:, 3:6]) + caps[:, 6:7]
    return np.stack([lo.min(axis=0), hi.max(axis=0)])


def sdf_volume(caps: np.ndarray, origin: np.ndarray, shape: tuple, spacing: float, *,
               blend: float = 0.0, band: float = 0.04) -> np.ndarray:
    """Signed distance sampled on a grid, exact within `band` of the surface.

    Sample ``(i, j, k)`` lies at ``origin + (i, j, k) * spacing`` (metres). Each capsule is
    evaluated only inside its own bounding box grown by `band`, so values are exact where
    they are below ``band - blend`` and clipped to `band` elsewhere, which is all marching
    cubes and inside tests need.

    Returns ``shape`` float32.
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    origin = np.asarray(origin, float)
    band = max(float(band), 2.0 * blend, 2.0 * spacing)
    vol = np.full(shape, np.inf, dtype=np.float32)
    shape_arr = np.asarray(shape)
    for c in caps:
        lo = np.minimum(c[0:3], c[3:6]) - c[6] - band
        hi = np.maximum(c[0:3], c[3:6]) + c[6] + band
        i0 = np.clip(np.floor((lo - origin) / spacing).astype(int), 0, shape_arr)
        i1 = np.clip(np.ceil((hi - origin) / spacing).astype(int) + 1, 0, shape_arr)
        if np.any(i1 <= i0):
            continue
        axes = [origin[d] + spacing * np.arange(i0[d], i1[d]) for d in range(3)]
        d = capsule_distance(axes[0][:, None, None], axes[1][None, :, None],
                              axes[2][None, None, :], c)
        sub = vol[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
        if blend > 0:
            sub[...] = _smin(sub, d, blend)
        else:
            np.minimum(sub, d, out=sub)
    np.minimum(vol, band, out=vol)
    return vol


def surface_mesh(caps: np.ndarray, spacing: float, *, blend: float = 0.0,
                 offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the zero level set by marching cubes.

    `offset` (3,) in [0, 1) shifts the sampling grid by a fraction of `spacing`, which changes
    the vertex count and topology of the result without moving the surface. A single capsule
    is meshed on a grid aligned with its own axis (then moved rigidly), which is much faster
    for long thin ones.

    Returns ``vertices (v, 3) float64`` (metres) and ``faces (f, 3) int64``, outward wound.
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    off = np.zeros(3) if offset is None else np.asarray(offset, float)
    if len(caps) == 1:
        a, b, rad = caps[0, 0:3], caps[0, 3:6], caps[0, 6]
        length = float(np.linalg.norm(b - a))
        canon = np.array([[0.0, 0.0, 0.0, length, 0.0, 0.0, rad]])
        verts, faces = _march(canon, spacing, 0.0, off)
        R = _frame_from_x((b - a) / length) if length > 1e-12 else np.eye(3)
        return verts @ R.T + a, faces
    return _march(caps, spacing, blend, off)


def _frame_from_x(d: np.ndarray) -> np.ndarray:
    """A rotation taking the x axis to unit vector `d`."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, d)
    y /= np.linalg.norm(y)
    z = np.cross(d, y)
    return np.stack([d, y, z], axis=1)


def _march(caps, spacing, blend, off):
    from skimage.measure import marching_cubes

    lo, hi = _bbox(caps)
    margin = 2 * spacing
    origin = (np.floor((lo - margin) / spacing) - off) * spacing
    shape = tuple((np.ceil((hi + margin - origin) / spacing) + 1).astype(int))
    vol = sdf_volume(caps, origin, shape, spacing, blend=blend)
    verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(spacing,) * 3,
                                        gradient_direction="descent", allow_degenerate=False)
    return verts.astype(np.float64) + origin, faces.astype(np.int64)


def occupied_voxels(caps: np.ndarray, pitch: float, *, blend: float = 0.0) -> np.ndarray:
    """Indices ``(m, 3) int64`` of the voxels of the world-aligned grid whose centres lie inside.

    Voxel ``(i, j, k)`` has centre ``((i, j, k) + 0.5) * pitch`` (docs/internals.md).
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    if len(caps) == 1:
        return _capsule_voxels(caps[0], pitch)
    lo, hi = _bbox(caps)
    i_lo = np.floor(lo / pitch).astype(np.int64) - 1
    i_hi = np.ceil(hi / pitch).astype(np.int64) + 1
    shape = tuple((i_hi - i_lo + 1).tolist())
    vol = sdf_volume(caps, (i_lo + 0.5) * pitch, shape, pitch, blend=blend)
    return np.argwhere(vol < 0) + i_lo


def _capsule_voxels(c: np.ndarray, pitch: float) -> np.ndarray:
    """Voxels inside one capsule: candidates around samples of its axis, tested exactly."""
    a, b, rad = c[0:3], c[3:6], c[6]
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * pitch))) + 1)
    samples = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    k = int(np.ceil(rad / pitch)) + 1
    cube = np.stack(np.meshgrid(*[np.arange(-k, k + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    base = np.floor(samples / pitch).astype(np.int64)
    cand = (base[:, None, :] + cube[None]).reshape(-1, 3)
    lo = cand.min(axis=0)
    span = cand.max(axis=0) - lo + 1
    flat = np.unique(np.ravel_multi_index((cand - lo).T, span))
    cand = np.stack(np.unravel_index(flat, span), axis=1) + lo
    centres = (cand + 0.5) * pitch
    inside = capsule_distance(centres[:, 0], centres[:, 1], centres[:, 2], c) < 0
    return cand[inside]
