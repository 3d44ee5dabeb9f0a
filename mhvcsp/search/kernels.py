"""Compiled inner loops of the placement search (numba, cached on disk).

Conventions shared by every kernel:

* B's placed volume at translation ``(0, 0)`` of the grid is a list of *target columns*
  ``txy (nc, 2) int64`` (voxel indices ``i, j``) with the source column of each in ``tsrc (nc,)``.
  The voxels of source column ``c`` are ``col_start[c]:col_start[c + 1]`` of the per-voxel arrays
  (``vz (nv,)`` layer index, ``vg (nv,)`` group, ``vf (nv, w)`` frame words). A grid translation
  ``(ti, tj)`` moves every voxel by ``(s ti, s tj, 0)`` voxels, ``s = step_xy / pitch``.
* A's side is a dense field over a box with lower corner ``org (3,)`` (voxel indices): the box
  arrays are indexed ``[x - org0, y - org1, z - org2, word]``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "scatter_or",
    "vote_candidates", "verify_interaction", "verify_fidelity", "any_centre_in_cone",
    "any_centre_in_cone_apex",
]


@njit(cache=True, nogil=True)
def scatter_or(out, lin, values):
    """``out[lin[v], :] |= values[v, :]`` for every row `v` (out is ``(cells, w)`` uint64)."""
    for v in range(lin.shape[0]):
        for w in range(values.shape[1]):
            out[lin[v], w] |= values[v, w]


@njit(cache=True, nogil=True)
def vote_candidates(
    txy, tsrc, col_start, vz, vg,
    a_xy, a_z0, layer_group_start, good_groups, good_start,
    s, win_lo, mask,
):
    """Translations with at least one *good* contacting pair, restricted to `mask`.

    A's dilated interest voxels ``a_xy (na, 2)`` are sorted by (layer, group); those of layer
    ``z`` and group ``g`` are ``layer_group_start[z - a_z0, g] : layer_group_start[z - a_z0, g+1]``.
    B group ``gb`` pairs well with the A groups ``good_groups[good_start[gb]:good_start[gb+1]]``.
    `mask (ni, nj) bool` is the incoming candidate set over the window whose lowest translation
    is ``win_lo (2,)``; the result is the subset that received a vote.
    """
    ni, nj = mask.shape
    out = np.zeros((ni, nj), dtype=np.bool_)
    nlayers = layer_group_start.shape[0]
    for c in range(txy.shape[0]):
        bx = txy[c, 0]
        by = txy[c, 1]
        src = tsrc[c]
        for v in range(col_start[src], col_start[src + 1]):
            zl = vz[v] - a_z0
            if zl < 0 or zl >= nlayers:
                continue
            gb = vg[v]
            for q in range(good_start[gb], good_start[gb + 1]):
                g = good_groups[q]
                for u in range(layer_group_start[zl, g], layer_group_start[zl, g + 1]):
                    dx = a_xy[u, 0] - bx
                    dy = a_xy[u, 1] - by
                    if s == 1:  # no integer division in the common case
                        ti = dx - win_lo[0]
                        tj = dy - win_lo[1]
                    else:
                        if dx % s != 0 or dy % s != 0:
                            continue
                        ti = dx // s - win_lo[0]
                        tj = dy // s - win_lo[1]
                    if 0 <= ti < ni and 0 <= tj < nj and mask[ti, tj]:
                        out[ti, tj] = True
    return out


@njit(cache=True, nogil=True)
def verify_interaction(
    cand, txy, tsrc, col_start, vz, vg, vf,
    gfield, org, badmask, ffield, mode, full,
    s, zlo, zhi,
):
    """Exact interaction test of candidate translations ``cand (n, 2)`` (grid units).

    ``gfield[x, y, z, :]`` is the bit set of A groups with a voxel within the contact
    neighbourhood of ``(x, y, z)``; a B voxel of group ``gb`` at ``(x, y, z)`` forms a bad pair
    when ``gfield & badmask[gb]`` is not zero and a contacting pair when ``gfield`` is not zero.
    `mode` 0: pair conditions only; 1 ("always"): the OR over contacting pairs of the common
    frame words (``ffield`` of A, ``vf`` of B) must equal `full`; 2 ("sometimes"): it must be
    non-zero. ``zlo/zhi[x, y]`` bound the non-empty layers of each field column (``zlo > zhi``
    when empty). Returns ``ok (n,) bool``.
    """
    n = cand.shape[0]
    ok = np.zeros(n, dtype=np.bool_)
    nx, ny, nz, nw = gfield.shape
    nwf = full.shape[0]
    acc = np.zeros(nwf, dtype=np.uint64)
    for q in range(n):
        sx = s * cand[q, 0] - org[0]
        sy = s * cand[q, 1] - org[1]
        contact = False
        bad = False
        for w in range(nwf):
            acc[w] = 0
        for c in range(txy.shape[0]):
            x = txy[c, 0] + sx
            y = txy[c, 1] + sy
            if x < 0 or x >= nx or y < 0 or y >= ny:
                continue
            lo = zlo[x, y]
            hi = zhi[x, y]
            if lo > hi:
                continue
            src = tsrc[c]
            for v in range(col_start[src], col_start[src + 1]):
                z = vz[v] - org[2]
                if z < lo or z > hi:
                    continue
                gb = vg[v]
                hit = False
                for w in range(nw):
                    f = gfield[x, y, z, w]
                    if f != 0:
                        hit = True
                        if f & badmask[gb, w]:
                            bad = True
                if bad:
                    break
                if hit:
                    contact = True
                    if mode != 0:
                        for w in range(nwf):
                            acc[w] |= ffield[x, y, z, w] & vf[v, w]
            if bad:
                break
        if bad or not contact:
            continue
        if mode == 0:
            ok[q] = True
        elif mode == 1:
            good = True
            for w in range(nwf):
                if acc[w] != full[w]:
                    good = False
            ok[q] = good
        else:
            good = False
            for w in range(nwf):
                if acc[w] != 0:
                    good = True
            ok[q] = good
    return ok


@njit(cache=True, nogil=True)
def verify_fidelity(cand, txy, tsrc, col_start, vz, vf, field, zlo, zhi, org, s):
    """Per-frame interpenetration test of candidate translations ``cand (n, 2)``.

    ``field[x, y, z, :]`` holds A's frame words of voxel ``(x, y, z)`` (zero where A is never);
    ``zlo/zhi[x, y]`` are the lowest and highest occupied layer of A's column (``zlo > zhi`` for an
    empty column). A candidate fails as soon as one B voxel shares a frame with A's voxel at the
    same place. Returns ``ok (n,) bool``: True where no frame interpenetrates.
    """
    n = cand.shape[0]
    ok = np.ones(n, dtype=np.bool_)
    nx, ny, nz, nw = field.shape
    for q in range(n):
        sx = s * cand[q, 0] - org[0]
        sy = s * cand[q, 1] - org[1]
        clash = False
        for c in range(txy.shape[0]):
            x = txy[c, 0] + sx
            y = txy[c, 1] + sy
            if x < 0 or x >= nx or y < 0 or y >= ny:
                continue
            lo = zlo[x, y]
            hi = zhi[x, y]
            if lo > hi:
                continue
            src = tsrc[c]
            for v in range(col_start[src], col_start[src + 1]):
                z = vz[v] - org[2]
                if z < lo or z > hi:
                    continue
                for w in range(nw):
                    if field[x, y, z, w] & vf[v, w]:
                        clash = True
                        break
                if clash:
                    break
            if clash:
                break
        if clash:
            ok[q] = False
    return ok


@njit(cache=True, nogil=True)
def _inside(cx, cy, cz, apex, axis, cos_half, max_range):
    dx = cx - apex[0]
    dy = cy - apex[1]
    dz = cz - apex[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if max_range > 0 and d > max_range:
        return False
    return dx * axis[0] + dy * axis[1] + dz * axis[2] >= cos_half * d - 1e-12


@njit(cache=True, nogil=True)
def any_centre_in_cone(ijk, shifts, pitch, apex, axis, cos_half, max_range):
    """For each shift ``shifts[q] (3,) int``: is some voxel centre of ``ijk + shifts[q]`` in the cone?

    Centres are ``(index + 0.5) * pitch`` (metres). The cone has apex `apex`, unit axis `axis`,
    ``cos_half = cos(half_angle)``; a point ``c`` is inside when
    ``(c - apex) . axis >= cos_half |c - apex| - 1e-12`` and, if ``max_range > 0``,
    ``|c - apex| <= max_range`` (the reference test of `mhvcsp.constraints`). Returns ``(n,) bool``.
    """
    n = shifts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for q in range(n):
        for v in range(ijk.shape[0]):
            cx = (np.float64(ijk[v, 0] + shifts[q, 0]) + 0.5) * pitch
            cy = (np.float64(ijk[v, 1] + shifts[q, 1]) + 0.5) * pitch
            cz = (np.float64(ijk[v, 2] + shifts[q, 2]) + 0.5) * pitch
            if _inside(cx, cy, cz, apex, axis, cos_half, max_range):
                out[q] = True
                break
    return out


@njit(cache=True, nogil=True)
def any_centre_in_cone_apex(ijk, pitch, apexes, axis, cos_half, max_range):
    """Like `any_centre_in_cone` for fixed voxels ``ijk`` and one apex ``apexes[q]`` per query."""
    n = apexes.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for q in range(n):
        apex = apexes[q]
        for v in range(ijk.shape[0]):
            cx = (np.float64(ijk[v, 0]) + 0.5) * pitch
            cy = (np.float64(ijk[v, 1]) + 0.5) * pitch
            cz = (np.float64(ijk[v, 2]) + 0.5) * pitch
            if _inside(cx, cy, cz, apex, axis, cos_half, max_range):
                out[q] = True
                break
    return out


@njit(cache=True, nogil=True)
def any_in_cone_bricks(b_centre, b_radius, b_start, ijk, shifts, pitch, apexes, axis, cos_half,
                       half_rad, max_range):
    """`any_centre_in_cone` with culling by bricks of voxels, one (shift, apex) per query.

    The voxels ``ijk`` are grouped in bricks: brick ``b`` holds rows ``b_start[b]:b_start[b+1]``
    whose centres lie within ``b_radius[b]`` metres of ``b_centre[b]`` (at shift 0). A brick is
    skipped when its sphere is outside the cone (or out of range) and accepted when the sphere
    is inside, both with a margin of 1e-9 so that only the exact per-centre test of the
    reference decides borderline bricks. Query ``q`` moves the voxels by ``shifts[q]`` (voxels)
    and puts the apex at ``apexes[q]``.
    """
    n = shifts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    margin = 1e-9
    last = -1
    for q in range(n):
        apex = apexes[q]
        ox = shifts[q, 0] * pitch
        oy = shifts[q, 1] * pitch
        oz = shifts[q, 2] * pitch
        found = False
        nb = b_centre.shape[0]
        for bi in range(nb + 1):
            # the brick that answered the previous query first: nearby queries share it
            if bi == 0:
                b = last
            else:
                b = bi - 1
                if b == last:
                    continue
            if b < 0 or b >= nb:
                continue
            sx = b_centre[b, 0] + ox - apex[0]
            sy = b_centre[b, 1] + oy - apex[1]
            sz = b_centre[b, 2] + oz - apex[2]
            D = np.sqrt(sx * sx + sy * sy + sz * sz)
            rho = b_radius[b] + margin
            if max_range > 0 and D - rho > max_range:
                continue
            if D > rho:
                c = (sx * axis[0] + sy * axis[1] + sz * axis[2]) / D
                c = min(1.0, max(-1.0, c))
                alpha = np.arccos(c)
                spread = np.arcsin(min(1.0, rho / D))
                if alpha - spread > half_rad + margin:
                    continue
                if alpha + spread < half_rad - margin and (max_range <= 0
                                                           or D + rho < max_range - margin):
                    found = True
                    last = b
                    break
            for v in range(b_start[b], b_start[b + 1]):
                cx = (np.float64(ijk[v, 0] + shifts[q, 0]) + 0.5) * pitch
                cy = (np.float64(ijk[v, 1] + shifts[q, 1]) + 0.5) * pitch
                cz = (np.float64(ijk[v, 2] + shifts[q, 2]) + 0.5) * pitch
                if _inside(cx, cy, cz, apex, axis, cos_half, max_range):
                    found = True
                    break
            if found:
                last = b
                break
        out[q] = found
    return out


@njit(cache=True, nogil=True)
def _bits_at(row, offset, w):
    """64 bits of bit row ``row (nw,) uint64`` starting at bit ``offset + 64 w`` (zeros outside)."""
    start = offset + 64 * w
    nw = row.shape[0]
    q = start >> 6          # floor division, also for negative starts
    r = start & 63
    lo = row[q] if 0 <= q < nw else np.uint64(0)
    if r == 0:
        return lo
    hi = row[q + 1] if 0 <= q + 1 < nw else np.uint64(0)
    return (lo >> np.uint64(r)) | (hi << np.uint64(64 - r))


@njit(cache=True, nogil=True)
def _low_bit(m):
    """Index of the lowest set bit of a non-zero uint64 (powers of two are exact in float64)."""
    low = m & (~m + np.uint64(1))
    return int(np.log2(np.float64(low)) + 0.5)


@njit(cache=True, nogil=True)
def _row_extents(rows):
    """``(nx, 2) int64``: lowest and highest set bit of each bit row (``lo > hi`` if empty)."""
    nx, nw = rows.shape
    ext = np.empty((nx, 2), dtype=np.int64)
    for x in range(nx):
        ext[x, 0] = 64 * nw
        ext[x, 1] = -1
        for w in range(nw):
            m = rows[x, w]
            if m != 0:
                if ext[x, 0] == 64 * nw:
                    ext[x, 0] = 64 * w + _low_bit(m)
                hi = 63
                while not (m >> np.uint64(hi)) & np.uint64(1):
                    hi -= 1
                ext[x, 1] = 64 * w + hi
    return ext


@njit(cache=True, nogil=True)
def footprint_rows(txy):
    """Bit rows of placed columns ``txy (nc, 2)``: ``(lo (2,), rows (nx, nw) uint64, colmap
    (nx, ny) int64)``; bit ``y - lo[1]`` of row ``x - lo[0]`` is set for every column, and
    ``colmap`` holds its row in `txy` (-1 elsewhere)."""
    lo = np.empty(2, dtype=np.int64)
    lo[0] = txy[:, 0].min()
    lo[1] = txy[:, 1].min()
    nx = txy[:, 0].max() - lo[0] + 1
    ny = txy[:, 1].max() - lo[1] + 1
    rows = np.zeros((nx, (ny + 63) // 64), dtype=np.uint64)
    colmap = np.full((nx, ny), -1, dtype=np.int64)
    for c in range(txy.shape[0]):
        x = txy[c, 0] - lo[0]
        y = txy[c, 1] - lo[1]
        rows[x, y >> 6] |= np.uint64(1) << np.uint64(y & 63)
        colmap[x, y] = c
    return lo, rows, colmap


@njit(cache=True, nogil=True)
def verify_fidelity_rows(cand, b_lo, b_rows, b_colmap, tsrc, col_start, vz, vf,
                         field, a_rows, zlo, zhi, org, s, a_colz, a_colf, b_colz, b_colf):
    """`verify_fidelity` visiting only the B columns that land on a column of A.

    ``b_lo, b_rows, b_colmap`` are `footprint_rows` of B's placed columns; ``a_rows (nx, nwa)``
    are the bit rows of A's non-empty field columns (bit ``y`` of row ``x``, field indices).
    Per candidate the overlap is found a word at a time, then those columns are tested voxel
    by voxel as in `verify_fidelity`, unless the columns have no layer (``a_colz[x, y]`` and
    ``b_colz[src]``, bit sets of layers ``z - org[2]``) or no frame (``a_colf``, ``b_colf``)
    in common. Returns ``ok (n,) bool``.
    """
    nzw = a_colz.shape[2]
    n = cand.shape[0]
    ok = np.ones(n, dtype=np.bool_)
    nx, ny, nz, nw = field.shape
    nbx, nbw = b_rows.shape
    # y extent of every row (bits), so that rows whose extents miss are skipped at once
    a_ext = _row_extents(a_rows)
    b_ext = _row_extents(b_rows)
    for q in range(n):
        sx = s * cand[q, 0] - org[0] + b_lo[0]
        sy = s * cand[q, 1] - org[1] + b_lo[1]
        clash = False
        for r in range(nbx):
            x = r + sx
            if x < 0 or x >= nx:
                continue
            if (b_ext[r, 0] > b_ext[r, 1] or b_ext[r, 0] + sy > a_ext[x, 1]
                    or b_ext[r, 1] + sy < a_ext[x, 0]):
                continue
            arow = a_rows[x]
            for w in range(b_ext[r, 0] >> 6, (b_ext[r, 1] >> 6) + 1):
                m = b_rows[r, w] & _bits_at(arow, sy, w)
                while m != 0:
                    bit = _low_bit(m)
                    m &= m - np.uint64(1)
                    yb = 64 * w + bit
                    y = yb + sy
                    c = b_colmap[r, yb]
                    lo = zlo[x, y]
                    hi = zhi[x, y]
                    src = tsrc[c]
                    common = False
                    for k in range(nzw):
                        if a_colz[x, y, k] & b_colz[src, k]:
                            common = True
                            break
                    if not common:
                        continue
                    common = False
                    for k in range(nw):
                        if a_colf[x, y, k] & b_colf[src, k]:
                            common = True
                            break
                    if not common:
                        continue
                    # the column's voxels are sorted by layer: start at A's lowest
                    a = col_start[src]
                    b = col_start[src + 1]
                    v1 = b
                    target = lo + org[2]
                    while a < b:
                        mid = (a + b) >> 1
                        if vz[mid] < target:
                            a = mid + 1
                        else:
                            b = mid
                    for v in range(a, v1):
                        z = vz[v] - org[2]
                        if z > hi:
                            break
                        for k in range(nw):
                            if field[x, y, z, k] & vf[v, k]:
                                clash = True
                                break
                        if clash:
                            break
                    if clash:
                        break
                if clash:
                    break
            if clash:
                break
        if clash:
            ok[q] = False
    return ok


@njit(cache=True, nogil=True)
def bricks_from_columns(txy, tsrc, col_start, vz, pitch, size):
    """`mhvcsp.search.cascade._bricks` of a placed part given as columns, without sorting.

    Voxels are bucketed by brick ``(x, y, z) // size`` with a counting sort. Returns
    ``(centre (nb, 3), radius (nb,), start (nb + 1,), ijk (nv, 3) int64 grouped by brick)``;
    every voxel centre lies within ``radius`` metres of its brick's centre.
    """
    nc = txy.shape[0]
    if nc == 0:
        return (np.zeros((0, 3)), np.zeros(0), np.zeros(1, dtype=np.int64),
                np.zeros((0, 3), dtype=np.int64))
    bx0 = (txy[:, 0] // size).min()
    by0 = (txy[:, 1] // size).min()
    nbx = (txy[:, 0] // size).max() - bx0 + 1
    nby = (txy[:, 1] // size).max() - by0 + 1
    zmin = 1 << 40
    zmax = -(1 << 40)
    total = 0
    for c in range(nc):
        src = tsrc[c]
        for v in range(col_start[src], col_start[src + 1]):
            zmin = min(zmin, vz[v])
            zmax = max(zmax, vz[v])
        total += col_start[src + 1] - col_start[src]
    bz0 = zmin // size
    nbz = zmax // size - bz0 + 1
    nkey = nbx * nby * nbz
    count = np.zeros(nkey + 1, dtype=np.int64)
    for c in range(nc):
        kxy = ((txy[c, 0] // size - bx0) * nby + (txy[c, 1] // size - by0)) * nbz
        src = tsrc[c]
        for v in range(col_start[src], col_start[src + 1]):
            count[kxy + vz[v] // size - bz0 + 1] += 1
    for k in range(nkey):
        count[k + 1] += count[k]
    fill = count[:-1].copy()
    ijk = np.empty((total, 3), dtype=np.int64)
    for c in range(nc):
        kxy = ((txy[c, 0] // size - bx0) * nby + (txy[c, 1] // size - by0)) * nbz
        src = tsrc[c]
        for v in range(col_start[src], col_start[src + 1]):
            k = kxy + vz[v] // size - bz0
            ijk[fill[k], 0] = txy[c, 0]
            ijk[fill[k], 1] = txy[c, 1]
            ijk[fill[k], 2] = vz[v]
            fill[k] += 1
    nb = 0
    for k in range(nkey):
        if count[k + 1] > count[k]:
            nb += 1
    centre = np.empty((nb, 3))
    radius = np.empty(nb)
    start = np.empty(nb + 1, dtype=np.int64)
    b = 0
    for k in range(nkey):
        lo = count[k]
        hi = count[k + 1]
        if hi == lo:
            continue
        start[b] = lo
        dd = 0.0
        for a in range(3):
            cmin = np.inf
            cmax = -np.inf
            for v in range(lo, hi):
                cc = (np.float64(ijk[v, a]) + 0.5) * pitch
                cmin = min(cmin, cc)
                cmax = max(cmax, cc)
            centre[b, a] = (cmin + cmax) / 2
            dd += (cmax - cmin) * (cmax - cmin)
        radius[b] = np.sqrt(dd) / 2 * (1 + 1e-12)
        b += 1
    start[nb] = total
    return centre, radius, start, ijk
