"""Per-frame interpenetration of forbidden part pairs (METHOD.md section 5), per candidate.

A candidate translation is rejected when some B voxel and A's voxel at the same place share a
frame. Two columns (one of A, one of B landing on it) clash exactly when, at some frame ``t``
both occupy, their *layer sets* at ``t`` meet; every column keeps them as ``(tau, nzw)`` words
(`frame_layers`), so a pair costs a few word ANDs per common frame instead of a voxel loop.
Most pairs that meet share no (layer, frame) at all, and most candidates' footprints meet in
hundreds of columns, so every column also carries a 64-bit *signature*: bit
``(z // bz) * ntb + t // bt`` is set when the column has a voxel in layer block ``z // bz`` at a
frame of frame block ``t // bt`` (layers counted from A's field, ``nzb x ntb <= 64`` blocks
over the field's layers and the ``tau`` frames). A clash sets the same bit on both sides, so:

* B's placed columns are laid out as a dense ``(nbx, nby)`` signature image per rotation, in
  *tiles* of ``T x T`` columns OR-ed together, and in *supertiles* of ``2 x 2`` tiles;
* A's image is OR-ed over every ``T x T`` and every ``2T x 2T`` window (`window_or`), so one
  AND of a B (super)tile with A's window at its landing corner says whether any column of it
  can clash;
* only supertiles that pass are opened, then only their tiles that pass, then only column
  pairs whose signatures meet are tested exactly, and the first clash ends the candidate;
* the column pair that clashed last is tried first, then the supertile rows from its row on:
  neighbouring candidates (sorted by translation) usually clash at the same place.

Every test before the layer sets only skips what cannot clash, so the result is exactly
`mhvcsp.search.kernels.verify_fidelity`'s.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

from ..constraints import Fidelity
from ..jit import ahead
from ..volumes.mhv import MHV
from . import kernels
from .columns import Columns
from .stage import Candidates, Rotation, Setup

__all__ = ["FidelityStage", "FidelityField", "prepare", "fidelity_field", "bit_rows", "TILE",
           "signature_blocks", "column_signatures", "source_signatures", "window_or",
           "frame_layers", "field_tables", "source_tables", "placed_signatures", "verify"]

TILE = 4
"""Side of the square tiles of B's placed columns (columns; supertiles have twice the side). On
the paper keys 3 to 6 are about equally fast; 2 and 8 are up to 1.9 times slower (too many tile
tests, too many tiles opened), 16 up to 3.6 times (measured before the supertiles, which took
the fidelity kernel from 1.04 s to 0.79 s over the 9 paper keys). A compile-time constant of
`verify`: its divisions and loops by the tile side compile to shifts and unrolled loops."""


def signature_blocks(nz: int, tau: int) -> tuple[int, int, int, int]:
    """``(bz, bt, nzb, ntb)``: layers per block, frames per block and block counts for a field of
    `nz` layers over `tau` frames (``nzb * ntb <= 64``).

    Four frame blocks by sixteen layer blocks: on the 9 paper keys fewer column pairs whose
    signatures meet do not clash (each such pair costs its per-frame layer sets, some 50 ns)
    than with eight by eight: `verify` 4 % faster on the keys' 4,539 calls replayed."""
    ntb = max(1, min(int(tau), 4))
    nzb = 64 // ntb
    bz = max(1, -(-int(nz) // nzb))
    bt = max(1, -(-int(tau) // ntb))
    return bz, bt, nzb, ntb


def _frame_block_masks(tau: int, bt: int, ntb: int, w: int) -> np.ndarray:
    """``(ntb, w) uint64``: the frame bits of each frame block."""
    out = np.zeros((ntb, w), dtype=np.uint64)
    for t in range(int(tau)):
        out[t // bt, t // 64] |= np.uint64(1) << np.uint64(t % 64)
    return out


@njit(cache=True, nogil=True, inline="always")
def _signature(acc_frames, tmask, nzb, ntb):
    """Signature bits from the per-layer-block OR of frame words ``acc_frames (nzb, w)``."""
    sig = np.uint64(0)
    for zb in range(nzb):
        for j in range(ntb):
            for w in range(acc_frames.shape[1]):
                if acc_frames[zb, w] & tmask[j, w]:
                    sig |= np.uint64(1) << np.uint64(zb * ntb + j)
                    break
    return sig


def column_signatures(field: np.ndarray, tau: int) -> np.ndarray:
    """``(nx, ny) uint64`` signatures of A's field columns ``field (nx, ny, nz, w)`` (frame
    words per voxel, zero where A is never) over `tau` frames; zero for empty columns (the
    field's non-empty voxels as columns, through `source_tables`: not a kernel of its own, the
    edit never calls it)."""
    nx, ny, nz, nw = field.shape
    x, y, z = np.nonzero(field.any(axis=3))
    out = np.zeros((nx, ny), dtype=np.uint64)
    if len(x) == 0:
        return out
    starts = np.flatnonzero(np.r_[True, (x[1:] != x[:-1]) | (y[1:] != y[:-1])])
    col_start = np.append(starts, len(x)).astype(np.int64)
    vf = np.ascontiguousarray(field[x, y, z], dtype=np.uint64)
    out[x[starts], y[starts]] = source_tables(col_start, z.astype(np.int64), vf, 0, nz,
                                              tau)[3]
    return out


def source_signatures(col_start: np.ndarray, vz: np.ndarray, vf: np.ndarray, z0: int, nz: int,
                      tau: int) -> np.ndarray:
    """``(ncols,) uint64`` signatures of B's source columns (voxels ``col_start[c]:col_start[c+1]``
    of layers ``vz``, frame words ``vf (nv, w)``) in the layer blocks of A's field of `nz`
    layers from `z0`; voxels outside those layers cannot meet A and are left out (the last
    table of `source_tables`)."""
    return source_tables(col_start, vz, vf, z0, nz, tau)[3]


def window_or(sig: np.ndarray, tile: int) -> np.ndarray:
    """``(nx + tile - 1, ny + tile - 1) uint64``: element ``[x + tile - 1, y + tile - 1]`` is the
    OR of ``sig[x:x + tile, y:y + tile]`` (zero outside), for ``-tile < x < nx``, likewise y
    (NumPy: a few calls per field, not worth a kernel's compile)."""
    nx, ny = sig.shape
    p = int(tile) - 1
    pad = np.zeros((nx + 2 * p, ny + 2 * p), dtype=np.uint64)
    pad[p:p + nx, p:p + ny] = sig
    rows = pad[:nx + p].copy()
    for d in range(1, p + 1):
        rows |= pad[d:d + nx + p]
    out = rows[:, :ny + p].copy()
    for d in range(1, p + 1):
        out |= rows[:, d:d + ny + p]
    return out


@ahead("(int64[:, ::1], int64[::1], uint64[::1], int64)")
@njit(cache=True, nogil=True)
def placed_signatures(txy, tsrc, src_sig, tile):
    """B's placed columns as dense tables: source columns, signatures, tiles and supertiles.

    ``txy (nc, 2)`` are the placed columns (at least one), ``tsrc`` their source columns,
    ``src_sig`` the `source_signatures`. Returns ``lo (2,) int64``, the lowest ``(x, y)`` of the
    columns, and over their box ``(nbx, nby)`` from there: ``b_src (nbx, nby) int64``, the
    source column of each (-1 where none), ``image (nbx, nby)`` its signature, ``tiles
    (ceil(nbx / tile), ceil(nby / tile))`` (OR over each tile), ``extent (ntx, 2) int64``: first
    and last non-zero tile of each tile row (first > last if none), and the same of the
    supertiles of ``2 x 2`` tiles: ``sup (ceil(ntx / 2), ceil(nty / 2))`` and ``sup_extent``.
    """
    box = kernels.columns_box(txy)
    lo = np.array([box[0], box[2]], dtype=np.int64)
    nbx = box[1] - box[0] + 1
    nby = box[3] - box[2] + 1
    b_src = np.full((nbx, nby), -1, dtype=np.int64)
    image = np.zeros((nbx, nby), dtype=np.uint64)
    ntx = (nbx + tile - 1) // tile
    nty = (nby + tile - 1) // tile
    tiles = np.zeros((ntx, nty), dtype=np.uint64)
    for c in range(txy.shape[0]):
        r = txy[c, 0] - lo[0]
        y = txy[c, 1] - lo[1]
        g = src_sig[tsrc[c]]
        b_src[r, y] = tsrc[c]
        image[r, y] = g
        tiles[r // tile, y // tile] |= g
    nsx = (ntx + 1) // 2
    nsy = (nty + 1) // 2
    sup = np.zeros((nsx, nsy), dtype=np.uint64)
    for t in range(ntx):
        for u in range(nty):
            sup[t // 2, u // 2] |= tiles[t, u]
    return lo, b_src, image, tiles, _extent(tiles), sup, _extent(sup)


@njit(cache=True, nogil=True)
def _extent(tiles):
    """``(ntx, 2) int64``: first and last non-zero tile of each row of `tiles` (first > last
    if none)."""
    ntx, nty = tiles.shape
    extent = np.empty((ntx, 2), dtype=np.int64)
    for t in range(ntx):
        extent[t, 0] = nty
        extent[t, 1] = -1
        for u in range(nty):
            if tiles[t, u] != 0:
                if extent[t, 0] == nty:
                    extent[t, 0] = u
                extent[t, 1] = u
    return extent


@njit(cache=True, nogil=True)
def frame_layers(col_start, vz, vf, z0, nz, tau):
    """``(ncols, tau, ceil(nz / 64)) uint64``: per column and frame, the bit set of its layers
    ``z - z0`` (voxels ``col_start[c]:col_start[c + 1]`` of layers ``vz``, frame words ``vf``;
    layers outside ``z0 <= z < z0 + nz`` are left out)."""
    nzw = max(1, (nz + 63) // 64)
    nc = col_start.shape[0] - 1
    out = np.zeros((nc, tau, nzw), dtype=np.uint64)
    for c in range(nc):
        for v in range(col_start[c], col_start[c + 1]):
            z = vz[v] - z0
            if z < 0 or z >= nz:
                continue
            bit = np.uint64(1) << np.uint64(z & 63)
            for w in range(vf.shape[1]):
                m = vf[v, w]
                while m != 0:
                    t = 64 * w + trailing_zeros(m)
                    m &= m - np.uint64(1)
                    out[c, t, z >> 6] |= bit
    return out


@ahead("(int64[::1], int64[::1], uint64[:, ::1], int64, int64, int64, int64, int64, "
       "uint64[:, ::1])")
@njit(cache=True, nogil=True)
def _source_tables(col_start, vz, vf, z0, nz, tau, bz, nzb, tmask):
    nc = col_start.shape[0] - 1
    nw = vf.shape[1]
    ntb = tmask.shape[0]
    nzw = max(1, (nz + 63) // 64)
    colz = np.zeros((nc, nzw), dtype=np.uint64)
    colf = np.zeros((nc, nw), dtype=np.uint64)
    sig = np.zeros(nc, dtype=np.uint64)
    layers = np.zeros((nc, tau + 1, nzw), dtype=np.uint64)
    acc = np.zeros((nzb, nw), dtype=np.uint64)
    for c in range(nc):
        acc[:] = 0
        inside = False
        for v in range(col_start[c], col_start[c + 1]):
            for w in range(nw):
                colf[c, w] |= vf[v, w]
            z = vz[v] - z0
            if z < 0 or z >= nz:
                continue
            inside = True
            bit = np.uint64(1) << np.uint64(z & 63)
            colz[c, z >> 6] |= bit
            for w in range(nw):
                m = vf[v, w]
                acc[z // bz, w] |= m
                while m != 0:
                    t = 64 * w + trailing_zeros(m)
                    m &= m - np.uint64(1)
                    layers[c, t, z >> 6] |= bit
        if inside:
            sig[c] = _signature(acc, tmask, nzb, ntb)
            for k in range(nzw):
                layers[c, tau, k] = colz[c, k]
    return colz, colf, layers, sig


def source_tables(col_start: np.ndarray, vz: np.ndarray, vf: np.ndarray, z0: int, nz: int,
                  tau: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-column tables of B's source columns (voxels ``col_start[c]:col_start[c + 1]`` of
    layers ``vz``, frame words ``vf (nv, w)``) against A's field of `nz` layers from `z0`:
    ``colz (ncols, nzw)`` layer bit sets (layers ``z - z0`` in the field), ``colf (ncols, w)``
    frame words (all voxels), ``layers (ncols, tau + 1, nzw)`` (`frame_layers`, then
    ``colz`` as a last row: `_pair_clash` tests it first) and ``sig (ncols,)`` the (layer block, frame block) signatures (`signature_blocks`; voxels outside
    the field's layers cannot meet A and are left out)."""
    bz, bt, nzb, ntb = signature_blocks(nz, tau)
    return _source_tables(col_start, vz, vf, int(z0), int(nz), int(tau), bz, nzb,
                          _frame_block_masks(tau, bt, ntb, vf.shape[1]))


def field_tables(ijk: np.ndarray, frames: np.ndarray, lo: np.ndarray, shape: tuple,
                 tau: int) -> tuple[np.ndarray, ...]:
    """Per-column tables of A's voxels ``ijk (n, 3) int64`` (sorted by (i, j, k), all in the
    field) with frame words ``frames (n, w)`` in a field of lower corner ``lo (3,)`` and shape
    ``(nx, ny, nz)``: `source_tables` of A's columns, spread over the field's columns.

    Returns ``zlo, zhi (nx, ny) int64`` (lowest and highest layer; ``zlo > zhi`` if empty),
    ``colz (nx, ny, nzw)`` layer bit sets and ``colf (nx, ny, w)`` frame words of each column,
    ``index (nx, ny) int64`` (the columns numbered in order, -1 where empty), per numbered
    column ``cf (na, w)`` frame words and ``layers (na, tau + 1, nzw)`` (`frame_layers` and
    the column's ``colz``, as `source_tables`), and
    ``sig (nx, ny) uint64`` the signatures (zero where empty).
    """
    nx, ny, nz = shape
    nw = frames.shape[1]
    nzw = max(1, (nz + 63) // 64)
    zlo = np.full((nx, ny), np.iinfo(np.int64).max // 2, dtype=np.int64)
    zhi = np.full((nx, ny), -1, dtype=np.int64)
    colz = np.zeros((nx, ny, nzw), dtype=np.uint64)
    colf = np.zeros((nx, ny, nw), dtype=np.uint64)
    index = np.full((nx, ny), -1, dtype=np.int64)
    sig = np.zeros((nx, ny), dtype=np.uint64)
    if len(ijk) == 0:
        return (zlo, zhi, colz, colf, index, np.zeros((0, nw), np.uint64),
                np.zeros((0, tau + 1, nzw), np.uint64), sig)
    n = len(ijk)
    starts = np.flatnonzero(np.r_[True, (ijk[1:, 0] != ijk[:-1, 0])
                                  | (ijk[1:, 1] != ijk[:-1, 1])])
    ends = np.append(starts[1:], n)
    vz = np.ascontiguousarray(ijk[:, 2])
    a_colz, cf, layers, a_sig = source_tables(np.append(starts, n).astype(np.int64), vz,
                                              frames, int(lo[2]), nz, tau)
    x = ijk[starts, 0] - lo[0]
    y = ijk[starts, 1] - lo[1]
    zlo[x, y] = vz[starts] - lo[2]
    zhi[x, y] = vz[ends - 1] - lo[2]
    colz[x, y] = a_colz
    colf[x, y] = cf
    index[x, y] = np.arange(len(starts))
    sig[x, y] = a_sig
    return zlo, zhi, colz, colf, index, cf, layers, sig


@njit(cache=True, nogil=True)
def _pair_clash(ac, bc, a_colf, b_colf, a_layers, b_layers):
    """Do A's column `ac` and B's source column `bc` share a layer at a frame? A common frame
    first (one word a column, dense), then their layer sets over all frames (the tables' last
    row): of the column pairs whose signatures meet most do not clash, and these tell many of
    them apart before the per-frame rows are read (`verify` some 9 % faster on the paper
    search's calls replayed)."""
    nzw = a_layers.shape[2]
    nw = a_colf.shape[1]
    common = False
    for w in range(nw):
        if a_colf[ac, w] & b_colf[bc, w]:
            common = True
            break
    if not common:
        return False
    tz = a_layers.shape[1] - 1
    meet = False
    for k in range(nzw):
        if a_layers[ac, tz, k] & b_layers[bc, tz, k]:
            meet = True
            break
    if not meet:
        return False
    for w in range(nw):
        m = a_colf[ac, w] & b_colf[bc, w]
        while m != 0:
            t = 64 * w + trailing_zeros(m)
            m &= m - np.uint64(1)
            for k in range(nzw):
                if a_layers[ac, t, k] & b_layers[bc, t, k]:
                    return True
    return False


@ahead("(int64[:, ::1], int64, int64[::1], uint64[:, ::1], uint64[:, ::1], int64[:, ::1], "
       "uint64[:, ::1], int64[:, ::1], int64[:, ::1], uint64[:, ::1], "
       "uint64[:, :, ::1], uint64[:, ::1], uint64[:, ::1], uint64[:, ::1], int64[:, ::1], "
       "uint64[:, ::1], uint64[:, :, ::1])")
@njit(cache=True, nogil=True)
def verify(cand, s, shift, image, tiles, extent, sup, sup_extent, b_src, b_colf,
           b_layers, a_sig, a_win, a_win2, a_index, a_colf, a_layers):
    """``ok (n,) bool``: no B voxel shares a frame with A's voxel at its place, for each
    candidate translation ``cand (n, 2)`` (grid units, ``s`` voxels per step).

    Placed at translation 0, B's column ``(r, y)`` of ``image``/``b_src`` (made by
    `placed_signatures` with `TILE`) lands on A's field column ``(r, y) + shift (2,)``;
    ``b_src[r, y]`` is its source column, whose frame words (OR over the column) are ``b_colf``
    and `frame_layers` ``b_layers`` (layers of A's field). A: ``a_sig`` = `column_signatures`, ``a_win`` and ``a_win2`` = `window_or`
    ``(a_sig, TILE)`` and ``(a_sig, 2 TILE)``, ``a_index``, ``a_colf`` and ``a_layers`` = the
    ``index``, ``cf`` and ``layers`` of `field_tables`.
    """
    n = cand.shape[0]
    ok = np.ones(n, dtype=np.bool_)
    nx, ny = a_sig.shape
    nbx, nby = image.shape
    ntx = tiles.shape[0]
    nsx = sup.shape[0]
    tile = TILE
    p = tile - 1
    t2 = 2 * TILE
    p2 = t2 - 1
    last_r = -1
    last_y = 0
    for q in range(n):
        sx = s * cand[q, 0] + shift[0]
        sy = s * cand[q, 1] + shift[1]
        if last_r >= 0:
            x = last_r + sx
            y = last_y + sy
            if (0 <= x < nx and 0 <= y < ny and image[last_r, last_y] & a_sig[x, y]
                    and _pair_clash(a_index[x, y], b_src[last_r, last_y], a_colf,
                                    b_colf, a_layers, b_layers)):
                ok[q] = False
                continue
        if sy > ny - 1:
            continue
        # supertile rows a whose window corner t2 * a + sx lies in [-p2, nx), likewise columns
        # b; tile rows t whose corner tile * t + sx lies in [-p, nx), likewise columns u
        a0 = 0 if sx >= -p2 else (-p2 - sx + t2 - 1) // t2
        a1 = min(nsx, (nx - 1 - sx) // t2 + 1) if sx <= nx - 1 else 0
        blo = 0 if sy >= -p2 else (-p2 - sy + t2 - 1) // t2
        bhi = (ny - 1 - sy) // t2
        t0 = 0 if sx >= -p else (-p - sx + tile - 1) // tile
        t1 = min(ntx, (nx - 1 - sx) // tile + 1) if sx <= nx - 1 else 0
        ulo = 0 if sy >= -p else (-p - sy + tile - 1) // tile
        uhi = (ny - 1 - sy) // tile
        clash = False
        # supertile rows from the last clash's on (wrapping): a clash near it is likelier
        span = a1 - a0
        first = last_r // t2 - a0
        if last_r < 0 or first < 0 or first >= span:
            first = 0
        for k in range(span):
            a = a0 + first + k
            if a >= a1:
                a -= span
            for b in range(max(sup_extent[a, 0], blo), min(sup_extent[a, 1], bhi) + 1):
                if sup[a, b] & a_win2[t2 * a + sx + p2, t2 * b + sy + p2] == 0:
                    continue
                for t in range(max(2 * a, t0), min(2 * a + 2, t1)):
                    xw = tile * t + sx
                    for u in range(max(2 * b, ulo, extent[t, 0]),
                                   min(2 * b + 1, uhi, extent[t, 1]) + 1):
                        if tiles[t, u] & a_win[xw + p, tile * u + sy + p] == 0:
                            continue
                        for r in range(tile * t, min(nbx, tile * t + tile)):
                            x = r + sx
                            if x < 0 or x >= nx:
                                continue
                            for yb in range(max(tile * u, -sy),
                                            min(nby, tile * u + tile, ny - sy)):
                                if (image[r, yb] & a_sig[x, yb + sy]
                                        and _pair_clash(a_index[x, yb + sy],
                                                        b_src[r, yb], a_colf, b_colf,
                                                        a_layers, b_layers)):
                                    clash = True
                                    last_r = r
                                    last_y = yb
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
                break
        if clash:
            ok[q] = False
    return ok


@dataclass(frozen=True, eq=False)
class FidelityField:
    a_part: str | None
    b_part: str | None
    org: np.ndarray
    a_mhv: MHV                 # A's part, of which `field` is made when asked for
    shape: tuple               # (nx, ny, nz) of the field
    zlo: np.ndarray            # (nx, ny) int64
    zhi: np.ndarray
    rows: np.ndarray           # (nx, ceil(ny / 64)) uint64 bit rows of the non-empty columns
    # per column, A's (field) and B's (source columns of the part): layers and frames it has
    a_colz: np.ndarray         # (nx, ny, nzw) uint64 bit z - org[2]
    a_colf: np.ndarray         # (nx, ny, w) uint64 frame words, OR over the column
    b_colz: np.ndarray         # (nb_cols, nzw)
    b_colf: np.ndarray         # (nb_cols, w)
    # (layer block, frame block) signatures of `mhvcsp.search.fidelity`
    a_sig: np.ndarray          # (nx, ny) uint64
    a_win: np.ndarray          # (nx + TILE - 1, ny + TILE - 1) uint64, `window_or`
    a_win2: np.ndarray         # (nx + 2 TILE - 1, ny + 2 TILE - 1) uint64, the same of 2 TILE
    b_sig: np.ndarray          # (nb_cols,) uint64
    # per column and frame, the layer sets (`frame_layers`); A's columns numbered
    a_index: np.ndarray        # (nx, ny) int64, -1 where empty
    a_cf: np.ndarray           # (na_cols, w) uint64 frame words of each numbered column
    a_layers: np.ndarray       # (na_cols, tau + 1, nzw) uint64, the last row the frames' OR
    b_layers: np.ndarray       # (nb_cols, tau + 1, nzw) uint64

    @cached_property
    def field(self) -> np.ndarray:
        """``(nx, ny, nz, w) uint64``: A's frame words at every voxel of the field (zero where
        A is never). Made when first asked for: the stage reads the column tables only (the
        plain kernel `kernels.verify_fidelity` and the tests read this)."""
        return kernels.dense_or(self.a_mhv.ijk.astype(np.int64),
                                np.ascontiguousarray(self.a_mhv.frames, dtype=np.uint64),
                                self.org, self.shape)

    @property
    def nbytes(self) -> int:
        return int(8 * int(np.prod(self.shape)) * self.a_mhv.frames.shape[1]
                   + self.zlo.nbytes * 2 + self.rows.nbytes
                   + self.a_colz.nbytes + self.a_colf.nbytes + self.b_colz.nbytes
                   + self.b_colf.nbytes + self.a_sig.nbytes + self.a_win.nbytes
                   + self.a_win2.nbytes
                   + self.b_sig.nbytes + self.a_index.nbytes + self.a_cf.nbytes
                   + self.a_layers.nbytes + self.b_layers.nbytes)


def bit_rows(occ: np.ndarray) -> np.ndarray:
    """``(nx, ceil(ny / 64)) uint64`` bit rows of a boolean ``(nx, ny)`` map (bit y of row x)."""
    nx, ny = occ.shape
    nw = max(1, (ny + 63) // 64)
    pad = np.zeros((nx, nw * 64), dtype=bool)
    pad[:, :ny] = occ
    return np.packbits(pad, axis=1, bitorder="little").view("<u8").astype(np.uint64)


def fidelity_field(mhv: MHV, a_part, b_part, bcols: Columns, *,
                   like: FidelityField | None = None) -> FidelityField:
    """The tables of A's part `mhv` against B's columns `bcols` (parts named for the record).

    `like`: a field of the same A part (against other columns of B), whose A tables are taken
    as they are (they depend on A's part only): B's are made afresh.
    """
    if like is not None:
        lo, shape = like.org, like.shape
        b_colz, b_colf, b_layers, b_sig = _b_tables(bcols, lo, shape, mhv.tau)
        return dataclasses.replace(like, a_part=a_part, b_part=b_part, b_colz=b_colz,
                                   b_colf=b_colf, b_layers=b_layers, b_sig=b_sig)
    ijk = mhv.ijk.astype(np.int64)   # sorted by (i, j, k)
    if len(ijk):
        lo, hi = mhv.bounds
    else:
        lo, hi = np.zeros(3, np.int64), np.zeros(3, np.int64)
    shape = tuple(int(v) for v in (hi - lo + 1))
    frames = np.ascontiguousarray(mhv.frames, dtype=np.uint64)
    zlo, zhi, a_colz, a_colf, a_index, a_cf, a_layers, a_sig = field_tables(
        ijk, frames, lo, shape, mhv.tau)
    b_colz, b_colf, b_layers, b_sig = _b_tables(bcols, lo, shape, mhv.tau)
    return FidelityField(a_part, b_part, lo, mhv, shape, zlo, zhi, bit_rows(zhi >= 0), a_colz,
                          a_colf, b_colz, b_colf, a_sig,
                          window_or(a_sig, TILE), window_or(a_sig, 2 * TILE), b_sig,
                          a_index, a_cf,
                          a_layers, b_layers)


def _b_tables(bcols: Columns, lo, shape, tau: int):
    """``(b_colz, b_colf, b_layers, b_sig)`` of `FidelityField`: B's columns `bcols` in the
    layers of A's field (lower corner `lo`, `shape`)."""
    return source_tables(bcols.col_start, bcols.vz, bcols.vf, int(lo[2]), int(shape[2]), tau)


@dataclass(frozen=True, eq=False)
class FidelityStage:
    """Per candidate, tiles of B's placed columns against OR-windows of A's columns by
    (layer block, frame block) signatures, then column pairs by per-frame layer sets, the last
    clash tried first; one field per forbidden pair of parts."""

    constraint: Fidelity
    fields: tuple[FidelityField, ...]
    columns: tuple                       # key of B's column table of each field
    name: str = "fidelity"
    window_bytes_per_cell: int = 0

    @property
    def nbytes(self) -> int:
        return sum(ff.nbytes for ff in self.fields)

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        cand = candidates.as_list()
        placer = rotation.placer
        for ff, key in zip(self.fields, self.columns):
            if len(cand) == 0:
                break
            # only B's columns that can land on A's field at a translation of the window
            ptxy, psrc, cols = placer.part_within(key, ff.org[:2], ff.a_sig.shape, rotation.s,
                                                  rotation.window)
            if len(ptxy) == 0:
                continue
            # no prefilter of overlapping footprints by runs: the tiles reject those
            # candidates as fast (measured), without a window-sized mask per field
            b_lo, b_src, image, tiles, extent, sup, sup_extent = placed_signatures(
                ptxy, psrc, ff.b_sig, TILE)
            cand = kernels.keep_rows(cand, verify(
                cand, rotation.s, b_lo - ff.org[:2], image, tiles, extent, sup, sup_extent,
                b_src, ff.b_colf, ff.b_layers, ff.a_sig, ff.a_win, ff.a_win2, ff.a_index,
                ff.a_cf, ff.a_layers))
        return candidates.with_list(cand)


def prepare(setup: Setup, c: Fidelity) -> FidelityStage:
    fields, keys = [], []
    of_a: dict = {}   # A's part -> its first field: pairs with the same A part share A's tables
    for pa, pb in c.pairs:
        key = setup.b.part(pb)
        a_key = None if pa in (None, "*") else pa
        ff = fidelity_field(setup.problem.A.part(pa), pa, pb, setup.b[key],
                            like=of_a.get(a_key))
        of_a.setdefault(a_key, ff)
        fields.append(ff)
        keys.append(key)
    return FidelityStage(c, tuple(fields), tuple(keys))
