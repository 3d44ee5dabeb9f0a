"""Sub-grid refinement's evaluation: every offset grid of one rotation at once.

The fine grid is searched as ``factor**2`` grids of the coarse pitch (`mhvcsp.search.refine`),
each placing B per rotation at its own grid origin. The origins differ by fractions of a voxel,
so every offset has its own column map; they share the rotation, the source columns and the
pivot, and are made here per rotation (`offset_column_maps`), each one the same as
`mhvcsp.geometry.placement.place_columns`'s (`column_targets`).

The cascade's stages are then applied to all offset grids of the rotation together
(`evaluate_offsets`): the interaction stage (`offsets_interaction`) and the fidelity stage
(`offsets_fidelity`, one call per field) with their tables' arguments made once a key, which
run per offset what the stage's ``filter`` runs (the same kernels, the same choices between
exact methods); the visibility stage without occlusion (`PlainVisibility`) with B's apex and
axis turned once a rotation; any other stage is applied offset by offset through its
``filter``. The survivors are the same, in the same order, as
`mhvcsp.search.cascade.evaluate_rotation` of each offset's preparation.

Nothing here is a kernel: the coarse search's compiled kernels are called once per offset grid.
Kernels looping over the offsets linked those kernels' code and had LLVM optimise and generate
it again: 6.4 CPU-s of the cold start's compiling (issue 20) for about 0.1 s of Python calls a
paper edit.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry.columnmap import column_targets
from ..jit import ahead
from .bits import (bits_to_list, column_runs, layer_runs, mask_to_bits, meet_frames,
                   meet_groups)
from .columns import Placer
from .cones import any_in_cone_tree, any_in_placed_tree, any_seen_from_table, placed_starts
from .fidelity import TILE, placed_signatures, verify
from .kernels import (columns_box, keep_rows, restrict_columns_within, verify_interaction,
                      vote_candidates)

__all__ = ["offset_column_maps", "OffsetPlacements", "GivenPlacer", "offsets_interaction",
           "offsets_fidelity", "offsets_placed_bricks", "OffsetStages", "PlainVisibility",
           "evaluate_offsets"]


def offset_column_maps(cols, r00, r01, r10, r11, frac, shift, c0, c1):
    """`column_targets` of source columns ``cols (n, 2)`` at each fraction ``frac (g, 2)``,
    shifted by ``shift (g, 2)`` voxels: what `place_columns` returns at each of ``g`` origins.

    Returns ``(target (m, 2) int64, col (m,) int64, start (g + 1,) int64)``: origin ``o``'s
    map is rows ``start[o]:start[o + 1]``. One call of the coarse search's compiled
    `column_targets` per origin (a kernel looping over them linked its code again: 0.81 CPU-s
    of compiling for some 10 ms of calls on the paper workload).
    """
    maps = [column_targets(cols, r00, r01, r10, r11, float(f0), float(f1), c0, c1, int(s0),
                           int(s1))
            for (f0, f1), (s0, s1) in zip(frac.tolist(), shift.tolist())]
    start = np.zeros(len(maps) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(t) for t, _ in maps])
    return (np.concatenate([t for t, _ in maps]), np.concatenate([c for _, c in maps]), start)


class OffsetPlacements:
    """B's whole column map at every offset grid's origin, one rotation at a time.

    `problems` (one per offset grid, differing in ``grid_offset`` only) share B, its pivot and
    the rotation step; ``at(k)`` returns, per problem, ``(target (m, 2), col (m,), box (4,))``
    of B at rotation index `k`, grid translation ``(0, 0)``: `place_columns` of B's whole
    footprint at ``Pose(*problem.grid_origin[:2], k step_deg)``, and the box of its targets.
    """

    def __init__(self, problems, footprint) -> None:
        from ..geometry.placement import mhv_columns, split_cached

        p = float(footprint.pitch)
        first = problems[0]
        self.step_deg = float(first.step_deg)
        self.cols = mhv_columns(footprint)[2]
        pivot = np.asarray(first.pivot, dtype=np.float64)
        self.c = (float(pivot[0] / p), float(pivot[1] / p))
        splits = [split_cached(*(float(v) for v in pr.grid_origin[:2]), p) for pr in problems]
        self.shift = np.ascontiguousarray([s for s, _ in splits], dtype=np.int64)
        self.frac = np.ascontiguousarray([f for _, f in splits], dtype=np.float64)

    def maps(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`offset_column_maps` at rotation index `k`: ``(target, col, start)``."""
        from ..geometry.placement import Pose, rotation_of

        (r00, r01), (r10, r11) = rotation_of(Pose(0.0, 0.0, k * self.step_deg).phi)
        return offset_column_maps(self.cols, float(r00), float(r01), float(r10), float(r11),
                                  self.frac, self.shift, *self.c)

    def at(self, k: int) -> list:
        target, col, start = self.maps(k)
        out = []
        for o in range(len(start) - 1):
            t = target[start[o]:start[o + 1]]
            out.append((t, col[start[o]:start[o + 1]], tuple(columns_box(t).tolist())))
        return out


class GivenPlacer(Placer):
    """A `Placer` whose whole-B column map ``placed = (target, col, box)`` is given (one of
    `OffsetPlacements.at`) instead of made by `place_columns` (``box`` None: found when a stage
    asks, `Placer.part_within`)."""

    def __init__(self, problem, b, k: int, placed) -> None:
        super().__init__(problem, b, k)
        target, col, box = placed
        self._given = (target, col)
        if box is not None:
            self._memo["box"] = box

    def _place(self, fp):
        return self._given


def _concat(parts) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (n, 2) int64, start (len(parts) + 1,) int64)``: the candidate lists `parts`."""
    start = np.zeros(len(parts) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(q) for q in parts])
    if not len(parts):
        return np.zeros((0, 2), np.int64), start
    return np.ascontiguousarray(np.concatenate(parts), dtype=np.int64), start


@njit(cache=True, nogil=True)
def _concat_rows(parts, n_parts):
    """``(rows (n, 2) int64, start (n_parts + 1,) int64)``: the candidate lists `parts`."""
    start = np.zeros(n_parts + 1, dtype=np.int64)
    for o in range(n_parts):
        start[o + 1] = start[o] + parts[o].shape[0]
    out = np.empty((start[n_parts], 2), dtype=np.int64)
    for o in range(n_parts):
        p = parts[o]
        for r in range(p.shape[0]):
            out[start[o] + r, 0] = p[r, 0]
            out[start[o] + r, 1] = p[r, 1]
    return out, start


def offsets_interaction(target, col, start, windows, part_of, fbox, s, mode, z0, nz,
                        colbits, word_start, words, good_runs, good_start, bad_runs, bad_start,
                        good_counts, bad_counts, costs, col_start, vz, vg, vf, a_xy, a_z0,
                        layer_group_start, good_groups, good_gstart, gfield, org, badmask,
                        ffield, full, zlo, zhi, t_col_start, t_vz, t_frame, frame_runs,
                        frame_start):
    """The interaction stage (`mhvcsp.search.interaction.InteractionStage.filter` on whole
    windows, method "auto") of every offset grid ``o`` of one rotation: B's whole column map
    ``target[start[o]:start[o + 1]], col[...]`` (`offset_column_maps`), window ``windows[o]``
    ``(i0, i1, j0, j1)`` (``i0 > i1``: none). The rest are the stage's tables: ``part_of`` its
    column map of B's part, ``fbox`` the field's ``(x0, y0, nx, ny)``, ``costs`` the
    estimates ``(votes' cost, runs, column, voxel)`` (ns; `interaction.COSTS`); a per-frame
    `mode` uses ``t_*`` and ``frame_*`` (`InteractionData.b_frames`, ``frame_runs``), mode 0
    the layer bits ``colbits, word_start, words``. Returns ``(cand (n, 2) int64, cstart
    (g + 1,) int64)``: offset ``o``'s survivors, in ``(i, j)`` order, are rows
    ``cstart[o]:cstart[o + 1]``.

    Not a kernel: it calls the coarse stage's compiled kernels once per offset grid. A kernel
    calling them linked their code and had LLVM optimise and generate it again (3.84 CPU-s of
    compiling, issue 20's cold start)."""
    from .bits import full_bits

    parts = []
    m = start.tolist()
    x0, y0, nx, ny = fbox.tolist()
    x1, y1 = x0 + nx - 1, y0 + ny - 1
    c_votes, c_runs, c_column, c_voxel = costs.tolist()
    # runs of B per (group, layer) times the field's: integers, so the sums are exact
    good_flat, bad_flat = good_counts.ravel(), bad_counts.ravel()
    rows = np.ones(int(max(1, (windows[:, 1] - windows[:, 0] + 1).max())), dtype=np.bool_)
    n_vz = vz.shape[0]
    for o, (i0, i1, j0, j1) in enumerate(windows.tolist()):
        if i0 > i1 or j0 > j1:
            parts.append(np.zeros((0, 2), dtype=np.int64))
            continue
        ptxy, psrc = restrict_columns_within(target[m[o]:m[o + 1]], col[m[o]:m[o + 1]], part_of,
                                             x0 - s * i1, x1 - s * i0, y0 - s * j1, y1 - s * j0)
        ni, nj = i1 - i0 + 1, j1 - j0 + 1
        win_lo = np.array([i0, j0], dtype=np.int64)
        check = False
        if mode != 0:
            b_runs, b_start = column_runs(ptxy, psrc, t_col_start, t_vz, t_frame,
                                          frame_start.shape[0], z0, nz)
            hits = meet_frames(full_bits(ni, nj), frame_runs, frame_start, z0, b_runs, b_start,
                               z0, nz, mode == 1, s, win_lo)
        else:
            b_runs, b_start = layer_runs(ptxy, psrc, colbits, word_start, words, nz)
            b_counts = np.diff(b_start)
            if c_votes < c_runs * float(good_flat @ b_counts):
                good = mask_to_bits(vote_candidates(
                    ptxy, psrc, col_start, vz, vg, a_xy, a_z0, layer_group_start, good_groups,
                    good_gstart, s, win_lo, np.ones((ni, nj), dtype=np.bool_)))
            else:
                good = np.zeros((ni, (nj + 63) // 64), dtype=np.uint64)
                meet_groups(good, rows[:ni], good_runs, good_start, z0, b_runs, b_start, z0, nz,
                            s, win_lo)
                if nj % 64:
                    good[:, -1] &= np.uint64((1 << (nj % 64)) - 1)
            n_good = int(np.bitwise_count(good).sum())
            if (float(n_good) * (c_column * ptxy.shape[0] + c_voxel * n_vz)
                    < c_runs * float(bad_flat @ b_counts)):
                hits = good
                check = True
            else:
                bad = np.zeros_like(good)
                meet_groups(bad, good.any(axis=1), bad_runs, bad_start, z0, b_runs, b_start, z0,
                            nz, s, win_lo)
                good &= ~bad
                hits = good
        cand = bits_to_list(hits, win_lo)
        if check and len(cand):
            cand = keep_rows(cand, verify_interaction(
                cand, ptxy, psrc, col_start, vz, vg, vf, gfield, org, badmask, ffield, mode,
                full, s, zlo, zhi))
        parts.append(cand)
    return _concat(parts)


@ahead("(int64[:, ::1], int64[::1], int64[::1], int64[:, ::1], int64[:, ::1], int64[::1], "
       "int64[::1], int64[::1], int64, uint64[::1], uint64[:, ::1], uint64[:, :, ::1], "
       "uint64[:, ::1], uint64[:, ::1], uint64[:, ::1], int64[:, ::1], uint64[:, ::1], "
       "uint64[:, :, ::1])", stage="refine")
@njit(cache=True, nogil=True)
def offsets_fidelity(target, col, start, windows, cand, cstart, part_of, fbox, s, b_sig, b_colf,
                     b_layers, a_sig, a_win, a_win2, a_index, a_cf, a_layers):
    """One field of the fidelity stage (`mhvcsp.search.fidelity.FidelityStage.filter`) for the
    candidates ``cand[cstart[o]:cstart[o + 1]]`` of every offset grid ``o`` (maps and windows
    as in `offsets_interaction`; ``part_of``: the field's B part, empty for the whole;
    ``fbox``: the field's ``(x0, y0, nx, ny)``; the rest: the field's tables). Returns the
    survivors as ``(cand, cstart)``, in order."""
    g = windows.shape[0]
    parts = []
    for o in range(g):
        c = cand[cstart[o]:cstart[o + 1]].copy()
        if c.shape[0] == 0:
            parts.append(c)
            continue
        i0, i1, j0, j1 = windows[o, 0], windows[o, 1], windows[o, 2], windows[o, 3]
        ptxy, psrc = restrict_columns_within(
            target[start[o]:start[o + 1]], col[start[o]:start[o + 1]], part_of,
            fbox[0] - s * i1, fbox[0] + fbox[2] - 1 - s * i0,
            fbox[1] - s * j1, fbox[1] + fbox[3] - 1 - s * j0)
        if ptxy.shape[0] == 0:
            parts.append(c)
            continue
        b_lo, b_src, image, tiles, extent, sup, sup_extent = placed_signatures(
            ptxy, psrc, b_sig, np.int64(TILE))   # int64, as declared (not a literal)
        shift = np.array([b_lo[0] - fbox[0], b_lo[1] - fbox[1]], dtype=np.int64)
        parts.append(keep_rows(c, verify(c, s, shift, image, tiles, extent, sup, sup_extent,
                                         b_src, b_colf, b_layers, a_sig, a_win, a_win2, a_index,
                                         a_cf, a_layers)))
    return _concat_rows(parts, g)


@ahead("(int64[:, ::1], int64[::1], int64[::1], int64[::1], int64, int64[::1], int64[::1], "
       "float64[:, ::1], float64[:, ::1], float64[:, ::1])", stage="refine")
@njit(cache=True, nogil=True)
def offsets_placed_bricks(target, col, start, cstart, ncols, b_start, e_col, s_turned,
                          b_turned, origins):
    """`mhvcsp.search.cones.SourceBricks.placed_lazy` of B's bricks (``b_start (nb + 1,)``,
    ``e_col``, ``ncols`` source columns) at every offset grid ``o`` of one rotation: placed by
    its whole column map ``target[start[o]:start[o + 1]], col[...]`` (`offset_column_maps`),
    the super-bricks' and bricks' centres ``s_turned (ns, 3)``, ``b_turned (nb, 3)`` (xy
    turned about the pivot, z kept) moved to its origin ``origins[o] (2,)``. Returns
    ``(out_start, t_start, targets, s_centre (g, ns, 3), b_centre (g, nb, 3))``, the first
    three lists of ``g`` arrays (``(nb + 1,)``, ``(ncols + 1,)``, ``(start[o + 1] - start[o],)``
    int64, `mhvcsp.search.cones.placed_starts`); only for the offsets with candidates
    (``cstart[o] < cstart[o + 1]``, as in `offsets_interaction`), the others' empty and their
    centres unset."""
    g = start.shape[0] - 1
    nb = b_start.shape[0] - 1
    ns = s_turned.shape[0]
    none = np.zeros(0, dtype=np.int64)
    out_start = [none] * g
    t_start = [none] * g
    targets = [none] * g
    s_centre = np.empty((g, ns, 3))
    b_centre = np.empty((g, nb, 3))
    for o in range(g):
        if cstart[o + 1] == cstart[o]:
            continue
        # lists of `placed_starts`'s arrays, not rows of 2-d ones: row assignments cost
        # 3.3 s of compiling instead of 0.8 s (measured)
        out_start[o], _, t_start[o], targets[o] = placed_starts(
            target[start[o]:start[o + 1]], col[start[o]:start[o + 1]], ncols, b_start, e_col)
        for r in range(ns):
            s_centre[o, r, 0] = s_turned[r, 0] + origins[o, 0]
            s_centre[o, r, 1] = s_turned[r, 1] + origins[o, 1]
            s_centre[o, r, 2] = s_turned[r, 2]
        for r in range(nb):
            b_centre[o, r, 0] = b_turned[r, 0] + origins[o, 0]
            b_centre[o, r, 1] = b_turned[r, 1] + origins[o, 1]
            b_centre[o, r, 2] = b_turned[r, 2]
    return out_start, t_start, targets, s_centre, b_centre


def _c(a, dtype):
    return np.ascontiguousarray(a, dtype=dtype)


class OffsetStages:
    """The stages of the offset grids' preparations `preps` (`mhvcsp.search.cascade.
    with_offset` of one, so the interaction and fidelity stages are shared objects) with the
    arguments of their batched kernels, made once a key: per stage ``("interaction", args)``,
    ``("fidelity", [args per field])`` or None (applied offset by offset). `costs`: the
    interaction stage's estimates (ns, `mhvcsp.search.interaction.COSTS` by default) by which
    `offsets_interaction` chooses between its exact methods. A visibility stage with occlusion
    is applied offset by offset; without, ``("visibility", PlainVisibility)``."""

    def __init__(self, preps, *, costs: tuple | None = None) -> None:
        from . import interaction
        from .fidelity import FidelityStage
        from .interaction import InteractionStage
        from .visibility import VisibilityStage

        base = preps[0]
        self.preps = preps
        self.origins = np.ascontiguousarray([np.asarray(p.problem.grid_origin, float)[:2]
                                             for p in preps], dtype=np.float64)
        self.plans = []
        for n, st in enumerate(base.stages):
            shared = all(p.stages[n] is st for p in preps)
            if (shared and isinstance(st, InteractionStage)
                    and interaction.INTERACTION_METHOD == "auto"
                    and (st.data.mode != 0 or st.layer_bits)):
                self.plans.append(("interaction", self._interaction_args(
                    base, st, interaction.COSTS if costs is None else costs)))
            elif shared and isinstance(st, FidelityStage):
                self.plans.append(("fidelity", self._fidelity_args(base, st)))
            elif (shared and isinstance(st, VisibilityStage) and st.b_columns is None
                  and (st.free_a is None or st.seen_a is not None)):
                self.plans.append(("visibility", PlainVisibility(base, st)))
            else:
                self.plans.append(None)

    @staticmethod
    def _part_of(b, key) -> np.ndarray:
        return np.zeros(0, np.int64) if key is None else _c(b.maps[key], np.int64)

    @classmethod
    def _interaction_args(cls, prep, st, costs) -> tuple:
        d = st.data
        cols = prep.b.tables[st.columns]
        none2 = np.zeros((0, 2), np.int64)
        if d.mode != 0:
            t_col_start, t_vz, t_frame = (_c(a, np.int64) for a in d.b_frames)
            frame_runs, frame_start = _c(d.frame_runs[0], np.int64), _c(d.frame_runs[1],
                                                                         np.int64)
            layer_bits = (np.zeros((0, 1, 1), np.uint64), np.zeros(1, np.int64),
                          np.zeros(0, np.int64))
        else:
            t_col_start = t_vz = t_frame = np.zeros(1, np.int64)
            frame_runs, frame_start = none2, np.zeros((1, 1), np.int64)
            layer_bits = (_c(st.layer_bits[0], np.uint64), _c(st.layer_bits[1], np.int64),
                          _c(st.layer_bits[2], np.int64))
        fbox = np.array([d.org[0], d.org[1], d.gfield.shape[0], d.gfield.shape[1]], np.int64)
        costs = np.array([costs[0] * st.vote_pairs, *costs[1:]], np.float64)
        return (cls._part_of(prep.b, st.columns), fbox, int(prep.s), int(d.mode),
                int(d.org[2]), int(d.gfield.shape[2]), *layer_bits,
                _c(d.good_runs[0], np.int64), _c(d.good_runs[1], np.int64),
                _c(d.bad_runs[0], np.int64), _c(d.bad_runs[1], np.int64),
                _c(d.good_counts, np.float64), _c(d.bad_counts, np.float64), costs,
                _c(cols.col_start, np.int64), _c(cols.vz, np.int64), _c(cols.vg, np.int64),
                _c(cols.vf, np.uint64), _c(d.a_xy, np.int64), int(d.a_z0),
                _c(d.layer_group_start, np.int64), _c(d.good_groups, np.int64),
                _c(d.good_start, np.int64), _c(d.gfield, np.uint64), _c(d.org, np.int64),
                _c(d.badmask, np.uint64), _c(d.ffield, np.uint64), _c(d.full, np.uint64),
                _c(d.zlo, np.int64), _c(d.zhi, np.int64), t_col_start, t_vz, t_frame,
                frame_runs, frame_start)

    @classmethod
    def _fidelity_args(cls, prep, st) -> list:
        out = []
        for ff, key in zip(st.fields, st.columns):
            fbox = np.array([ff.org[0], ff.org[1], ff.a_sig.shape[0], ff.a_sig.shape[1]],
                            np.int64)
            out.append((cls._part_of(prep.b, key), fbox, int(prep.s),
                        _c(ff.b_sig, np.uint64), _c(ff.b_colf, np.uint64),
                        _c(ff.b_layers, np.uint64), _c(ff.a_sig, np.uint64),
                        _c(ff.a_win, np.uint64), _c(ff.a_win2, np.uint64),
                        _c(ff.a_index, np.int64), _c(ff.a_cf, np.uint64),
                        _c(ff.a_layers, np.uint64)))
        return out


class PlainVisibility:
    """The visibility stage without occlusion ``st`` of preparation `prep` for every offset grid
    of a rotation (`survivors`): what `mhvcsp.search.visibility.VisibilityStage.filter` does per
    offset, with B's bricks, apex and axis turned once a rotation and the placed bricks' tables
    of every offset made in one call (`offsets_placed_bricks`).

    Not a kernel of its own: it calls the coarse stage's compiled `mhvcsp.search.cones.
    any_in_placed_tree` once per offset and `mhvcsp.search.cones.any_in_cone_tree` once per
    rotation. A kernel calling them would link their code and have LLVM optimise and generate
    it again (issue 20's cold start: 5.6 CPU-s of compiling for some 0.1 s of Python calls on
    the paper workload).

    With occlusion (and A's memo, `mhvcsp.search.visibility.VisibilityStage.seen_a`) the same
    with the stage's occlusion kernels in their place: `mhvcsp.search.cones.
    any_seen_from_table` per offset, sharing the stage's memo of A, and `mhvcsp.search.cones.
    any_seen_in_cone_tree` once per rotation (`mhvcsp.search.visibility.VisibilityStage.
    b_sees`, B's free-depth basis turned as the stage turns it).
    """

    def __init__(self, prep, st) -> None:
        problem = prep.problem
        vis = st.constraint
        self.bricks = st.b_bricks
        self.centres = (np.asarray(self.bricks.s_centre, np.float64),
                        np.asarray(self.bricks.centre, np.float64))
        self.step_deg = float(problem.step_deg)
        self.pivot = np.asarray(problem.pivot, float)[:2]
        self.apex_a = np.asarray(st.apex_a, dtype=np.float64)
        self.axis_a = np.asarray(st.axis_a, dtype=np.float64)
        self.apex_b = np.asarray(st.apex_b, dtype=np.float64)
        self.axis_b = np.asarray(st.axis_b, dtype=np.float64)
        self.cone = (float(np.cos(np.radians(vis.half_angle))),
                     float(np.radians(vis.half_angle)),
                     -1.0 if vis.max_range is None else float(vis.max_range))
        self.s = int(prep.s)
        self.step = float(problem.step_xy)
        self.pitch = float(problem.pitch)
        self.st = st
        self.stage = st if st.free_a is not None else None

    def _a_sees(self, tree, lazy, shifts, apex_a):
        cos_half, half, rmax = self.cone
        st = self.stage
        if st is None:
            return any_in_placed_tree(*tree, lazy, shifts, self.pitch, apex_a, self.axis_a,
                                      cos_half, half, rmax)
        f = st.free_a
        return any_seen_from_table(*tree, lazy, shifts, self.pitch, self.apex_a, self.axis_a,
                                   cos_half, half, rmax, f.basis, f.delta, f.start, f.free,
                                   *st.coarse_a, *st.a_memo())

    def survivors(self, target, col, start, cand, cstart, k: int,
                  origins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The candidates ``cand[cstart[o]:cstart[o + 1]] (n, 2)`` of each offset grid ``o``
        (origin ``origins[o] (2,)`` metres, B's whole column map ``target[start[o]:start[o +
        1]], col[...]``, `offset_column_maps`) at rotation index `k` that the stage keeps:
        ``(cand, cstart)``, in order. B's cone without occlusion is tested first, every
        candidate against A's tree in one call (it needs no placed bricks and rejects the most,
        as in `mhvcsp.search.visibility.VisibilityStage.filter`), A's cone per offset on what
        is left against that offset's placed B, and, with occlusion, B's occluded cone of
        every candidate A sees in one call (it holds only where the plain one does)."""
        from ..geometry.placement import Pose, rotation_of

        R = rotation_of(Pose(0.0, 0.0, k * self.step_deg).phi)
        g = len(cstart) - 1
        axis_b = self.axis_b.copy()
        axis_b[:2] = axis_b[:2] @ R.T
        apex_b = self.apex_b.copy()
        apex_b[:2] = (self.apex_b[:2] - self.pivot) @ R.T
        o_of = np.repeat(np.arange(g), np.diff(cstart))
        apexes = np.empty((len(cand), 3))
        apexes[:, 0] = apex_b[0] + (origins[o_of, 0] + cand[:, 0] * self.step)
        apexes[:, 1] = apex_b[1] + (origins[o_of, 1] + cand[:, 1] * self.step)
        apexes[:, 2] = apex_b[2]
        live = np.flatnonzero(any_in_cone_tree(
            *self.st.a_tree.arrays(), np.zeros((len(cand), 3), np.int64), self.pitch, apexes,
            axis_b, *self.cone))
        lstart = np.searchsorted(live, cstart).astype(np.int64)
        keep = np.zeros(len(cand), dtype=np.bool_)
        if len(live):
            turned = []   # `SourceBricks.placed_lazy`'s move, the origins added per offset
            for c in self.centres:
                t = c.copy()
                t[:, :2] = (c[:, :2] - self.pivot) @ R.T
                turned.append(t)
            bricks = self.bricks
            out_start, t_start, targets, s_c, b_c = offsets_placed_bricks(
                target, col, start, lstart, bricks.ncols, bricks.b_start, bricks.e_col,
                *turned, origins)
            filled = np.zeros((g, len(bricks.b_start) - 1), dtype=np.bool_)
            shifts = np.zeros((len(live), 3), dtype=np.int64)
            shifts[:, :2] = cand[live] * self.s
            apex_a = np.repeat(self.apex_a[None], len(live), axis=0)
            a_sees = np.zeros(len(live), dtype=np.bool_)
            for o in range(g):
                c0, c1 = int(lstart[o]), int(lstart[o + 1])
                if c1 == c0:
                    continue
                lazy = (filled[o], bricks.b_start, bricks.e_col, bricks.e_v0, bricks.e_v1,
                        t_start[o], targets[o], target[start[o]:start[o + 1]])
                a_sees[c0:c1] = self._a_sees(
                    (s_c[o], bricks.s_radius, bricks.s_start, b_c[o], bricks.radius,
                     out_start[o], np.empty((out_start[o][-1], 4), dtype=np.int64), bricks.vz),
                    lazy, shifts[c0:c1], apex_a[c0:c1])
            sel = live[a_sees]
            if self.stage is None:
                keep[sel] = True
            elif len(sel):
                keep[sel] = self.st.b_sees(apexes[sel], axis_b, R, self.pitch, self.cone)
        kept = np.concatenate([[0], np.cumsum(keep)])
        return (np.ascontiguousarray(cand[keep], dtype=np.int64),
                np.ascontiguousarray(kept[cstart], dtype=np.int64))


def evaluate_offsets(stages: OffsetStages, k: int, maps) -> list:
    """`mhvcsp.search.cascade.evaluate_rotation` of every offset grid's preparation at
    rotation index `k`, B placed by ``maps = OffsetPlacements.maps(k)``: one
    `mhvcsp.search.cascade.RotationResult` per offset, the same counts and survivors."""
    from .cascade import RotationResult
    from .stage import Candidates, Rotation

    preps = stages.preps
    target, col, start = maps
    g = len(preps)
    ranges = [p.windows[k] for p in preps]
    windows = np.array([(0, -1, 0, -1) if r is None else r for r in ranges], dtype=np.int64)
    counts = [[0 if r is None else (r[1] - r[0] + 1) * (r[3] - r[2] + 1)] for r in ranges]
    per = [None if r is None else Candidates.whole_window(r) for r in ranges]
    listed = None                       # (cand, cstart) once a batched stage has listed them
    rotations: dict = {}

    def rotation(o):
        if o not in rotations:
            placed = (target[start[o]:start[o + 1]], col[start[o]:start[o + 1]], None)
            p = preps[o]
            rotations[o] = Rotation(p.problem, k, p.s, ranges[o],
                                    GivenPlacer(p.problem, p.b, k, placed))
        return rotations[o]

    for n, plan in enumerate(stages.plans):
        fresh = listed is None and all(c is None or not c.bounded for c in per)
        if plan is not None and plan[0] == "interaction" and fresh:
            live = np.array([[0, -1, 0, -1] if c[-1] == 0 else w
                             for c, w in zip(counts, windows.tolist())], dtype=np.int64)
            listed = offsets_interaction(target, col, start, live, *plan[1])
        elif plan is not None and plan[0] in ("fidelity", "visibility"):
            if listed is None:
                parts = [np.zeros((0, 2), np.int64) if c is None or cn[-1] == 0
                         else c.as_list() for c, cn in zip(per, counts)]
                listed = (np.concatenate(parts), np.cumsum([0] + [len(q) for q in parts]))
                listed = (np.ascontiguousarray(listed[0], dtype=np.int64),
                          np.ascontiguousarray(listed[1], dtype=np.int64))
            if plan[0] == "visibility":
                if len(listed[0]):
                    listed = plan[1].survivors(target, col, start, *listed, k, stages.origins)
            else:
                for args in plan[1]:
                    listed = offsets_fidelity(target, col, start, windows, *listed, *args)
        else:
            if listed is not None:
                cand, cstart = listed
                per = [None if r is None else Candidates(r).with_list(
                    cand[cstart[o]:cstart[o + 1]]) for o, r in enumerate(ranges)]
                listed = None
            for o in range(g):
                if counts[o][-1] == 0:
                    continue
                per[o] = preps[o].stages[n].filter(rotation(o), per[o])
        for o in range(g):
            if counts[o][-1] == 0:
                counts[o].append(0)
            elif listed is not None:
                counts[o].append(int(listed[1][o + 1] - listed[1][o]))
            else:
                counts[o].append(len(per[o]))
    out = []
    for o, (p, r) in enumerate(zip(preps, ranges)):
        if r is None:
            out.append(RotationResult(k, (0,) * len(p.stage_names), np.zeros(0, np.int64),
                                      np.zeros(0, np.int64)))
            continue
        cand = (listed[0][listed[1][o]:listed[1][o + 1]] if listed is not None
                else per[o].as_list())
        og = p.off_grid
        off = og.within(r) if len(og.i) or len(og.j) else None   # within: None for none
        if off is not None:
            cand = p.off_grid.fix(p.problem, k, cand, off, r)
        out.append(RotationResult(k, tuple(counts[o]), cand[:, 0].copy(), cand[:, 1].copy()))
    return out
