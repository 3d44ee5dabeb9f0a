"""One progress style for every long stage (mhvcsp.progress.Reporter)."""
from __future__ import annotations

import io
import re

from mhvcsp.progress import Reporter


def _lines(text: str) -> list[str]:
    return [re.sub(r"^\[\s*[0-9.]+ s\] ", "", line) for line in text.splitlines()]


def test_a_log_gets_a_timed_line_per_step_of_a_short_stage():
    out = io.StringIO()
    rep = Reporter(stream=out, terminal=False)
    for done in range(4):
        rep("search", done, 3)
    rep("search", 3, 3)   # repeated: no second line
    assert _lines(out.getvalue()) == ["search 0/3", "search 1/3", "search 2/3", "search 3/3"]
    assert all(re.match(r"^\[\s*[0-9.]+ s\] ", line) for line in out.getvalue().splitlines())


def test_a_long_stage_shows_its_start_quarters_and_end_in_both_interfaces():
    calls, tasks = io.StringIO(), io.StringIO()
    rep = Reporter(stream=calls, terminal=False)
    for done in range(101):
        rep("frames", done, 100)
    bar = Reporter(stream=tasks, terminal=False)
    task = bar.add_task("frames", total=100)
    for _ in range(100):
        bar.advance(task)
    want = ["frames 0/100", "frames 25/100", "frames 50/100", "frames 75/100", "frames 100/100"]
    assert _lines(calls.getvalue()) == want and _lines(tasks.getvalue()) == want


def test_a_stage_run_again_starts_again():
    out = io.StringIO()
    rep = Reporter(stream=out, terminal=False)
    rep("mhv", 0, 2), rep("mhv", 2, 2), rep("mhv", 0, 2)
    assert _lines(out.getvalue()) == ["mhv 0/2", "mhv 2/2", "mhv 0/2"]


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
