"""Solid voxelisation of triangle meshes on the world-anchored grid (docs/internals.md).

Voxel ``(i, j, k)`` covers ``[i p, (i + 1) p) x [j p, (j + 1) p) x [k p, (k + 1) p)`` (metres)
and is *occupied* when its centre ``(index + 0.5) * p`` is inside the solid.

The fast path is an exact scan conversion (a numba kernel): every triangle is rasterised onto
the voxel columns whose centre line (parallel to z) it crosses, ties on shared edges and
vertices broken by simulation of simplicity so that a closed surface is crossed exactly once per
sheet. Crossings are sorted per column and the column is filled between them by the non-zero
winding rule, which unites overlapping components and self-intersections and is indifferent to
a globally flipped orientation. Exact duplicate faces are counted once.

3D video is not watertight. A line (of any of the three axes) is *suspect* when its crossings
are odd in number (a hole on it), when its winding does not return to zero, or when a crossing
has no orientation (a face duplicated with both orientations). The mesh is therefore
scan-converted along x and along y as well; when every line of all three scans is closed, the
z winding fill is the answer. (That is first tried cheaply: the x and y lines only sum their
crossing signs, and faces with the same three vertex positions are looked for by a hash; only
if a sum is not zero, such faces may exist or a z line is not closed are the three scans done
in full. A line is closed exactly when its signs sum to zero and none of its crossings is
merged, so the answer is the same bit for bit. That try is one compiled call,
`_closed_voxels`, from the vertices to the voxels.) Otherwise every voxel of a suspect z column, x row or y row is
decided by a vote of six half-lines (``+-x, +-y, +-z``): a closed line gives two votes from its
winding (or parity, when its orientation is inconsistent), a leaky line one vote per half-line
from the parity of the crossings on that side. Ties count as inside: holes remove crossings,
they do not add them. ``method="fast"`` looks for leaks along z only (a third of the work on
closed meshes, but blind to a hole that removes both crossings of a column, as on a side
wall); ``method="vote"`` votes every voxel of the bounding box.

Known limits: a line through two holes looks closed; a big hole's inside (a bowl) is outside,
as it should be; two overlapping components of ONE mesh with opposite orientations cancel in
their overlap (pass the parts as a list instead: each is voxelised alone).

No ray casting is done here; every ray query of the project goes through Embree
(`mhvcsp.geometry.rays`). Scan conversion is exact where a ray caster would need epsilons.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numba import njit

from ..errors import MeshError, ResourceError
from ..jit import ahead
from .lut import add_moments

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "voxelize",
    "voxelize_arrays",
    "voxelize_many",
    "column_crossings",
    "voxel_centers",
    "voxel_keys",
    "union_voxels",
    "union_moments",
    "index_bounds",
    "METHODS",
]

METHODS = ("auto", "fast", "vote")

# Crossings of one line closer than this (in voxel units) are compared for being duplicates.
_DUP_TOL = 1e-7
# Largest bounding box (in voxels) one mesh may span: 5 m x 5 m x 4 m at 10 mm.
_MAX_CELLS = 1e8
# `_raster3`'s summing arrays when it does not sum.
_NO_WIND = np.zeros(0, np.int64)
_NO_TOUCH = np.zeros(0, np.bool_)


# ---------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------


@njit(cache=True, nogil=True, inline="always")
def _canon_edge_sign(q0u, q0v, q1u, q1v, pu, pv):
    """Sign of orient2d(q0, q1, p) with p perturbed by (eps, eps^2); q0 < q1 lexicographically."""
    e = (q1u - q0u) * (pv - q0v) - (q1v - q0v) * (pu - q0u)
    if e > 0.0:
        return 1
    if e < 0.0:
        return -1
    d = q0v - q1v
    if d > 0.0:
        return 1
    if d < 0.0:
        return -1
    d = q1u - q0u
    if d > 0.0:
        return 1
    if d < 0.0:
        return -1
    return 0


@njit(cache=True, nogil=True)
def _edge_sign(au, av, bu, bv, pu, pv):
    """Orientation of p against the directed edge a->b, evaluated canonically (bitwise the
    same for the two triangles that share the edge, with opposite sign). The ends are swapped
    into order for one inlined copy of `_canon_edge_sign`: two copies (one per order) made
    half of `_raster3`'s compile time. A callee, typed once, not at `_inside`'s three sites
    in each of its callers (LLVM inlines it there)."""
    s = 1
    if not (au < bu or (au == bu and av < bv)):
        au, av, bu, bv = bu, bv, au, av
        s = -1
    return s * _canon_edge_sign(au, av, bu, bv, pu, pv)


@njit(cache=True, nogil=True, inline="always")
def _inside(Au, Av, Bu, Bv, Cu, Cv, pu, pv, orient):
    """Whether lattice point p is inside the projected triangle of orientation `orient`
    (each edge evaluated canonically, ties broken by simulation of simplicity)."""
    return (_edge_sign(Au, Av, Bu, Bv, pu, pv) == orient
            and _edge_sign(Bu, Bv, Cu, Cv, pu, pv) == orient
            and _edge_sign(Cu, Cv, Au, Av, pu, pv) == orient)


@njit(cache=True, nogil=True)
def _raster(G, faces, au, av, aw, i0, j0, nJ, Lout, Wout, Sout, Fout):
    """Rasterise every triangle onto the integer lattice of lines along axis `aw`.

    G is (nv, 3) vertex coordinates in voxel units (centres at integers). Each crossing's
    line, position along the line, sign (+1 entering an outward surface) and face index are
    written while they fit in the output arrays; returns the number of crossings (the caller
    retries with bigger arrays when it exceeds their length).
    """
    n = 0
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        Au = G[a, au]
        Bu = G[b, au]
        Cu = G[c, au]
        Av = G[a, av]
        Bv = G[b, av]
        Cv = G[c, av]
        umin, umax = _lines_of(Au, Bu, Cu)
        vmin, vmax = _lines_of(Av, Bv, Cv)
        n = _raster_face(f, Au, Av, G[a, aw], Bu, Bv, G[b, aw], Cu, Cv, G[c, aw],
                         umin, umax, vmin, vmax, i0, j0, nJ, Lout, Wout, Sout, Fout, n)
    return n


@njit(cache=True, nogil=True)
def _raster_face(f, Au, Av, Aw, Bu, Bv, Bw, Cu, Cv, Cw, umin, umax, vmin, vmax,
                 i0, j0, nJ, Lout, Wout, Sout, Fout, n):
    """`_raster`'s work for one triangle and one axis (the same arithmetic, bit for bit);
    ``umin..umax``, ``vmin..vmax`` are the lattice lines of its bounding box. Not inlined by
    numba: at `_raster3`'s five call sites of it and `_count_face` that made most of its
    compile time (about 3x)."""
    if umin > umax or vmin > vmax:
        return n
    d1u = Bu - Au
    d1v = Bv - Av
    d2u = Cu - Au
    d2v = Cv - Av
    nw = d1u * d2v - d1v * d2u
    if nw == 0.0:
        return n
    orient = 1 if nw > 0.0 else -1
    d1w = Bw - Aw
    d2w = Cw - Aw
    nu = d1v * d2w - d1w * d2v
    nv = d1w * d2u - d1u * d2w
    cap = Lout.shape[0]
    for i in range(umin, umax + 1):
        pu = float(i)
        for j in range(vmin, vmax + 1):
            pv = float(j)
            if not _inside(Au, Av, Bu, Bv, Cu, Cv, pu, pv, orient):
                continue
            if n < cap:
                Lout[n] = (i - i0) * nJ + (j - j0)
                Wout[n] = Aw - (nu * (pu - Au) + nv * (pv - Av)) / nw
                Sout[n] = -orient
                Fout[n] = f
            n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _lines_of(a, b, c):
    """The first and the last lattice line, ``ceil(min(.))`` and ``floor(max(.))``, that a
    triangle's coordinates ``a, b, c`` span on one axis (voxel units; empty when first > last)."""
    return int(np.ceil(min(a, b, c))), int(np.floor(max(a, b, c)))


@ahead("(float64[:, ::1], Array(int64, 2, 'C', True), int64, int64, int64, int64[::1], "
       "float64[::1], int8[::1], int64[::1], int64, int64, int64, int64[::1], float64[::1], "
       "int8[::1], int64[::1], int64, int64, int64, int64[::1], float64[::1], int8[::1], "
       "int64[::1], boolean, boolean, int64[::1], int64[::1], boolean[::1])")
@njit(cache=True, nogil=True)
def _raster3(G, faces, zi0, zj0, znJ, zL, zW, zS, zF, xi0, xj0, xnJ, xL, xW, xS, xF,
             yi0, yj0, ynJ, yL, yW, yS, yF, count_xy, paired, xwind, ywind, touched):
    """`_raster` along z, x and y in one pass over the triangles; the three counts.

    With `count_xy` the x and y scans are only summed (`_count_face` into `xwind`, `ywind`,
    `touched`; their buffers are not written, their counts are 0); with `paired`
    too, for a surface whose edges are paired (`_paired_edges`: every sum would be zero),
    not even summed: `touched` marks every face whose box spans an x or a y line (those
    the sums could have marked, and maybe more: `_maybe_duplicates` may then decline
    needlessly, never wrongly). Each face's lattice box is found from its coordinates, which
    the rasters read anyway, and the paired mode's mark is stored without a branch: per-vertex
    ``ceil`` and ``floor`` arrays and a test of the box first made the paired pass 25 % slower
    (most small triangles cross the lines of one axis or none, as good as at random)."""
    nz = np.int64(0)   # not the literal 0: `_raster_face` would compile for it too
    nx = np.int64(0)
    ny = np.int64(0)
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        Ax, Ay, Az = G[a, 0], G[a, 1], G[a, 2]
        Bx, By, Bz = G[b, 0], G[b, 1], G[b, 2]
        Cx, Cy, Cz = G[c, 0], G[c, 1], G[c, 2]
        x0, x1 = _lines_of(Ax, Bx, Cx)
        y0, y1 = _lines_of(Ay, By, Cy)
        z0, z1 = _lines_of(Az, Bz, Cz)
        hx = x0 <= x1
        hy = y0 <= y1
        hz = z0 <= z1
        if count_xy and paired:
            touched[f] = hz & (hx | hy)
        # each call only where its lines cross the box (the callee's own first test, made
        # here: most small triangles cross the lines of one axis or none)
        if hx & hy:
            nz = _raster_face(f, Ax, Ay, Az, Bx, By, Bz, Cx, Cy, Cz, x0, x1, y0, y1,
                              zi0, zj0, znJ, zL, zW, zS, zF, nz)
        if count_xy:
            if paired:
                continue
            if hy & hz:
                _count_face(f, Ay, Az, By, Bz, Cy, Cz, y0, y1, z0, z1, xi0, xj0, xnJ, xwind,
                            touched)
            if hz & hx:
                _count_face(f, Az, Ax, Bz, Bx, Cz, Cx, z0, z1, x0, x1, yi0, yj0, ynJ, ywind,
                            touched)
            continue
        nx = _raster_face(f, Ay, Az, Ax, By, Bz, Bx, Cy, Cz, Cx, y0, y1, z0, z1,
                          xi0, xj0, xnJ, xL, xW, xS, xF, nx)
        ny = _raster_face(f, Az, Ax, Ay, Bz, Bx, By, Cz, Cx, Cy, z0, z1, x0, x1,
                          yi0, yj0, ynJ, yL, yW, yS, yF, ny)
    return nz, nx, ny


@njit(cache=True, nogil=True)
def _count_face(f, Au, Av, Bu, Bv, Cu, Cv, umin, umax, vmin, vmax, i0, j0, nJ, wind, touched):
    """`_raster_face`'s inside tests, bit for bit, without the crossings: each line the
    triangle crosses gets the crossing's sign added to `wind`; marks the face in `touched`."""
    if umin > umax or vmin > vmax:
        return
    d1u = Bu - Au
    d1v = Bv - Av
    d2u = Cu - Au
    d2v = Cv - Av
    nw = d1u * d2v - d1v * d2u
    if nw == 0.0:
        return
    orient = 1 if nw > 0.0 else -1
    for i in range(umin, umax + 1):
        pu = float(i)
        for j in range(vmin, vmax + 1):
            pv = float(j)
            if not _inside(Au, Av, Bu, Bv, Cu, Cv, pu, pv, orient):
                continue
            wind[(i - i0) * nJ + (j - j0)] -= orient
            touched[f] = True


# Slots per vertex for its edges to higher vertices in `_paired_edges`'s first try (two per
# edge: one for each direction; the paper's body frames need up to 14).
_PAIR_SLOTS = 16


@njit(cache=True, nogil=True)
def _paired_edges(faces, nv):
    """Whether every edge of the triangles ``faces (nf, 3)`` (vertex indices ``0..nv-1``) is
    run as often from ``a`` to ``b`` as from ``b`` to ``a`` (a closed, consistently oriented
    surface by its indices: a 2-cycle).

    Then every lattice line's crossing signs sum to zero (`_count_face`'s winding sums, on
    any axis): the signed count of the triangles over a point is the degree of the cycle's
    projection there, zero for a cycle, and the tests are made canonically per edge
    (`_edge_sign`), so a point on a shared edge or vertex falls in exactly one of its
    triangles; equal indices are equal positions. About 0.5 ms for a 34k-triangle frame, where
    the x and y sums it saves cost 1.7 ms.

    The directed edges are bucketed by their lower vertex (`_pairs_in`), first into
    `_PAIR_SLOTS` slots per vertex (one pass over the faces), and when some vertex has more,
    into buckets of the exact sizes counted first (a counting sort: 0.7 ms).
    """
    nf = faces.shape[0]
    if nv >= 2**30 or 3 * nf >= 2**31 - 1:
        return False                    # the buckets' entries are int32
    start = np.empty(nv + 1, np.int64)
    if nv * _PAIR_SLOTS < 2**40:
        for v in range(nv + 1):
            start[v] = v * _PAIR_SLOTS
        got = _pairs_in(faces, start)
        if got >= 0:
            return got == 1
    start[:] = 0
    for f in range(nf):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        start[min(a, b) + 1] += 1
        start[min(b, c) + 1] += 1
        start[min(c, a) + 1] += 1
    for v in range(nv):
        start[v + 1] += start[v]
    return _pairs_in(faces, start) == 1


@njit(cache=True, nogil=True)
def _pairs_in(faces, start):
    """`_paired_edges` with the directed edges of lower vertex ``v`` in the slots
    ``start[v]..start[v + 1] - 1``: 1 when they are paired, 0 when not (or a face is
    degenerate), -1 when some vertex has more edges than slots. Each bucket's signs are
    summed per upper vertex in `total` (and cleared again); faces list nearby vertices
    together, so all of it stays in cache."""
    nv = start.shape[0] - 1
    used = np.zeros(nv, np.int64)
    other = np.empty(start[nv], np.int32)   # 2 x the upper vertex, + 1 when run downwards
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        if a == b or b == c or c == a:
            return 0                    # a degenerate edge: left to the scans
        for p, q in ((a, b), (b, c), (c, a)):
            if p < q:
                lo_ = p
                e = 2 * q
            else:
                lo_ = q
                e = 2 * p + 1
            slot = start[lo_] + used[lo_]
            if slot >= start[lo_ + 1]:
                return -1
            other[slot] = e
            used[lo_] += 1
    total = np.zeros(nv, np.int32)
    bad = 0
    for v in range(nv):
        # no branch on the (as good as random) directions: add, then OR in each sum once
        for q in range(start[v], start[v] + used[v]):
            e = other[q]
            total[e >> 1] += 1 - 2 * (e & 1)
        for q in range(start[v], start[v] + used[v]):
            u = other[q] >> 1
            bad |= total[u]
            total[u] = 0
    return 1 if bad == 0 else 0


@ahead("(float64[:, ::1], Array(int64, 2, 'C', True), boolean[::1])")
@njit(cache=True, nogil=True)
def _maybe_duplicates(G, faces, touched):
    """True when two of the `touched` faces may have the same three vertex positions (a
    hash of each face's coordinate set; a collision only answers True needlessly)."""
    nt = 0
    for f in range(faces.shape[0]):
        if touched[f]:
            nt += 1
    if nt < 2:
        return False
    size = 1
    while size < 2 * nt:
        size *= 2
    table = np.zeros(size, np.uint64)
    bits = G.view(np.uint64)
    vh = np.empty(G.shape[0], np.uint64)
    for v in range(G.shape[0]):
        x = np.uint64(0x9E3779B97F4A7C15)
        for d in range(3):
            x = (x ^ bits[v, d]) * np.uint64(0xBF58476D1CE4E5B9)
            x ^= x >> np.uint64(31)
        vh[v] = x
    for f in range(faces.shape[0]):
        if not touched[f]:
            continue
        # a sum: the same for any order of the three vertices
        h = vh[faces[f, 0]] + vh[faces[f, 1]] + vh[faces[f, 2]]
        if h == 0:
            h = np.uint64(1)
        slot = np.int64(h & np.uint64(size - 1))
        while table[slot] != 0:
            if table[slot] == h:
                return True
            slot = (slot + 1) & (size - 1)
        table[slot] = h
    return False


@ahead("(int64[::1], float64[::1], int8[::1], int64[::1], int64, int64)")
@njit(cache=True, nogil=True)
def _bucket(L, W, S, F, n, nlines):
    """Counting sort of the first `n` crossings by line: ``offsets (nlines + 1,)``, counts."""
    counts = np.zeros(nlines, np.int64)
    for q in range(n):
        counts[L[q]] += 1
    offsets = np.zeros(nlines + 1, np.int64)
    for line in range(nlines):
        offsets[line + 1] = offsets[line] + counts[line]
    W2 = np.empty(n, np.float64)
    S2 = np.empty(n, np.int8)
    F2 = np.empty(n, np.int64)
    fill = np.zeros(nlines, np.int64)
    for q in range(n):
        line = L[q]
        slot = offsets[line] + fill[line]
        fill[line] += 1
        W2[slot] = W[q]
        S2[slot] = S[q]
        F2[slot] = F[q]
    return offsets, counts, W2, S2, F2


@ahead("(float64[:, ::1],)", "(int32[:, ::1],)")
@njit(cache=True, nogil=True)
def _bounds(G):
    lo = G[0].copy()
    hi = G[0].copy()
    for v in range(1, G.shape[0]):
        for d in range(3):
            x = G[v, d]
            if x < lo[d]:
                lo[d] = x
            elif x > hi[d]:
                hi[d] = x
    return lo, hi


@njit(cache=True, nogil=True)
def _same_triangle(G, faces, f1, f2):
    for x in range(3):
        a = faces[f1, x]
        found = False
        for y in range(3):
            b = faces[f2, y]
            if G[a, 0] == G[b, 0] and G[a, 1] == G[b, 1] and G[a, 2] == G[b, 2]:
                found = True
                break
        if not found:
            return False
    return True


@ahead("(float64[:, ::1], Array(int64, 2, 'C', True), int64[::1], int64[::1], float64[::1], "
       "int8[::1], int64[::1], float64)")
@njit(cache=True, nogil=True)
def _finish_lines(G, faces, offsets, counts, W, S, F, tol):
    """Sort every line's crossings, merge exact duplicate faces, classify the line.

    Returns ``lens`` (crossings kept per line) and ``status`` per line: 0 closed and
    consistently oriented (winding returns to zero), 1 even but orientation inconsistent,
    2 odd (leaky).
    """
    nl = counts.shape[0]
    lens = np.zeros(nl, np.int64)
    status = np.zeros(nl, np.int8)
    for line in range(nl):
        st = offsets[line]
        n = counts[line]
        # insertion sort by position (lines hold a handful of crossings)
        for q in range(st + 1, st + n):
            w = W[q]
            s = S[q]
            fq = F[q]
            r = q - 1
            while r >= st and W[r] > w:
                W[r + 1] = W[r]
                S[r + 1] = S[r]
                F[r + 1] = F[r]
                r -= 1
            W[r + 1] = w
            S[r + 1] = s
            F[r + 1] = fq
        kept = 0
        for q in range(st, st + n):
            dup = False
            r = st + kept - 1
            while r >= st and W[q] - W[r] <= tol:
                if _same_triangle(G, faces, F[q], F[r]):
                    if S[r] != S[q]:
                        S[r] = 0
                    dup = True
                    break
                r -= 1
            if not dup:
                W[st + kept] = W[q]
                S[st + kept] = S[q]
                F[st + kept] = F[q]
                kept += 1
        lens[line] = kept
        if kept % 2 == 1:
            status[line] = 2
        else:
            wind = 0
            ok = True
            for q in range(st, st + kept):
                if S[q] == 0:
                    ok = False
                wind += S[q]
            if not ok or wind != 0:
                status[line] = 1
    return lens, status


@njit(cache=True, nogil=True)
def _line_votes(i0, j0, nI, nJ, offsets, lens, W, S, status, u, v, t):
    """Inside votes (0, 1 or 2) of the two half-lines through lattice point t of line (u, v)."""
    li = u - i0
    lj = v - j0
    if li < 0 or li >= nI or lj < 0 or lj >= nJ:
        return 0
    line = li * nJ + lj
    st = offsets[line]
    n = lens[line]
    below = 0
    wind = 0
    for q in range(st, st + n):
        if W[q] <= t:
            below += 1
            wind += S[q]
        else:
            break
    s = status[line]
    if s == 0:
        return 2 if wind != 0 else 0
    if s == 1:
        return 2 if below % 2 == 1 else 0
    return (below % 2) + ((n - below) % 2)


@njit(cache=True, nogil=True, inline="always")
def _wind_count(off, lens, W, S, line):
    """The voxels of z line `line` inside by its winding (a closed line)."""
    st = off[line]
    wind = 0
    cnt = 0
    for q in range(st, st + lens[line] - 1):
        wind += S[q]
        if wind != 0:
            ka = int(np.ceil(W[q]))
            kb = int(np.ceil(W[q + 1]))
            if kb > ka:
                cnt += kb - ka
    return cnt


@njit(cache=True, nogil=True, inline="always")
def _wind_write(off, lens, W, S, line, i, j, out, pos):
    """`_wind_count`'s voxels of line `line` (at ``i, j``) written into `out` from row `pos`;
    the next row."""
    st = off[line]
    wind = 0
    for q in range(st, st + lens[line] - 1):
        wind += S[q]
        if wind != 0:
            ka = int(np.ceil(W[q]))
            kb = int(np.ceil(W[q + 1]))
            for k in range(ka, kb):
                out[pos, 0] = i
                out[pos, 1] = j
                out[pos, 2] = k
                pos += 1
    return pos


@ahead("(int64, int64, int64, int64, int64[::1], int64[::1], float64[::1], int8[::1])")
@njit(cache=True, nogil=True)
def _wind_fill(i0, j0, nI, nJ, off, lens, W, S):
    """Occupied voxels, lexicographically sorted, of a z scan whose every line is closed: each
    line filled by its winding (`_assemble` without suspect lines, bit for bit)."""
    total = 0
    for line in range(nI * nJ):
        total += _wind_count(off, lens, W, S, line)
    out = np.empty((total, 3), np.int32)
    pos = 0
    for line in range(nI * nJ):
        li = line // nJ
        pos = _wind_write(off, lens, W, S, line, i0 + li, j0 + line - li * nJ, out, pos)
    return out


@njit(cache=True, nogil=True)
def _assemble(zi0, zj0, nI, nJ, zoff, zlen, zW, zS, zst,
              xi0, xj0, xnI, xnJ, xoff, xlen, xW, xS, xst,
              yi0, yj0, ynI, ynJ, yoff, ylen, yW, yS, yst,
              k_lo, k_hi, vote_line, with_xy):
    """Occupied voxels, lexicographically sorted: good columns by winding, the rest by vote
    (``method="fast"``; not compiled ahead: an edit voxelises with ``"auto"``)."""
    nl = nI * nJ
    nk = max(0, k_hi - k_lo + 1)
    per_line = np.zeros(nl, np.int64)
    nsus = 0
    for line in range(nl):
        if vote_line[line]:
            nsus += 1
    votes = np.zeros((nsus, nk), np.bool_)
    sid = 0
    for line in range(nl):
        if not vote_line[line]:
            per_line[line] = _wind_count(zoff, zlen, zW, zS, line)
            continue
        li = line // nJ
        lj = line - li * nJ
        i = zi0 + li
        j = zj0 + lj
        cnt = 0
        for kk in range(nk):
            k = k_lo + kk
            v = _line_votes(zi0, zj0, nI, nJ, zoff, zlen, zW, zS, zst, i, j, k)
            if with_xy:
                v += _line_votes(xi0, xj0, xnI, xnJ, xoff, xlen, xW, xS, xst, j, k, i)
                v += _line_votes(yi0, yj0, ynI, ynJ, yoff, ylen, yW, yS, yst, k, i, j)
                inside = v >= 3
            else:
                inside = v >= 1
            if inside:
                votes[sid, kk] = True
                cnt += 1
        per_line[line] = cnt
        sid += 1
    total = 0
    for line in range(nl):
        total += per_line[line]
    out = np.empty((total, 3), np.int32)
    pos = 0
    sid = 0
    for line in range(nl):
        li = line // nJ
        lj = line - li * nJ
        i = zi0 + li
        j = zj0 + lj
        if not vote_line[line]:
            pos = _wind_write(zoff, zlen, zW, zS, line, i, j, out, pos)
            continue
        for kk in range(nk):
            if votes[sid, kk]:
                out[pos, 0] = i
                out[pos, 1] = j
                out[pos, 2] = k_lo + kk
                pos += 1
        sid += 1
    return out


@ahead("(int64, int64, int64, int64, int64[::1], int64[::1], float64[::1], int8[::1], int8[::1], "
       "int64, int64, int64, int64, int64[::1], int64[::1], float64[::1], int8[::1], int8[::1], "
       "int64, int64, int64, int64, int64[::1], int64[::1], float64[::1], int8[::1], int8[::1], "
       "int64, int64, boolean)")
@njit(cache=True, nogil=True)
def _assemble_dense(zi0, zj0, nI, nJ, zoff, zlen, zW, zS, zst,
                    xi0, xj0, xnI, xnJ, xoff, xlen, xW, xS, xst,
                    yi0, yj0, ynI, ynJ, yoff, ylen, yW, yS, yst,
                    k_lo, k_hi, vote_all):
    """Occupied voxels on a dense box: closed z columns by winding, then every voxel on a
    suspect line of any of the three scans (or every voxel, `vote_all`) by the six-way vote.

    The three scans span the same lattice (``zi0, zj0, k_lo`` are their first lines)."""
    nK = max(0, k_hi - k_lo + 1)
    # flat (nI, nJ, nK) flags, cell ``(li * nJ + lj) * nK + kk`` (fewer index computations
    # for numba to type and lower than 3D arrays)
    occ = np.zeros(nI * nJ * nK, np.bool_)
    mark = np.zeros(nI * nJ * nK, np.bool_)
    for line in range(nI * nJ):
        if vote_all or zst[line] != 0:
            for kk in range(nK):
                mark[line * nK + kk] = True
            continue
        st = zoff[line]
        wind = 0
        for q in range(st, st + zlen[line] - 1):
            wind += zS[q]
            if wind != 0:
                ka = max(int(np.ceil(zW[q])), k_lo)
                kb = min(int(np.ceil(zW[q + 1])), k_hi + 1)
                for k in range(ka, kb):
                    occ[line * nK + k - k_lo] = True
    for line in range(xnI * xnJ):  # rows along x, lattice (j, k)
        if xst[line] != 0:
            lj = line // xnJ
            kk = line - lj * xnJ
            for li in range(nI):
                mark[(li * nJ + lj) * nK + kk] = True
    for line in range(ynI * ynJ):  # rows along y, lattice (k, i)
        if yst[line] != 0:
            kk = line // ynJ
            li = line - kk * ynJ
            for lj in range(nJ):
                mark[(li * nJ + lj) * nK + kk] = True
    total = 0
    for li in range(nI):
        i = zi0 + li
        for lj in range(nJ):
            j = zj0 + lj
            for kk in range(nK):
                cell = (li * nJ + lj) * nK + kk
                if mark[cell]:
                    k = k_lo + kk
                    v = _line_votes(zi0, zj0, nI, nJ, zoff, zlen, zW, zS, zst, i, j, k)
                    v += _line_votes(xi0, xj0, xnI, xnJ, xoff, xlen, xW, xS, xst, j, k, i)
                    v += _line_votes(yi0, yj0, ynI, ynJ, yoff, ylen, yW, yS, yst, k, i, j)
                    occ[cell] = v >= 3
                if occ[cell]:
                    total += 1
    out = np.empty((total, 3), np.int32)
    pos = 0
    for cell in range(nI * nJ * nK):
        if occ[cell]:
            line = cell // nK
            li = line // nJ
            out[pos, 0] = zi0 + li
            out[pos, 1] = zj0 + line - li * nJ
            out[pos, 2] = k_lo + cell - line * nK
            pos += 1
    return out


@ahead("(int32[:, ::1],)")
@njit(cache=True, nogil=True)
def voxel_bounds(vox):
    """Inclusive (lo, hi) (3,) int64 of voxel indices (m, 3) int32, m >= 1."""
    lo, hi = _bounds(vox)
    return lo.astype(np.int64), hi.astype(np.int64)


_AXES = {"z": (0, 1, 2), "x": (1, 2, 0), "y": (2, 0, 1)}


def _scan(G: np.ndarray, faces: np.ndarray, along: str, lo: np.ndarray, hi: np.ndarray):
    au, av, aw = _AXES[along]
    i0, j0 = int(np.ceil(lo[au])), int(np.ceil(lo[av]))
    nI = max(0, int(np.floor(hi[au])) - i0 + 1)
    nJ = max(0, int(np.floor(hi[av])) - j0 + 1)
    cap = 4 * nI * nJ + 1024
    while True:
        L = np.empty(cap, np.int64)
        W = np.empty(cap, np.float64)
        S = np.empty(cap, np.int8)
        F = np.empty(cap, np.int64)
        n = _raster(G, faces, au, av, aw, i0, j0, nJ, L, W, S, F)
        if n <= cap:
            break
        cap = n
    offsets, counts, W, S, F = _bucket(L, W, S, F, n, nI * nJ)
    lens, status = _finish_lines(G, faces, offsets, counts, W, S, F, _DUP_TOL)
    return i0, j0, nI, nJ, offsets, lens, W, S, status


def _lattice(along: str, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int, int, int]:
    au, av, _ = _AXES[along]
    return _lattice_of(lo, hi, au, av)


def _scan3(G: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``_scan`` along z, x and y (in that order), the triangles read once."""
    grids = [_lattice(a, lo, hi) for a in "zxy"]
    caps = [4 * nI * nJ + 1024 for _, _, nI, nJ in grids]
    while True:
        bufs = [(np.empty(c, np.int64), np.empty(c, np.float64), np.empty(c, np.int8),
                 np.empty(c, np.int64)) for c in caps]
        args = []
        for (i0, j0, _, nJ), buf in zip(grids, bufs):
            args += [i0, j0, nJ, *buf]
        counts = _raster3(G, faces, *args, False, False, _NO_WIND, _NO_WIND, _NO_TOUCH)
        if all(n <= c for n, c in zip(counts, caps)):
            break
        caps = [max(n, c) for n, c in zip(counts, caps)]
    out = []
    for (i0, j0, nI, nJ), (L, W, S, F), n in zip(grids, bufs, counts):
        offsets, cnt, W2, S2, F2 = _bucket(L, W, S, F, n, nI * nJ)
        lens, status = _finish_lines(G, faces, offsets, cnt, W2, S2, F2, _DUP_TOL)
        out.append((i0, j0, nI, nJ, offsets, lens, W2, S2, status))
    return out


@ahead("(Array(float64, 2, 'C', True), Array(int64, 2, 'C', True), float64, float64)")
@njit(cache=True, nogil=True)
def _closed_voxels(V, faces, scale, max_cells):
    """`voxelize_arrays`'s ``method="auto"`` for a closed mesh in one compiled call: the grid
    vertices (``V * scale - 0.5``, as `_grid_vertices`), `_bounds`, the checks, the z scan
    (as `_scan`) and `_wind_fill` of it when every line of all three scans is closed.

    The x and y lines are only summed: a line's status is 0 exactly when its crossing signs
    sum to zero and none of its crossings is merged with another, and crossings are merged
    only between faces with the same three vertex positions; so when every x and y sum is
    zero and no two faces crossing such lines may be the same, `_scan3` would find every x
    and y line closed, and the z winding fill is the three scans' answer.

    Returns ``(code, voxels)``: code 0 with the voxels (as `voxelize_arrays`
    gives them); 1 when the input is bad (a non-finite vertex, a face index outside
    ``0..nv-1``, more than `max_cells` cells: the caller's checks raise); 2 when some line
    is not closed or faces may be duplicated (the caller scans the three axes).
    """
    nv = V.shape[0]
    G = np.empty((nv, 3), np.float64)
    none = np.zeros((0, 3), np.int32)
    for q in range(nv):
        for d in range(3):
            x = V[q, d]
            if not math.isfinite(x):
                return 1, none
            G[q, d] = x * scale - 0.5
    for f in range(faces.shape[0]):
        for c in range(3):
            if faces[f, c] < 0 or faces[f, c] >= nv:
                return 1, none
    lo, hi = _bounds(G)
    cells = 1.0
    for d in range(3):
        cells *= np.floor(hi[d]) - np.ceil(lo[d]) + 1
    if cells > max_cells:
        return 1, none
    x_, y_, z_ = np.int64(0), np.int64(1), np.int64(2)   # not literals: one compile
    zi0, zj0, znI, znJ = _lattice_of(lo, hi, x_, y_)
    xi0, xj0, xnI, xnJ = _lattice_of(lo, hi, y_, z_)
    yi0, yj0, ynI, ynJ = _lattice_of(lo, hi, z_, x_)
    cap = 4 * znI * znJ + 1024
    xwind = np.zeros(xnI * xnJ, np.int64)
    ywind = np.zeros(ynI * ynJ, np.int64)
    touched = np.zeros(faces.shape[0], np.bool_)
    eL = np.empty(0, np.int64)
    eW = np.empty(0, np.float64)
    eS = np.empty(0, np.int8)
    sums = nv >= 0   # True, typed as `_raster3`'s declared boolean (not a literal: one compile)
    # paired edges: every x and y sum is zero (`_paired_edges`), only the z lines are needed
    paired = _paired_edges(faces, nv)
    while True:
        L = np.empty(cap, np.int64)
        W = np.empty(cap, np.float64)
        S = np.empty(cap, np.int8)
        F = np.empty(cap, np.int64)
        n = _raster3(G, faces, zi0, zj0, znJ, L, W, S, F, xi0, xj0, xnJ, eL, eW, eS, eL,
                     yi0, yj0, ynJ, eL, eW, eS, eL, sums, paired, xwind, ywind, touched)[0]
        if n <= cap:
            break
        cap = n
        for w in (xwind, ywind):
            for line in range(w.shape[0]):
                w[line] = 0
    for w in (xwind, ywind):
        for line in range(w.shape[0]):
            if w[line] != 0:
                return 2, none
    offsets, counts, W, S, F = _bucket(L, W, S, F, n, znI * znJ)
    lens, status = _finish_lines(G, faces, offsets, counts, W, S, F, _DUP_TOL)
    for line in range(status.shape[0]):
        if status[line] != 0:
            return 2, none
    if _maybe_duplicates(G, faces, touched):
        return 2, none
    return 0, _wind_fill(zi0, zj0, znI, znJ, offsets, lens, W, S)


@ahead("(float64[::1], float64[::1], int64, int64)")
@njit(cache=True, nogil=True)
def _lattice_of(lo, hi, au, av):
    """`_lattice` of the lines along the third axis, lattice axes `au`, `av`."""
    i0 = int(np.ceil(lo[au]))
    j0 = int(np.ceil(lo[av]))
    nI = max(0, int(np.floor(hi[au])) - i0 + 1)
    nJ = max(0, int(np.floor(hi[av])) - j0 + 1)
    return i0, j0, nI, nJ


def _empty_scan():
    e = np.zeros(1, np.int64)
    return (0, 0, 0, 0, e, np.zeros(0, np.int64), np.zeros(0, np.float64),
            np.zeros(0, np.int8), np.zeros(0, np.int8))


def _grid_vertices(vertices: np.ndarray, pitch: float) -> np.ndarray:
    return np.ascontiguousarray(vertices, dtype=np.float64) * (1.0 / pitch) - 0.5


def _check_pitch(pitch: float) -> float:
    p = float(pitch)
    if not np.isfinite(p) or p <= 0.0:
        raise MeshError(f"voxel pitch must be a positive number of metres, got {pitch!r}; "
                        "set [grid] voxel in the edit script (e.g. 0.010)")
    return p


def voxelize_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    pitch: float,
    *,
    method: str = "auto",
    name: str = "mesh",
) -> np.ndarray:
    """Solid occupancy of a triangle soup given as arrays.

    Parameters
    ----------
    vertices : (nv, 3) float, metres
    faces : (nf, 3) int
        Vertex indices of each triangle; orientation may be inconsistent.
    pitch : float
        Voxel edge length, metres.
    method : {"auto", "fast", "vote"}
        ``"auto"``: scans along z, x and y; winding fill of the closed z columns, six-way vote
        on every suspect line. ``"fast"``: leaks looked for along z only. ``"vote"``: six-way
        vote for every voxel of the bounding box (slowest). All three agree on closed meshes.
    name : str
        What the mesh is (``"A/body frame 12"``), for error messages.

    Returns
    -------
    (m, 3) int32
        Indices of the voxels whose centre lies inside, sorted lexicographically, unique.
    """
    p = _check_pitch(pitch)
    if method not in METHODS:
        raise ValueError(f"unknown voxelisation method {method!r}; use one of {METHODS}")
    V = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    Fc = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3), dtype=np.int64)
    V, Fc = _read_only(V), _read_only(Fc)   # the kernels' declared types, whatever the caller's
    if len(Fc) == 0 or len(V) == 0:
        return np.zeros((0, 3), np.int32)
    if method == "auto":   # a closed mesh in one call; bad input is told below
        code, out = _closed_voxels(V, Fc, 1.0 / p, _MAX_CELLS)
        if code == 0:
            return out
    if not np.isfinite(V).all():
        raise MeshError(f"{name}: vertices contain NaN or infinity; repair or drop the frame")
    if Fc.min() < 0 or Fc.max() >= len(V):
        raise MeshError(f"{name}: face indices outside 0..{len(V) - 1}; the mesh is corrupt")
    G = _grid_vertices(V, p)
    lo, hi = _bounds(G)
    cells = float(np.prod(np.floor(hi) - np.ceil(lo) + 1))
    if cells > _MAX_CELLS:
        raise ResourceError(
            f"{name}: its bounding box {np.round((hi - lo) * p, 3).tolist()} m holds "
            f"{cells:.3g} voxels of {p:g} m (limit {_MAX_CELLS:.3g}); remove stray vertices "
            "far from the actor or use a coarser [grid] voxel"
        )
    k_lo = int(np.ceil(lo[2]))
    k_hi = int(np.floor(hi[2]))
    if method == "fast":
        z = _scan(G, Fc, "z", lo, hi)
        vote_line = z[8] != 0
        suspect = bool(vote_line.any())
        x = y = _empty_scan()
        if suspect:
            x = _scan(G, Fc, "x", lo, hi)
            y = _scan(G, Fc, "y", lo, hi)
        return _assemble(*z, *x, *y, k_lo, k_hi, vote_line, suspect)
    z, x, y = _scan3(G, Fc, lo, hi)
    if method == "vote" or z[8].any() or x[8].any() or y[8].any():
        return _assemble_dense(*z, *x, *y, k_lo, k_hi, method == "vote")
    return _wind_fill(*z[:8])


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of `a` (the caller's array keeps its flags)."""
    v = a.view()
    v.flags.writeable = False
    return v


def _as_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if isinstance(mesh, trimesh.Trimesh):
        return mesh.vertices.view(np.ndarray), mesh.faces.view(np.ndarray)
    raise TypeError(
        f"voxelize expects a trimesh.Trimesh or a list of them, got {type(mesh).__name__}"
    )


def union_voxels(parts: Sequence[np.ndarray]) -> np.ndarray:
    """(m, 3) int32: sorted union of several sorted or unsorted voxel index arrays."""
    parts = [np.asarray(a, dtype=np.int32).reshape(-1, 3) for a in parts]
    parts = [a for a in parts if len(a)]
    if not parts:
        return np.zeros((0, 3), np.int32)
    if len(parts) == 1:
        return parts[0]
    allv = np.concatenate(parts).astype(np.int64)
    lo = np.array([allv[:, d].min() for d in range(3)])
    shape = np.array([allv[:, d].max() for d in range(3)]) - lo + 1
    keys = voxel_keys(allv, lo, shape)
    cells = int(np.prod(shape))
    if cells <= 1 << 26:
        # dense flags of the bounding box: flatnonzero is sorted and unique, without a sort
        flags = np.zeros(cells, dtype=bool)
        flags[keys] = True
        keys = np.flatnonzero(flags)
    else:
        keys = np.unique(keys)
    k = keys % shape[2]
    d = keys // shape[2]
    out = np.stack([d // shape[1] + lo[0], d % shape[1] + lo[1], k + lo[2]], axis=1)
    return out.astype(np.int32)


def index_bounds(parts: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """Inclusive ``(lo, hi)`` (3,) int64 over voxel index arrays ``(m, 3)`` int32; None when
    all are empty."""
    box = [voxel_bounds(a) for a in parts if len(a)]
    if not box:
        return None
    return (np.min([b[0] for b in box], axis=0), np.max([b[1] for b in box], axis=0))


def union_moments(parts: Sequence[np.ndarray]) -> tuple[int, np.ndarray]:
    """``(n, sums (3,) int64)``: the size of the union of voxel index arrays ``(m, 3)`` and
    the sum of its indices (duplicates count once), exactly ``len(u), u.sum(axis=0)`` of
    ``u = union_voxels(parts)`` for duplicate-free parts (as `voxelize` gives), without
    building or sorting the union."""
    parts = [np.ascontiguousarray(np.asarray(a).reshape(-1, 3), dtype=np.int32) for a in parts]
    box = index_bounds(parts)
    if box is None:
        return 0, np.zeros(3, np.int64)
    lo, hi = box
    shape = hi - lo + 1
    cells = int(np.prod(shape))
    if cells > 1 << 26:
        u = union_voxels(parts)
        return len(u), u.sum(axis=0, dtype=np.int64)
    flags = np.zeros(cells, np.bool_)
    total, sums = 0, np.zeros(3, np.int64)
    for a in parts:
        n, si, sj, sk = add_moments(flags, a, lo, shape)
        total += n
        sums += np.array([si, sj, sk], np.int64)
    return total, sums


def voxelize(
    mesh: trimesh.Trimesh | Sequence[trimesh.Trimesh],
    pitch: float,
    *,
    method: str = "auto",
    name: str = "mesh",
) -> np.ndarray:
    """Indices of the voxels whose centre is inside the solid bounded by `mesh`.

    Parameters
    ----------
    mesh : trimesh.Trimesh, or a list of them
        Metres, z up. A list is voxelised as the union of its members (the parts of an
        actor): each is voxelised alone and the results united, so overlapping parts count
        once whatever their orientation. Within one mesh, overlapping components and
        self-intersections are united by the winding rule when consistently oriented;
        holes, flipped orientation and exact duplicate faces are handled (module doc).
    pitch : float
        Voxel edge length, metres.
    method : {"auto", "fast", "vote"}
        See `voxelize_arrays`.

    Returns
    -------
    (m, 3) int32
        Sorted, unique voxel indices on the world-anchored grid; the volume is ``m * pitch**3``.
    """
    if isinstance(mesh, (list, tuple)):
        return union_voxels([voxelize(m, pitch, method=method, name=name) for m in mesh])
    V, F = _as_arrays(mesh)
    return voxelize_arrays(V, F, pitch, method=method, name=name)


def voxelize_many(
    meshes: Sequence[trimesh.Trimesh],
    pitch: float,
    *,
    method: str = "auto",
    workers: int = 1,
) -> list[np.ndarray]:
    """`voxelize` every mesh; ``workers > 1`` uses threads (the kernels release the GIL).

    The result is the same list, in order, whatever `workers` is.
    """
    if workers <= 1 or len(meshes) < 2:
        return [voxelize(m, pitch, method=method) for m in meshes]
    with ThreadPoolExecutor(max_workers=int(workers)) as pool:
        return list(pool.map(lambda m: voxelize(m, pitch, method=method), meshes))


def column_crossings(
    mesh: trimesh.Trimesh, pitch: float, *, along: str = "z"
) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    """Crossings of the mesh with every voxel-centre line along `along` (for inspection).

    Returns ``{(u, v): (positions (c,) float metres along the axis, signs (c,) int8)}`` for
    every line with at least one crossing, where ``(u, v)`` are the line's voxel indices on
    the other two axes in cyclic order (``z``: (i, j); ``x``: (j, k); ``y``: (k, i)). Sign
    ``+1`` means entering an outward-oriented surface, ``0`` a face duplicated with both
    orientations. Duplicate faces are already merged.
    """
    if along not in _AXES:
        raise ValueError(f"along must be 'x', 'y' or 'z', got {along!r}")
    p = _check_pitch(pitch)
    V, F = _as_arrays(mesh)
    if len(F) == 0:
        return {}
    G = _grid_vertices(V, p)
    lo, hi = _bounds(G)
    i0, j0, nI, nJ, offsets, lens, W, S, _ = _scan(G, np.ascontiguousarray(F, np.int64), along,
                                                   lo, hi)
    out = {}
    for line in np.flatnonzero(lens):
        st, n = offsets[line], lens[line]
        u, v = divmod(int(line), nJ)
        out[(i0 + u, j0 + v)] = ((W[st:st + n] + 0.5) * p, S[st:st + n].copy())
    return out


def voxel_centers(ijk: np.ndarray, pitch: float) -> np.ndarray:
    """(m, 3) float, metres: centres ``(index + 0.5) * pitch`` of voxel indices ``(m, 3)``."""
    return (np.asarray(ijk, dtype=np.float64) + 0.5) * float(pitch)


def voxel_keys(ijk: np.ndarray, lo: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """(m,) int64 keys of voxel indices in a box ``lo + [0, shape)``; key order is
    lexicographic ``(i, j, k)`` order."""
    d = np.asarray(ijk, dtype=np.int64) - np.asarray(lo, dtype=np.int64)
    s = np.asarray(shape, dtype=np.int64)
    return (d[:, 0] * s[1] + d[:, 1]) * s[2] + d[:, 2]
