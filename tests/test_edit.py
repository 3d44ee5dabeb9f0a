"""End to end through the command line on a small analytic capture (tests/scenes.py)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from mhvcsp.cli import main



def test_files_of_formats_md(reach_run):
    script, out = reach_run
    result = json.loads((out / "result.json").read_text())
    timeline = json.loads((out / "timeline.json").read_text())
    assert result["frames"] == len(timeline["frames"]) == 30
    assert [k["name"] for k in result["key"]] == ["reach0", "reach1"]
    for k in result["key"]:
        assert k["solutions"] > 0
        assert k["survivors"][0]["stage"] == "window"
        assert set(k["chosen"]) >= {"L", "theta_A", "theta_B", "x", "y", "phi"}
        with open(out / "solutions" / f"{k['name']}.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == k["solutions"]
        assert list(rows[0]) == ["x", "y", "phi", "L", "theta_A", "theta_B"]
    assert {"mhv", "search", "dp", "paths", "total"} <= set(result["timing"])
    assert "numpy" in result["versions"]
    for frame in timeline["frames"]:
        for actor in ("A", "B"):
            m = np.array(frame[actor]["transform"])
            assert m.shape == (4, 4)
            np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-8)
            assert m[2, 3] == pytest.approx(0.0)


def test_chosen_placement_satisfies_contact_and_fidelity(reach_run):
    _, out = reach_run
    metrics = json.loads((out / "result.json").read_text())["metrics"]
    for k in metrics["key"]:
        assert k["contact"]["points"] > 0 and k["contact"]["mesh_check"]["real"]
        assert set(k["contact"]["labels"]) <= {"end&end", "start+end&end", "end&start+end",
                                               "start+end&start+end"}
        assert k["interpenetration_m3"]["max"] == 0.0
    for t in metrics["transitional"]:
        assert np.isfinite(t["acceleration_rms"])


def test_anchor_A_keeps_A_in_place(reach_run):
    """With anchor A, A is not moved, except in the transitional segments where both actors were
    re-solved together to keep them apart (METHOD.md section 8); the key segments never."""
    _, out = reach_run
    timeline = json.loads((out / "timeline.json").read_text())
    result = json.loads((out / "result.json").read_text())
    resolved = {c["segment"] for c in result["collisions"]}
    moved = set()
    for t in result["transitional"]:
        if t["actor"] == "A" and t["name"] in resolved:
            moved.update(range(*t["frames"]["timeline"]))
    for k in result["key"]:
        assert not moved & set(range(*k["frames"]["timeline"]))
    for f, frame in enumerate(timeline["frames"]):
        if f not in moved:
            np.testing.assert_allclose(frame["A"]["transform"], np.eye(4), atol=1e-9)


def test_rerun_is_deterministic_and_uses_cache(reach_run, tmp_path):
    script, out = reach_run
    again = tmp_path / "again"
    assert main(["-q", "edit", str(script), "--out", str(again), "--workers", "1"]) == 0
    assert (out / "timeline.json").read_bytes() == (again / "timeline.json").read_bytes()
    for name in ("reach0", "reach1"):
        assert ((out / "solutions" / f"{name}.csv").read_bytes()
                == (again / "solutions" / f"{name}.csv").read_bytes())
    a = json.loads((out / "result.json").read_text())
    b = json.loads((again / "result.json").read_text())
    for r in (a, b):
        r.pop("timing")
        for k in r["key"]:
            k.pop("seconds")
            k.get("refined", {}).pop("seconds", None)   # refined by default
    assert a == b


def test_exports_meshes_and_usd(reach_run, tmp_path):
    import trimesh

    script, out = reach_run
    run = tmp_path / "exp"
    assert main(["-q", "edit", str(script), "--out", str(run), "--workers", "1",
                 "--meshes", "--usd"]) == 0
    timeline = json.loads((run / "timeline.json").read_text())
    t = 10
    mesh = trimesh.load(run / "meshes" / f"B_{t:04d}.ply", process=False)
    src = timeline["frames"][t]["B"]["source"]
    body = trimesh.load(script.parent / "B" / f"body_{src:04d}.ply", process=False)
    moved = trimesh.transform_points(body.vertices, np.array(timeline["frames"][t]["B"]["transform"]))
    np.testing.assert_allclose(mesh.vertices[: len(moved)], moved, atol=1e-5)
    from pxr import Usd

    stage = Usd.Stage.Open(str(run / "scene.usdc"))
    points = stage.GetPrimAtPath("/Scene/B").GetAttribute("points")
    assert len(points.GetTimeSamples()) == 30
    np.testing.assert_allclose(np.array(points.Get(t))[: len(moved)], moved, atol=1e-4)
    assert stage.GetTimeCodesPerSecond() == 25.0


def test_mhv_command_writes_volumes_and_surfaces(reach_run, tmp_path):
    import trimesh

    script, _ = reach_run
    out = tmp_path / "mhv"
    assert main(["-q", "mhv", str(script), "--key", "reach1", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tau"] == 8
    data = np.load(out / "B_hand.npz")
    assert data["ijk"].shape[1] == 3 and len(data["t_end"]) == summary["volumes"]["B_hand"]["voxels"]
    assert (data["t_start"] <= data["t_end"]).all()
    surface = trimesh.load(out / "A_whole_surface.ply", process=False)
    assert len(surface.faces) > 0
    # the hand moves: its surface has start, end and lateral voxels
    labels = summary["volumes"]["A_hand"]["labels"]
    assert labels["start"] > 0 and labels["end"] > 0 and labels["lateral"] > 0


def test_unknown_key_is_one_sentence(reach_run, tmp_path, capsys):
    script, _ = reach_run
    code = main(["mhv", str(script), "--key", "reach9", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code != 0 and "reach9" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_examples_run(reach_run, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script, out = reach_run
    examples = Path(__file__).parent.parent / "examples"
    runs = [["load_and_edit.py", str(script), str(tmp_path / "ex")],
            ["rerun_paths.py", str(script), str(out)],
            ["inspect_solution_group.py", str(script), "reach0"]]
    for name, *argv in runs:
        proc = subprocess.run([sys.executable, str(examples / name), *argv], capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip()


def test_interrupted_edit_leaves_out_exactly_as_it_was(reach_run, tmp_path, monkeypatch):
    """Ctrl-C in the path stage: no new folder at all, not even a cache; an existing run folder
    keeps every file, its cache included, byte for byte."""
    import mhvcsp.paths

    script, out = reach_run

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    monkeypatch.setattr(mhvcsp.paths, "transitional_path", interrupt)
    fresh = tmp_path / "fresh"
    assert main(["-q", "edit", str(script), "--out", str(fresh), "--workers", "1"]) == 130
    assert not fresh.exists()
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 130
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == []


def test_cache_carries_over_between_runs(reach_run):
    _, out = reach_run
    entries = sorted(p.relative_to(out) for p in (out / "cache").rglob("*.npz"))
    assert any(p.parts[1] == "mhv" for p in entries)
    assert any(p.parts[1] == "search" for p in entries)


def test_search_cache_digests_once_and_not_without_a_cache(reach_run, tmp_path, monkeypatch):
    """A rerun takes every key's search from the cache, each problem's digest made once; with
    no cache no digest is made (it hashes every MHV) and the groups are the same."""
    import mhvcsp.edit as E
    import mhvcsp.search as S
    from mhvcsp.cache import Cache
    from mhvcsp.plan import plan_edit

    script, out = reach_run
    plan = plan_edit(script)
    digests, searched = [], []
    real_digest, real_many = E._problem_digest, S.search_many
    monkeypatch.setattr(E, "_problem_digest", lambda p: digests.append(p.name) or real_digest(p))
    monkeypatch.setattr(S, "search_many",
                        lambda probs, **k: searched.append(len(probs)) or real_many(probs, **k))
    cached, problems = E.search_keys(plan, cache=Cache(tmp_path / "c", previous=out / "cache"),
                                     workers=1)
    assert searched == [0] and sorted(digests) == sorted(p.name for p in problems)
    digests.clear(), searched.clear()
    fresh, _ = E.search_keys(plan, workers=1)
    assert digests == [] and searched == [len(problems)]
    for a, b in zip(cached, fresh):
        assert a.name == b.name and a.group.keys() == b.group.keys()


def test_prepare_assemble_builds_every_path_solver_the_paths_use(reach_run, tmp_path):
    """`prepare_assemble` builds the path NLP solver of every capacity the edit's paths then
    ask for, and no other: the paths build none."""
    import mhvcsp.edit as E
    import mhvcsp.paths as P
    from mhvcsp.cache import Cache
    from mhvcsp.plan import plan_edit

    script, out = reach_run
    plan = plan_edit(script)
    searches, problems = E.search_keys(plan, cache=Cache(tmp_path / "c", previous=out / "cache"),
                                       workers=1)
    P._cached_solver.cache_clear()
    E.prepare_assemble(plan, plan.script.path)
    built = P._cached_solver.cache_info().misses
    assert built >= 1
    E.assemble(plan, problems, searches, workers=1)
    info = P._cached_solver.cache_info()
    assert info.misses == built and info.hits >= built
