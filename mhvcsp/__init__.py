"""mhvcsp: spatiotemporal editing of separately captured 3D videos.

Two actors captured alone become one synchronised interaction scene: augmented Motion History
Volumes (`mhvcsp.volumes.mhv`), an interaction dictionary of spatiotemporal constraints
(`mhvcsp.constraints.dictionary`, `mhvcsp.constraints`), an exhaustive placement search (`mhvcsp.search`),
dynamic programming across key segments (`mhvcsp.choose`) and a path NLP for the transitional
segments (`mhvcsp.paths`).

Importing this package is cheap: submodules load on first use, and OpenGL is never imported
by the engine.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_SUBMODULES = (
    "errors", "script", "sequence", "timeline", "voxel", "mhv", "surface", "rays",
    "dictionary", "constraints", "search", "choose", "paths", "edit", "export", "synth",
    "tolerances",
)


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'mhvcsp' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_SUBMODULES))
