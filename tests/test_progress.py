"""One progress style for every long stage (mhvcsp.progress.Reporter)."""
from __future__ import annotations

import io
import re

from mhvcsp.progress import Reporter


def _lines(text: str) -> list[str]:
    return [re.sub(r"^\[\s*[0-9.]+ s\] ", "", line) for line in text.splitlines()]


class _Clock:
    """A clock the test moves: ``clock.now`` seconds."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_short_stage_is_one_timed_line_in_a_log():
    """The edit's paths stage of 20 steps was 21 lines on a pipe; now it is the line of its
    start, in both interfaces (the edit's callback, rich's tasks of the renders)."""
    calls, tasks, clock = io.StringIO(), io.StringIO(), _Clock()
    rep = Reporter(stream=calls, terminal=False, clock=clock)
    bar = Reporter(stream=tasks, terminal=False, clock=clock)
    task = bar.add_task("paths", total=20)
    for done in range(21):
        rep("paths", done, 20)
        bar.advance(task) if done else None
        clock.now += 0.2
    rep("paths", 20, 20)   # repeated: nothing more
    assert _lines(calls.getvalue()) == ["paths 0/20"] == _lines(tasks.getvalue())
    assert re.match(r"^\[\s*0\.0 s\] paths 0/20$", calls.getvalue().strip())


def test_a_long_stage_shows_it_is_alive_every_ten_seconds():
    out, clock = io.StringIO(), _Clock()
    rep = Reporter(stream=out, terminal=False, clock=clock)
    for done in range(10):
        rep("search", done, 9)
        clock.now += 4.0      # 4 s a step: a line at 0, 12, 24, 36 s, none at the end
    assert _lines(out.getvalue()) == ["search 0/9", "search 3/9", "search 6/9"]
    assert [float(v) for v in re.findall(r"\[\s*([0-9.]+) s\]", out.getvalue())] == [0, 12, 24]


def test_a_stage_run_again_starts_again():
    out = io.StringIO()
    rep = Reporter(stream=out, terminal=False)
    rep("mhv", 0, 2), rep("mhv", 2, 2), rep("mhv", 0, 2)
    assert _lines(out.getvalue()) == ["mhv 0/2", "mhv 0/2"]


def test_the_edit_on_a_pipe_prints_one_line_per_stage(tmp_path):
    """`mhvcsp edit` of a small scene with stderr a pipe: a line per stage, another only 10 s
    after it (a stage of 20 steps printed 21 lines before)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from scenes import write_reach_scene

    script = write_reach_scene(tmp_path / "scene")
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-m", "mhvcsp", "edit", str(script), "--out",
                           str(tmp_path / "run"), "--workers", "1"], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(root)},
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = [(float(m[1]), m[2], int(m[3]), int(m[4])) for m in
             (re.match(r"^\[\s*([0-9.]+) s\] (\w+) (\d+)/(\d+)$", line)
              for line in proc.stderr.splitlines()) if m]
    assert {"mhv", "search", "paths"} <= {name for _, name, _, _ in lines}, proc.stderr
    assert any(total > 1 for *_, total in lines), proc.stderr   # a stage of several steps
    last = {}
    for t, name, done, total in lines:   # a stage again only 10 s after its last line
        assert done == 0 or t >= last[name] + 9.9, proc.stderr
        last[name] = t


def test_quiet_shows_nothing_and_a_terminal_gets_bars():
    out = io.StringIO()
    rep = Reporter(False, stream=out, terminal=True)
    rep("search", 0, 9), rep("search", 9, 9)
    task = rep.add_task("frames", total=4)
    rep.advance(task)
    rep.close()
    assert out.getvalue() == ""
    with Reporter(stream=out, terminal=True) as rep:
        rep("search", 0, 9)
        rep("search", 9, 9)
    text = out.getvalue()
    assert "search" in text and "9/9" in text and "\u2501" in text   # a bar
    assert " s] search" not in text                                 # not a timed line
