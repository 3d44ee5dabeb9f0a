"""mhvcsp: spatiotemporal editing of separately captured 3D videos.

Two actors captured alone become one synchronised interaction scene. The subpackages follow the
pipeline (docs/layers.md): `mhvcsp.inputs` (edit script, mesh sequences, BVH), `mhvcsp.timeline`,
`mhvcsp.volumes` (voxels, augmented Motion History Volumes, labelled surfaces),
`mhvcsp.geometry` (rigid edits, the placement of B, Embree rays), `mhvcsp.constraints` (the
interaction dictionary and the constraints), `mhvcsp.plan` and `mhvcsp.cache`, `mhvcsp.search`
(the exhaustive placement search), `mhvcsp.choice` (dynamic programming across key segments),
`mhvcsp.paths` (the path NLP of the transitional segments) and `mhvcsp.edit`.

Importing this package is cheap: submodules load on first use, and OpenGL is never imported
by the engine.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_SUBMODULES = (
    "errors", "tolerances", "parallel", "io", "inputs", "timeline", "volumes", "geometry",
    "constraints", "plan", "cache", "search", "choice", "paths", "edit", "metrics", "export",
    "synth",
)


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'mhvcsp' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_SUBMODULES))
