"""Tests of the synthetic two-actor capture (mhvcsp.synth)."""
from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from mhvcsp import synth
from mhvcsp.inputs import capsules as cs
from mhvcsp.synth.capture import hole_frames


@pytest.fixture(scope="module")
def demo():
    return synth.make_choreography("demo", 0)


@pytest.fixture(scope="module")
def demo_truth(demo):
    return synth.ground_truth(demo)


# -- the choreography ---------------------------------------------------------------------


def test_demo_and_paper_sizes():
    demo = synth.make_choreography("demo", 0)
    assert 100 <= demo.n_timeline <= 150
    assert [k.design.type for k in demo.keys] == [
        "end&end", "start&start", "lateral&lateral", "end&lateral"]
    paper = synth.make_choreography("paper", 3)
    assert paper.n_timeline == 425
    assert len(paper.keys) == 9
    types = {(k.design.type, k.design.mode) for k in paper.keys}
    assert {("end&start", None), ("end&end", None), ("lateral&lateral", "never"),
            ("end&lateral", None), ("start&start", None), ("start&lateral", None),
            ("lateral&lateral", "always")} <= types
    with pytest.raises(ValueError, match="size"):
        synth.make_choreography("huge", 0)


def test_tempos_and_time_maps(demo):
    for s in demo.segments:
        for a in "AB":
            n = s.lengths[a]
            # rounding of short segments aside, each tempo is within 0.75x-1.35x
            assert 0.75 * s.length - 0.5 <= n <= 1.35 * s.length + 0.5 or n == 2
    for a in "AB":
        t = np.array([demo.source_time(a, f) for f in range(demo.n_frames(a))])
        assert t[0] == 0 and t[-1] == demo.n_true - 1
        assert np.all(np.diff(t) > 0)
        corr = demo.correspondence(a)
        assert len(corr) == demo.n_true
        assert np.all(np.abs(t[corr] - np.arange(demo.n_true)) <= 1.0)
        for i, s in enumerate(demo.segments):   # segment ends are shown exactly
            lo, hi = demo.capture_range(a, i)
            assert demo.source_time(a, lo) == s.start
            assert demo.source_time(a, hi - 1) == s.start + s.length - 1


def test_actors_differ_and_walk_between_keys(demo):
    assert demo.builds["A"].height != demo.builds["B"].height
    for i, s in enumerate(demo.segments):
        if s.name != "walk":
            continue
        for a in "AB":
            p0 = demo.pose(a, s.start).root
            p1 = demo.pose(a, s.start + s.length - 1).root
            assert np.hypot(*(p1 - p0)) > 0.3, (i, a)


def test_frame_meshes_unstructured_and_in_range(demo):
    counts = []
    for f in (40, 41, 42):
        m = synth.frame_meshes(demo, "A", f)
        counts.append(len(m["body"][0]))
        assert 20_000 <= len(m["body"][1]) <= 60_000
        assert m["body"][2].dtype == np.uint8
    assert len(set(counts)) == 3
    mb = synth.frame_meshes(demo, "B", 40)
    assert 20_000 <= len(mb["body"][1]) <= 60_000


def test_file_axes_and_units_round_trip(demo, tmp_path):
    """A frame written in mm, y up, read back by the loader, lies on the capture-frame SDF and
    maps into the world where the scene says."""
    from mhvcsp.inputs.sequence import load_mesh

    frame = 50
    meshes = synth.frame_meshes(demo, "B", frame)
    for part, (v, f, c) in meshes.items():
        path = tmp_path / f"{part}.ply"
        synth.write_ply(path, v, f, c)
        mesh = load_mesh(path, units="mm", up="y")
        u = demo.source_time("B", frame)
        caps = demo.parts_at("B", u)[part][0]
        blend = demo.builds["B"].blend if part == "body" else 0.0
        assert np.abs(cs.capsule_sdf(mesh.vertices, caps, blend=blend)).max() < 0.004
        # back to the world with the inverse capture transform: the world-frame capsules
        world = np.linalg.inv(demo.capture_matrix("B"))
        wv = mesh.vertices @ world[:3, :3].T + world[:3, 3]
        wcaps = demo.parts_at("B", u, frame="world")[part][0]
        assert np.abs(cs.capsule_sdf(wv, wcaps, blend=blend)).max() < 0.004
        if part == "body":
            assert mesh.visual.vertex_colors.shape[0] == len(mesh.vertices)


def test_holes_are_punched_in_a_few_frames(demo):
    import trimesh

    holes = hole_frames(demo, "A")
    assert 1 <= len(holes) <= 5
    f = sorted(holes)[0]
    v, fa, _ = synth.frame_meshes(demo, "A", f)["body"]
    assert not trimesh.Trimesh(v, fa, process=False).is_watertight
    v, fa, _ = synth.frame_meshes(demo, "A", f + 1)["body"]
    assert trimesh.Trimesh(v, fa, process=False).is_watertight


def test_head_track_is_at_the_eyes(demo):
    from mhvcsp.inputs.sequence import convert_directions, convert_points

    eye, gaze = synth.head_track(demo, "A")
    assert eye.shape == (demo.n_frames("A"), 3)
    np.testing.assert_allclose(np.linalg.norm(gaze, axis=1), 1.0, atol=1e-5)
    f = 30
    e = convert_points(eye[f:f + 1], units="mm", up="y")[0]
    g = convert_directions(gaze[f:f + 1], up="y")[0]
    caps = demo.parts_at("A", demo.source_time("A", f))["body"][0]
    d_eye = cs.capsule_sdf(e[None], caps, blend=demo.builds["A"].blend)[0]
    assert -0.03 < d_eye < 0.0      # just inside the head, at its front
    assert abs(g[2]) < 0.2          # looking ahead, slightly down


# -- ground truth ---------------------------------------------------------------------------


def test_truth_pose_equals_true_relative_transform(demo, demo_truth):
    rel = demo.relative_matrix()
    for k, e in enumerate(demo_truth["key"]):
        cb = np.array(e["root_B"])
        q = np.array([[0.3, -0.2, 1.0], [1.0, 2.0, 0.5], cb])
        c, s = math.cos(math.radians(e["phi"])), math.sin(math.radians(e["phi"]))
        R = np.array([[c, -s], [s, c]])
        mine = np.c_[(q[:, :2] - cb[:2]) @ R.T + [e["x"], e["y"]], q[:, 2]]
        np.testing.assert_allclose(mine, q @ rel[:3, :3].T + rel[:3, 3], atol=1e-9)
        assert 0 <= e["phi"] < 360
        d = np.array([e["x"], e["y"]]) - np.array(e["root_A"])[:2]
        assert e["L"] == pytest.approx(np.hypot(*d))
        # the actors face each other in every key segment
        assert abs(e["theta_A"]) < 30 and abs(e["theta_B"]) < 30
        g = e["grid_pose"]
        assert (g["x"] - e["root_A"][0]) / 0.01 == pytest.approx(round((g["x"] - e["root_A"][0]) / 0.01), abs=1e-6)
        assert abs(g["x"] - e["x"]) <= 0.005 + 1e-9 and g["phi"] % 2 == pytest.approx(0, abs=1e-9)


def test_truth_fields(demo_truth, demo):
    assert [k["name"] for k in demo_truth["key"]] == [k.name for k in demo.keys]
    assert demo_truth["frames"]["timeline"] == demo.n_timeline
    assert sum(s["timeline"][1] - s["timeline"][0] for s in demo_truth["segments"]) == demo.n_timeline
    assert len(demo_truth["correspondence"]["A"]) == demo.n_true
    for key in ("x", "y", "phi", "L", "theta_A", "theta_B"):
        assert all(isinstance(k[key], float) for k in demo_truth["key"])


def test_attack_guard_holds_at_truth_and_fails_elsewhere(demo, demo_truth):
    """The reference check passes at the true placement and can fail (moved B)."""
    i = [j for j, s in enumerate(demo.segments) if s.kind == "key"][0]
    vox = {(a, i): synth.segment_voxels(demo, a, i) for a in "AB"}
    ok = synth.check_key(demo, 0, voxels=vox)
    assert ok.ok and ok.contacts > 0, ok
    e = demo_truth["key"][0]
    d = np.array([e["x"], e["y"]]) - np.array(e["root_A"])[:2]
    d /= np.hypot(*d)
    far = synth.check_key(demo, 0, voxels=vox,
                          pose={"x": e["x"] + 0.6 * d[0], "y": e["y"] + 0.6 * d[1], "phi": e["phi"]})
    assert far.contacts == 0 and not far.ok
    near = synth.check_key(demo, 0, voxels=vox,
                           pose={"x": e["x"] - 0.25 * d[0], "y": e["y"] - 0.25 * d[1], "phi": e["phi"]})
    assert not near.ok and (near.violations > 0 or any(near.overlaps.values()))


@pytest.mark.slow
@pytest.mark.parametrize("size", ["demo", "paper"])
def test_every_key_holds_at_truth_and_grid_pose(size):
    c = synth.make_choreography(size, 0)
    truth = synth.ground_truth(c)
    for k, e in enumerate(truth["key"]):
        for pose in (None, e["grid_pose"]):
            r = synth.check_key(c, k, pose=pose)
            assert r.ok, (e["name"], pose, r)


@pytest.mark.slow
def test_demo_keys_are_one_directional(demo):
    """METHOD.md 2 asks key segments to be one-directional: in every demo key, on the exact
    voxels of the signed distance field (no capture flicker), at most 0.2 % of any part's voxels
    are occupied in more than one interval of frames after the closing. The paper's designs
    of dodge (a folded arm unfolds: 0.53 % of A's body) and punch (B slides 0.23 m sideways
    past its own limbs: 5.3 %) are not, and are kept for the paper only."""
    from mhvcsp.volumes.mhv import MHV

    for i, s in enumerate(demo.segments):
        if s.kind != "key":
            continue
        for actor in "AB":
            for part, frames in synth.segment_voxels(demo, actor, i).items():
                m = MHV.from_frames(frames, pitch=0.010, e_t=s.design.frames)
                assert m.non_interval <= 0.002 * len(m), (s.name, actor, part, m.non_interval, len(m))


# -- files ----------------------------------------------------------------------------------


def test_edit_script_follows_formats(demo, tmp_path):
    from mhvcsp.inputs.script import load_script

    path = tmp_path / "edit.toml"
    path.write_text(synth.edit_toml(demo))
    script = load_script(path, check_inputs=False)
    assert script.units == "mm" and script.up == "y"
    assert [k.name for k in script.keys] == [k.name for k in demo.keys]
    idx = [i for i, s in enumerate(demo.segments) if s.kind == "key"]
    for k, i in zip(script.keys, idx):
        assert k.A == demo.capture_range("A", i) and k.B == demo.capture_range("B", i)
        assert k.type == demo.segments[i].design.type
        assert k.tolerance.frames == demo.segments[i].design.frames


def test_ply_bytes_are_deterministic(tmp_path):
    a = synth.make_choreography("demo", 5)
    b = synth.make_choreography("demo", 5)
    digests = []
    for c, name in ((a, "x.ply"), (b, "y.ply")):
        v, f, col = synth.frame_meshes(c, "B", 20)["body"]
        synth.write_ply(tmp_path / name, v, f, col)
        digests.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    assert digests[0] == digests[1]
    other = synth.make_choreography("demo", 6)
    assert other.capture["A"][0] != a.capture["A"][0]


@pytest.mark.slow
def test_write_synthetic_is_deterministic_and_loadable(tmp_path):
    from mhvcsp.cli import main
    from mhvcsp.inputs.script import load_script

    assert main(["-q", "synth", "--out", str(tmp_path / "one"), "--size", "demo"]) == 0
    two = synth.write_synthetic(tmp_path / "two", size="demo", seed=0, progress=False, workers=1)
    files = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*")
                   if p.is_file())
    assert len(files) > 300
    for rel in files:
        assert (tmp_path / "one" / rel).read_bytes() == (two / rel).read_bytes(), rel
    script = load_script(two / "edit.toml")
    assert len(script.keys) == 4
