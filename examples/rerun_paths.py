"""Rerun only the transitional paths with other weights: the MHVs and solution groups come
from the run's cache, so this takes seconds.

    mhvcsp edit synth-demo/edit.toml --out run
    python examples/rerun_paths.py synth-demo/edit.toml run
"""
import sys

from mhvcsp.cache import Cache
from mhvcsp.edit import assemble, search_keys
from mhvcsp.inputs.script import PathOptions
from mhvcsp.plan import plan_edit

script, run = sys.argv[1], sys.argv[2]
plan = plan_edit(script)
cache = Cache(f"{run}/cache")
searches, problems = search_keys(plan, cache=cache)        # cache hits
for delta in (0.2, 0.5, 0.9):
    result = assemble(plan, problems, searches, cache=cache,
                      path_options=PathOptions(delta=delta, lam=1.0, alpha=20.0, v_k=0.02, r_k=0.02))
    f = sum(t.path.objective for t in result.transitional)
    acc = max(t.path.metrics.acceleration_rms for t in result.transitional)
    print(f"delta={delta}: total objective {f:.4g}, worst acceleration RMS error {acc * 1000:.2f} mm/frame^2")
