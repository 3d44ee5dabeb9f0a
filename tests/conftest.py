"""Shared pytest configuration: headless OpenGL before anything imports it, golden-image option."""
from __future__ import annotations

import os

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


@pytest.fixture(scope="session")
def reach_run(tmp_path_factory):
    """``(script, run)``: the reach scene (tests/scenes.py) edited once for the whole session,
    with its cache; tests read it (write elsewhere)."""
    from mhvcsp.cli import main
    from scenes import write_reach_scene

    root = tmp_path_factory.mktemp("reach")
    script = write_reach_scene(root)
    out = root / "run"
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 0
    return script, out


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden", action="store_true", default=False,
        help="rewrite the golden reference images of the image regression tests",
    )
