"""Benchmark of `mhvcsp explain` (mhvcsp.explain) on a finished edit: one pose per key segment.

Needs an ``mhvcsp edit`` output folder (its cache holds the MHVs and solution groups) of the
paper-size synthetic capture::

    mhvcsp edit /work/base/paper/edit.toml --out run
    .venv/bin/python benchmarks/bench_explain.py /work/base/paper/edit.toml run

Per key segment and pose (the ground truth, the chosen pose, and the truth moved 5 cm and 20
degrees, which fails) it prints the seconds to load the key from the cache and to explain it
(evaluate every constraint, find the nearest solution, walk the line to it), and the slow
reference evaluation of the same constraints at the same pose as the baseline, measured in the
same run. The first key pays the one-off costs of the process (imports, compiled kernels).
"""
from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path


def main() -> None:
    from mhvcsp.edit import search_keys
    from mhvcsp.explain import chosen_pose, explain, truth_pose
    from mhvcsp.geometry.placement import Pose
    from mhvcsp.cache import Cache
    from mhvcsp.plan import plan_edit
    from mhvcsp.volumes.mhv import NonIntervalWarning

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("script")
    ap.add_argument("run", help="an 'mhvcsp edit' output folder of that script")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference baseline")
    args = ap.parse_args()
    warnings.simplefilter("ignore", NonIntervalWarning)
    t0 = time.perf_counter()
    plan = plan_edit(args.script)
    print(f"plan: {time.perf_counter() - t0:.3f} s")
    cache = Cache(Path(args.run) / "cache")
    explain_s, ref_s = [], []
    for i, spec in enumerate(plan.script.keys):
        t = time.perf_counter()
        searches, problems = search_keys(plan, keys=[i], cache=cache)
        load = time.perf_counter() - t
        truth = truth_pose(plan, spec.name)
        poses = {"truth": truth, "chosen": chosen_pose(args.run, spec.name),
                 "moved": Pose(truth.x + 0.05, truth.y, truth.phi + 20.0)}
        for what, pose in poses.items():
            t = time.perf_counter()
            e = explain(plan, spec.name, pose, problem=problems[0], search=searches[0])
            dt = time.perf_counter() - t
            explain_s.append(dt)
            line = (f"{spec.name:>13} {what:>6}: load {load:6.3f} s, explain {dt:6.3f} s "
                    f"({', '.join(f'{k} {v:.3f}' for k, v in e.seconds.items() if k != 'load')})"
                    f" {'holds' if e.holds else 'fails: ' + ','.join(e.failing)}")
            if not args.no_reference and what != "chosen":
                pr = problems[0]
                t = time.perf_counter()
                ok = all(c.holds(pr, pose) for c in pr.constraints)
                ref_s.append(time.perf_counter() - t)
                line += f"; reference verdict {ref_s[-1]:6.3f} s ({'agrees' if ok == e.holds else 'DISAGREES'})"
            print(line, flush=True)
            load = 0.0
    explain_s.sort()
    print(f"explain: median {explain_s[len(explain_s) // 2]:.3f} s, max {explain_s[-1]:.3f} s "
          f"over {len(explain_s)} poses (MHVs and groups from the cache)")
    if ref_s:
        ref_s.sort()
        print(f"reference verdicts alone: median {ref_s[len(ref_s) // 2]:.3f} s per pose")


if __name__ == "__main__":
    main()
