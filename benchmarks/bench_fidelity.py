"""Benchmark of the fidelity stage of the placement search on the key segments of an edit script.

Runs every rotation of each key's cascade in one process. Every call of the fidelity kernel
(`mhvcsp.search.fidelity.verify`) is timed, and the plain kernel
(`mhvcsp.search.kernels.verify_fidelity`, voxel by voxel) is run on the same candidates in the
same run; both must agree. Prints per key and forbidden pair the
candidates, the survivors and the seconds of both kernels, and per key the whole cascade's
seconds.

    .venv/bin/python benchmarks/bench_fidelity.py /tmp/data-paper/edit.toml [--keys dodge,bind]

(``mhvcsp synth --size paper --out /tmp/data-paper`` writes the paper-size capture.)
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("script", help="edit script (TOML)")
    ap.add_argument("--keys", default=None, help="comma-separated key names (default: all)")
    args = ap.parse_args()

    from mhvcsp.plan import key_problem, plan_edit
    from mhvcsp.search import cascade, fidelity, kernels
    from mhvcsp.search.fidelity import FidelityStage

    warnings.simplefilter("ignore")
    plan = plan_edit(args.script)
    names = [k.name for k in plan.script.keys]
    wanted = names if args.keys is None else args.keys.split(",")
    new_verify = fidelity.verify
    print(f"{'key':13s} {'pair':12s} {'candidates':>11s} {'survive':>9s} {'new s':>7s} "
          f"{'old s':>7s} {'ratio':>6s}")
    for name in wanted:
        problem = key_problem(plan, names.index(name))
        prep = cascade.prepare(problem)
        stages = [st for st in prep.stages if isinstance(st, FidelityStage)]
        fields = [ff for st in stages for ff in st.fields]
        key_of = {id(ff): key for st in stages for ff, key in zip(st.fields, st.columns)}
        stats = {id(ff): [0, 0, 0.0, 0.0] for ff in fields}

        def timed(cand, s, shift, image, tiles, extent, sup, sup_extent, b_src, *rest):
            b_colf, a_sig = rest[0], rest[2]   # fields of one A part share its tables
            ff = next(f for f in fields if f.a_sig is a_sig and f.b_colf is b_colf)
            t0 = time.perf_counter()
            ok = new_verify(cand, s, shift, image, tiles, extent, sup, sup_extent, b_src, *rest)
            t1 = time.perf_counter()
            cols = prep.b.tables[key_of[id(ff)]]
            cells = np.argwhere(b_src >= 0)
            txy = np.ascontiguousarray(cells + (shift + ff.org[:2]), dtype=np.int64)
            src = np.ascontiguousarray(b_src[cells[:, 0], cells[:, 1]])
            old = kernels.verify_fidelity(cand, txy, src, cols.col_start, cols.vz, cols.vf,
                                          ff.field, ff.zlo, ff.zhi, ff.org, s)
            t2 = time.perf_counter()
            if not np.array_equal(ok, old):
                raise AssertionError(f"key {name!r}: the fidelity kernels disagree")
            st = stats[id(ff)]
            st[0] += len(cand)
            st[1] += int(ok.sum())
            st[2] += t1 - t0
            st[3] += t2 - t1
            return ok

        fidelity.verify = timed
        try:
            cascade.evaluate_rotation(prep, prep.rotations[0])   # load both kernels
            for st in stats.values():
                st[:] = [0, 0, 0.0, 0.0]
            t0 = time.perf_counter()
            for k in prep.rotations:
                cascade.evaluate_rotation(prep, k)
            total = time.perf_counter() - t0
        finally:
            fidelity.verify = new_verify
        for ff in fields:
            n, ok, tn, to = stats[id(ff)]
            pair = f"{ff.a_part}/{ff.b_part}"
            print(f"{name:13s} {pair:12s} {n:11,d} {ok:9,d} {tn:7.3f} {to:7.3f} "
                  f"{to / max(tn, 1e-9):6.1f}")
        print(f"{name:13s} {'(cascade)':12s} {'':11s} {'':9s} {total:7.2f}  (both kernels)")


if __name__ == "__main__":
    main()
