"""Translations where two voxel sets meet, by Minkowski differences of runs (numba, cached).

For one layer ``z`` the translations ``t`` (grid units, ``s`` voxels per step) for which a voxel
``b`` of B lands on a voxel ``f`` of a field of A (``b + s t = f``) are the Minkowski difference
``F_z - B_z``. Both sets are stored as *runs* along y, ``(x, y0, y1)`` inclusive, grouped by
layer, so one pair of runs gives one interval of translations in one row of the window: the cost
is (runs of A) x (runs of B) per layer instead of (voxels of B) x (voxels of A), or (voxels of B)
per candidate translation. The result is a bit set over the window, ``(ni, ceil(nj / 64))``
uint64, bit ``j % 64`` of word ``j // 64`` of row ``i`` for translation ``(i0 + i, j0 + j)``.
"""
from __future__ import annotations

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

from ..jit import ahead

__all__ = ["field_runs", "column_runs", "meet", "bits_to_mask", "mask_words", "voxel_runs",
           "meet_frames", "meet_rows", "column_layer_bits", "layer_runs", "mask_to_bits",
           "bits_to_list", "full_bits", "meet_groups"]


def field_runs(occ: np.ndarray, org: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Runs of a dense boolean field ``occ (nx, ny, nz)`` with lower corner ``org (3,)`` (voxels).

    Returns ``runs (nr, 3) int64`` of absolute ``(x, y0, y1)`` sorted by (layer, x, y0),
    ``start (nz + 1,) int64`` (runs of layer ``org[2] + z`` are ``start[z]:start[z + 1]``) and
    the lowest layer ``org[2]``.
    """
    runs, start = _field_runs(np.ascontiguousarray(occ, dtype=np.bool_), int(org[0]), int(org[1]))
    return runs, start, int(org[2])


@ahead("(boolean[:, :, ::1], int64, int64)")
@njit(cache=True, nogil=True)
def _field_runs(occ, ox, oy):
    nx, ny, nz = occ.shape
    start = np.zeros(nz + 1, dtype=np.int64)
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if occ[x, y, z] and (y == 0 or not occ[x, y - 1, z]):
                    start[z + 1] += 1
    for z in range(nz):
        start[z + 1] += start[z]
    fill = start[:-1].copy()
    runs = np.empty((start[nz], 3), dtype=np.int64)
    for x in range(nx):          # x, then y ascending: each layer's runs come sorted
        for y in range(ny):
            for z in range(nz):
                if occ[x, y, z] and (y == 0 or not occ[x, y - 1, z]):
                    y1 = y
                    while y1 + 1 < ny and occ[x, y1 + 1, z]:
                        y1 += 1
                    r = fill[z]
                    runs[r, 0] = x + ox
                    runs[r, 1] = y + oy
                    runs[r, 2] = y1 + oy
                    fill[z] = r + 1
    return runs, start


@njit(cache=True, nogil=True)
def _first_at_or_above(vz, lo, hi, z):
    """First row of ``vz[lo:hi]`` (sorted) with ``vz >= z``."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if vz[mid] < z:
            lo = mid + 1
        else:
            hi = mid
    return lo


@ahead("(int64[:, ::1], int64[::1], int64[::1], int64[::1], int64[::1], int64, int64, int64)")
@njit(cache=True, nogil=True)
def column_runs(txy, tsrc, col_start, vz, vg, n_groups, z0, nz):
    """Runs along y of B's placed voxels, per (group, layer).

    B's voxels are given as placed columns (see `mhvcsp.search.kernels`): ``txy (nc, 2)`` sorted
    by (x, y), voxels of source column ``tsrc[c]`` at ``col_start[src]:col_start[src + 1]``
    with layer ``vz`` (sorted within each column) and group ``vg``. Only layers
    ``z0 <= z < z0 + nz`` are kept (each column is entered at ``z0`` by bisection). Returns
    ``runs (nr, 3)`` of ``(x, y0, y1)`` and ``start (n_groups * nz + 1,)``: runs of group ``g``
    and layer ``z0 + z`` are ``start[g * nz + z]:start[g * nz + z + 1]``, sorted by (x, y0).
    """
    nb = n_groups * nz
    nc = txy.shape[0]
    nv = 0
    for c in range(nc):
        nv += col_start[tsrc[c] + 1] - col_start[tsrc[c]]
    # one pass in (x, y) order: a voxel extends the last run of its bucket or starts one
    rx = np.empty(nv, dtype=np.int64)
    ry0 = np.empty(nv, dtype=np.int64)
    ry1 = np.empty(nv, dtype=np.int64)
    rb = np.empty(nv, dtype=np.int64)
    last = np.empty(nb, dtype=np.int64)
    for b in range(nb):
        last[b] = -1
    start = np.zeros(nb + 1, dtype=np.int64)
    nr = 0
    for c in range(nc):
        src = tsrc[c]
        x = txy[c, 0]
        y = txy[c, 1]
        for v in range(_first_at_or_above(vz, col_start[src], col_start[src + 1], z0),
                       col_start[src + 1]):
            z = vz[v] - z0
            if z >= nz:
                break
            b = vg[v] * nz + z
            r = last[b]
            if r >= 0 and rx[r] == x and ry1[r] + 1 == y:
                ry1[r] = y
            else:
                rx[nr] = x
                ry0[nr] = y
                ry1[nr] = y
                rb[nr] = b
                last[b] = nr
                start[b + 1] += 1
                nr += 1
    for b in range(nb):
        start[b + 1] += start[b]
    # stable counting sort by bucket: each bucket's runs stay in (x, y0) order
    fill = start[:-1].copy()
    runs = np.empty((nr, 3), dtype=np.int64)
    for r in range(nr):
        q = fill[rb[r]]
        runs[q, 0] = rx[r]
        runs[q, 1] = ry0[r]
        runs[q, 2] = ry1[r]
        fill[rb[r]] = q + 1
    return runs, start


def column_layer_bits(col_start: np.ndarray, vz: np.ndarray, vg: np.ndarray, n_groups: int,
                      z0: int, nz: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per source column and group, the bit set of its layers ``z - z0`` (voxels
    ``col_start[c]:col_start[c + 1]`` of layers ``vz``, groups ``vg``; layers outside
    ``z0 <= z < z0 + nz`` are left out), for `layer_runs`.

    Returns ``bits (ncols, n_groups, nzw) uint64`` (``nzw = ceil(nz / 64)``) and its non-zero
    words column by column: those of column ``c`` are ``words[word_start[c]:word_start[c + 1]]``
    (``g * nzw + w``, ascending). NumPy: a few calls a key, a few ms in all.
    """
    nc = len(col_start) - 1
    nzw = max(1, (int(nz) + 63) // 64)
    ng = max(int(n_groups), 1)
    col = np.repeat(np.arange(nc, dtype=np.int64), np.diff(col_start))
    z = np.asarray(vz, dtype=np.int64) - int(z0)
    keep = (z >= 0) & (z < nz)
    z = z[keep]
    out = np.zeros((nc, ng, nzw), dtype=np.uint64)
    np.bitwise_or.at(out.reshape(-1), (col[keep] * ng + vg[keep]) * nzw + (z >> 6),
                     np.left_shift(np.uint64(1), (z & 63).astype(np.uint64)))
    cols, words = np.nonzero(out.reshape(nc, ng * nzw))
    word_start = np.zeros(nc + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=nc), out=word_start[1:])
    return out, word_start, words.astype(np.int64)


@ahead("(int64[:, ::1], int64[::1], uint64[:, :, ::1], int64[::1], int64[::1], int64)")
@njit(cache=True, nogil=True)
def layer_runs(txy, tsrc, colbits, word_start, words, nz):
    """`column_runs` from the source columns' layer bit sets (``colbits, word_start, words``:
    `column_layer_bits` of the same ``col_start, vz, vg, n_groups, z0, nz``): the same
    ``(runs, start)``.

    A run of bucket ``(g, z)`` starts at a column whose bit is not set in the column just
    before it in y (the previous row of `txy` when that is ``(x, y - 1)``) and ends where it is
    not set in the next, so a column costs a few operations per non-zero word and one step per
    run end instead of one per voxel.
    """
    nc = txy.shape[0]
    ng = colbits.shape[1]
    nzw = colbits.shape[2]
    nb = ng * nz
    start = np.zeros(nb + 1, dtype=np.int64)
    fill = np.zeros(nb, dtype=np.int64)
    open_run = np.zeros(nb, dtype=np.int64)
    runs = np.empty((0, 3), dtype=np.int64)
    for fill_pass in range(2):   # count the runs of each bucket, then write them
        for c in range(nc):
            src = tsrc[c]
            x = txy[c, 0]
            y = txy[c, 1]
            prev = -1
            if c > 0 and txy[c - 1, 0] == x and txy[c - 1, 1] + 1 == y:
                prev = tsrc[c - 1]
            nxt = -1
            if c + 1 < nc and txy[c + 1, 0] == x and txy[c + 1, 1] == y + 1:
                nxt = tsrc[c + 1]
            for e in range(word_start[src], word_start[src + 1]):
                g = words[e] // nzw
                w = words[e] - g * nzw
                cur = colbits[src, g, w]
                for side in range(1 + fill_pass):   # runs starting here, then ending here
                    other = prev if side == 0 else nxt
                    m = cur
                    if other >= 0:
                        m &= ~colbits[other, g, w]
                    while m != 0:
                        b = g * nz + 64 * w + trailing_zeros(m)
                        m &= m - np.uint64(1)
                        if fill_pass == 0:
                            start[b + 1] += 1
                        elif side == 0:
                            q = fill[b]
                            runs[q, 0] = x
                            runs[q, 1] = y
                            fill[b] = q + 1
                            open_run[b] = q
                        else:
                            runs[open_run[b], 2] = y
        if fill_pass == 0:
            for b in range(nb):
                start[b + 1] += start[b]
                fill[b] = start[b]
            runs = np.empty((start[nb], 3), dtype=np.int64)
    return runs, start


def meet(out, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, b_group, s, win_lo) -> None:
    """OR into ``out (ni, nw) uint64`` every translation where a run of B (group `b_group`)
    lands on a run of A in the same layer: `meet_rows` over every row (not a kernel of its
    own: the edit never calls it, so it costs no compile there).

    ``a_runs/a_start/a_z0`` as returned by `field_runs`; ``b_runs/b_start/b_z0/b_nz`` as
    returned by `column_runs` (group `b_group` is used). Translation ``(i, j)`` moves B by
    ``(s i, s j)`` voxels; ``win_lo (2,)`` is the window's lowest translation.
    """
    alive = np.ones(out.shape[0], dtype=np.bool_)
    meet_rows(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, b_group, s,
              win_lo)


def mask_words(nj: int) -> int:
    """Words per row of a window bit set with `nj` columns."""
    return max(1, (nj + 63) // 64)


def bits_to_mask(bits: np.ndarray, nj: int) -> np.ndarray:
    """``(ni, nj) bool`` from a window bit set ``(ni, nw) uint64``."""
    b = np.ascontiguousarray(bits, dtype="<u8").view(np.uint8)
    return np.unpackbits(b, axis=1, bitorder="little")[:, :nj].astype(bool)


def full_bits(ni: int, nj: int) -> np.ndarray:
    """The window bit set ``(ni, ceil(nj / 64)) uint64`` with every translation in it."""
    bits = np.full((ni, mask_words(nj)), np.uint64(0xFFFFFFFFFFFFFFFF), dtype=np.uint64)
    if nj % 64:
        bits[:, -1] = np.uint64((1 << (nj % 64)) - 1)
    return bits


@ahead("(uint64[:, ::1], int64[::1])")
@njit(cache=True, nogil=True)
def bits_to_list(bits, win_lo):
    """``(n, 2) int64`` translations ``win_lo + (i, j)`` of the set bits of a window bit set
    ``bits (ni, nw) uint64``, in row-major order (as `numpy.nonzero` of `bits_to_mask`)."""
    ni, nw = bits.shape
    n = 0
    for i in range(ni):
        for w in range(nw):
            m = bits[i, w]
            while m != 0:
                m &= m - np.uint64(1)
                n += 1
    out = np.empty((n, 2), dtype=np.int64)
    q = 0
    for i in range(ni):
        for w in range(nw):
            m = bits[i, w]
            while m != 0:
                out[q, 0] = win_lo[0] + i
                out[q, 1] = win_lo[1] + 64 * w + trailing_zeros(m)
                m &= m - np.uint64(1)
                q += 1
    return out


def voxel_runs(ijk: np.ndarray, z0: int, nz: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs along y of a sparse voxel set ``ijk (n, 3)`` (duplicates allowed), per layer.

    Returns ``runs (nr, 3) int64`` of ``(x, y0, y1)`` sorted by (layer, x, y0) and
    ``start (nz + 1,) int64``: runs of layer ``z0 + z`` are ``start[z]:start[z + 1]``. Voxels
    outside layers ``z0 .. z0 + nz - 1`` are dropped. Same runs as `field_runs` of the dense set.
    """
    v = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    v = v[(v[:, 2] >= z0) & (v[:, 2] < z0 + nz)]
    if len(v) == 0:
        return np.zeros((0, 3), np.int64), np.zeros(nz + 1, np.int64)
    lo = v.min(axis=0)
    span = v.max(axis=0) - lo + 1
    key = np.unique(((v[:, 2] - lo[2]) * span[0] + (v[:, 0] - lo[0])) * span[1]
                    + (v[:, 1] - lo[1]))
    y = key % span[1] + lo[1]
    zx = key // span[1]
    new = np.ones(len(key), dtype=bool)
    new[1:] = (zx[1:] != zx[:-1]) | (y[1:] != y[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(key)) - 1
    z = zx[first] // span[0] + lo[2]
    runs = np.stack([zx[first] % span[0] + lo[0], y[first], y[last]], axis=1).astype(np.int64)
    start = np.searchsorted(z, np.arange(z0, z0 + nz + 1)).astype(np.int64)
    return np.ascontiguousarray(runs), start


_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)


@njit(cache=True, nogil=True, inline="always")
def _or_interval(out, row, jlo, jhi):
    """Set bits ``jlo..jhi`` (inclusive; none if ``jlo > jhi``) of row `row` of a window bit
    set."""
    if jlo > jhi:
        return
    wlo = jlo >> 6
    whi = jhi >> 6
    mlo = _ALL << np.uint64(jlo & 63)
    mhi = _ALL >> np.uint64(63 - (jhi & 63))
    if wlo == whi:
        out[row, wlo] |= mlo & mhi
    else:
        out[row, wlo] |= mlo
        for w in range(wlo + 1, whi):
            out[row, w] = _ALL
        out[row, whi] |= mhi


@njit(cache=True, nogil=True, inline="always")
def _first_x_above(runs, lo, hi, x):
    """First row of ``runs[lo:hi]`` (sorted by x) with x > `x` (`hi` if none)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if runs[mid, 0] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def _meet_rows(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, b_group, s,
               win_lo):
    """`meet_rows` of one group: a callee of `_meet_each` (inlined there, the kernel compiles
    a little more and runs 15 % slower)."""
    ni = out.shape[0]
    nj = out.shape[1] * 64
    i0 = win_lo[0]
    j0 = win_lo[1]
    na = a_start.shape[0] - 1
    for zb in range(b_nz):
        za = zb + b_z0 - a_z0
        if za < 0 or za >= na:
            continue
        bb = b_group * b_nz + zb
        b_lo = b_start[bb]
        b_hi = b_start[bb + 1]
        if b_lo == b_hi:
            continue
        for u in range(a_start[za], a_start[za + 1]):
            xa = a_runs[u, 0]
            ya0 = a_runs[u, 1]
            ya1 = a_runs[u, 2]
            # rows 0..ni-1: B's runs with x from xa - s (i0 + ni - 1) to xa - s i0, rows
            # v_lo:v_hi (bisected only where the window cuts B's runs of the layer)
            x_hi = xa - s * i0
            x_lo = x_hi - s * (ni - 1)
            v_lo = b_lo
            if b_runs[b_lo, 0] < x_lo:
                v_lo = _first_x_above(b_runs, b_lo, b_hi, x_lo - 1)
            v_hi = b_hi
            if b_runs[b_hi - 1, 0] > x_hi:
                v_hi = _first_x_above(b_runs, v_lo, b_hi, x_hi)
            if s == 1:   # the common case, without divisions: a tighter loop (-11 %)
                xa -= i0
                ya0 -= j0
                ya1 -= j0
                for v in range(v_lo, v_hi):
                    ti = xa - b_runs[v, 0]
                    if not alive[ti]:
                        continue
                    _or_interval(out, ti, max(ya0 - b_runs[v, 2], 0),
                                 min(ya1 - b_runs[v, 1], nj - 1))
                continue
            for v in range(v_lo, v_hi):
                dx = xa - b_runs[v, 0]
                if dx % s != 0:
                    continue
                ti = dx // s - i0
                if ti < 0 or ti >= ni or not alive[ti]:
                    continue
                _or_interval(out, ti, max(-((b_runs[v, 2] - ya0) // s) - j0, 0),
                             min((ya1 - b_runs[v, 1]) // s - j0, nj - 1))


@ahead("(uint64[:, ::1], boolean[::1], int64[:, ::1], int64[:, ::1], int64, int64[:, ::1], "
       "int64[::1], int64, int64, int64, int64[::1], int64)")
@njit(cache=True, nogil=True)
def _meet_each(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, s, win_lo, mode):
    """`meet_rows` of every B group ``g`` with its own runs of A, ``a_runs[a_start[g, z]:
    a_start[g, z + 1]]`` in layer ``a_z0 + z``, on the rows with ``alive[row]``: OR-ed into
    `out` (`mode` 0, `meet_groups`), or `out` replaced by its intersection with the AND over
    the groups (1: rows that die are dropped from `alive`, and the loop stops once none is
    left) or with their OR (2) (`meet_frames`). One kernel for the three: each kernel that
    calls a helper links it and compiles it again. Returns `out`."""
    ni, nw = out.shape
    acc = out if mode == 0 else np.zeros((ni, nw), dtype=np.uint64)
    last = a_start.shape[1] - 1
    for g in range(a_start.shape[0]):
        if mode != 1 and a_start[g, last] <= a_start[g, 0]:
            continue
        if mode == 1:
            acc[:, :] = 0
        _meet_rows(acc, alive, a_runs, a_start[g], a_z0, b_runs, b_start, b_z0, b_nz, g, s,
                   win_lo)
        if mode == 1:
            left = False
            for i in range(ni):
                if not alive[i]:
                    continue
                row = False
                for w in range(nw):
                    out[i, w] &= acc[i, w]
                    if out[i, w] != 0:
                        row = True
                alive[i] = row
                left = left or row
            if not left:
                break
    if mode == 2:
        for i in range(ni):
            for w in range(nw):
                out[i, w] &= acc[i, w]
    return out


def meet_rows(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, b_group, s,
              win_lo) -> None:
    """`meet` restricted to the window rows with ``alive[row] (ni,) bool`` (others are left as
    they are).

    B's runs of a layer are sorted by x, so only those whose x puts the translation's row in
    the window are looked at, found by bisection where the window cuts them (a narrow window,
    as sub-grid refinement's, meets a few of them; a wide one all, without a test each).
    `_meet_each` with A's runs as those of group `b_group` (no runs for the groups before)."""
    starts = np.zeros((int(b_group) + 1, len(a_start)), dtype=np.int64)
    starts[-1] = a_start
    _meet_each(out, alive, a_runs, starts, a_z0, b_runs, b_start, b_z0, b_nz, s, win_lo, 0)


def meet_groups(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, s,
                win_lo) -> None:
    """`meet_rows` of every B group ``g`` with its own runs of A: ``a_runs[a_start[g, z]:
    a_start[g, z + 1]]`` in layer ``a_z0 + z`` (one call for the groups, not one each); `out
    (ni, nw) uint64` and ``alive (ni,) bool`` as for `meet_rows`."""
    _meet_each(out, alive, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, s, win_lo, 0)


def meet_frames(out, a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz, every, s, win_lo):
    """Translations where A and B meet at every frame (`every`) or at some frame.

    Frame ``t`` of A has the runs ``a_runs[a_start[t, z]:a_start[t, z + 1]]`` in layer
    ``a_z0 + z``; B's runs of frame ``t`` are its group ``t`` (`column_runs` with one group per
    frame). ``out (ni, nw) uint64`` is the incoming window bit set (as for `meet`); it is
    replaced by its intersection with the AND (`every`) or the OR over the frames of `meet`,
    and returned. For `every` the frames are met on the rows still alive only and stop once
    none is.
    """
    return _meet_each(out, out.any(axis=1), a_runs, a_start, a_z0, b_runs, b_start, b_z0, b_nz,
                      s, win_lo, 1 if every else 2)


def mask_to_bits(mask: np.ndarray) -> np.ndarray:
    """Window bit set ``(ni, ceil(nj / 64)) uint64`` of a boolean ``(ni, nj)`` mask."""
    ni, nj = mask.shape
    pad = np.zeros((ni, mask_words(nj) * 64), dtype=bool)
    pad[:, :nj] = mask
    return np.packbits(pad, axis=1, bitorder="little").view("<u8").astype(np.uint64)
