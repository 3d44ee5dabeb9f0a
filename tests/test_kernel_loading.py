"""`load_cached_kernels`: loads what numba's cache holds for the current code, never compiles."""
from __future__ import annotations

import subprocess
import sys
import textwrap

MODULE = textwrap.dedent("""
    import numba

    @numba.njit(cache=True)
    def twice(x):
        return {body}
""")

PROBE = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    import kmod
    from mhvcsp.parallel import load_cached_kernels
    if sys.argv[2] == "call":
        kmod.twice(2.0)
    n = load_cached_kernels(kmod)
    print(n, len(kmod.twice.overloads))
""")


def _probe(folder, mode):
    out = subprocess.run([sys.executable, "-c", PROBE, str(folder), mode], check=True,
                         capture_output=True, text=True)
    return tuple(int(v) for v in out.stdout.split())


def test_loads_cached_overloads_of_the_current_code_only(tmp_path):
    (tmp_path / "kmod.py").write_text(MODULE.format(body="2 * x"))
    assert _probe(tmp_path, "load") == (0, 0)      # nothing cached: nothing compiled
    assert _probe(tmp_path, "call") == (0, 1)      # compiled and cached; already loaded
    assert _probe(tmp_path, "load") == (1, 1)      # a fresh process loads it from the cache
    (tmp_path / "kmod.py").write_text(MODULE.format(body="3 * x"))
    assert _probe(tmp_path, "load") == (0, 0)      # the cache is of other code: not compiled
