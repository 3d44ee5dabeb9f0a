"""The frame store of the transitional frames (issue 20): roots as triangle sums, voxels on
demand, frames far apart never voxelised.

Closed analytic meshes: a box's and a tetrahedron's volume and centroid in closed form, also
with a face removed (the capped hole is planar, so still exact) and far from the origin. The
synthetic capture: the triangle-sum root of real frames (hole frames included) within
`ROOT_TOLERANCE_M` of the voxel centroid that METHOD.md section 0 defines. Property: the
store's on-demand voxels and the overlap check with box culling equal the eager ones.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.geometry.rigid import transform_4x4
from mhvcsp.volumes.frames import (ROOT_TOLERANCE_M, FrameStore, directions, frame_shapes,
                                   frame_voxels, mesh_moments)
from mhvcsp.volumes.mhv import frame_roots

PITCH = 0.01


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation(0.5 * (lo + hi))
    return m


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (40.0, -25.0, 3.0)])
def test_box_volume_and_centroid_exact(offset):
    lo, hi = np.array([0.1, -0.2, 0.0]) + offset, np.array([0.5, 0.1, 1.7]) + offset
    vol, m1 = mesh_moments(_box(lo, hi).vertices, _box(lo, hi).faces)
    assert vol == pytest.approx(np.prod(hi - lo), rel=1e-12)
    np.testing.assert_allclose(m1 / vol, 0.5 * (lo + hi), atol=1e-9)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (40.0, -25.0, 3.0)])
def test_box_with_a_side_removed_is_capped_exactly(offset):
    lo, hi = np.array([0.1, -0.2, 0.0]) + offset, np.array([0.5, 0.1, 1.7]) + offset
    m = _box(lo, hi)
    side = np.flatnonzero(np.isclose(m.face_normals[:, 0], 1.0))
    assert len(side) == 2
    faces = np.delete(m.faces, side, axis=0)   # a square hole: the capture is not watertight
    vol, m1 = mesh_moments(m.vertices, faces)
    assert vol == pytest.approx(np.prod(hi - lo), rel=1e-12)
    np.testing.assert_allclose(m1 / vol, 0.5 * (lo + hi), atol=1e-9)


def test_tetrahedron_and_two_disjoint_boxes():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    tet = trimesh.Trimesh(p, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], process=False)
    vol, m1 = mesh_moments(tet.vertices, tet.faces)
    assert vol == pytest.approx(1.0, rel=1e-12)                      # 1 * 2 * 3 / 6
    np.testing.assert_allclose(m1 / vol, p.mean(axis=0), atol=1e-12)
    a, b = _box([0, 0, 0], [1, 1, 1]), _box([3, 0, 0], [4, 1, 2])
    both = trimesh.util.concatenate([a, b])
    vol, m1 = mesh_moments(both.vertices, both.faces)
    assert vol == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_allclose(m1 / vol, (np.array([0.5, 0.5, 0.5]) + 2 * np.array([3.5, 0.5, 1.0])) / 3,
                               atol=1e-12)


def test_ball_root_agrees_with_the_voxel_centroid():
    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.2).apply_translation([1.234, -0.5, 0.9])
    actor = SimpleNamespace(name="A", parts={"body": [ball]}, head=None)
    voxel = frame_roots(actor, [0], pitch=PITCH)[0]
    shape = frame_shapes(actor, [0], workers=1)[0]
    np.testing.assert_allclose(shape.root, [1.234, -0.5, 0.9], atol=1e-9)
    assert np.linalg.norm(shape.root - voxel) < 0.1 * PITCH


def _synthetic_actor(actor: str, frames):
    from mhvcsp.synth import make_choreography
    from mhvcsp.synth.capture import frame_meshes, hole_frames
    from mhvcsp.synth.humanoid import PARTS

    choreo = make_choreography("demo", 0)
    holes = sorted(hole_frames(choreo, actor))
    frames = sorted(set(frames) | set(holes[:2]))
    parts = {p: [None] * (max(frames) + 1) for p in PARTS}
    for f in frames:
        for p, (v, faces, _) in frame_meshes(choreo, actor, f).items():
            v = np.asarray(v, float) / 1000.0
            v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)     # file axes (y up) -> z up
            parts[p][f] = trimesh.Trimesh(v, faces, process=False)
    return SimpleNamespace(name=actor, parts=parts, head=None), frames, holes


@pytest.mark.parametrize("actor", ["A", "B"])
def test_synthetic_frames_root_within_tolerance_of_the_voxel_centroid(actor):
    """Real frames: non-watertight bodies (hole frames), a glove overlapping the hand (counted
    twice by the sum, once by the voxels: the main difference, about 2 mm)."""
    act, frames, holes = _synthetic_actor(actor, [0, 17, 40, 77])
    assert set(holes[:2]) <= set(frames)
    voxel = frame_roots(act, frames, pitch=PITCH, workers=1)
    shapes = frame_shapes(act, frames, workers=1)
    err = np.array([np.linalg.norm(shapes[f].root - r) for f, r in zip(frames, voxel)])
    assert err.max() < ROOT_TOLERANCE_M, dict(zip(frames, np.round(err * 1000, 2)))
    for f in frames:   # the parts' boxes hold their vertices
        for p, m in act.parts.items():
            np.testing.assert_allclose(shapes[f].boxes[p], m[f].bounds)


def test_store_voxels_on_demand_equal_the_eager_ones():
    act, frames, _ = _synthetic_actor("A", [5, 30])
    store = FrameStore({"A": act}, {"A": frame_shapes(act, frames, workers=1)}, PITCH)
    eager = frame_voxels(act, frames, pitch=PITCH, workers=1)
    for f in frames:
        lazy = store["A"][f]
        assert not lazy.runs._memo                       # nothing voxelised yet
        for p in act.parts:
            np.testing.assert_array_equal(lazy.runs[p], eager[f].runs[p])
        np.testing.assert_array_equal(lazy.voxels(None), eager[f].voxels(None))
        assert np.array_equal(store.root(act.name, f), lazy.root)


def test_overlap_with_box_culling_equals_the_eager_check():
    """Two balls (one actor each) moved by the transforms: near frames overlap, far frames are
    0 without voxels; the volumes equal the eager FrameVoxels check."""
    from mhvcsp.overlap import FrameSource, check_frames

    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    n = 6
    actors = {a: SimpleNamespace(name=a, parts={"body": [ball] * n}, head=None) for a in "AB"}
    timeline = SimpleNamespace(n_frames=n, keys=[], source={a: np.arange(n) for a in "AB"})
    eager = {a: frame_voxels(actors[a], range(n), pitch=PITCH, workers=1) for a in "AB"}
    store = FrameStore(actors, {a: frame_shapes(actors[a], range(n), workers=1) for a in "AB"},
                       PITCH)
    gaps = np.array([0.1, 0.3, 0.39, 0.41, 1.0, 5.0])     # centre distances, metres
    transforms = {"A": transform_4x4(np.zeros((n, 3))),
                  "B": transform_4x4(np.c_[np.full(n, 30.0), gaps, np.zeros(n)])}
    v_eager, _ = check_frames(FrameSource(timeline, [], eager, PITCH), transforms, range(n), [])
    v_store, _ = check_frames(FrameSource(timeline, [], store, PITCH), transforms, range(n), [])
    np.testing.assert_array_equal(v_store, v_eager)
    assert v_eager[0] > 0 and v_eager[-1] == 0
    far = [f for f in range(n) if gaps[f] > 0.4 + 2 * PITCH]
    assert far and all(not store[a][f].runs._memo for a in "AB" for f in far)


def _slab(length, width, turn_deg, centre):
    """A box `length` x `width` x 1 m standing on the ground, turned about z."""
    m = trimesh.creation.box(extents=[length, width, 1.0])
    m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(turn_deg), [0, 0, 1]))
    return m.apply_translation([centre[0], centre[1], 0.5])


def test_diagonal_slabs_side_by_side_are_culled_by_their_polygons():
    """Two long slabs at 45 degrees, 5 cm apart across their long sides: their bounding boxes
    overlap by most of their area, their ground polygons do not; the check gives 0 without
    voxels, and 5 cm closer they overlap and are voxelised."""
    from mhvcsp.overlap import FrameSource, check_frames

    n = 2
    a = _slab(1.0, 0.1, 45.0, (0.0, 0.0))
    b = _slab(1.0, 0.1, 45.0, (0.0, 0.0))
    actors = {"A": SimpleNamespace(name="A", parts={"body": [a] * n}, head=None),
              "B": SimpleNamespace(name="B", parts={"body": [b] * n}, head=None)}
    timeline = SimpleNamespace(n_frames=n, keys=[], source={x: np.arange(n) for x in "AB"})
    store = FrameStore(actors, {x: frame_shapes(actors[x], range(n), workers=1) for x in "AB"},
                       PITCH)
    np.testing.assert_allclose(store.extents("A", 0, "body"),               # support values
                               (a.vertices[:, :2] @ directions().T).max(axis=0), atol=1e-12)
    across = np.array([-1.0, 1.0]) / np.sqrt(2)            # normal of the long sides
    shift = np.array([0.15, 0.05])[:, None] * across       # 5 cm gap, then 5 cm overlap
    transforms = {"A": transform_4x4(np.zeros((n, 3))),
                  "B": transform_4x4(np.c_[np.zeros(n), shift])}
    eager = {x: frame_voxels(actors[x], range(n), pitch=PITCH, workers=1) for x in "AB"}
    v_store, _ = check_frames(FrameSource(timeline, [], store, PITCH), transforms, range(n), [])
    v_eager, _ = check_frames(FrameSource(timeline, [], eager, PITCH), transforms, range(n), [])
    np.testing.assert_array_equal(v_store, v_eager)
    assert v_eager[0] == 0 and v_eager[1] > 0
    assert not store["A"][0].runs._memo and not store["B"][0].runs._memo
    assert store["A"][1].runs._memo


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_overlap_with_polygon_culling_equals_the_eager_check(seed):
    """Random turned slabs (one actor each), random turns about z and shifts near contact: the
    culled check (boxes, then ground polygons) equals the eager one on every frame."""
    from mhvcsp.overlap import FrameSource, check_frames

    rng = np.random.default_rng(seed)
    n = 4
    meshes = {x: [_slab(*rng.uniform([0.2, 0.05], [1.0, 0.4]), rng.uniform(0, 180),
                        rng.uniform(-0.2, 0.2, 2)) for _ in range(n)] for x in "AB"}
    actors = {x: SimpleNamespace(name=x, parts={"body": meshes[x]}, head=None) for x in "AB"}
    timeline = SimpleNamespace(n_frames=n, keys=[], source={x: np.arange(n) for x in "AB"})
    store = FrameStore(actors, {x: frame_shapes(actors[x], range(n), workers=1) for x in "AB"},
                       PITCH)
    eager = {x: frame_voxels(actors[x], range(n), pitch=PITCH, workers=1) for x in "AB"}
    transforms = {x: transform_4x4(np.c_[rng.uniform(-180, 180, n), rng.uniform(-0.6, 0.6, (n, 2))])
                  for x in "AB"}
    v_store, _ = check_frames(FrameSource(timeline, [], store, PITCH), transforms, range(n), [])
    v_eager, _ = check_frames(FrameSource(timeline, [], eager, PITCH), transforms, range(n), [])
    np.testing.assert_array_equal(v_store, v_eager)


def test_rerun_from_the_cache_gives_the_same_roots(reach_run, tmp_path):
    """The frame shapes come back from ``DIR/cache`` on a second run into the same folder: the
    roots and the whole result stay the same."""
    import json
    import shutil

    from mhvcsp.cli import main

    script, out = reach_run
    again = tmp_path / "again"
    shutil.copytree(out, again)
    shapes = list((again / "cache" / "frames").glob("*.npz"))
    assert shapes and all("boxes" in np.load(f).files for f in shapes)
    assert main(["-q", "edit", str(script), "--out", str(again), "--workers", "1"]) == 0
    assert (out / "roots.json").read_bytes() == (again / "roots.json").read_bytes()
    a, b = (json.loads((d / "result.json").read_text()) for d in (out, again))
    for r in (a, b):
        r.pop("timing")
        for k in r["key"]:
            k.pop("seconds")
    assert a == b


def test_roots_loaded_beside_the_choice_equal_the_ones_loaded_here(reach_run, tmp_path):
    """With two workers the frame shapes are loaded on a process beside the DP and the
    refinement (`mhvcsp.edit._frame_store_beside`); with one, here: the same roots and result."""
    import json

    from mhvcsp.cli import main

    script, out = reach_run
    two = tmp_path / "two"
    assert main(["-q", "edit", str(script), "--out", str(two), "--workers", "2"]) == 0
    assert (out / "roots.json").read_bytes() == (two / "roots.json").read_bytes()
    a, b = (json.loads((d / "result.json").read_text()) for d in (out, two))
    for r in (a, b):
        r.pop("timing")
        for k in r["key"]:
            k.pop("seconds")
        for c in r.get("collisions") or []:
            c.pop("seconds", None)
    assert a == b
