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

from ..jit import ahead

__all__ = [
    "dense_or", "restrict_columns", "restrict_columns_within", "centre_in_cone",
    "vote_candidates", "verify_interaction", "verify_fidelity", "any_centre_in_cone",
    "any_centre_in_cone_apex", "keep_rows", "columns_box",
]


def dense_or(keys_xyz: np.ndarray, values: np.ndarray, lo: np.ndarray,
             shape: tuple[int, int, int]) -> np.ndarray:
    """Dense ``shape + (w,)`` uint64 array with the OR of `values (n, w)` at each cell
    ``keys_xyz (n, 3) - lo``."""
    w = values.shape[1]
    out = np.zeros(shape + (w,), dtype=np.uint64)
    if len(keys_xyz) == 0:
        return out
    rel = keys_xyz - lo
    lin = (rel[:, 0] * shape[1] + rel[:, 1]) * shape[2] + rel[:, 2]
    flat = out.reshape(-1, w)
    values = np.asarray(values, dtype=np.uint64)
    if np.all(lin[1:] > lin[:-1]):   # distinct cells (an MHV's voxels, sorted): no OR needed
        flat[lin] = values
    else:
        for k in range(w):
            np.bitwise_or.at(flat[:, k], lin, values[:, k])
    return out


@ahead("(int64[:, ::1], boolean[::1])")
@njit(cache=True, nogil=True)
def keep_rows(rows, keep):
    """``rows[keep]`` of ``rows (n, 2) int64`` (candidate translations): NumPy's boolean
    indexing of an inner axis of 2 costs some 40 us a call of the cascade's sizes."""
    n = 0
    for q in range(keep.shape[0]):
        if keep[q]:
            n += 1
    out = np.empty((n, 2), dtype=np.int64)
    m = 0
    for q in range(keep.shape[0]):
        if keep[q]:
            out[m, 0] = rows[q, 0]
            out[m, 1] = rows[q, 1]
            m += 1
    return out


@ahead("(int64[:, ::1],)")
@njit(cache=True, nogil=True)
def columns_box(txy):
    """``(4,) int64`` ``(x_lo, x_hi, y_lo, y_hi)`` of placed columns ``txy (nc, 2)``
    (``(0, -1, 0, -1)`` when none)."""
    out = np.array([0, -1, 0, -1], dtype=np.int64)
    if txy.shape[0]:
        out[0] = out[1] = txy[0, 0]
        out[2] = out[3] = txy[0, 1]
        for c in range(1, txy.shape[0]):
            out[0] = min(out[0], txy[c, 0])
            out[1] = max(out[1], txy[c, 0])
            out[2] = min(out[2], txy[c, 1])
            out[3] = max(out[3], txy[c, 1])
    return out


@ahead("(int64[:, ::1], int64[::1], int64[::1], int64, int64, int64, int64)")
@njit(cache=True, nogil=True)
def restrict_columns_within(txy, tsrc, part_of, x0, x1, y0, y1):
    """The placed columns ``txy (nc, 2), tsrc (nc,)`` of a volume restricted to a part
    (``part_of[src]`` is the part's column of source column `src`, -1 where the part has
    none) and to ``x0 <= x <= x1`` and ``y0 <= y <= y1`` (voxels): the kept ``txy`` rows and
    their part columns, in order; an empty `part_of` keeps every source column as it is (the
    whole volume)."""
    whole = part_of.shape[0] == 0
    n = 0
    for c in range(tsrc.shape[0]):
        if ((whole or part_of[tsrc[c]] >= 0) and x0 <= txy[c, 0] <= x1
                and y0 <= txy[c, 1] <= y1):
            n += 1
    out_xy = np.empty((n, 2), dtype=np.int64)
    out_src = np.empty(n, dtype=np.int64)
    q = 0
    for c in range(tsrc.shape[0]):
        m = tsrc[c] if whole else part_of[tsrc[c]]
        if m >= 0 and x0 <= txy[c, 0] <= x1 and y0 <= txy[c, 1] <= y1:
            out_xy[q, 0] = txy[c, 0]
            out_xy[q, 1] = txy[c, 1]
            out_src[q] = m
            q += 1
    return out_xy, out_src


_NO_LIMIT = 2 ** 62


def restrict_columns(txy: np.ndarray, tsrc: np.ndarray,
                     part_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The placed columns ``txy (nc, 2), tsrc (nc,)`` of a volume restricted to a part:
    ``part_of[src]`` is the part's column of source column `src` (-1 where the part has none).
    Returns the kept ``txy`` rows and their part columns, in order (`restrict_columns_within`
    without limits; an empty `part_of` keeps nothing)."""
    if len(part_of) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    return restrict_columns_within(txy, tsrc, part_of, -_NO_LIMIT, _NO_LIMIT, -_NO_LIMIT,
                                   _NO_LIMIT)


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


@ahead("(int64[:, ::1], int64[:, ::1], int64[::1], int64[::1], int64[::1], int64[::1], uint64[:, "
       "::1], uint64[:, :, :, ::1], int64[::1], uint64[:, ::1], uint64[:, :, :, ::1], int64, "
       "uint64[::1], int64, int64[:, ::1], int64[:, ::1])")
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
def centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
    """Is the point ``(cx, cy, cz)`` in the cone (the reference's test, see
    `any_centre_in_cone`)?"""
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
            if centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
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
            if centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
                out[q] = True
                break
    return out
