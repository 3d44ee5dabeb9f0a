"""The one place that chooses headless OpenGL (OSMesa) and opens off-screen renderers.

Every module of `render` that needs OpenGL imports this module first, and imports pyrender only
inside functions, so ``import render`` (and ``import mhvcsp``) stay free of OpenGL.
"""
from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

__all__ = ["open_renderer", "SHADER_DIR"]

SHADER_DIR = Path(__file__).with_name("shaders")

# pyrender's physically based mesh shader costs ~4x a Lambert shader on llvmpipe; ours replaces it.
_REPLACED = {"mesh.vert": "lambert.vert", "mesh.frag": "lambert.frag"}


def _program_cache():
    from pyrender.shader_program import ShaderProgramCache

    class LambertProgramCache(ShaderProgramCache):
        """pyrender's shader cache with the mesh shaders swapped for a two-sided Lambert pair.

        pyrender keys its cache by ``OpenGL.contextdata.getContext()``, which on OSMesa is a
        new Python object on every call: it never hits and recompiles every shader on every
        render (~20 ms a frame here). One cache serves one renderer (one context), so the
        context is left out of our key.
        """

        def __init__(self):
            super().__init__()
            self._ours = {}

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            def resolve(name):
                if name in _REPLACED:
                    return str(SHADER_DIR / _REPLACED[name])
                return name

            defines = dict(defines or {})
            key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted(defines.items())))
            program = self._ours.get(key)
            if program is None:
                program = super().get_program(
                    resolve(vertex_shader), resolve(fragment_shader), geometry_shader, defines
                )
                self._ours[key] = program
            return program

        def clear(self):
            super().clear()
            self._ours = {}

    return LambertProgramCache()


def open_renderer(width: int, height: int):
    """A pyrender ``OffscreenRenderer`` on OSMesa with the Lambert shading path.

    The caller owns it and must call ``.delete()`` (`render.scene.Renderer` does).
    """
    if os.environ.get("PYOPENGL_PLATFORM") != "osmesa":
        from mhvcsp.errors import MissingDependencyError

        raise MissingDependencyError(
            "render needs PYOPENGL_PLATFORM=osmesa but it is set to "
            f"{os.environ.get('PYOPENGL_PLATFORM')!r}; unset it or set it to osmesa"
        )
    import sys

    platform = sys.modules.get("OpenGL.platform")
    if platform is not None and type(getattr(platform, "PLATFORM", None)).__name__ != "OSMesaPlatform":
        from mhvcsp.errors import MissingDependencyError

        raise MissingDependencyError(
            "OpenGL was imported with another platform before render could choose OSMesa; "
            "import render before OpenGL/pyrender, or set PYOPENGL_PLATFORM=osmesa in the environment"
        )
    try:
        import pyrender
        r = pyrender.OffscreenRenderer(int(width), int(height))
    except Exception as exc:
        from mhvcsp.errors import MissingDependencyError

        raise MissingDependencyError(
            f"cannot open an OSMesa off-screen renderer ({type(exc).__name__}: {exc}); "
            "install it with: sudo apt-get install -y libosmesa6"
        ) from exc
    # private attribute: the program cache is created by pyrender's Renderer and has no setter
    r._renderer._program_cache = _program_cache()
    return r
