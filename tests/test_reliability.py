"""Reliability, tried on purpose: bad inputs through the command line, faults inside a stage,
determinism across runs and process counts, scripts as data, real-capture mesh defects, and
a fuzz test of the mesh loaders.

Every bad input must give one sentence on stderr naming the file, key or frame, a non-zero
exit, no traceback, and leave the output folder exactly as it was (a pre-existing folder with
a marker file is compared byte for byte before and after; no ``.partial`` folder is left).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.cli import main
from mhvcsp.errors import MeshError

from scenes import write_reach_scene

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ("validate", "edit", "search", "mhv")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scene_src(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reach_src")
    write_reach_scene(root)
    return root


@pytest.fixture
def scene(scene_src, tmp_path) -> Path:
    """A private copy of the reach scene (tests/scenes.py), free to damage."""
    dst = tmp_path / "scene"
    shutil.copytree(scene_src, dst)
    return dst


def _listing(folder: Path) -> list:
    """Every entry under `folder` with its bytes.

    ``cache/`` is left out: README ("the run's cache/ may keep complete cache entries") lets
    `mhvcsp edit` keep the MHVs it finished before failing, each written atomically.
    """
    if folder.is_file():
        return [("<file>", folder.read_bytes())]
    if not folder.exists() or [p.name for p in folder.iterdir()] == ["cache"]:
        return [("<absent>",)]
    return sorted((str(p.relative_to(folder)), p.read_bytes() if p.is_file() else b"<dir>")
                  for p in folder.rglob("*") if p.relative_to(folder).parts[0] != "cache")


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir())


def _with_marker(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / "marker.txt").write_text("a previous run that must survive\n")
    return out


def _argv(command: str, script: Path, out: Path) -> list[str]:
    if command == "validate":
        return ["validate", str(script), "--open-frames"]
    if command == "mhv":
        return ["mhv", str(script), "--key", "reach0", "--out", str(out)]
    return [command, str(script), "--out", str(out), "--workers", "1"]


def fails_cleanly(argv: list[str], capsys, *, out: Path | None = None,
                  names: tuple[str, ...] = ()) -> str:
    """Run the CLI in-process; check the failure contract; return the stderr line."""
    before = _listing(out) if out is not None else None
    siblings = _siblings(out) if out is not None else None
    code = main(["-q", *argv])
    err = capsys.readouterr().err
    assert code != 0, f"{argv} succeeded"
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"mhvcsp {argv[0]}: "), lines[0]
    assert "internal error" not in lines[0], lines[0]
    for word in names:
        assert word in lines[0], f"{word!r} not in {lines[0]!r}"
    if out is not None:
        assert _listing(out) == before, "the output folder changed"
        assert _siblings(out) == siblings, "something was left beside the output folder"
    return lines[0]


def _edit_script(scene: Path, old: str, new: str, *, count: int = 1) -> Path:
    script = scene / "edit.toml"
    text = script.read_text()
    assert text.count(old) >= count, (old, text)
    script.write_text(text.replace(old, new, count))
    return script


# ---------------------------------------------------------------------------------------------
# bad inputs, each through validate, edit, search and mhv
# ---------------------------------------------------------------------------------------------
def _write_ply_text(path: Path, text: str) -> None:
    path.write_text(text)


def _nan_mesh(path: Path, value: float) -> None:
    mesh = trimesh.load(path, process=False)
    v = mesh.vertices.copy()
    v[3] = value
    trimesh.Trimesh(v, mesh.faces, process=False).export(path)


def _degenerate(path: Path) -> None:
    mesh = trimesh.load(path, process=False)
    v = mesh.vertices.copy()
    faces = np.c_[mesh.faces[:, 0], mesh.faces[:, 0], mesh.faces[:, 1]]  # repeated corner
    trimesh.Trimesh(v, faces, process=False).export(path)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


BAD_FRAME = "A/body_0008.ply"  # inside key segment reach0 = [6, 14)

# (id, damage(scene) -> None, words the sentence must contain)
BAD_INPUTS = [
    ("frames-folder-missing", lambda s: shutil.rmtree(s / "A"), ("actors.A.frames",)),
    ("frames-folder-empty",
     lambda s: (shutil.rmtree(s / "B"), (s / "B").mkdir(),
                _edit_script(s, 'frames = "B/body_{frame:04d}.ply"', 'frames = "B"')),
     ("actors.B.frames", "no mesh files")),
    ("pattern-matches-nothing",
     lambda s: _edit_script(s, '"A/body_{frame:04d}.ply"', '"A/body_{frame:05d}.ply"'),
     ("actors.A.frames", "body_{frame:05d}.ply")),
    ("frame-gap", lambda s: (s / "B" / "hand_0017.ply").unlink(),
     ("actors.B.parts.hand", "hand_0017.ply")),
    ("head-missing", lambda s: (s / "A" / "head.csv").unlink(), ("actors.A.head", "head.csv")),
    ("head-missing-frames",
     lambda s: (s / "B" / "head.csv").write_text(
         "\n".join(l for l in (s / "B" / "head.csv").read_text().splitlines()
                   if not l.startswith("12,")) + "\n"),
     ("head.csv", "frame 12")),
    ("head-wrong-columns",
     lambda s: (s / "A" / "head.csv").write_text(
         (s / "A" / "head.csv").read_text().replace("gaze_z", "gaze_w", 1)),
     ("head.csv", "gaze_w")),
    ("head-zero-gaze",
     lambda s: (s / "A" / "head.csv").write_text(
         (s / "A" / "head.csv").read_text().replace(
             (s / "A" / "head.csv").read_text().splitlines()[5],
             "4,0.1,0.04,1.5,0,0,0")),
     ("head.csv", "frame 4", "gaze")),
    ("toml-syntax", lambda s: _edit_script(s, "fps = 25", "fps = = 25"), ("edit.toml", "TOML")),
    ("unknown-key", lambda s: _edit_script(s, "fps = 25", "fps = 25\nfsp = 3"),
     ("fsp", "did you mean")),
    ("wrong-type", lambda s: _edit_script(s, "voxel = 0.02", 'voxel = "0.02"'),
     ("grid.voxel", "number")),
    ("zero-voxel", lambda s: _edit_script(s, "voxel = 0.02", "voxel = 0"), ("grid.voxel",)),
    ("negative-voxel", lambda s: _edit_script(s, "voxel = 0.02", "voxel = -0.02"),
     ("grid.voxel",)),
    ("zero-step", lambda s: _edit_script(s, "step_xy = 0.02", "step_xy = 0.0"),
     ("grid.step_xy",)),
    ("negative-step-deg", lambda s: _edit_script(s, "step_deg = 10.0", "step_deg = -10.0"),
     ("grid.step_deg",)),
    ("negative-contact",
     lambda s: _edit_script(s, "contact = 0.02", "contact = -0.02"),
     ("key[0].tolerance.contact",)),
    ("negative-frames-tol",
     lambda s: _edit_script(s, "frames = 1,", "frames = -1,"), ("key[0].tolerance.frames",)),
    ("key-out-of-range", lambda s: _edit_script(s, "A = [20, 28]", "A = [20, 31]"),
     ("key[1].A", "30 frames")),
    ("key-reversed", lambda s: _edit_script(s, "B = [6, 14]", "B = [14, 6]"),
     ("key[0].B", "reversed")),
    ("key-overlapping", lambda s: _edit_script(s, "A = [20, 28]", "A = [10, 28]"),
     ("key[1].A", "key[0].A")),
    ("key-unpaired", lambda s: _edit_script(s, "B = [20, 28]\n", ""), ("key[1].B", "missing")),
    ("unknown-type", lambda s: _edit_script(s, 'type = "end&end"', 'type = "end&ned"'),
     ("key[0].type", "end&end")),
    ("unknown-part", lambda s: _edit_script(s, 'parts = ["hand", "hand"]',
                                            'parts = ["hand", "sword"]'),
     ("key[0].parts[1]", "sword", "hand")),
    ("path-escapes",
     lambda s: _edit_script(s, '"A/head.csv"', '"../../etc/passwd"'),
     ("actors.A.head", "../../etc/passwd", "leaves")),
    ("frame-not-a-mesh", lambda s: _write_ply_text(s / BAD_FRAME, "hello, I am not a mesh\n"),
     ("body_0008.ply", "frame 8")),
    ("frame-empty", lambda s: (s / BAD_FRAME).write_bytes(b""),
     ("body_0008.ply", "frame 8", "0 bytes")),
    ("frame-truncated", lambda s: _truncate(s / BAD_FRAME), ("body_0008.ply", "frame 8")),
    ("frame-nan", lambda s: _nan_mesh(s / BAD_FRAME, np.nan), ("body_0008.ply", "NaN")),
    ("frame-inf", lambda s: _nan_mesh(s / BAD_FRAME, np.inf), ("body_0008.ply", "infinite")),
    ("frame-degenerate", lambda s: _degenerate(s / BAD_FRAME), ("body_0008.ply", "degenerate")),
]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_sentence_and_keeps_output(case, command, scene, capsys):
    _, damage, names = case
    damage(scene)
    out = _with_marker(scene.parent / "out")
    fails_cleanly(_argv(command, scene / "edit.toml", out), capsys, out=out, names=names)


@pytest.mark.parametrize("command", ("edit", "search", "mhv"))
def test_bad_input_leaves_no_new_output_folder(command, scene, capsys):
    _edit_script(scene, 'type = "end&end"', 'type = "end&ned"')
    out = scene.parent / "never"
    fails_cleanly(_argv(command, scene / "edit.toml", out), capsys, out=out)
    assert not out.exists()


@pytest.mark.parametrize("command", COMMANDS)
def test_missing_script(command, tmp_path, capsys):
    out = _with_marker(tmp_path / "out")
    fails_cleanly(_argv(command, tmp_path / "nope.toml", out), capsys, out=out,
                  names=("nope.toml",))


@pytest.mark.parametrize("command", ("edit", "search", "mhv"))
def test_output_folder_is_a_file(command, scene, capsys):
    out = scene.parent / "out.txt"
    out.write_text("not a folder\n")
    fails_cleanly(_argv(command, scene / "edit.toml", out), capsys, out=out,
                  names=(str(out), "--out"))
    inside = scene.parent / "out.txt" / "run"
    fails_cleanly(_argv(command, scene / "edit.toml", inside), capsys, names=("out.txt",))


@pytest.mark.parametrize("command", ("edit", "search", "mhv", "synth"))
def test_output_folder_not_writable(command, scene, capsys, monkeypatch):
    parent = scene.parent / "locked"
    parent.mkdir()
    out = parent / "run"
    real = os.access
    # the tests run as root, for whom permission bits do not apply: simulate a normal user
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == parent
                        else real(p, mode, **kw))
    argv = ["synth", "--out", str(out)] if command == "synth" \
        else _argv(command, scene / "edit.toml", out)
    fails_cleanly(argv, capsys, out=out, names=(str(out), "not writable"))


def test_mm_declared_as_m_is_warned_then_one_sentence(scene, capsys):
    """Metre meshes declared as mm are 1000x too small: a warning naming the units that fit,
    then (nothing is bigger than a voxel) one sentence pointing at the units."""
    script = _edit_script(scene, 'units = "m"', 'units = "mm"')
    out = _with_marker(scene.parent / "out")
    before = _listing(out)
    code = main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and not any("Traceback" in ln for ln in lines)
    warned = [ln for ln in lines if ln.startswith("mhvcsp edit: warning: ")]
    assert warned and all("it fits units = 'm'" in ln for ln in warned), lines
    errors = [ln for ln in lines if ln not in warned]
    assert len(errors) == 1 and "units" in errors[0] and "internal error" not in errors[0]
    assert _listing(out) == before
    # validate --open-frames warns too, and still passes: the files are valid meshes
    assert main(["-q", "validate", str(script), "--open-frames"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "body_0000.ply" in err and "units = 'm'" in err


def test_mm_data_declared_as_m_is_warned(scene, capsys):
    """Millimetre meshes declared as metres: 1000x too large, the warning says units = 'mm'."""
    for path in sorted((scene / "A").glob("*.ply"))[:2]:
        mesh = trimesh.load(path, process=False)
        mesh.apply_scale(1000.0)
        mesh.export(path)
    assert main(["-q", "validate", str(scene / "edit.toml"), "--open-frames"]) == 0
    err = capsys.readouterr().err
    assert "body_0000.ply" in err and "it fits units = 'mm'" in err


def test_search_step_needing_too_much_memory(scene, capsys, monkeypatch):
    """The memory estimate is checked before any rotation is evaluated. (A real 0.001 degree
    step reaches the same sentence at 21 GiB, but only after ~60 s of window preparation,
    so the limit is lowered here instead.)"""
    import mhvcsp.search

    monkeypatch.setattr(mhvcsp.search, "DEFAULT_MAX_MEMORY", 2**20)
    for command in ("search", "edit"):
        out = _with_marker(scene.parent / f"out-{command}")
        fails_cleanly(_argv(command, scene / "edit.toml", out), capsys, out=out,
                      names=("reach0", "GiB", "grid.step_xy"))


def test_voxel_so_fine_the_grid_would_not_fit(scene, capsys):
    _edit_script(scene, "voxel = 0.02", "voxel = 0.0001")
    _edit_script(scene, "step_xy = 0.02", "step_xy = 0.0001")
    out = _with_marker(scene.parent / "out")
    fails_cleanly(_argv("edit", scene / "edit.toml", out), capsys, out=out,
                  names=("frame 6", "voxels", "coarser"))


def test_absolute_path_is_allowed_with_a_warning(scene, capsys):
    head = scene / "A" / "head.csv"
    script = _edit_script(scene, '"A/head.csv"', json.dumps(str(head)))
    assert main(["-q", "validate", str(script)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mhvcsp validate: warning: ")
    assert "actors.A.head" in err[0] and "absolute" in err[0]


def test_validate_says_valid_only_after_every_check(scene, capsys):
    (scene / "B" / "hand_0029.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 9\n")
    code = main(["-q", "validate", str(scene / "edit.toml"), "--open-frames"])
    captured = capsys.readouterr()
    assert code != 0 and "valid edit script" not in captured.out
    assert "hand_0029.ply (frame 29)" in captured.err


@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_workers_must_be_positive(scene, value, capsys):
    for command in ("edit", "search"):
        out = _with_marker(scene.parent / "out")
        before = _listing(out)
        with pytest.raises(SystemExit) as exc:
            main([command, str(scene / "edit.toml"), "--out", str(out), "--workers", value])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and "Traceback" not in err
        assert "--workers" in err.strip().splitlines()[-1] and value in err
        assert _listing(out) == before


def test_unknown_key_segment_for_search(scene, capsys):
    out = _with_marker(scene.parent / "out")
    fails_cleanly(["search", str(scene / "edit.toml"), "--key", "reach7", "--out", str(out)],
                  capsys, out=out, names=("reach7", "did you mean 'reach"))


# ---------------------------------------------------------------------------------------------
# render and compare
# ---------------------------------------------------------------------------------------------
def test_render_bad_run_folders(tmp_path, capsys):
    fails_cleanly(["render", str(tmp_path / "nothere")], capsys, names=("nothere",))
    empty = tmp_path / "empty"
    empty.mkdir()
    fails_cleanly(["render", str(empty)], capsys, out=empty, names=("timeline.json",))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "timeline.json").write_text('{"frames": [')
    (broken / "result.json").write_text("{}")
    fails_cleanly(["render", str(broken)], capsys, out=broken, names=("timeline.json", "JSON"))
    (broken / "timeline.json").write_text('{"frames": []}')
    fails_cleanly(["render", str(broken)], capsys, out=broken, names=("timeline.json", "frames"))


def test_render_unknown_view_and_renders_folder_is_a_file(scene, capsys):
    run = scene.parent / "run"
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(run),
                 "--workers", "1"]) == 0
    capsys.readouterr()
    fails_cleanly(["render", str(run), "--views", "orbitt"], capsys, out=run,
                  names=("orbitt", "did you mean 'orbit'"))
    fails_cleanly(["render", str(run), "--frames", "20:10"], capsys, out=run,
                  names=("20:10",))
    (run / "renders").write_text("in the way\n")
    fails_cleanly(["render", str(run), "--views", "sheet", "--size", "64x48"], capsys, out=run,
                  names=("renders", "is a file"))


def test_compare_bad_images(tmp_path, capsys):
    image = tmp_path / "a.png"
    import imageio.v3 as iio

    iio.imwrite(image, np.zeros((8, 8, 3), np.uint8))
    text = tmp_path / "notes.png"
    text.write_text("not an image\n")
    fails_cleanly(["compare", str(image), str(tmp_path / "missing.png")], capsys,
                  names=("missing.png",))
    fails_cleanly(["compare", str(text), str(image)], capsys, names=("notes.png",))
    for flag in ("--fail", "--failpercent", "--hardfail"):
        with pytest.raises(SystemExit) as exc:
            main(["compare", str(image), str(image), flag, "-1"])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and flag in err and "Traceback" not in err
    assert main(["compare", str(image), str(image)]) == 0


def test_synth_output_folder_is_a_file(tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("x")
    fails_cleanly(["synth", "--out", str(out)], capsys, out=out, names=(str(out), "is a file"))


# ---------------------------------------------------------------------------------------------
# faults inside a stage
# ---------------------------------------------------------------------------------------------
def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


def _interrupt_mhv_after_first_volume():
    import mhvcsp.mhvdump

    real = mhvcsp.mhvdump.write_volume
    calls = []

    def write(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt
        calls.append(1)
        return real(*args, **kwargs)

    return mhvcsp.mhvdump, "write_volume", write


INTERRUPTS = {
    "edit-search": ("edit", lambda: (__import__("mhvcsp.search").search, "search", _interrupt)),
    "edit-paths": ("edit", lambda: (__import__("mhvcsp.paths").paths, "transitional_path",
                                    _interrupt)),
    "edit-write": ("edit", lambda: (__import__("mhvcsp.io").io, "write_json", _interrupt)),
    "search-search": ("search", lambda: (__import__("mhvcsp.search").search, "search",
                                         _interrupt)),
    "mhv-volumes": ("mhv", _interrupt_mhv_after_first_volume),
}


@pytest.mark.parametrize("fresh", [False, True], ids=["existing-out", "new-out"])
@pytest.mark.parametrize("where", list(INTERRUPTS))
def test_ctrl_c_in_a_stage_leaves_no_result(where, fresh, scene, capsys, monkeypatch):
    command, target = INTERRUPTS[where]
    module, name, replacement = target()
    monkeypatch.setattr(module, name, replacement)
    out = scene.parent / "out"
    if not fresh:
        _with_marker(out)
    before, siblings = _listing(out), _siblings(scene)
    code = main(["-q", *_argv(command, scene / "edit.toml", out)])
    err = capsys.readouterr().err
    assert code == 130 and "interrupted" in err and "Traceback" not in err
    assert _listing(out) == before
    if fresh and out.exists():  # only the finished cache entries (README), never a result
        assert [p.name for p in out.iterdir()] == ["cache"]
        assert not [p for p in (out / "cache").rglob("*") if p.name.startswith(".")]
        shutil.rmtree(out)
    assert _siblings(scene) == siblings


def _failing_solver_on_call(n: int):
    """`mhvcsp.paths.path_solver` whose `n`-th solver raises as CasADi does on an evaluation
    error; the other calls get the real solver."""
    import mhvcsp.paths

    real = mhvcsp.paths.path_solver
    calls = []

    class Failing:
        def __init__(self, solver):
            self.solver = solver

        def __call__(self, **kwargs):
            raise RuntimeError("Error in Function::call for 'solver' [IpoptInterface] at "
                               ".../casadi/core/function.cpp: Invalid_Number_Detected")

        def stats(self):
            return {}

        def size1_in(self, name):
            return self.solver.size1_in(name)

    def solver(*args, **kwargs):
        calls.append(1)
        s = real(*args, **kwargs)
        return Failing(s) if len(calls) == n else s

    return solver


def test_ipopt_failure_is_reported_for_its_segment_and_the_rest_kept(scene, capsys,
                                                                      monkeypatch):
    import mhvcsp.paths

    good = scene.parent / "good"
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(good),
                 "--workers", "1"]) == 0
    capsys.readouterr()
    monkeypatch.setattr(mhvcsp.paths, "path_solver", _failing_solver_on_call(2))
    bad = scene.parent / "bad"
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(bad),
                 "--workers", "1"]) == 0
    captured = capsys.readouterr()
    ok = json.loads((good / "result.json").read_text())
    res = json.loads((bad / "result.json").read_text())
    ipopt = [t for t in res["transitional"] if t["method"] == "ipopt"]
    failed = [t for t in ipopt if not t["success"]]
    assert len(ipopt) == 2 and len(failed) == 1
    assert failed[0]["status"].startswith("error: ") and "Invalid_Number" in failed[0]["status"]
    assert f"path of {failed[0]['actor']} in {failed[0]['name']} did not converge" in captured.out
    # every other segment and every key segment is as in the clean run
    for a, b in zip(ok["transitional"], res["transitional"]):
        if b is not failed[0]:
            assert a == b
    assert [k["chosen"] for k in ok["key"]] == [k["chosen"] for k in res["key"]]
    good_tl = json.loads((good / "timeline.json").read_text())["frames"]
    bad_tl = json.loads((bad / "timeline.json").read_text())["frames"]
    assert len(good_tl) == len(bad_tl) == res["frames"]
    lo, hi = failed[0]["frames"]["timeline"]
    actor = failed[0]["actor"]
    for t, (g, b) in enumerate(zip(good_tl, bad_tl)):
        if not lo <= t < hi:
            assert g == b
        for a in ("A", "B"):  # the failed segment keeps the warm start: finite rigid transforms
            m = np.array(b[a]["transform"])
            assert np.isfinite(m).all()
            np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-8)
    assert actor in ("A", "B")


def test_empty_solution_group_stops_with_the_explanation(scene, capsys):
    _edit_script(scene, "tolerance = { frames = 1, contact = 0.02 }",
                 "tolerance = { frames = 1, contact = 0.02 }\nbounds = { L = [50.0, 60.0] }")
    out = _with_marker(scene.parent / "out")
    line = fails_cleanly(_argv("edit", scene / "edit.toml", out), capsys, out=out,
                         names=("reach0", "no solution", "bounds", "bounds.L"))
    assert line.startswith("mhvcsp edit: key segment 'reach0' has no solution: ")
    # the search command writes the groups it found and explains the empty one; exit status 3
    sout = scene.parent / "search"
    assert main(["-q", "search", str(scene / "edit.toml"), "--out", str(sout),
                 "--workers", "1"]) == 3
    captured = capsys.readouterr()
    assert "no solution for reach0" in captured.out
    res = json.loads((sout / "result.json").read_text())
    assert res["key"][0]["solutions"] == 0 and "bounds.L" in res["key"][0]["explanation"]
    assert res["key"][1]["solutions"] > 0


# ---------------------------------------------------------------------------------------------
# determinism
# ---------------------------------------------------------------------------------------------
def _without_timing(result: dict) -> dict:
    result = json.loads(json.dumps(result))
    result.pop("timing", None)
    for k in result.get("key", []):
        k.pop("seconds", None)
    return result


def _assert_same_run(a: Path, b: Path) -> None:
    for name in ("timeline.json", "roots.json"):
        if (a / name).exists() or (b / name).exists():
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    csvs = sorted(p.name for p in (a / "solutions").iterdir())
    assert csvs == sorted(p.name for p in (b / "solutions").iterdir()) and csvs
    for name in csvs:
        assert (a / "solutions" / name).read_bytes() == (b / "solutions" / name).read_bytes()
    ra = _without_timing(json.loads((a / "result.json").read_text()))
    rb = _without_timing(json.loads((b / "result.json").read_text()))
    assert ra == rb


def test_same_inputs_same_bytes_across_runs_and_process_counts(scene, capsys):
    runs = {}
    for tag, workers in (("w1", "1"), ("w1-again", "1"), ("w2", "2")):
        runs[tag] = scene.parent / tag
        assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(runs[tag]),
                     "--workers", workers]) == 0
    for command in ("search",):
        for tag, workers in (("s1", "1"), ("s2", "2")):
            runs[tag] = scene.parent / tag
            assert main(["-q", command, str(scene / "edit.toml"), "--out", str(runs[tag]),
                         "--workers", workers]) == 0
    capsys.readouterr()
    _assert_same_run(runs["w1"], runs["w1-again"])
    _assert_same_run(runs["w1"], runs["w2"])
    _assert_same_run(runs["s1"], runs["s2"])
    # a rerun into the same folder, from the cache, changes nothing either
    first = runs["w1"] / "timeline.json"
    saved = scene.parent / "first.json"
    shutil.copy(first, saved)
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(runs["w1"]),
                 "--workers", "1"]) == 0
    assert first.read_bytes() == saved.read_bytes()


@pytest.mark.slow
def test_same_bytes_local_versus_dask(scene, capsys):
    distributed = pytest.importorskip("distributed")
    local = scene.parent / "local"
    assert main(["-q", "search", str(scene / "edit.toml"), "--out", str(local),
                 "--workers", "1"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = scene.parent / "dask"
        assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(dask),
                     "--scheduler", cluster.scheduler_address]) == 0
        dask_search = scene.parent / "dask-search"
        assert main(["-q", "search", str(scene / "edit.toml"), "--out", str(dask_search),
                     "--scheduler", cluster.scheduler_address]) == 0
    edit_local = scene.parent / "edit-local"
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(edit_local),
                 "--workers", "1"]) == 0
    capsys.readouterr()
    _assert_same_run(local, dask_search)
    _assert_same_run(edit_local, dask)


# ---------------------------------------------------------------------------------------------
# an edit script is data
# ---------------------------------------------------------------------------------------------
CODE_IN_STRINGS = [
    ('name = "reach0"', 'name = "__import__(\'os\').system(\'touch PWNED\')"', "key[0].name"),
    ('name = "reach0"', 'name = "../../escaped"', "key[0].name"),
    ('"A/body_{frame:04d}.ply"', '"A/body_{frame.__class__.__init__.__globals__}.ply"',
     "actors.A.frames"),
    ('"A/body_{frame:04d}.ply"', '"A/body_{frame!r}.ply"', "actors.A.frames"),
    ('"A/body_{frame:04d}.ply"', '"A/body_{os.system}.ply"', "actors.A.frames"),
    ('"A/head.csv"', '"$(touch PWNED)"', "actors.A.head"),
    ("fps = 25", "fps = \"__import__('os').system('touch PWNED') or 25\"", "fps"),
]


@pytest.mark.parametrize("old,new,key", CODE_IN_STRINGS)
def test_code_in_a_script_is_just_a_string(old, new, key, scene, capsys, monkeypatch):
    monkeypatch.chdir(scene)
    _edit_script(scene, old, new)
    out = _with_marker(scene.parent / "out")
    for command in ("validate", "edit"):
        fails_cleanly(_argv(command, scene / "edit.toml", out), capsys, out=out, names=(key,))
    assert not list(scene.parent.rglob("PWNED")) and not list(scene.parent.rglob("escaped*"))


BAD_VALUES = ("-1", "0", "1e12", "-0.5", '"x"', '""', "[]", "{}", "true", "nan", "inf",
              "[1]", '["a", "b"]', "[5, 2]", "[0, 1000000000]")


def test_every_value_of_the_script_replaced_or_dropped_is_one_sentence_or_valid(scene, capsys):
    """A sweep over the script: each ``name = value`` line in turn gets every value of
    `BAD_VALUES` or is dropped, and `mhvcsp validate` either accepts the script or refuses it
    in one sentence (never an internal error); 448 scripts."""
    script = scene / "edit.toml"
    original = script.read_text().splitlines()
    tried = refused = 0
    for n, line in enumerate(original):
        name, eq, _ = line.partition(" = ")
        if not eq or line.startswith("#"):
            continue
        for value in (*BAD_VALUES, None):
            lines = list(original)
            if value is None:
                del lines[n]
            else:
                lines[n] = f"{name} = {value}"
            script.write_text("\n".join(lines) + "\n")
            code = main(["-q", "validate", str(script)])
            err = capsys.readouterr().err
            tried += 1
            where = f"{lines[n] if value is not None else 'no ' + name!r}"
            assert "Traceback" not in err and "internal error" not in err, (where, err)
            if code != 0:
                refused += 1
                sentences = [ln for ln in err.splitlines() if ln.startswith("mhvcsp validate: ")
                             and "warning:" not in ln]
                assert len(sentences) == 1 and code == 2, (where, code, err)
    assert tried > 300 and refused > 0.8 * tried


def test_nothing_is_written_outside_out(scene, capsys):
    snapshot = _listing(scene)
    out = scene.parent / "run"
    assert main(["-q", "edit", str(scene / "edit.toml"), "--out", str(out), "--workers", "1",
                 "--meshes"]) == 0
    capsys.readouterr()
    assert _listing(scene) == snapshot
    assert sorted(p.name for p in scene.parent.iterdir()) == ["run", "scene"]


# ---------------------------------------------------------------------------------------------
# meshes from real capture
# ---------------------------------------------------------------------------------------------
PITCH = 0.01
R = 0.25


def _sphere(centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    m.apply_translation(centre)
    return m


def _concat(*meshes) -> trimesh.Trimesh:
    return trimesh.util.concatenate(meshes)


def _holes(m: trimesh.Trimesh) -> trimesh.Trimesh:
    keep = np.random.default_rng(0).random(len(m.faces)) > 0.01
    return trimesh.Trimesh(m.vertices, m.faces[keep], process=False)


def _fins_and_duplicates(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """Non-manifold: faces repeated, fins on edges (three or four faces per edge)."""
    v = m.vertices.copy()
    extra_v, extra_f = [], []
    for f in m.faces[::97]:
        a, b = v[f[0]], v[f[1]]
        extra_v.append((a + b) / 2 * 1.2)  # a fin sticking out of edge (a, b)
        extra_f.append([f[0], f[1], len(v) + len(extra_v) - 1])
    faces = np.concatenate([m.faces, m.faces[::50], np.array(extra_f)])
    return trimesh.Trimesh(np.concatenate([v, extra_v]), faces, process=False)


def _flipped(m: trimesh.Trimesh) -> trimesh.Trimesh:
    m = m.copy()
    m.invert()
    return m


SPHERE_V = 4.0 / 3.0 * np.pi * R ** 3
D = 0.3  # centre distance of the overlapping pair
LENS_V = np.pi * (4 * R + D) * (2 * R - D) ** 2 / 12

# defect -> (mesh, volume of the closed shape in m^3)
DEFECTS = {
    "flipped-normals": (lambda: _flipped(_sphere()), SPHERE_V),
    "holes": (lambda: _holes(_sphere()), SPHERE_V),
    "two-components": (lambda: _concat(_sphere(), _sphere((1.0, 0.0, 0.0))), 2 * SPHERE_V),
    "self-intersecting": (lambda: _concat(_sphere(), _sphere((D, 0.0, 0.0))),
                          2 * SPHERE_V - LENS_V),
    "one-component-flipped": (lambda: _concat(_sphere(), _flipped(_sphere((1.0, 0.0, 0.0)))),
                              2 * SPHERE_V),
    "non-manifold": (lambda: _fins_and_duplicates(_sphere()), SPHERE_V),
}


@pytest.mark.parametrize("ext", [".ply", ".stl", ".obj"])
@pytest.mark.parametrize("defect", list(DEFECTS))
def test_capture_defects_load_and_voxelise_sensibly(defect, ext, tmp_path):
    from mhvcsp.inputs.sequence import load_mesh
    from mhvcsp.volumes.voxel import voxelize

    make, volume = DEFECTS[defect]
    mesh = make()
    if defect in ("holes", "non-manifold"):
        edges = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        per_edge = np.unique(edges, axis=0, return_counts=True)[1]
        assert (per_edge != 2).any()  # the defect is really there
    path = tmp_path / f"frame{ext}"
    mesh.export(path)
    loaded = load_mesh(path, units="m", up="z", frame=0)
    assert len(loaded.faces) == len(mesh.faces)
    n = len(voxelize(loaded, PITCH, name=str(path)))
    assert n * PITCH ** 3 == pytest.approx(volume, rel=0.03), defect


# ---------------------------------------------------------------------------------------------
# fuzz: the loaders never crash
# ---------------------------------------------------------------------------------------------
HEADERS = {
    ".ply": [b"", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                  b"property float y\nproperty float z\nelement face 1\n"
                  b"property list uchar int vertex_indices\nend_header\n",
             b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
             b"property float y\nproperty float z\nelement face 1\n"
             b"property list uchar int vertex_indices\nend_header\n",
             b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n"
             b"property double x\nend_header\n"],
    ".obj": [b"", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 ", b"v nan 0 0\nv 1 0 0\nv 0 1 0\n"
                  b"f 1 2 3\n", b"mtllib missing.mtl\nusemtl x\nvt 0 0\nf 1/1 2/2 "],
    ".stl": [b"", b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n",
             b"\0" * 80 + (10**6).to_bytes(4, "little")],
}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(ext=st.sampled_from(sorted(HEADERS)), header=st.integers(0, 3),
       tail=st.binary(max_size=300))
def test_loaders_never_crash_on_random_bytes(ext, header, tail, tmp_path):
    from mhvcsp.inputs.sequence import load_mesh

    heads = HEADERS[ext]
    path = tmp_path / f"fuzz{ext}"
    path.write_bytes(heads[header % len(heads)] + tail)
    try:
        mesh = load_mesh(path, units="mm", up="y", frame=3)
    except MeshError as exc:
        assert "fuzz" in str(exc) and "frame 3" in str(exc)
        return
    assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()
    assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)


_HEADER = "frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n"


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=st.booleans(), text=st.text(alphabet="0123456789.,-e naif\n\r\t\"", max_size=200))
def test_head_track_loader_never_crashes(header, text, tmp_path):
    from mhvcsp.errors import HeadTrackError
    from mhvcsp.inputs.sequence import HeadTrack

    path = tmp_path / "head.csv"
    path.write_text((_HEADER if header else "") + text)
    try:
        track = HeadTrack.from_csv(path, units="cm", up="y")
    except HeadTrackError as exc:
        assert "head.csv" in str(exc)
        return
    assert np.isfinite(track.eye).all()
    np.testing.assert_allclose(np.linalg.norm(track.gaze, axis=1), 1.0)


# ---------------------------------------------------------------------------------------------
# in a real process: exit status, stderr, Ctrl-C
# ---------------------------------------------------------------------------------------------
def _mhvcsp(*argv, **kwargs):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MHVCSP_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "mhvcsp", *argv], capture_output=True,
                          text=True, timeout=120, env=env, **kwargs)


def test_subprocess_bad_inputs_exit_non_zero_without_traceback(scene):
    _edit_script(scene, 'type = "end&end"', 'type = "end&ned"')
    out = _with_marker(scene.parent / "out")
    before = _listing(out)
    for argv in (["validate", str(scene / "edit.toml")],
                 ["edit", str(scene / "edit.toml"), "--out", str(out)],
                 ["render", str(scene / "missing")]):
        proc = _mhvcsp(*argv)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert _listing(out) == before
    proc = _mhvcsp("--debug", "validate", str(scene / "edit.toml"))
    assert proc.returncode != 0 and "Traceback" in proc.stderr  # --debug shows it


def test_subprocess_ctrl_c_during_an_edit(scene):
    """SIGINT as soon as the edit reports its first stage: exit 130, no result anywhere."""
    import signal

    out = _with_marker(scene.parent / "out")
    before, siblings = _listing(out), _siblings(out)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "mhvcsp", "edit", str(scene / "edit.toml"),
                             "--out", str(out), "--workers", "1"], stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)
    first = proc.stderr.readline()
    assert "mhv 0/2" in first, first   # the first stage has started, none of its steps done
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert _listing(out) == before and _siblings(out) == siblings


@pytest.mark.parametrize("frame", [2, 17, 29])  # before, between and after the key segments
def test_bad_frame_outside_the_key_segments(frame, scene, capsys):
    (scene / "B" / f"body_{frame:04d}.ply").write_text("solid broken\nfacet normal\n")
    out = _with_marker(scene.parent / "out")
    fails_cleanly(_argv("edit", scene / "edit.toml", out), capsys, out=out,
                  names=(f"body_{frame:04d}.ply", f"frame {frame}"))
    fails_cleanly(_argv("validate", scene / "edit.toml", out), capsys,
                  names=(f"body_{frame:04d}.ply", f"frame {frame}"))


def test_unreachable_scheduler_is_one_sentence(monkeypatch, tmp_path, capsys):
    """A scheduler address where nothing listens: one sentence naming it, no partial output."""
    from scenes import write_reach_scene

    import mhvcsp.search.executors as ex

    monkeypatch.setattr(ex, "DASK_CONNECT_TIMEOUT", "2s")
    script = write_reach_scene(tmp_path / "data")
    out = tmp_path / "run"
    code = main(["search", str(script), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code != 0
    assert "tcp://127.0.0.1:9" in err and "Traceback" not in err
    assert not out.exists()


def test_workers_dying_is_reported(monkeypatch, tmp_path, capsys):
    """When Dask gives up on a chunk because its workers kept dying (KilledWorker), the run
    stops with one sentence and writes nothing."""
    import distributed

    from scenes import write_reach_scene

    def dying(futures):
        from types import SimpleNamespace

        raise distributed.KilledWorker("_run_chunk_with-0",
                                       SimpleNamespace(address="tcp://127.0.0.1:1"), 3)
        yield  # pragma: no cover

    monkeypatch.setattr(distributed, "as_completed", dying)
    script = write_reach_scene(tmp_path / "data")
    out = tmp_path / "run"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        code = main(["-q", "edit", str(script), "--out", str(out), "--scheduler",
                     cluster.scheduler_address])
    err = capsys.readouterr().err
    assert code != 0
    assert "died" in err and "Traceback" not in err
    assert not (out / "result.json").exists()


def test_million_triangle_frame_loads_and_voxelises(tmp_path):
    """A frame of 1.3 million triangles (a finely tessellated sphere) loads and voxelises to its
    closed-form volume."""
    from mhvcsp.inputs.sequence import load_mesh
    from mhvcsp.volumes.voxel import voxelize

    path = tmp_path / "big.ply"
    trimesh.creation.icosphere(subdivisions=8, radius=0.3).export(path)
    mesh = load_mesh(path)
    assert len(mesh.faces) > 1_000_000
    volume = len(voxelize(mesh, 0.01)) * 0.01 ** 3
    assert volume == pytest.approx(4 / 3 * np.pi * 0.3 ** 3, rel=0.01)
