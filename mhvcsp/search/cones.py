"""Visual-cone tests of the search: is some voxel centre of a volume inside a cone, per query.

A volume is held as a two-level tree of bounding spheres over its voxel centres, a `ConeTree`:
*bricks* of ``8^3`` voxels and *super-bricks* of ``4^3`` bricks. A brick lists *entries*,
``(x, y, v0, v1)``: the voxels ``(x, y, vz[v])`` for ``v0 <= v < v1`` (one column's part inside the
brick). A query skips every sphere outside the cone, accepts a non-empty brick whose sphere lies
inside it, and tests the centres of the rest one by one with the reference's predicate
(`mhvcsp.search.kernels.centre_in_cone`), so the answer is the reference's.

B's placed volume changes with the rotation, but its bricks need not be rebuilt from the placed
voxels: a placed voxel of B copies a source voxel whose centre maps to within ``sqrt(2) / 2``
voxel of it (inverse nearest-neighbour sampling of columns, docs/internals.md), so the bricks of
the *unplaced* B, moved rigidly and grown by that much, bound the placed voxels that come from
them. `SourceBricks.placed` turns them into the `ConeTree` of a rotation from the column map
alone (which target columns copy which source column), in time linear in the columns.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from ..jit import ahead
from .kernels import centre_in_cone

__all__ = ["ConeTree", "SourceBricks", "SeenTable", "tree_of_voxels", "source_bricks",
           "any_in_cone_tree", "any_seen_in_cone_tree", "coarse_free",
           "any_seen_from_table", "any_in_placed_tree", "all_open", "placed_starts"]

BRICK = 8
SUPER = 4
_HISTORY = 8
_HISTORY_TREE = 16   # the tree kernel's ring of earlier witnesses
_SCAN_BOUND = 8       # A's memo kernel bounds the free depths of bricks of this many entries
_ENTRY_BOUND = 1      # B's scans bound a column spanning this many layers or more on its own
_WITNESS_REACH = 0.05  # metres: the tree kernel's witness keeps its free depth bounds this far
# placed centres lie within sqrt(2)/2 voxel of their source centre moved rigidly; the translation
# is quantised to 2**-20 voxel (`mhvcsp.geometry.placement.split_translation`): 0.75 covers both
_GROW = 0.75
# the helpers that only kernels call: no Python entry point (a wrapper unboxing every argument,
# compiled with each signature and never used; tests call them through a compiled shim)
_callee = njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)


@dataclass(frozen=True, eq=False)
class ConeTree:
    """Bounding spheres over voxel centres (metres) and the voxels below them.

    ``s_centre (ns, 3)``, ``s_radius (ns,)``, ``s_start (ns + 1,)``: super-bricks and their
    bricks ``s_start[s]:s_start[s + 1]``; ``b_centre (nb, 3)``, ``b_radius (nb,)``,
    ``b_start (nb + 1,)``: bricks and their entries; ``entries (ne, 4) int64`` of
    ``(x, y, v0, v1)``; ``vz (nv,) int64`` layers.
    """

    s_centre: np.ndarray
    s_radius: np.ndarray
    s_start: np.ndarray
    b_centre: np.ndarray
    b_radius: np.ndarray
    b_start: np.ndarray
    entries: np.ndarray
    vz: np.ndarray

    def arrays(self) -> tuple:
        return (self.s_centre, self.s_radius, self.s_start, self.b_centre, self.b_radius,
                self.b_start, self.entries, self.vz)


@dataclass(frozen=True, eq=False)
class SeenTable:
    """Where a memo of a fixed viewer's answers per grid voxel lies: cell ``(x, y, z)`` of the
    ``shape`` array holds grid column ``(lo[0] + x, lo[1] + y)``, layers ``8 (lo[2] + z)`` to
    ``8 (lo[2] + z) + 7``, as ``uint16``: bit ``8 + l`` set once layer ``l`` is tested, bit
    ``l`` its answer (`any_seen_from_table`). Voxels outside are tested directly."""

    lo: np.ndarray         # (3,) int64
    shape: tuple[int, int, int]

    @property
    def nbytes(self) -> int:
        return 2 * int(np.prod(self.shape))

    def memo(self) -> np.ndarray:
        """A new, empty memo (nothing tested yet)."""
        return np.zeros(self.shape, dtype=np.uint16)


def _group(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stable order grouping equal `keys` and the group starts (with the end)."""
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    new = np.ones(len(k), dtype=bool)
    new[1:] = k[1:] != k[:-1]
    return order, np.append(np.flatnonzero(new), len(k)).astype(np.int64)


def _super(b_index: np.ndarray, b_centre: np.ndarray, b_radius: np.ndarray):
    """Super-bricks over bricks with integer indices ``b_index (nb, 3)``: the brick order and
    ``(s_centre, s_radius, s_start)``; each super sphere holds its bricks' spheres."""
    sk = b_index // SUPER
    lo = sk.min(axis=0)
    span = sk.max(axis=0) - lo + 1
    key = ((sk[:, 0] - lo[0]) * span[1] + (sk[:, 1] - lo[1])) * span[2] + (sk[:, 2] - lo[2])
    order, start = _group(key)
    c, r = b_centre[order], b_radius[order]
    cmin = np.minimum.reduceat(c, start[:-1], axis=0)
    cmax = np.maximum.reduceat(c, start[:-1], axis=0)
    s_centre = (cmin + cmax) / 2
    owner = np.repeat(np.arange(len(start) - 1), np.diff(start))
    dist = np.linalg.norm(c - s_centre[owner], axis=1) + r
    s_radius = np.maximum.reduceat(dist, start[:-1]) * (1 + 1e-12)
    return order, np.ascontiguousarray(s_centre), s_radius, start


@ahead("(int64[:, ::1],)")
@njit(cache=True, nogil=True)
def _column_brick_starts(ijk):
    """First row of every (column, brick layer) run of a voxel set sorted by (i, j, k)."""
    n = ijk.shape[0]
    e0 = np.empty(n, dtype=np.int64)
    m = 0
    for v in range(n):
        if (v == 0 or ijk[v, 0] != ijk[v - 1, 0] or ijk[v, 1] != ijk[v - 1, 1]
                or ijk[v, 2] // BRICK != ijk[v - 1, 2] // BRICK):
            e0[m] = v
            m += 1
    return e0[:m].copy()


def _bricks_of_columns(ijk: np.ndarray, pitch: float):
    """Bricks of a sorted voxel set: per brick its index, centre, radius and its entries as
    ``(column row, v0, v1)`` (rows into ``ijk``), bricks in any order, entries grouped.

    A brick's box is that of its entries (a column's layers are sorted): the extreme centres
    are those of the extreme indices, ``(index + 0.5) * pitch`` being increasing.
    """
    n = len(ijk)
    e0 = _column_brick_starts(ijk)
    e1 = np.append(e0[1:], n)
    eb = ijk[e0] // BRICK
    lo = eb.min(axis=0)
    span = eb.max(axis=0) - lo + 1
    key = ((eb[:, 0] - lo[0]) * span[1] + (eb[:, 1] - lo[1])) * span[2] + (eb[:, 2] - lo[2])
    order, start = _group(key)
    e0, e1 = e0[order], e1[order]
    first = ijk[e0]
    last = ijk[e1 - 1]          # same column: only its layer differs from `first`
    imin = np.minimum.reduceat(first, start[:-1], axis=0)
    imax = np.maximum.reduceat(last, start[:-1], axis=0)
    imax[:, :2] = np.maximum.reduceat(first[:, :2], start[:-1], axis=0)
    cmin = (imin.astype(np.float64) + 0.5) * pitch
    cmax = (imax.astype(np.float64) + 0.5) * pitch
    centre = (cmin + cmax) / 2
    radius = np.linalg.norm(cmax - cmin, axis=1) / 2 * (1 + 1e-12)
    return eb[order][start[:-1]], centre, radius, start, e0, e1


def tree_of_voxels(ijk: np.ndarray, pitch: float) -> ConeTree:
    """The `ConeTree` of a fixed voxel set ``ijk (n, 3)`` sorted by (i, j, k) (an MHV's)."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    if len(ijk) == 0:
        z = np.zeros((0, 3))
        one = np.zeros(1, np.int64)
        return ConeTree(z, np.zeros(0), one, z, np.zeros(0), one, np.zeros((0, 4), np.int64),
                        np.zeros(0, np.int64))
    b_index, centre, radius, start, e0, e1 = _bricks_of_columns(ijk, pitch)
    order, s_centre, s_radius, s_start = _super(b_index, centre, radius)
    # bricks in super order, their entries with them
    lens = np.diff(start)[order]
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    idx = np.argsort(np.repeat(rank, np.diff(start)), kind="stable")
    entries = np.stack([ijk[e0[idx], 0], ijk[e0[idx], 1], e0[idx], e1[idx]], axis=1)
    b_start = np.append(0, np.cumsum(lens)).astype(np.int64)
    return ConeTree(s_centre, s_radius, s_start, np.ascontiguousarray(centre[order]),
                    radius[order], b_start, np.ascontiguousarray(entries, dtype=np.int64),
                    np.ascontiguousarray(ijk[:, 2]))


@dataclass(frozen=True, eq=False)
class SourceBricks:
    """Bricks of the unplaced B (whole), grown to bound its placed voxels at any pose.

    ``centre (nb, 3)`` metres in capture coordinates, ``radius (nb,)`` grown by `_GROW` voxel,
    super-bricks ``s_centre, s_radius, s_start``; brick ``b`` holds the source entries
    ``e_col[e], e_v0[e], e_v1[e]`` for ``b_start[b] <= e < b_start[b + 1]`` (source column
    row of `mhvcsp.search.columns.Columns` and voxel range), ``vz`` the layers.
    """

    centre: np.ndarray
    radius: np.ndarray
    b_start: np.ndarray
    s_centre: np.ndarray
    s_radius: np.ndarray
    s_start: np.ndarray
    e_col: np.ndarray
    e_v0: np.ndarray
    e_v1: np.ndarray
    vz: np.ndarray
    ncols: int

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self.centre, self.radius, self.b_start, self.s_centre,
                                          self.s_radius, self.s_start, self.e_col, self.e_v0,
                                          self.e_v1)))

    def placed(self, txy: np.ndarray, tsrc: np.ndarray, rot: np.ndarray, pivot_xy: np.ndarray,
               to_xy: np.ndarray) -> ConeTree:
        """The `ConeTree` of B placed by the column map ``txy (nc, 2), tsrc (nc,)`` of a pose
        ``q' = rot (q - pivot_xy) + to_xy`` (xy metres, z kept) at translation (0, 0)."""
        txy = np.ascontiguousarray(txy, dtype=np.int64)
        b_start, _, t_start, targets = _placed_starts(txy, np.ascontiguousarray(tsrc, np.int64),
                                                      self.ncols, self.b_start, self.e_col)
        # every source entry once per target column that copies its column, in entry order
        # (numpy, not a kernel: one more kernel to compile, for a path the search seldom takes)
        count = t_start[self.e_col + 1] - t_start[self.e_col]
        rep = np.repeat(np.arange(len(count)), count)
        u = np.arange(len(rep)) - np.repeat(np.cumsum(count) - count, count)
        c = targets[t_start[self.e_col[rep]] + u]
        entries = np.stack([txy[c, 0], txy[c, 1], self.e_v0[rep], self.e_v1[rep]], axis=1)
        return self._moved(b_start, np.ascontiguousarray(entries, dtype=np.int64), rot,
                           pivot_xy, to_xy)

    def placed_lazy(self, txy: np.ndarray, tsrc: np.ndarray, rot: np.ndarray,
                    pivot_xy: np.ndarray, to_xy: np.ndarray) -> tuple[ConeTree, tuple]:
        """`placed` with the entries of each brick written only when a query first opens it:
        ``(tree, lazy)`` for `any_in_placed_tree` (the tree's entries are garbage until then).
        A query opens few bricks, and writing every entry of every brick is the most of what
        `placed` costs."""
        b_start, filled, t_start, targets = _placed_starts(txy, tsrc, self.ncols, self.b_start,
                                                           self.e_col)
        entries = np.empty((int(b_start[-1]), 4), dtype=np.int64)
        lazy = (filled, self.b_start, self.e_col, self.e_v0, self.e_v1, t_start, targets,
                np.ascontiguousarray(txy, dtype=np.int64))
        return self._moved(b_start, entries, rot, pivot_xy, to_xy), lazy

    def _moved(self, b_start, entries, rot, pivot_xy, to_xy) -> ConeTree:
        def move(c):
            out = c.copy()
            out[:, :2] = (c[:, :2] - pivot_xy) @ rot.T + to_xy
            return out
        return ConeTree(move(self.s_centre), self.s_radius, self.s_start, move(self.centre),
                        self.radius, b_start, entries, self.vz)


def source_bricks(ijk: np.ndarray, col_start: np.ndarray, pitch: float) -> SourceBricks:
    """`SourceBricks` of B's sorted voxels ``ijk (n, 3)`` with columns ``col_start``."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    tree = tree_of_voxels(ijk, pitch)
    grow = _GROW * pitch
    # source column of each entry: the column whose rows hold v0
    col = np.searchsorted(col_start, tree.entries[:, 2], side="right") - 1
    return SourceBricks(tree.b_centre, tree.b_radius + grow, tree.b_start, tree.s_centre,
                        tree.s_radius + grow, tree.s_start, col.astype(np.int64),
                        np.ascontiguousarray(tree.entries[:, 2]),
                        np.ascontiguousarray(tree.entries[:, 3]), tree.vz,
                        int(len(col_start) - 1))


@ahead("(int64[:, ::1], int64[::1], int64, int64[::1], int64[::1])")
@njit(cache=True, nogil=True)
def _placed_starts(txy, tsrc, ncols, b_start, e_col):
    """What `SourceBricks.placed` knows before writing an entry: ``(out_start (nb + 1,), filled
    (nb,) bool all False, t_start (ncols + 1,), targets (nc,))``, the target columns of source
    column ``col`` being ``targets[t_start[col]:t_start[col + 1]]`` (in `txy` order)."""
    nc = txy.shape[0]
    t_start = np.zeros(ncols + 1, dtype=np.int64)
    for c in range(nc):
        t_start[tsrc[c] + 1] += 1
    for c in range(ncols):
        t_start[c + 1] += t_start[c]
    fill = t_start[:-1].copy()
    targets = np.empty(nc, dtype=np.int64)
    for c in range(nc):
        targets[fill[tsrc[c]]] = c
        fill[tsrc[c]] += 1
    nb = b_start.shape[0] - 1
    out_start = np.zeros(nb + 1, dtype=np.int64)
    total = 0
    for b in range(nb):
        out_start[b] = total
        for e in range(b_start[b], b_start[b + 1]):
            total += t_start[e_col[e] + 1] - t_start[e_col[e]]
    out_start[nb] = total
    return out_start, np.zeros(nb, dtype=np.bool_), t_start, targets


@njit(cache=True, nogil=True, inline="always")
def _open_brick(b, b_start, entries, lazy):
    """Write brick `b`'s placed entries (as `SourceBricks.placed` does) if `lazy` (from
    `SourceBricks.placed_lazy`; an empty ``filled``: every entry is written already) has not."""
    filled = lazy[0]
    if filled.shape[0] == 0 or filled[b]:
        return
    src_start = lazy[1]
    _write_entries(src_start[b], src_start[b + 1], b_start[b], lazy[2], lazy[3], lazy[4],
                   lazy[5], lazy[6], lazy[7], entries)
    filled[b] = True


@njit(cache=True, nogil=True, inline="always")
def _write_entries(e0, e1, q, e_col, e_v0, e_v1, t_start, targets, txy, entries):
    """Write the placed entries of source entries ``e0:e1`` from row `q` of `entries` on."""
    for e in range(e0, e1):
        col = e_col[e]
        for u in range(t_start[col], t_start[col + 1]):
            c = targets[u]
            entries[q, 0] = txy[c, 0]
            entries[q, 1] = txy[c, 1]
            entries[q, 2] = e_v0[e]
            entries[q, 3] = e_v1[e]
            q += 1


def all_open() -> tuple:
    """The `lazy` argument of a tree whose entries are all written."""
    one = np.zeros(1, dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    return (np.zeros(0, dtype=np.bool_), one, none, none, none, one, none,
            np.zeros((0, 2), dtype=np.int64))


@intrinsic
def _borrow(typingctx, arr):
    """A view of array `arr` without its reference count (a null meminfo): what a kernel passes
    to its helpers. Numba updates the reference count of every array argument of a call that
    is not inlined, two atomic operations per array, some 30 % of the visibility kernels'
    time (perf); on a null meminfo they are skipped. Valid while `arr` is, the kernel's
    argument."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        out = context.make_array(sig.return_type)(context, builder)
        out.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        out.parent = context.get_constant_null(types.pyobject)
        out.nitems = src.nitems
        out.itemsize = src.itemsize
        out.data = src.data
        out.shape = src.shape
        out.strides = src.strides
        return out._getvalue()
    return arr(arr), codegen


@njit(cache=True, nogil=True, inline="always")
def _borrow_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz):
    """`_borrow` of each array of a `ConeTree`."""
    return (_borrow(s_centre), _borrow(s_radius), _borrow(s_start), _borrow(b_centre),
            _borrow(b_radius), _borrow(b_start), _borrow(entries), _borrow(vz))


@njit(cache=True, nogil=True, inline="always")
def _borrow_free(start, free, cmin, cmax, pad):
    """`_borrow` of a free-depth table's arrays and of its coarse map's."""
    return _borrow(start), _borrow(free), _borrow(cmin), _borrow(cmax), _borrow(pad)


@njit(cache=True, nogil=True, inline="always")
def _borrow_lazy(lazy):
    """`_borrow` of each array of a `lazy` tuple (`SourceBricks.placed_lazy`)."""
    return (_borrow(lazy[0]), _borrow(lazy[1]), _borrow(lazy[2]), _borrow(lazy[3]),
            _borrow(lazy[4]), _borrow(lazy[5]), _borrow(lazy[6]), _borrow(lazy[7]))


@_callee
def _cone_trig(half_rad, margin):
    """4-tuple: cos and sin of ``half_rad + margin`` and of ``half_rad - margin``, what
    `_sphere` compares with (no inverse trigonometric function per sphere)."""
    return (np.cos(half_rad + margin), np.sin(half_rad + margin), np.cos(half_rad - margin),
            np.sin(half_rad - margin))


@njit(cache=True, nogil=True, inline="always")
def _vec(a):
    """A ``(3,)`` array as a 3-tuple: the kernels pass cones' vectors to their helpers as
    tuples, which numba passes by value (an array argument costs two atomic reference count
    updates per call, the most of what a sphere test cost)."""
    return (a[0], a[1], a[2])


@njit(cache=True, nogil=True, inline="always")
def _mat(m):
    """A ``(3, 3)`` array as a tuple of row tuples (as `_vec`)."""
    return ((m[0, 0], m[0, 1], m[0, 2]), (m[1, 0], m[1, 1], m[1, 2]),
            (m[2, 0], m[2, 1], m[2, 2]))


@_callee
def _sphere(cx, cy, cz, rho, apex, axis, trig, max_range, margin, reach):
    """-1: the sphere is outside the cone (or out of range); 1: inside (and nearer than
    `reach`); 0: undecided. `trig` = `_cone_trig` ``(half_rad, margin)``.

    With ``alpha`` the angle of the centre from the axis and ``sigma = asin(rho / D)`` the
    sphere's angular radius: outside when ``alpha > half + margin + sigma``, inside when
    ``alpha < half - margin - sigma``, compared as cosines (``cos(a +- b)`` and ``sin(a +- b)``
    expanded, the bound's sine positive so that it lies in ``(0, pi)`` where the cosine
    decreases) with 1e-12 to spare for rounding: a decision the angles would not make is never
    made.
    """
    sx = cx - apex[0]
    sy = cy - apex[1]
    sz = cz - apex[2]
    D = np.sqrt(sx * sx + sy * sy + sz * sz)
    rho = rho + margin
    if max_range > 0 and D - rho > max_range:
        return -1
    if D <= rho:
        return 0
    c = (sx * axis[0] + sy * axis[1] + sz * axis[2]) / D
    ss = rho / D
    cs = np.sqrt(max(0.0, 1.0 - ss * ss))
    # beta = half + margin + sigma, outside when 0 < beta < pi and cos(alpha) < cos(beta)
    if trig[1] * cs + trig[0] * ss > 1e-12 and c < trig[0] * cs - trig[1] * ss - 1e-12:
        return -1
    # gamma = half - margin - sigma, inside when 0 < gamma < pi and cos(alpha) > cos(gamma)
    if (trig[3] * cs - trig[2] * ss > 1e-12 and c > trig[2] * cs + trig[3] * ss + 1e-12
            and (max_range <= 0 or D + rho < max_range - margin) and D + rho < reach - margin):
        return 1
    return 0


def coarse_free(free, *, rings: int = 4, sectors: int = 128):
    """The coarse map of a `mhvcsp.geometry.rays.FreeDepths` table the kernels prune with:
    ``(cmin, cmax, pad, G)``: ``cmin[L], cmax[L] (levels, blocks, sectors)`` the smallest and
    largest free depth of the rays of ring block ``k // G`` (``G = rings``) whose azimuth
    falls in the ``2**L`` equal sectors (of `sectors`) from each one on (a sparse table: any
    run of sectors is two lookups), and ``pad (blocks,)`` radians, half the largest azimuth
    step in the block (a direction's ray lies within it of the direction)."""
    m = np.diff(free.start)
    K = len(m) - 1
    G = max(1, int(rings))
    nb = (K + G) // G
    ring = np.arange(K + 1)
    # per ray ``psi = (j + (k mod 2) / 2) 2 pi / m_k`` from per-ring values (the same numbers);
    # ``0 <= psi < 2 pi``, so its sector ``floor(psi / (2 pi) sectors)`` is in [0, sectors)
    j = np.arange(int(free.start[-1])) - np.repeat(free.start[:-1], m)
    psi = (j + np.repeat(0.5 * (ring % 2), m)) * np.repeat(2.0 * np.pi / m, m)
    psi /= 2.0 * np.pi
    psi *= sectors
    cell = psi.astype(np.int64)
    cell += np.repeat((ring // G) * sectors, m)
    cmin = np.full(nb * sectors, np.inf)
    cmax = np.zeros(nb * sectors)
    np.minimum.at(cmin, cell, free.free)
    np.maximum.at(cmax, cell, free.free)
    mb = np.full(nb * G, np.iinfo(np.int64).max)
    mb[:K + 1] = m
    pad = np.pi / mb.reshape(nb, G).min(axis=1)
    # sparse tables over the circular sectors: level L holds the min / max of 2**L sectors
    levels = max(1, int(sectors).bit_length())
    lo = np.empty((levels, nb, sectors))
    hi = np.empty((levels, nb, sectors))
    lo[0], hi[0] = cmin.reshape(nb, sectors), cmax.reshape(nb, sectors)
    for L in range(1, levels):
        h = 1 << (L - 1)
        for table, op in ((lo, np.minimum), (hi, np.maximum)):
            a, out = table[L - 1], table[L]           # out = op(a, a rolled by -h sectors)
            op(a[:, :sectors - h], a[:, h:], out=out[:, :sectors - h])
            op(a[:, sectors - h:], a[:, :h], out=out[:, sectors - h:])
    return lo, hi, pad, G


@_callee
def _free_depth(dx, dy, dz, basis, delta, start, free):
    """The free depth (metres) of the ray whose bin holds the direction ``(dx, dy, dz)``:
    `mhvcsp.geometry.rays.FreeDepths.bins` with the viewer's (placed) `basis` ``(3, 3)``."""
    x = dx * basis[1][0] + dy * basis[1][1] + dz * basis[1][2]
    y = dx * basis[2][0] + dy * basis[2][1] + dz * basis[2][2]
    z = dx * basis[0][0] + dy * basis[0][1] + dz * basis[0][2]
    theta = np.arctan2(np.hypot(x, y), z)
    K = start.shape[0] - 2
    k = np.int64(np.floor(theta / delta + 0.5))
    if k > K:
        k = K
    m = start[k + 1] - start[k]
    psi = np.arctan2(y, x)
    j = np.int64(np.floor(psi * m / (2.0 * np.pi) - 0.5 * (k % 2) + 0.5)) % m
    return free[start[k] + j]


@njit(cache=True, nogil=True, inline="always")
def _voxel_centre(e, v, s_x, s_y, s_z, entries, vz, pitch):
    """The centre (metres) of voxel `v` of entry `e` shifted by ``(s_x, s_y, s_z)`` voxels."""
    return ((np.float64(entries[e, 0] + s_x) + 0.5) * pitch,
            (np.float64(entries[e, 1] + s_y) + 0.5) * pitch,
            (np.float64(vz[v] + s_z) + 0.5) * pitch)


@njit(cache=True, nogil=True, inline="always")
def _voxel_seen_within(e, v, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half,
                       max_range, basis, delta, start, free, near, far):
    """`_voxel_seen` knowing that the free depth of the voxel's ray lies in ``[near, far]``
    (its brick's `_free_range`): a centre nearer than `near` is seen, one at least `far` away
    hidden, without the ray's lookup."""
    cx, cy, cz = _voxel_centre(e, v, s_x, s_y, s_z, entries, vz, pitch)
    if not centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
        return False
    if free.shape[0] == 0:
        return True
    dx = cx - apex[0]
    dy = cy - apex[1]
    dz = cz - apex[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if d < near:
        return True
    if d >= far:
        return False
    return d < _free_depth(dx, dy, dz, basis, delta, start, free)


@njit(cache=True, nogil=True, inline="always")
def _voxel_seen(e, v, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range,
                basis, delta, start, free):
    """Is voxel `v` of entry `e` inside the cone (and, with a table, nearer than its ray's
    free depth)?"""
    return _voxel_seen_within(e, v, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half,
                              max_range, basis, delta, start, free, 0.0, np.inf)


@njit(cache=True, nogil=True, inline="always")
def _centre_code(cx, cy, cz, apex, axis, cos_half, max_range, occl, near, far):
    """`_voxel_seen_within` of a centre, but for the ray's lookup: 0 not seen, 1 seen, 2 in the
    cone at a distance in ``[near, far)``, seen when nearer than its ray's free depth (scalars
    only: an inlined helper with array arguments updates their reference counts per call)."""
    if not centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
        return 0
    if not occl:
        return 1
    dx = cx - apex[0]
    dy = cy - apex[1]
    dz = cz - apex[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if d < near:
        return 1
    if d >= far:
        return 0
    return 2


@_callee
def _entry_hit(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range,
               basis, delta, start, free, near, far):
    """A voxel of entry `e` that `_voxel_seen` accepts, or -1: the middle of the first run
    of accepted voxels (the next query, one grid step away, most likely accepts it too,
    where the first of the run lies at the edge of what is seen). ``near, far``: bounds of
    the free depths, as `_voxel_seen_within`."""
    v1 = entries[e, 3]
    cx = (np.float64(entries[e, 0] + s_x) + 0.5) * pitch
    cy = (np.float64(entries[e, 1] + s_y) + 0.5) * pitch
    occl = free.shape[0] > 0
    first = -1
    w = entries[e, 2]
    while w < v1 and (first < 0 or w < first + 64):
        cz = (np.float64(vz[w] + s_z) + 0.5) * pitch
        code = _centre_code(cx, cy, cz, apex, axis, cos_half, max_range, occl, near, far)
        if code == 2:
            dx = cx - apex[0]
            dy = cy - apex[1]
            dz = cz - apex[2]
            code = 1 if np.sqrt(dx * dx + dy * dy + dz * dz) < _free_depth(
                dx, dy, dz, basis, delta, start, free) else 0
        if first < 0:
            if code == 1:
                first = w
        elif code != 1:
            break
        w += 1
    return -1 if first < 0 else (first + w - 1) // 2


@_callee
def _run_in_cone(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range):
    """`_entry_hit` without occlusion: the middle of the first run of entry `e`'s voxels whose
    centres are inside the cone, or -1."""
    v1 = entries[e, 3]
    cx = (np.float64(entries[e, 0] + s_x) + 0.5) * pitch
    cy = (np.float64(entries[e, 1] + s_y) + 0.5) * pitch
    first = -1
    w = entries[e, 2]
    while w < v1 and (first < 0 or w < first + 64):
        inside = centre_in_cone(cx, cy, (np.float64(vz[w] + s_z) + 0.5) * pitch, apex, axis,
                                cos_half, max_range)
        if first < 0:
            if inside:
                first = w
        elif not inside:
            break
        w += 1
    return -1 if first < 0 else (first + w - 1) // 2


@_callee
def _free_range(cx, cy, cz, rho, apex, basis, delta, K, cmin, cmax, pad, G):
    """``(lo, hi)``: bounds of the free depth of every ray whose bin may hold a direction from
    the apex into the sphere, from the coarse map (`coarse_free`); ``(0, inf)`` when the sphere
    holds the apex."""
    dx = cx - apex[0]
    dy = cy - apex[1]
    dz = cz - apex[2]
    D = np.sqrt(dx * dx + dy * dy + dz * dz)
    if D <= rho:
        return 0.0, np.inf
    x = dx * basis[1][0] + dy * basis[1][1] + dz * basis[1][2]
    y = dx * basis[2][0] + dy * basis[2][1] + dz * basis[2][2]
    z = dx * basis[0][0] + dy * basis[0][1] + dz * basis[0][2]
    h = np.hypot(x, y)
    theta = np.arctan2(h, z)
    # the sphere's angular radius asin(rho / D) and the azimuth half-width of its cap,
    # asin(sin(asin(rho / D) + 1e-9) / sin(theta)), bounded from above by tan(asin(u)) =
    # u / sqrt(1 - u^2) >= asin(u) (no inverse sine): a wider range of bins, never a narrower
    u = rho / D
    sigma = u / np.sqrt(1.0 - u * u) + 1e-9 if u < 0.5 else np.arcsin(min(1.0, u)) + 1e-9
    k_lo = np.int64(np.floor((theta - sigma) / delta + 0.5))
    k_hi = np.int64(np.floor((theta + sigma) / delta + 0.5))
    k_lo = min(max(k_lo, 0), K)
    k_hi = min(max(k_hi, 0), K)
    S = cmin.shape[2]
    full = theta <= sigma
    w = 0.0
    if not full:
        sw = (u + 2e-9) * D / h            # >= sin(asin(u) + 1e-9) / sin(theta)
        if sw >= 1.0:   # the cap holds the opposite pole: every azimuth
            full = True
        else:
            w = sw / np.sqrt(1.0 - sw * sw) if sw < 0.5 else np.arcsin(sw)
    psi = np.arctan2(y, x)
    lo = np.inf
    hi = 0.0
    for blk in range(k_lo // G, k_hi // G + 1):
        wb = w + pad[blk] + 1e-9
        s0 = 0
        n = S
        if not full and wb < np.pi:
            s0 = np.int64(np.floor((psi - wb) / (2.0 * np.pi) * S))
            n = min(S, np.int64(np.floor((psi + wb) / (2.0 * np.pi) * S)) - s0 + 1)
        L = 0
        while (2 << L) <= n:
            L += 1
        a0 = s0 % S
        a1 = (s0 + n - (1 << L)) % S
        lo = min(lo, cmin[L, blk, a0], cmin[L, blk, a1])
        hi = max(hi, cmax[L, blk, a0], cmax[L, blk, a1])
    return lo, hi


@_callee
def _occluded(cx, cy, cz, rho, apex, basis, delta, start, cmin, cmax, pad, G):
    """Is every centre of the sphere at least as far as the free depth of its ray?"""
    if cmin.shape[1] == 0:
        return False
    lo, hi = _free_range(cx, cy, cz, rho, apex, basis, delta, start.shape[0] - 2, cmin, cmax,
                         pad, G)
    dx = cx - apex[0]
    dy = cy - apex[1]
    dz = cz - apex[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - rho >= hi * (1 + 1e-12) + 1e-9


@_callee
def _first_in_cone(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range):
    """The first voxel of entry `e` whose centre is inside the cone (no occlusion), or -1."""
    cx = (np.float64(entries[e, 0] + s_x) + 0.5) * pitch
    cy = (np.float64(entries[e, 1] + s_y) + 0.5) * pitch
    for v in range(entries[e, 2], entries[e, 3]):
        cz = (np.float64(vz[v] + s_z) + 0.5) * pitch
        if centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
            return v
    return -1


@njit(cache=True, nogil=True, inline="always")
def _brick_state(b, ox, oy, oz, b_centre, b_radius, b_start, apex, axis, trig, max_range):
    """`_sphere` of brick `b` moved by ``(ox, oy, oz)`` metres; -1 also for an empty brick."""
    if b_start[b] == b_start[b + 1]:
        return -1
    return _sphere(b_centre[b, 0] + ox, b_centre[b, 1] + oy, b_centre[b, 2] + oz, b_radius[b],
                   apex, axis, trig, max_range, 1e-9, np.inf)


@_callee
def _brick_in_cone(b, state, s_x, s_y, s_z, b_start, entries, vz, pitch, apex, axis, cos_half,
                   max_range, lazy):
    """``(r, v)``: r = -1: no centre of non-empty brick `b` in the cone; -2: all of them (its
    sphere inside, ``state > 0``); else the entry whose voxel `v` is inside. The brick's
    entries are written first if `lazy` has not. ``state >= 0``: `_brick_state`, which the
    callers test first (a call passes a dozen arrays, dearer than the sphere test that culls
    most bricks)."""
    _open_brick(b, b_start, entries, lazy)
    if state > 0:
        return -2, -1
    for e in range(b_start[b], b_start[b + 1]):
        v = _run_in_cone(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range)
        if v >= 0:
            return e, v
    return -1, -1


@_callee
def _brick_hit(b, state, e_from, s_x, s_y, s_z, ox, oy, oz, b_centre, b_radius, b_start,
               entries, vz, pitch, apex, axis, cos_half, trig, max_range, basis, delta, start,
               free, cmin, cmax, pad, G):
    """`_brick_in_cone` with occlusion (a centre counts when it is also seen), every entry of
    the tree written; -2: the sphere is inside and nearer than every free depth it may meet.

    The free-depth bounds of the brick (`_free_range`) and of a column entry of two layers or
    more are looked up only once one of their centres is found inside the cone: most bricks a
    query opens meet the cone's edge and hold none. The entries are tried from `e_from` on
    (when it is one of the brick's; then from the first, up to `e_from`): the kernel passes
    the one after its last witness's entry, since the entries before it held nothing seen at
    the query that found it, and most often still hold nothing.
    """
    lo = b_start[b]
    hi = b_start[b + 1]
    cx = b_centre[b, 0] + ox
    cy = b_centre[b, 1] + oy
    cz = b_centre[b, 2] + oz
    K = start.shape[0] - 2
    have = False            # the brick's bounds `near, far` looked up
    near = 0.0
    far = np.inf
    if state > 0:           # inside the cone: every centre is, the bounds are needed at once
        f_lo, f_hi = _free_range(cx, cy, cz, b_radius[b], apex, basis, delta, K, cmin, cmax,
                                 pad, G)
        dx = cx - apex[0]
        dy = cy - apex[1]
        dz = cz - apex[2]
        D = np.sqrt(dx * dx + dy * dy + dz * dz)
        if D - b_radius[b] >= f_hi * (1 + 1e-12) + 1e-9:
            return -1, -1
        if D + b_radius[b] < f_lo * (1 - 1e-12) - 1e-9:
            return -2, -1
        have = True
        near = f_lo
        far = f_hi
    e0 = e_from if lo <= e_from < hi else lo
    for t in range(hi - lo):
        e = e0 + t
        if e >= hi:
            e -= hi - lo
        z0 = vz[entries[e, 2]]
        z1 = vz[entries[e, 3] - 1]
        multi = z1 - z0 >= _ENTRY_BOUND
        if multi:
            # a column of two layers or more: its sphere may lie outside the cone
            ex = (np.float64(entries[e, 0] + s_x) + 0.5) * pitch
            ey = (np.float64(entries[e, 1] + s_y) + 0.5) * pitch
            ez = (0.5 * np.float64(z0 + z1) + np.float64(s_z) + 0.5) * pitch
            er = 0.5 * np.float64(z1 - z0) * pitch * (1 + 1e-12)
            if _sphere(ex, ey, ez, er, apex, axis, trig, max_range, 1e-9, np.inf) < 0:
                continue
        if state <= 0 and _first_in_cone(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis,
                                         cos_half, max_range) < 0:
            continue
        if not have:
            f_lo, f_hi = _free_range(cx, cy, cz, b_radius[b], apex, basis, delta, K, cmin,
                                     cmax, pad, G)
            dx = cx - apex[0]
            dy = cy - apex[1]
            dz = cz - apex[2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) - b_radius[b] >= f_hi * (1 + 1e-12) + 1e-9:
                return -1, -1
            have = True
            near = f_lo
            far = f_hi
        e_near = near
        e_far = far
        if multi:
            # beyond every free depth it meets, or with tighter bounds than the brick's
            f_lo, f_hi = _free_range(ex, ey, ez, er, apex, basis, delta, K, cmin, cmax, pad, G)
            dx = ex - apex[0]
            dy = ey - apex[1]
            dz = ez - apex[2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) - er >= f_hi * (1 + 1e-12) + 1e-9:
                continue
            e_near = max(near, f_lo)
            e_far = min(far, f_hi)
        v = _entry_hit(e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half, max_range,
                       basis, delta, start, free, e_near, e_far)
        if v >= 0:
            return e, v
    return -1, -1


@njit(cache=True, nogil=True, inline="always")
def _witness(b, r, v, b_start, entries):
    """``(e, v)``: the voxel that answers for brick `b` after `_brick_in_cone` or `_brick_hit`
    gave ``(r, v)``: entry `r`'s voxel `v`, or (the brick accepted whole, ``r = -2``) the middle
    voxel of its middle entry, the next query's first try (a voxel near the brick's centre
    stays inside the cone longest)."""
    if r >= 0:
        return r, v
    e = (b_start[b] + b_start[b + 1] - 1) // 2
    return e, (entries[e, 2] + entries[e, 3] - 1) // 2


@njit(cache=True, nogil=True, inline="always")
def _tree_hit(last_b, ox, oy, oz, s_centre, s_radius, s_start, b_centre, b_radius, b_start,
              apex, axis, trig, max_range, hidden, hidden_args, hit, hit_args):
    """``(b, r, v, si)``: the first brick `b` (of super-brick `si`, -1: brick `last_b`, tried
    first) of the tree moved by ``(ox, oy, oz)`` metres for which ``hit(b, state, hit_args)``
    (an inlined `_brick_in_cone` or `_brick_hit`; `state`: `_brick_state`) gives ``(r, v)``
    with ``r != -1``, or all -1. Super-bricks outside the cone or ``hidden(cx, cy, cz, rho,
    hidden_args)`` and bricks outside the cone are skipped. (The tree kernels' one walk:
    `hit` and `hidden` are inlined here, each kernel compiles only its own.)"""
    for si in range(-1 if last_b >= 0 else 0, s_centre.shape[0]):
        b0 = last_b
        b1 = last_b + 1
        if si >= 0:
            cx = s_centre[si, 0] + ox
            cy = s_centre[si, 1] + oy
            cz = s_centre[si, 2] + oz
            if (_sphere(cx, cy, cz, s_radius[si], apex, axis, trig, max_range, 1e-9, np.inf) < 0
                    or hidden(cx, cy, cz, s_radius[si], hidden_args)):
                continue
            b0 = s_start[si]
            b1 = s_start[si + 1]
        for b in range(b0, b1):
            if si >= 0 and b == last_b:
                continue
            state = _brick_state(b, ox, oy, oz, b_centre, b_radius, b_start, apex, axis, trig,
                                 max_range)
            if state < 0:
                continue
            r, v = hit(b, state, hit_args)
            if r != -1:
                return b, r, v, np.int64(si)
    return np.int64(-1), np.int64(-1), np.int64(-1), np.int64(-1)


@njit(cache=True, nogil=True, inline="always")
def _never_hidden(cx, cy, cz, rho, args):
    """`_tree_hit`'s `hidden` without occlusion."""
    return False


@njit(cache=True, nogil=True, inline="always")
def _hidden(cx, cy, cz, rho, args):
    """`_tree_hit`'s `hidden` with occlusion: `_occluded`, ``args = (apex, basis, delta, start,
    cmin, cmax, pad, G)``."""
    return _occluded(cx, cy, cz, rho, args[0], args[1], args[2], args[3], args[4], args[5],
                     args[6], args[7])


@njit(cache=True, nogil=True, inline="always")
def _hit_in_cone(b, state, args):
    """`_tree_hit`'s `hit` without occlusion: `_brick_in_cone` (``args``: its arguments after
    `state`)."""
    return _brick_in_cone(b, state, args[0], args[1], args[2], args[3], args[4], args[5],
                          args[6], args[7], args[8], args[9], args[10], args[11])


@njit(cache=True, nogil=True, inline="always")
def _hit_seen(b, state, args):
    """`_tree_hit`'s `hit` with occlusion: `_brick_hit` (as `_hit_in_cone`)."""
    return _brick_hit(b, state, args[0], args[1], args[2], args[3], args[4], args[5], args[6],
                      args[7], args[8], args[9], args[10], args[11], args[12], args[13],
                      args[14], args[15], args[16], args[17], args[18], args[19], args[20],
                      args[21], args[22], args[23], args[24], args[25])


def any_in_cone_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz,
                     shifts, pitch, apexes, axis, cos_half, half_rad, max_range):
    """Per query ``q``: is some voxel centre of the tree, moved by ``shifts[q] (3,)`` voxels,
    inside the cone with apex ``apexes[q]``, unit `axis`, ``cos_half``/``half_rad`` and range
    `max_range` (``<= 0``: none)? Same answer as `kernels.any_centre_in_cone`. ``(n,) bool``.
    """
    return any_in_placed_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start,
                              entries, vz, _ALL_OPEN, shifts, pitch, apexes, axis, cos_half,
                              half_rad, max_range)


def any_in_placed_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz,
                       lazy, shifts, pitch, apexes, axis, cos_half, half_rad, max_range):
    """`any_in_cone_tree` of a tree from `SourceBricks.placed_lazy` (its `lazy` tuple after
    the tree's arrays): the same answers; bricks are written as the queries open them."""
    return _any_in_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz,
                        shifts, float(pitch), apexes, axis, float(cos_half), float(half_rad),
                        float(max_range), lazy)


def any_seen_in_cone_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries,
                          vz, shifts, pitch, apexes, axis, cos_half, half_rad, max_range,
                          basis, delta, start, free, cmin, cmax, pad, G):
    """`any_in_cone_tree` with occlusion (`_any_seen`), every entry of the tree written;
    without a coarse map (``cmin`` of no blocks) `any_in_cone_tree`. (Two kernels, not one:
    a plain edit compiles only the plain one, issue 20's cold start.)"""
    if cmin.shape[1] == 0:
        return any_in_cone_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start,
                                entries, vz, shifts, pitch, apexes, axis, cos_half, half_rad,
                                max_range)
    return _any_seen(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz,
                     shifts, float(pitch), apexes, axis, float(cos_half), float(half_rad),
                     float(max_range), basis, float(delta), start, free, cmin, cmax, pad,
                     int(G))


_ALL_OPEN = all_open()


@ahead("(float64[:, ::1], float64[::1], int64[::1], float64[:, ::1], float64[::1], int64[::1], "
       "int64[:, ::1], int64[::1], int64[:, ::1], float64, float64[:, ::1], float64[::1], "
       "float64, float64, float64, "
       "Tuple((boolean[::1], int64[::1], int64[::1], int64[::1], int64[::1], int64[::1], "
       "int64[::1], int64[:, ::1])))")
@njit(cache=True, nogil=True)
def _any_in_tree(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz, shifts,
                 pitch, apexes, axis, cos_half, half_rad, max_range, lazy):
    """`any_in_placed_tree`. ``(n,) bool``.

    The voxel that answered the previous query, then earlier ones (a ring), its column entry
    and its brick are tried first (neighbouring queries share them), then the tree.
    """
    n = shifts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    trig = _cone_trig(half_rad, 1e-9)
    axis = _vec(axis)
    # the helpers get views without reference counts (`_borrow`)
    s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz = _borrow_tree(
        s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz)
    lazy = _borrow_lazy(lazy)
    last_b = np.int64(-1)   # typed, not literal: one specialisation of each helper it calls
    last_e = np.int64(-1)
    last_v = np.int64(-1)
    hist_e = np.full(_HISTORY_TREE, -1, dtype=np.int64)
    hist_v = np.full(_HISTORY_TREE, -1, dtype=np.int64)
    h = 0
    for q in range(n):
        apex = (apexes[q, 0], apexes[q, 1], apexes[q, 2])
        s_x = shifts[q, 0]
        s_y = shifts[q, 1]
        s_z = shifts[q, 2]
        ox = s_x * pitch
        oy = s_y * pitch
        oz = s_z * pitch
        found = False
        for u in range(0 if last_v >= 0 else 1, min(h, _HISTORY_TREE) + 1):
            e = last_e
            v = last_v
            if u > 0:
                e = hist_e[(h - u) % _HISTORY_TREE]
                v = hist_v[(h - u) % _HISTORY_TREE]
                if v == last_v and e == last_e:
                    continue
            cx, cy, cz = _voxel_centre(e, v, s_x, s_y, s_z, entries, vz, pitch)
            if centre_in_cone(cx, cy, cz, apex, axis, cos_half, max_range):
                found = True
                last_e = e
                last_v = v
                break
        if not found and last_e >= 0:
            v = _run_in_cone(last_e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half,
                             max_range)
            if v >= 0:
                found = True
                last_v = v
        tree = False
        if not found:
            b, r, v, si = _tree_hit(last_b, ox, oy, oz, s_centre, s_radius, s_start, b_centre,
                                    b_radius, b_start, apex, axis, trig, max_range,
                                    _never_hidden, (), _hit_in_cone,
                                    (s_x, s_y, s_z, b_start, entries, vz, pitch, apex, axis,
                                     cos_half, max_range, lazy))
            if b >= 0:
                found = True
                tree = si >= 0
                last_b = b
                last_e, last_v = _witness(b, r, v, b_start, entries)
        if tree and last_v >= 0:
            hist_e[h % _HISTORY_TREE] = last_e
            hist_v[h % _HISTORY_TREE] = last_v
            h += 1
        out[q] = found
    return out


@ahead("(float64[:, ::1], float64[::1], int64[::1], float64[:, ::1], float64[::1], int64[::1], "
       "int64[:, ::1], int64[::1], int64[:, ::1], float64, float64[:, ::1], float64[::1], "
       "float64, float64, float64, float64[:, ::1], float64, int64[::1], float64[::1], "
       "float64[:, :, ::1], float64[:, :, ::1], float64[::1], int64)", stage="occlusion")
@njit(cache=True, nogil=True)
def _any_seen(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz, shifts,
              pitch, apexes, axis, cos_half, half_rad, max_range, basis, delta, start, free,
              cmin, cmax, pad, G):
    """`_any_in_tree` with occlusion, every entry of the tree written: a centre counts only
    when it is also nearer than the free depth of its ray (`_free_depth` of the viewer's table
    ``basis, delta, start, free``; an empty `free`: every centre in the cone is). ``(n,)
    bool``.

    Tried first as there; the coarse map ``cmin, cmax, pad, G`` (`coarse_free`, of one block
    or more) bounds the free depths a sphere may meet: a sphere beyond all of them is skipped,
    a brick inside the cone and nearer than all of them is accepted whole.
    """
    n = shifts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    trig = _cone_trig(half_rad, 1e-9)
    axis = _vec(axis)
    basis = _mat(basis)
    # the helpers get views without reference counts (`_borrow`)
    s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz = _borrow_tree(
        s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz)
    start, free, cmin, cmax, pad = _borrow_free(start, free, cmin, cmax, pad)
    K = start.shape[0] - 2
    w_e = np.int64(-1)      # the witness whose bounds `w_lo, w_hi` are known, and where
    w_v = np.int64(-1)
    w_px = 0.0
    w_py = 0.0
    w_pz = 0.0
    w_lo = 0.0
    w_hi = np.inf
    last_b = np.int64(-1)   # typed, not literal: one specialisation of each helper it calls
    last_e = np.int64(-1)
    last_v = np.int64(-1)
    hist_e = np.full(_HISTORY_TREE, -1, dtype=np.int64)
    hist_v = np.full(_HISTORY_TREE, -1, dtype=np.int64)
    h = 0
    for q in range(n):
        apex = (apexes[q, 0], apexes[q, 1], apexes[q, 2])
        s_x = shifts[q, 0]
        s_y = shifts[q, 1]
        s_z = shifts[q, 2]
        ox = s_x * pitch
        oy = s_y * pitch
        oz = s_z * pitch
        found = False
        near = 0.0
        far = np.inf
        if last_v >= 0:
            # the witness's free depth bounds: those of a sphere of radius `_WITNESS_REACH`
            # about where it lay from the apex when they were looked up, valid while it stays
            # inside (the apex or the shift moves a step per query)
            px = (np.float64(entries[last_e, 0] + s_x) + 0.5) * pitch - apex[0]
            py = (np.float64(entries[last_e, 1] + s_y) + 0.5) * pitch - apex[1]
            pz = (np.float64(vz[last_v] + s_z) + 0.5) * pitch - apex[2]
            if (w_e != last_e or w_v != last_v or (px - w_px) ** 2 + (py - w_py) ** 2
                    + (pz - w_pz) ** 2 > _WITNESS_REACH ** 2):
                w_lo, w_hi = _free_range(px + apex[0], py + apex[1], pz + apex[2],
                                         _WITNESS_REACH * (1 + 1e-9) + 1e-12, apex, basis,
                                         delta, K, cmin, cmax, pad, G)
                w_e = last_e
                w_v = last_v
                w_px = px
                w_py = py
                w_pz = pz
            near = w_lo
            far = w_hi
        # the witness (u = 0), then earlier witnesses (a ring, newest at `h - 1`): with
        # occlusion what is seen is patchy, and one of them often answers where the last has
        # just moved out of sight. One call site of the inlined `_voxel_seen_within`: each
        # site is typed, lowered and optimised again (issue 20's cold start)
        for u in range(0 if last_v >= 0 else 1, min(h, _HISTORY_TREE) + 1):
            e = last_e
            v = last_v
            if u > 0:
                e = hist_e[(h - u) % _HISTORY_TREE]
                v = hist_v[(h - u) % _HISTORY_TREE]
                if v == last_v and e == last_e:
                    continue
                near = 0.0
                far = np.inf
            if _voxel_seen_within(e, v, s_x, s_y, s_z, entries, vz, pitch, apex, axis,
                                  cos_half, max_range, basis, delta, start, free, near, far):
                found = True
                last_e = e
                last_v = v
                break
        if not found and last_e >= 0:
            v = _entry_hit(last_e, s_x, s_y, s_z, entries, vz, pitch, apex, axis, cos_half,
                           max_range, basis, delta, start, free, 0.0, np.inf)
            if v >= 0:
                found = True
                last_v = v
        # the brick that answered last, then the tree
        tree = False
        if not found:
            b, r, v, si = _tree_hit(last_b, ox, oy, oz, s_centre, s_radius, s_start, b_centre,
                                    b_radius, b_start, apex, axis, trig, max_range,
                                    _hidden, (apex, basis, delta, start, cmin, cmax, pad, G),
                                    _hit_seen,
                                    (last_e + 1, s_x, s_y, s_z, ox, oy, oz, b_centre,
                                     b_radius, b_start, entries, vz, pitch, apex, axis,
                                     cos_half, trig, max_range, basis, delta, start, free,
                                     cmin, cmax, pad, G))
            if b >= 0:
                found = True
                tree = si >= 0
                last_b = b
                last_e, last_v = _witness(b, r, v, b_start, entries)
        if tree and last_v >= 0:
            hist_e[h % _HISTORY_TREE] = last_e
            hist_v[h % _HISTORY_TREE] = last_v
            h += 1
        out[q] = found
    return out


# ---------------------------------------------------------------------------------------------
# a fixed viewer (A): its answers per grid voxel remembered (`SeenTable`)
# ---------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _tab_seen(e, s_x, s_y, zb, em, entries, vz, pitch, apex, axis, cos_half, max_range,
              basis, delta, start, free, tab, tlo):
    """1 when some layer of `em` (bit ``l``: layer ``8 zb + l``) of z-brick `zb` of entry
    `e`'s column shifted by ``(s_x, s_y)`` is seen (`_voxel_seen`), else 0, from the memo
    `tab` (`SeenTable`): a layer known seen answers at once, else the layers not yet known are
    tested in order up to the first seen one, each then known; -1 where the memo does not
    reach."""
    x = entries[e, 0] + s_x - tlo[0]
    y = entries[e, 1] + s_y - tlo[1]
    z = zb - tlo[2]
    if (x < 0 or y < 0 or z < 0 or x >= tab.shape[0] or y >= tab.shape[1]
            or z >= tab.shape[2]):
        return -1
    c = np.int64(tab[x, y, z])
    if c & em & 255 != 0:
        return 1
    need = em & ~(c >> 8)
    if need == 0:
        return 0
    seen = 0
    v0 = entries[e, 2]
    for l in range(BRICK):      # layer 8 zb + l as a z shift of the entry's first voxel
        if (need >> l) & 1:
            c |= np.int64(1) << (8 + l)
            if _voxel_seen(e, v0, s_x, s_y, zb * BRICK + l - vz[v0], entries, vz, pitch, apex,
                           axis, cos_half, max_range, basis, delta, start, free):
                c |= np.int64(1) << l
                seen = 1
                break
    tab[x, y, z] = np.uint16(c)
    return seen


@njit(cache=True, nogil=True, inline="always")
def _layer_mask(e, entries, vz):
    """``(zb, em)``: the z-brick of entry `e` and its layers in it as bits (bit ``l``: layer
    ``8 zb + l``)."""
    zb = vz[entries[e, 2]] // BRICK
    em = np.int64(0)
    for v in range(entries[e, 2], entries[e, 3]):
        em |= np.int64(1) << (vz[v] - zb * BRICK)
    return zb, em


@njit(cache=True, nogil=True, inline="always")
def _entry_seen(e, s_x, s_y, entries, vz, pitch, apex, axis, cos_half, max_range, basis,
                delta, start, free, tab, tlo):
    """Is a voxel of entry `e` (no z shift) seen (`_voxel_seen`)? From the memo
    (`_tab_seen`): an entry's layers lie in one z-brick (`_column_brick_starts`), so one
    cell; by `_entry_hit` where the memo does not reach."""
    zb, em = _layer_mask(e, entries, vz)
    r = _tab_seen(e, s_x, s_y, zb, em, entries, vz, pitch, apex, axis, cos_half, max_range,
                  basis, delta, start, free, tab, tlo)
    if r < 0:
        return _entry_hit(e, s_x, s_y, np.int64(0), entries, vz, pitch, apex, axis, cos_half,
                          max_range, basis, delta, start, free, 0.0, np.inf) >= 0
    return r > 0


@_callee
def _entries_seen(b, e0, e1, s_x, s_y, ox, oy, b_centre, b_radius, entries, vz, pitch, apex,
                  axis, cos_half, max_range, basis, delta, start, free, cmin, cmax, pad, G, tab,
                  tlo):
    """The first of the entries ``e0:e1`` seen (`_entry_seen`), or -1. Those of brick `b`,
    which the caller has culled by its sphere (`_brick_state`), are skipped at once when it is
    hidden (`_occluded`)."""
    if e1 - e0 >= _SCAN_BOUND and _occluded(
            b_centre[b, 0] + ox, b_centre[b, 1] + oy, b_centre[b, 2], b_radius[b], apex, basis,
            delta, start, cmin, cmax, pad, G):
        return -1
    for e in range(e0, e1):
        if _entry_seen(e, s_x, s_y, entries, vz, pitch, apex, axis, cos_half, max_range, basis,
                       delta, start, free, tab, tlo):
            return e
    return -1


@ahead("(float64[:, ::1], float64[::1], int64[::1], float64[:, ::1], float64[::1], int64[::1], "
       "int64[:, ::1], int64[::1], "
       "Tuple((boolean[::1], int64[::1], int64[::1], int64[::1], int64[::1], int64[::1], "
       "int64[::1], int64[:, ::1])), int64[:, ::1], float64, float64[::1], float64[::1], "
       "float64, float64, float64, float64[:, ::1], float64, int64[::1], float64[::1], "
       "float64[:, :, ::1], float64[:, :, ::1], float64[::1], int64, uint16[:, :, ::1], "
       "int64[::1])", stage="occlusion")
@njit(cache=True, nogil=True)
def any_seen_from_table(s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz,
                        lazy, shifts, pitch, apex, axis, cos_half, half_rad, max_range, basis,
                        delta, start, free, cmin, cmax, pad, G, tab, tlo):
    """`any_seen_in_cone_tree` for one fixed cone (apex ``(3,)``, shifts in x and y only, the
    z shift ignored), with the memo ``tab, tlo`` of a `SeenTable` (filled as it goes) in place
    of per-voxel tests and of the free-depth bounds of bricks. ``(n,) bool``, the same answers.
    `lazy`: as `any_in_placed_tree` (`SourceBricks.placed_lazy`), or `all_open()` for a tree
    whose entries are all written.

    Tried first: the entry that answered the previous query, then earlier ones, then the tree;
    super-bricks outside the cone or hidden (`_occluded`) are skipped.
    """
    n = shifts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    ns = s_centre.shape[0]
    trig = _cone_trig(half_rad, 1e-9)
    apex = _vec(apex)
    axis = _vec(axis)
    basis = _mat(basis)
    # the helpers get views without reference counts (`_borrow`)
    s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz = _borrow_tree(
        s_centre, s_radius, s_start, b_centre, b_radius, b_start, entries, vz)
    start, free, cmin, cmax, pad = _borrow_free(start, free, cmin, cmax, pad)
    lazy = _borrow_lazy(lazy)
    tab = _borrow(tab)
    tlo = _borrow(tlo)
    hist = np.full(_HISTORY, -1, dtype=np.int64)      # entries that answered, newest at h - 1
    hist_zb = np.zeros(_HISTORY, dtype=np.int64)      # their z-brick and layer mask
    hist_em = np.zeros(_HISTORY, dtype=np.int64)
    h = 0
    for q in range(n):
        s_x = shifts[q, 0]
        s_y = shifts[q, 1]
        ox = s_x * pitch
        oy = s_y * pitch
        found = False
        for u in range(1, min(h, _HISTORY) + 1):
            k = (h - u) % _HISTORY
            e = hist[k]
            # the memo's cell read here when it answers every layer, else `_entry_seen`
            # inlined (through the callee `_entries_seen`, as in session 13, the kernel ran
            # ~16 % longer on the paper replays: this fallback is frequent, each query's
            # shift moves to new cells; a second inlined copy, ~0.9 CPU-s of compile)
            x = entries[e, 0] + s_x - tlo[0]
            y = entries[e, 1] + s_y - tlo[1]
            z = hist_zb[k] - tlo[2]
            em = hist_em[k]
            known = False
            if (0 <= x < tab.shape[0] and 0 <= y < tab.shape[1] and 0 <= z < tab.shape[2]):
                c = np.int64(tab[x, y, z])
                seen = (c & em & 255) != 0          # a layer known seen answers
                known = seen or em & ~(c >> 8) == 0
            if not known:
                seen = _entry_seen(e, s_x, s_y, entries, vz, pitch, apex, axis, cos_half,
                                   max_range, basis, delta, start, free, tab, tlo)
            if seen:
                found = True
                if u > 1:
                    hist[h % _HISTORY] = e
                    hist_zb[h % _HISTORY] = hist_zb[k]
                    hist_em[h % _HISTORY] = em
                    h += 1
                break
        if not found:
            for si in range(ns):
                cx = s_centre[si, 0] + ox
                cy = s_centre[si, 1] + oy
                if (_sphere(cx, cy, s_centre[si, 2], s_radius[si], apex, axis, trig, max_range,
                            1e-9, np.inf) < 0
                        or _occluded(cx, cy, s_centre[si, 2], s_radius[si], apex, basis, delta,
                                     start, cmin, cmax, pad, G)):
                    continue
                for b in range(s_start[si], s_start[si + 1]):
                    if _brick_state(b, ox, oy, 0.0, b_centre, b_radius, b_start, apex, axis,
                                    trig, max_range) < 0:
                        continue
                    _open_brick(b, b_start, entries, lazy)
                    e = _entries_seen(b, b_start[b], b_start[b + 1], s_x, s_y, ox, oy,
                                      b_centre, b_radius, entries, vz, pitch, apex, axis,
                                      cos_half, max_range, basis, delta, start, free, cmin,
                                      cmax, pad, G, tab, tlo)
                    if e >= 0:
                        found = True
                        hist[h % _HISTORY] = e
                        hist_zb[h % _HISTORY], hist_em[h % _HISTORY] = _layer_mask(e, entries,
                                                                                   vz)
                        h += 1
                        break
                if found:
                    break
        out[q] = found
    return out


# for compiled callers in other modules (`mhvcsp.search.finegrid.offsets_placed_bricks`): an
# inlined call of the kernel, not an alias (an alias would list its `ahead` signature twice)
@njit(cache=True, nogil=True, inline="always")
def placed_starts(txy, tsrc, ncols, b_start, e_col):
    """`_placed_starts` (what `SourceBricks.placed_lazy` starts from)."""
    return _placed_starts(txy, tsrc, ncols, b_start, e_col)
