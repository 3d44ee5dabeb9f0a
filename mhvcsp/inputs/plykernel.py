"""The compiled decoder behind `mhvcsp.inputs.ply`: one pass over a binary little-endian
triangle PLY body, where numpy needs a strided copy and a check per array.

Kept apart from `mhvcsp.inputs.ply` so that importing the reader does not import numba.
"""
from __future__ import annotations

import sys

import numpy as np
from llvmlite import ir as llvm_ir
from numba import njit, types
from numba.extending import intrinsic

from ..jit import ahead

__all__ = ["decode_body", "decode_moments", "decode_triangles", "doubled_area", "has_area",
           "tet_sums", "tet_terms", "transform_in_place"]


@intrinsic
def _u32(typingctx, buf, at):
    """The little-endian uint32 at byte `at` of the uint8 array `buf` (as int64): one
    unaligned load (byte-swapped on a big-endian machine), where the four bytes shifted and
    ORed compiled to four loads (the faces' decoding 3x slower). Not bounds-checked: the
    callers' layouts lie within the buffer (`mhvcsp.inputs.ply.body_layout`)."""
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        word = builder.bitcast(builder.gep(data, [args[1]]), llvm_ir.IntType(32).as_pointer())
        value = builder.load(word, align=1)
        if sys.byteorder == "big":
            value = builder.bswap(value)
        return builder.zext(value, llvm_ir.IntType(64))
    return types.int64(buf, types.int64), codegen


@intrinsic
def _float32_bits(typingctx, bits):
    """The float32 whose IEEE bits are the low 32 of int64 `bits`, as float64 (exact): the
    machine's own reinterpretation, where an array view of the bits compiles numba's view
    (about 0.5 s)."""
    def codegen(context, builder, signature, args):
        low = builder.trunc(args[0], llvm_ir.IntType(32))
        return builder.fpext(builder.bitcast(low, llvm_ir.FloatType()), llvm_ir.DoubleType())
    return types.float64(types.int64), codegen


@intrinsic
def _float64_bits(typingctx, bits):
    """The float64 whose IEEE bits are int64 `bits` (`_float32_bits` for doubles)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.DoubleType())
    return types.float64(types.int64), codegen


@njit(cache=True, nogil=True)
def _vertices(buf, start, nv, vstride, real):
    """``(vertices (nv, 3) float64, lo (3,), hi (3,), ok)`` of the PLY body's vertices
    (`decode_body`); not ok at the first vertex that is not finite."""
    vertices = np.empty((nv, 3), np.float64)
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = np.inf
        hi[d] = -np.inf
    for v in range(nv):
        at = start + v * vstride
        for d in range(3):
            if real == 4:
                x = _float32_bits(_u32(buf, at + 4 * d))
            else:
                x = _float64_bits(_u32(buf, at + 8 * d) | (_u32(buf, at + 8 * d + 4) << 32))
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
    m = np.empty(3)   # element by element: an array expression compiles numba's ufunc loop
    m[0], m[1], m[2] = m0 / 24.0, m1 / 24.0, m2 / 24.0
    area = np.empty(3)
    area[0], area[1], area[2] = a0 / 2.0, a1 / 2.0, a2 / 2.0
    return vol / 6.0, m, area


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




@ahead("(Array(uint8, 1, 'C', True), int64, int64, int64, int64, int64, int64, int64, boolean, "
       "int64[:, ::1], boolean, float64[:, ::1], boolean, float64[:, ::1])")
@njit(cache=True, nogil=True)
def decode_body(buf, start, nv, vstride, real, nf, fstride, count, index_signed, faces,
                moments, m, identity, d):
    """The one compiled decoder of a PLY body behind `decode_triangles` and `decode_moments`
    (one kernel compiled, not two).

    Decodes the vertices and checks the faces as `decode_triangles` does, writing their
    indices to ``faces (nf, 3)`` unless it is empty; with `moments` also checks the faces'
    areas as `has_area` does (input units, tolerance ``1e-12 extent**2``), converts the
    vertices with `m` (`transform_in_place`) unless `identity` and sums, of the converted
    vertices, the box, the tetrahedra (box centre, a, b, c) as
    `mhvcsp.volumes.frames._moments_kernel` does and the ground extents along the directions
    ``d (2h, 2)`` as ``_extents_kernel`` does, bit for bit.

    Returns ``(code, vertices (nv, 3), lo (3,), hi (3,), vol, moment (3,), area (3,),
    extents (2h,))``: code 0, 1 when a count is not 3, a vertex is not finite or an index is
    outside ``0..nv-1`` (the arrays are then incomplete), 2 (with `moments` only) when no
    face has area. `lo`, `hi` are the per-axis minimum and maximum of the vertices as read,
    with `moments` and code 0 of the converted ones; vol, moment, area and extents are
    zeros and undefined but with `moments` and code 0.
    """
    z3 = np.zeros(3)
    h = d.shape[0] // 2
    ext = np.empty(2 * h)
    vertices, lo, hi, ok = _vertices(buf, start, nv, vstride, real)
    if not ok:
        return 1, vertices, lo, hi, 0.0, z3, z3, ext
    csize = abs(count)
    fbase = start + nv * vstride
    keep = faces.shape[0] > 0
    extent = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
    tol = 1e-12 * extent * extent
    limit = min(nv, 1 << 31) if index_signed else nv   # a signed index of 2**31 or more is < 0
    blo = np.empty(3)   # written with the first face with area
    bhi = np.empty(3)
    ox = oy = oz = 0.0
    vol = m0 = m1 = m2 = a0 = a1 = a2 = 0.0
    area_found = not moments
    summing = False
    f = 0
    while f < nf:
        at = fbase + f * fstride
        good = buf[at] == 3   # the count is 3, signed or not: its low byte 3, the others 0
        for b in range(1, csize):
            good &= buf[at + b] == 0
        i = _u32(buf, at + csize)
        j = _u32(buf, at + csize + 4)
        k = _u32(buf, at + csize + 8)
        if not good or i >= limit or j >= limit or k >= limit:
            return 1, vertices, lo, hi, 0.0, z3, z3, ext
        if keep:
            faces[f, 0] = i
            faces[f, 1] = j
            faces[f, 2] = k
        if summing:
            dd, t0, t1, t2, s0, s1, s2 = tet_terms(vertices, i, j, k, ox, oy, oz)
            vol, m0, m1, m2 = vol + dd, m0 + t0, m1 + t1, m2 + t2
            a0, a1, a2 = a0 + s0, a1 + s1, a2 + s2
        elif not area_found and doubled_area(vertices, i, j, k) > tol and extent != 0.0:
            # the first face with area (in input units): convert, measure the box and the
            # extents, then sum the tetrahedra of every face from the first on
            area_found = summing = True
            if not identity:
                transform_in_place(vertices, m)
            _box_and_extents(vertices, d, blo, bhi, ext)
            ox = 0.5 * (blo[0] + bhi[0])
            oy = 0.5 * (blo[1] + bhi[1])
            oz = 0.5 * (blo[2] + bhi[2])
            f = 0
            continue
        f += 1
    if not moments:
        return 0, vertices, lo, hi, 0.0, z3, z3, ext
    if not summing:
        return 2, vertices, lo, hi, 0.0, z3, z3, ext
    vol, mom, area = tet_sums(vol, m0, m1, m2, a0, a1, a2)
    return 0, vertices, blo, bhi, vol, mom, area, ext


@njit(cache=True, nogil=True, inline="always")
def _box_and_extents(vertices, d, blo, bhi, ext):
    """The box ``blo, bhi (3,)`` of ``vertices (n >= 1, 3)`` and their ground extents
    ``ext (2h,)`` along the directions ``d (2h, 2)`` (the first half's max, then minus their
    min), written (`decode_body`)."""
    h = d.shape[0] // 2
    for c in range(3):
        blo[c] = bhi[c] = vertices[0, c]
    for k in range(h):
        ext[k] = -np.inf
        ext[h + k] = np.inf
    for i in range(vertices.shape[0]):
        for c in range(3):
            blo[c] = min(blo[c], vertices[i, c])
            bhi[c] = max(bhi[c], vertices[i, c])
        x, y = vertices[i, 0], vertices[i, 1]
        for k in range(h):
            s = x * d[k, 0] + y * d[k, 1]
            ext[k] = max(ext[k], s)
            ext[h + k] = min(ext[h + k], s)
    for k in range(h):
        ext[h + k] = -ext[h + k]


def decode_triangles(buf: np.ndarray, start: int, nv: int, vstride: int, real: int, nf: int,
                     fstride: int, count: int, index_signed: bool) -> tuple:
    """``(vertices (nv, 3) float64, faces (nf, 3) int64, lo (3,), hi (3,), ok)`` of a PLY body.

    `buf` (read-only uint8) holds the file; vertices start at byte `start`, `vstride` bytes
    apart, with ``x, y, z`` first as floats of `real` (4 or 8) bytes; then `nf` faces,
    `fstride` bytes apart, each a list count of ``|count|`` bytes (signed when ``count < 0``)
    and three indices of 4 bytes (signed when `index_signed`). `lo`, `hi` are the vertices'
    per-axis minimum and maximum. `ok` is False when a count is not 3, a vertex is not
    finite or an index is outside ``0..nv-1`` (the arrays are then incomplete). Compiled:
    `decode_body`.
    """
    faces = np.empty((nf, 3), np.int64)
    code, vertices, lo, hi, *_ = decode_body(buf, start, nv, vstride, real, nf, fstride, count,
                                             index_signed, faces, False, _NO_MATRIX, True,
                                             _NO_DIRECTIONS)
    return vertices, faces, lo, hi, code == 0


def decode_moments(buf: np.ndarray, start: int, nv: int, vstride: int, real: int, nf: int,
                   fstride: int, count: int, index_signed: bool, m: np.ndarray, identity: bool,
                   d: np.ndarray) -> tuple:
    """`decode_triangles`, the reader's checks and the solid's moments of a PLY body in one
    compiled pass (`decode_body`), no face array made: what `mhvcsp.volumes.frames` needs of
    a frame, bit for bit.

    The vertices are decoded as `decode_triangles` does, the faces' areas checked as
    `has_area` does (input units, tolerance ``1e-12 extent**2``), the vertices converted by
    `transform_in_place` with ``m (3, 3)`` unless `identity`; then, of the converted
    vertices, the box ``lo, hi (3,)``, the signed volume, first moment and area vector of the
    tetrahedra (box centre, a, b, c) exactly as `mhvcsp.volumes.frames._moments_kernel` sums
    them, and the ground extents along the directions `d` (``(n, 2)``, as
    ``_extents_kernel``).

    Returns ``(code, vol, moment (3,), area (3,), lo, hi, extents (n,))``: code 0, or 1 when
    `decode_triangles` would not be ok, 2 when no face has area (the caller's slow path says
    why).
    """
    code, _, lo, hi, vol, mom, area, ext = decode_body(
        buf, start, nv, vstride, real, nf, fstride, count, index_signed, _NO_FACES, True, m,
        identity, d)
    return code, vol, mom, area, lo, hi, ext


_NO_FACES = np.empty((0, 3), np.int64)   # never written: `decode_body` keeps no faces then
_NO_MATRIX = np.empty((3, 3))            # never read with `identity`
_NO_DIRECTIONS = np.empty((0, 2))
