"""Per-frame voxels of an actor's parts, kept compactly as z runs (what the whole-timeline
overlap check and the path NLP's body proxies need, METHOD.md section 8), and the frame store
of an edit's transitional frames.

A frame's voxels (`mhvcsp.volumes.voxel`, capture coordinates, metres, z up) are stored as
*runs*: rows ``(i, j, k0, k1)`` int32, every voxel ``(i, j, k)`` with ``k0 <= k <= k1``, sorted
by ``(i, j, k0)``. A body of 80 000 voxels at 10 mm is about 3 000 runs. `frame_voxels` also
returns the frame's root exactly as `mhvcsp.volumes.mhv.frame_roots` computes it (the centroid
of the union of the parts' voxels), so one voxelisation serves the roots, the check and the NLP.

`FrameStore` is what the edit keeps of its transitional frames: each frame's meshes are loaded
once, on `workers` processes, for its root, its volume and each part's bounding box
(`FrameShape`); voxels are made on demand, only for the frames whose bodies come near the other
actor's (the overlap check and the NLP's proxies ask for them). The root there is the volume
centroid of the closed or nearly closed meshes, a sum over their triangles (`mesh_moments`,
holes capped), not a voxelisation; on the synthetic captures it lies within
`ROOT_TOLERANCE_M` of the voxel centroid (``tests/test_frame_store.py``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numba import njit

from ..inputs.plykernel import tet_sums, tet_terms
from ..jit import ahead
from ..parallel import forked_map
from .voxel import union_moments, voxelize, voxelize_arrays

if TYPE_CHECKING:
    from ..inputs.sequence import Actor

__all__ = ["FrameVoxels", "runs_of", "voxels_of_runs", "frame_voxels", "mesh_moments",
           "FrameShape", "frame_shapes", "frame_shapes_of", "FrameStore", "ROOT_TOLERANCE_M",
           "N_DIRECTIONS", "directions", "ground_extents"]

N_DIRECTIONS = 16
"""Ground-plane directions of a part's extents (`ground_extents`), evenly spaced from +x."""


def directions(n: int = N_DIRECTIONS) -> np.ndarray:
    """(n, 2) float unit vectors at angles ``2 pi k / n``."""
    a = np.arange(n) * (2.0 * np.pi / n)
    return np.c_[np.cos(a), np.sin(a)]


@ahead("(Array(float64, 2, 'C', True), float64[:, ::1])")
@njit(cache=True, nogil=True)
def _extents_kernel(v, d):  # pragma: no cover - compiled
    """Along the first half of the directions (the rest are their opposites): max and -min."""
    h = d.shape[0] // 2
    out = np.empty(2 * h)   # plain loops: numpy's full, concatenate and negation compile long
    for k in range(h):
        out[k] = -np.inf
        out[h + k] = np.inf
    for i in range(v.shape[0]):
        x, y = v[i, 0], v[i, 1]
        for k in range(h):
            s = x * d[k, 0] + y * d[k, 1]
            out[k] = max(out[k], s)
            out[h + k] = min(out[h + k], s)
    for k in range(h):
        out[h + k] = -out[h + k]
    return out


def ground_extents(vertices: np.ndarray, n: int = N_DIRECTIONS, *,
                   units: np.ndarray | None = None) -> np.ndarray:
    """(n,) float metres: the largest ``u . (x, y)`` of the vertices along each of the ground
    directions ``u`` of `directions` (a polygon holding the vertices' ground-plane convex
    hull; -inf for no vertex). `n` even; `units` is ``directions(n)`` when the caller has it."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    return _extents_kernel(v, directions(n) if units is None else units)

ROOT_TOLERANCE_M = 0.005
"""Metres: how far the triangle-sum root (`mesh_moments`) may lie from the voxel centroid of
METHOD.md section 0 on a captured frame (half a 10 mm voxel; closed meshes agree to the
voxelisation's own error)."""


def runs_of(ijk: np.ndarray, *, is_sorted: bool = False) -> np.ndarray:
    """(n, 4) int32 runs ``(i, j, k0, k1)`` of unique voxel indices ``(m, 3)``, in any order
    (or already lexicographic, `is_sorted`, as the voxeliser and the MHVs give them)."""
    v = np.asarray(ijk)
    if v.dtype != np.int32 or v.ndim != 2 or v.shape[1] != 3:   # int32 (n, 3): as it is
        v = np.asarray(v, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0:
        return np.zeros((0, 4), np.int32)
    if not is_sorted:
        v = v[np.lexsort((v[:, 2], v[:, 1], v[:, 0]))]
    k = v[:, 2]
    brk = np.empty(len(v), bool)
    brk[0] = True
    # a step of k other than 1 (int32 wrap-around included: it only happens where i or j
    # changes) or a new column
    np.not_equal(k[1:] - k[:-1], 1, out=brk[1:])
    brk[1:] |= v[1:, 0] != v[:-1, 0]
    brk[1:] |= v[1:, 1] != v[:-1, 1]
    start = np.flatnonzero(brk)
    out = np.empty((len(start), 4), np.int32)
    out[:, :3] = v[start]
    out[:-1, 3] = k[start[1:] - 1]
    out[-1, 3] = k[-1]
    return out


def voxels_of_runs(runs: np.ndarray) -> np.ndarray:
    """(m, 3) int32 voxel indices of runs ``(n, 4)``, in run order."""
    r = np.asarray(runs, dtype=np.int64).reshape(-1, 4)
    n = r[:, 3] - r[:, 2] + 1
    if len(r) == 0:
        return np.zeros((0, 3), np.int32)
    row = np.repeat(np.arange(len(r)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + r[row, 2]
    return np.c_[r[row, 0], r[row, 1], k].astype(np.int32)


@dataclass(frozen=True, eq=False)
class FrameVoxels:
    """One source frame of one actor: its root and each part's voxel runs.

    Attributes
    ----------
    frame : int
        Source frame.
    root : (3,) float
        Metres, the centroid of the union of the parts' voxels (METHOD.md section 0).
    runs : dict[str, (n, 4) int32]
        Per part, voxel runs in capture coordinates.
    pitch : float
        Voxel edge, metres.
    """

    frame: int
    root: np.ndarray
    runs: dict
    pitch: float

    def voxels(self, part: str | None = None) -> np.ndarray:
        """(m, 3) int32 voxels of `part` (None: the union of every part)."""
        if part is not None:
            return voxels_of_runs(self.runs[part])
        if len(self.runs) == 1:
            return voxels_of_runs(next(iter(self.runs.values())))
        from .voxel import union_voxels

        return union_voxels([voxels_of_runs(r) for r in self.runs.values()])


def _part_voxelizer(seq, pitch: float, label: str):
    if hasattr(seq, "arrays"):
        return lambda f: voxelize_arrays(*seq.arrays(f), pitch, name=f"{label} frame {f}")
    return lambda f: voxelize(seq[f], pitch, name=f"{label} frame {f}")


def frame_voxels(actor: "Actor", frames: Sequence[int], *, pitch: float,
                 workers: int | None = None) -> dict[int, FrameVoxels]:
    """``{frame: FrameVoxels}`` of the distinct given source frames of `actor`, voxelised on
    `workers` forked processes (the result does not depend on it)."""
    from ..errors import MeshError

    name = str(getattr(actor, "name", ""))
    parts = dict(actor.parts)
    of = {p: _part_voxelizer(s, float(pitch), f"actor {name}/{p}") for p, s in parts.items()}

    def one(f: int) -> FrameVoxels:
        vox = {p: v(f) for p, v in of.items()}
        count, sums = union_moments(list(vox.values()))
        if count == 0:
            raise MeshError(f"actor {name!r} frame {f}: no voxel centre lies inside the mesh at "
                            f"pitch {pitch:g} m; use a finer [grid] voxel or check the frame")
        return FrameVoxels(frame=int(f), root=(sums / count + 0.5) * float(pitch),
                           runs={p: runs_of(v, is_sorted=True) for p, v in vox.items()},
                           pitch=float(pitch))

    distinct = list(dict.fromkeys(int(f) for f in np.asarray(frames).reshape(-1)))
    return dict(zip(distinct, forked_map(one, distinct, workers)))


def _tri_moments(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed volume and first moment of the tetrahedra ``(0, a, b, c)`` summed."""
    d = np.einsum("ij,ij->i", a, np.cross(b, c))
    return float(d.sum()) / 6.0, ((a + b + c) * d[:, None]).sum(axis=0) / 24.0


@ahead("(Array(float64, 2, 'C', True), Array(int64, 2, 'C', True))")
@njit(cache=True, nogil=True)
def _moments_kernel(v, f):  # pragma: no cover - compiled
    """The vertices' box ``lo, hi (3,)``, then one pass over the faces, vertices relative to
    the box centre ``o``: (signed volume, first moment (3,), area vector (3,)) of the
    tetrahedra (o, a, b, c), lo, hi."""
    lo = v[0].copy()
    hi = v[0].copy()
    for i in range(v.shape[0]):
        for d in range(3):
            lo[d] = min(lo[d], v[i, d])
            hi[d] = max(hi[d], v[i, d])
    ox, oy, oz = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])
    # scalar accumulators (registers, not array slots), added in the same order
    vol = m0 = m1 = m2 = a0 = a1 = a2 = 0.0
    for t in range(f.shape[0]):
        d, t0, t1, t2, s0, s1, s2 = tet_terms(v, f[t, 0], f[t, 1], f[t, 2], ox, oy, oz)
        vol, m0, m1, m2 = vol + d, m0 + t0, m1 + t1, m2 + t2
        a0, a1, a2 = a0 + s0, a1 + s1, a2 + s2
    return (*tet_sums(vol, m0, m1, m2, a0, a1, a2), lo, hi)


def _boundary_edges(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-edges ``(a, b)`` of the faces whose reverse ``b -> a`` no face has.

    Only half-edges between *signed* vertices are sorted: for a closed, consistently oriented
    mesh ``sum(x for v -> x) - sum(x for x -> v)`` is 0 at every vertex ``v``, and on a
    boundary loop through ``v`` it is ``next - previous``."""
    src = faces.reshape(-1)
    dst = faces[:, [1, 2, 0]].reshape(-1)
    sig = np.bincount(src, weights=dst, minlength=n) - np.bincount(dst, weights=src, minlength=n)
    flagged = sig != 0
    cand = np.flatnonzero(flagged[src] & flagged[dst])
    a, b = src[cand], dst[cand]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    single = np.ones(len(ks), bool)
    same = ks[1:] == ks[:-1]
    single[1:] &= ~same
    single[:-1] &= ~same
    keep = order[single]
    return a[keep], b[keep]


def _boundary_caps(v: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """(k, 3, 3) float: triangles closing each boundary loop of a mesh by a fan from the loop's
    mean vertex (oriented like the faces), or None when no edge is a boundary edge."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(v)
    a, b = _boundary_edges(faces, n)
    if len(a) == 0:
        return None
    nodes, idx = np.unique(np.r_[a, b], return_inverse=True)
    ia, ib = idx[:len(a)], idx[len(a):]
    graph = coo_matrix((np.ones(len(a)), (ia, ib)), shape=(len(nodes), len(nodes)))
    _, label = connected_components(graph, directed=False)
    loop = label[ia]
    k = int(label.max()) + 1
    count = np.bincount(label, minlength=k).astype(float)
    centre = np.stack([np.bincount(label, weights=v[nodes, d], minlength=k) for d in range(3)],
                      axis=1) / count[:, None]
    return np.stack([v[b], v[a], centre[loop]], axis=1)


def mesh_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray]:
    """``(volume m^3, first moment (3,) m^4)`` of the solid a triangle mesh bounds (outward
    faces), from its triangles; the volume centroid is ``moment / volume``.

    Exact for a closed mesh. Boundary loops (holes of a non-watertight capture) are capped by a
    fan from each loop's mean vertex, so a nearly closed mesh gives nearly its closed volume
    wherever it lies (an open surface's sum would depend on the origin). Overlapping
    components count twice (the sum of their volumes)."""
    vol, m1, _ = _moments_and_box(vertices, faces)
    return vol, m1


def _moments_and_box(vertices, faces) -> tuple[float, np.ndarray, np.ndarray]:
    """`mesh_moments` and the ``(2, 3)`` box ``[min, max]`` of the vertices."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0 or len(v) == 0:
        return 0.0, np.zeros(3), np.zeros((2, 3))
    vol, m1, area, lo, hi = _moments_kernel(v, f)
    o = 0.5 * (lo + hi)
    if _has_holes(area, lo, hi):
        caps = _boundary_caps(v - o, f)
        if caps is not None:
            cv, cm = _tri_moments(caps[:, 0], caps[:, 1], caps[:, 2])
            vol, m1 = vol + cv, m1 + cm
    return float(vol), m1 + vol * o, np.stack([lo, hi])


def _has_holes(area: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether a mesh is open: its vector area (3,) (zero for a closed surface) is not small
    against its box ``lo``, ``hi`` (3,)."""
    extent = float(np.max(hi - lo))
    return bool(np.linalg.norm(area) > 1e-9 * extent * extent)


@dataclass(frozen=True)
class FrameShape:
    """What one load of a frame's meshes gives (`frame_shapes`).

    Attributes
    ----------
    frame : int
    root : (3,) float
        Metres: the volume centroid of the parts together (`mesh_moments` summed over parts).
    volume : float
        Cubic metres, the parts' volumes summed.
    boxes : dict[str, (2, 3) float]
        Per part, the bounding box ``[min, max]`` of its vertices, metres.
    extents : dict[str, (N_DIRECTIONS,) float] or None
        Per part, `ground_extents` of its vertices, metres (None: not known).
    """

    frame: int
    root: np.ndarray
    volume: float
    boxes: dict
    extents: dict | None = None


def _part_arrays(seq, f: int) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(seq, "read_arrays"):  # read once, not kept in the sequence's cache
        return seq.read_arrays(f)
    if hasattr(seq, "arrays"):
        return seq.arrays(f)
    mesh = seq[f]
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _fast_part(seq, f: int, units: np.ndarray) -> tuple | None:
    """``(volume, moment (3,), box (2, 3), extents)`` of one part's frame, the values of
    `_moments_and_box` and `ground_extents` bit for bit, from one compiled pass over the file
    (`MeshSequence.read_moments`); None where that does not apply or the mesh has holes
    (their caps need the faces)."""
    if not hasattr(seq, "read_moments"):
        return None
    got = seq.read_moments(f, units)
    if got is None:
        return None
    vol, m1, area, lo, hi, extents = got
    if _has_holes(area, lo, hi):
        return None
    o = 0.5 * (lo + hi)
    return float(vol), m1 + vol * o, np.stack([lo, hi]), extents


def frame_shapes(actor: "Actor", frames: Sequence[int], *,
                 workers: int | None = None) -> dict[int, FrameShape]:
    """``{frame: FrameShape}`` of the distinct given source frames of `actor`: every part's
    mesh loaded once, on `workers` forked processes (the result does not depend on it)."""
    return frame_shapes_of({"": (actor, frames)}, workers=workers)[""]


def frame_shapes_of(wanted: dict, *, workers: int | None = None) -> dict:
    """``{key: {frame: FrameShape}}`` of ``wanted = {key: (actor, frames)}``: `frame_shapes`
    of every actor, all their frames on one pool of `workers` forked processes."""
    from ..errors import MeshError

    units = directions()

    def one(job) -> FrameShape:
        actor, f = job
        vol, m1, boxes, extents = 0.0, np.zeros(3), {}, {}
        for p, seq in dict(actor.parts).items():
            fast = _fast_part(seq, f, units)
            if fast is None:
                v, faces = _part_arrays(seq, f)
                pv, pm, boxes[p] = _moments_and_box(v, faces)
                extents[p] = ground_extents(v, units=units)
            else:
                pv, pm, boxes[p], extents[p] = fast
            vol, m1 = vol + pv, m1 + pm
        if not vol > 0:
            name = str(getattr(actor, "name", ""))
            raise MeshError(f"actor {name!r} frame {f}: its meshes enclose no volume "
                            f"({vol:g} m^3); check that the faces point outwards")
        return FrameShape(frame=int(f), root=m1 / vol, volume=vol, boxes=boxes,
                          extents=extents)

    distinct = {key: list(dict.fromkeys(int(f) for f in np.asarray(frames).reshape(-1)))
                for key, (_, frames) in wanted.items()}
    jobs = [(wanted[key][0], f) for key, fl in distinct.items() for f in fl]
    done = iter(forked_map(one, jobs, workers))
    return {key: {f: next(done) for f in fl} for key, fl in distinct.items()}


class _LazyRuns(Mapping):
    """``{part: (n, 4) int32 runs}`` of one frame, each part voxelised on first use."""

    def __init__(self, of: dict, f: int):
        self._of, self._f, self._memo = of, f, {}

    def __getitem__(self, part):
        if part not in self._memo:
            if part not in self._of:
                raise KeyError(part)
            self._memo[part] = runs_of(self._of[part](self._f), is_sorted=True)
        return self._memo[part]

    def __contains__(self, part) -> bool:
        return part in self._of

    def __iter__(self):
        return iter(self._of)

    def __len__(self) -> int:
        return len(self._of)


class _ActorFrames(Mapping):
    """``{source frame: FrameVoxels}`` of one actor's stored frames, voxelised on demand."""

    def __init__(self, actor, shapes: dict, pitch: float):
        name = str(getattr(actor, "name", ""))
        self._of = {p: _part_voxelizer(s, float(pitch), f"actor {name}/{p}")
                    for p, s in dict(actor.parts).items()}
        self._shapes, self._pitch, self._memo = shapes, float(pitch), {}

    def __getitem__(self, f):
        f = int(f)
        if f not in self._memo:
            self._memo[f] = FrameVoxels(frame=f, root=self._shapes[f].root,
                                        runs=_LazyRuns(self._of, f), pitch=self._pitch)
        return self._memo[f]

    def __contains__(self, f) -> bool:
        return int(f) in self._shapes

    def __iter__(self):
        return iter(self._shapes)

    def __len__(self) -> int:
        return len(self._shapes)


class FrameStore(Mapping):
    """An edit's transitional frames: ``store[actor][source frame]`` is a `FrameVoxels` whose
    parts are voxelised on first use; `shape` / `root` / `box` come from one load of each mesh.

    Parameters
    ----------
    actors : dict[str, Actor]
    shapes : dict[str, dict[int, FrameShape]]
        Per actor, the stored frames (`frame_shapes`, or a cache of them).
    pitch : float
        Voxel edge of the voxels made on demand, metres.
    """

    def __init__(self, actors: dict, shapes: dict, pitch: float):
        self.shapes = {a: dict(s) for a, s in shapes.items()}
        self.pitch = float(pitch)
        self._frames = {a: _ActorFrames(actors[a], self.shapes[a], pitch) for a in self.shapes}

    @classmethod
    def load(cls, actors: dict, needed: dict, *, pitch: float,
             workers: int | None = None) -> "FrameStore":
        """The store of the source frames ``needed[actor]`` (any iterable of ints)."""
        return cls(actors, frame_shapes_of({a: (actors[a], fr) for a, fr in needed.items()},
                                           workers=workers), pitch)

    def __getitem__(self, actor: str) -> Mapping:
        return self._frames[actor]

    def __iter__(self):
        return iter(self._frames)

    def __len__(self) -> int:
        return len(self._frames)

    def voxelised(self) -> dict:
        """``{actor: {frame: {part: runs}}}`` of every part voxelised so far (for `adopt`)."""
        return {a: {f: dict(fv.runs._memo) for f, fv in fr._memo.items() if fv.runs._memo}
                for a, fr in self._frames.items()}

    def adopt(self, made: dict) -> None:
        """Take voxel runs made elsewhere (`voxelised` of a forked copy of this store)."""
        for a, frames in made.items():
            for f, runs in frames.items():
                self._frames[a][f].runs._memo.update(runs)

    def root(self, actor: str, frame: int) -> np.ndarray:
        """(3,) float metres, the frame's root (`FrameShape.root`)."""
        return self.shapes[actor][int(frame)].root

    def box(self, actor: str, frame: int, part: str | None) -> np.ndarray | None:
        """(2, 3) float ``[min, max]`` metres of `part`'s vertices (None: every part), or None
        for a frame not stored."""
        s = self.shapes.get(actor, {}).get(int(frame))
        if s is None:
            return None
        if part is None:
            b = np.stack(list(s.boxes.values()))
            return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])
        return s.boxes.get(part)

    def extents(self, actor: str, frame: int, part: str | None) -> np.ndarray | None:
        """(N_DIRECTIONS,) float metres, `ground_extents` of `part`'s vertices (None: every
        part), or None when not known."""
        s = self.shapes.get(actor, {}).get(int(frame))
        if s is None or s.extents is None:
            return None
        if part is None:
            return np.max(np.stack(list(s.extents.values())), axis=0)
        return s.extents.get(part)
