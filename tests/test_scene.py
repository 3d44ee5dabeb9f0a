"""A three-actor scene end to end (issue 18): script, timeline, one search per key, the choice
over the graph of keys, transforms for every actor, and ``mhvcsp edit`` writing it.

The scene (`scenes.write_group_scene`): A, B and C stand at the corners of a triangle (1 m
sides) and shake hands pair by pair, A-B, then B-C, then A-C (a cycle), each captured alone in
its own coordinates. The truth: every actor's capture coordinates map into A's by one rigid edit
(`scenes.group_truth`).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mhvcsp.choice.scene import CycleError
from mhvcsp.geometry.rigid import apply_edit, compose_edits, invert_edit, wrap_deg, wrap_deg360

from scenes import TRIANGLE, TRIANGLE_CAPTURES, group_truth, write_group_scene

STEP, STEP_DEG = 0.02, 10.0


@pytest.fixture(scope="module")
def group(tmp_path_factory):
    from mhvcsp.scene import edit_scene

    script = write_group_scene(tmp_path_factory.mktemp("group"))
    return script, edit_scene(script, workers=1)


def test_every_group_holds_the_truth(group):
    _, result = group
    truth = group_truth()
    for spec, p, s in zip(result.plan.script.keys, result.problems, result.searches):
        first, second = spec.between
        rel = compose_edits(invert_edit(truth[first]), truth[second])
        xy, phi = apply_edit(rel, p.B.root[:2]), wrap_deg360(rel[0])
        g = s.group
        near = (np.abs(g.x - xy[0]) <= STEP / 2 + 1e-9) & (np.abs(g.y - xy[1]) <= STEP / 2 + 1e-9) \
            & (np.abs(wrap_deg(g.phi - phi)) < 1e-6)
        assert near.any(), spec.name   # the grid pose nearest the truth is a solution


def test_every_actor_is_placed_near_the_truth_and_the_cycle_closes(group):
    _, result = group
    c, truth = result.choice, group_truth()
    assert c.parent == {"A": None, "B": "A", "C": "A"}
    assert c.placing == {"B": (0,), "C": (2,)}
    (cyc,) = c.cycles
    assert cyc["name"] == "BC" and cyc["consistent"] and cyc["distance_steps"] <= 1.0
    for i, spec in enumerate(result.plan.script.keys):
        p = result.problems[i]
        for a, vol in zip(spec.between, (p.A, p.B)):
            got, want = c.edit(a, i), truth[a]
            # the rotation exactly, the root within a quarter of the groups' spread (0.24 m):
            # the margin rule takes the smallest grid index among the deepest poses
            assert abs(wrap_deg(got[0] - want[0])) < 1e-6, (spec.name, a)
            err = np.hypot(*(apply_edit(got, vol.root[:2]) - apply_edit(want, vol.root[:2])))
            assert err < 0.07, (spec.name, a, err)
        # the key's pair stands exactly as its chosen solution
        first, second = spec.between
        rel = compose_edits(invert_edit(c.edit(first, i)), c.edit(second, i))
        assert np.allclose(apply_edit(rel, p.B.root[:2]), c.poses[i][:2], atol=1e-9)


def test_transforms_follow_each_actors_keys_and_blend_between(group):
    _, result = group
    tl, c = result.plan.timeline, result.choice
    for a in tl.actors:
        m = result.transforms[a]
        assert m.shape == (tl.n_frames, 4, 4)
        for sp in tl.spans(a):
            if sp.kind == "key":
                want = np.eye(4)
                e = c.edit(a, sp.key)
                want[:2, :2] = [[np.cos(np.radians(e[0])), -np.sin(np.radians(e[0]))],
                                [np.sin(np.radians(e[0])), np.cos(np.radians(e[0]))]]
                want[:2, 3] = e[1:]
                assert np.allclose(m[sp.start:sp.stop], want, atol=1e-12)
    # the transitional segments between two keys: the path NLP of each actor (A between AB
    # and AC, B between AB and BC, C between BC and AC); all stand still, so A, whose key edits
    # are the identity, stays put
    assert sorted((a, r["before"], r["after"]) for (a, _, _), r in result.paths.items()) == [
        ("A", 0, 2), ("B", 0, 1), ("C", 1, 2)]
    for (a, start, stop), r in result.paths.items():
        assert r["path"].success and r["edits"].shape == (stop - start, 3)
    # A is the anchor: identity everywhere; B after its last key (AB, BC) carries BC's edit
    assert np.allclose(result.transforms["A"], np.eye(4))
    last_b = tl.spans("B")[-1]
    assert last_b.kind == "transitional" and last_b.before == 1 and last_b.after is None
    assert np.allclose(result.transforms["B"][last_b.start:], result.transforms["B"][tl.keys[1].start])


def test_mhvcsp_edit_writes_a_three_actor_run(group, tmp_path):
    script, result = group
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "mhvcsp", "edit", str(script), "--out", str(out),
                          "--workers", "1", "--meshes", "--usd", "--gltf"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "3 actors, anchor A" in run.stdout and "cycle B-A-C-B closed by BC: consistent" in run.stdout
    assert "no pair of actors overlaps in any of the 36 timeline frames" in run.stdout
    res = json.loads((out / "result.json").read_text())
    assert res["actors"] == ["A", "B", "C"] and res["anchor"] == "A"
    assert [k["between"] for k in res["key"]] == [["A", "B"], ["B", "C"], ["A", "C"]]
    assert res["key"][1]["frames"]["C"] == [14, 22]
    assert [k["chosen"]["index"] for k in res["key"]] == result.choice.indices.tolist()
    assert res["choice"]["tree"]["C"]["parent"] == "A" and res["choice"]["cycles"][0]["consistent"]
    assert sorted(t["actor"] for t in res["transitional"]) == ["A", "B", "C"]
    assert all(t["success"] for t in res["transitional"])
    frames = json.loads((out / "timeline.json").read_text())["frames"]
    assert len(frames) == result.plan.timeline.n_frames and set(frames[0]) == {"A", "B", "C"}
    assert np.allclose(frames[20]["C"]["transform"], result.transforms["C"][20], atol=1e-8)
    for s in result.searches:
        lines = (out / "solutions" / f"{s.name}.csv").read_text().splitlines()
        assert lines[0] == "x,y,phi,L,theta_A,theta_B" and len(lines) == len(s.group) + 1
    _check_scene_exports(script, out, frames)


def _check_scene_exports(script, out, frames):
    """--meshes, --usd and --gltf of a scene: every actor's frame as its source body moved by its
    timeline transform (PLY and USD), and one glb node per actor and frame."""
    import struct

    import trimesh
    from pxr import Usd

    n, t = len(frames), 20
    stage = Usd.Stage.Open(str(out / "scene.usdc"))
    for a in "ABC":
        src = frames[t][a]["source"]
        body = trimesh.load(script.parent / a / f"body_{src:04d}.ply", process=False)
        moved = trimesh.transform_points(body.vertices, np.array(frames[t][a]["transform"]))
        mesh = trimesh.load(out / "meshes" / f"{a}_{t:04d}.ply", process=False)
        np.testing.assert_allclose(mesh.vertices[:len(moved)], moved, atol=1e-5)
        points = stage.GetPrimAtPath(f"/Scene/{a}").GetAttribute("points")
        assert len(points.GetTimeSamples()) == n
        np.testing.assert_allclose(np.array(points.Get(t))[:len(moved)], moved, atol=1e-4)
    assert len(list((out / "meshes").glob("*.ply"))) == 3 * n
    data = (out / "scene.glb").read_bytes()
    size = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20:20 + size])
    root = gltf["nodes"][0]
    assert [gltf["nodes"][i]["name"] for i in root["children"]] == \
        [f"{a}_{k:04d}" for a in "ABC" for k in range(n)]


def test_an_inconsistent_cycle_stops_the_edit(tmp_path):
    from mhvcsp.scene import edit_scene

    # C's capture of the B-C handshake is off: its frames there were written as if C's capture
    # coordinates had jumped 1.5 m (a calibration slip), so where C stands by A-C and where it
    # stands by B-C disagree, and the cycle cannot close. (A slip of 0.3 m is absorbed: the
    # three groups still hold placements that agree, and the joint choice of the cycle takes
    # one, 0.96 grid steps from closing.)
    script = write_group_scene(tmp_path / "bad", keys=(("A", "B", 4, 12), ("A", "C", 14, 22)))
    slipped = dict(TRIANGLE_CAPTURES, C=(-70.0, (0.0, 2.5)))
    bc = write_group_scene(tmp_path / "bc", keys=(("B", "C", 24, 32),), captures=slipped)
    import shutil

    for k in range(24, 32):
        for part in ("body", "hand"):
            shutil.copy(bc.parent / "C" / f"{part}_{k:04d}.ply",
                        script.parent / "C" / f"{part}_{k:04d}.ply")
            shutil.copy(bc.parent / "B" / f"{part}_{k:04d}.ply",
                        script.parent / "B" / f"{part}_{k:04d}.ply")
    text = script.read_text() + bc.read_text().split("\n[[key]]", 1)[1].join(["\n[[key]]", ""])
    script.write_text(text)
    with pytest.raises(CycleError, match=r"key segment 'BC' closes the cycle B-A-C-B, and the "
                                         r"keys disagree: composed through B-A-C, C stands "
                                         r"\d\.\d+ m"):
        edit_scene(script, workers=1)


def test_every_pair_is_checked_in_every_frame(group):
    from mhvcsp.scene import check_scene

    _, result = group
    chk = result.check
    assert set(chk["pairs"]) == {"A-B", "A-C", "B-C"}
    assert chk["summary"]["collision_free"], chk["summary"]
    assert all(len(p["volume_m3"]) == result.plan.timeline.n_frames for p in chk["pairs"].values())
    # move C's root onto B's at one frame of A-B (C is not in that key: body/body applies):
    # the pair B-C must overlap there, and nowhere else
    moved = dict(result.transforms)
    tl = result.plan.timeline
    t = tl.keys[0].start + 2   # during A-B: C is not in the key, body/body applies
    c_root = result.problems[2].B.root          # C's root in key AC (its capture)
    b_root = result.problems[0].B.root          # B's root in key AB (its capture)
    shift = np.eye(4)
    shift[:3, 3] = (result.transforms["B"][t] @ np.r_[b_root, 1.0])[:3] \
        - (result.transforms["C"][t] @ np.r_[c_root, 1.0])[:3]
    shift[2, 3] = 0.0
    moved["C"] = result.transforms["C"].copy()
    moved["C"][t] = shift @ result.transforms["C"][t]
    bad = check_scene(result.plan, moved, workers=1)
    assert bad["pairs"]["B-C"]["volume_m3"][t] > 0.05   # two bodies of 0.19 m^3 one inside the other
    assert bad["summary"]["frames_overlapping"] == 1 and bad["summary"]["worst_pair"] == "B-C"
    assert bad["pairs"]["A-B"] == chk["pairs"]["A-B"]


def test_an_actor_is_not_placed_into_a_third_one(tmp_path):
    """A meets B, then C; B stands right beside where C shakes A's hand (the bodies of B and C
    touch in the truth). Without fidelity against B, the chosen A-C pose puts C into B; with it
    (the default) the poses that would are dropped and no pair overlaps in any frame."""
    from mhvcsp.edit import search_keys
    from mhvcsp.plan import plan_edit
    from mhvcsp.scene import check_scene, choose, scene_transforms

    world = {"A": (0.0, 0.0, 0.0), "B": (1.0, -0.40, 180.0), "C": (1.0, 0.0, 180.0)}
    script = write_group_scene(tmp_path, keys=(("A", "B", 4, 12), ("A", "C", 16, 24)),
                               world=world, n_frames=28)
    plan = plan_edit(script)
    searches, problems = search_keys(plan, workers=1)
    ac = plan.timeline.keys[1]
    loose = choose(plan, problems, searches, fidelity=False)
    into = check_scene(plan, scene_transforms(plan, problems, loose), workers=1)["pairs"]["B-C"]
    assert min(into["volume_m3"][ac.start:ac.stop]) > 1e-3   # litres of C inside B
    kept = choose(plan, problems, searches, workers=1)
    assert 0 < kept.excluded[1] < len(searches[1].group) and 0 not in kept.excluded
    assert kept.indices[0] == loose.indices[0]               # B's key has no third actor placed
    chk = check_scene(plan, scene_transforms(plan, problems, kept), workers=1)
    assert chk["summary"]["collision_free"], chk["summary"]


def test_explain_names_the_second_actor_of_a_key(group):
    from mhvcsp.explain import explain

    _, result = group
    e = explain(result.plan, "BC", tuple(result.choice.poses[1]), problem=result.problems[1],
                search=result.searches[1])
    assert str(e).startswith("key BC: C at x=") and e.between == ("B", "C")
    assert e.holds


def test_the_lazy_fidelity_filter_agrees_with_testing_every_row(tmp_path):
    """The scene above (B beside where C shakes A's hand): the filter that tests every row first
    drops 278 of the A-C key's 487 poses; the lazy one (solve, test the chosen rows and the
    family, drop, solve again) reaches the same cost, the same equally good family, and a
    chosen row the eager filter keeps. (Here every pose of the one-key chain is exact, so the
    family is the whole group and the lazy filter tests every row too.)"""
    from mhvcsp.edit import search_keys
    from mhvcsp.plan import plan_edit
    from mhvcsp.scene import choose, fidelity_filter

    world = {"A": (0.0, 0.0, 0.0), "B": (1.0, -0.40, 180.0), "C": (1.0, 0.0, 180.0)}
    script = write_group_scene(tmp_path, keys=(("A", "B", 4, 12), ("A", "C", 16, 24)),
                               world=world, n_frames=28)
    plan = plan_edit(script)
    searches, problems = search_keys(plan, workers=1)
    eager = choose(plan, problems, searches, workers=1, lazy=False)
    lazy = choose(plan, problems, searches, workers=1)
    assert len(searches[1].group) == 487 and eager.excluded == {1: 278}
    assert 0 < lazy.excluded[1] <= 278 and 0 not in lazy.excluded
    assert lazy.cost == pytest.approx(eager.cost, abs=1e-12)
    assert lazy.indices[0] == eager.indices[0]
    keep = fidelity_filter(plan, problems, workers=1)(
        1, "C", np.array([eager.edits["C"][1], lazy.edits["C"][1]]), eager.edit, ("A", "B"))
    assert keep.all()
    fam_e, fam_l = eager.chains["C"].family, lazy.chains["C"].family
    assert fam_e is not None and fam_l is not None
    assert len(fam_e[0]) == len(fam_l[0])


def test_the_scene_keeps_its_transitions_when_nothing_overlaps(group):
    _, result = group
    assert result.collisions == []
    assert result.check["summary"]["collision_free"]


def test_a_transition_walked_into_a_standing_pair_is_re_solved(group):
    """A's transition between its keys AB and AC (timeline 12..24) is bent to walk 0.9 of the way
    onto B, who stands in key BC (frames 14..22): A overlaps B there. `avoid_scene` re-solves A's
    transition (with B's, in progress at its first frames, where the constraints reach it) with
    B and C as obstacles in their key: no pair overlaps any more, the ends stay, and the
    transitions not re-solved are kept exactly."""
    from dataclasses import replace

    from mhvcsp.geometry.rigid import apply_edit_to_facings
    from mhvcsp.scene import avoid_scene, check_scene, scene_transforms, scene_voxels

    _, result = group
    plan, tl = result.plan, result.plan.timeline
    span = next(k for k in result.paths if k[0] == "A")
    rec = result.paths[span]
    m = len(rec["roots"]) - 1
    t_mid = 18
    voxels = scene_voxels(plan, workers=1)
    b_root = voxels["B"][int(tl.source["B"][t_mid])].root
    b_world = (result.transforms["B"][t_mid] @ np.r_[b_root, 1.0])[:2]
    d = 0.9 * (b_world - rec["roots"][t_mid - span[1] + 1][:2])
    w = np.sin(np.pi * np.arange(m + 1) / m) ** 4
    edits = np.c_[np.zeros(m + 1), w[:, None] * d]
    path = replace(rec["path"], roots=np.c_[rec["roots"][:, :2] + edits[:, 1:], rec["roots"][:, 2]],
                   facings=apply_edit_to_facings(edits, rec["facings"]), edits=edits)
    bumped = {**result.paths, span: {**rec, "edits": edits[1:-1], "path": path}}
    before = check_scene(plan, scene_transforms(plan, result.problems, result.choice, bumped),
                         voxels=voxels)
    assert before["pairs"]["A-B"]["frames_overlapping"] > 0
    paths, reports = avoid_scene(plan, result.problems, result.choice, voxels, bumped)
    after = check_scene(plan, scene_transforms(plan, result.problems, result.choice, paths),
                        voxels=voxels)
    assert after["summary"]["collision_free"], after["summary"]
    (rep,) = reports
    solved = {(s["actor"], *s["frames"]["timeline"]) for s in rep["segments"]}
    assert span in solved and rep["collision_free"] and rep["remaining"] == []
    assert {o["pair"] for o in rep["overlapping_before"]} == {"A-B"}
    new = paths[span]["path"]
    assert np.allclose(new.roots[[0, m], :2], rec["roots"][[0, m], :2])
    for k, r in result.paths.items():
        if k not in solved:
            assert paths[k] is r


def test_a_watcher_is_checked_on_the_chosen_placement(group):
    """A watches key BC (B at (1, 0), C at (0.5, 0.87) of the triangle, A at the origin looking
    along +x from its eye at (0.1, 0, 1.5)): in closed form B's root (~0.8 m high) is
    atan(0.7 / 0.9) = 37.9 deg off A's gaze and C's acos(0.4 / 1.18) = 70.2 deg. A cone of 80 deg
    holds both in every frame; the default 30 deg neither, with a warning."""
    from dataclasses import replace

    from mhvcsp.inputs.script import VisibilitySpec
    from mhvcsp.scene import WatchWarning, scene_voxels, watch_report

    _, result = group
    plan = result.plan
    voxels = scene_voxels(plan, workers=1)

    def with_watch(vis):
        keys = tuple(replace(k, watch=("A",), visibility=vis) if k.name == "BC" else k
                     for k in plan.script.keys)
        return replace(plan, script=replace(plan.script, keys=keys))

    def angle(p):
        d = np.array(p) - [0.1, 0.0, 1.5]
        return np.degrees(np.arccos(d[0] / np.linalg.norm(d)))

    wide = watch_report(with_watch(VisibilitySpec(half_angle=80.0)), result.transforms, voxels)
    assert [len(r) for r in wide] == [0, 1, 0]
    (row,) = wide[1]
    assert row["actor"] == "A" and row["ok"] and row["half_angle_deg"] == 80.0
    n = result.plan.timeline.keys[1].length
    for x, p in (("B", (1.0, 0.0, 0.8)), ("C", (0.5, 0.866, 0.8))):
        assert row["sees"][x]["frames"] == row["sees"][x]["frames_seen"] == n
        assert row["sees"][x]["worst_angle_deg"] == pytest.approx(angle(p), abs=4.0), x
    with pytest.warns(WatchWarning, match="watcher A does not see B in 8 of 8 frames"):
        narrow = watch_report(with_watch(None), result.transforms, voxels)
    assert not narrow[1][0]["ok"] and narrow[1][0]["sees"]["C"]["frames_seen"] == 0


@pytest.mark.parametrize("watch, message", [
    ('["B"]', "key\\[1\\].watch\\[0\\].*one of the key's two actors"),
    ('["D"]', "key\\[1\\].watch\\[0\\].*'D' is not an actor of this script"),
    ('["A", "A"]', "names A twice"),
    ('[]', "must be a non-empty list of actor names"),
])
def test_a_bad_watcher_is_refused_with_its_fix(tmp_path, watch, message):
    from mhvcsp.errors import ScriptError
    from mhvcsp.inputs.script import load_script

    script = write_group_scene(tmp_path / "w")
    text = script.read_text().split("\n[[key]]")
    text[2] += f"watch = {watch}\n"
    script.write_text("\n[[key]]".join(text))
    with pytest.raises(ScriptError, match=message):
        load_script(script, check_inputs=False)
    text[2] = text[2].replace(f"watch = {watch}\n", 'watch = ["A"]\n')
    script.write_text("\n[[key]]".join(text))
    assert load_script(script, check_inputs=False).keys[1].watch == ("A",)


def test_the_report_and_viewer_data_of_a_three_actor_run(group, tmp_path):
    """The report of a scene's run folder names each key's pair and lists every actor's
    transitions; viewer.json gives every actor and each key's `between`."""
    import re

    from mhvcsp.report import write_report
    from render.run import RunScene, load_run
    from render.viewer import viewer_data

    _, result = group
    run = result.write(tmp_path / "run")
    text = write_report(run, tmp_path / "report.html", explanations=False).read_text()
    for spec in result.plan.script.keys:
        assert f"first-person views of {' and '.join(spec.between)}, {spec.name}" in text
    assert "Transitional segments of every actor" in text
    rows = re.findall(r"<tr><td>([ABC])</td><td>(\w+) to (\w+)</td>", text)
    assert sorted(rows) == [("A", "AB", "AC"), ("B", "AB", "BC"), ("C", "BC", "AC")]
    data = viewer_data(RunScene(load_run(run)), explanations=False)
    assert data["actors"] == ["A", "B", "C"] and data["anchor"] == "A"
    assert [k["between"] for k in data["keys"]] == [list(k.between) for k in result.plan.script.keys]


def test_a_key_marked_late_is_shifted_back_and_the_timeline_follows(tmp_path):
    """C's range of the B-C handshake is marked two frames late (C = [16, 24] for the
    handshake captured in 14..21) with ``shift = [-4, 0]``: only ``dt = -2`` lets the hands
    meet in every frame (``always``), so it is chosen, the timeline shows C's frames 14..21
    there, and the run writes the ``dt`` column and ``chosen.dt``."""
    from mhvcsp.scene import edit_scene

    script = write_group_scene(tmp_path / "late")
    text = script.read_text()
    bc = text.index('name = "BC"')
    head, tail = text[:bc], text[bc:]
    assert "C = [14, 22]" in tail
    script.write_text(head + tail.replace("C = [14, 22]", "C = [16, 24]\nshift = [-4, 0]", 1))
    result = edit_scene(script, workers=1)
    rec = result.shifts[1]
    assert rec["dt"] == -2 and rec["equally_good"] == [-2]
    assert [c["dt"] for c in rec["candidates"] if c["solutions"]] == [-2]
    seg = result.plan.timeline.keys[1]
    assert list(result.plan.timeline.source["C"][seg.start:seg.stop]) == list(range(14, 22))
    truth = group_truth()
    got = result.choice.edit("C", 1)
    assert abs(wrap_deg(got[0] - truth["C"][0])) < 1e-6
    root = result.problems[1].B.root[:2]
    assert np.hypot(*(apply_edit(got, root) - apply_edit(truth["C"], root))) < 0.07
    run = result.write(tmp_path / "run")
    res = json.loads((run / "result.json").read_text())
    assert res["key"][1]["chosen"]["dt"] == -2 and res["key"][1]["shift"]["dt"] == -2
    assert res["key"][1]["frames"]["C"] == [14, 22]
    lines = (run / "solutions" / "BC.csv").read_text().splitlines()
    assert lines[0] == "x,y,phi,L,theta_A,theta_B,dt"
    assert len(lines) == len(result.searches[1].group) + 1
    assert {ln.rsplit(",", 1)[1] for ln in lines[1:]} == {"-2"}


def test_a_scene_refined_on_the_fine_grid(tmp_path):
    """``refine = true``: every key searched again a quarter step finer around its equally good
    family (`refine_scene`), and the scene chosen again on the refined groups: each refined
    group lies on the fine grid and holds the coarse chosen pose (the coarse grid is part of
    the fine one), the chosen poses are rows of the refined groups, the pair of every key stands
    exactly as its chosen solution, and the run writes ``NAME.refined.csv``."""
    from mhvcsp.scene import SCENE_REFINE_OFF, edit_scene

    script = write_group_scene(tmp_path / "fine", slack=4.0)
    text = script.read_text()
    script.write_text(text.replace("refine = false\n", ""))
    coarse = edit_scene(script, workers=1)   # not refined by default
    assert coarse.refined is None
    assert coarse.refinement == {"done": False, "reason": SCENE_REFINE_OFF}
    script.write_text(text.replace("refine = false", "refine = true"))
    result = edit_scene(script, workers=1)
    assert result.refinement["done"] and len(result.refined) == 3
    c = result.choice
    for i, (s, r) in enumerate(zip(coarse.searches, result.refined)):
        g = r.group
        fine = STEP / 4
        assert np.allclose((g.x - result.problems[i].A.root[0]) / fine,
                           np.round((g.x - result.problems[i].A.root[0]) / fine), atol=1e-6)
        assert np.allclose(g.phi / (STEP_DEG / 4), np.round(g.phi / (STEP_DEG / 4)), atol=1e-6)
        x0, y0, p0 = coarse.choice.poses[i]
        assert np.any((np.abs(g.x - x0) < 1e-9) & (np.abs(g.y - y0) < 1e-9)
                      & (np.abs(wrap_deg(g.phi - p0)) < 1e-6)), s.name
        assert np.allclose(c.poses[i], [g.x[c.indices[i]], g.y[c.indices[i]],
                                        g.phi[c.indices[i]]])
        first, second = result.plan.script.keys[i].between
        rel = compose_edits(invert_edit(c.edit(first, i)), c.edit(second, i))
        assert np.allclose(apply_edit(rel, result.problems[i].B.root[:2]), c.poses[i][:2],
                           atol=1e-9)
    run = result.write(tmp_path / "run")
    res = json.loads((run / "result.json").read_text())
    assert res["choice"]["refinement"]["done"]
    for s, r, k in zip(result.searches, result.refined, res["key"]):
        lines = (run / "solutions" / f"{s.name}.refined.csv").read_text().splitlines()
        assert len(lines) == len(r.group) + 1 and k["refined"]["solutions"] == len(r.group)


def test_a_tail_walked_into_a_standing_actor_is_re_solved(tmp_path):
    """After its last key (A-C, frames 24..31) C walks 4 cm a frame straight at B, who stands
    still after B-C: carried rigidly, C's tail walks into B's (the check of the rigid carry
    overlaps), so `avoid_scene` re-solves the tails (`scene_ends`), free but for their key's
    frame, and the scene comes out collision-free, the keys as chosen."""
    from mhvcsp.scene import check_scene, edit_scene, scene_transforms

    (bx, by, _), (cx, cy, _) = TRIANGLE["B"], TRIANGLE["C"]
    v = 0.04 * np.array([bx - cx, by - cy]) / np.hypot(bx - cx, by - cy)
    script = write_group_scene(tmp_path / "walk", n_frames=56, walks={"C": (32, tuple(v))})
    result = edit_scene(script, workers=1)
    rigid = check_scene(result.plan, scene_transforms(result.plan, result.problems,
                                                      result.choice))
    assert rigid["pairs"]["B-C"]["frames_overlapping"] > 0
    assert result.check["summary"]["collision_free"], result.check["summary"]
    tails = [sp for sp in result.paths if sp[0] in "BC" and sp[2] == result.plan.timeline.n_frames]
    assert tails and all(result.paths[sp]["after"] is None for sp in tails)
    assert any(seg["actor"] in "BC" for rep in result.collisions for seg in rep["segments"])
    for a in "ABC":   # the keys are untouched
        for i, seg in enumerate(result.plan.timeline.keys):
            if a in result.plan.script.keys[i].between:
                from mhvcsp.geometry.rigid import transform_4x4

                assert np.allclose(result.transforms[a][seg.start:seg.stop],
                                   transform_4x4(result.choice.edit(a, i)), atol=1e-12)
    res = result.result_json()
    assert any(t["between_keys"][1] is None for t in res["transitional"])
