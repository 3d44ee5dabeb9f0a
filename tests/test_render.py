"""Renderer, cameras, figures and image regression (golden images at 160x120)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from render_helpers import EYE_A, GAZE_A, SIZE, b_transform, check_golden, sweep_mhv, two_actor_items

from render.camera import Camera, first_person, load_camera_path, look_at, orbit

FREE_VIEWS = {
    "front": Camera((4.0, -3.0, 2.2), (0.7, 0.1, 0.9)),
    "side": Camera((0.7, 5.0, 1.4), (0.7, 0.1, 0.9)),
}


@pytest.fixture(scope="module")
def renderer():
    from render.scene import Renderer

    with Renderer(*SIZE) as r:
        r.set_frame(two_actor_items())
        yield r


# -- import hygiene ----------------------------------------------------------------------

def test_importing_mhvcsp_and_render_does_not_import_opengl():
    code = ("import sys, mhvcsp, mhvcsp.cli, render, render.camera, render.compare\n"
            "bad = [m for m in sys.modules if m.startswith(('OpenGL', 'pyrender'))]\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- cameras -----------------------------------------------------------------------------

def test_look_at_is_a_rotation_looking_at_the_target():
    pose = look_at((3, -2, 1.5), (0, 0, 1))
    r = pose[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    view = -r[:, 2]
    np.testing.assert_allclose(view, -np.array([3, -2, 0.5]) / np.linalg.norm([3, -2, 0.5]))
    assert r[2, 0] == pytest.approx(0.0, abs=1e-12)  # no roll: image x stays horizontal
    straight_down = look_at((0, 0, 5), (0, 0, 0))  # parallel to up: falls back, stays valid
    np.testing.assert_allclose(straight_down[:3, :3].T @ straight_down[:3, :3], np.eye(3), atol=1e-12)


def test_camera_projects_its_target_to_the_image_centre():
    cam = Camera((2, 1, 3), (0.5, -0.2, 0.4), yfov=50)
    np.testing.assert_allclose(cam.project([cam.target], 160, 120), [[80, 60]], atol=1e-9)


def test_orbit_cameras_circle_the_centre():
    cams = orbit((1, 2, 0.9), radius=3.0, height=1.0, n=8)
    eyes = np.array([c.eye for c in cams])
    np.testing.assert_allclose(np.hypot(eyes[:, 0] - 1, eyes[:, 1] - 2), 3.0)
    np.testing.assert_allclose(eyes[:, 2], 1.9)
    az = np.degrees(np.arctan2(eyes[:, 1] - 2, eyes[:, 0] - 1)) % 360
    np.testing.assert_allclose(np.diff(az) % 360, 45.0)


def test_camera_path_from_csv_and_json(tmp_path):
    csv = tmp_path / "path.csv"
    csv.write_text("frame,eye_x,eye_y,eye_z,target_x,target_y,target_z,yfov\n"
                   "0,3,0,1.5,0,0,1,40\n1,0,3,1.5,0,0,1,50\n")
    js = tmp_path / "path.json"
    js.write_text(json.dumps({"cameras": [{"eye": [3, 0, 1.5], "target": [0, 0, 1], "yfov": 40},
                                          {"eye": [0, 3, 1.5], "target": [0, 0, 1], "yfov": 50}]}))
    a, b = load_camera_path(csv), load_camera_path(js)
    assert [c.eye for c in a] == [c.eye for c in b] == [(3, 0, 1.5), (0, 3, 1.5)]
    assert [c.yfov for c in a] == [40, 50]
    bad = tmp_path / "bad.csv"
    bad.write_text("eye_x,eye_y\n1,2\n")
    with pytest.raises(ValueError, match="camera 0.*eye and target"):
        load_camera_path(bad)


def test_first_person_camera_follows_the_edit_transform():
    m = b_transform(2.0, -1.0, 90.0)
    cam = first_person((0.1, 0.0, 1.6), (1.0, 0.0, 0.0), m, yfov=60)
    np.testing.assert_allclose(cam.eye, (2.0, -0.9, 1.6), atol=1e-12)
    np.testing.assert_allclose(np.subtract(cam.target, cam.eye), (0, 1, 0), atol=1e-12)
    assert cam.znear == pytest.approx(0.12) and cam.yfov == 60


# -- renderer ----------------------------------------------------------------------------

def test_depth_and_silhouette_match_closed_form():
    import trimesh

    from render.scene import Renderer, SceneItem

    box = trimesh.creation.box(extents=[1, 1, 1])
    cam = Camera((0.0, -5.0, 0.5), (0.0, 0.0, 0.5), yfov=40)
    with Renderer(*SIZE, ground=False) as r:
        lift = np.eye(4)
        lift[2, 3] = 0.5
        r.set_frame([SceneItem("A", box, lift)])
        v = r.render(cam)
        seg = r.segmentation(cam, {"A": (255, 0, 0)})
    assert v.depth[60, 80] == pytest.approx(4.5, abs=2e-3)  # front face at y = -0.5
    assert v.depth[2, 2] == 0.0
    # the front face spans +-0.5 m at 4.5 m: half width in pixels f * 0.5 / 4.5
    f = 0.5 * SIZE[1] / math.tan(math.radians(20))
    cols = np.flatnonzero((seg[60, :, 0] == 255))
    assert cols.size == pytest.approx(2 * f * 0.5 / 4.5, abs=2)
    assert abs(cols.mean() - 79.5) < 1.0


def test_rendering_is_deterministic_and_nodes_are_reused(renderer):
    a = renderer.render(FREE_VIEWS["front"]).color
    nodes = dict(renderer._nodes)
    renderer.set_frame(two_actor_items())
    assert renderer._nodes == nodes  # same nodes, new meshes
    np.testing.assert_array_equal(renderer.render(FREE_VIEWS["front"]).color, a)


def test_items_can_be_hidden_and_the_frame_replaced(renderer):
    full = renderer.segmentation(FREE_VIEWS["front"], {"A": (255, 0, 0), "B": (0, 255, 0)})
    assert (full[..., 0] == 255).sum() > 200 and (full[..., 1] == 255).sum() > 200
    only_b = renderer.render(FREE_VIEWS["front"], hide=["A"]).color
    assert not np.array_equal(only_b, renderer.render(FREE_VIEWS["front"]).color)


def test_closed_renderer_refuses_to_render():
    from render.scene import Renderer

    r = Renderer(16, 12)
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.render(FREE_VIEWS["front"])


def test_invalid_inputs_are_rejected_with_the_fix():
    from render.scene import SceneItem

    with pytest.raises(ValueError, match="4x4"):
        SceneItem("A", None, np.eye(3))
    with pytest.raises(ValueError, match="field of view"):
        Camera((0, 0, 1), (1, 0, 1), yfov=0)


@pytest.mark.parametrize("actor", ["A", "B"])
def test_first_person_view_sees_the_other_actor(actor):
    """Segmentation pass: from each actor's eye the other covers a real part of the image; the
    viewer's own head is left out (A: a sphere around the eye, clipped by the near plane; B: the
    eye deep inside a box, which needs the head cut)."""
    from render.scene import HeadCut, Renderer, SceneItem

    from render_helpers import actor_a, actor_b

    m_b = b_transform(1.4, 0.2, 180.0)  # B faces A
    eye_b, gaze_b = np.array([0.0, 0.0, 1.55]), np.array([1.0, 0.0, -0.05])
    items = [SceneItem("A", actor_a()), SceneItem("B", actor_b(), m_b)]
    cam = first_person(EYE_A, GAZE_A) if actor == "A" else first_person(eye_b, gaze_b, m_b)
    other = "B" if actor == "A" else "A"
    colors = {actor: (255, 0, 0), other: (0, 255, 0)}
    with Renderer(*SIZE) as r:
        r.set_frame(items)
        seg = r.segmentation(cam, colors, cut=HeadCut([actor], cam.eye, 0.25))
        uncut = r.segmentation(cam, colors)
        color = r.render(cam, cut=HeadCut([actor], cam.eye, 0.25)).color
    n = SIZE[0] * SIZE[1]
    assert (seg[..., 1] == 255).sum() > 0.05 * n
    assert (seg[..., 0] == 255).sum() < 0.01 * n
    if actor == "B":  # without the cut B sees the inside of its own box
        assert (uncut[..., 0] == 255).sum() > 0.5 * n
    assert (color != 255).any(axis=2).mean() > 0.05  # the colour pass draws the same view


# -- image regression --------------------------------------------------------------------

@pytest.mark.parametrize("view", sorted(FREE_VIEWS))
def test_golden_two_actor_frame(request, renderer, view):
    check_golden(request, f"two_actors_{view}", renderer.render(FREE_VIEWS[view]).color)


def test_golden_first_person(request, renderer):
    check_golden(request, "first_person_A", renderer.render(first_person(EYE_A, GAZE_A)).color)


def test_golden_mhv_views(request):
    from render.figures import render_mhv

    mhv = sweep_mhv()
    check_golden(request, "mhv_t_end", render_mhv(mhv, size=SIZE, title=""))
    check_golden(request, "mhv_labels", render_mhv(mhv, color_by="labels", size=SIZE, title=""))


def test_mhv_view_drawn_by_a_shared_renderer_is_the_same(renderer):
    """The demo draws Figs. 3 and 4 with the renderer of its frames (one GL context): the
    same picture as a fresh renderer's, and the frame drawn after it is unchanged too."""
    from render.figures import render_mhv

    mhv = sweep_mhv()
    items = renderer.items
    before = renderer.render(FREE_VIEWS["front"]).color
    for by in ("t_end", "labels"):
        fresh = render_mhv(mhv, color_by=by, size=SIZE, title="")
        shared = render_mhv(mhv, color_by=by, size=SIZE, title="", renderer=renderer)
        assert np.abs(fresh.astype(int) - shared.astype(int)).max() <= 1
        assert (fresh != 255).any()
    renderer.set_frame(items)
    assert np.array_equal(renderer.render(FREE_VIEWS["front"]).color, before)


# -- figures -----------------------------------------------------------------------------

def test_label_colours_follow_the_definition():
    """Sweep: the first slab is start, the last end, the rest lateral (e_t = 0); with e_t = 11
    every voxel is start and end."""
    from render.figures import LABEL_COLORS, mhv_label_mesh, mhv_t_end_mesh

    mhv = sweep_mhv()
    mesh = mhv_label_mesh(mhv)
    cols = np.unique(mesh.visual.vertex_colors[:, :3], axis=0)
    expect = {tuple(np.rint(np.array(LABEL_COLORS[b]) * 255).astype(int)) for b in (1, 2, 4)}
    assert {tuple(c) for c in cols} == expect
    all_tol = mhv_label_mesh(mhv, frames_tol=11)
    assert {tuple(c) for c in np.unique(all_tol.visual.vertex_colors[:, :3], axis=0)} == {
        tuple(np.rint(np.array(LABEL_COLORS[3]) * 255).astype(int))}
    t_end = mhv_t_end_mesh(mhv)
    assert len(t_end.faces) == len(mesh.faces)
    # the +x face of the final slab has t_end = T_end: the colormap's top colour
    import matplotlib

    top = np.rint(np.array(matplotlib.colormaps["viridis"](1.0)[:3]) * 255).astype(int)
    xmax = t_end.vertices[:, 0].max()
    on_top = np.isclose(t_end.vertices[:, 0], xmax)
    assert (t_end.visual.vertex_colors[on_top, :3] == top).all()


def test_contact_sheet_grid_and_labels():
    from render.figures import contact_sheet

    imgs = [np.full((30, 40, 3), 40 * i, np.uint8) for i in range(5)]
    sheet = contact_sheet(imgs, [f"frame {i}" for i in range(5)], columns=3, thumb_width=20)
    assert sheet.shape == (2 * (15 + 2) + 2, 3 * (20 + 2) + 2, 3)
    unlabelled = contact_sheet(imgs, None, columns=3, thumb_width=20)
    assert (unlabelled[2 + 17 + 10, 2 + 10] == 120).all()  # thumbnail 3 (row 1, col 0), centre
    assert not np.array_equal(sheet, unlabelled)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 40), st.integers(1, 60))
def test_vertex_normals_agree_with_a_plain_loop(seed, n_vertices, n_faces):
    from render.scene import vertex_normals

    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n_vertices, 3))
    f = np.array([rng.choice(n_vertices, 3, replace=False) for _ in range(n_faces)])
    slow = np.zeros((n_vertices, 3))
    for a, b, c in f:
        n = np.cross(v[b] - v[a], v[c] - v[a])  # length = twice the area: area weighting
        for i in (a, b, c):
            slow[i] += n
    norm = np.linalg.norm(slow, axis=1, keepdims=True)
    slow = np.where(norm > 1e-12, slow / np.where(norm > 0, norm, 1), 0)
    fast = vertex_normals(v, f)
    ok = norm[:, 0] > 1e-6
    np.testing.assert_allclose(fast[ok], slow[ok], atol=1e-5)
    assert np.all(fast[norm[:, 0] == 0] == 0)


def test_head_cut_removes_exactly_the_triangles_near_the_eye():
    import trimesh

    from render.scene import HeadCut, _primitive_mesh, _without_sphere

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    shift = np.eye(4)
    shift[:3, 3] = [5.0, 0.0, 0.0]
    center = np.array([6.0, 0.0, 0.0])  # the sphere's +x pole in scene coordinates
    cut = _without_sphere(_primitive_mesh(sphere, (0.5, 0.5, 0.5)), shift, HeadCut(["A"], center, 0.5))
    kept = np.asarray(cut.primitives[0].indices, dtype=np.int64).reshape(-1, 3)
    tri = sphere.vertices[sphere.faces] + [5.0, 0, 0]
    mid = tri.mean(axis=1)
    reach = np.linalg.norm(tri - mid[:, None], axis=2).max(axis=1)
    expect = np.linalg.norm(mid - center, axis=1) > 0.5 + reach
    assert len(kept) == expect.sum() < len(sphere.faces)
    dist = np.linalg.norm(sphere.vertices[kept.reshape(-1)] + [5.0, 0, 0] - center, axis=1)
    assert dist.min() > 0.5
    assert _without_sphere(_primitive_mesh(sphere, None), np.eye(4), HeadCut(["A"], (0, 0, 0), 5.0)) is None
