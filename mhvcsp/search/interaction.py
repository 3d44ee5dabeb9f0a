"""The interaction stage: translations with a contacting pair of the right kind (section 5).

The translations with a contacting pair and those with a *bad* pair (one whose ``pairs_ok`` is
false) are found over the whole window at once, as Minkowski differences of y-runs of A's
dilated volume (per temporal group) and of B's placed volume, layer by layer
(`mhvcsp.search.bits`), or by votes of B's voxels, whichever is estimated cheaper; for the
per-frame modes ("always", "sometimes") the same, frame by frame: A's dilated voxels of frame t
against B's placed voxels of frame t, the window bit sets ANDed ("always") or ORed
("sometimes") over the frames.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Hashable

import numpy as np

from ..constraints import Interaction, KeyProblem
from ..volumes.mhv import MHV
from . import bits, kernels
from .columns import Columns, column_starts, columns_of
from .stage import Candidates, Rotation, Setup

__all__ = ["InteractionStage", "InteractionData", "prepare", "contact_reach",
           "unique_rows_inverse", "INTERACTION_METHOD", "COSTS"]


def unique_rows_inverse(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique rows of a small-valued 2-D array and the inverse, via 1-D keys."""
    rows = np.asarray(rows)
    if rows.shape[0] == 0 or rows.shape[1] == 0:
        return np.unique(rows, axis=0, return_inverse=True)[0], np.zeros(len(rows), np.int64)
    # one row a column: NumPy reduces a long (n, 2) array along axis 0 four times slower
    r = np.ascontiguousarray(rows.T, dtype=np.int64)
    lo = r.min(axis=1)
    span = r.max(axis=1) - lo + 1
    if np.prod(span.astype(float)) > 2.0 ** 62:
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        return uniq, inv.reshape(-1)
    key = r[0] - lo[0]
    for c in range(1, r.shape[0]):
        key = key * span[c] + (r[c] - lo[c])
    size = float(np.prod(span.astype(float)))
    if size > 4 * r.shape[1] + 4096:
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        return rows[first], inv.reshape(-1)
    # few possible keys (temporal classes: t_start, t_end < tau): rank them without sorting
    present = np.zeros(int(size), dtype=bool)
    present[key] = True
    uniq = np.flatnonzero(present)
    rank = np.cumsum(present, dtype=np.int64) - 1
    out = np.empty((len(uniq), r.shape[0]), dtype=np.int64)
    for c in range(r.shape[0] - 1, -1, -1):
        out[:, c] = uniq % span[c] + lo[c]
        uniq = uniq // span[c]
    return out.astype(rows.dtype), rank[key]

@dataclass(frozen=True, eq=False)
class InteractionData:
    constraint: Interaction
    b_part: str | None
    # A side
    org: np.ndarray            # (3,) int64 lower corner of the dilated field
    gfield: np.ndarray         # (nx, ny, nz, nwg) uint64 A-group bit sets
    ffield: np.ndarray         # (nx, ny, nz, nwf) or (1, 1, 1, nwf) frame words
    a_z0: int                  # lowest layer of the dilated field (0 when empty)
    vote_counts: np.ndarray    # (nz, m) float64 dilated cells of each layer and A group
    # B side
    badmask: np.ndarray        # (n_bgroups, nwg) uint64
    good_groups: np.ndarray    # flattened A groups pairing well with each B group
    good_start: np.ndarray     # (n_bgroups + 1,) int64
    zlo: np.ndarray            # (nx, ny) lowest non-empty layer of each field column
    zhi: np.ndarray            # (nx, ny) highest (zlo > zhi: empty column)
    mode: int                  # 0 pairs, 1 always, 2 sometimes
    full: np.ndarray           # (nwf,) uint64 all frames
    reach: int                 # max |d| of the contact neighbourhood, voxels
    # runs (`mhvcsp.search.bits`) of the dilated field: any A voxel, and per B group the bad ones
    # (all in layers from org[2]): ``(runs (nr, 3), start (n_bgroups, nz + 1))``, the runs of
    # B group g's field ``runs[start[g, z]:start[g, z + 1]]`` (none: no such partner)
    good_runs: tuple = ()
    bad_runs: tuple = ()
    good_counts: np.ndarray = None   # (n_bgroups, nz) float64 runs per layer of good_runs
    bad_counts: np.ndarray = None    # the same of bad_runs
    # per-frame modes: A's dilated runs of every frame, ``(runs, start (tau, nz + 1))``, and B's
    # voxels once per frame they are occupied in, ``(col_start, vz, frame)`` (`_frame_columns`)
    frame_runs: tuple = ()
    b_frames: tuple = ()

    @property
    def n_bgroups(self) -> int:
        return int(self.badmask.shape[0])

    @cached_property
    def _votes(self) -> tuple[np.ndarray, np.ndarray]:
        if self.vote_counts.sum() == 0:
            return np.zeros((0, 2), np.int64), np.zeros((1, self.vote_counts.shape[1] + 1),
                                                         np.int64)
        return _voting_lists(self.gfield, self.org, self.vote_counts.shape[1])

    @property
    def a_xy(self) -> np.ndarray:
        """``(na, 2) int64``: the dilated cells of every A group, sorted by (layer, group);
        made when first asked for (only the votes need them, `_interaction_bits`)."""
        return self._votes[0]

    @property
    def layer_group_start(self) -> np.ndarray:
        """``(nz, m + 1) int64``: the cells of layer ``a_z0 + z`` and group ``g`` are
        ``a_xy[layer_group_start[z, g]:layer_group_start[z, g + 1]]``."""
        return self._votes[1]

    @property
    def nbytes(self) -> int:
        nz, m = self.vote_counts.shape
        return int(self.gfield.nbytes + self.ffield.nbytes + 16 * int(self.vote_counts.sum())
                   + 8 * nz * (m + 1)
                   + sum(a.nbytes for a in self.good_runs + self.bad_runs)
                   + sum(a.nbytes for a in self.frame_runs + self.b_frames))


def _frame_columns(mhv: MHV, col_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B's voxels repeated once per frame they are occupied in, still grouped by column.

    ``(col_start (ncols + 1,), vz (ne,), frame (ne,))`` int64, for `bits.column_runs` with one
    group per frame; `col_start` are the columns of `mhv_columns` (voxel rows).
    """
    v, t = np.nonzero(mhv.occupancy)          # sorted by voxel: columns stay contiguous
    starts = np.searchsorted(v, col_start).astype(np.int64)
    return (starts, np.ascontiguousarray(mhv.ijk[v, 2], dtype=np.int64),
            np.ascontiguousarray(t, dtype=np.int64))


def _dilated_frame_runs(a: MHV, offsets: np.ndarray, z0: int, nz: int):
    """``(runs, start (tau, nz + 1))``: `bits.voxel_runs` of A's voxels of each frame dilated by
    the contact neighbourhood, concatenated (``start`` indexes the concatenation)."""
    occ = a.occupancy
    aijk = a.ijk.astype(np.int64)
    out, starts, n = [], np.zeros((a.tau, nz + 1), dtype=np.int64), 0
    for t in range(a.tau):
        at = aijk[occ[:, t]]
        r, st = bits.voxel_runs((at[:, None, :] + offsets[None, :, :]).reshape(-1, 3), z0, nz)
        out.append(r)
        starts[t] = st + n
        n += len(r)
    allr = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    return np.ascontiguousarray(allr, dtype=np.int64), starts


def _group_runs(field_runs: list, nz: int) -> tuple[np.ndarray, np.ndarray]:
    """Each group's `bits.field_runs` (None: none) in one table, for `bits.meet_groups`:
    ``(runs (nr, 3), start (len(field_runs), nz + 1))``."""
    start = np.zeros((len(field_runs), nz + 1), dtype=np.int64)
    parts, n = [], 0
    for g, fr in enumerate(field_runs):
        start[g] = n if fr is None else fr[1] + n
        if fr is not None:
            parts.append(fr[0])
            n += len(fr[0])
    runs = np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)
    return np.ascontiguousarray(runs, dtype=np.int64), start


def _word_dtype(bits_used: int):
    """The narrowest unsigned type holding `bits_used` (1..64 and more) bits of a word."""
    for dt in (np.uint8, np.uint16, np.uint32):
        if bits_used <= np.iinfo(dt).bits:
            return dt
    return np.uint64


def _group_bit(words: list, g: int) -> np.ndarray:
    """``(nx, ny, nz) bool``: the cells of a dilated field (group bit set ``words``, one array
    a word) with A group `g`."""
    wd = words[g // 64]
    return (wd & wd.dtype.type(1 << (g % 64))) != 0


def _voting_lists(gfield: np.ndarray, lo: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(a_xy (na, 2) int64, layer_group_start (nz, m + 1) int64)`` of `InteractionData`: the
    cells of every group bit of ``gfield (nx, ny, nz, nwg)`` (lower corner `lo`), sorted by
    (z, g, x, y) through one int64 key."""
    nx, ny, nz, _ = gfield.shape
    keys = []
    for g in range(m):
        has = ((gfield[..., g // 64] >> np.uint64(g % 64)) & np.uint64(1)).astype(bool)
        idx = np.flatnonzero(np.transpose(has, (2, 0, 1)))   # (z, x, y) order
        keys.append((idx // (nx * ny) * m + g) * (nx * ny) + idx % (nx * ny))
    key = keys[0] if m == 1 else np.sort(np.concatenate(keys))
    zg = key // (nx * ny)
    xy = key % (nx * ny)
    uniq = np.stack([xy // ny + lo[0], xy % ny + lo[1]], axis=1)
    bounds_ = np.searchsorted(zg, np.arange(nz * m + 1))
    layer_group_start = np.empty((nz, m + 1), dtype=np.int64)
    # start of (z, g) for g = 0..m-1; column m is the end of layer z's last group
    for g in range(m + 1):
        layer_group_start[:, g] = bounds_[np.arange(nz) * m + g]
    return np.ascontiguousarray(uniq[:, :2]), layer_group_start


def _interaction_data(problem: KeyProblem, c: Interaction) -> tuple[InteractionData, np.ndarray]:
    """The A-side fields of an interaction and the B-side group of every B interest voxel."""
    a = problem.A.part(c.parts[0])
    b = problem.B.part(c.parts[1])
    tau = problem.tau
    offsets = c.tol.contact_offsets(problem.pitch).astype(np.int64)
    reach = contact_reach(problem, c)
    # temporal classes, then groups of classes with the same partners (pairs_ok is THE predicate)
    ca, inv_a = unique_rows_inverse(np.stack([a.t_start, a.t_end], 1).astype(np.int64)
                                     if len(a) else np.zeros((0, 2), np.int64))
    cb, inv_b = unique_rows_inverse(np.stack([b.t_start, b.t_end], 1).astype(np.int64)
                                     if len(b) else np.zeros((0, 2), np.int64))
    if len(ca) and len(cb):
        ok = np.asarray(c.type.pairs_ok(ca[:, None, 0], ca[:, None, 1], cb[None, :, 0],
                                        cb[None, :, 1], tau=tau, frames_tol=c.tol.frames),
                        dtype=bool)
    else:
        ok = np.zeros((len(ca), len(cb)), dtype=bool)
    rows, group_of_ca = unique_rows_inverse(ok.astype(np.uint8)) if len(ca) else (
        np.zeros((0, len(cb)), np.uint8), np.zeros(0, np.int64))
    cols, group_of_cb = unique_rows_inverse(rows.T) if len(cb) else (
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
    # the group bit sets word by word, each in the narrowest unsigned type its groups need (the
    # paper's few groups: one byte a cell, not eight), made uint64 words for the kernels last
    words = [np.zeros(shape, dtype=_word_dtype(m - 64 * w)) for w in range(nwg)]
    ffield = (np.zeros(shape + (nwf,), dtype=np.uint64) if mode
              else np.zeros((1, 1, 1, nwf), dtype=np.uint64))
    if len(aijk) and len(offsets):
        core = tuple(int(v) for v in a_hi - a_lo + 1)
        rel = aijk - a_lo
        fields = []
        for w, out in enumerate(words):
            base = np.zeros(core, dtype=out.dtype)
            sel = ga // 64 == w
            base[rel[sel, 0], rel[sel, 1], rel[sel, 2]] = (
                np.left_shift(1, ga[sel] % 64).astype(out.dtype))   # voxels are unique
            fields.append((out, base))
        if mode:
            fields.append((ffield, kernels.dense_or(aijk, np.ascontiguousarray(a.frames,
                                                                        dtype=np.uint64),
                                             a_lo, core)))
        for d in offsets:
            o = a_lo + d - lo
            sl = tuple(slice(int(o[i]), int(o[i]) + core[i]) for i in range(3))
            for out, base in fields:
                out[sl] |= base
    gfield = (words[0].astype(np.uint64).reshape(shape + (1,)) if nwg == 1
              else np.stack([wd.astype(np.uint64) for wd in words], axis=3))
    full = np.zeros(nwf, dtype=np.uint64)
    for t in range(tau):
        full[t // 64] |= np.uint64(1) << np.uint64(t % 64)
    # per layer and A group, the dilated cells with the group's bit: what the votes look at
    vote_counts = np.zeros((shape[2] if len(aijk) and len(offsets) else 1, m), np.float64)
    if len(aijk) and len(offsets):
        for g in range(m):
            vote_counts[:, g] = np.count_nonzero(_group_bit(words, g), axis=(0, 1))
    occ = words[0] != 0
    for wd in words[1:]:
        occ |= wd != 0
    contact_runs = bits.field_runs(occ, lo)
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
        for w, wd in enumerate(words):
            good |= (wd & wd.dtype.type(goodmask[w])) != 0
            bad |= (wd & wd.dtype.type(badmask[gb, w])) != 0
        good_runs.append(bits.field_runs(good, lo) if good.any() else None)
        bad_runs.append(bits.field_runs(bad, lo) if bad.any() else None)
    good_all, bad_all = _group_runs(good_runs, shape[2]), _group_runs(bad_runs, shape[2])
    has = occ.any(axis=2)
    zlo = np.where(has, np.argmax(occ, axis=2), 1).astype(np.int64)
    zhi = np.where(has, occ.shape[2] - 1 - np.argmax(occ[:, :, ::-1], axis=2), 0).astype(np.int64)
    frame_runs, b_frames = (), ()
    if mode:
        frame_runs = _dilated_frame_runs(a, offsets, int(lo[2]), shape[2])
        b_frames = _frame_columns(b, np.append(column_starts(b), len(b)))
    data = InteractionData(
        constraint=c, zlo=zlo, zhi=zhi, b_part=c.parts[1], org=lo.astype(np.int64), gfield=gfield, ffield=ffield,
        a_z0=int(lo[2]) if len(aijk) and len(offsets) else 0, vote_counts=vote_counts,
        badmask=badmask,
        good_groups=good_groups, good_start=good_start, mode=mode, full=full, reach=reach,
        good_runs=good_all, bad_runs=bad_all,
        good_counts=np.diff(good_all[1], axis=1).astype(np.float64),
        bad_counts=np.diff(bad_all[1], axis=1).astype(np.float64),
        frame_runs=frame_runs,
        b_frames=b_frames)
    return data, gb_vox

INTERACTION_METHOD = "auto"
"""How the interaction stage finds its translations: ``"auto"`` (the cheaper, by estimated
operation counts), ``"votes"`` (votes of good pairs, then each candidate verified) or ``"runs"``
(Minkowski differences of runs for good and bad pairs). All three are exact. The per-frame
modes use per-frame runs except under ``"votes"`` (votes, then each candidate's frames verified:
the slower path, kept to test the other against)."""

# nanoseconds per operation of each kind, measured on the demo and the benchmark: a pair of
# voxels voted, a pair of runs met, a B column and a B voxel looked at per verified candidate
_COST_VOTE, _COST_RUNS, _COST_COLUMN, _COST_VOXEL = 3.0, 3.5, 1.1, 0.1
COSTS = (_COST_VOTE, _COST_RUNS, _COST_COLUMN, _COST_VOXEL)
"""The same estimates, for the stage batched over offset grids (`mhvcsp.search.finegrid`)."""


def _interaction_bits(data: InteractionData, vote_pairs: float, ptxy, psrc, cols: Columns,
                      s: int, win_lo: np.ndarray, mask: np.ndarray,
                      bounded: bool, layer_bits: tuple = ()) -> tuple[np.ndarray, bool]:
    """``(hits, verify)``: the window bit set (`mhvcsp.search.bits`) of the translations of
    `mask` (every one unless `bounded`) with a good contacting pair and, unless `verify` is True
    (then each one still has to be verified), no bad pair.

    Good pairs come from votes (every B voxel against A's dilated voxels of its layer, cost
    `vote_pairs`) or from Minkowski differences of runs (`mhvcsp.search.bits`) of each B group
    with A's dilated volume of the groups it pairs well with; bad pairs from runs the same way
    or by verifying each candidate, whichever is estimated cheaper. With no bad pair, "some
    pair" and "some good pair" are the same. For the per-frame modes every pair is good and
    the frames are met one by one (`bits.meet_frames`), except under the method ``"votes"``
    (then they are verified per candidate). `layer_bits`: `bits.column_layer_bits` of `cols`
    per B group in the field's layers; B's runs then come from `bits.layer_runs` (the same as
    `bits.column_runs`, a few word operations a column instead of a step a voxel: over the 9
    paper keys 0.37 s instead of 0.76 s; with a group per frame, as the per-frame modes have,
    no faster, so those keep `bits.column_runs`).
    """
    ni, nj = mask.shape
    nz = data.gfield.shape[2]
    z0 = int(data.org[2])
    method = INTERACTION_METHOD
    # the incoming set; also clears the bits past nj in the last word that `bits.meet` may set
    within = bits.mask_to_bits(mask) if bounded else bits.full_bits(ni, nj)
    if data.mode != 0 and method != "votes":
        # per frame: A's dilated voxels of frame t met with B's voxels of frame t; "always"
        # needs every frame, "sometimes" one (either implies a contacting pair)
        col_start_t, vz_t, frame_t = data.b_frames
        tau = data.frame_runs[1].shape[0]
        b_runs, b_start = bits.column_runs(ptxy, psrc, col_start_t, vz_t, frame_t, tau, z0, nz)
        hits = bits.meet_frames(within, *data.frame_runs, z0, b_runs, b_start, z0, nz,
                                data.mode == 1, s, win_lo)
        return hits, False
    ng = data.n_bgroups
    if layer_bits:
        b_runs, b_start = bits.layer_runs(ptxy, psrc, *layer_bits, nz)
    else:
        b_runs, b_start = bits.column_runs(ptxy, psrc, cols.col_start, cols.vz, cols.vg, ng, z0,
                                           nz)
    nw = bits.mask_words(nj)
    # runs of B per (group, layer) against the field's: pairs the runs would meet (integers,
    # so the sums are exact in any order)
    b_counts = np.diff(b_start).reshape(ng, nz).astype(np.float64)
    good_cost = _COST_RUNS * float(np.vdot(data.good_counts, b_counts))
    if method == "votes" or (method == "auto" and _COST_VOTE * vote_pairs < good_cost):
        good = bits.mask_to_bits(kernels.vote_candidates(
            ptxy, psrc, cols.col_start, cols.vz, cols.vg, data.a_xy, data.a_z0,
            data.layer_group_start, data.good_groups, data.good_start, s, win_lo, mask))
    else:
        good = np.zeros((ni, nw), dtype=np.uint64)
        bits.meet_groups(good, np.ones(ni, dtype=bool), *data.good_runs, z0, b_runs, b_start,
                         z0, nz, s, win_lo)
        good &= within
    if data.mode != 0:
        return good, True
    bad_cost = _COST_RUNS * float(np.vdot(data.bad_counts, b_counts))
    verify_cost = float(np.bitwise_count(good).sum()) * (_COST_COLUMN * len(ptxy)
                                                         + _COST_VOXEL * len(cols.vz))
    if method == "votes" or (method == "auto" and verify_cost < bad_cost):
        return good, True
    bad = np.zeros((ni, nw), dtype=np.uint64)
    alive = good.any(axis=1)   # bad pairs matter only where there is a good one
    bits.meet_groups(bad, alive, *data.bad_runs, z0, b_runs, b_start, z0, nz, s, win_lo)
    return good & ~bad, False


def _vote_pairs(data: InteractionData, cols: Columns) -> float:
    """Pairs of voxels the votes of good pairs look at (B unplaced: about the same placed)."""
    nz = data.vote_counts.shape[0]
    per_group = data.vote_counts   # (nz, m)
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


def contact_reach(problem: KeyProblem, c: Interaction) -> int:
    """Max ``|d|`` of the contact neighbourhood of `c`, voxels."""
    offsets = c.tol.contact_offsets(problem.pitch)
    return int(np.abs(offsets).max()) if len(offsets) else 0


@dataclass(frozen=True, eq=False)
class InteractionStage:
    data: InteractionData
    columns: Hashable              # key of B's grouped column table (`ColumnsBuilder`)
    vote_pairs: float              # `_vote_pairs`: cost of the votes
    layer_bits: tuple              # `bits.column_layer_bits` of the columns per B group, or ()
    name: str = "interaction"
    window_bytes_per_cell: int = 0

    @property
    def nbytes(self) -> int:
        return self.data.nbytes + sum(a.nbytes for a in self.layer_bits)

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        data = self.data
        # only the columns that can reach A's field within the window (small when refining)
        ptxy, psrc, cols = rotation.placer.part_within(self.columns, data.org[:2],
                                                       data.gfield.shape[:2], rotation.s,
                                                       rotation.window)
        mask = candidates.as_mask()
        bounded = candidates.bounded or candidates.listed is not None
        win_lo = rotation.win_lo
        hits, verify = _interaction_bits(data, self.vote_pairs, ptxy, psrc, cols, rotation.s,
                                         win_lo, mask, bounded, self.layer_bits)
        cand = bits.bits_to_list(hits, win_lo)
        if verify and len(cand):
            ok = kernels.verify_interaction(
                cand, ptxy, psrc, cols.col_start, cols.vz, cols.vg, cols.vf, data.gfield,
                data.org, data.badmask, data.ffield, data.mode, data.full, rotation.s,
                data.zlo, data.zhi)
            cand = kernels.keep_rows(cand, ok)
        return candidates.with_list(cand)


def prepare(setup: Setup, c: Interaction) -> InteractionStage:
    data, groups = _interaction_data(setup.problem, c)
    key = setup.b.add("interaction", columns_of(setup.problem.B.part(c.parts[1]), groups))
    cols = setup.b[key]
    layer_bits = ()   # the per-frame modes meet frame by frame (`_interaction_bits`): no use
    if data.mode == 0 or INTERACTION_METHOD == "votes":
        layer_bits = bits.column_layer_bits(cols.col_start, cols.vz, cols.vg, data.n_bgroups,
                                            int(data.org[2]), int(data.gfield.shape[2]))
    return InteractionStage(data, key, _vote_pairs(data, cols), layer_bits)
