"""Time shifts of a key segment (METHOD.md section 7): every dt searched, chosen with the pose,
the timeline and the solution CSV follow it."""
from __future__ import annotations

import csv
import json

import pytest

from mhvcsp.errors import ScriptError
from mhvcsp.inputs.script import parse_script
from scenes import write_reach_scene


@pytest.fixture(scope="module")
def shifted_run(tmp_path_factory):
    from mhvcsp.edit import run_edit

    root = tmp_path_factory.mktemp("shift")
    script = write_reach_scene(root, n_frames=40, keys=((6, 14), (24, 32)))
    text = script.read_text()
    # B's range of the first key marked 4 frames late, with room to slide either way
    script.write_text(text.replace("B = [6, 14]", "B = [10, 18]\nshift = [-6, 6]", 1))
    result = run_edit(script, root / "run", workers=1)
    return root / "run", result


@pytest.mark.slow
def test_every_shift_searched_and_followed(shifted_run):
    out, result = shifted_run
    rec = result.shifts[0]
    assert [c["dt"] for c in rec["candidates"]] == list(range(-6, 7))
    dt = rec["dt"]
    assert dt in rec["equally_good"]
    # the chosen dt is the deepest inside the equally good shifts (outside: beyond [lo, hi])
    good = set(rec["equally_good"])
    outside = [d for d in range(-7, 8) if d not in good]
    depth = {d: min(abs(d - o) for o in outside) for d in good}
    assert depth[dt] == max(depth.values())
    # the timeline shows B's slid range in the key segment
    seg = result.plan.timeline.keys[0]
    assert tuple(seg.source["B"]) == (10 + dt, 18 + dt)
    data = json.loads((out / "result.json").read_text())
    assert data["key"][0]["chosen"]["dt"] == dt
    assert data["key"][0]["frames"]["B"] == [10 + dt, 18 + dt]
    assert "dt" not in data["key"][1]["chosen"]
    with open(out / "solutions" / "reach0.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["x", "y", "phi", "L", "theta_A", "theta_B", "dt"]
    counts = {c["dt"]: c["solutions"] for c in rec["candidates"]}
    assert len(rows) - 1 == sum(counts.values())
    seen = {}
    for r in rows[1:]:
        seen[int(r[6])] = seen.get(int(r[6]), 0) + 1
    assert seen == {d: n for d, n in counts.items() if n}
    with open(out / "solutions" / "reach1.csv", newline="") as fh:
        assert next(csv.reader(fh)) == ["x", "y", "phi", "L", "theta_A", "theta_B"]


def _script(tmp_path, extra: str, b="[10, 18]"):
    base = write_reach_scene(tmp_path, n_frames=40, keys=((6, 14), (24, 32)))
    return base.read_text().replace("B = [6, 14]", f"B = {b}\n{extra}", 1)


@pytest.mark.parametrize("extra, message", [
    ("shift = [1, 3]", "must hold 0"),
    ("shift = [-2.0, 2]", "must be an integer"),
    ("shift = [-11, 0]", "before frame 0"),
    ("shift = 3", "[lo, hi]"),
])
def test_bad_shift_is_refused(tmp_path, extra, message):
    import re

    text = _script(tmp_path, extra)
    with pytest.raises(ScriptError, match=re.escape(message)):
        parse_script(text, base_dir=tmp_path)


def test_shift_beyond_capture_is_refused(tmp_path):
    from mhvcsp.plan import plan_edit

    text = _script(tmp_path, "", b="[10, 18]").replace("B = [24, 32]", "B = [30, 38]\nshift = [0, 3]")
    (tmp_path / "edit.toml").write_text(text)
    with pytest.raises(ScriptError, match="beyond B's capture"):
        plan_edit(tmp_path / "edit.toml")


@pytest.mark.slow
def test_late_range_recovered_on_the_demo_capture(tmp_path):
    """The demo's after-guard (start&start, e_t = 2) with B's range marked 4 frames late: with
    shift = [-6, 6] the chosen dt is within one frame of -4 (the margin rule puts it in the
    middle of the shifts that keep solutions)."""
    from mhvcsp import synth
    from mhvcsp.edit import edit

    synth.write_synthetic(tmp_path, size="demo", seed=0, progress=False, workers=1)
    text = (tmp_path / "edit.toml").read_text()
    head, *tables = text.split("[[key]]")
    key = next(t for t in tables if 'name = "after-guard"' in t)
    tail = "[path]" + text.split("[path]")[1]
    start, stop = (int(v) for v in key.split("B = [")[1].split("]")[0].split(","))
    key = key.replace(f"B = [{start}, {stop}]", f"B = [{start + 4}, {stop + 4}]\nshift = [-6, 6]")
    (tmp_path / "edit.toml").write_text(head + "[[key]]" + key + tail)
    result = edit(tmp_path / "edit.toml", workers=2)
    rec = result.shifts[0]
    assert abs(rec["dt"] - (-4)) <= 1, rec
    assert tuple(result.plan.timeline.keys[0].source["B"]) == (start + 4 + rec["dt"],
                                                               stop + 4 + rec["dt"])
