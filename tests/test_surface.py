"""Labelled surfaces: boundary voxels, labels and the exposed-face mesh."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic_shapes import ball, box, moving
from mhvcsp.geometry.placement import Pose, place_mhv
from mhvcsp.volumes.surface import Label
from mhvcsp.volumes.mhv import MHV
from mhvcsp.volumes.surface import END, LATERAL, START, labelled_surface
from mhvcsp.geometry.placement import place_surface_mesh, placed_surface

P = 0.01


def _label_at(surface, voxel) -> int:
    rows = {tuple(v): i for i, v in enumerate(surface.ijk.tolist())}
    return int(surface.labels[rows[tuple(voxel)]])


def test_moving_sphere_start_end_and_lateral():
    r, tau, speed = 3, 23, 1          # moves 22 voxels, much more than its diameter
    m = MHV.from_frames(moving(ball((0, 0, 0), r), (speed, 0, 0), tau), pitch=P)
    s = labelled_surface(m)
    end_x = speed * (tau - 1)
    assert _label_at(s, (-r, 0, 0)) == START                 # back pole of the first position
    assert _label_at(s, (end_x + r, 0, 0)) == END            # front pole of the last position
    assert _label_at(s, (end_x // 2, r, 0)) == LATERAL       # the side of the sweep
    assert _label_at(s, (end_x // 2, 0, -r)) == LATERAL
    # every start voxel belongs to the first position, every end voxel to the last
    first = {tuple(v) for v in ball((0, 0, 0), r).tolist()}
    last = {tuple(v) for v in (ball((0, 0, 0), r) + [end_x, 0, 0]).tolist()}
    ijk = [tuple(v) for v in s.ijk.tolist()]
    assert all(v in first for v, lab in zip(ijk, s.labels) if lab & START)
    assert all(v in last for v, lab in zip(ijk, s.labels) if lab & END)
    assert not np.any((s.labels & START) & (s.labels & END))
    counts = s.counts()
    assert counts[Label.START] > 0 and counts[Label.END] > 0 and counts[Label.LATERAL] > 0
    # with a time tolerance of the whole segment everything is start and end
    s_all = labelled_surface(m, frames_tol=tau)
    assert np.all(s_all.labels == START | END)


def test_static_box_is_start_and_end_and_its_mesh_is_exact():
    m = MHV.from_frames([box((0, 0, 0), (4, 5, 6))] * 3, pitch=P)
    s = labelled_surface(m)
    assert np.all(s.labels == START | END)
    assert len(s) == 4 * 5 * 6 - 2 * 3 * 4                   # all but the interior
    assert s.n_faces_exposed == 2 * (4 * 5 + 5 * 6 + 4 * 6)
    mesh = s.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert np.isclose(mesh.area, s.n_faces_exposed * P ** 2)
    assert np.isclose(mesh.volume, len(m) * P ** 3)           # positive: normals point out
    assert len(mesh.vertices) == 5 * 6 * 7 - 3 * 4 * 5          # lattice points on the boundary
    assert mesh.euler_number == 2
    assert np.allclose(mesh.bounds, [[0, 0, 0], [0.04, 0.05, 0.06]])


def test_moving_sphere_mesh_is_closed_with_the_right_area_and_attributes():
    m = MHV.from_frames(moving(ball((2, 1, 0), 4.5), (1, 0, 0), 6), pitch=P)
    s = labelled_surface(m)
    mesh = s.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert np.isclose(mesh.area, s.n_faces_exposed * P ** 2)
    assert np.isclose(mesh.volume, len(m) * P ** 3)
    assert len(np.unique(mesh.vertices, axis=0)) == len(mesh.vertices)   # shared vertices
    fa = mesh.face_attributes
    assert len(fa["voxel"]) == len(mesh.faces) == 2 * s.n_faces_exposed
    assert np.array_equal(fa["t_start"], m.t_start[fa["voxel"]])
    assert np.array_equal(fa["labels"], s.face_labels)
    # each triangle lies on the boundary of its voxel: centroid within half a voxel in inf-norm
    centre = (m.ijk[fa["voxel"]] + 0.5) * P
    assert np.allclose(np.abs(mesh.triangles_center - centre).max(axis=1), P / 2)
    # the normal points from the voxel centre to the face
    out = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center - centre)
    assert np.all(out > 0)


def _slow_boundary(ijk: np.ndarray) -> set:
    occupied = {tuple(v) for v in ijk.tolist()}
    steps = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    return {v for v in occupied
            if any((v[0] + d[0], v[1] + d[1], v[2] + d[2]) not in occupied for d in steps)}


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 16), e=st.integers(0, 2))
def test_boundary_and_labels_match_the_definition(seed, e):
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 6, size=(60, 3)) for _ in range(4)]
    m = MHV.from_frames(frames, pitch=P)
    s = labelled_surface(m, frames_tol=e)
    assert {tuple(v) for v in s.ijk.tolist()} == _slow_boundary(m.ijk)
    for row, lab in zip(s.index, s.labels):
        start = m.t_start[row] <= e
        end = m.t_end[row] >= m.tau - 1 - e
        assert lab == (START if start else 0) | (END if end else 0) | \
            (LATERAL if not start and not end else 0)
    # every edge is used an even number of times with balanced orientation: a closed surface
    tri = s.triangles
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    fwd = {tuple(e_) for e_ in edges.tolist()}
    assert all((b, a) in fwd for a, b in fwd)
    assert np.isclose(s.area, s.n_faces_exposed * P ** 2)


def test_placed_surface_and_rigid_mesh():
    m = MHV.from_frames(moving(box((0, 0, 0), (6, 4, 3)), (1, 0, 0), 4), pitch=P)
    pose = Pose(0.5, -0.2, 90.0)
    s = placed_surface(m, pivot=m.root, pose=pose)
    assert np.array_equal(s.mhv.ijk, place_mhv(m, pivot=m.root, pose=pose).ijk)
    base = labelled_surface(m)
    assert s.counts() == base.counts()                     # a quarter turn keeps the labels
    moved = place_surface_mesh(base, pivot=m.root, pose=pose)
    assert np.isclose(moved.area, base.mesh.area) and np.isclose(moved.volume, base.mesh.volume)
    assert np.allclose(moved.vertices[:, 2], base.mesh.vertices[:, 2])
    assert "labels" in moved.face_attributes


def test_empty_and_invalid():
    m = MHV.from_frames([np.zeros((0, 3), int)], pitch=P)
    s = labelled_surface(m)
    assert len(s) == 0 and s.n_faces_exposed == 0
    with pytest.raises(ValueError, match="whole number"):
        labelled_surface(m, frames_tol=-1)


def test_sparse_neighbour_lookup_agrees_with_dense(monkeypatch):
    import mhvcsp.volumes.surface as surface

    m = MHV.from_frames(moving(ball((0, 0, 0), 5), (1, 2, 0), 5), pitch=P)
    dense = labelled_surface(m)
    monkeypatch.setattr(surface, "_DENSE_CELLS", 0)
    sparse = labelled_surface(m)
    assert np.array_equal(dense.index, sparse.index)
    assert np.array_equal(dense.exposed, sparse.exposed)
    assert np.array_equal(dense.labels, sparse.labels)


def _edge_counts(s) -> np.ndarray:
    t = s.triangles
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("voxels", [
    [(0, 0, 0), (1, 1, 0)],                                   # touching along an edge
    [(0, 0, 0), (1, 1, 1)],                                   # touching at a corner
    [(0, 0, 0), (1, 1, 0), (1, 0, 1), (2, 2, 2), (3, 3, 2)],  # several such contacts
])
def test_voxels_touching_along_edges_or_corners_stay_watertight(voxels):
    m = MHV.from_frames([np.array(voxels)], pitch=P)
    s = labelled_surface(m)
    assert np.all(_edge_counts(s) == 2)
    mesh = s.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert np.isclose(mesh.volume, len(m) * P ** 3)
    assert len(mesh.vertices) == 8 * len(voxels)          # no face contacts: nothing shared


def test_pinched_edge_is_the_one_documented_exception():
    # (0,0,0) and (1,1,0) touch along the z edge at x = y = 1, and are also joined below it
    # (through z = -1) and above it (through z = 1): that edge keeps four faces
    voxels = [(0, 0, 0), (1, 1, 0), (0, 0, -1), (1, 0, -1), (1, 1, -1),
              (0, 0, 1), (0, 1, 1), (1, 1, 1)]
    m = MHV.from_frames([np.array(voxels)], pitch=P)
    s = labelled_surface(m)
    counts = _edge_counts(s)
    assert np.count_nonzero(counts == 4) == 1 and np.all((counts == 2) | (counts == 4))
    assert np.isclose(s.mesh.volume, len(m) * P ** 3)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_quads_of_are_the_meshs_triangles(seed):
    """`quads_of` of some boundary voxels: the same triangles (corner positions, in order) as
    the whole mesh's triangles it names, and a cone's scene made from them (`free_depths`,
    `cone_hits`) answers as the scene cut from the whole mesh."""
    from mhvcsp.geometry import rays

    rng = np.random.default_rng(seed)
    ijk = np.unique(rng.integers(0, int(rng.integers(2, 9)), (int(rng.integers(1, 120)), 3)),
                    axis=0)
    s = labelled_surface(MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=P))
    keep = rng.random(len(s)) < 0.6
    verts, tri, face = s.quads_of(keep)
    np.testing.assert_array_equal(verts[tri], s.vertices[s.triangles[face]])
    assert set(np.flatnonzero(np.isin(s.face_boundary, np.flatnonzero(keep)))) == set(face)
    apex = np.array([-0.03, rng.uniform(0, 0.08), rng.uniform(0, 0.08)])
    axis = np.array([1.0, rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)])
    axis /= np.linalg.norm(axis)
    cut = rays._surface_cone_scene(s, apex, axis, 35.0, None)
    full = rays._cone_scene(s, apex, axis, 35.0, None)     # the mesh is built by now
    np.testing.assert_array_equal(cut.bounds, full.bounds)
    dirs = rays.cone_directions(axis, 35.0, 0.02)
    for a, b in zip(cut.first_hit(np.broadcast_to(apex, dirs.shape), dirs),
                    full.first_hit(np.broadcast_to(apex, dirs.shape), dirs)):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_exposed_faces_of_some_rows_are_the_surfaces(seed):
    """`exposed_faces` of a sorted subset of rows (its keys only over the slab of their ``i``
    range) against the labelled surface's exposed faces of those voxels (none for the inner
    ones), for random volumes and row sets, a single row and none."""
    from mhvcsp.volumes.surface import exposed_faces

    rng = np.random.default_rng(seed)
    ijk = np.unique(rng.integers(0, int(rng.integers(2, 12)), (int(rng.integers(1, 400)), 3)),
                    axis=0)
    m = MHV.from_occupancy(ijk, np.ones((len(ijk), 1), bool), pitch=P)
    s = labelled_surface(m)
    want = np.zeros(len(m), np.uint8)
    want[s.index] = s.exposed
    for rows in (np.flatnonzero(rng.random(len(m)) < rng.uniform(0.05, 1.0)),
                 np.array([int(rng.integers(0, len(m)))]), np.zeros(0, np.int64)):
        np.testing.assert_array_equal(exposed_faces(m, rows), want[rows])
