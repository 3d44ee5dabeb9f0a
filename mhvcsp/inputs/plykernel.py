"""The compiled decoder behind `mhvcsp.inputs.ply`: one pass over a binary little-endian
triangle PLY body, where numpy needs a strided copy and a check per array.

Kept apart from `mhvcsp.inputs.ply` so that importing the reader does not import numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["decode_triangles", "has_area", "transform_in_place"]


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
    vertices = np.empty((nv, 3), np.float64)
    faces = np.empty((nf, 3), np.int64)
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
                return vertices, faces, lo, hi, False
            vertices[v, d] = x
            if x < lo[d]:
                lo[d] = x
            if x > hi[d]:
                hi[d] = x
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
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        u0 = vertices[b, 0] - vertices[a, 0]
        u1 = vertices[b, 1] - vertices[a, 1]
        u2 = vertices[b, 2] - vertices[a, 2]
        w0 = vertices[c, 0] - vertices[a, 0]
        w1 = vertices[c, 1] - vertices[a, 1]
        w2 = vertices[c, 2] - vertices[a, 2]
        c0 = u1 * w2 - u2 * w1
        c1 = u2 * w0 - u0 * w2
        c2 = u0 * w1 - u1 * w0
        if np.sqrt(c0 * c0 + c1 * c1 + c2 * c2) > tol:
            return True
    return False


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
