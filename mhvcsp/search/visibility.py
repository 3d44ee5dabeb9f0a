"""The visibility stage: cone tests of voxel centres culled by two levels of bounding spheres.

B's spheres are its unplaced bricks moved rigidly (`mhvcsp.search.cones`). With occlusion, each
viewer's cone rays are cast once (Embree, `mhvcsp.geometry.rays.free_depths`) against its own
labelled surface, in its own coordinates, since the eye and the own MHV move together: a centre
then counts only when it is nearer than the free depth of its ray, the same test as the
reference `Visibility.holds`.

A's cone and free depths are the same at every pose (A is the anchor) and B's placed voxels lie
on A's grid, so A's answer per grid voxel is remembered (`cones.SeenTable`, 8 layers a cell):
the voxels that neighbouring translations and rotations share are tested once. B's cone moves
with the pose, so its test is made afresh per query.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Hashable

import numpy as np

from ..constraints import Visibility, cone_of, own_free_depths
from ..geometry.rays import FreeDepths
from . import cones, kernels
from .stage import Candidates, Rotation, Setup, union_of_windows

__all__ = ["VisibilityStage", "prepare", "for_setup"]


@dataclass(frozen=True, eq=False)
class VisibilityStage:
    constraint: Visibility
    apex_a: np.ndarray             # (3,) A's cone
    axis_a: np.ndarray
    apex_b: np.ndarray             # (3,) B's cone, unplaced
    axis_b: np.ndarray
    b_columns: Hashable            # key of the whole B's column table
    b_bricks: cones.SourceBricks   # B's unplaced bricks
    a_tree: cones.ConeTree         # A's voxels
    free_a: FreeDepths | None      # with occlusion: A's and B's (unplaced) free depths
    free_b: FreeDepths | None
    coarse_a: tuple | None         # their `cones.coarse_free` maps
    coarse_b: tuple | None
    seen_a: cones.SeenTable | None = None   # with occlusion: where A's memo lies
    name: str = "visibility"
    nbytes: int = 0
    window_bytes_per_cell: int = 0
    _memo: dict = field(default_factory=dict, repr=False)   # this process's memo of A

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_memo"] = {}          # a memo is filled per process
        return state

    def a_memo(self) -> tuple[np.ndarray, np.ndarray]:
        """``(memo, lo)`` of A's `cones.SeenTable` in this process (made at the first call)."""
        if "a" not in self._memo:
            self._memo["a"] = self.seen_a.memo()
        return self._memo["a"], self.seen_a.lo

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        cand = candidates.as_list()
        if len(cand) == 0:
            return candidates.with_list(cand)
        vis = self.constraint
        problem = rotation.problem
        placer = rotation.placer
        p = problem.pitch
        s = rotation.s
        step = float(problem.step_xy)
        ca = problem.grid_origin
        R = placer.rotation()
        axis_b = np.asarray(self.axis_b, dtype=np.float64).copy()   # `place_vectors`, R once
        axis_b[:2] = axis_b[:2] @ R.T
        base = (np.asarray(self.apex_b, float)[:2] - np.asarray(problem.pivot, float)[:2]) @ R.T
        x = ca[0] + cand[:, 0] * step
        y = ca[1] + cand[:, 1] * step
        apex_b = np.empty((len(cand), 3))
        apex_b[:, 0] = base[0] + x
        apex_b[:, 1] = base[1] + y
        apex_b[:, 2] = self.apex_b[2]
        cos_half = float(np.cos(np.radians(vis.half_angle)))
        rmax = -1.0 if vis.max_range is None else float(vis.max_range)
        half = float(np.radians(vis.half_angle))
        if self.free_a is None:
            return candidates.with_list(self._plain(rotation, cand, apex_b, axis_b, R,
                                                    (cos_half, half, rmax)))
        # B's cone without occlusion holds wherever B's cone with it does and needs no placed
        # bricks: the candidates it rejects skip both occlusion kernels
        ok = cones.any_in_cone_tree(*self.a_tree.arrays(), np.zeros((len(cand), 3), np.int64),
                                    p, apex_b, axis_b, cos_half, half, rmax)
        if not ok.all():
            cand, apex_b = kernels.keep_rows(cand, ok), apex_b[ok]
            if len(cand) == 0:
                return candidates.with_list(cand)
        # A's cone against B's placed whole MHV: centres of (ijk0 + shift) voxels, the bricks
        # of the unplaced B moved rigidly (`mhvcsp.search.cones`)
        ptxy, psrc, _ = placer.part(self.b_columns)
        pivot_xy, to_xy = np.asarray(problem.pivot, float)[:2], np.asarray(ca, float)[:2]
        shifts = np.zeros((len(cand), 3), dtype=np.int64)
        shifts[:, :2] = cand * s
        f = self.free_a
        if self.seen_a is None:
            b_tree = self.b_bricks.placed(ptxy, psrc, R, pivot_xy, to_xy)
            a_sees = cones.any_seen_in_cone_tree(*b_tree.arrays(), shifts, p,
                                                 self._apexes_a(len(cand)), self.axis_a,
                                                 cos_half, half, rmax, f.basis, f.delta,
                                                 f.start, f.free, *self.coarse_a)
        else:   # the memo kernel takes one apex; few bricks are opened: write only theirs
            b_tree, lazy = self.b_bricks.placed_lazy(ptxy, psrc, R, pivot_xy, to_xy)
            a_sees = cones.any_seen_from_table(
                *b_tree.arrays(), lazy, shifts, p, np.asarray(self.apex_a, float),
                self.axis_a, cos_half, half, rmax, f.basis, f.delta, f.start, f.free,
                *self.coarse_a, *self.a_memo())
        b_sees = np.zeros(len(cand), dtype=bool)
        sel = np.flatnonzero(a_sees)
        if len(sel):
            b_sees[sel] = self.b_sees(apex_b[sel], axis_b, R, p, (cos_half, half, rmax))
        return candidates.with_list(cand[a_sees & b_sees])

    def _plain(self, rotation: Rotation, cand: np.ndarray, apex_b: np.ndarray,
               axis_b: np.ndarray, R: np.ndarray, cone: tuple) -> np.ndarray:
        """The candidates ``cand (n, 2)`` that pass without occlusion, in order: B's cone first
        (it needs no placed bricks and rejects the most: 9 % of the paper search's candidates
        against A's 2 %, and every one of a fifth of its rotations, which then place no
        bricks), then A's cone against B's bricks on what is left."""
        problem = rotation.problem
        p = problem.pitch
        ok = self.b_sees(apex_b, axis_b, R, p, cone)
        if not ok.all():
            cand = kernels.keep_rows(cand, ok)
            if len(cand) == 0:
                return cand
        ptxy, psrc, _ = rotation.placer.part(self.b_columns)
        ca = problem.grid_origin
        pivot_xy, to_xy = np.asarray(problem.pivot, float)[:2], np.asarray(ca, float)[:2]
        shifts = np.zeros((len(cand), 3), dtype=np.int64)
        shifts[:, :2] = cand * rotation.s
        b_tree, lazy = self.b_bricks.placed_lazy(ptxy, psrc, R, pivot_xy, to_xy)
        a_sees = cones.any_in_placed_tree(*b_tree.arrays(), lazy, shifts, p,
                                          self._apexes_a(len(cand)), self.axis_a, *cone)
        return kernels.keep_rows(cand, a_sees)

    def _apexes_a(self, n: int) -> np.ndarray:
        """``(n, 3)`` rows of A's apex (C-contiguous, as the cone kernels take them): a view
        of one array kept in this process's memo, grown as needed, not a repeat per call."""
        rep = self._memo.get("apex_a")
        if rep is None or len(rep) < n:
            rep = np.repeat(np.asarray(self.apex_a, float)[None], max(n, 1024), axis=0)
            self._memo["apex_a"] = rep
        return rep[:n]

    def b_sees(self, apexes: np.ndarray, axis_b: np.ndarray, R: np.ndarray, pitch: float,
               cone: tuple) -> np.ndarray:
        """``(n,) bool``: whether B's cone from each of `apexes` (``(n, 3)`` float, metres;
        B placed, its axis `axis_b` turned by the rotation ``R`` ``(2, 2)``) reaches a voxel of
        A's whole MHV, with occlusion nearer than B's own free depth of its direction (B's
        free-depth basis turned by ``R`` as the axis is); `cone`: ``(cos_half, half, rmax)``."""
        queries = np.zeros((len(apexes), 3), np.int64)
        apexes = np.ascontiguousarray(apexes)
        f = self.free_b
        if f is None:
            return cones.any_in_cone_tree(*self.a_tree.arrays(), queries, pitch, apexes, axis_b,
                                          *cone)
        basis = f.basis.copy()                 # `place_vectors` of the basis, as axis_b
        basis[:, :2] = f.basis[:, :2] @ R.T
        return cones.any_seen_in_cone_tree(*self.a_tree.arrays(), queries, pitch, apexes, axis_b,
                                           *cone, np.ascontiguousarray(basis), f.delta,
                                           f.start, f.free, *self.coarse_b)


def prepare(setup: Setup, vis: Visibility) -> VisibilityStage:
    problem = setup.problem
    vis._check_frames(problem)
    apex_a, axis_a = cone_of(problem.A, vis.frames)
    apex_b, axis_b = cone_of(problem.B, vis.frames)
    key = setup.b.part(None)
    cols = setup.b[key]
    free_a = own_free_depths(problem, vis, "A") if vis.occlusion else None
    free_b = own_free_depths(problem, vis, "B") if vis.occlusion else None
    coarse_a = None if free_a is None else cones.coarse_free(free_a)
    coarse_b = None if free_b is None else cones.coarse_free(free_b)
    seen_a = None if free_a is None else _seen_table(setup, cols)
    return VisibilityStage(vis, apex_a, axis_a, apex_b, axis_b, key,
                           cones.source_bricks(cols.ijk, cols.col_start, problem.pitch),
                           cones.tree_of_voxels(problem.A.whole.ijk, problem.pitch),
                           free_a, free_b, coarse_a, coarse_b, seen_a,
                           nbytes=_nbytes(free_a, free_b, coarse_a, coarse_b, seen_a))


def _nbytes(free_a, free_b, coarse_a, coarse_b, seen_a) -> int:
    if free_a is None:
        return 0
    return int(free_a.nbytes + free_b.nbytes + sum(a.nbytes for a in coarse_a[:3] + coarse_b[:3])
               + (0 if seen_a is None else seen_a.nbytes))


def for_setup(setup: Setup, st: VisibilityStage) -> VisibilityStage:
    """What ``prepare(setup, st.constraint)`` makes, given `st`, made by `prepare` for the same
    A, B and constraint on another grid (the coarse search's, handed to the sub-grid
    refinement): the cones, B's bricks, A's tree and, with occlusion, the free depths and their
    maps depend on A, B and the constraint only and are taken from `st`; what depends on the
    windows, where A's memo lies (`_seen_table`), is made again, with an empty memo."""
    if st.free_a is None:
        return st
    seen_a = _seen_table(setup, setup.b[st.b_columns])
    return dataclasses.replace(st, seen_a=seen_a, _memo={}, nbytes=_nbytes(
        st.free_a, st.free_b, st.coarse_a, st.coarse_b, seen_a))


_MAX_TABLE_BYTES = 1 << 27


def _seen_table(setup: Setup, cols) -> cones.SeenTable | None:
    """Where A's memo lies: every grid voxel B's placed voxels can reach in the search's windows
    (B's centres lie within its largest distance from the pivot of the placed pivot, the grid
    origin, shifted by the translations), or None when that is larger than `_MAX_TABLE_BYTES`.
    `cols`: the whole B's `mhvcsp.search.columns.Columns` (its columns give the distance, its
    layers the heights: a pass over the columns, not over the voxels)."""
    problem = setup.problem
    union = union_of_windows(setup.windows)
    if union is None or len(cols.vz) == 0:
        return None
    p = float(problem.pitch)
    centres = (cols.footprint.ijk[:, :2].astype(np.float64) + 0.5) * p
    r = float(np.sqrt(((centres - np.asarray(problem.pivot, float)[:2]) ** 2).sum(axis=1)).max())
    o = np.asarray(problem.grid_origin, float)[:2]
    lo = np.floor((o - r) / p).astype(np.int64) - 2 + np.array([union[0], union[2]]) * setup.s
    hi = np.ceil((o + r) / p).astype(np.int64) + 2 + np.array([union[1], union[3]]) * setup.s
    zlo, zhi = int(cols.vz.min()) // cones.BRICK, int(cols.vz.max()) // cones.BRICK
    table = cones.SeenTable(np.array([lo[0], lo[1], zlo], dtype=np.int64),
                            (int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1), zhi - zlo + 1))
    return table if table.nbytes <= _MAX_TABLE_BYTES else None
