"""Embree queries: first hits, cone ray patterns and queries, labelled contact."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from analytic_shapes import a_frames, b_frames, box
from mhvcsp.constraints import sees_reference
from mhvcsp.volumes.surface import Label
from mhvcsp.volumes.mhv import MHV
from mhvcsp.geometry.rays import (
    RayScene,
    cone_directions,
    cone_hits,
    cone_meets,
    cone_spacing,
    labelled_contact,
    labelled_contact_rays,
)
from mhvcsp.volumes.surface import labelled_surface
from mhvcsp.tolerances import Tolerances

P = 0.02


def _surface(voxels, pitch=P, tau=1):
    return labelled_surface(MHV.from_frames([np.asarray(voxels)] * tau, pitch=pitch))


def test_first_hit_distances_on_a_box():
    s = _surface(box((0, 0, 0), (5, 5, 5)))             # [0, 0.1]^3
    scene = RayScene(s)
    o = np.array([[-1.0, 0.05, 0.05], [0.05, 0.05, 2.0], [-1.0, 0.5, 0.05], [0.05, 0.05, 0.05]])
    d = np.array([[1.0, 0, 0], [0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0]])
    face, dist = scene.first_hit(o, d)
    assert np.allclose(dist[[0, 1, 3]], [1.0, 1.9, 0.05], atol=1e-5)
    assert face[2] == -1 and np.isinf(dist[2])
    # the face hit carries its voxel: the ray along +x enters voxel (0, 2, 2)
    assert tuple(s.mhv.ijk[s.face_voxel[face[0]]]) == (0, 2, 2)
    # a Trimesh and a LabelledSurface give the same scene
    face_m, dist_m = RayScene(s.mesh).first_hit(o, d)
    assert np.array_equal(face_m, face) and np.array_equal(dist_m, dist)
    face, dist = scene.first_hit(o[:1], d[:1], max_distance=0.5)
    assert face[0] == -1


@pytest.mark.parametrize("half_angle, pitch, R", [(30.0, 0.01, 2.0), (5.0, 0.05, 1.0),
                                                  (60.0, 0.02, 0.5)])
def test_cone_pattern_covers_the_cap(half_angle, pitch, R):
    axis = np.array([0.3, -0.2, 0.9])
    axis /= np.linalg.norm(axis)
    spacing = cone_spacing(pitch, R)
    dirs = cone_directions(axis, half_angle, spacing)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.all(dirs @ axis >= math.cos(math.radians(half_angle)) - 1e-12)
    assert np.allclose(dirs[0], axis)
    assert np.array_equal(dirs, cone_directions(axis, half_angle, spacing))   # deterministic
    # random directions inside the cap are within asin(p / 2R) of some ray
    rng = np.random.default_rng(0)
    h = math.radians(half_angle)
    cos_t = rng.uniform(math.cos(h), 1.0, 3000)
    psi = rng.uniform(0, 2 * math.pi, 3000)
    u = np.cross(axis, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    sin_t = np.sqrt(1 - cos_t ** 2)
    q = cos_t[:, None] * axis + (sin_t * np.cos(psi))[:, None] * u + \
        (sin_t * np.sin(psi))[:, None] * v
    chord, _ = cKDTree(dirs).query(q)
    worst = 2 * np.arcsin(chord.max() / 2)
    assert worst <= math.asin(pitch / (2 * R))
    # and not absurdly dense: the pattern's worst gap is at least half the allowance
    assert worst >= 0.5 * math.asin(pitch / (2 * R)) * 0.9


@settings(max_examples=40, deadline=None)
@given(theta=st.floats(0.0, 1.0), psi=st.floats(0, 2 * math.pi), dist=st.floats(0.3, 1.0),
       half=st.floats(3.0, 45.0))
def test_no_voxel_with_centre_in_the_cone_is_missed(theta, psi, dist, half):
    """A single voxel whose centre is inside the cone within the range is always hit."""
    apex = np.array([0.013, -0.021, 0.007])
    axis = np.array([0.0, 0.0, 1.0])
    t = math.radians(half) * theta
    c = apex + dist * np.array([math.sin(t) * math.cos(psi), math.sin(t) * math.sin(psi),
                                math.cos(t)])
    voxel = np.floor(c / P).astype(int)
    centre = (voxel + 0.5) * P
    v = centre - apex
    assume(v @ axis >= math.cos(math.radians(half)) * np.linalg.norm(v))
    s = _surface(voxel[None])
    rng = float(np.linalg.norm(v))
    assert cone_meets(apex, axis, s, half_angle=half, pitch=P, max_range=rng)
    assert cone_meets(apex, axis, s, half_angle=half, pitch=P)


@settings(max_examples=25, deadline=None)
@given(lo=st.tuples(st.integers(-40, 40), st.integers(-40, 40), st.integers(25, 60)),
       size=st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 6)),
       half=st.floats(5.0, 40.0), use_range=st.booleans(), rng_frac=st.floats(0.3, 1.2))
def test_rays_agree_with_the_voxel_centre_reference(lo, size, half, use_range, rng_frac):
    """rays say yes whenever the reference does, and only up to one voxel beyond it."""
    apex = np.zeros(3)
    axis = np.array([0.1, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    lo = np.array(lo)
    voxels = box(lo, lo + np.array(size))
    m = MHV.from_frames([voxels], pitch=P)
    far = float(np.linalg.norm(m.centers - apex, axis=1).max())
    max_range = rng_frac * far if use_range else None
    got = cone_meets(apex, axis, labelled_surface(m), half_angle=half, pitch=P,
                     max_range=max_range)
    ref = sees_reference(apex, axis, half_angle=half, max_range=max_range, target=m, own=None)
    d_min = float(np.linalg.norm(m.centers - apex, axis=1).min()) - P
    slack = math.degrees(math.asin(math.sqrt(3) * P / 2 / d_min))
    loose = sees_reference(apex, axis, half_angle=min(90.0, half + slack),
                           max_range=None if max_range is None else max_range + P,
                           target=m, own=None)
    if ref:
        assert got
    if got:
        assert loose


def test_occlusion_and_clearance_directly():
    target = _surface(box((-3, -3, 50), (3, 3, 53)))           # 1 m up
    wall = _surface(box((-10, -10, 20), (10, 10, 21)))        # 0.4 m up, blocks the view
    head = _surface(box((-3, -3, -3), (3, 3, 3)))             # around the apex
    apex, axis = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    kw = dict(half_angle=10.0, pitch=P)
    assert cone_meets(apex, axis, target, **kw)
    assert not cone_meets(apex, axis, target, own=wall, **kw)
    assert cone_meets(apex, axis, target, own=head, **kw)      # inside the clearance
    assert not cone_meets(apex, axis, target, own=head, clearance=0.0, **kw)
    # a wider cone sees past the wall's edge: the wall covers 0.2 / 0.4 m, about 26.6 deg
    assert cone_meets(apex, axis, _surface(box((30, -3, 50), (33, 3, 53))), own=wall,
                      half_angle=45.0, pitch=P)
    hits = cone_hits(apex, axis, target, **kw)
    assert hits.visible.any() and np.all(hits.face[hits.visible] >= 0)
    assert np.allclose(hits.distance[0], 1.0, atol=1e-5)


def _contact_surfaces(ca, cb, p=0.01):
    a = labelled_surface(MHV.from_frames(a_frames(ca), pitch=p))
    b = labelled_surface(MHV.from_frames(b_frames(cb), pitch=p))
    return a, b


def test_labelled_contact_reports_the_label_pairs():
    a, b = _contact_surfaces("end", "start")
    assert labelled_contact(a, b) == {(Label.END, Label.START): 9}
    assert set(labelled_contact_rays(a, b)) == {(Label.END, Label.START)}
    a, b = _contact_surfaces("lateral", "end")
    assert set(labelled_contact(a, b)) == {(Label.LATERAL, Label.END)}
    assert set(labelled_contact_rays(a, b)) == {(Label.LATERAL, Label.END)}
    a, b = _contact_surfaces("static", "static")
    both = {(x, y) for x in (Label.START, Label.END) for y in (Label.START, Label.END)}
    assert set(labelled_contact(a, b)) == both
    assert set(labelled_contact_rays(a, b)) == both
    # no contact with e_c = 0 (the cubes are adjacent, not overlapping)
    assert labelled_contact(a, b, tol=Tolerances(contact=0.0)) == {}
    # one voxel of gap: e_c = 2 p, or rays reaching one voxel beyond the face
    gap = labelled_surface(MHV.from_frames([v + [1, 0, 0] for v in b_frames("static")],
                                           pitch=0.01))
    assert labelled_contact(a, gap) == {} and labelled_contact_rays(a, gap) == {}
    assert set(labelled_contact(a, gap, tol=Tolerances(contact=0.02))) == both
    assert set(labelled_contact_rays(a, gap, distance=0.01)) == both


def test_empty_target():
    empty = labelled_surface(MHV.from_frames([np.zeros((0, 3), int)], pitch=P))
    assert not cone_meets(np.zeros(3), np.array([1.0, 0, 0]), empty, half_angle=30, pitch=P)
    assert RayScene(empty).first_hit(np.zeros((2, 3)), np.array([[1.0, 0, 0]] * 2))[0].tolist() \
        == [-1, -1]


def test_culling_keeps_every_reachable_triangle():
    """Culled scenes (LabelledSurface, Trimesh) give the same hits as the full scene."""
    s = _surface(np.concatenate([box((-20, -20, 30), (20, 20, 32)), box((-5, 30, 10), (5, 34, 60))]))
    apex, axis = np.array([0.01, 0.02, 0.0]), np.array([0.0, 0.3, 1.0])
    for half in (5.0, 20.0, 45.0):
        full = cone_hits(apex, axis, RayScene(s), half_angle=half, pitch=P)
        for target in (s, s.mesh):
            h = cone_hits(apex, axis, target, half_angle=half, pitch=P)
            # same rays hit, at the same distance (a ray through a shared edge may report
            # either neighbouring triangle)
            assert np.array_equal(h.face >= 0, full.face >= 0)
            assert np.allclose(h.distance[h.face >= 0], full.distance[full.face >= 0], atol=1e-6)
            assert np.array_equal(h.visible, full.visible)


def _grown(voxels: np.ndarray, step: int) -> np.ndarray:
    """26-neighbourhood dilation (step 1) or erosion (step -1) of a voxel set."""
    ax = np.array([-1, 0, 1])
    nb = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    have = {tuple(v) for v in voxels.tolist()}
    if step > 0:
        return np.unique((voxels[:, None, :] + nb[None]).reshape(-1, 3), axis=0)
    keep = [v for v in voxels.tolist() if all((v[0] + a, v[1] + b, v[2] + c) in have
                                              for a, b, c in nb.tolist())]
    return np.array(keep, dtype=np.int64).reshape(-1, 3)


@settings(max_examples=30, deadline=None)
@given(t_lo=st.tuples(st.integers(-8, 4), st.integers(-8, 4)), t_size=st.integers(1, 5),
       o_lo=st.tuples(st.integers(-14, 4), st.integers(-14, 4), st.integers(15, 28)),
       o_size=st.tuples(st.integers(2, 20), st.integers(2, 20), st.integers(1, 6)))
def test_occluded_rays_agree_with_the_reference_when_robust(t_lo, t_size, o_lo, o_size):
    """Occlusion: rays and the sampled-segment reference agree wherever a one-voxel change of
    the occluder cannot change the reference's answer."""
    apex, axis = np.array([0.011, 0.007, 0.0]), np.array([0.0, 0.0, 1.0])
    half = 25.0
    target = MHV.from_frames([box((*t_lo, 45), (t_lo[0] + t_size, t_lo[1] + t_size, 45 + t_size))],
                             pitch=P)
    corners = np.array([[x, y, z] for x in target.bounds[:, 0] for y in target.bounds[:, 1]
                        for z in target.bounds[:, 2]]) * P
    corners = np.concatenate([corners, corners + P])
    v = corners - apex
    assume(np.all(v @ axis >= np.cos(np.radians(half - 1.0)) * np.linalg.norm(v, axis=1)))
    own_vox = box(o_lo, np.array(o_lo) + np.array(o_size))
    own = MHV.from_frames([own_vox], pitch=P)
    kw = dict(half_angle=half, max_range=None, target=target, clearance=0.0)
    dil = sees_reference(apex, axis, own=MHV.from_frames([_grown(own_vox, 1)], pitch=P), **kw)
    ero_vox = _grown(own_vox, -1)
    ero = True if len(ero_vox) == 0 else sees_reference(
        apex, axis, own=MHV.from_frames([ero_vox], pitch=P), **kw)
    ref = sees_reference(apex, axis, own=own, **kw)
    assert (ref or not dil) and (ero or not ref)     # monotone in the occluder
    event(f"dilated sees {dil}, eroded sees {ero}")
    got = cone_meets(apex, axis, labelled_surface(target), half_angle=half, pitch=P,
                     own=labelled_surface(own), clearance=0.0)
    if dil:
        assert got
    if not ero:
        assert not got


@pytest.mark.parametrize("lo, n, gap, depth", [
    (10, 25, 0.0, 0.0),        # B's face on A's face: touching
    (11, 25, 0.01, 0.0),       # one empty voxel between: a gap of 0.01 m, within e_c
    (8, 25, 0.0, 0.02),        # B two voxels into A
    (13, 0, None, 0.0),        # three voxels apart: beyond e_c
    (3, 0, None, 0.0),         # B wholly inside A: no surface of B near A's surface
])
def test_surface_contact_gap_and_penetration(lo, n, gap, depth):
    """A: the cube 0..9 (voxels), B: a 5-voxel cube from x = lo, inside A's y, z span; e_c =
    0.01 m. Closed form: A's +x face (25 voxel faces at x = 0.10 m) meets B."""
    from mhvcsp.geometry.rays import surface_contact
    a = _surface(box((0, 0, 0), (10, 10, 10)), pitch=0.01)
    b = _surface(box((lo, 2, 2), (lo + 5, 7, 7)), pitch=0.01)
    c = surface_contact(a, b, reach=0.01)
    assert len(c) == n
    assert c.smallest_gap == (None if gap is None else pytest.approx(gap, abs=1e-6))
    assert c.largest_penetration == pytest.approx(depth, abs=1e-6)
    if n:
        assert np.allclose(c.points[:, 0], 0.10, atol=1e-9)
        assert c.label_pairs() == {(x, y): n for x in (Label.START, Label.END)
                                   for y in (Label.START, Label.END)}


def test_mesh_contact_on_boxes():
    import trimesh
    from mhvcsp.geometry.rays import mesh_contact
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    # a 5 mm gap, a 50 mm gap, and 10 mm of overlap (the side faces are then coplanar: 0)
    for shift, expect, nearest in ((1.005, True, 0.005), (1.05, False, None), (0.99, True, 0.0)):
        b = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        b.apply_translation((shift, 0, 0))
        hits, near = mesh_contact(a, b, reach=0.01)
        assert (hits > 0) == expect
        assert near == (None if nearest is None else pytest.approx(nearest, abs=1e-5))
