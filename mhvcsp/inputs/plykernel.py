"""The compiled decoder behind `mhvcsp.inputs.ply`: one pass over a binary little-endian
triangle PLY body, where numpy needs a strided copy and a check per array.

Kept apart from `mhvcsp.inputs.ply` so that importing the reader does not import numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["decode_moments", "decode_triangles", "doubled_area", "has_area", "tet_sums",
           "tet_terms", "transform_in_place"]


@njit(cache=True, nogil=True, inline="always")
def _u32(buf, at):
    """The little-endian uint32 at byte `at` (as int64)."""
    return (np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8) | (np.int64(buf[at + 2]) << 16)
            | (np.int64(buf[at + 3]) << 24))


@njit(cache=True, nogil=True, inline="always")
def _count(buf, at, count):
    """The face's list count: ``|count|`` bytes, signed when ``count < 0``."""
    if count == 1:
        return np.int64(buf[at])
    if count == -1:
        n = np.int64(buf[at])
        return n - 256 if n >= 128 else n
    if count == 2 or count == -2:
        n = np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8)
        return n - 65536 if count < 0 and n >= 32768 else n
    n = _u32(buf, at)
    return n - (1 << 32) if count < 0 and n >= (1 << 31) else n


@njit(cache=True, nogil=True)
def _vertices(buf, start, nv, vstride, real):
    """``(vertices (nv, 3) float64, lo (3,), hi (3,), ok)`` of the PLY body's vertices
    (`decode_triangles`); not ok at the first vertex that is not finite. Not inlined: called
    once a body, compiled once for both decoders."""
    vertices = np.empty((nv, 3), np.float64)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    bits32 = np.empty(1, np.uint32)
    bits64 = np.empty(1, np.uint64)
    f32 = bits32.view(np.float32)
    f64 = bits64.view(np.float64)
    for v in range(nv):
        at = start + v * vstride
        for d in range(3):
            if real == 4:
                bits32[0] = np.uint32(_u32(buf, at + 4 * d))
                x = np.float64(f32[0])
            else:
                bits64[0] = np.uint64(_u32(buf, at + 8 * d)) | (
                    np.uint64(_u32(buf, at + 8 * d + 4)) << np.uint64(32))
                x = f64[0]
            if not np.isfinite(x):
                return vertices, lo, hi, False
            vertices[v, d] = x
            if x < lo[d]:
                lo[d] = x
            if x > hi[d]:
                hi[d] = x
    return vertices, lo, hi, True


@njit(cache=True, nogil=True, inline="always")
def doubled_area(vertices, a, b, c):
    """``|(b - a) x (c - a)|`` of vertices `a`, `b`, `c` (`has_area`'s arithmetic)."""
    u0 = vertices[b, 0] - vertices[a, 0]
    u1 = vertices[b, 1] - vertices[a, 1]
    u2 = vertices[b, 2] - vertices[a, 2]
    w0 = vertices[c, 0] - vertices[a, 0]
    w1 = vertices[c, 1] - vertices[a, 1]
    w2 = vertices[c, 2] - vertices[a, 2]
    c0 = u1 * w2 - u2 * w1
    c1 = u2 * w0 - u0 * w2
    c2 = u0 * w1 - u1 * w0
    return np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)


@njit(cache=True, nogil=True, inline="always")
def tet_terms(v, i, j, k, ox, oy, oz):
    """Of the tetrahedron (o, v[i], v[j], v[k]): six times its signed volume ``d``, ``d``
    times the corners' sum ``(3,)`` and the face's doubled area vector ``(3,)``, as the
    triangle sums of `mhvcsp.volumes.frames` add them (one arithmetic for every caller)."""
    ax, ay, az = v[i, 0] - ox, v[i, 1] - oy, v[i, 2] - oz
    bx, by, bz = v[j, 0] - ox, v[j, 1] - oy, v[j, 2] - oz
    cx, cy, cz = v[k, 0] - ox, v[k, 1] - oy, v[k, 2] - oz
    d = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    ux, uy, uz = bx - ax, by - ay, bz - az
    wx, wy, wz = cx - ax, cy - ay, cz - az
    return (d, (ax + bx + cx) * d, (ay + by + cy) * d, (az + bz + cz) * d,
            uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx)


@njit(cache=True, nogil=True, inline="always")
def tet_sums(vol, m0, m1, m2, a0, a1, a2):
    """``(volume, first moment (3,), area vector (3,))`` of the sums of `tet_terms`."""
    m = np.empty(3)
    m[0], m[1], m[2] = m0, m1, m2
    area = np.empty(3)
    area[0], area[1], area[2] = a0, a1, a2
    return vol / 6.0, m / 24.0, area / 2.0


@ahead("(Array(uint8, 1, 'C', True), int64, int64, int64, int64, int64, int64, int64, boolean)")
@njit(cache=True, nogil=True)
def decode_triangles(buf, start, nv, vstride, real, nf, fstride, count, index_signed):
    """``(vertices (nv, 3) float64, faces (nf, 3) int64, lo (3,), hi (3,), ok)`` of a PLY body.

    `buf` (uint8) holds the file; vertices start at byte `start`, `vstride` bytes apart, with
    ``x, y, z`` first as floats of `real` (4 or 8) bytes; then `nf` faces, `fstride` bytes
    apart, each a list count of ``|count|`` bytes (signed when ``count < 0``) and three
    indices of 4 bytes (signed when `index_signed`). `lo`, `hi` are the vertices' per-axis
    minimum and maximum. `ok` is False when a count is not 3, a vertex is not finite or an
    index is outside ``0..nv-1`` (the arrays are then incomplete).
    """
    faces = np.empty((nf, 3), np.int64)
    vertices, lo, hi, ok = _vertices(buf, start, nv, vstride, real)
    if not ok:
        return vertices, faces, lo, hi, False
    csize = abs(count)
    fbase = start + nv * vstride
    for f in range(nf):
        at = fbase + f * fstride
        if _count(buf, at, count) != 3:
            return vertices, faces, lo, hi, False
        for c in range(3):
            i = _u32(buf, at + csize + 4 * c)
            if index_signed and i >= (1 << 31):
                i -= 1 << 32
            if i < 0 or i >= nv:
                return vertices, faces, lo, hi, False
            faces[f, c] = i
    return vertices, faces, lo, hi, True


@ahead("(float64[:, ::1], int64[:, ::1], float64)")
@njit(cache=True, nogil=True)
def has_area(vertices, faces, tol):
    """Whether some face's doubled area ``|(b - a) x (c - a)|`` exceeds `tol` (the arithmetic
    of ``np.linalg.norm(np.cross(...), axis=1)``, bit for bit); faces in order, stops at the
    first."""
    for f in range(faces.shape[0]):
        if doubled_area(vertices, faces[f, 0], faces[f, 1], faces[f, 2]) > tol:
            return True
    return False


@ahead("(float64[:, ::1], float64[:, ::1])")
@njit(cache=True, nogil=True)
def transform_in_place(vertices, m):
    """``vertices = vertices @ m.T`` for a (3, 3) `m` with one non-zero per row (a scale and
    a change of axes, `mhvcsp.inputs.sequence.input_transform`): each coordinate is one
    product, as the matrix product gives it (the other terms are exact zeros; summed onto
    ``+0.0`` as the product does, so a zero coordinate is ``+0.0`` there too)."""
    for v in range(vertices.shape[0]):
        x, y, z = vertices[v, 0], vertices[v, 1], vertices[v, 2]
        for r in range(3):
            vertices[v, r] = 0.0 + m[r, 0] * x + m[r, 1] * y + m[r, 2] * z


@njit(cache=True, nogil=True, inline="always")
def _face(buf, at, csize, count, index_signed, nv):
    """The three vertex indices of the face at byte `at` and whether its count is 3 and they
    index ``0..nv-1`` (`decode_triangles`'s checks)."""
    i = _u32(buf, at + csize)
    j = _u32(buf, at + csize + 4)
    k = _u32(buf, at + csize + 8)
    if index_signed:
        i = i - (1 << 32) if i >= (1 << 31) else i
        j = j - (1 << 32) if j >= (1 << 31) else j
        k = k - (1 << 32) if k >= (1 << 31) else k
    good = (_count(buf, at, count) == 3 and 0 <= i < nv and 0 <= j < nv and 0 <= k < nv)
    return i, j, k, good


@ahead("(Array(uint8, 1, 'C', True), int64, int64, int64, int64, int64, int64, int64, boolean, "
       "float64[:, ::1], boolean, float64[:, ::1])")
@njit(cache=True, nogil=True)
def decode_moments(buf, start, nv, vstride, real, nf, fstride, count, index_signed, m,
                   identity, d):
    """`decode_triangles`, the reader's checks and the solid's moments of a PLY body in one
    call, no face array made: what `mhvcsp.volumes.frames` needs of a frame, bit for bit.

    The vertices are decoded as `decode_triangles` does, the faces' areas checked as
    `has_area` does (input units, tolerance ``1e-12 extent**2``), the vertices converted by
    `transform_in_place` with `m` unless `identity`; then, of the converted vertices, the
    box ``lo, hi (3,)``, the signed volume, first moment and area vector of the tetrahedra
    (box centre, a, b, c) exactly as `mhvcsp.volumes.frames._moments_kernel` sums them, and
    the ground extents along the directions `d` (``(n, 2)``, as ``_extents_kernel``).

    Returns ``(code, vol, moment (3,), area (3,), lo, hi, extents (n,))``: code 0, or 1 when
    `decode_triangles` would not be ok, 2 when no face has area (the caller's slow path says
    why).
    """
    z3 = np.zeros(3)
    h = d.shape[0] // 2
    ext = np.empty(2 * h)
    vertices, lo, hi, ok = _vertices(buf, start, nv, vstride, real)
    if not ok:
        return 1, 0.0, z3, z3, lo, hi, ext
    csize = abs(count)
    fbase = start + nv * vstride
    extent = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
    tol = 1e-12 * extent * extent
    area_found = False
    for f in range(nf):   # has_area, each face's count and indices checked before use
        at = fbase + f * fstride
        a, b, c, good = _face(buf, at, csize, count, index_signed, nv)
        if not good:
            return 1, 0.0, z3, z3, lo, hi, ext
        if doubled_area(vertices, a, b, c) > tol:
            area_found = True
            break
    if extent == 0.0 or not area_found:
        return 2, 0.0, z3, z3, lo, hi, ext
    if not identity:
        transform_in_place(vertices, m)
    blo = vertices[0].copy()
    bhi = vertices[0].copy()
    ehi = np.full(h, -np.inf)
    elo = np.full(h, np.inf)
    for i in range(nv):
        for c in range(3):
            blo[c] = min(blo[c], vertices[i, c])
            bhi[c] = max(bhi[c], vertices[i, c])
        x, y = vertices[i, 0], vertices[i, 1]
        for k in range(h):
            s = x * d[k, 0] + y * d[k, 1]
            ehi[k] = max(ehi[k], s)
            elo[k] = min(elo[k], s)
    for k in range(h):   # not ext[:h] = ehi: a slice copy compiles numba's shape check (~2 s)
        ext[k] = ehi[k]
        ext[h + k] = -elo[k]
    ox = 0.5 * (blo[0] + bhi[0])
    oy = 0.5 * (blo[1] + bhi[1])
    oz = 0.5 * (blo[2] + bhi[2])
    vol = m0 = m1 = m2 = a0 = a1 = a2 = 0.0
    for t in range(nf):
        i, j, k, good = _face(buf, fbase + t * fstride, csize, count, index_signed, nv)
        if not good:
            return 1, 0.0, z3, z3, lo, hi, ext
        dd, t0, t1, t2, s0, s1, s2 = tet_terms(vertices, i, j, k, ox, oy, oz)
        vol, m0, m1, m2 = vol + dd, m0 + t0, m1 + t1, m2 + t2
        a0, a1, a2 = a0 + s0, a1 + s1, a2 + s2
    vol, mom, area = tet_sums(vol, m0, m1, m2, a0, a1, a2)
    return 0, vol, mom, area, blo, bhi, ext
