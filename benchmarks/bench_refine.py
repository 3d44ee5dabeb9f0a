"""Benchmark of sub-grid refinement alone (METHOD.md section 7) on the key segments of an edit.

Plans the edit, searches every key and makes the first choice once (or loads them from
``--load``, written by an earlier ``--save``), then times in this one process, in CPU seconds:
per key the coarse search (`mhvcsp.search.search`, one worker: the baseline of the same run)
and its refinement (`mhvcsp.search.refine.refine` over the region `mhvcsp.edit.refine_keys`
searches), with the fine poses, the solutions and the evaluations (rotation and offset grid
pairs, each one pass of the cascade); then the choice made again on the refined groups. With
``--kernels`` every numba kernel call is timed too: what the refinement spends in compiled code
and what in Python between the calls (the wrapper adds about a microsecond a call).

    .venv/bin/python benchmarks/bench_refine.py /tmp/data-paper/edit.toml --save /tmp/ref.pkl
    .venv/bin/python benchmarks/bench_refine.py --load /tmp/ref.pkl --kernels

(``mhvcsp synth --size paper --out /tmp/data-paper`` writes the paper-size capture.) The pickle
holds the key problems, the regions and the choice's inputs; it is read with `pickle`, so load
only files you wrote.
"""
from __future__ import annotations

import argparse
import collections
import importlib
import pickle
import pkgutil
import time
import warnings

import numpy as np


def _prepared(script: str, workers: int):
    """``(problems, regions, choice inputs)`` of the edit `script` just before `refine_keys`."""
    from mhvcsp.cache import Cache
    from mhvcsp.choice import choose_solutions
    from mhvcsp.edit import fine_regions, search_keys
    from mhvcsp.plan import plan_edit

    plan = plan_edit(script)
    searches, problems = search_keys(plan, cache=Cache(None), workers=workers)
    inputs = dict(lam=float(plan.script.path.lam), step_xy=float(plan.script.grid.step_xy),
                  step_deg=float(plan.script.grid.step_deg))
    choice = choose_solutions(
        [s.group for s in searches], *_roots_and_facings(problems), lam=inputs["lam"],
        anchor="A", objective="relative", step_xy=inputs["step_xy"],
        step_deg=inputs["step_deg"])
    return problems, fine_regions(problems, searches, choice), inputs


def _roots_and_facings(problems) -> tuple:
    return (np.stack([p.A.root for p in problems]), np.stack([p.B.root for p in problems]),
            np.stack([p.A.facing for p in problems]), np.stack([p.B.facing for p in problems]))


def _timed_kernels() -> collections.Counter:
    """Every numba dispatcher bound in a module of `mhvcsp` replaced by a wrapper adding its
    CPU seconds (``"module.kernel"``) and calls (``"module.kernel#"``) to the returned
    counter."""
    from numba.core.registry import CPUDispatcher

    import mhvcsp

    spent: collections.Counter = collections.Counter()
    wrappers: dict = {}

    def wrap(d, label):
        def timed(*args, **kwargs):
            t = time.process_time()
            try:
                return d(*args, **kwargs)
            finally:
                spent[label] += time.process_time() - t
                spent[label + "#"] += 1
        return timed

    for info in pkgutil.walk_packages(mhvcsp.__path__, "mhvcsp."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for name, value in list(vars(module).items()):
            if isinstance(value, CPUDispatcher):
                if id(value) not in wrappers:
                    label = f"{value.py_func.__module__.split('.')[-1]}.{value.py_func.__name__}"
                    wrappers[id(value)] = wrap(value, label)
                setattr(module, name, wrappers[id(value)])
    return spent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("script", nargs="?", help="edit script (TOML); or --load")
    ap.add_argument("--load", help="pickle written by --save (skips the plan and the search)")
    ap.add_argument("--save", help="write the prepared refinement here")
    ap.add_argument("--workers", type=int, default=2, help="for the search before (default 2)")
    ap.add_argument("--kernels", action="store_true", help="time every numba kernel call")
    args = ap.parse_args()
    if (args.script is None) == (args.load is None):
        ap.error("give an edit script or --load, not both")

    from mhvcsp.choice import choose_solutions
    from mhvcsp.edit import compile_kernels
    from mhvcsp.search import search
    from mhvcsp.search.refine import FACTOR, refine

    warnings.simplefilter("ignore")
    compile_kernels(workers=args.workers)
    if args.load:
        with open(args.load, "rb") as fh:
            problems, regions, inputs = pickle.load(fh)
    else:
        problems, regions, inputs = _prepared(args.script, args.workers)
    if args.save:
        with open(args.save, "wb") as fh:
            pickle.dump((problems, regions, inputs), fh)
    spent = _timed_kernels() if args.kernels else None
    refine(problems[-1], regions[-1])   # warm-up: the kernels loaded, the caches filled
    if spent is not None:
        spent.clear()
    print(f"{'key':13s} {'fine poses':>10s} {'solutions':>9s} {'evals':>6s} "
          f"{'search s':>8s} {'refine s':>8s} {'ratio':>6s} {'ms/eval':>7s}")
    groups, total_s, total_r = [], 0.0, 0.0
    for p, r in zip(problems, regions):
        t = time.process_time()
        search(p, workers=1)
        ts = time.process_time() - t
        t = time.process_time()
        res = refine(p, r)
        tr = time.process_time() - t
        groups.append(res.group)
        evals = FACTOR ** 2 * len(r.rotations)
        total_s += ts
        total_r += tr
        print(f"{p.name:13s} {r.poses:10d} {len(res.group):9d} {evals:6d} {ts:8.3f} {tr:8.3f} "
              f"{tr / ts:6.2f} {1e3 * tr / evals:7.2f}")
    print(f"{'all keys':13s} {'':10s} {'':9s} {'':6s} {total_s:8.3f} {total_r:8.3f} "
          f"{total_r / total_s:6.2f}")
    if spent is not None:
        refine_kernels = 0.0
        # the search's calls were counted too: time the refinement's again on their own
        spent.clear()
        t = time.process_time()
        for p, r in zip(problems, regions):
            refine(p, r)
        tr = time.process_time() - t
        refine_kernels = sum(v for k, v in spent.items() if not k.endswith("#"))
        print(f"refinement (timed kernels): {tr:.3f} s CPU, {refine_kernels:.3f} s in kernels, "
              f"{tr - refine_kernels:.3f} s in Python between them")
        for k, v in sorted(((k, v) for k, v in spent.items() if not k.endswith("#")),
                           key=lambda kv: -kv[1])[:12]:
            n = spent[k + "#"]
            print(f"  {k:40s} {v:7.3f} s {n:7d} calls {1e6 * v / n:8.1f} us/call")
    t = time.process_time()
    fine = choose_solutions(groups, *_roots_and_facings(problems), lam=inputs["lam"],
                            anchor="A", objective="relative",
                            step_xy=inputs["step_xy"] / FACTOR,
                            step_deg=inputs["step_deg"] / FACTOR)
    print(f"choice on the refined groups: {time.process_time() - t:.3f} s CPU "
          f"({sum(len(g) for g in groups)} poses; chosen rows {fine.indices.tolist()})")


if __name__ == "__main__":
    main()
