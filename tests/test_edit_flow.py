"""The whole edit's orchestration: what starts ahead of its stage gives what the stage made."""
from __future__ import annotations

import json

import numpy as np


def test_frame_store_started_ahead_equals_the_one_loaded_after_the_search(reach_run):
    """`frame_store_ahead` (forked before the kernels load) gives the same frame shapes as
    the store loaded here, one worker, after the search."""
    from mhvcsp.cache import Cache
    from mhvcsp.edit import _frame_store_beside, _transitional_frames, frame_store_ahead
    from mhvcsp.plan import plan_edit

    script, _ = reach_run
    plan = plan_edit(script)
    needed = _transitional_frames(plan)
    timing: dict = {}
    with frame_store_ahead(plan, cache=Cache(None), workers=2, timing=timing) as early:
        assert early is not None and timing["roots"] >= 0 and timing["jit"] >= 0
        store = early()
    with _frame_store_beside(plan, needed, Cache(None), 1) as here:
        ref = here()
    for a, frames in needed.items():
        for f in sorted(set(frames)):
            np.testing.assert_array_equal(store.root(a, f), ref.root(a, f))
            for p in plan.actors[a].parts:
                np.testing.assert_array_equal(store.box(a, f, p), ref.box(a, f, p))


def test_frame_store_is_not_started_ahead_for_a_shift(reach_run):
    """A key with a shift moves the transitional frames: nothing starts ahead."""
    import dataclasses

    from mhvcsp.edit import frame_store_ahead
    from mhvcsp.plan import plan_edit

    script, _ = reach_run
    plan = plan_edit(script)
    keys = (dataclasses.replace(plan.script.keys[0], shift=(-1, 1)),) + plan.script.keys[1:]
    shifted = dataclasses.replace(plan, script=dataclasses.replace(plan.script, keys=keys))
    with frame_store_ahead(shifted, workers=2) as early:
        assert early is None


def test_path_capacities_are_those_of_the_optimised_paths(reach_run):
    """`path_capacities` lists the solver size of every transitional path the edit solved by
    IPOPT (result.json: ``m`` is the segment's frames plus one), each once."""
    from mhvcsp.edit import path_capacities
    from mhvcsp.paths import solver_capacity
    from mhvcsp.plan import plan_edit

    script, out = reach_run
    result = json.loads((out / "result.json").read_text())
    solved = {solver_capacity(t["frames"]["timeline"][1] - t["frames"]["timeline"][0] + 1)
              for t in result["transitional"] if t["method"] == "ipopt"}
    assert solved
    assert path_capacities(plan_edit(script)) == sorted(solved)


def test_imported_beside_runs_everything_before_the_exit_and_skips_failures():
    from mhvcsp.edit import imported_beside

    done = []
    with imported_beside(("mhvcsp_no_such_module", lambda: 1 / 0, lambda: done.append(1),
                          "json")):
        pass
    assert done == [1]
    with imported_beside(()):
        pass
