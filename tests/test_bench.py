"""The benchmark's cold-cache run and its table (no timing is checked, only what is reported)."""
from __future__ import annotations

import os

import pytest

from mhvcsp.bench import PAPER_MINUTES, cold_edit, format_table


def _figures(cold=None, kernels=0):
    seconds = {"mhv": 2.0, "search": 3.0, "dp": 0.5, "paths": 0.2, "roots": 0.4,
               "collisions": 0.1, "check": 0.1, "load": 0.3, "total": 6.0,
               "render_per_frame": None}
    return {"seconds": seconds, "search_per_key": [1.0, 2.0], "solutions_per_key": [3, 4],
            "search_vs_reference": 1e5, "peak_memory_bytes": 2**30, "cores": 2, "workers": 2,
            "machine": "test machine", "paper_minutes": PAPER_MINUTES,
            "workload": {"frames": 10, "key_segments": 2, "voxel": 0.01, "step_xy": 0.01,
                         "step_deg": 2.0, "triangles_per_frame": [1, 2],
                         "transitional_segments_optimised": 1},
            "cpu_seconds": 9.0, "compile": {"seconds": 1.5 if kernels else 0.0, "kernels": kernels},
            "cold": cold}


def test_table_reports_the_cold_run_against_warm_and_paper():
    cold = {"total": 17.22, "cpu": 30.0, "compile": 8.0, "kernels": 42, "mhv": 4.0, "search": 9.0}
    table = format_table(_figures(cold))
    row = next(line for line in table.splitlines() if line.startswith("whole edit, empty numba"))
    # 287 min = 17220 s, 1000x faster than the paper; the target is warm + 15 s
    assert row.split()[-4:] == ["17.220", "17220", "1000", "21.00"]
    assert "+11.2 s on the warm run" in table and "compiled 42 kernels in 8.0 s" in table
    assert "30.0 s cold" in table
    assert "note: numba compiled" not in table


def test_table_says_when_the_warm_run_compiled():
    table = format_table(_figures(kernels=7))
    assert "numba compiled 7 kernels (1.5 s) during the timed run" in table
    assert "empty numba cache" not in table


@pytest.mark.slow
def test_cold_edit_compiles_in_its_own_empty_cache(tmp_path, monkeypatch):
    from scenes import write_reach_scene

    script = write_reach_scene(tmp_path / "scene")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    timing = cold_edit(script, workers=1)
    assert timing["kernels"] > 10 and timing["compile"] > 0   # it really started cold
    assert timing["process"] >= timing["total"] > timing["search"] > 0
    assert not (tmp_path / "mine").exists()   # the caller's cache was not the one used
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def test_table_shows_each_stage_warm_and_cold_against_the_paper_and_the_goals():
    cold = {"total": 17.22, "cpu": 30.0, "compile": 8.0, "kernels": 42, "mhv": 4.0, "search": 9.0}
    lines = format_table(_figures(cold)).splitlines()
    mhv = next(line for line in lines if line.startswith("MHV building"))
    # warm 2 s, cold 4 s; the paper 1 min per object and segment: 2 keys x 2 actors x 2 = 480 s
    assert mhv.split()[-8:] == ["2.000", "4.000", "480", "240", "120", "1.50", "(target", "missed)"]
    search = next(line for line in lines if line.startswith("constraint search"))
    assert search.split()[-6:] == ["3.000", "9.000", "600", "200", "67", "3.00"]
    roots = next(line for line in lines if line.startswith("frame roots"))
    assert roots.split()[-6:] == ["0.400", "-", "-", "-", "-", "0.50"]   # no cold figure given
    whole = next(line for line in lines if line.startswith("whole edit "))
    assert whole.split()[-6:] == ["6.000", "17.220", "17220", "2870", "1000", "6.00"]
