"""Embree ray queries on labelled surfaces (METHOD.md sections 3 and 5).

- `RayScene`: an Embree (embreex) scene of one triangle mesh with first-hit queries.
- `cone_directions` / `cone_meets`: does a visual cone meet a target surface, optionally not
  hidden behind the viewer's own surface? The rays are dense enough that no voxel whose centre
  lies inside the cone within the range can be missed.
- `free_depths`: a viewer's cone rays cast once against its own surface (occlusion).
- `labelled_contact` / `labelled_contact_rays`: with which label pairs two placed labelled
  surfaces touch, counted per ``(label_A, label_B)``.
- `surface_contact`: the contact points, gaps and penetration depths of two placed labelled
  surfaces, by rays along the faces' normals both ways; `mesh_contact`: the same question on
  two frame meshes (is a voxel-level contact real?).

Embree works in float32; coordinates are taken relative to a local origin (the ray apex or the
mesh's corner), so that precision is that of the scene's size, not of its distance from the
world origin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..tolerances import Tolerances
from ..volumes.mhv import MHV
from ..volumes.surface import (DIRECTIONS, Label, LabelledSurface, exposed_faces,
                               exposed_quads)
from ..volumes.voxel import voxel_keys

__all__ = [
    "RayScene", "cone_spacing", "cone_basis", "cone_rings", "cone_directions", "cone_meets",
    "cone_hits", "FreeDepths", "free_depths", "SurfaceContact", "surface_contact",
    "mesh_contact",
    "labelled_contact", "labelled_contact_rays", "DEFAULT_CLEARANCE",
]

DEFAULT_CLEARANCE = 0.15
"""Metres: the viewer's own surface closer than this to the eye never occludes (the eye sits
inside the own head volume, so every ray would otherwise start blocked)."""


class RayScene:
    """An Embree scene of one triangle mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, LabelledSurface or (vertices (v, 3) float, faces (f, 3) int)
        Metres. A `LabelledSurface` is used without building its Trimesh.
    """

    def __init__(self, mesh, *, keep: np.ndarray | None = None, ids: np.ndarray | None = None,
                 bounds: np.ndarray | None = None) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        vertices, faces = _arrays(mesh)
        if bounds is not None:     # of a larger mesh `mesh` was cut from, with `ids` its faces
            self.bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        else:
            self.bounds = (np.stack([vertices.min(axis=0), vertices.max(axis=0)])
                           if len(vertices) else np.zeros((2, 3)))
        self._ids = None if ids is None else np.asarray(ids, dtype=np.int64)
        if keep is not None:
            self._ids = np.flatnonzero(keep) if np.asarray(keep).dtype == bool else \
                np.asarray(keep, dtype=np.int64)
            used, faces = np.unique(faces[self._ids], return_inverse=True)
            vertices, faces = vertices[used], faces.reshape(-1, 3)
        self.n_faces = len(faces)
        self.balls: tuple[np.ndarray, float] | None = None   # set by `_cone_scene`
        self.origin = vertices.min(axis=0) if len(vertices) else np.zeros(3)
        self._scene = rtcore_scene.EmbreeScene()
        if self.n_faces:
            # embreex copies about 2 us per vertex and per triangle: cull what rays cannot reach
            TriangleMesh(self._scene, (vertices - self.origin).astype(np.float32),
                         faces.astype(np.int32))

    def first_hit(self, origins: np.ndarray, directions: np.ndarray,
                  max_distance: float | np.ndarray | None = None):
        """First intersection of each ray.

        Parameters
        ----------
        origins : (n, 3) float, metres
        directions : (n, 3) float, unit
        max_distance : float or (n,) float, metres, optional

        Returns
        -------
        face : (n,) int64
            Index of the triangle hit first, -1 for a miss.
        distance : (n,) float64
            Distance to the hit, metres; ``inf`` for a miss.
        """
        origins = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        directions = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        origins, directions = np.broadcast_arrays(origins, directions)
        n = len(origins)
        if n == 0 or self.n_faces == 0:
            return np.full(n, -1, dtype=np.int64), np.full(n, np.inf)
        o = np.ascontiguousarray(origins - self.origin, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        kwargs = {}
        if max_distance is not None:
            kwargs["dists"] = np.array(
                np.broadcast_to(np.asarray(max_distance, dtype=np.float32), (n,)))
        res = self._scene.run(o, d, output=1, **kwargs)
        face = res["primID"].astype(np.int64)
        hit = res["geomID"] >= 0
        if self._ids is not None:
            face[hit] = self._ids[face[hit]]
        face[~hit] = -1
        dist = np.where(hit, res["tfar"].astype(np.float64), np.inf)
        return face, dist


def _arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, tuple):
        vertices, faces = mesh
    elif isinstance(mesh, LabelledSurface):
        vertices, faces = mesh.vertices, mesh.triangles
    else:
        vertices, faces = mesh.vertices, mesh.faces
    return (np.asarray(vertices, dtype=np.float64).reshape(-1, 3),
            np.asarray(faces, dtype=np.int64).reshape(-1, 3))


def _cone_scene(mesh_or_scene, apex: np.ndarray, axis: np.ndarray, half_angle: float,
                reach: float | None) -> RayScene:
    """A scene of the triangles a ray of the cone can reach (all of a prebuilt `RayScene`).

    Conservative: every triangle lies in a ball (its voxel's for a `LabelledSurface`, else
    around its centroid) and is kept when that ball meets the cone (and lies within `reach`).
    """
    if isinstance(mesh_or_scene, RayScene):
        return mesh_or_scene
    if isinstance(mesh_or_scene, MHV):
        return _own_cone_scene(mesh_or_scene, apex, axis, half_angle, reach)
    if isinstance(mesh_or_scene, LabelledSurface) and "_faces" not in mesh_or_scene.__dict__:
        return _surface_cone_scene(mesh_or_scene, apex, axis, half_angle, reach)
    vertices, faces = _arrays(mesh_or_scene)
    if len(faces) == 0:
        return RayScene((vertices, faces))
    if isinstance(mesh_or_scene, LabelledSurface):
        # per boundary voxel: its faces lie in the ball of radius sqrt(3) p / 2 around its centre
        centre = (mesh_or_scene.ijk + 0.5) * mesh_or_scene.pitch
        radius = math.sqrt(3.0) / 2.0 * mesh_or_scene.pitch
    else:
        tri = vertices[faces]
        centre = tri.mean(axis=1)
        radius = np.sqrt(((tri - centre[:, None, :]) ** 2).sum(axis=2).max(axis=1))
    keep = _cone_keep(centre, radius, apex, axis, half_angle, reach)
    if isinstance(mesh_or_scene, LabelledSurface):
        scene = RayScene((vertices, faces), keep=keep[mesh_or_scene.face_boundary])
        scene.balls = (centre[keep], radius)
        return scene
    return RayScene((vertices, faces), keep=keep)


def _cone_keep(centre: np.ndarray, radius, apex: np.ndarray, axis: np.ndarray,
               half_angle: float, reach: float | None) -> np.ndarray:
    """Balls ``(centre (n, 3), radius)`` that meet the cone (and lie within `reach`)."""
    v = centre - apex
    d = np.sqrt((v * v).sum(axis=1))
    safe = np.where(d > 0, d, 1.0)
    dot = v[:, 0] * axis[0] + v[:, 1] * axis[1] + v[:, 2] * axis[2]   # no BLAS threads
    angle = np.arccos(np.clip(dot / safe, -1.0, 1.0))
    slack = np.arcsin(np.clip(radius / safe, 0.0, 1.0))
    keep = (d <= radius) | (angle <= math.radians(half_angle) + slack + 1e-9)
    if reach is not None:
        keep &= d - radius <= reach
    return keep


def _surface_cone_scene(surface: LabelledSurface, apex: np.ndarray, axis: np.ndarray,
                        half_angle: float, reach: float | None) -> RayScene:
    """`_cone_scene` of a labelled surface whose mesh is not built: the triangles of the kept
    voxels only (`LabelledSurface.quads_of`), the same triangles in the same order, face
    indices and bounds of the whole mesh, so every query answers as on the whole mesh."""
    if len(surface) == 0:
        return RayScene((np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    ijk = surface.ijk
    bounds = np.stack([ijk.min(axis=0).astype(np.int64).astype(np.float64) * surface.pitch,
                       (ijk.max(axis=0).astype(np.int64) + 1).astype(np.float64) * surface.pitch])
    centre = (ijk + 0.5) * surface.pitch
    radius = math.sqrt(3.0) / 2.0 * surface.pitch
    keep = _cone_keep(centre, radius, apex, axis, half_angle, reach)
    vertices, faces, ids = surface.quads_of(keep)
    scene = RayScene((vertices, faces), ids=ids, bounds=bounds)
    scene.balls = (centre[keep], radius)
    return scene


def _own_cone_scene(mhv: MHV, apex: np.ndarray, axis: np.ndarray, half_angle: float,
                    reach: float | None) -> RayScene:
    """`_surface_cone_scene` of ``labelled_surface(mhv)`` without building that surface: the
    same triangles in the same order, balls and bounds (its face indices are the scene's own).

    A ball ``(c, r)`` that `_cone_keep` keeps has ``(c - apex) . axis >= |c - apex| cos(half) -
    2 r`` (its angle from the axis is at most ``half + asin(r / |c - apex|)``, below 180
    degrees), a test of products and one square root (`_near_cone`, by blocks of rows first):
    only the voxels that pass it get `_cone_keep`'s exact test, and only those it keeps have
    their exposed faces looked up (`exposed_faces`).
    """
    ijk = mhv.ijk
    if len(ijk) == 0:
        return RayScene((np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    p = mhv.pitch
    radius = math.sqrt(3.0) / 2.0 * p
    rows = np.arange(len(ijk))
    if half_angle < 89.0:
        rows = _near_cone(mhv, apex, axis, math.cos(math.radians(half_angle)), radius, reach)
    centre = (ijk[rows] + 0.5) * p
    keep = _cone_keep(centre, radius, apex, axis, half_angle, reach)
    rows, centre = rows[keep], centre[keep]
    exposed = exposed_faces(mhv, rows)
    out = exposed != 0
    rows, exposed, centre = rows[out], exposed[out], centre[out]
    vertices, faces, _, _, _ = exposed_quads(ijk[rows], exposed, p)
    box = mhv.bounds                     # the surface's: the extreme voxels are exposed
    bounds = np.stack([box[0].astype(np.float64) * p, (box[1] + 1).astype(np.float64) * p])
    scene = RayScene((vertices, faces), bounds=bounds)
    scene.balls = (centre, radius)
    return scene


def _near_cone(mhv: MHV, apex: np.ndarray, axis: np.ndarray, cos_half: float, radius: float,
               reach: float | None) -> np.ndarray:
    """The rows of `mhv`'s voxels whose centre ``c`` (metres) has ``(c - apex) . axis >= |c -
    apex| cos_half - 2 radius`` or lies within `radius` of the apex (and within ``reach +
    radius``), with 1e-6 m to spare: `_own_cone_scene`'s bound (``cos_half >= 0``).

    Its voxels are sorted (``i, j, k``), so the first and last of every `_BLOCK` rows bound
    the block's box (the whole box's ``j`` or ``k`` range where ``i`` or ``i, j`` change
    within it); a block whose ball about that box cannot pass (the ball's nearest distance
    and largest dot product, 1e-9 m to spare) is passed over, and the voxels of the others
    get the exact test."""
    ijk, p = mhv.ijk, mhv.pitch
    n = len(ijk)
    first = np.arange(0, n, _BLOCK)
    a = ijk[first].astype(np.int64)
    b = ijk[np.minimum(first + _BLOCK, n) - 1].astype(np.int64)
    same_i = a[:, 0] == b[:, 0]
    same_ij = same_i & (a[:, 1] == b[:, 1])
    box = mhv.bounds
    lo = [a[:, 0], np.where(same_i, a[:, 1], box[0, 1]), np.where(same_ij, a[:, 2], box[0, 2])]
    hi = [b[:, 0], np.where(same_i, b[:, 1], box[1, 1]), np.where(same_ij, b[:, 2], box[1, 2])]
    c = [(lo[i] + hi[i] + 1) * (0.5 * p) - apex[i] for i in range(3)]
    e = [(hi[i] - lo[i]) * (0.5 * p) for i in range(3)]
    rho = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    near = np.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) - rho
    dot = c[0] * axis[0] + c[1] * axis[1] + c[2] * axis[2] + rho
    slack = 1e-6 + 1e-9
    maybe = (near <= radius + slack) | (dot >= near * cos_half - 2.0 * radius - slack)
    if reach is not None:
        maybe &= near - radius <= reach + slack
    rows = (first[maybe][:, None] + np.arange(_BLOCK)).reshape(-1)
    rows = rows[rows < n]
    v = []
    for i in range(3):
        x = ijk[rows, i] + 0.5
        x *= p
        x -= apex[i]
        v.append(x)
    d = v[0] * v[0]
    d += v[1] * v[1]
    d += v[2] * v[2]
    np.sqrt(d, out=d)
    dot = v[0] * axis[0]
    dot += v[1] * axis[1]
    dot += v[2] * axis[2]
    bound = d * cos_half
    bound -= 2.0 * radius
    bound -= 1e-6
    keep = dot >= bound
    keep |= d <= radius + 1e-6
    if reach is not None:
        d -= radius
        keep &= d <= reach + 1e-6
    return rows[keep]


_BLOCK = 16


def cone_spacing(pitch: float, distance: float) -> float:
    """Ray spacing (radians) that cannot miss a voxel of edge `pitch` within `distance`.

    A voxel whose centre is at distance ``d <= R`` holds a ball of radius ``p / 2``, which
    every ray within ``alpha = asin(p / (2 R))`` of the centre direction crosses. Rings of rays
    ``delta`` apart in polar angle, with ``ceil(2 pi sin(theta + delta / 2) / delta)`` rays each,
    leave no direction farther than ``2 asin(delta / (2 sqrt 2))`` from a ray (haversine bound),
    so ``delta = 2 sqrt(2) sin(alpha / 2)`` (about ``sqrt(2) asin(p / (2 R))``) suffices.
    """
    if not pitch > 0 or not distance > 0:
        raise ValueError(f"cone spacing needs pitch > 0 and distance > 0, got {pitch}, {distance}")
    alpha = math.asin(min(1.0, pitch / (2.0 * distance)))
    return 2.0 * math.sqrt(2.0) * math.sin(alpha / 2.0)


def cone_basis(axis: np.ndarray) -> np.ndarray:
    """``(3, 3)``: the unit `axis` and the two unit vectors ``u, v`` across it of
    `cone_directions` (rows ``axis, u, v``, right-handed)."""
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return np.stack([axis, u, np.cross(axis, u)])


def cone_rings(half_angle: float, spacing: float) -> tuple[float, np.ndarray]:
    """``(delta, m)``: the polar step (radians) and the ray count of every ring ``(K + 1,)``
    of `cone_directions` (ring 0 is the axis)."""
    h = math.radians(float(half_angle))
    K = max(1, math.ceil(h / spacing))
    delta = h / K
    theta = np.minimum(np.arange(1, K + 1) * delta + delta / 2, math.pi / 2)
    m = np.ones(K + 1, dtype=np.int64)
    m[1:] = np.maximum(3, np.ceil(2.0 * math.pi * np.sin(theta) / delta))
    return delta, m


def cone_directions(axis: np.ndarray, half_angle: float, spacing: float,
                    basis: np.ndarray | None = None) -> np.ndarray:
    """Unit ray directions ``(n, 3)`` filling a cone, deterministic.

    The axis, then rings at polar angles ``k * half_angle / K`` (the last on the cone's
    boundary), ``K = ceil(half_angle / spacing)``; ring ``k`` has
    ``ceil(2 pi sin(theta_k + delta / 2) / delta)`` evenly spaced rays, ray ``j`` at azimuth
    ``(j + (k mod 2) / 2) 2 pi / m_k`` about `cone_basis`. `half_angle` in degrees,
    `spacing` in radians (`cone_spacing`).
    """
    delta, m = cone_rings(half_angle, spacing)
    return _ring_directions(cone_basis(axis) if basis is None else basis, delta, m)


def _ring_directions(basis: np.ndarray, delta: float, m: np.ndarray,
                     rays: np.ndarray | None = None) -> np.ndarray:
    """The directions of all rays, or of the ray indices `rays` only (the same values)."""
    axis, u, v = basis
    if rays is None:
        k = np.repeat(np.arange(len(m)), m)
        j = np.arange(len(k)) - np.repeat(np.cumsum(m) - m, m)
    else:
        start = np.append(0, np.cumsum(m))
        k = np.searchsorted(start, rays, side="right") - 1
        j = rays - start[k]
    # per ring: ``theta_k = k delta``, its sine and cosine, the azimuth step and offset (the
    # same values as computed per ray)
    ring = np.arange(len(m))
    theta = ring * delta
    ct, st = np.cos(theta)[k], np.sin(theta)[k]
    psi = (j + (0.5 * (ring % 2))[k]) * (2.0 * math.pi / m)[k]
    cp, sp = st * np.cos(psi), st * np.sin(psi)
    out = np.empty((len(k), 3))
    for a in range(3):
        out[:, a] = ct * axis[a] + cp * u[a] + sp * v[a]
    return out


@dataclass(frozen=True)
class FreeDepths:
    """How far a viewer sees along each ray of its cone before its own surface.

    The rays are `cone_directions` of ``(axis, half_angle, spacing)`` in the frame ``basis``
    ``(3, 3)`` (rows ``axis, u, v``), numbered ring by ring: ring ``k`` holds the rays
    ``start[k]:start[k + 1]``. ``free (n,) float64`` metres from the apex: the first crossing of
    the own surface beyond `clearance`, ``inf`` where there is none. A direction belongs to the
    ray nearest to it on the ring grid (`bins`): ring ``round(theta / delta)``, ray
    ``round(psi m_k / 2 pi - (k mod 2) / 2) mod m_k``.
    """

    apex: np.ndarray
    basis: np.ndarray
    delta: float
    start: np.ndarray
    free: np.ndarray
    clearance: float

    @property
    def m(self) -> np.ndarray:
        return np.diff(self.start)

    @property
    def nbytes(self) -> int:
        return int(self.free.nbytes + self.start.nbytes)

    def directions(self) -> np.ndarray:
        """The unit ray directions ``(n, 3)``, in the table's frame."""
        return _ring_directions(self.basis, self.delta, self.m)

    def bins(self, v: np.ndarray, basis: np.ndarray | None = None) -> np.ndarray:
        """Ray index ``(n,) int64`` of each vector ``v (n, 3)`` from the apex, in the frame
        `basis` (default this table's; a placed viewer passes its placed basis)."""
        axis, u, w = self.basis if basis is None else basis
        v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
        # written out (not `v @ u`), the same sums as the search's compiled test
        x = v[:, 0] * u[0] + v[:, 1] * u[1] + v[:, 2] * u[2]
        y = v[:, 0] * w[0] + v[:, 1] * w[1] + v[:, 2] * w[2]
        z = v[:, 0] * axis[0] + v[:, 1] * axis[1] + v[:, 2] * axis[2]
        theta = np.arctan2(np.hypot(x, y), z)
        K = len(self.start) - 2
        k = np.minimum(np.floor(theta / self.delta + 0.5).astype(np.int64), K)
        m = self.start[k + 1] - self.start[k]
        psi = np.arctan2(y, x)
        j = np.floor(psi * m / (2.0 * math.pi) - 0.5 * (k % 2) + 0.5).astype(np.int64) % m
        return self.start[k] + j

    def seen(self, points: np.ndarray, *, apex: np.ndarray | None = None,
             basis: np.ndarray | None = None) -> np.ndarray:
        """``(n,) bool``: each point ``(n, 3)`` metres is nearer than the free depth of its
        ray (the caller checks that it is in the cone)."""
        apex = self.apex if apex is None else np.asarray(apex, dtype=np.float64)
        v = np.asarray(points, dtype=np.float64).reshape(-1, 3) - apex
        d = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
        return d < self.free[self.bins(v, basis)]


def free_depths(apex, axis, own, *, half_angle: float, pitch: float,
                max_range: float | None = None,
                clearance: float = DEFAULT_CLEARANCE) -> FreeDepths:
    """Cast the cone's rays once against the viewer's `own` surface: `FreeDepths`.

    The spacing is `cone_spacing` ``(pitch, R)`` with ``R`` the distance to the farthest
    corner of `own`'s box (at most `max_range`): every own voxel whose centre lies in the cone
    is crossed by a ray, so none is missed as an occluder. `own` is a `LabelledSurface`,
    Trimesh or `RayScene` in the frame of `apex` and `axis`, or an `MHV`: its labelled
    surface's rays cast without building all of it (`_own_cone_scene`, the same table).
    """
    apex = np.asarray(apex, dtype=np.float64).reshape(3)
    basis = cone_basis(axis)
    clearance = float(clearance)
    sc = _cone_scene(own, apex, basis[0], half_angle, max_range)
    R = _farthest_corner(sc.bounds, apex) if sc.n_faces else pitch
    if max_range is not None:
        R = min(R, float(max_range))
    R = max(R, pitch, clearance)
    delta, m = cone_rings(half_angle, cone_spacing(pitch, R))
    start = np.append(0, np.cumsum(m)).astype(np.int64)
    free = np.full(int(start[-1]), np.inf)
    if sc.n_faces and R > clearance:
        rays = _rays_to_cast(sc, apex, basis, delta, start, clearance)
        dirs = _ring_directions(basis, delta, m, rays)
        _, dist = sc.first_hit(apex + clearance * dirs, dirs, R - clearance + pitch)
        if rays is None:
            free = clearance + dist
        else:
            free[rays] = clearance + dist
    return FreeDepths(apex, basis, float(delta), start, free, clearance)


def _rays_to_cast(scene: RayScene, apex: np.ndarray, basis: np.ndarray, delta: float,
                  start: np.ndarray, clearance: float) -> np.ndarray | None:
    """The indices of the rays that can hit a triangle of `scene` (those of a labelled
    surface lie in balls about their voxels, `RayScene.balls`; `conerays.rays_reaching`) beyond
    `clearance`, where the rays start, or None for all. The rest miss: their free depth is
    infinite without a cast. The balls are grown by 1e-5 m and a millionth, far more than
    Embree's float32 rounding."""
    if scene.balls is None:
        return None
    from .conerays import rays_reaching

    centre, radius = scene.balls
    c = centre - apex
    local = np.empty((len(c), 3))
    for a, row in enumerate((basis[1], basis[2], basis[0])):   # no BLAS threads
        local[:, a] = c[:, 0] * row[0] + c[:, 1] * row[1] + c[:, 2] * row[2]
    reach = rays_reaching(local, float(radius) * (1 + 1e-6) + 1e-5, float(clearance) - 1e-5,
                          float(delta), np.ascontiguousarray(start, dtype=np.int64))
    return np.flatnonzero(reach)


def _farthest_corner(bounds: np.ndarray, apex: np.ndarray) -> float:
    corners = np.array([[bounds[i, 0], bounds[j, 1], bounds[k, 2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return float(np.linalg.norm(corners - apex, axis=1).max())


@dataclass(frozen=True)
class ConeHits:
    """Result of a cone query: per ray, the target face hit first (-1) and whether it is seen."""

    directions: np.ndarray
    face: np.ndarray
    distance: np.ndarray
    visible: np.ndarray

    @property
    def any(self) -> bool:
        return bool(self.visible.any())


def cone_hits(apex, axis, target, *, half_angle: float, pitch: float,
              max_range: float | None = None, own=None,
              clearance: float = DEFAULT_CLEARANCE) -> ConeHits:
    """Cast the cone's rays against `target` (and `own`); see `cone_meets`."""
    apex = np.asarray(apex, dtype=np.float64).reshape(3)
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    axis = axis / np.linalg.norm(axis)
    tgt = _cone_scene(target, apex, axis, half_angle, max_range)
    dirs = np.zeros((0, 3))
    if tgt.n_faces == 0:
        z = np.zeros(0)
        return ConeHits(dirs, z.astype(np.int64), z, z.astype(bool))
    R = float(max_range) if max_range is not None else _farthest_corner(tgt.bounds, apex)
    R = max(R, pitch)
    dirs = cone_directions(axis, half_angle, cone_spacing(pitch, R))
    origins = np.broadcast_to(apex, dirs.shape)
    face, dist = tgt.first_hit(origins, dirs, R if max_range is not None else None)
    visible = face >= 0
    if max_range is not None:
        visible &= dist <= max_range
    if own is not None and visible.any():
        sc = _cone_scene(own, apex, axis, half_angle, float(dist[visible].max()))
        idx = np.flatnonzero(visible & (dist > clearance))
        _, od = sc.first_hit(apex + clearance * dirs[idx], dirs[idx], dist[idx] - clearance)
        visible[idx[od + clearance < dist[idx]]] = False
    return ConeHits(dirs, face, dist, visible)


def cone_meets(apex, axis, target, *, half_angle: float, pitch: float,
               max_range: float | None = None, own=None,
               clearance: float = DEFAULT_CLEARANCE) -> bool:
    """Does the visual cone meet the `target` surface (not hidden behind `own`)?

    Parameters
    ----------
    apex : (3,) float, metres
        The eye.
    axis : (3,) float
        The gaze (normalised here).
    target, own : trimesh.Trimesh, LabelledSurface or RayScene
        The other actor's surface and, to test occlusion, the viewer's own surface.
    half_angle : float
        Degrees.
    pitch : float
        Voxel edge, metres: the smallest thing that must not be missed.
    max_range : float, optional
        Metres; default unlimited, and then ``R`` is the distance from the apex to the
        farthest corner of the target's bounding box.
    clearance : float
        Metres around the apex where `own` is ignored (default 0.15 m: the eye is inside the
        head's volume).

    Notes
    -----
    Rays are spaced by `cone_spacing` ``(pitch, R)``: every voxel of edge ``p`` whose centre is
    inside the cone within ``R`` is crossed by a ray. A voxel only partly inside the cone may
    also be hit, so this answers "yes" at least whenever the voxel-centre reference
    (`mhvcsp.constraints.sees_reference`) does, and may say "yes" up to one voxel beyond it.
    With `own`, a ray sees the target when its first target hit comes before any own hit
    beyond the clearance.
    """
    return cone_hits(apex, axis, target, half_angle=half_angle, pitch=pitch,
                     max_range=max_range, own=own, clearance=clearance).any


# ---------------------------------------------------------------------------------------------
# labelled contact
# ---------------------------------------------------------------------------------------------
def _expand_pairs(la: np.ndarray, lb: np.ndarray) -> dict[tuple[Label, Label], int]:
    out: dict[tuple[Label, Label], int] = {}
    for a in Label:
        ha = (la & np.uint8(a.bit)) != 0
        for b in Label:
            count = int(np.count_nonzero(ha & ((lb & np.uint8(b.bit)) != 0)))
            if count:
                out[(a, b)] = count
    return out


def labelled_contact(a: LabelledSurface, b: LabelledSurface, *,
                     tol: Tolerances = Tolerances()) -> dict[tuple[Label, Label], int]:
    """Label pairs with which two placed surfaces touch, counted over voxel pairs.

    A pair is a boundary voxel ``x`` of `a` and a boundary voxel ``y`` of `b` with
    ``y - x`` in the contact neighbourhood ``N`` of `tol`; a voxel with two labels (start and
    end) counts for each. Both surfaces must be on the same grid (B placed with
    `mhvcsp.geometry.placement.place_mhv`). Returns ``{(label_A, label_B): count}`` without zeros.
    """
    if a.pitch != b.pitch:
        raise ValueError(f"surfaces {a.mhv.name!r} and {b.mhv.name!r} have different pitches")
    if len(a) == 0 or len(b) == 0:
        return {}
    offsets = tol.contact_offsets(a.pitch).astype(np.int64)
    r = int(np.abs(offsets).max())
    ia, ib = a.ijk.astype(np.int64), b.ijk.astype(np.int64)
    lo = np.minimum(ia.min(0), ib.min(0)) - r
    ext = np.maximum(ia.max(0), ib.max(0)) + r - lo + 1
    kb = voxel_keys(ib, lo, ext)                      # sorted: b.ijk is lexicographic
    la_all, lb_all = [], []
    for d in offsets:
        keys = voxel_keys(ia + d, lo, ext)
        pos = np.minimum(np.searchsorted(kb, keys), len(kb) - 1)
        hit = kb[pos] == keys
        la_all.append(a.labels[hit])
        lb_all.append(b.labels[pos[hit]])
    return _expand_pairs(np.concatenate(la_all), np.concatenate(lb_all))


def labelled_contact_rays(a: LabelledSurface, b: LabelledSurface, *,
                          distance: float = 0.0) -> dict[tuple[Label, Label], int]:
    """Label pairs found with rays (`surface_contact` within `distance`), a cross-check of
    `labelled_contact`: counts are per exposed face of `a` in contact instead of per voxel
    pair; ``distance = e_c - p`` corresponds to the voxel query with contact tolerance ``e_c``
    along the face normals."""
    return surface_contact(a, b, reach=distance).label_pairs()


@dataclass(frozen=True)
class SurfaceContact:
    """Where two placed labelled surfaces touch, found with rays along `a`'s face normals.

    One row per exposed face of `a` in contact: ``points (n, 3)`` metres, the face's centre on
    `a`'s surface; ``gap (n,)`` metres, signed: the distance along the outward normal to `b`'s
    surface, negative where `b` lies inside `a` (minus the depth `b` reaches below the face),
    0 where the surfaces touch; ``label_a``/``label_b (n,) uint8`` the label bits of `a`'s voxel
    and of the voxel of `b`'s face hit; ``row_a``/``row_b (n,)`` those voxels' rows in the MHVs.
    """

    points: np.ndarray
    gap: np.ndarray
    label_a: np.ndarray
    label_b: np.ndarray
    row_a: np.ndarray
    row_b: np.ndarray

    def __len__(self) -> int:
        return int(len(self.gap))

    def label_pairs(self) -> dict[tuple[Label, Label], int]:
        """``{(label_A, label_B): faces}`` without zeros (a two-label voxel counts for each)."""
        return _expand_pairs(self.label_a, self.label_b)

    @property
    def largest_penetration(self) -> float:
        """Metres: the deepest `b` reaches inside `a` below a face (0 when only touching)."""
        return float(max(0.0, -float(self.gap.min()))) if len(self) else 0.0

    @property
    def smallest_gap(self) -> float | None:
        """Metres: the smallest distance between the surfaces (0 when touching or
        penetrating), None without contact."""
        return float(max(0.0, float(self.gap.min()))) if len(self) else None


def _hit_normals(scene_mesh, face: np.ndarray) -> np.ndarray:
    vertices, faces = _arrays(scene_mesh)
    tri = vertices[faces[face]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def surface_contact(a: LabelledSurface, b: LabelledSurface, *, reach: float,
                    depth: float | None = None) -> SurfaceContact:
    """Contact of `a` with `b` by rays from every exposed face of `a`, along its normal both ways.

    Outward, from the voxel centre for ``p / 2 + reach``: `b`'s surface entered within `reach`
    metres of the face is a contact with that gap. Inward, from the centre of the voxel outside
    the face: a first hit that leaves `b` says that voxel is in `b` (the surfaces touch or `b`
    goes into `a`; the depth is where it leaves, below the face); a first hit that enters `b`
    exactly at the face says `b` fills `a` from the face on (a second ray, from the voxel
    centre, finds where it leaves). `depth` (metres, default the diagonal of `a`'s box) bounds
    the inward rays. Both surfaces on one grid (B placed with `place_mhv`), ``reach >= 0``.
    """
    p = a.pitch
    empty = SurfaceContact(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.uint8),
                           np.zeros(0, np.uint8), np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(a) == 0 or len(b) == 0:
        return empty
    bits = np.unpackbits(a.exposed[:, None], axis=1, bitorder="little")[:, :6]
    vox, d = np.nonzero(bits)
    n = DIRECTIONS[d].astype(np.float64)
    c = (a.ijk[vox].astype(np.float64) + 0.5) * p
    if depth is None:
        ext = (a.ijk.max(axis=0) - a.ijk.min(axis=0) + 1) * p
        depth = float(np.linalg.norm(ext))
    scene = RayScene(b)
    eps = 1e-3 * p
    gap = np.full(len(vox), np.nan)
    hit_face = np.full(len(vox), -1, dtype=np.int64)

    def facing(face, dirs):      # (dot of the ray with b's outward normal) per ray hit
        return (_hit_normals(b, face) * dirs).sum(axis=1)

    # inward from the voxel outside the face
    f1, t1 = scene.first_hit(c + p * n, -n, p / 2 + depth + eps)
    hit = np.flatnonzero(f1 >= 0)
    leaves = np.zeros(len(vox), dtype=bool)
    enters_at_face = np.zeros(len(vox), dtype=bool)
    if len(hit):
        s = facing(f1[hit], -n[hit])
        leaves[hit[s > 0]] = True
        enters_at_face[hit[(s < 0) & (np.abs(t1[hit] - p / 2) <= eps)]] = True
    gap[leaves] = -(t1[leaves] - p / 2)
    hit_face[leaves] = f1[leaves]
    sel = np.flatnonzero(enters_at_face)
    if len(sel):
        f2, t2 = scene.first_hit(c[sel], -n[sel], depth + eps)
        ok = f2 >= 0
        gap[sel] = np.where(ok, -(p / 2 + t2), -depth)
        hit_face[sel] = f1[sel]
    # outward from the voxel centre
    rest = np.flatnonzero(np.isnan(gap))
    if len(rest):
        f3, t3 = scene.first_hit(c[rest], n[rest], p / 2 + float(reach) + eps)
        h = np.flatnonzero(f3 >= 0)
        if len(h):
            ent = facing(f3[h], n[rest[h]]) < 0
            r = rest[h[ent]]
            gap[r] = np.maximum(t3[h[ent]] - p / 2, 0.0)
            hit_face[r] = f3[h[ent]]
    keep = np.flatnonzero(~np.isnan(gap))
    gap[keep] = np.where(np.abs(gap[keep]) <= eps, 0.0, gap[keep])
    return SurfaceContact(points=c[keep] + (p / 2) * n[keep], gap=gap[keep],
                          label_a=a.labels[vox[keep]], label_b=b.face_labels[hit_face[keep]],
                          row_a=a.index[vox[keep]], row_b=b.face_voxel[hit_face[keep]])


def mesh_contact(a, b, *, reach: float) -> tuple[int, float | None]:
    """Do two triangle meshes come within `reach` metres? Rays from every vertex (along its
    normal) and every face centre (along the face normal) of `a`, both ways, for `reach`
    metres, onto `b`.

    Returns ``(hits, smallest)``: how many rays hit `b`, and the smallest hit distance
    (metres, None without a hit). A hit inward means `b`'s surface passes within `reach`
    below `a`'s (the meshes cross or nearly touch), outward that a gap of at most `reach`
    separates them.
    """
    va, fa = _arrays(a)
    if len(fa) == 0 or len(_arrays(b)[1]) == 0:
        return 0, None
    origins = np.concatenate([va, np.asarray(a.triangles_center, dtype=np.float64)])
    normals = np.concatenate([np.asarray(a.vertex_normals, dtype=np.float64),
                              np.asarray(a.face_normals, dtype=np.float64)])
    good = np.isfinite(normals).all(axis=1) & (np.linalg.norm(normals, axis=1) > 0.5)
    origins, normals = origins[good], normals[good]
    scene = RayScene(b)
    dist = np.full(len(origins), np.inf)
    for sign in (1.0, -1.0):
        _, t = scene.first_hit(origins, sign * normals, float(reach))
        dist = np.minimum(dist, t)
    hit = np.isfinite(dist)
    return int(hit.sum()), (float(dist[hit].min()) if hit.any() else None)
