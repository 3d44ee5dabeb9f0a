"""Renders of a finished run folder (timeline.json + result.json + edit script), and the CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from render_helpers import actor_a, actor_b, b_transform

N_FRAMES = 8


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny edited run: A walks along +x, B stands; B is placed by a fixed transform."""
    root = tmp_path_factory.mktemp("run")
    cap = root / "capture"
    for name, base in (("A", actor_a()), ("B", actor_b())):
        (cap / name).mkdir(parents=True)
        for k in range(N_FRAMES):
            m = base.copy()
            if name == "A":
                m.apply_translation([0.05 * k, 0, 0])
            m.export(cap / name / f"body_{k:04d}.ply")
    (cap / "A" / "head.csv").write_text(
        "frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n"
        + "".join(f"{k},{0.05 * k},0,1.6,1,0,0\n" for k in range(N_FRAMES)))
    script = cap / "edit.toml"
    script.write_text(
        'fps = 25\nunits = "m"\nup = "z"\n'
        '[grid]\nvoxel = 0.04\n'
        '[actors.A]\nframes = "A/body_{frame:04d}.ply"\nhead = "A/head.csv"\n'
        '[actors.B]\nframes = "B/body_{frame:04d}.ply"\ngaze = [1.0, 0.0, 0.0]\neye_height = 1.55\n'
        '[[key]]\nname = "meet"\nA = [2, 6]\nB = [2, 6]\ntype = "end&end"\n')
    from mhvcsp.inputs.script import load_script
    from mhvcsp.timeline import Timeline

    tl = Timeline.from_script(load_script(script))
    out = root / "edited"
    out.mkdir()
    m_b = b_transform(1.2, 0.1, 180.0)
    frames = [{"A": {"source": int(a), "transform": np.eye(4).tolist()},
               "B": {"source": int(b), "transform": m_b.tolist()}}
              for a, b in zip(tl.source["A"], tl.source["B"])]
    (out / "timeline.json").write_text(json.dumps({"frames": frames}))
    (out / "result.json").write_text(json.dumps({"script": str(script), "frames": len(frames)}))
    return out


def test_render_run_writes_every_view(run_dir):
    from render.images import read_image
    from render.run import render_run

    files = render_run(run_dir, views=["orbit", "first-person", "sheet", "video", "figures"],
                       size=(96, 72), frames="2:6", progress=False)
    renders = run_dir / "renders"
    assert sorted(p.name for p in files["orbit"]) == sorted(
        [f"frame_{t:04d}.{e}" for t in range(2, 6) for e in ("png", "exr")])
    assert sorted(p.name for p in files["first-person"]) == sorted(
        f"{a}_{t:04d}.png" for a in "AB" for t in range(2, 6))
    assert (renders / "sheet" / "orbit.png").is_file()
    assert {p.name for p in files["video"]} == {"orbit.mp4", "first-person_A.mp4", "first-person_B.mp4"}
    assert all(p.stat().st_size > 0 for p in files["video"])
    names = {p.name for p in files["figures"]}
    assert {"fig7_naive_vs_edited_meet.png", "fig8_first_person_meet.png",
            "fig3_mhv_t_end_meet_A.png", "fig4_labels_meet_B.png"} <= names
    index = json.loads((renders / "index.json").read_text())
    assert index["orbit"][0] == "orbit/frame_0002.png"

    img, meta = read_image(renders / "orbit" / "frame_0003.exr")
    assert meta["channels"] == ["R", "G", "B", "Z"] and meta["frame"] == 3 and meta["view"] == "orbit"
    assert meta["camera_pose"].shape == (4, 4) and img[..., 3].max() > 0
    _, meta = read_image(renders / "first-person" / "B_0004.png")
    assert meta["actor"] == "B" and meta["source_A"] == 4


def test_first_person_in_the_run_looks_at_the_other_actor(run_dir):
    from render.run import RunScene, load_run
    from render.scene import Renderer

    scene = RunScene(load_run(run_dir))
    t = 4
    for viewer, other in (("A", "B"), ("B", "A")):
        cam = scene.first_person(t, viewer)
        with Renderer(80, 60) as r:
            r.set_frame(scene.items(t))
            seg = r.segmentation(cam, {f"{viewer}/body": (255, 0, 0), f"{other}/body": (0, 255, 0)},
                                 cut=scene.head_cut(t, viewer))
        assert (seg[..., 1] == 255).mean() > 0.03, viewer
        assert (seg[..., 0] == 255).mean() < 0.01, viewer


def test_rerendering_one_view_keeps_the_others(run_dir, monkeypatch):
    import render.run
    from render.images import read_image
    from render.run import render_run

    render_run(run_dir, views=["orbit"], size=(64, 48), frames="0:2", progress=False)
    render_run(run_dir, views=["sheet"], size=(64, 48), frames="0:2", progress=False)
    assert (run_dir / "renders" / "orbit" / "frame_0000.png").is_file()
    sheet, _ = read_image(run_dir / "renders" / "sheet" / "orbit.png")
    assert sheet.shape[1] == 2 * (160 + 2) + 2  # two thumbnails in a row
    monkeypatch.setattr(render.run, "SHEET_MAX", 2)
    render_run(run_dir, views=["sheet"], size=(64, 48), frames="0:6", progress=False)
    sheet, _ = read_image(run_dir / "renders" / "sheet" / "orbit.png")
    assert sheet.shape[1] == 2 * (160 + 2) + 2  # six frames sampled down to two


def test_camera_path_view(run_dir, tmp_path):
    from render.images import read_image
    from render.run import render_run

    path = tmp_path / "cams.json"
    path.write_text(json.dumps({"cameras": [{"eye": [3, -3, 2], "target": [0.6, 0, 0.9]},
                                            {"eye": [3, 3, 2], "target": [0.6, 0, 0.9]}]}))
    files = render_run(run_dir, views=["sheet"], size=(64, 48), frames="1:3", camera_path=path,
                       progress=False)
    assert [p.name for p in files["path"]] == ["frame_0001.png", "frame_0002.png"]
    _, meta = read_image(files["path"][1])
    np.testing.assert_allclose(meta["camera_pose"][:3, 3], [3, 3, 2], atol=1e-6)
    with pytest.raises(ValueError, match="2 cameras for 3 frames"):
        render_run(run_dir, views=["sheet"], size=(64, 48), frames="0:3", camera_path=path, progress=False)


def test_render_command_and_its_errors(run_dir, tmp_path, capsys):
    from mhvcsp.cli import main

    assert main(["-q", "render", str(run_dir), "--views", "orbit", "--size", "64x48", "--frames", "0:1"]) == 0
    assert "orbit: 2 file(s)" in capsys.readouterr().out
    assert main(["-q", "render", str(run_dir), "--views", "orbt"]) != 0
    assert "did you mean 'orbit'" in capsys.readouterr().err
    assert main(["-q", "render", str(run_dir), "--frames", "50:60"]) != 0
    assert "selects no frame" in capsys.readouterr().err
    assert main(["-q", "render", str(tmp_path)]) != 0
    assert "timeline.json does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_first_person_views_of_the_synthetic_fight():
    """On the synthetic sword fight, placed by its true capture transforms, each actor's
    first-person view at the end of 'attack-guard' shows the other actor, not its own head."""
    import trimesh

    from mhvcsp.synth import frame_meshes, head_track, make_choreography
    from render.camera import first_person
    from render.scene import HeadCut, Renderer, SceneItem

    choreo = make_choreography("demo", 0)
    seg = next(i for i, s in enumerate(choreo.segments) if s.kind == "key")

    def from_file(p):  # file axes (mm, y up) -> capture (m, z up)
        p = np.asarray(p, float)
        return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1) / 1000.0

    def world_to_capture(actor):
        yaw, off = choreo.capture[actor]
        m = np.eye(4)
        m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        m[:2, 3] = off
        return m

    items, cams = [], {}
    for actor in "AB":
        f = choreo.capture_range(actor, seg)[1] - 1
        to_scene = world_to_capture("A") @ np.linalg.inv(world_to_capture(actor))
        for part, (v, faces, cols) in frame_meshes(choreo, actor, f).items():
            mesh = trimesh.Trimesh(from_file(v), faces, vertex_colors=cols, process=False)
            items.append(SceneItem(f"{actor}/{part}", mesh, to_scene))
        eye, gaze = head_track(choreo, actor)
        cams[actor] = first_person(from_file(eye[f:f + 1])[0], from_file(gaze[f:f + 1] * 1000)[0], to_scene)
    with Renderer(160, 120) as r:
        r.set_frame(items)
        for viewer, other in (("A", "B"), ("B", "A")):
            names = [it.name for it in items]
            colors = {n: (255, 0, 0) if n.startswith(viewer) else (0, 255, 0) for n in names}
            cut = HeadCut([n for n in names if n.startswith(viewer)], cams[viewer].eye)
            seg_img = r.segmentation(cams[viewer], colors, cut=cut)
            assert (seg_img[..., 1] == 255).mean() > 0.03, viewer
            assert (seg_img[..., 0] == 255).mean() < 0.25, viewer  # own arms and sword may show


def test_fig7_marks_the_ray_contact_points(run_dir, tmp_path):
    """The contact positions of result.json (A's capture coordinates) become one yellow item
    moved with A; without positions there is none."""
    import shutil

    from render.run import CONTACT_COLOR, RunScene, _contact_markers, load_run

    out = tmp_path / "edited"
    shutil.copytree(run_dir, out, ignore=shutil.ignore_patterns("renders"))
    result = json.loads((out / "result.json").read_text())
    pts = [[0.5, 0.0, 1.2], [0.6, 0.1, 1.3]]
    result["metrics"] = {"key": [{"name": "meet", "contact": {"points": 2, "positions": pts}}]}
    (out / "result.json").write_text(json.dumps(result))
    scene = RunScene(load_run(out))
    items = _contact_markers(scene, "meet", 3)
    assert len(items) == 1 and items[0].color == CONTACT_COLOR
    lo, hi = items[0].mesh.bounds
    r = 1.5 * 0.04
    np.testing.assert_allclose(lo, np.min(pts, axis=0) - r, atol=1e-6)
    np.testing.assert_allclose(hi, np.max(pts, axis=0) + r, atol=1e-6)
    np.testing.assert_allclose(items[0].transform, scene.run.transform["A"][3])
    assert _contact_markers(scene, "other", 3) == []
