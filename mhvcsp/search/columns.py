"""B as columns, and B placed at one rotation: the tables every stage of the cascade reads.

For a rotation ``phi_k`` B is placed once, at grid translation ``(0, 0)``, as a *column map*:
`mhvcsp.constraints.place_columns` (the column map of `place_mhv`) applied to B's footprint
(one voxel per column, carrying the column's id) says which source column every target column
copies. Yaw does not change a column, so every part of B follows from that map without moving
a voxel, and the grid translation ``(i, j)`` is the exact integer shift ``(s i, s j)`` of it
(``s = step_xy / pitch``; `place_mhv` quantises translations so that this holds to the bit).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any, Hashable, Iterator, Mapping

import numpy as np

from ..constraints import KeyProblem
from ..geometry.placement import Pose, place_columns, placed_column_boxes, rotation_of
from ..volumes.mhv import MHV
from . import kernels

__all__ = ["Columns", "ReadOnlyMap", "BColumns", "ColumnsBuilder", "Placer", "footprint",
           "column_starts",
           "columns_of", "column_interior", "boundary_columns", "column_map", "expand",
           "placed_boxes"]


class ReadOnlyMap(Mapping):
    """A mapping that cannot be changed once made (and, unlike ``MappingProxyType``, pickles:
    prepared problems are sent to Dask workers)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping | None = None) -> None:
        self._items = dict(items or {})

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self) -> Iterator:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __getstate__(self):
        return self._items

    def __setstate__(self, items) -> None:
        self._items = items

    def __repr__(self) -> str:
        return f"ReadOnlyMap({self._items!r})"


@dataclass(frozen=True, eq=False)
class Columns:
    """One part of B (unplaced) as columns: the arrays of `mhvcsp.search.kernels`."""

    footprint: MHV             # one voxel per column at k = 0, t_start = the column's id
    col_start: np.ndarray      # (ncols + 1,) int64
    vz: np.ndarray             # (nv,) int64 layer
    vg: np.ndarray             # (nv,) int64 group (0 unless an interaction needs groups)
    vf: np.ndarray             # (nv, w) uint64 frame words
    ijk: np.ndarray            # (nv, 3) int64 source voxel indices (column order)

    @property
    def nbytes(self) -> int:
        """What the memory estimate counts for these tables."""
        return int(self.vf.nbytes + self.vz.nbytes * 3 + self.ijk.nbytes)


def footprint(cols_ij: np.ndarray, like: MHV, name: str) -> MHV:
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


def column_starts(mhv: MHV) -> np.ndarray:
    """``(ncols,) int64``: the first voxel row of every column of `mhv` (sorted by (i, j, k),
    so every column is contiguous), found on ``(i, j)`` as one int64 per voxel."""
    n = len(mhv)
    key = np.ascontiguousarray(mhv.ijk[:, :2], dtype=np.int32).view(np.int64).reshape(n)
    new = np.ones(n, dtype=bool)
    np.not_equal(key[1:], key[:-1], out=new[1:])
    return np.flatnonzero(new)


def columns_of(mhv: MHV, groups: np.ndarray | None) -> Columns:
    """The column tables of `mhv`; `groups (nv,)` the interaction group of every voxel."""
    ijk = mhv.ijk.astype(np.int64)
    n = len(ijk)
    starts = column_starts(mhv)
    col_start = np.append(starts, n).astype(np.int64)
    vg = np.zeros(n, np.int64) if groups is None else groups.astype(np.int64)
    return Columns(footprint(ijk[starts, :2], mhv, f"{mhv.name}/columns"), col_start,
                   np.ascontiguousarray(ijk[:, 2]), np.ascontiguousarray(vg),
                   np.ascontiguousarray(mhv.frames, dtype=np.uint64), ijk)


_INTERIOR: "weakref.WeakKeyDictionary[MHV, tuple]" = weakref.WeakKeyDictionary()


def column_interior(mhv: MHV) -> tuple[np.ndarray, np.ndarray]:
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
    ij = mhv.ijk[column_starts(mhv), :2].astype(np.int64)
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


def boundary_columns(mhv: MHV) -> np.ndarray:
    """(n, 2) int64: columns of `mhv` with a missing 8-neighbour column (`column_interior`)."""
    ij, full = column_interior(mhv)
    return ij[~full]


def column_map(whole_ij: np.ndarray, part_ij: np.ndarray) -> np.ndarray:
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


def expand(ptxy: np.ndarray, psrc: np.ndarray, cols: Columns) -> np.ndarray:
    """(n, 3) int64 voxels of a placed part at translation (0, 0), column by column."""
    lens = cols.col_start[psrc + 1] - cols.col_start[psrc]
    total = int(lens.sum())
    first = np.repeat(cols.col_start[psrc] - (np.cumsum(lens) - lens), lens)
    idx = first + np.arange(total)
    out = np.empty((total, 3), dtype=np.int64)
    out[:, :2] = np.repeat(ptxy, lens, axis=0)
    out[:, 2] = cols.vz[idx]
    return out


@dataclass(frozen=True, eq=False)
class BColumns:
    """Every column table of B the stages use, by key (None: the whole B), and for each part
    the row of every whole column in the part's table (-1: not in the part)."""

    boundary: MHV              # footprint of the boundary columns of the whole B
    tables: ReadOnlyMap        # key -> Columns
    maps: ReadOnlyMap          # key (not None) -> (whole columns,) int64

    @property
    def nbytes(self) -> int:
        return sum(c.nbytes for c in self.tables.values())


class ColumnsBuilder:
    """Collects B's column tables while the stages are prepared; `freeze` makes `BColumns`."""

    def __init__(self, problem: KeyProblem) -> None:
        whole = problem.B.whole
        self.boundary = footprint(boundary_columns(whole), whole, "B/boundary")
        self._problem = problem
        self._tables: dict[Hashable, Columns] = {}

    def add(self, tag: str, columns: Columns) -> Hashable:
        """Register `columns` under a new key ``(tag, n)``; returns the key."""
        key = (tag, len(self._tables))
        self._tables[key] = columns
        return key

    def part(self, part: str | None) -> Hashable:
        """The key of the (ungrouped) table of B's `part` (None or "*": the whole), made once."""
        key = None if part in (None, "*") else part
        if key not in self._tables:
            self._tables[key] = columns_of(self._problem.B.part(part), None)
        return key

    def __getitem__(self, key: Hashable) -> Columns:
        return self._tables[key]

    def freeze(self) -> BColumns:
        whole = self._tables[self.part(None)]
        whole_ij = whole.footprint.ijk[:, :2].astype(np.int64)
        maps = {key: column_map(whole_ij, cols.footprint.ijk[:, :2].astype(np.int64))
                for key, cols in self._tables.items() if key is not None}
        return BColumns(self.boundary, ReadOnlyMap(self._tables), ReadOnlyMap(maps))


class Placer:
    """B placed at rotation `k`, grid translation (0, 0): column maps made on demand (a working
    memo of one rotation's evaluation, not prepared data)."""

    def __init__(self, problem: KeyProblem, b: BColumns | ColumnsBuilder, k: int) -> None:
        c = problem.grid_origin
        self.problem = problem
        self.b = b
        self.pose = Pose(c[0], c[1], k * float(problem.step_deg))
        self._memo: dict[Any, Any] = {}

    def rotation(self) -> np.ndarray:
        """``rotation_2d`` of the rotation (2, 2), the matrix `place_columns` uses."""
        if "R" not in self._memo:   # cached per angle: every key places at the same angles
            self._memo["R"] = rotation_of(self.pose.phi)
        return self._memo["R"]

    def _place(self, fp: MHV) -> tuple[np.ndarray, np.ndarray]:
        # the column map of `place_mhv`: a footprint's rows are its columns, so the source
        # column of a target is the id `place_mhv` would copy into its t_start
        return place_columns(fp, pivot=self.problem.pivot, pose=self.pose)

    def part(self, key: Hashable):
        """``(txy, src, columns)`` of B's table `key` (see `mhvcsp.search.kernels`).

        Only the whole B is placed: a target column copies the source column its centre falls
        in, whatever else is there, so a part's column map is the whole's restricted to the
        part's columns (the same rows, in the same order, as placing the part).
        """
        memo_key = ("part", key)
        if memo_key not in self._memo:
            cols = self.b.tables[key]
            if key is None:
                self._memo[memo_key] = self._place(cols.footprint) + (cols,)
            else:
                txy, src, _ = self.part(None)
                self._memo[memo_key] = kernels.restrict_columns(txy, src, self.b.maps[key]) + (
                    cols,)
        return self._memo[memo_key]

    def part_within(self, key: Hashable, org: np.ndarray, shape, s: int, window):
        """`part` restricted to the placed columns that land in the field box ``org (2,)``,
        ``shape (2,)`` (voxels) at some translation of `window` ``(i0, i1, j0, j1)`` (``s``
        voxels a step): the others cannot meet the field, so a stage that only looks there
        may drop them (exact); cut from the whole B's column map in one pass, not kept."""
        i0, i1, j0, j1 = window
        box = (int(org[0]) - s * i1, int(org[0]) + int(shape[0]) - 1 - s * i0,
               int(org[1]) - s * j1, int(org[1]) + int(shape[1]) - 1 - s * j0)
        txy, tsrc, _ = self.part(None)
        if "box" not in self._memo:
            self._memo["box"] = tuple(kernels.columns_box(txy).tolist())
        lo_x, hi_x, lo_y, hi_y = self._memo["box"]
        if box[0] <= lo_x and hi_x <= box[1] and box[2] <= lo_y and hi_y <= box[3]:
            return self.part(key)           # nothing to drop: the part as every stage has it
        ptxy, psrc = kernels.restrict_columns_within(
            txy, tsrc, _no_part() if key is None else self.b.maps[key], *box)
        return ptxy, psrc, self.b.tables[key]


def _no_part() -> np.ndarray:
    return np.zeros(0, dtype=np.int64)


def placed_boxes(problem: KeyProblem, b: BColumns | ColumnsBuilder,
                 rotations) -> np.ndarray:
    """``(len(rotations), 4) int64``: the box ``(i_lo, i_hi, j_lo, j_hi)`` of B placed at each
    rotation index, grid translation (0, 0), as that of its placed boundary columns
    (`column_interior`; ``i_lo > i_hi``: none), all rotations in one compiled pass."""
    c = problem.grid_origin
    step = float(problem.step_deg)
    return placed_column_boxes(b.boundary, pivot=problem.pivot,
                               poses=[Pose(c[0], c[1], k * step) for k in rotations])
