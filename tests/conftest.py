"""Shared pytest configuration: headless OpenGL before anything imports it, golden-image option."""
from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden", action="store_true", default=False,
        help="rewrite the golden reference images of the image regression tests",
    )
