"""Labelled boundary of an MHV (METHOD.md section 3, paper Fig. 4).

The boundary of ``V`` is the set of voxels of ``V`` with at least one of their 6 face
neighbours outside ``V``. With a time tolerance ``e_t`` each boundary voxel is labelled

- *start* (bit 1) if ``t_start <= e_t``,
- *end* (bit 2) if ``t_end >= T_end - e_t``,
- *lateral* (bit 4) if neither;

start and end together (3) mark a part that did not move. The boundary is also a triangle mesh:
every exposed voxel face becomes two triangles with outward normals on shared vertices, and each
face carries its voxel's row in the MHV, labels, ``t_start`` and ``t_end`` (``mesh.face_attributes``
and the ``face_*`` arrays), ready for Embree queries (`mhvcsp.geometry.rays`).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .mhv import MHV
from .voxel import voxel_keys

__all__ = [
    "Label", "LabelledSurface", "labelled_surface", "exposed_quads", "exposed_faces", "START",
    "END", "LATERAL", "DIRECTIONS",
]


class Label(enum.Enum):
    """Label of a boundary voxel of an MHV (METHOD.md section 3)."""

    START = "start"
    END = "end"
    LATERAL = "lateral"

    @property
    def bit(self) -> int:
        """Bit flag of the label in `LabelledSurface` label arrays (start 1, end 2, lateral 4)."""
        return _BITS[self]


_BITS = {Label.START: 1, Label.END: 2, Label.LATERAL: 4}


START, END, LATERAL = Label.START.bit, Label.END.bit, Label.LATERAL.bit

DIRECTIONS = np.array(
    [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], dtype=np.int64)
"""The 6 face directions; bit ``d`` of `LabelledSurface.exposed` is direction ``d``."""

# corners of the face in direction d, counter-clockwise seen from outside (outward normal)
_QUADS = np.array([
    [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
    [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
    [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
    [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
    [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
    [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
], dtype=np.int64)


_DENSE_CELLS = 1 << 27   # up to this many bounding-box cells, neighbours are looked up densely


def _member(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    pos = np.searchsorted(sorted_keys, keys)
    pos = np.minimum(pos, len(sorted_keys) - 1)
    return sorted_keys[pos] == keys


def _membership(mhv: MHV):
    """``(lo, ext, member)``: `mhv`'s bounding box padded by one voxel and a function from
    `voxel_keys` in that box to "is the voxel in V" (dense lookup when the box is small)."""
    lo = mhv.bounds[0] - 1
    ext = mhv.bounds[1] - lo + 2
    keys = voxel_keys(mhv.ijk, lo, ext)               # sorted, since ijk is
    if int(np.prod(ext)) <= _DENSE_CELLS:
        occupied = np.zeros(int(np.prod(ext)), dtype=bool)
        occupied[keys] = True
        return lo, ext, occupied.__getitem__
    return lo, ext, lambda q: _member(keys, q)


_GROUPS: list = []


def _corner_groups() -> np.ndarray:
    """(256, 8) int: for each occupancy pattern of the 8 voxels around a grid corner (bit
    ``cell``, ``cell = 4 dx + 2 dy + dz``) and each cell, the smallest cell of its 6-connected
    group within the block."""
    if not _GROUPS:
        table = np.zeros((256, 8), dtype=np.int64)
        for pattern in range(256):
            for cell in range(8):
                seen, todo = {cell}, [cell]
                while todo:
                    c = todo.pop()
                    for bit in (1, 2, 4):
                        n = c ^ bit
                        if (pattern >> n) & 1 and n not in seen:
                            seen.add(n)
                            todo.append(n)
                table[pattern, cell] = min(seen)
        _GROUPS.append(table)
    return _GROUPS[0]


@dataclass(frozen=True, eq=False)
class LabelledSurface:
    """The labelled boundary of one MHV.

    Attributes
    ----------
    mhv : MHV
        The volume (possibly placed).
    frames_tol : int
        ``e_t`` used for the labels.
    index : (m,) int64
        Rows of ``mhv.ijk`` that are boundary voxels, ascending.
    labels : (m,) uint8
        Label bits per boundary voxel (start 1, end 2, lateral 4).
    exposed : (m,) uint8
        Bit ``d`` set when the face in `DIRECTIONS` ``[d]`` is exposed.
    """

    mhv: MHV
    frames_tol: int
    index: np.ndarray
    labels: np.ndarray
    exposed: np.ndarray

    def __len__(self) -> int:
        return int(len(self.index))

    @property
    def pitch(self) -> float:
        return self.mhv.pitch

    @property
    def ijk(self) -> np.ndarray:
        """(m, 3) int32: indices of the boundary voxels."""
        return self.mhv.ijk[self.index]

    def has(self, label: Label) -> np.ndarray:
        """(m,) bool: boundary voxels carrying `label`."""
        return (self.labels & np.uint8(label.bit)) != 0

    def counts(self) -> dict[Label, int]:
        """Number of boundary voxels per label (a start+end voxel counts for both)."""
        return {label: int(self.has(label).sum()) for label in Label}

    @property
    def n_faces_exposed(self) -> int:
        """Number of exposed voxel faces (the mesh has twice as many triangles)."""
        return int(np.unpackbits(self.exposed[:, None], axis=1).sum())

    @property
    def area(self) -> float:
        """Boundary area, square metres: exposed faces times ``p^2``."""
        return self.n_faces_exposed * self.pitch ** 2

    @cached_property
    def _faces(self):
        bits = np.unpackbits(self.exposed[:, None], axis=1, bitorder="little")[:, :6]
        vox, d = np.nonzero(bits)                      # voxel-major, then direction
        base = self.mhv.ijk[self.index[vox]].astype(np.int64)
        corners = base[:, None, :] + _QUADS[d]         # (q, 4, 3) integer grid corners
        flat = corners.reshape(-1, 3)
        if len(flat):
            # one vertex per corner and per 6-connected group of V's voxels around it, so
            # that voxels touching only along an edge or at a corner do not share it
            lo, ext, member = _membership(self.mhv)    # corners lie inside its padded box
            strides = np.array([ext[1] * ext[2], ext[2], 1], dtype=np.int64)
            ckeys = voxel_keys(flat, lo, ext)
            uniq, inverse = np.unique(ckeys, return_inverse=True)
            inverse = inverse.reshape(-1)
            first = np.zeros(len(uniq), dtype=np.int64)
            first[inverse[::-1]] = np.arange(len(flat))[::-1]
            ucorner = flat[first]
            pattern = np.zeros(len(uniq), dtype=np.int64)
            for cell in range(8):
                off = np.array([(cell >> 2) & 1, (cell >> 1) & 1, cell & 1]) - 1
                pattern |= member(uniq + int(off @ strides)).astype(np.int64) << cell
            o = _QUADS[d].reshape(-1, 3)                   # corner offset within its voxel
            cell = (1 - o[:, 0]) * 4 + (1 - o[:, 1]) * 2 + (1 - o[:, 2])
            group = _corner_groups()[pattern[inverse], cell]
            vkeys = inverse * 8 + group
            uv, vinv = np.unique(vkeys, return_inverse=True)
            verts = ucorner[uv // 8]
            inverse = vinv.reshape(-1)
        else:
            inverse = np.zeros(0, dtype=np.int64)
            verts = np.zeros((0, 3), dtype=np.int64)
        quad = inverse.reshape(-1, 4)
        tri = np.stack([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
        row = np.repeat(self.index[vox], 2)
        return verts, tri, row, np.repeat(vox, 2)

    def quads_of(self, keep: np.ndarray):
        """The mesh's triangles of the boundary voxels ``keep (m,) bool`` without building the
        whole mesh: ``(vertices (4q, 3) float metres, triangles (2q, 3) int64, face (2q,)
        int64)``, `face` the index of each triangle in `triangles` (same order). One vertex per
        position (`vertices` splits some where voxels touch only along an edge; ray queries do
        not mind), so the same points and triangles."""
        sel = np.flatnonzero(keep)
        verts, tri, bits, vox, d = exposed_quads(self.mhv.ijk[self.index[sel]], self.exposed[sel],
                                                 self.pitch)
        # the face's rank: exposed faces of the voxels before it, then its direction's rank
        count = np.unpackbits(self.exposed[:, None], axis=1).sum(axis=1).astype(np.int64)
        before = np.cumsum(count) - count
        b64 = bits.astype(np.int64)
        lower = np.cumsum(b64, axis=1) - b64           # exposed directions below d, per voxel
        rank = before[sel[vox]] + lower[vox, d]
        face = np.stack([2 * rank, 2 * rank + 1], axis=1).reshape(-1)
        return verts, tri, face

    @property
    def face_voxel(self) -> np.ndarray:
        """(F,) int64: per triangle, the row of its voxel in ``mhv.ijk``."""
        return self._faces[2]

    @property
    def face_boundary(self) -> np.ndarray:
        """(F,) int64: per triangle, the position of its voxel in `index`/`labels`."""
        return self._faces[3]

    @property
    def face_labels(self) -> np.ndarray:
        """(F,) uint8: label bits of each triangle's voxel."""
        return self.labels[self._faces[3]]

    @property
    def vertices(self) -> np.ndarray:
        """(v, 3) float, metres: mesh vertices (grid corners), without building a Trimesh."""
        return self._faces[0].astype(np.float64) * self.pitch

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3) int64: mesh triangles into `vertices`, two per exposed face."""
        return self._faces[1]

    @cached_property
    def mesh(self):
        """The boundary as a `trimesh.Trimesh` (metres), closed, outward normals.

        ``mesh.face_attributes`` holds ``voxel`` (row in ``mhv.ijk``), ``labels``, ``t_start``
        and ``t_end`` per triangle. Vertices are shared between the faces of voxels that are
        6-connected around the vertex, and split where voxels touch only along an edge or at a
        corner, so every edge has exactly two faces (watertight in trimesh's sense) except in
        the rare case where two voxels touching along an edge are also connected around both
        of its ends; such an edge keeps four faces, which ray queries do not mind.
        """
        import trimesh

        verts, tri, row, _ = self._faces
        attrs = {
            "voxel": row,
            "labels": self.labels[self._faces[3]],
            "t_start": self.mhv.t_start[row],
            "t_end": self.mhv.t_end[row],
        }
        return trimesh.Trimesh(vertices=verts.astype(np.float64) * self.pitch, faces=tri,
                               face_attributes=attrs, process=False, validate=False)


def exposed_quads(ijk: np.ndarray, exposed: np.ndarray, pitch: float):
    """The triangles of the exposed faces of voxels ``ijk (q, 3)`` (``exposed (q,) uint8``, bit
    ``d``: face towards ``DIRECTIONS[d]``), voxel by voxel, then by direction (the order of
    `LabelledSurface.quads_of`): ``(vertices (v, 3) float metres, triangles (2f, 3) int64,
    bits (q, 6) uint8, vox (f,), d (f,))``, ``vox, d`` the voxel row and direction of each face.
    One vertex per position."""
    bits = np.unpackbits(exposed[:, None], axis=1, bitorder="little")[:, :6]
    vox, d = np.nonzero(bits)                          # voxel-major, then direction, as _faces
    corners = np.asarray(ijk)[vox].astype(np.int64)[:, None, :] + _QUADS[d]
    flat = corners.reshape(-1, 3)
    if len(flat):                                      # one vertex per position
        lo = flat.min(axis=0)
        ext = flat.max(axis=0) - lo + 1
        uniq, inverse = np.unique(voxel_keys(flat, lo, ext), return_inverse=True)
        first = np.zeros(len(uniq), dtype=np.int64)
        first[inverse.reshape(-1)[::-1]] = np.arange(len(flat))[::-1]
        flat = flat[first]
        inverse = inverse.reshape(-1)
    else:
        inverse = np.zeros(0, dtype=np.int64)
    verts = flat.astype(np.float64) * pitch
    quad = inverse.reshape(-1, 4)
    tri = np.stack([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    return verts, tri, bits, vox, d


def exposed_faces(mhv: MHV, rows: np.ndarray) -> np.ndarray:
    """``(r,) uint8``: the exposed faces of the voxels ``rows`` of `mhv` as in
    `labelled_surface` (bit ``d``: its neighbour towards ``DIRECTIONS[d]`` is not in `mhv`),
    without the rest of the surface: a few rows cost a search each, not the whole box."""
    rows = np.asarray(rows, dtype=np.int64)
    exposed = np.zeros(len(rows), dtype=np.uint8)
    if len(rows) == 0:
        return exposed
    lo = mhv.bounds[0] - 1
    ext = mhv.bounds[1] - lo + 2
    # every neighbour lies within one layer of the rows' i range: the keys of that slab of
    # the sorted voxels only (the same membership, fewer keys)
    i = mhv.ijk[:, 0]
    a, b = np.searchsorted(i, [int(i[rows].min()) - 1, int(i[rows].max()) + 2])
    keys = voxel_keys(mhv.ijk[a:b], lo, ext)          # sorted, since ijk is
    strides = np.array([ext[1] * ext[2], ext[2], 1], dtype=np.int64)
    own = keys[rows - a]
    for d, direction in enumerate(DIRECTIONS):
        inside = _member(keys, own + int(direction @ strides))
        exposed |= (~inside).view(np.uint8) << np.uint8(d)
    return exposed


def labelled_surface(mhv: MHV, *, frames_tol: int = 0) -> LabelledSurface:
    """Boundary voxels, labels and exposed faces of `mhv` with time tolerance ``e_t``.

    Parameters
    ----------
    mhv : MHV
    frames_tol : int
        ``e_t >= 0`` frames.
    """
    if not isinstance(mhv, MHV):
        raise TypeError(f"labelled_surface needs an MHV, got {type(mhv).__name__}")
    if isinstance(frames_tol, bool) or int(frames_tol) != frames_tol or frames_tol < 0:
        raise ValueError(f"frames_tol (e_t) must be a whole number >= 0, got {frames_tol!r}")
    e = int(frames_tol)
    n = len(mhv)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return LabelledSurface(mhv, e, empty, empty.astype(np.uint8), empty.astype(np.uint8))
    lo, ext, member = _membership(mhv)               # one empty layer on every side
    keys = voxel_keys(mhv.ijk, lo, ext)
    strides = np.array([ext[1] * ext[2], ext[2], 1], dtype=np.int64)
    exposed = np.zeros(n, dtype=np.uint8)
    for d, direction in enumerate(DIRECTIONS):
        inside = member(keys + int(direction @ strides))
        exposed |= (~inside).view(np.uint8) << np.uint8(d)
    index = np.flatnonzero(exposed)
    ts, te = mhv.t_start[index], mhv.t_end[index]
    start = ts <= e
    end = te >= mhv.T_end - e
    labels = (start * START | end * END | (~start & ~end) * LATERAL).astype(np.uint8)
    return LabelledSurface(mhv, e, index.astype(np.int64), labels, exposed[index])
