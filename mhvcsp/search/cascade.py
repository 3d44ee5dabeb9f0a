"""The fast cascade: a key problem prepared once, then evaluated rotation by rotation.

For a rotation ``phi_k`` B is placed once, at grid translation ``(0, 0)``, as a *column map*:
`mhvcsp.geometry.placement.place_columns` (the column map of `place_mhv`) applied to B's footprint
(one voxel per column, carrying the column's id) says which source column every target column
copies. Yaw does not change a column, so every part of B follows from that map without moving
a voxel, and the grid translation
``(i, j)`` is the exact integer shift ``(s i, s j)`` of it (``s = step_xy / pitch``;
`place_mhv` quantises translations so that this holds to the bit).

Per rotation the constraints are applied from the cheapest and most selective on:

1. window: translations where the bounding boxes can touch (within the contact reach);
2. bounds: analytic, on ``(L, theta_A, theta_B)``;
3. interaction: the translations with a contacting pair and those with a *bad* pair (one whose
   ``pairs_ok`` is false) over the whole window at once, as Minkowski differences of y-runs of
   A's dilated volume (per temporal group) and of B's placed volume, layer by layer
   (`mhvcsp.search.runs`); for the per-frame modes ("always", "sometimes") the same, frame by
   frame: A's dilated voxels of frame t against B's placed voxels of frame t, the window bit
   sets ANDed ("always") or ORed ("sometimes") over the frames;
4. fidelity: per candidate, tiles of B's placed columns against OR-windows of A's columns by
   (layer block, frame block) signatures, then column pairs by per-frame layer sets, the last
   clash tried first (`mhvcsp.search.fidelity`);
5. visibility: cone tests of voxel centres culled by two levels of bounding spheres; B's are
   its unplaced bricks moved rigidly (`mhvcsp.search.cones`); occlusion by the reference on
   the few left;
6. any other constraint value: its reference ``holds`` on the survivors.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from ..constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility, cone_of
from ..geometry.placement import Pose, place_columns, split_translation
from ..geometry.rigid import rotation_2d, signed_angle_deg
from ..geometry.placement import rotation_of  # rotation_2d cached per angle, shared with place_columns
from ..errors import ResourceError
from ..volumes.mhv import MHV
from . import cones, fidelity, kernels, runs
from .grid import Window, grid_steps

__all__ = ["Prepared", "prepare", "evaluate_rotation", "RotationResult", "estimate_memory",
           "memory_floor"]


# ---------------------------------------------------------------------------------------------
# B: columns
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Columns:
    """One part of B (unplaced) as columns: the arrays of `mhvcsp.search.kernels`."""

    footprint: MHV             # one voxel per column at k = 0, t_start = the column's id
    col_start: np.ndarray      # (ncols + 1,) int64
    vz: np.ndarray             # (nv,) int64 layer
    vg: np.ndarray             # (nv,) int64 group (0 unless an interaction needs groups)
    vf: np.ndarray             # (nv, w) uint64 frame words
    ijk: np.ndarray            # (nv, 3) int64 source voxel indices (column order)


def _footprint(cols_ij: np.ndarray, like: MHV, name: str) -> MHV:
    """One voxel per column ``cols_ij (n, 2)``, carrying the column's id in ``t_start``.

    `place_mhv` copies ``t_start`` from source to target, so placing this tells which source
    column every target column takes: the column map of the placement.
    """
    n = len(cols_ij)
    ijk = np.zeros((n, 3), dtype=np.int32)
    ijk[:, :2] = cols_ij
    ids = np.arange(n, dtype=np.int32)
    return MHV(pitch=like.pitch, tau=like.tau, ijk=ijk, t_start=ids, t_end=ids,
               frames=np.zeros((n, 1), np.uint64), facing=like.facing, name=name)


def _columns(mhv: MHV, groups: np.ndarray | None) -> _Columns:
    ijk = mhv.ijk.astype(np.int64)  # sorted by (i, j, k): every column is contiguous
    n = len(ijk)
    new = np.ones(n, dtype=bool)
    new[1:] = np.any(ijk[1:, :2] != ijk[:-1, :2], axis=1)
    starts = np.flatnonzero(new)
    col_start = np.append(starts, n).astype(np.int64)
    vg = np.zeros(n, np.int64) if groups is None else groups.astype(np.int64)
    return _Columns(_footprint(ijk[starts, :2], mhv, f"{mhv.name}/columns"), col_start,
                    np.ascontiguousarray(ijk[:, 2]), np.ascontiguousarray(vg),
                    np.ascontiguousarray(mhv.frames, dtype=np.uint64), ijk)


_INTERIOR: "weakref.WeakKeyDictionary[MHV, tuple]" = weakref.WeakKeyDictionary()

def _column_interior(mhv: MHV) -> tuple[np.ndarray, np.ndarray]:
    """``(columns (n, 2) int64, interior (n,) bool)``: the sorted distinct columns of `mhv` and
    which of them have all 8 neighbour columns; cached per MHV (the memory floor and `prepare`
    both need it, and worker processes inherit what the parent computed).

    The placed bounding box of a volume is that of its placed boundary columns: the target of an
    interior column has all its 8 neighbours filled (each samples a point within one voxel of the
    source column, so inside one of its 8 neighbours).
    """
    hit = _INTERIOR.get(mhv)
    if hit is not None:
        return hit
    ij = mhv.ijk[:, :2].astype(np.int64)  # sorted: unique columns where (i, j) changes
    if len(ij):
        new = np.ones(len(ij), dtype=bool)
        new[1:] = np.any(ij[1:] != ij[:-1], axis=1)
        ij = ij[new]
    full = np.ones(len(ij), dtype=bool)
    if len(ij):
        lo = ij.min(axis=0) - 1
        shape = tuple(ij.max(axis=0) - lo + 2)
        occ = np.zeros(shape, dtype=bool)
        occ[ij[:, 0] - lo[0], ij[:, 1] - lo[1]] = True
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                full &= occ[ij[:, 0] - lo[0] + di, ij[:, 1] - lo[1] + dj]
    _INTERIOR[mhv] = (ij, full)
    return ij, full


def _boundary_columns(mhv: MHV) -> np.ndarray:
    """(n, 2) int64: columns of `mhv` with a missing 8-neighbour column (`_column_interior`)."""
    ij, full = _column_interior(mhv)
    return ij[~full]


# ---------------------------------------------------------------------------------------------
# A: dense fields
# ---------------------------------------------------------------------------------------------
def _unique_rows_inverse(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique rows of a small-valued 2-D array and the inverse, via 1-D keys."""
    rows = np.asarray(rows)
    if rows.shape[0] == 0 or rows.shape[1] == 0:
        return np.unique(rows, axis=0, return_inverse=True)[0], np.zeros(len(rows), np.int64)
    r = rows.astype(np.int64)
    lo = r.min(axis=0)
    span = r.max(axis=0) - lo + 1
    if np.prod(span.astype(float)) > 2.0 ** 62:
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        return uniq, inv.reshape(-1)
    key = np.zeros(len(r), dtype=np.int64)
    for c in range(r.shape[1]):
        key = key * span[c] + (r[:, c] - lo[c])
    size = float(np.prod(span.astype(float)))
    if size > 4 * len(r) + 4096:
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        return rows[first], inv.reshape(-1)
    # few possible keys (temporal classes: t_start, t_end < tau): rank them without sorting
    present = np.zeros(int(size), dtype=bool)
    present[key] = True
    uniq = np.flatnonzero(present)
    rank = np.cumsum(present, dtype=np.int64) - 1
    out = np.empty((len(uniq), r.shape[1]), dtype=np.int64)
    for c in range(r.shape[1] - 1, -1, -1):
        out[:, c] = uniq % span[c] + lo[c]
        uniq = uniq // span[c]
    return out.astype(rows.dtype), rank[key]


def _dense_or(keys_xyz: np.ndarray, values: np.ndarray, lo: np.ndarray,
              shape: tuple[int, int, int]) -> np.ndarray:
    """Dense ``shape + (w,)`` uint64 array with the OR of `values (n, w)` at each cell."""
    w = values.shape[1]
    out = np.zeros(shape + (w,), dtype=np.uint64)
    if len(keys_xyz) == 0:
        return out
    rel = keys_xyz - lo
    lin = (rel[:, 0] * shape[1] + rel[:, 1]) * shape[2] + rel[:, 2]
    kernels.scatter_or(out.reshape(-1, w), lin, np.ascontiguousarray(values, dtype=np.uint64))
    return out


@dataclass(frozen=True, eq=False)
class _InteractionData:
    constraint: Interaction
    b_part: str | None
    # A side
    org: np.ndarray            # (3,) int64 lower corner of the dilated field
    gfield: np.ndarray         # (nx, ny, nz, nwg) uint64 A-group bit sets
    ffield: np.ndarray         # (nx, ny, nz, nwf) or (1, 1, 1, nwf) frame words
    a_xy: np.ndarray           # (na, 2) int64 dilated voxels sorted by (z, group)
    a_z0: int
    layer_group_start: np.ndarray  # (nz, m + 1) int64
    # B side
    badmask: np.ndarray        # (n_bgroups, nwg) uint64
    good_groups: np.ndarray    # flattened A groups pairing well with each B group
    good_start: np.ndarray     # (n_bgroups + 1,) int64
    zlo: np.ndarray            # (nx, ny) lowest non-empty layer of each field column
    zhi: np.ndarray            # (nx, ny) highest (zlo > zhi: empty column)
    mode: int                  # 0 pairs, 1 always, 2 sometimes
    full: np.ndarray           # (nwf,) uint64 all frames
    reach: int                 # max |d| of the contact neighbourhood, voxels
    # runs (`mhvcsp.search.runs`) of the dilated field: any A voxel, and per B group the bad ones
    good_runs: tuple = ()      # per B group: (runs, start, z0) or None (no good partner)
    bad_runs: tuple = ()       # per B group: (runs, start, z0) or None (no bad partner)
    good_counts: np.ndarray = None   # (n_bgroups, nz) float64 runs per layer of good_runs
    bad_counts: np.ndarray = None    # the same of bad_runs (0 where None)
    # per-frame modes: A's dilated runs of every frame, ``(runs, start (tau, nz + 1))``, and B's
    # voxels once per frame they are occupied in, ``(col_start, vz, frame)`` (`_frame_columns`)
    frame_runs: tuple = ()
    b_frames: tuple = ()

    @property
    def n_bgroups(self) -> int:
        return int(self.badmask.shape[0])

    @property
    def nbytes(self) -> int:
        runs = {id(r): r for r in self.good_runs + self.bad_runs if r is not None}.values()
        return int(self.gfield.nbytes + self.ffield.nbytes + self.a_xy.nbytes
                   + self.layer_group_start.nbytes
                   + sum(r[0].nbytes + r[1].nbytes for r in runs if r)
                   + sum(a.nbytes for a in self.frame_runs + self.b_frames))


def _frame_columns(mhv: MHV, col_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B's voxels repeated once per frame they are occupied in, still grouped by column.

    ``(col_start (ncols + 1,), vz (ne,), frame (ne,))`` int64, for `runs.column_runs` with one
    group per frame; `col_start` are the columns of `_columns` (voxel rows).
    """
    v, t = np.nonzero(mhv.occupancy)          # sorted by voxel: columns stay contiguous
    starts = np.searchsorted(v, col_start).astype(np.int64)
    return (starts, np.ascontiguousarray(mhv.ijk[v, 2], dtype=np.int64),
            np.ascontiguousarray(t, dtype=np.int64))


def _dilated_frame_runs(a: MHV, offsets: np.ndarray, z0: int, nz: int):
    """``(runs, start (tau, nz + 1))``: `runs.voxel_runs` of A's voxels of each frame dilated by
    the contact neighbourhood, concatenated (``start`` indexes the concatenation)."""
    occ = a.occupancy
    aijk = a.ijk.astype(np.int64)
    out, starts, n = [], np.zeros((a.tau, nz + 1), dtype=np.int64), 0
    for t in range(a.tau):
        at = aijk[occ[:, t]]
        r, st = runs.voxel_runs((at[:, None, :] + offsets[None, :, :]).reshape(-1, 3), z0, nz)
        out.append(r)
        starts[t] = st + n
        n += len(r)
    allr = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    return np.ascontiguousarray(allr, dtype=np.int64), starts


def _layer_counts(field_runs: list, nz: int) -> np.ndarray:
    """``(len(field_runs), nz) float64``: runs per layer of each group's field (0 for None)."""
    out = np.zeros((len(field_runs), nz), dtype=np.float64)
    for g, fr in enumerate(field_runs):
        if fr is not None:
            out[g] = np.diff(fr[1])
    return out


def _interaction_data(problem: KeyProblem, c: Interaction) -> tuple[_InteractionData, np.ndarray]:
    """The A-side fields of an interaction and the B-side group of every B interest voxel."""
    a = problem.A.part(c.parts[0])
    b = problem.B.part(c.parts[1])
    tau = problem.tau
    offsets = c.tol.contact_offsets(problem.pitch).astype(np.int64)
    reach = int(np.abs(offsets).max()) if len(offsets) else 0
    # temporal classes, then groups of classes with the same partners (pairs_ok is THE predicate)
    ca, inv_a = _unique_rows_inverse(np.stack([a.t_start, a.t_end], 1).astype(np.int64)
                                     if len(a) else np.zeros((0, 2), np.int64))
    cb, inv_b = _unique_rows_inverse(np.stack([b.t_start, b.t_end], 1).astype(np.int64)
                                     if len(b) else np.zeros((0, 2), np.int64))
    if len(ca) and len(cb):
        ok = np.asarray(c.type.pairs_ok(ca[:, None, 0], ca[:, None, 1], cb[None, :, 0],
                                        cb[None, :, 1], tau=tau, frames_tol=c.tol.frames),
                        dtype=bool)
    else:
        ok = np.zeros((len(ca), len(cb)), dtype=bool)
    rows, group_of_ca = _unique_rows_inverse(ok.astype(np.uint8)) if len(ca) else (
        np.zeros((0, len(cb)), np.uint8), np.zeros(0, np.int64))
    cols, group_of_cb = _unique_rows_inverse(rows.T) if len(cb) else (
        np.zeros((0, len(rows)), np.uint8), np.zeros(0, np.int64))
    M = cols.T.astype(bool)               # (m A groups, n B groups)
    m, nbg = M.shape
    nwg = max(1, (m + 63) // 64)
    badmask = np.zeros((max(nbg, 1), nwg), dtype=np.uint64)
    good_lists = []
    for gb in range(nbg):
        for g in np.flatnonzero(~M[:, gb]):
            badmask[gb, g // 64] |= np.uint64(1) << np.uint64(g % 64)
        good_lists.append(np.flatnonzero(M[:, gb]))
    good_start = np.zeros(max(nbg, 1) + 1, dtype=np.int64)
    if nbg:
        good_start[1:nbg + 1] = np.cumsum([len(g) for g in good_lists])
    good_groups = (np.concatenate(good_lists).astype(np.int64) if good_lists
                   else np.zeros(0, np.int64))

    ga = group_of_ca[inv_a] if len(a) else np.zeros(0, np.int64)
    gb_vox = group_of_cb[inv_b] if len(b) else np.zeros(0, np.int64)
    # dilated A: every a + d with a's group, as dense fields: A's bits ORed in at every offset
    aijk = a.ijk.astype(np.int64)
    mode = {"always": 1, "sometimes": 2}.get(c.type.mode, 0) if c.type.per_frame else 0
    nwf = a.frames.shape[1]
    if len(aijk) and len(offsets):
        a_lo, a_hi = a.bounds
        lo = a_lo + offsets.min(axis=0)
        hi = a_hi + offsets.max(axis=0)
    else:
        lo = np.zeros(3, np.int64)
        hi = -np.ones(3, np.int64)
    shape = tuple(int(v) for v in (hi - lo + 1).clip(min=1))
    gfield = np.zeros(shape + (nwg,), dtype=np.uint64)
    ffield = (np.zeros(shape + (nwf,), dtype=np.uint64) if mode
              else np.zeros((1, 1, 1, nwf), dtype=np.uint64))
    if len(aijk) and len(offsets):
        core = tuple(int(v) for v in a_hi - a_lo + 1)
        bits = np.zeros((len(aijk), nwg), dtype=np.uint64)
        bits[np.arange(len(aijk)), ga // 64] = np.uint64(1) << (ga % 64).astype(np.uint64)
        fields = [(gfield, _dense_or(aijk, bits, a_lo, core))]
        if mode:
            fields.append((ffield, _dense_or(aijk, np.ascontiguousarray(a.frames,
                                                                        dtype=np.uint64),
                                             a_lo, core)))
        for d in offsets:
            o = a_lo + d - lo
            sl = tuple(slice(int(o[i]), int(o[i]) + core[i]) for i in range(3))
            for out, base in fields:
                out[sl] |= base
    full = np.zeros(nwf, dtype=np.uint64)
    for t in range(tau):
        full[t // 64] |= np.uint64(1) << np.uint64(t % 64)
    # voting lists: the cells of every group bit, sorted by (z, g, x, y) through one int64 key
    if len(aijk) and len(offsets):
        nx, ny, nz = shape
        keys = []
        for g in range(m):
            has = ((gfield[..., g // 64] >> np.uint64(g % 64)) & np.uint64(1)).astype(bool)
            idx = np.flatnonzero(np.transpose(has, (2, 0, 1)))   # (z, x, y) order
            keys.append((idx // (nx * ny) * m + g) * (nx * ny) + idx % (nx * ny))
        key = keys[0] if m == 1 else np.sort(np.concatenate(keys))
        a_z0 = int(lo[2])
        zg = key // (nx * ny)
        xy = key % (nx * ny)
        uniq = np.stack([xy // ny + lo[0], xy % ny + lo[1]], axis=1)
        bounds_ = np.searchsorted(zg, np.arange(nz * m + 1))
        layer_group_start = np.empty((nz, m + 1), dtype=np.int64)
        # start of (z, g) for g = 0..m-1; column m is the end of layer z's last group
        for g in range(m + 1):
            layer_group_start[:, g] = bounds_[np.arange(nz) * m + g]
        a_xy = np.ascontiguousarray(uniq[:, :2])
    else:
        a_z0 = 0
        layer_group_start = np.zeros((1, m + 1), dtype=np.int64)
        a_xy = np.zeros((0, 2), np.int64)
    occ = gfield.any(axis=3)
    contact_runs = runs.field_runs(occ, lo)
    good_runs, bad_runs = [], []
    for gb in range(badmask.shape[0]):
        if mode or not badmask[gb].any():   # every partner is good
            good_runs.append(contact_runs)
            bad_runs.append(None)
            continue
        good = np.zeros(occ.shape, dtype=bool)
        bad = np.zeros(occ.shape, dtype=bool)
        goodmask = np.zeros(nwg, dtype=np.uint64)
        for g in np.flatnonzero(M[:, gb]) if gb < nbg else ():
            goodmask[g // 64] |= np.uint64(1) << np.uint64(g % 64)
        for w in range(nwg):
            good |= (gfield[..., w] & goodmask[w]) != 0
            bad |= (gfield[..., w] & badmask[gb, w]) != 0
        good_runs.append(runs.field_runs(good, lo) if good.any() else None)
        bad_runs.append(runs.field_runs(bad, lo) if bad.any() else None)
    has = occ.any(axis=2)
    zlo = np.where(has, np.argmax(occ, axis=2), 1).astype(np.int64)
    zhi = np.where(has, occ.shape[2] - 1 - np.argmax(occ[:, :, ::-1], axis=2), 0).astype(np.int64)
    frame_runs, b_frames = (), ()
    if mode:
        frame_runs = _dilated_frame_runs(a, offsets, int(lo[2]), shape[2])
        ijk_b = b.ijk.astype(np.int64)
        new = np.ones(len(ijk_b), dtype=bool)
        new[1:] = np.any(ijk_b[1:, :2] != ijk_b[:-1, :2], axis=1)
        b_frames = _frame_columns(b, np.append(np.flatnonzero(new), len(ijk_b)))
    data = _InteractionData(
        constraint=c, zlo=zlo, zhi=zhi, b_part=c.parts[1], org=lo.astype(np.int64), gfield=gfield, ffield=ffield,
        a_xy=a_xy, a_z0=a_z0, layer_group_start=layer_group_start, badmask=badmask,
        good_groups=good_groups, good_start=good_start, mode=mode, full=full, reach=reach,
        good_runs=tuple(good_runs), bad_runs=tuple(bad_runs),
        good_counts=_layer_counts(good_runs, shape[2]), bad_counts=_layer_counts(bad_runs, shape[2]),
        frame_runs=frame_runs,
        b_frames=b_frames)
    return data, gb_vox


@dataclass(frozen=True, eq=False)
class _FidelityField:
    a_part: str | None
    b_part: str | None
    org: np.ndarray
    field: np.ndarray          # (nx, ny, nz, w) uint64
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
    a_win: np.ndarray          # (nx + TILE - 1, ny + TILE - 1) uint64, `fidelity.window_or`
    b_sig: np.ndarray          # (nb_cols,) uint64
    # per column and frame, the layer sets (`fidelity.frame_layers`); A's columns numbered
    a_index: np.ndarray        # (nx, ny) int64, -1 where empty
    a_cf: np.ndarray           # (na_cols, w) uint64 frame words of each numbered column
    a_layers: np.ndarray       # (na_cols, tau, nzw) uint64
    b_layers: np.ndarray       # (nb_cols, tau, nzw) uint64

    @property
    def nbytes(self) -> int:
        return int(self.field.nbytes + self.zlo.nbytes * 2 + self.rows.nbytes
                   + self.a_colz.nbytes + self.a_colf.nbytes + self.b_colz.nbytes
                   + self.b_colf.nbytes + self.a_sig.nbytes + self.a_win.nbytes
                   + self.b_sig.nbytes + self.a_index.nbytes + self.a_cf.nbytes
                   + self.a_layers.nbytes + self.b_layers.nbytes)


def _bit_rows(occ: np.ndarray) -> np.ndarray:
    """``(nx, ceil(ny / 64)) uint64`` bit rows of a boolean ``(nx, ny)`` map (bit y of row x)."""
    nx, ny = occ.shape
    nw = max(1, (ny + 63) // 64)
    pad = np.zeros((nx, nw * 64), dtype=bool)
    pad[:, :ny] = occ
    return np.packbits(pad, axis=1, bitorder="little").view("<u8").astype(np.uint64)


def _fidelity_field(mhv: MHV, a_part, b_part, bcols: _Columns) -> _FidelityField:
    ijk = mhv.ijk.astype(np.int64)   # sorted by (i, j, k)
    if len(ijk):
        lo, hi = mhv.bounds
    else:
        lo, hi = np.zeros(3, np.int64), np.zeros(3, np.int64)
    shape = tuple(int(v) for v in (hi - lo + 1))
    frames = np.ascontiguousarray(mhv.frames, dtype=np.uint64)
    fieldv = _dense_or(ijk, frames, lo, shape)
    zlo, zhi, a_colz, a_colf, a_index, a_cf, a_layers = fidelity.field_tables(
        np.ascontiguousarray(ijk - lo), frames, *shape, mhv.tau)
    b_colz, b_colf, b_layers = fidelity.source_tables(bcols.col_start, bcols.vz, bcols.vf,
                                                      int(lo[2]), shape[2], mhv.tau)
    a_sig = fidelity.column_signatures(fieldv, mhv.tau)
    b_sig = fidelity.source_signatures(bcols.col_start, bcols.vz, bcols.vf, int(lo[2]), shape[2],
                                       mhv.tau)
    return _FidelityField(a_part, b_part, lo, fieldv, zlo, zhi, _bit_rows(zhi >= 0), a_colz,
                          a_colf, b_colz, b_colf, a_sig,
                          fidelity.window_or(a_sig, fidelity.TILE), b_sig, a_index, a_cf,
                          a_layers, b_layers)


# ---------------------------------------------------------------------------------------------
# the prepared problem
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Prepared:
    """A key problem with everything that does not depend on the rotation computed once.

    Plain arrays and the problem itself: cheap to send to worker processes or Dask workers.
    """

    problem: KeyProblem
    s: int
    n_rot: int
    rotations: tuple[int, ...]
    window: Window | None
    reach: int
    boundary: MHV                  # footprint of the boundary columns of B's whole MHV
    b_columns: dict                # part name (None = whole) -> _Columns
    stages: tuple                  # ("bounds" | "interaction" | ..., payload) in applied order
    a_lo: np.ndarray               # (3,) A whole bounding box (voxels, inclusive)
    a_hi: np.ndarray
    b_z: tuple[int, int]
    frac_ok: bool = True
    extra_bytes: int = 0
    stage_names: tuple = field(default=())
    windows: dict = field(default_factory=dict)   # k -> (i0, i1, j0, j1) or None
    b_maps: dict = field(default_factory=dict)    # part key -> (whole columns,) part column or -1
    vote_pairs: dict = field(default_factory=dict)  # interaction key -> `_vote_pairs`
    _cache: dict = field(default_factory=dict, repr=False)


def _column_map(whole_ij: np.ndarray, part_ij: np.ndarray) -> np.ndarray:
    """``(len(whole_ij),) int64``: row of each whole column in `part_ij` (both sorted, unique,
    the part's columns a subset of the whole's), -1 where the part has no voxel."""
    out = np.full(len(whole_ij), -1, dtype=np.int64)
    if len(part_ij):
        lo = whole_ij.min(axis=0)
        span = whole_ij.max(axis=0) - lo + 1
        kw = (whole_ij[:, 0] - lo[0]) * span[1] + (whole_ij[:, 1] - lo[1])
        kp = (part_ij[:, 0] - lo[0]) * span[1] + (part_ij[:, 1] - lo[1])
        out[np.searchsorted(kw, kp)] = np.arange(len(part_ij), dtype=np.int64)
    return out


def _order_constraints(constraints) -> list:
    rank = {Bounds: 0, Interaction: 1, Fidelity: 2, Visibility: 3}
    indexed = list(enumerate(constraints))
    indexed.sort(key=lambda ic: (rank.get(type(ic[1]), 4), ic[0]))
    return [c for _, c in indexed]


def prepare(problem: KeyProblem, *, window: Window | None = None) -> Prepared:
    """Precompute the fields of A and the column tables of B for `problem`."""
    if not isinstance(problem, KeyProblem):
        raise TypeError(f"search needs a KeyProblem, got {type(problem).__name__}")
    s, n_rot = grid_steps(problem.pitch, float(problem.step_xy), float(problem.step_deg),
                          name=problem.name)
    if window is not None and not isinstance(window, Window):
        raise TypeError("window must be a mhvcsp.search.Window(i=(lo, hi), j=(lo, hi)) or None")
    rotations = tuple(range(n_rot)) if window is None or window.rotations is None else tuple(
        k for k in window.rotations if 0 <= k < n_rot)
    B = problem.B
    whole = B.whole
    boundary = _footprint(_boundary_columns(whole), whole, "B/boundary")
    b_columns: dict = {}
    stages = []
    reach = 0
    extra = 0
    for c in _order_constraints(problem.constraints):
        if isinstance(c, Bounds):
            stages.append(("bounds", c))
        elif isinstance(c, Interaction):
            data, groups = _interaction_data(problem, c)
            reach = max(reach, data.reach)
            key = ("interaction", len(stages))
            b_columns[key] = _columns(B.part(c.parts[1]), groups)
            stages.append(("interaction", (data, key)))
            extra += data.nbytes
        elif isinstance(c, Fidelity):
            fields = []
            for pa, pb in c.pairs:
                pb_key = None if pb in (None, "*") else pb
                if pb_key not in b_columns:
                    b_columns[pb_key] = _columns(B.part(pb), None)
                ff = _fidelity_field(problem.A.part(pa), pa, pb, b_columns[pb_key])
                fields.append(ff)
                extra += ff.nbytes
            stages.append(("fidelity", (c, tuple(fields))))
        elif isinstance(c, Visibility):
            c._check_frames(problem)
            stages.append(("visibility", c))
        else:
            stages.append(("reference", c))
    if None not in b_columns:
        b_columns[None] = _columns(whole, None)
    a = problem.A.whole
    prep = Prepared(
        problem=problem, s=s, n_rot=n_rot, rotations=rotations, window=window, reach=reach,
        boundary=boundary, b_columns=b_columns, stages=tuple(stages),
        a_lo=a.bounds[0].astype(np.int64), a_hi=a.bounds[1].astype(np.int64),
        b_z=(int(whole.bounds[0][2]), int(whole.bounds[1][2])), extra_bytes=extra,
        stage_names=tuple(("window",) + tuple(
            st[1].name if st[0] == "reference" else st[0] for st in stages)),
    )
    for kind, payload in stages:
        if kind == "interaction":
            prep.vote_pairs[payload[1]] = _vote_pairs(payload[0], b_columns[payload[1]])
    whole_ij = b_columns[None].footprint.ijk[:, :2].astype(np.int64)
    for key, cols in b_columns.items():
        if key is not None:
            prep.b_maps[key] = _column_map(whole_ij, cols.footprint.ijk[:, :2].astype(np.int64))
    prep.windows.update({k: _window_ranges(prep, _Placer(prep, k).boundary()) for k in rotations})
    return prep


# ---------------------------------------------------------------------------------------------
# one rotation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RotationResult:
    """Survivors of one rotation: counts per stage and the solutions' grid indices."""

    k: int
    counts: tuple[int, ...]
    i: np.ndarray
    j: np.ndarray


def _window_ranges(prep: Prepared, txy: np.ndarray) -> tuple[int, int, int, int] | None:
    """Inclusive translation index ranges where the boxes can touch, or None if empty."""
    s, r = prep.s, prep.reach
    if len(txy) == 0:
        return None
    bz0, bz1 = prep.b_z
    if bz0 > prep.a_hi[2] + r or bz1 < prep.a_lo[2] - r:
        return None
    blo = txy.min(axis=0)
    bhi = txy.max(axis=0)
    i0 = int(-((-(prep.a_lo[0] - r - bhi[0])) // s))
    i1 = int((prep.a_hi[0] + r - blo[0]) // s)
    j0 = int(-((-(prep.a_lo[1] - r - bhi[1])) // s))
    j1 = int((prep.a_hi[1] + r - blo[1]) // s)
    if prep.window is not None:
        i0, i1 = prep.window.i
        j0, j1 = prep.window.j
    if i0 > i1 or j0 > j1:
        return None
    return i0, i1, j0, j1


class _Placer:
    """B placed at rotation `k`, grid translation (0, 0): column maps made on demand."""

    def __init__(self, prep: Prepared, k: int) -> None:
        problem = prep.problem
        c = problem.A.root
        self.prep = prep
        self.pose = Pose(c[0], c[1], k * float(problem.step_deg))
        self._cache: dict = {}

    def rotation(self) -> np.ndarray:
        """``rotation_2d`` of the rotation (2, 2), from the cache `place_columns` fills."""
        return rotation_of(self.pose.phi)

    def _place(self, footprint: MHV) -> tuple[np.ndarray, np.ndarray]:
        # the column map of `place_mhv`: a footprint's rows are its columns, so the source
        # column of a target is the id `place_mhv` would copy into its t_start
        return place_columns(footprint, pivot=self.prep.problem.pivot, pose=self.pose)

    def boundary(self) -> np.ndarray:
        """(n, 2) target columns of B's boundary: their box is the placed box of B."""
        if "boundary" not in self._cache:
            self._cache["boundary"] = self._place(self.prep.boundary)[0]
        return self._cache["boundary"]

    def rows(self, txy: np.ndarray):
        """`kernels.footprint_rows` of placed columns `txy`, cached with them."""
        key = ("rows", id(txy))
        if key not in self._cache:
            self._cache[key] = kernels.footprint_rows(txy)
        return self._cache[key]

    def part(self, key):
        """``(txy, src, columns)`` of B's part `key` (see `mhvcsp.search.kernels`).

        Only the whole B is placed: a target column copies the source column its centre falls
        in, whatever else is there, so a part's column map is the whole's restricted to the
        part's columns (the same rows, in the same order, as placing the part).
        """
        if key not in self._cache:
            cols = self.prep.b_columns[key]
            if key is None:
                self._cache[key] = self._place(cols.footprint) + (cols,)
            else:
                txy, src, _ = self.part(None)
                self._cache[key] = kernels.restrict_columns(txy, src, self.prep.b_maps[key]) + (
                    cols,)
        return self._cache[key]


def evaluate_rotation(prep: Prepared, k: int) -> RotationResult:
    """Every stage of the cascade for rotation index `k`; exact on the grid."""
    problem = prep.problem
    nstages = len(prep.stage_names)
    placer = _Placer(prep, k)
    rng = prep.windows[k]
    if rng is None:
        return RotationResult(k, (0,) * nstages, np.zeros(0, np.int64), np.zeros(0, np.int64))
    i0, i1, j0, j1 = rng
    ni, nj = i1 - i0 + 1, j1 - j0 + 1
    win_lo = np.array([i0, j0], dtype=np.int64)
    counts = [ni * nj]
    mask = np.ones((ni, nj), dtype=bool)
    irregular = _irregular(prep, i0, i1, j0, j1)
    cand = None  # (n, 2) grid indices, once the mask has been turned into a list
    bounded = False   # True once the mask is not all True

    def as_list():
        ii, jj = np.nonzero(mask)
        return np.stack([ii + i0, jj + j0], axis=1).astype(np.int64)

    for kind, payload in prep.stages:
        if counts[-1] == 0:
            counts.append(0)
            continue
        if kind == "bounds":
            bounded = True
            if cand is None:
                mask &= _bounds_mask(prep, payload, k, i0, i1, j0, j1)
            else:
                keep = _bounds_mask(prep, payload, k, i0, i1, j0, j1)
                cand = cand[keep[cand[:, 0] - i0, cand[:, 1] - j0]]
        elif kind == "interaction":
            data, key = payload
            ptxy, psrc, cols = placer.part(key)
            if cand is not None:
                mask = np.zeros((ni, nj), dtype=bool)
                mask[cand[:, 0] - i0, cand[:, 1] - j0] = True
                bounded = True
            bits, verify = _interaction_bits(data, prep.vote_pairs[key], ptxy, psrc, cols,
                                             prep.s, win_lo, mask, bounded)
            cand = runs.bits_to_list(bits, win_lo)
            if verify and len(cand):
                ok = kernels.verify_interaction(
                    cand, ptxy, psrc, cols.col_start, cols.vz, cols.vg, cols.vf, data.gfield,
                    data.org, data.badmask, data.ffield, data.mode, data.full, prep.s,
                    data.zlo, data.zhi)
                cand = cand[ok]
        elif kind == "fidelity":
            if cand is None:
                cand = as_list()
            _, fields = payload
            for ff in fields:
                if len(cand) == 0:
                    break
                ptxy, psrc, cols = placer.part(
                    None if ff.b_part in (None, "*") else ff.b_part)
                if len(ptxy) == 0:
                    continue
                # no prefilter of overlapping footprints by runs: the tiles reject those
                # candidates as fast (measured), without a window-sized mask per field
                b_lo, _, b_colmap = placer.rows(ptxy)
                image, tiles, extent = fidelity.placed_signatures(b_colmap, psrc, ff.b_sig,
                                                                  fidelity.TILE)
                cand = cand[fidelity.verify(
                    cand, prep.s, b_lo[:2] - ff.org[:2], image, tiles, extent, b_colmap, psrc,
                    ff.b_colf, ff.b_layers, ff.a_sig, ff.a_win, ff.a_index, ff.a_cf,
                    ff.a_layers, fidelity.TILE)]
        elif kind == "visibility":
            if cand is None:
                cand = as_list()
            cand = _visibility(prep, payload, k, cand, placer)
        else:  # any other constraint value: its reference on the survivors
            if cand is None:
                cand = as_list()
            keep = [payload.holds(problem, problem.grid_pose(int(a), int(b), k)) for a, b in cand]
            cand = cand[np.array(keep, dtype=bool)] if len(cand) else cand
        counts.append(int(mask.sum()) if cand is None else len(cand))
    if cand is None:
        cand = as_list()
    if irregular is not None and len(irregular):
        cand = _fix_irregular(prep, k, cand, irregular, rng)
        # the lists above are made in (i, j) order and filtered in order; these are not
        cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))] if len(cand) else cand
    return RotationResult(k, tuple(counts), cand[:, 0].copy(), cand[:, 1].copy())


INTERACTION_METHOD = "auto"
"""How the interaction stage finds its translations: ``"auto"`` (the cheaper, by estimated
operation counts), ``"votes"`` (votes of good pairs, then each candidate verified) or ``"runs"``
(Minkowski differences of runs for good and bad pairs). All three are exact. The per-frame
modes use per-frame runs except under ``"votes"`` (votes, then each candidate's frames verified:
the slower path, kept to test the other against)."""

# nanoseconds per operation of each kind, measured on the demo and the benchmark: a pair of
# voxels voted, a pair of runs met, a B column and a B voxel looked at per verified candidate
_COST_VOTE, _COST_RUNS, _COST_COLUMN, _COST_VOXEL = 3.0, 3.5, 1.1, 0.1


def _interaction_bits(data: _InteractionData, vote_pairs: float, ptxy, psrc, cols: _Columns,
                      s: int, win_lo: np.ndarray, mask: np.ndarray,
                      bounded: bool) -> tuple[np.ndarray, bool]:
    """``(bits, verify)``: the window bit set (`mhvcsp.search.runs`) of the translations of
    `mask` (every one unless `bounded`) with a good contacting pair and, unless `verify` is True
    (then each one still has to be verified), no bad pair.

    Good pairs come from votes (every B voxel against A's dilated voxels of its layer, cost
    `vote_pairs`) or from Minkowski differences of runs (`mhvcsp.search.runs`) of each B group
    with A's dilated volume of the groups it pairs well with; bad pairs from runs the same way
    or by verifying each candidate, whichever is estimated cheaper. With no bad pair, "some
    pair" and "some good pair" are the same. For the per-frame modes every pair is good and
    the frames are met one by one (`runs.meet_frames`), except under the method ``"votes"``
    (then they are verified per candidate).
    """
    ni, nj = mask.shape
    nz = data.gfield.shape[2]
    z0 = int(data.org[2])
    method = INTERACTION_METHOD
    # the incoming set; also clears the bits past nj in the last word that `runs.meet` may set
    within = runs.mask_to_bits(mask) if bounded else runs.full_bits(ni, nj)
    if data.mode != 0 and method != "votes":
        # per frame: A's dilated voxels of frame t met with B's voxels of frame t; "always"
        # needs every frame, "sometimes" one (either implies a contacting pair)
        col_start_t, vz_t, frame_t = data.b_frames
        tau = data.frame_runs[1].shape[0]
        b_runs, b_start = runs.column_runs(ptxy, psrc, col_start_t, vz_t, frame_t, tau, z0, nz)
        bits = runs.meet_frames(within, *data.frame_runs, z0, b_runs, b_start, z0, nz,
                                data.mode == 1, s, win_lo)
        return bits, False
    ng = data.n_bgroups
    b_runs, b_start = runs.column_runs(ptxy, psrc, cols.col_start, cols.vz, cols.vg, ng, z0, nz)
    nw = runs.mask_words(nj)
    # runs of B per (group, layer) against the field's: pairs the runs would meet (integers,
    # so the sums are exact in any order)
    b_counts = np.diff(b_start).reshape(ng, nz).astype(np.float64)
    good_cost = _COST_RUNS * float((data.good_counts * b_counts).sum())
    if method == "votes" or (method == "auto" and _COST_VOTE * vote_pairs < good_cost):
        good = runs.mask_to_bits(kernels.vote_candidates(
            ptxy, psrc, cols.col_start, cols.vz, cols.vg, data.a_xy, data.a_z0,
            data.layer_group_start, data.good_groups, data.good_start, s, win_lo, mask))
    else:
        good = np.zeros((ni, nw), dtype=np.uint64)
        for gb in range(ng):
            fr = data.good_runs[gb]
            if fr is not None:
                runs.meet(good, fr[0], fr[1], fr[2], b_runs, b_start, z0, nz, gb, s, win_lo)
        good &= within
    if data.mode != 0:
        return good, True
    bad_cost = _COST_RUNS * float((data.bad_counts * b_counts).sum())
    verify_cost = float(np.bitwise_count(good).sum()) * (_COST_COLUMN * len(ptxy)
                                                         + _COST_VOXEL * len(cols.vz))
    if method == "votes" or (method == "auto" and verify_cost < bad_cost):
        return good, True
    bits = np.zeros((ni, nw), dtype=np.uint64)
    alive = good.any(axis=1)   # bad pairs matter only where there is a good one
    for gb in range(ng):
        fr = data.bad_runs[gb]
        if fr is not None:
            runs.meet_rows(bits, alive, fr[0], fr[1], fr[2], b_runs, b_start, z0, nz, gb, s,
                           win_lo)
    return good & ~bits, False


def _vote_pairs(data: _InteractionData, cols: _Columns) -> float:
    """Pairs of voxels the votes of good pairs look at (B unplaced: about the same placed)."""
    nz, m1 = data.layer_group_start.shape
    per_group = np.diff(data.layer_group_start, axis=1).astype(np.float64)   # (nz, m)
    z = cols.vz - data.a_z0
    keep = (z >= 0) & (z < nz)
    ng = data.n_bgroups
    b_count = np.bincount(cols.vg[keep] * nz + z[keep], minlength=ng * nz).reshape(ng, nz)
    total = 0.0
    for gb in range(ng):
        g = data.good_groups[data.good_start[gb]:data.good_start[gb + 1]]
        if len(g):
            total += float(np.dot(per_group[:, g].sum(axis=1), b_count[gb]))
    return total


# ---------------------------------------------------------------------------------------------
# bounds
# ---------------------------------------------------------------------------------------------
_NEAR = {"L": 1e-9, "theta_A": 1e-7, "theta_B": 1e-7}


def _bounds_grid(prep: Prepared, bounds: Bounds):
    """``(i0, j0, ok)``: the L and theta_A bounds over the union of all windows (they do not
    depend on the rotation), computed once per process."""
    key = ("bounds", id(bounds))
    if key not in prep._cache:
        ranges = [r for r in prep.windows.values() if r is not None]
        i0 = min(r[0] for r in ranges)
        i1 = max(r[1] for r in ranges)
        j0 = min(r[2] for r in ranges)
        j1 = max(r[3] for r in ranges)
        problem = prep.problem
        d = _offsets(prep, i0, i1, j0, j1)
        ok = np.ones(d.shape[:2], dtype=bool)
        near = np.zeros(d.shape[:2], dtype=bool)
        if bounds.L is not None:
            _test(ok, near, np.hypot(d[..., 0], d[..., 1]), bounds.L, "L")
        if bounds.theta_A is not None:
            _test(ok, near, signed_angle_deg(np.asarray(problem.A.facing, float)[:2], d),
                  bounds.theta_A, "theta_A")
        for a, b in zip(*np.nonzero(near)):
            L, ta, _ = problem.relative(problem.grid_pose(int(a) + i0, int(b) + j0, 0))
            ok[a, b] = all(rng is None or rng[0] <= v <= rng[1]
                           for rng, v in ((bounds.L, L), (bounds.theta_A, ta)))
        prep._cache[key] = (i0, j0, ok)
    return prep._cache[key]


def _offsets(prep: Prepared, i0, i1, j0, j1) -> np.ndarray:
    """``(ni, nj, 2)``: ``C'^B - C^A`` of the grid translations, as the reference computes it."""
    ca = prep.problem.A.root
    step = float(prep.problem.step_xy)
    x = ca[0] + np.arange(i0, i1 + 1, dtype=np.int64)[:, None] * step
    y = ca[1] + np.arange(j0, j1 + 1, dtype=np.int64)[None, :] * step
    return np.stack(np.broadcast_arrays(x - ca[0], y - ca[1]), axis=-1)


def _test(ok, near, val, rng, key) -> None:
    lo, hi = rng
    ok &= (val >= lo) & (val <= hi)
    tol = _NEAR[key] * np.maximum(1.0, np.abs(val))
    near |= (np.abs(val - lo) <= tol) | (np.abs(val - hi) <= tol)


def _bounds_mask(prep: Prepared, bounds: Bounds, k: int, i0, i1, j0, j1) -> np.ndarray:
    """``(ni, nj) bool`` over the window of rotation `k`: the bounds hold.

    Vectorised with the functions of the reference (`relative_placement` and `signed_angle`);
    poses within rounding distance of an interval end are decided by the reference's own scalar
    path, so the result is the reference's to the bit.
    """
    problem = prep.problem
    if bounds.L is None and bounds.theta_A is None:
        ok = np.ones((i1 - i0 + 1, j1 - j0 + 1), dtype=bool)
    else:
        gi, gj, grid = _bounds_grid(prep, bounds)
        ok = grid[i0 - gi:i1 - gi + 1, j0 - gj:j1 - gj + 1].copy()
    if bounds.theta_B is not None:
        d = _offsets(prep, i0, i1, j0, j1)
        phi = np.array([k * float(problem.step_deg)]) % 360.0
        fb = (rotation_2d(phi) @ np.asarray(problem.B.facing, dtype=np.float64))[0]
        okb = np.ones(ok.shape, dtype=bool)
        near = np.zeros(ok.shape, dtype=bool)
        _test(okb, near, signed_angle_deg(fb, -d), bounds.theta_B, "theta_B")
        for a, b in zip(*np.nonzero(near & ok)):
            okb[a, b] = bounds.holds(problem, problem.grid_pose(int(a) + i0, int(b) + j0, k))
        ok &= okb
    return ok


# ---------------------------------------------------------------------------------------------
# exactness of the integer shift
# ---------------------------------------------------------------------------------------------
def _irregular(prep: Prepared, i0, i1, j0, j1):
    """Grid translations whose quantised fraction differs from that of ``(0, 0)``.

    `place_mhv` quantises a translation to ``2**-20`` voxel; a grid translation is then an exact
    integer shift unless rounding lands differently, which is checked here (it practically never
    happens; such translations are decided by the reference). The test is per axis and per
    index, so it is made once over the union of the windows and cut to each rotation's.
    """
    if "irregular" not in prep._cache:
        ranges = [r for r in prep.windows.values() if r is not None]
        spans = (((min(r[0] for r in ranges), max(r[1] for r in ranges)),
                  (min(r[2] for r in ranges), max(r[3] for r in ranges))) if ranges
                 else ((0, -1), (0, -1)))
        prep._cache["irregular"] = _irregular_indices(prep, spans)
    bad = [b[(b >= lo) & (b <= hi)] for b, (lo, hi) in zip(prep._cache["irregular"],
                                                             ((i0, i1), (j0, j1)))]
    if not len(bad[0]) and not len(bad[1]):
        return None
    return bad


def _irregular_indices(prep: Prepared, spans) -> list[np.ndarray]:
    """Per axis, the indices of ``spans ((lo, hi), (lo, hi))`` that are not exact shifts."""
    problem = prep.problem
    ca = problem.A.root
    p = problem.pitch
    step = float(problem.step_xy)
    s = prep.s
    bad = []
    for axis, (lo, hi) in enumerate(spans):
        idx = np.arange(lo, hi + 1)
        d = (ca[axis] + idx * step) / p
        q = np.round(d * (1 << 20)).astype(np.int64)
        sh = q >> 20
        fr = q - (sh << 20)
        q0 = int(np.round(ca[axis] / p * (1 << 20)))
        fr0 = q0 - ((q0 >> 20) << 20)
        wrong = (fr != fr0) | (sh - (q0 >> 20) != idx * s)
        bad.append(idx[wrong])
    return bad


def _fix_irregular(prep: Prepared, k: int, cand: np.ndarray, irregular, rng) -> np.ndarray:
    i0, i1, j0, j1 = rng
    problem = prep.problem
    bi, bj = set(irregular[0].tolist()), set(irregular[1].tolist())
    keep = [not (a in bi or b in bj) for a, b in cand.tolist()]
    cand = cand[np.array(keep, dtype=bool)] if len(cand) else cand
    extra = []
    for a in range(i0, i1 + 1):
        for b in range(j0, j1 + 1):
            if (a in bi or b in bj) and problem.check(problem.grid_pose(a, b, k))[0]:
                extra.append((a, b))
    if extra:
        cand = np.concatenate([cand, np.array(extra, dtype=np.int64)])
    return cand


# ---------------------------------------------------------------------------------------------
# visibility
# ---------------------------------------------------------------------------------------------
def _visibility(prep: Prepared, vis: Visibility, k: int, cand: np.ndarray,
                placer: _Placer) -> np.ndarray:
    if len(cand) == 0:
        return cand
    problem = prep.problem
    p = problem.pitch
    s = prep.s
    step = float(problem.step_xy)
    ca = problem.A.root
    key = ("cones", vis.frames)
    if key not in prep._cache:
        prep._cache[key] = cone_of(problem.A, vis.frames) + cone_of(problem.B, vis.frames)
    apex_a, axis_a, apex_b0, axis_b0 = prep._cache[key]
    R = placer.rotation()
    axis_b = np.asarray(axis_b0, dtype=np.float64).copy()   # `place_vectors`, R computed once
    axis_b[:2] = axis_b[:2] @ R.T
    base = (np.asarray(apex_b0, float)[:2] - np.asarray(problem.pivot, float)[:2]) @ R.T
    x = ca[0] + cand[:, 0] * step
    y = ca[1] + cand[:, 1] * step
    apex_b = np.empty((len(cand), 3))
    apex_b[:, 0] = base[0] + x
    apex_b[:, 1] = base[1] + y
    apex_b[:, 2] = apex_b0[2]
    cos_half = float(np.cos(np.radians(vis.half_angle)))
    rmax = -1.0 if vis.max_range is None else float(vis.max_range)
    half = float(np.radians(vis.half_angle))
    # A's cone against B's placed whole MHV: centres of (ijk0 + shift) voxels, the bricks of
    # the unplaced B moved rigidly (`mhvcsp.search.cones`)
    ptxy, psrc, cols = placer.part(None)
    if "B_source_bricks" not in prep._cache:
        prep._cache["B_source_bricks"] = cones.source_bricks(cols.ijk, cols.col_start, p)
    b_tree = prep._cache["B_source_bricks"].placed(
        ptxy, psrc, R, np.asarray(problem.pivot, float)[:2], np.asarray(ca, float)[:2])
    shifts = np.zeros((len(cand), 3), dtype=np.int64)
    shifts[:, :2] = cand * s
    apex_a_rep = np.repeat(np.asarray(apex_a, float)[None], len(cand), axis=0)
    a_sees = cones.any_in_cone_tree(*b_tree.arrays(), shifts, p, apex_a_rep, axis_a, cos_half,
                                    half, rmax)
    if "A_tree" not in prep._cache:
        prep._cache["A_tree"] = cones.tree_of_voxels(problem.A.whole.ijk, p)
    b_sees = np.zeros(len(cand), dtype=bool)
    sel = np.flatnonzero(a_sees)
    if len(sel):
        b_sees[sel] = cones.any_in_cone_tree(
            *prep._cache["A_tree"].arrays(), np.zeros((len(sel), 3), np.int64), p,
            np.ascontiguousarray(apex_b[sel]), axis_b, cos_half, half, rmax)
    ok = a_sees & b_sees
    if vis.occlusion:
        for q in np.flatnonzero(ok):
            pose = problem.grid_pose(int(cand[q, 0]), int(cand[q, 1]), k)
            ok[q] = vis.holds(problem, pose)
    return cand[ok]


def _expand(ptxy: np.ndarray, psrc: np.ndarray, cols: _Columns) -> np.ndarray:
    """(n, 3) int64 voxels of a placed part at translation (0, 0), column by column."""
    lens = cols.col_start[psrc + 1] - cols.col_start[psrc]
    total = int(lens.sum())
    first = np.repeat(cols.col_start[psrc] - (np.cumsum(lens) - lens), lens)
    idx = first + np.arange(total)
    out = np.empty((total, 3), dtype=np.int64)
    out[:, :2] = np.repeat(ptxy, lens, axis=0)
    out[:, 2] = cols.vz[idx]
    return out


# ---------------------------------------------------------------------------------------------
# memory
# ---------------------------------------------------------------------------------------------
def estimate_memory(prep: Prepared, *, workers: int = 1) -> tuple[int, int]:
    """``(bytes, window cells)``: fields held by each worker plus per-rotation working arrays."""
    sizes = [(r[1] - r[0] + 1) * (r[3] - r[2] + 1) for r in prep.windows.values()
             if r is not None]
    worst = max(sizes, default=0)
    cells = int(sum(sizes))
    per_cell = 8 * 4 if any(st[0] == "bounds" for st in prep.stages) else 8 * 2
    fixed = prep.extra_bytes + sum(c.vf.nbytes + c.vz.nbytes * 3 + c.ijk.nbytes
                                   for c in prep.b_columns.values())
    per_worker = fixed + worst * per_cell
    # kept: the survivors of every rotation, at most every window cell (two int64 per pose)
    return int(per_worker * max(1, workers) + cells * 16), int(cells)


def _memory_error(name: str, est: int, n_rot: int, cells: int, workers: int,
                  max_memory: int) -> ResourceError:
    return ResourceError(
        f"key {name!r}: the search would need about {est / 2**30:.2f} GiB "
        f"({n_rot} rotations, {cells} window cells in all, {workers} worker(s)), over the limit "
        f"of {max_memory / 2**30:.2f} GiB; use a coarser grid.step_xy or grid.step_deg, a "
        "smaller window (bounds.L), fewer workers, or raise max_memory")


def check_memory(prep: Prepared, *, workers: int, max_memory: int) -> int:
    est, cells = estimate_memory(prep, workers=workers)
    if est > max_memory:
        raise _memory_error(prep.problem.name, est, len(prep.rotations), cells, workers,
                            max_memory)
    return est


def memory_floor(problem: KeyProblem, *, window: Window | None = None,
                 workers: int = 1) -> tuple[int, int, int]:
    """``(bytes, window cells, rotations)``: a lower bound of `estimate_memory` from the problem
    alone, without `prepare` (no placement, no field), so a huge request is refused at once.

    Every term of `estimate_memory` is bounded from below: the fields by their boxes (MHV bounds
    grown by the contact reach) at one word per cell, B's column tables exactly, and each
    rotation's window by the width of B's placed footprint, which is at least the width of its
    rotated *interior* columns (all 8 neighbours present) less ``sqrt(2)`` voxels: the target
    grid has a centre within ``sqrt(2) / 2`` of every point, and around an interior column that
    point samples the column's 3 x 3 block, so it is placed.
    """
    s, n_rot = grid_steps(problem.pitch, float(problem.step_xy), float(problem.step_deg),
                          name=problem.name)
    rotations = (np.arange(n_rot) if window is None or window.rotations is None else np.array(
        [k for k in window.rotations if 0 <= k < n_rot], dtype=np.int64))
    A, B = problem.A, problem.B
    whole = B.whole
    w_b = whole.frames.shape[1]
    col_bytes: dict = {}
    fields = 0
    reach = 0
    has_bounds = False
    for c in problem.constraints:
        if isinstance(c, Bounds):
            has_bounds = True
        elif isinstance(c, Interaction):
            offsets = c.tol.contact_offsets(problem.pitch)
            r = int(np.abs(offsets).max()) if len(offsets) else 0
            reach = max(reach, r)
            a = A.part(c.parts[0])
            if len(a):
                lo, hi = a.bounds
                fields += int(np.prod((hi - lo + 1 + 2 * r).astype(float))) * 8
            col_bytes[("interaction", id(c))] = len(B.part(c.parts[1])) * (8 * w_b + 48)
        elif isinstance(c, Fidelity):
            for pa, pb in c.pairs:
                pb_key = None if pb in (None, "*") else pb
                col_bytes[pb_key] = len(B.part(pb)) * (8 * w_b + 48)
                a = A.part(pa)
                if len(a):
                    lo, hi = a.bounds
                    fields += (int(np.prod((hi - lo + 1).astype(float)))
                               * 8 * a.frames.shape[1])
    col_bytes[None] = len(whole) * (8 * w_b + 48)
    a_lo, a_hi = A.whole.bounds
    bz0, bz1 = int(whole.bounds[0][2]), int(whole.bounds[1][2])
    sizes = np.zeros(len(rotations), dtype=np.int64)
    if len(whole) and len(A.whole) and not (bz0 > a_hi[2] + reach or bz1 < a_lo[2] - reach):
        if window is not None:
            sizes[:] = (window.i[1] - window.i[0] + 1) * (window.j[1] - window.j[0] + 1)
        else:
            cols, interior = _column_interior(whole)
            inner = cols[interior].astype(np.float64).reshape(-1, 2)
            if len(inner) > 64:
                from scipy.spatial import ConvexHull, QhullError

                try:
                    inner = inner[ConvexHull(inner).vertices]
                except QhullError:   # collinear: every point is kept
                    pass
            phi = np.radians(rotations * float(problem.step_deg))
            c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]
            counts = []
            for axis in (0, 1):
                if len(inner):
                    u = (c * inner[None, :, 0] - sn * inner[None, :, 1] if axis == 0
                         else sn * inner[None, :, 0] + c * inner[None, :, 1])
                    width = np.floor(np.ptp(u, axis=1) - 1.5).clip(min=0)
                else:
                    width = np.zeros(len(rotations))
                d = (a_hi[axis] - a_lo[axis]) + 2 * reach + width
                counts.append(np.ceil((d + 2 - s) / s).clip(min=0))
            sizes = (counts[0] * counts[1]).astype(np.int64)
    cells = int(sizes.sum())
    per_cell = 8 * 4 if has_bounds else 8 * 2
    per_worker = fields + sum(col_bytes.values()) + int(sizes.max(initial=0)) * per_cell
    return int(per_worker * max(1, workers) + cells * 16), cells, len(rotations)


def check_memory_floor(problem: KeyProblem, *, window: Window | None, workers: int,
                       max_memory: int) -> int:
    """Refuse with `ResourceError` when even `memory_floor` is over `max_memory`."""
    est, cells, n_rot = memory_floor(problem, window=window, workers=workers)
    if est > max_memory:
        raise _memory_error(problem.name, est, n_rot, cells, workers, max_memory)
    return est
