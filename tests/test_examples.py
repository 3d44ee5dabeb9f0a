"""The Python API examples of ``examples/`` run as a user would run them, on a small scene."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from scenes import write_reach_scene

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(*args: str, cwd: Path) -> str:
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def reach(tmp_path_factory) -> Path:
    return write_reach_scene(tmp_path_factory.mktemp("reach"))


def test_load_and_edit_then_rerun_the_paths_from_the_cache(reach, tmp_path):
    out = _run(str(EXAMPLES / "load_and_edit.py"), str(reach), "run", cwd=tmp_path)
    assert "reach0:" in out and "reach1:" in out and "written to" in out
    assert (tmp_path / "run" / "result.json").is_file()
    assert any((tmp_path / "run" / "cache").iterdir())
    out = _run(str(EXAMPLES / "rerun_paths.py"), str(reach), "run", cwd=tmp_path)
    lines = [ln for ln in out.splitlines() if ln.startswith("delta=")]
    assert [ln.split(":")[0] for ln in lines] == ["delta=0.2", "delta=0.5", "delta=0.9"]


def test_inspect_a_solution_group(reach, tmp_path):
    out = _run(str(EXAMPLES / "inspect_solution_group.py"), str(reach), "reach0", cwd=tmp_path)
    assert "constraint:" in out and "survivors:" in out
    assert "solutions; L from" in out and "closest solution:" in out and "far pose:" in out
