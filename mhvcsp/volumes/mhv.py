"""Augmented Motion History Volumes (METHOD.md section 2, paper eq. 1-2).

An `MHV` describes one actor, or one part of it, over one normalised segment of ``tau``
frames, on the world-aligned voxel grid of `mhvcsp.volumes.voxel`: voxel ``(i, j, k)`` covers
``[i p, (i + 1) p) x [j p, (j + 1) p) x [k p, (k + 1) p)`` in metres (z up) and its centre is
``(index + 0.5) * p``. Because the grid is anchored at the world origin, MHVs of A and of B at
the same pitch can be compared voxel for voxel.

Storage is sparse: only the voxels occupied at least once (the set ``V``) are kept, sorted
lexicographically by ``(i, j, k)``. Per voxel it keeps ``t_start``, ``t_end`` (frames counted
from the segment start, ``T_start = 0``, ``T_end = tau - 1``) and the per-frame occupancy
``V'_t`` as a bit mask (bit ``t % 64`` of word ``t // 64``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Callable, Sequence, Union

import numpy as np

from ..parallel import ahead, forked_map, thread_map

if TYPE_CHECKING:
    import trimesh

    from ..inputs.sequence import Actor

    MeshSource = Union[Sequence[trimesh.Trimesh], Callable[[int], trimesh.Trimesh]]

__all__ = [
    "MHV", "ActorVolumes", "pack_frames", "frame_mask_words", "NonIntervalWarning",
    "mhv_from_voxels", "build_mhv", "build_actor_volumes", "iter_actor_volumes", "frame_roots",
    "mean_facing",
]


def frame_mask_words(tau: int) -> int:
    """Number of 64-bit words needed for `tau` frame bits."""
    return max(1, (int(tau) + 63) // 64)


def pack_frames(frame_indices: np.ndarray, tau: int) -> np.ndarray:
    """Bit masks ``(n, w) uint64`` from a boolean occupancy matrix ``(n, tau)``."""
    occ = np.asarray(frame_indices, dtype=bool)
    n = occ.shape[0]
    w = frame_mask_words(tau)
    padded = np.zeros((n, w * 64), dtype=bool)
    padded[:, : occ.shape[1]] = occ
    # little-endian bit order inside each byte, bytes little-endian inside each word
    packed = np.packbits(padded.reshape(n, w, 64), axis=2, bitorder="little")
    return packed.view("<u8").reshape(n, w).astype(np.uint64, copy=False)


def unpack_frames(bits: np.ndarray, tau: int) -> np.ndarray:
    """Boolean occupancy ``(n, tau)`` from bit masks ``(n, w) uint64``."""
    bits = np.ascontiguousarray(bits, dtype="<u8")
    n, w = bits.shape
    as_bytes = bits.view(np.uint8).reshape(n, w, 8)
    occ = np.unpackbits(as_bytes, axis=2, bitorder="little").reshape(n, w * 64)
    return occ[:, :tau].astype(bool)


@dataclass(frozen=True, eq=False)
class MHV:
    """The augmented MHV of one actor or part over one normalised segment.

    Attributes
    ----------
    pitch : float
        Voxel edge length, metres.
    tau : int
        Number of frames of the (normalised) segment; ``T_end = tau - 1``.
    ijk : (n, 3) int32
        Indices of the voxels of ``V`` (occupied at least once), lexicographically sorted,
        unique.
    t_start, t_end : (n,) int32
        First and last frame (0-based within the segment) at which each voxel is occupied.
    frames : (n, w) uint64
        Per-frame occupancy ``V'_t``: bit ``t % 64`` of word ``t // 64`` is set when the voxel
        is occupied at frame ``t``.
    facing : (2,) float
        Mean facing over the segment in the ground plane, unit length (METHOD.md section 0).
    name : str
        What it describes (``"A/sword"``), for messages.
    """

    pitch: float
    tau: int
    ijk: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    frames: np.ndarray
    facing: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    name: str = ""

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_frames(
        cls,
        frame_voxels: Sequence[np.ndarray],
        *,
        pitch: float,
        facing: np.ndarray | Sequence[float] = (1.0, 0.0),
        name: str = "",
        e_t: int = 0,
    ) -> "MHV":
        """Build from the occupied voxel indices of every frame.

        Parameters
        ----------
        frame_voxels : sequence of (m_t, 3) int arrays
            For each frame ``t = 0..tau-1`` of the segment, the indices of the voxels inside
            the mesh at that frame (duplicates allowed).
        pitch : float
            Voxel edge length, metres.
        facing : (2,) float
            Mean facing over the segment (normalised here).
        e_t : int
            Time tolerance, frames: runs of at most `e_t` empty frames between two occupied
            frames of a voxel count as occupied (`mhvcsp.volumes.closing`).
        """
        tau = len(frame_voxels)
        if tau == 0:
            raise ValueError(f"MHV {name!r}: a segment needs at least one frame")
        arrays = [np.asarray(v, dtype=np.int64).reshape(-1, 3) for v in frame_voxels]
        counts = np.array([len(a) for a in arrays])
        allv = np.concatenate(arrays) if counts.sum() else np.zeros((0, 3), np.int64)
        tt = np.repeat(np.arange(tau), counts)
        if len(allv):
            ijk, inverse = np.unique(allv, axis=0, return_inverse=True)
            inverse = inverse.reshape(-1)
        else:
            ijk, inverse = np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
        occ = np.zeros((len(ijk), tau), dtype=bool)
        occ[inverse, tt] = True
        return cls.from_occupancy(ijk, occ, pitch=pitch, facing=facing, name=name, e_t=e_t)

    @classmethod
    def from_occupancy(
        cls,
        ijk: np.ndarray,
        occupancy: np.ndarray,
        *,
        pitch: float,
        facing: np.ndarray | Sequence[float] = (1.0, 0.0),
        name: str = "",
        e_t: int = 0,
    ) -> "MHV":
        """Build from unique voxel indices ``(n, 3)`` and a boolean matrix ``(n, tau)``.

        Rows never occupied are dropped; rows are sorted lexicographically. With `e_t` > 0 the
        occupancy is first closed in time (see `from_frames`).
        """
        ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        occ = np.asarray(occupancy, dtype=bool)
        if occ.ndim != 2 or occ.shape[0] != len(ijk):
            raise ValueError("occupancy must be (n, tau) with one row per voxel")
        tau = occ.shape[1]
        if e_t:
            from .closing import close_occupancy

            occ = close_occupancy(occ, e_t)
        keep = occ.any(axis=1)
        ijk, occ = ijk[keep], occ[keep]
        order = np.lexsort((ijk[:, 2], ijk[:, 1], ijk[:, 0]))
        ijk, occ = ijk[order], occ[order]
        t_start = np.argmax(occ, axis=1).astype(np.int32)
        t_end = (tau - 1 - np.argmax(occ[:, ::-1], axis=1)).astype(np.int32)
        f = np.asarray(facing, dtype=float).reshape(-1)[:2]
        norm = float(np.hypot(*f))
        f = f / norm if norm > 0 else np.array([1.0, 0.0])
        return cls(
            pitch=float(pitch),
            tau=int(tau),
            ijk=np.ascontiguousarray(ijk, dtype=np.int32),
            t_start=t_start,
            t_end=t_end,
            frames=pack_frames(occ, tau),
            facing=f,
            name=name,
        )

    # -- derived data (cached) ------------------------------------------------------------
    def __len__(self) -> int:
        return int(len(self.ijk))

    @property
    def T_end(self) -> int:
        """Index of the last frame of the segment, ``tau - 1``."""
        return self.tau - 1

    @cached_property
    def centers(self) -> np.ndarray:
        """(n, 3) float, metres: voxel centres."""
        return (self.ijk.astype(np.float64) + 0.5) * self.pitch

    @cached_property
    def root(self) -> np.ndarray:
        """(3,) float, metres: the MHV's root ``C``, the centroid of ``V``."""
        if len(self) == 0:
            return np.full(3, np.nan)
        if "centers" in self.__dict__:
            return self.centers.mean(axis=0)
        from .lut import centroid   # the same sums, without the centres (one compiled pass)

        return centroid(np.ascontiguousarray(self.ijk, dtype=np.int32), float(self.pitch))

    @cached_property
    def occupancy(self) -> np.ndarray:
        """(n, tau) bool: ``occupancy[v, t]`` is ``D(x_v, t)``."""
        return unpack_frames(self.frames, self.tau)

    @cached_property
    def non_interval(self) -> int:
        """Count of voxels whose occupancy is not one single interval of frames.

        The paper asks key-segment motion to be one-directional; such voxels break that and
        are reported as a warning.
        """
        occupied_frames = self.occupancy.sum(axis=1)
        return int(np.count_nonzero(occupied_frames != (self.t_end - self.t_start + 1)))

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) int64: inclusive min and max voxel index of ``V`` (one compiled pass)."""
        from .voxel import index_bounds

        box = index_bounds([self.ijk])
        return np.zeros((2, 3), dtype=np.int64) if box is None else np.stack(box)

    def at_frame(self, t: int) -> np.ndarray:
        """(m, 3) int32: indices of the voxels occupied at frame `t` (``V'_t``)."""
        if not 0 <= t < self.tau:
            raise IndexError(f"frame {t} outside 0..{self.tau - 1} of MHV {self.name!r}")
        word, bit = divmod(int(t), 64)
        mask = (self.frames[:, word] >> np.uint64(bit)) & np.uint64(1)
        return self.ijk[mask.astype(bool)]

    def classic(self, t: int | None = None) -> np.ndarray:
        """(n,) int: the classic MHV of Weinland et al. (paper eq. 1) at frame `t`.

        ``v_t(x) = tau`` where ``D(x, t) = 1``, else ``max(0, v_{t-1}(x) - 1)``; `t` defaults to
        ``T_end``, where it equals ``t_end + 1``.
        """
        t = self.T_end if t is None else int(t)
        occ = self.occupancy[:, : t + 1]
        if occ.shape[1] == 0:
            return np.zeros(len(self), dtype=np.int64)
        last = np.where(occ.any(axis=1), t - np.argmax(occ[:, ::-1], axis=1), -10**9)
        return np.maximum(0, self.tau - (t - last)).astype(np.int64)

    def union(self, other: "MHV", *, name: str | None = None) -> "MHV":
        """The MHV of the union of two volumes (e.g. the parts of one actor).

        Both must share pitch and ``tau``; the facing is kept from `self`. Works on the bit
        masks directly (the sorted rows merged, or sorted linear voxel keys when the rows are
        not sorted and unique; OR-reduce), never on unpacked occupancy.
        """
        if other.pitch != self.pitch or other.tau != self.tau:
            raise ValueError(
                f"cannot unite MHVs {self.name!r} and {other.name!r}: pitch or frame count differ"
            )
        return _unite([self, other], self.name if name is None else name, self.facing)

    def dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense views for display: ``(origin (3,) int, t_start, t_end)``.

        The arrays have the shape of the bounding box; voxels outside ``V`` hold -1.
        """
        lo, hi = self.bounds
        shape = tuple((hi - lo + 1).tolist())
        ts = np.full(shape, -1, dtype=np.int32)
        te = np.full(shape, -1, dtype=np.int32)
        local = (self.ijk - lo).T
        ts[tuple(local)] = self.t_start
        te[tuple(local)] = self.t_end
        return lo, ts, te

    def __repr__(self) -> str:
        return (
            f"MHV(name={self.name!r}, voxels={len(self)}, tau={self.tau}, "
            f"pitch={self.pitch:g} m)"
        )


@dataclass(frozen=True, eq=False)
class ActorVolumes:
    """Everything the constraints need of one actor over one normalised key segment.

    Attributes
    ----------
    name : str
        ``"A"`` or ``"B"``.
    parts : dict[str, MHV]
        The MHV of every named part (same pitch and ``tau``), ``"body"`` first.
    eye : (tau, 3) float, metres
        Eye position (midpoint of the eyes) per normalised frame.
    gaze : (tau, 3) float
        Unit gaze direction per normalised frame.
    """

    name: str
    parts: dict
    eye: np.ndarray
    gaze: np.ndarray

    @cached_property
    def whole(self) -> MHV:
        """The MHV of the whole actor, the union of its parts; its facing is the mean facing."""
        mhvs = list(self.parts.values())
        out = mhvs[0]
        for other in mhvs[1:]:
            if other.pitch != out.pitch or other.tau != out.tau:
                raise ValueError(f"cannot unite MHVs {out.name!r} and {other.name!r}: pitch or "
                                 f"frame count differ")
        if len(mhvs) > 1:  # all parts at once: the same as uniting them one after another
            out = _unite(mhvs, out.name, out.facing)
        flat = np.asarray(self.gaze, dtype=float)[:, :2]
        norms = np.linalg.norm(flat, axis=1, keepdims=True)
        mean = (flat / np.where(norms > 0, norms, 1.0)).mean(axis=0)
        return MHV(
            pitch=out.pitch, tau=out.tau, ijk=out.ijk, t_start=out.t_start, t_end=out.t_end,
            frames=out.frames,
            facing=mean / np.hypot(*mean) if np.hypot(*mean) > 0 else np.array([1.0, 0.0]),
            name=self.name,
        )

    @property
    def root(self) -> np.ndarray:
        """(3,) float, metres: root ``C`` of the whole actor's MHV."""
        return self.whole.root

    @property
    def facing(self) -> np.ndarray:
        """(2,) float: mean facing of the actor over the segment."""
        return self.whole.facing

    @property
    def tau(self) -> int:
        return next(iter(self.parts.values())).tau

    def part(self, name: str | None) -> MHV:
        """The MHV of part `name`, or of the whole actor for ``None`` or ``"*"``."""
        if name is None or name == "*":
            return self.whole
        try:
            return self.parts[name]
        except KeyError:
            raise KeyError(
                f"actor {self.name} has no part {name!r}; it has {sorted(self.parts)}"
            ) from None


def _union_sorted(a: MHV, b: MHV, label: str, facing: np.ndarray) -> MHV:
    """`MHV.union` by sorting linear voxel keys (for rows not sorted and unique)."""
    ijk = np.concatenate([a.ijk, b.ijk]).astype(np.int64)
    frames = np.concatenate([a.frames, b.frames])
    t_start = np.concatenate([a.t_start, b.t_start])
    t_end = np.concatenate([a.t_end, b.t_end])
    if len(ijk) == 0:
        return MHV(pitch=a.pitch, tau=a.tau, ijk=a.ijk, t_start=a.t_start, t_end=a.t_end,
                   frames=a.frames, facing=facing, name=label)
    lo = ijk.min(axis=0)
    ext = ijk.max(axis=0) - lo + 1
    rel = ijk - lo
    keys = (rel[:, 0] * ext[1] + rel[:, 1]) * ext[2] + rel[:, 2]
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    return MHV(
        pitch=a.pitch, tau=a.tau,
        ijk=np.ascontiguousarray(ijk[order][first], dtype=np.int32),
        t_start=np.minimum.reduceat(t_start[order], first).astype(np.int32),
        t_end=np.maximum.reduceat(t_end[order], first).astype(np.int32),
        frames=np.bitwise_or.reduceat(frames[order], first, axis=0).astype(np.uint64),
        facing=facing, name=label,
    )


def _unite(mhvs: Sequence[MHV], label: str, facing: np.ndarray) -> MHV:
    """The union of MHVs of one pitch and ``tau``: sorted unique voxels, earliest start,
    latest end, OR of the frame masks. Their sorted rows merged (`lut.merge_rows`, compiled:
    no table of the joint box, which a sword or a glove makes several times the body's),
    by sorting keys when some MHV's voxels are not sorted and unique."""
    from .lut import merge_rows

    first = mhvs[0]
    if all(len(m) == 0 for m in mhvs):
        return MHV(pitch=first.pitch, tau=first.tau, ijk=first.ijk, t_start=first.t_start,
                   t_end=first.t_end, frames=first.frames, facing=facing, name=label)
    rows = _rows(first)
    for m in mhvs[1:]:
        more = _rows(m)
        n = len(rows[0]) + len(more[0])
        out = (np.empty((n, 3), np.int32), np.empty(n, np.int32), np.empty(n, np.int32),
               np.empty((n, rows[3].shape[1]), np.uint64))
        n = merge_rows(*rows, *more, *out)
        if n < 0:
            united = first
            for other in mhvs[1:]:
                united = _union_sorted(united, other, label, facing)
            return united
        rows = tuple(a[:n] for a in out)
    ijk, t_start, t_end, frames = rows
    return MHV(pitch=first.pitch, tau=first.tau, ijk=ijk, t_start=t_start, t_end=t_end,
               frames=frames, facing=facing, name=label)


def _rows(m: MHV) -> tuple:
    """An MHV's ``ijk, t_start, t_end, frames`` in `lut.merge_rows`'s types."""
    return (np.ascontiguousarray(m.ijk, dtype=np.int32),
            np.ascontiguousarray(m.t_start, dtype=np.int32),
            np.ascontiguousarray(m.t_end, dtype=np.int32),
            np.ascontiguousarray(m.frames, dtype=np.uint64))


# ---------------------------------------------------------------------------------------
# building MHVs from meshes (voxelisation of every source frame, mhvcsp.volumes.voxel)
# ---------------------------------------------------------------------------------------


# Above this many cells in the bounding box, `mhv_from_voxels` sorts keys instead of using a
# dense lookup table (4 bytes per cell).
_DENSE_CELLS = 1 << 24


class NonIntervalWarning(UserWarning):
    """Many voxels of an MHV are occupied in more than one interval of frames: the motion of
    the segment is not one-directional, as the paper asks of key segments."""


def _unit_facing(facing) -> np.ndarray:
    f = np.asarray(facing, dtype=float).reshape(-1)[:2]
    norm = float(np.hypot(*f)) if f.size == 2 else 0.0
    return f / norm if norm > 0 else np.array([1.0, 0.0])


def mhv_from_voxels(
    frame_voxels: Sequence[np.ndarray],
    *,
    pitch: float,
    facing: np.ndarray | Sequence[float] = (1.0, 0.0),
    name: str = "",
    non_interval_warn: float | None = 0.01,
    e_t: int = 0,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> MHV:
    """The same MHV as `MHV.from_frames`, built in O(total voxels) with integer keys.

    Parameters
    ----------
    frame_voxels : sequence of (m_t, 3) int arrays
        Occupied voxels of every frame ``t = 0..tau-1`` (duplicates allowed). Repeated frames
        may be the same array object; each distinct object is indexed once.
    pitch : float
        Voxel edge length, metres.
    facing : (2,) float
        Mean facing over the segment (normalised here).
    non_interval_warn : float or None
        Warn with `NonIntervalWarning` when more than this fraction of the voxels is occupied
        in more than one interval of frames (after the closing); ``None`` never warns.
    e_t : int
        Time tolerance, frames (METHOD.md 2): runs of at most `e_t` empty frames between two
        occupied frames of a voxel count as occupied (`mhvcsp.volumes.closing`).
    box : (lo (3,), hi (3,)) int, optional
        Inclusive voxel index bounds holding every voxel (as `mhvcsp.volumes.voxel.index_bounds`
        gives them, e.g. united from each frame's, taken where it was voxelised); found here
        when not given. The MHV is the same for any box that holds the voxels.
    """
    import warnings

    tau = len(frame_voxels)
    if tau == 0:
        raise ValueError(f"MHV {name!r}: a segment needs at least one frame")
    distinct: dict[int, np.ndarray] = {}
    for v in frame_voxels:
        if id(v) not in distinct:
            distinct[id(v)] = np.asarray(v).reshape(-1, 3)
    nonempty = [a for a in distinct.values() if len(a)]
    w = frame_mask_words(tau)
    if not nonempty:
        mhv = MHV(pitch=float(pitch), tau=tau, ijk=np.zeros((0, 3), np.int32),
                  t_start=np.zeros(0, np.int32), t_end=np.zeros(0, np.int32),
                  frames=np.zeros((0, w), np.uint64), facing=_unit_facing(facing), name=name)
        mhv.__dict__["non_interval"] = 0
        return mhv
    from .closing import close_bits
    from .lut import add_frame, sort_rows
    from .voxel import index_bounds

    if box is not None:
        lo, hi = (np.asarray(b, np.int64) for b in box)
    elif all(a.dtype == np.int32 for a in nonempty):  # what voxelize gives
        lo, hi = index_bounds([np.ascontiguousarray(a) for a in nonempty])
    else:  # per-column reductions: numpy reduces (n, 3) along axis 0 several times slower
        lo = np.array([min(int(a[:, d].min()) for a in nonempty) for d in range(3)], np.int64)
        hi = np.array([max(int(a[:, d].max()) for a in nonempty) for d in range(3)], np.int64)
    shape = hi - lo + 1
    if float(np.prod(shape.astype(float))) >= 2.0**62:
        raise ValueError(f"MHV {name!r}: voxel index range {shape.tolist()} is too large")
    cells = int(np.prod(shape))
    bad = None
    if cells <= _DENSE_CELLS:
        # the usual case: a dense lookup table of the bounding box, no sorting (numba), every
        # segment frame recorded in order, each cell numbered when first seen, then the rows
        # put in cell order with the closing (one-word masks) and the frame counts
        rows = {k: np.ascontiguousarray(a, dtype=np.int32) for k, a in distinct.items()}
        lut = np.zeros(cells, np.int32)
        cap = min(cells, sum(len(a) for a in rows.values()))
        t_start = np.empty(cap, np.int32)
        t_end = np.empty(cap, np.int32)
        bits = np.empty((cap, w), np.uint64)
        n = 0
        for t, v in enumerate(frame_voxels):
            n = add_frame(lut, rows[id(v)], lo, shape, t, n, t_start, t_end, bits)
        in_word = w == 1 and 0 <= e_t and tau - 1 + e_t < 64   # `close_bits` in the word
        rows = (np.empty((n, 3), np.int32), np.empty(n, np.int32), np.empty(n, np.int32),
                np.empty((n, w), np.uint64), np.empty(n, np.int32))
        bad = sort_rows(lut, lo, shape, t_start, t_end, bits, e_t if in_word else 0, *rows)
        ijk, t_start, t_end, bits, count = rows
        if e_t and not in_word:
            bits, count = close_bits(bits, t_start, t_end, e_t)
            bad = None
    else:
        def keys(a: np.ndarray) -> np.ndarray:
            d = a.astype(np.int64) - lo
            return (d[:, 0] * shape[1] + d[:, 1]) * shape[2] + d[:, 2]

        key_of = {k: keys(a) for k, a in distinct.items()}
        uniq = np.unique(np.concatenate([key_of[k] for k in key_of]))
        index_of = {k: np.searchsorted(uniq, kk) for k, kk in key_of.items()}
        n = len(uniq)
        t_start = np.full(n, -1, np.int32)
        t_end = np.full(n, -1, np.int32)
        bits = np.zeros((n, w), np.uint64)
        for t, v in enumerate(frame_voxels):
            idx = index_of[id(v)]
            if len(idx) == 0:
                continue
            fresh = idx[t_start[idx] < 0]
            t_start[fresh] = t
            t_end[idx] = t
            word, bit = divmod(t, 64)
            bits[idx, word] |= np.uint64(1) << np.uint64(bit)
        d = uniq
        k = d % shape[2]
        d = d // shape[2]
        ijk = np.stack([d // shape[1] + lo[0], d % shape[1] + lo[1], k + lo[2]], axis=1)
        if e_t:
            bits, count = close_bits(bits, t_start, t_end, e_t)
        else:
            count = np.bitwise_count(bits).sum(axis=1)
    n = len(ijk)
    mhv = MHV(
        pitch=float(pitch), tau=int(tau), ijk=np.ascontiguousarray(ijk, dtype=np.int32),
        t_start=t_start, t_end=t_end, frames=bits, facing=_unit_facing(facing), name=name,
    )
    if bad is None:
        bad = int(np.count_nonzero(count != (t_end - t_start + 1)))
    mhv.__dict__["non_interval"] = int(bad)  # the cached_property's value, computed cheaply here
    if non_interval_warn is not None and bad > non_interval_warn * n:
        warnings.warn(
            f"MHV {name!r}: {bad} of {n} voxels ({100.0 * bad / n:.1f} %) are occupied in more "
            "than one interval of frames: either the motion is not one-directional (split the "
            "key segment where it turns back) or a still part flickers in the capture with a "
            f"late start or a gap longer than e_t = {e_t} frames (raise e_t, the key's "
            "tolerance.frames, or check the capture for flicker)",
            NonIntervalWarning, stacklevel=2,
        )
    return mhv


def _frame_getter(meshes, what: str):
    if hasattr(meshes, "__getitem__"):
        n = len(meshes) if hasattr(meshes, "__len__") else None
        return meshes.__getitem__, n
    if callable(meshes):
        return meshes, None
    raise TypeError(f"{what}: meshes must be a sequence of trimesh.Trimesh or a callable "
                    f"frame -> Trimesh, got {type(meshes).__name__}")


def _check_frames(frames, n: int | None, what: str) -> np.ndarray:
    from ..errors import SegmentError

    fr = np.asarray(frames).reshape(-1)
    if len(fr) == 0:
        raise SegmentError(f"{what}: the segment has no frames; give at least one source frame")
    if not np.issubdtype(fr.dtype, np.integer):
        if not np.all(np.equal(np.mod(fr, 1), 0)):
            raise SegmentError(f"{what}: source frames must be integers, got {fr[:5]}")
        fr = fr.astype(np.int64)
    bad = fr[(fr < 0) | (fr >= n)] if n is not None else fr[fr < 0]
    if len(bad):
        limit = f"0..{n - 1}" if n is not None else "non-negative"
        raise SegmentError(f"{what}: source frame {int(bad[0])} is outside the capture "
                           f"({limit}); fix the key segment range")
    return fr.astype(np.int64)


def _voxelizer(meshes, *, pitch: float, method: str, label: str, what: str):
    """``(frame -> (m, 3) int32 voxels, number of frames or None)`` of a mesh source.

    A `mhvcsp.inputs.sequence.MeshSequence` hands its arrays straight to the voxeliser (no mesh
    is built; read for this use, not kept in its cache, colours not read); any other source is
    asked for a Trimesh per frame."""
    from ..inputs.sequence import MeshSequence
    from .voxel import voxelize, voxelize_arrays

    if isinstance(meshes, MeshSequence):
        def of(f: int) -> np.ndarray:
            vertices, faces = meshes.read_arrays(f)
            return voxelize_arrays(vertices, faces, pitch, method=method,
                                   name=f"{label} frame {f}")

        return of, len(meshes)
    get, n = _frame_getter(meshes, what)
    return (lambda f: voxelize(get(f), pitch, method=method, name=f"{label} frame {f}")), n


def build_mhv(
    meshes: "MeshSource",
    frames: Sequence[int],
    *,
    pitch: float,
    facing: np.ndarray | Sequence[float] = (1.0, 0.0),
    name: str = "",
    method: str = "auto",
    non_interval_warn: float | None = 0.01,
    workers: int | None = None,
    e_t: int = 0,
) -> MHV:
    """The augmented MHV of one part over one normalised segment, from its meshes.

    Parameters
    ----------
    meshes : sequence of trimesh.Trimesh, or callable ``frame -> Trimesh``
        The part's capture (e.g. a ``MeshSequence``), metres, z up.
    frames : sequence of int, length tau
        The source frame shown at each normalised segment frame (may repeat); every distinct
        source frame is loaded and voxelised once.
    pitch : float
        Voxel edge length, metres.
    facing : (2,) float
        Mean facing over the segment.
    method : str
        Voxelisation method (`mhvcsp.volumes.voxel.voxelize`).
    non_interval_warn : float or None
        See `mhv_from_voxels`.
    workers : int, optional
        Threads voxelising frames (default: every core); the result does not depend on it.
    e_t : int
        Time tolerance of the flicker closing, frames (`mhv_from_voxels`).
    """
    of, n = _voxelizer(meshes, pitch=pitch, method=method, label=name or "mesh",
                       what=f"MHV {name!r}")
    fr = _check_frames(frames, n, f"MHV {name!r}")
    distinct = list(dict.fromkeys(fr.tolist()))
    cache = dict(zip(distinct, thread_map(of, distinct, workers)))
    return mhv_from_voxels([cache[f] for f in fr.tolist()], pitch=pitch, facing=facing,
                           name=name, non_interval_warn=non_interval_warn, e_t=e_t)


def mean_facing(gaze: np.ndarray) -> np.ndarray:
    """(2,) float: mean of the unit ground-plane projections of gaze directions ``(n, 3)``,
    normalised (``(1, 0)`` when they cancel)."""
    flat = np.asarray(gaze, dtype=float).reshape(-1, 3)[:, :2]
    norms = np.linalg.norm(flat, axis=1, keepdims=True)
    return _unit_facing((flat / np.where(norms > 0, norms, 1.0)).mean(axis=0))


def build_actor_volumes(
    actor: "Actor",
    frames: Sequence[int],
    *,
    pitch: float,
    name: str | None = None,
    method: str = "auto",
    non_interval_warn: float | None = 0.01,
    workers: int | None = None,
    e_t: int = 0,
) -> ActorVolumes:
    """MHVs of every part of `actor`, with its eye and gaze, over one normalised segment.

    Parameters
    ----------
    actor : object with ``parts: dict[str, sequence]`` (``seq[k] -> trimesh.Trimesh``) and
        ``head`` with ``eye (n, 3)`` and ``gaze (n, 3)`` arrays (`mhvcsp.inputs.sequence.Actor`).
    frames : sequence of int, length tau
        Source frame of each normalised segment frame (may repeat).
    pitch : float
        Voxel edge length, metres.
    name : str, optional
        Defaults to ``actor.name``; part MHVs are named ``"name/part"``.
    workers : int, optional
        Threads voxelising the frames of all parts (default: every core); the result does
        not depend on it.
    e_t : int
        Time tolerance, frames, of the flicker closing (`mhv_from_voxels`): the key segment's
        ``tolerance.frames``.
    """
    options = dict(pitch=pitch, name=name, method=method, non_interval_warn=non_interval_warn,
                   e_t=e_t)
    return next(iter_actor_volumes([(actor, frames, options)], workers=workers))


@dataclass(frozen=True)
class _Request:
    """One checked `build_actor_volumes` call: what its MHVs are built from."""

    name: str
    fr: np.ndarray
    distinct: list
    voxelizers: dict
    eye: np.ndarray
    gaze: np.ndarray
    facing: np.ndarray
    options: dict


def _request(actor, frames, *, pitch: float, name: str | None = None, method: str = "auto",
             non_interval_warn: float | None = 0.01, e_t: int = 0) -> _Request:
    name = str(getattr(actor, "name", "")) if name is None else name
    parts = dict(actor.parts)
    if not parts:
        raise ValueError(f"actor {name!r} has no parts to build MHVs of")
    eye_all = np.asarray(actor.head.eye, dtype=float).reshape(-1, 3)
    gaze_all = np.asarray(actor.head.gaze, dtype=float).reshape(-1, 3)
    n = min([len(eye_all), len(gaze_all)] + [len(s) for s in parts.values() if hasattr(s, "__len__")])
    fr = _check_frames(frames, n, f"actor {name!r}")
    voxelizers = {}
    for part, seq in parts.items():
        label = f"{name}/{part}"
        of, count = _voxelizer(seq, pitch=pitch, method=method, label=label,
                               what=f"MHV {label!r}")
        _check_frames(fr, count, f"MHV {label!r}")
        voxelizers[part] = of
    return _Request(name=name, fr=fr, distinct=list(dict.fromkeys(fr.tolist())),
                    voxelizers=voxelizers, eye=eye_all[fr], gaze=gaze_all[fr],
                    facing=mean_facing(gaze_all[fr]),
                    options=dict(pitch=pitch, non_interval_warn=non_interval_warn, e_t=e_t))


def iter_actor_volumes(requests: Sequence[tuple], *, workers: int | None = None):
    """``build_actor_volumes(actor, frames, **options)`` of every ``(actor, frames, options)``
    of `requests`, in order, as an iterator.

    One pool of `workers` threads (default: every core) voxelises the frames of every part of
    every request, in order and ahead of this thread, which builds each part's MHV from them
    as they come: the MHV building of one request overlaps the voxelising of the next, with no
    pause between requests. The results are those of separate calls. Every request is checked
    before any work starts.
    """
    checked = [_request(actor, frames, **dict(options)) for actor, frames, options in requests]
    jobs = [(r.voxelizers[part], f) for r in checked for part in r.voxelizers for f in r.distinct]
    window = 4 * max(1, max((len(r.distinct) for r in checked), default=1))
    with ahead(lambda job: _boxed(job[0](job[1])), jobs, workers, window=window) as results:
        for r in checked:
            yield _collect(r, results)


def _boxed(voxels: np.ndarray) -> tuple[np.ndarray, tuple | None]:
    """A frame's voxels (m, 3) int32 and their `index_bounds` (None when empty), found on the
    thread that made them (while they are in its cache: a third of the fold's passes), by
    its kernel (`index_bounds` of a list costs as much again in the interpreter)."""
    from .voxel import voxel_bounds

    return voxels, (voxel_bounds(np.ascontiguousarray(voxels, dtype=np.int32)) if len(voxels)
                    else None)


def _collect(r: _Request, results) -> ActorVolumes:
    """The `ActorVolumes` of request `r` from the next voxel arrays of `results`."""
    mhvs = {}
    opts = r.options
    for part in r.voxelizers:
        made = {f: next(results) for f in r.distinct}
        boxes = [b for _, b in made.values() if b is not None]
        box = (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
               ) if boxes else None
        mhvs[part] = mhv_from_voxels([made[f][0] for f in r.fr.tolist()], pitch=opts["pitch"],
                                     facing=r.facing, name=f"{r.name}/{part}",
                                     non_interval_warn=opts["non_interval_warn"], e_t=opts["e_t"],
                                     box=box)
    if all(len(m) == 0 for m in mhvs.values()):
        from ..errors import MeshError

        raise MeshError(f"actor {r.name!r}: no voxel centre of {opts['pitch']:g} m lies inside any "
                        f"part in frames {int(r.fr.min())}..{int(r.fr.max())}; check the script's "
                        f"units (a mesh in mm declared as m, or the reverse) or use a finer "
                        f"grid.voxel")
    return ActorVolumes(name=r.name, parts=mhvs, eye=r.eye, gaze=r.gaze)


def frame_roots(
    actor: "Actor",
    frames: Sequence[int],
    *,
    pitch: float,
    method: str = "auto",
    workers: int | None = None,
) -> np.ndarray:
    """(n, 3) float, metres: the root ``C_k`` of each given frame, the centroid of the voxels
    occupied by the whole actor (the union of its parts) at that frame (METHOD.md section 0).

    `pitch` is normally the script's voxel pitch, so that the roots agree with the MHVs'. A
    coarser pitch is faster (20 mm: about 2.5x) but the centroid of coarser voxels moves by
    up to about half a voxel vertically on a person (flat soles and crown): measured 11 mm
    at 20 mm against 10 mm (``benchmarks/bench_voxel.py``). `workers` forked processes
    voxelise the frames (default: every core; threads where the platform cannot fork); the
    result does not depend on it.
    """
    from ..errors import MeshError
    from .voxel import union_moments

    name = str(getattr(actor, "name", ""))
    parts = dict(actor.parts)
    if not parts:
        raise ValueError(f"actor {name!r} has no parts")
    n = min([len(s) for s in parts.values() if hasattr(s, "__len__")], default=None)
    fr = _check_frames(frames, n, f"actor {name!r}")
    voxelizers = [_voxelizer(seq, pitch=pitch, method=method, label=f"actor {name}",
                             what=f"actor {name!r}")[0] for seq in parts.values()]

    def root(f: int) -> np.ndarray:
        count, sums = union_moments([of(f) for of in voxelizers])
        if count == 0:
            raise MeshError(f"actor {name!r} frame {f}: no voxel centre lies inside the mesh at "
                            f"pitch {pitch:g} m; use a finer [grid] voxel or check the frame")
        return (sums / count + 0.5) * float(pitch)

    distinct = list(dict.fromkeys(fr.tolist()))
    roots = dict(zip(distinct, forked_map(root, distinct, workers)))
    return np.array([roots[f] for f in fr.tolist()], dtype=float).reshape(-1, 3)
