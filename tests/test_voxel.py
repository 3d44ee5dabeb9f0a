"""Solid voxelisation: closed-form volumes, exact reference on convex shapes, robustness."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from mhvcsp.errors import MeshError, ResourceError
from mhvcsp.volumes.voxel import (
    column_crossings,
    union_voxels,
    voxel_centers,
    voxelize,
    voxelize_many,
)


def convex_reference(meshes, pitch):
    """Slow obvious answer: every voxel centre of the bounding box tested against the face
    planes of each convex mesh (inside one of them = inside the union)."""
    meshes = meshes if isinstance(meshes, list) else [meshes]
    lo = np.floor(np.min([m.bounds[0] for m in meshes], axis=0) / pitch).astype(int) - 1
    hi = np.ceil(np.max([m.bounds[1] for m in meshes], axis=0) / pitch).astype(int) + 1
    grid = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1)
    ijk = grid.reshape(-1, 3)
    c = voxel_centers(ijk, pitch)
    inside = np.zeros(len(c), bool)
    for m in meshes:
        hull = m.convex_hull
        normals = hull.face_normals
        offsets = np.einsum("ij,ij->i", normals, hull.triangles[:, 0])
        here = np.ones(len(c), bool)
        for n, d in zip(normals, offsets):
            here &= c @ n < d
        inside |= here
    return ijk[inside]


def as_set(ijk):
    return set(map(tuple, np.asarray(ijk).tolist()))


def sphere(radius, subdivisions=4, center=(0, 0, 0)):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(center)
    return m


@pytest.mark.parametrize("pitch", [0.005, 0.01, 0.02])
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.0031, 0.0047, 0.0013), (0.25, -0.5, 1.0)])
def test_sphere_volume_within_one_percent(pitch, offset):
    m = sphere(0.25, 5, center=np.asarray(offset) + 0.37 * pitch)
    ijk = voxelize(m, pitch)
    assert ijk.dtype == np.int32 and ijk.shape[1] == 3
    assert abs(len(ijk) * pitch**3 / m.volume - 1) < 0.01
    assert abs(len(ijk) * pitch**3 / (4 / 3 * np.pi * 0.25**3) - 1) < 0.01


@pytest.mark.parametrize("pitch", [0.01, 0.02])
def test_capsule_volume(pitch):
    r, h = 0.15, 0.6
    m = trimesh.creation.capsule(height=h, radius=r, count=[64, 64])
    m.apply_translation([0.123, -0.456, 0.9])
    ijk = voxelize(m, pitch)
    true = np.pi * r**2 * h + 4 / 3 * np.pi * r**3
    assert abs(len(ijk) * pitch**3 / true - 1) < 0.01


def test_axis_aligned_box_is_exact():
    p = 0.01
    # faces strictly between voxel centres: x in [0.1033, 0.4021] holds centres 0.105..0.395
    lo, hi = np.array([0.1033, -0.2012, 0.0021]), np.array([0.4021, 0.1987, 0.5029])
    m = trimesh.creation.box(bounds=[lo, hi])
    ijk = voxelize(m, p)
    n_axis = np.floor(hi / p - 0.5) - np.ceil(lo / p - 0.5) + 1
    assert len(ijk) == int(np.prod(n_axis))
    assert as_set(ijk) == as_set(convex_reference(m, p))
    # output is sorted lexicographically and unique
    assert np.array_equal(ijk, np.unique(ijk, axis=0))


def test_flipped_normals_and_duplicate_faces():
    m = sphere(0.2, 4, center=(0.01, 0.02, 0.5))
    ref = voxelize(m, 0.01)
    flipped = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    assert np.array_equal(voxelize(flipped, 0.01), ref)
    rng = np.random.default_rng(1)
    faces = m.faces.copy()
    some = rng.random(len(faces)) < 0.3
    faces[some] = faces[some][:, ::-1]
    assert np.array_equal(voxelize(trimesh.Trimesh(m.vertices, faces, process=False), 0.01), ref)
    dup = np.vstack([m.faces, m.faces[:400], np.roll(m.faces[200:900], 1, axis=1)])
    assert np.array_equal(voxelize(trimesh.Trimesh(m.vertices, dup, process=False), 0.01), ref)
    both = np.vstack([m.faces, m.faces[:600, ::-1]])
    assert np.array_equal(voxelize(trimesh.Trimesh(m.vertices, both, process=False), 0.01), ref)
    # duplicates with their own vertex copies (unmerged soup)
    soup = trimesh.Trimesh(m.triangles.reshape(-1, 3), np.arange(3 * len(m.faces)).reshape(-1, 3),
                           process=False)
    assert np.array_equal(voxelize(trimesh.util.concatenate([soup, soup]), 0.01), ref)


def test_overlapping_components_count_once():
    a = sphere(0.2, 4, center=(0.0, 0.0, 0.0))
    b = sphere(0.2, 4, center=(0.15, 0.05, 0.02))
    union = voxelize(trimesh.util.concatenate([a, b]), 0.01)
    assert as_set(union) == as_set(voxelize(a, 0.01)) | as_set(voxelize(b, 0.01))
    assert np.array_equal(voxelize([a, b], 0.01), union)
    # parts are voxelised alone and united: one flipped inside-out changes nothing
    bf = trimesh.Trimesh(b.vertices, b.faces[:, ::-1], process=False)
    assert np.array_equal(voxelize([a, bf], 0.01), union)
    # one mesh that intersects itself (a torus-like knot of two overlapping spheres) is solid
    assert np.array_equal(union_voxels([voxelize(b, 0.01), voxelize(a, 0.01)]), union)


@pytest.mark.parametrize("fraction", [0.002, 0.01, 0.03])
def test_sphere_with_holes_close_to_closed(fraction):
    m = sphere(0.3, 5, center=(0.003, -0.002, 0.9))
    closed = len(voxelize(m, 0.01))
    rng = np.random.default_rng(7)
    keep = rng.random(len(m.faces)) >= fraction
    holed = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert not holed.is_watertight
    assert abs(len(voxelize(holed, 0.01)) / closed - 1) < 0.01
    assert abs(len(voxelize(holed, 0.01, method="vote")) / closed - 1) < 0.01
    assert abs(len(voxelize(holed, 0.01, method="fast")) / closed - 1) < 0.01


def test_one_big_hole_still_solid():
    m = sphere(0.3, 5)
    closed = voxelize(m, 0.01)
    centers = m.triangles_center
    # a cap on the +x side wall (6 % of the surface): z columns there lose both crossings
    keep = ~((centers[:, 0] > 0.25) & (np.abs(centers[:, 1]) < 0.1))
    holed = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert abs(len(voxelize(holed, 0.01)) / len(closed) - 1) < 0.01
    assert abs(len(voxelize(holed, 0.01, method="vote")) / len(closed) - 1) < 0.01


def test_open_bottom_like_a_capture_without_soles():
    r, h = 0.15, 0.6
    m = trimesh.creation.capsule(height=h, radius=r, count=[64, 64])
    m.apply_translation([0.0123, 0.0456, 0.5])
    keep = m.triangles_center[:, 2] > 0.3  # drops the bottom hemisphere: a cup, open below
    cup = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    true = np.pi * r**2 * h + 2 / 3 * np.pi * r**3
    assert abs(len(voxelize(cup, 0.01)) * 0.01**3 / true - 1) < 0.01


def _random_convex(draw):
    kind = draw(st.sampled_from(["box", "sphere", "capsule"]))
    size = draw(st.floats(0.03, 0.25))
    if kind == "box":
        ext = [size * draw(st.floats(0.3, 1.0)) for _ in range(3)]
        m = trimesh.creation.box(extents=ext)
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=draw(st.integers(1, 3)), radius=size / 2)
    else:
        m = trimesh.creation.capsule(height=size, radius=size / 3, count=[12, 12])
    angles = [draw(st.floats(0, 2 * np.pi)) for _ in range(3)]
    R = trimesh.transformations.euler_matrix(*angles)
    R[:3, 3] = [draw(st.floats(-0.5, 0.5)) for _ in range(3)]
    m.apply_transform(R)
    return m


@st.composite
def convex_scenes(draw):
    return [_random_convex(draw) for _ in range(draw(st.integers(1, 2)))]


@settings(max_examples=25, deadline=None)
@given(convex_scenes(), st.sampled_from([0.007, 0.01, 0.013]))
def test_matches_slow_reference_on_random_convex_shapes(meshes, pitch):
    ref = as_set(convex_reference(meshes, pitch))
    assert as_set(voxelize(meshes, pitch)) == ref
    assert as_set(voxelize(meshes, pitch, method="vote")) == ref
    assert as_set(voxelize(meshes, pitch, method="fast")) == ref


def test_column_crossings_and_many():
    m = trimesh.creation.box(bounds=[[0.0021, 0.0021, 0.1], [0.0279, 0.0179, 0.3]])
    cross = column_crossings(m, 0.01)
    assert sorted(cross) == [(i, j) for i in range(3) for j in range(2)]
    for pos, sign in cross.values():
        assert np.allclose(pos, [0.1, 0.3]) and sign.tolist() == [1, -1]
    assert sorted(column_crossings(m, 0.01, along="x")) == [(j, k) for j in range(2) for k in range(10, 30)]
    meshes = [sphere(0.1, 3, center=(0.1 * t, 0, 0)) for t in range(4)]
    serial = voxelize_many(meshes, 0.01)
    threaded = voxelize_many(meshes, 0.01, workers=2)
    assert all(np.array_equal(a, b) for a, b in zip(serial, threaded))


def test_invalid_input():
    m = sphere(0.1, 2)
    with pytest.raises(MeshError, match="pitch"):
        voxelize(m, 0.0)
    with pytest.raises(ValueError, match="method"):
        voxelize(m, 0.01, method="magic")
    bad = trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), [[0, 1, 2]],
                          process=False)
    with pytest.raises(MeshError, match="NaN"):
        voxelize(bad, 0.01, name="A/body frame 3")
    with pytest.raises(TypeError):
        voxelize("mesh.ply", 0.01)
    assert voxelize(trimesh.Trimesh(), 0.01).shape == (0, 3)
    stray = trimesh.Trimesh(np.vstack([m.vertices, [[500.0, 0, 0]]]),
                            np.vstack([m.faces, [[0, 1, len(m.vertices)]]]), process=False)
    with pytest.raises(ResourceError, match="stray vertices"):
        voxelize(stray, 0.001)


voxel_lists = st.lists(
    st.lists(st.tuples(*[st.integers(-6, 6)] * 3), max_size=40, unique=True).map(
        lambda v: np.array(v, dtype=np.int32).reshape(-1, 3)),
    max_size=4,
)


@settings(max_examples=80, deadline=None)
@given(voxel_lists)
def test_union_moments_is_the_size_and_index_sum_of_the_union(parts):
    from mhvcsp.volumes.voxel import index_bounds, union_moments

    u = union_voxels(parts)
    n, sums = union_moments(parts)
    assert n == len(u) and sums.dtype == np.int64
    assert np.array_equal(sums, u.astype(np.int64).sum(axis=0))
    box = index_bounds(parts)
    if len(u) == 0:
        assert box is None
    else:
        assert np.array_equal(box[0], u.min(axis=0)) and np.array_equal(box[1], u.max(axis=0))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["sphere", "soup", "holes"]),
       st.sampled_from([0.01, 0.013]))
def test_one_pass_scans_equal_three_scans(seed, kind, pitch):
    """`_scan3` (the three axes in one pass over the triangles) gives `_scan`'s lines, bit for
    bit, on closed, leaky and random meshes."""
    from mhvcsp.volumes import voxel

    rng = np.random.default_rng(seed)
    if kind == "soup":
        V = rng.normal(0.0, 0.05, (60, 3))
        F = rng.integers(0, 60, (80, 3))
    else:
        m = trimesh.creation.icosphere(subdivisions=2, radius=0.08)
        V = m.vertices + rng.normal(0.0, 0.004, m.vertices.shape) + rng.random(3) * 0.02
        F = m.faces
        if kind == "holes":
            F = F[rng.random(len(F)) > 0.05]
    G = voxel._grid_vertices(V, pitch)
    lo, hi = voxel._bounds(G)
    F = np.ascontiguousarray(F, np.int64)
    fused = voxel._scan3(G, F, lo, hi)
    for along, got in zip("zxy", fused):
        ref = voxel._scan(G, F, along, lo, hi)
        for a, b in zip(ref, got):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), along


def _three_scan_auto(voxel, V, F, pitch):
    """What ``method="auto"`` gave before its closed-mesh shortcut: all three scans, the z
    winding fill when every line is closed, else the vote on every suspect line."""
    G = voxel._grid_vertices(V, pitch)
    lo, hi = voxel._bounds(G)
    k_lo, k_hi = int(np.ceil(lo[2])), int(np.floor(hi[2]))
    z, x, y = voxel._scan3(G, F, lo, hi)
    if z[8].any() or x[8].any() or y[8].any():
        return voxel._assemble_dense(*z, *x, *y, k_lo, k_hi, False), False
    return voxel._assemble(*z, *x, *y, k_lo, k_hi, np.zeros(z[2] * z[3], bool), False), True


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1),
       st.sampled_from(["sphere", "soup", "holes", "side-hole", "dup-same", "dup-flipped",
                        "dup-copied-vertices", "sheet", "two-spheres"]),
       st.sampled_from([0.01, 0.013]))
def test_closed_shortcut_equals_the_three_scans(seed, kind, pitch):
    """The closed-mesh shortcut of ``method="auto"`` (x and y lines only summed, duplicate
    faces looked for) gives the three-scan result bit for bit, and is taken only when all
    three scans find every line closed (and then always, unless faces are duplicated); on closed, leaky (also only in a side wall, which no
    z line sees), duplicated (same or flipped orientation, shared or copied vertices) and
    random meshes."""
    from mhvcsp.volumes import voxel

    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.08)
    V = m.vertices + rng.normal(0.0, 0.004, m.vertices.shape) + rng.random(3) * 0.02
    F = m.faces
    if kind == "soup":
        V = rng.normal(0.0, 0.05, (60, 3))
        F = rng.integers(0, 60, (80, 3))
    elif kind == "holes":
        F = F[rng.random(len(F)) > 0.05]
    elif kind == "side-hole":   # drop faces whose normal is nearly horizontal
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        side = np.abs(n[:, 2]) < 0.2 * np.linalg.norm(n, axis=1)
        F = np.delete(F, np.flatnonzero(side)[:1 + rng.integers(0, 3)], axis=0)
    elif kind in ("dup-same", "dup-flipped", "dup-copied-vertices"):
        pick = F[rng.integers(0, len(F), 1 + rng.integers(0, 4))]
        if kind == "dup-flipped":
            pick = pick[:, ::-1]
        if kind == "dup-copied-vertices":
            pick = pick[:, [1, 2, 0]] + len(V)
            V = np.vstack([V, V])
        F = np.vstack([F, pick])
    elif kind == "sheet":       # a double-sided open sheet: each face with both orientations
        F = F[V[F].mean(axis=1)[:, 2] > V[:, 2].mean()]
        F = np.vstack([F, F[:, ::-1]])
    elif kind == "two-spheres":
        F = np.vstack([F, F + len(V)])
        V = np.vstack([V, V + rng.normal(0.0, 0.03, 3)])
    F = np.ascontiguousarray(F, np.int64)
    want, closed = _three_scan_auto(voxel, V, F, pitch)
    got = voxel.voxelize_arrays(V, F, pitch)
    assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
    code, short = voxel._closed_voxels(V, F, 1.0 / pitch, voxel._MAX_CELLS)
    assert code in (0, 2) and (code == 2 or closed)
    if not kind.startswith("dup"):  # duplicate faces make it decline (conservatively)
        assert (code == 0) == closed
    if code == 0:
        assert short.tobytes() == want.tobytes()


@pytest.mark.parametrize("bad", ["nan", "inf", "index-high", "index-negative", "huge"])
def test_closed_shortcut_leaves_bad_input_to_the_checks(bad):
    """The compiled shortcut declines bad input (code 1) and `voxelize_arrays` raises the
    checks' own error for it."""
    from mhvcsp.volumes import voxel

    m = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    V, F = m.vertices.copy(), np.ascontiguousarray(m.faces, np.int64)
    if bad in ("nan", "inf"):
        V[3, 1] = np.nan if bad == "nan" else -np.inf
    elif bad == "index-high":
        F[5, 2] = len(V)
    elif bad == "index-negative":
        F[0, 0] = -1
    else:
        V[0] = (60.0, 60.0, 60.0)
    assert voxel._closed_voxels(V, F, 100.0, voxel._MAX_CELLS)[0] == 1
    error = ResourceError if bad == "huge" else MeshError
    with pytest.raises(error, match="frame 7"):
        voxel.voxelize_arrays(V, F, 0.01, name="A/body frame 7")


def _paired_reference(F) -> bool:
    """Every unordered vertex pair run as often one way as the other (a Counter of edges)."""
    from collections import Counter

    runs = Counter()
    for a, b, c in np.asarray(F).tolist():
        if a == b or b == c or c == a:
            return False
        for u, v in ((a, b), (b, c), (c, a)):
            runs[(u, v)] += 1
    return all(runs[(u, v)] == runs[(v, u)] for u, v in runs)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1),
       st.sampled_from(["sphere", "flip-one", "drop-one", "dup-flipped", "dup-same", "soup",
                        "two-spheres", "degenerate", "fan", "fan-flip"]))
def test_paired_edges_and_the_z_only_raster(seed, kind):
    """`_paired_edges` is the Counter reference on closed, flipped, holed, duplicated and random
    meshes; when it holds, every x and y sum of `_raster3` is zero, and its `paired` mode (no
    sums) gives the z crossings bit for bit and marks at least the faces the sums mark. A
    fan (a bipyramid of 7-40 sides, its apexes vertices 0 and 1) gives a vertex more edges
    than `_PAIR_SLOTS` slots: the counted buckets."""
    from mhvcsp.volumes import voxel

    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.08)
    if kind.startswith("fan"):
        sides = int(rng.integers(7, 41))
        ring = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
        rim = np.stack([0.08 * np.cos(ring), 0.08 * np.sin(ring), np.zeros(sides)], axis=1)
        nxt = 2 + (np.arange(sides) + 1) % sides
        cur = 2 + np.arange(sides)
        faces = np.vstack([np.stack([np.zeros(sides, int), cur, nxt], axis=1),
                           np.stack([np.ones(sides, int), nxt, cur], axis=1)])
        m = trimesh.Trimesh(np.vstack([[0, 0, 0.1], [0, 0, -0.1], rim]), faces, process=False)
    V = m.vertices + rng.normal(0.0, 0.004, m.vertices.shape) + rng.random(3) * 0.02
    F = np.array(m.faces)
    if kind == "fan-flip":
        F[rng.integers(len(F))] = F[rng.integers(len(F))][::-1]
    if kind == "flip-one":
        F[rng.integers(len(F))] = F[rng.integers(len(F))][::-1]
    elif kind == "drop-one":
        F = np.delete(F, rng.integers(len(F)), axis=0)
    elif kind in ("dup-flipped", "dup-same"):
        pick = F[rng.choice(len(F), 1 + rng.integers(0, 4), replace=False)]
        # dup-flipped: each picked face once more each way (paired), dup-same: once more
        F = np.vstack([F, pick, pick[:, ::-1]] if kind == "dup-flipped" else [F, pick])
    elif kind == "soup":
        V = rng.normal(0.0, 0.05, (60, 3))
        F = rng.integers(0, 60, (80, 3))
    elif kind == "two-spheres":
        F = np.vstack([F, F + len(V)])
        V = np.vstack([V, V + rng.normal(0.0, 0.03, 3)])
    elif kind == "degenerate":
        F[rng.integers(len(F)), 1] = F[0, 0]
        F[0, 1] = F[0, 0]
    F = np.ascontiguousarray(F, np.int64)
    paired = voxel._paired_edges(F, len(V))
    assert paired == _paired_reference(F)
    assert paired == (kind in ("sphere", "dup-flipped", "two-spheres", "fan"))
    G = voxel._grid_vertices(V, 0.01)
    lo, hi = voxel._bounds(G)
    zi0, zj0, znI, znJ = voxel._lattice_of(lo, hi, 0, 1)
    xi0, xj0, xnI, xnJ = voxel._lattice_of(lo, hi, 1, 2)
    yi0, yj0, ynI, ynJ = voxel._lattice_of(lo, hi, 2, 0)
    cap = 4 * znI * znJ + 1024
    bufs = [(np.empty(cap, np.int64), np.empty(cap), np.empty(cap, np.int8),
             np.empty(cap, np.int64)) for _ in range(2)]
    e = (np.empty(0, np.int64), np.empty(0), np.empty(0, np.int8), np.empty(0, np.int64))
    xw, yw = np.zeros(xnI * xnJ, np.int64), np.zeros(ynI * ynJ, np.int64)
    t3, tz = np.zeros(len(F), bool), np.zeros(len(F), bool)
    n3 = voxel._raster3(G, F, zi0, zj0, znJ, *bufs[0], xi0, xj0, xnJ, *e, yi0, yj0, ynJ, *e,
                        True, False, xw, yw, t3)[0]
    xw2, yw2 = np.zeros_like(xw), np.zeros_like(yw)
    nz = voxel._raster3(G, F, zi0, zj0, znJ, *bufs[1], xi0, xj0, xnJ, *e, yi0, yj0, ynJ, *e,
                        True, True, xw2, yw2, tz)[0]
    assert not xw2.any() and not yw2.any()
    assert nz == n3 <= cap
    for a, b in zip(*bufs):
        assert a[:n3].tobytes() == b[:n3].tobytes()
    assert not (t3 & ~tz).any()
    if paired:
        assert not xw.any() and not yw.any()
