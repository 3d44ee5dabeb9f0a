"""Benchmark of the cold start: what compiling each `ahead` signature of the edit's kernels costs.

With an empty numba cache (a new temporary ``NUMBA_CACHE_DIR``), every signature that
`mhvcsp.edit.compile_kernels` compiles ahead is compiled in one process, one after the other
in declaration order (``fn.compile(args)``, inside `mhvcsp.jit.lean_compile` as
`compile_ahead` compiles), and its CPU seconds printed (a signature's callees
compile with the first signature that needs them), then their sum and numba's one-time start-up
(the first compile in a process). `--isolated` also compiles each signature alone in a forked
child of a process that has compiled nothing of mhvcsp's (its own cost with every callee: the
cost `mhvcsp.jit`'s weight table should give it), and prints by how much the serial sum is less
than the isolated sum (the callees the signatures share). `--load` times loading every compiled
signature back from the cache in a new process (the warm edit's `jit` stage).

    .venv/bin/python benchmarks/bench_compile.py [--isolated] [--load] [--top 15]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _signatures():
    from mhvcsp.edit import kernel_modules
    from mhvcsp.jit import ahead_signatures

    return ahead_signatures(*kernel_modules())


def _warm_numba() -> float:
    """numba's one-time start-up, on a function of no module of mhvcsp (not cached)."""
    import numba

    t0 = _cpu()
    numba.njit(lambda x: x + 1)(1.0)
    return _cpu() - t0


def _name(fn, args) -> str:
    mod = fn.py_func.__module__.rsplit(".", 1)[-1]
    return f"{mod}.{fn.__name__}({', '.join(str(a) for a in args)})"


def _no_cache() -> None:
    """Every kernel of mhvcsp neither loads from nor writes to numba's cache (in this process)."""
    from numba.core.caching import NullCache
    from numba.core.dispatcher import Dispatcher

    for name, m in list(sys.modules.items()):
        if name.startswith("mhvcsp"):
            for fn in vars(m).values():
                if isinstance(fn, Dispatcher):
                    fn._cache = NullCache()


def _in_fork(work):
    """``work()`` (a list of floats) in a forked child; returns its result."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:   # pragma: no cover - the child
        os.close(r)
        try:
            os.write(w, json.dumps(work()).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        text = f.read()
    os.waitpid(pid, 0)
    return json.loads(text)


def _timed(items) -> list[float]:
    """CPU seconds of compiling each of `items`, as `mhvcsp.jit.compile_ahead` compiles them
    (`mhvcsp.jit.lean_compile`; the cyclic collector left on, as in earlier tables)."""
    from mhvcsp.jit import lean_compile

    out = []
    with lean_compile():
        for fn, args in items:
            t0 = _cpu()
            fn.compile(args)
            out.append(_cpu() - t0)
    return out


def _isolated(sigs) -> list[float]:
    """CPU seconds of each signature compiled alone (callees too, nothing from the cache), in a
    fork of this (numba started) process."""
    def alone(item):
        _no_cache()
        return _timed([item])
    return [_in_fork(lambda item=item: alone(item))[0] for item in sigs]


LOAD = """
import json, os, sys, time
t0 = os.times(); w0 = time.perf_counter()
from mhvcsp.edit import kernel_modules
from mhvcsp.parallel import load_cached_kernels
mods = kernel_modules()
t1 = os.times(); w1 = time.perf_counter()
n = load_cached_kernels(*mods)
t2 = os.times(); w2 = time.perf_counter()
cpu = lambda a, b: b.user + b.system - a.user - a.system
print(json.dumps([n, cpu(t0, t1), cpu(t1, t2), w2 - w1]))
"""


def _print_table(sigs, serial) -> None:
    """The per-signature serial seconds by `mhvcsp.jit.kernel_name` (the mean of a kernel's
    signatures), as `mhvcsp.edit.COMPILE_SECONDS` holds them."""
    from mhvcsp.jit import kernel_name

    by: dict = {}
    for (fn, _), t in zip(sigs, serial):
        by.setdefault(kernel_name(fn), []).append(t)
    print("COMPILE_SECONDS = {")
    for name, ts in by.items():
        print(f'    "{name.removeprefix("mhvcsp.")}": {sum(ts) / len(ts):.2f},')
    print("}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--isolated", action="store_true",
                    help="also compile each signature alone in a forked child")
    ap.add_argument("--load", action="store_true",
                    help="also time loading them all from the cache in a new process")
    ap.add_argument("--top", type=int, default=0, help="print only the costliest N")
    ap.add_argument("--table", action="store_true",
                    help="also print the serial seconds as `mhvcsp.edit.COMPILE_SECONDS`")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="bench-compile-") as cache:
        os.environ["NUMBA_CACHE_DIR"] = cache
        t0 = _cpu()
        sigs = _signatures()
        t_import = _cpu() - t0
        t_start = _warm_numba()
        alone = _isolated(sigs) if args.isolated else [float("nan")] * len(sigs)
        serial = _in_fork(lambda: _timed(sigs))   # writes the cache
        rows = sorted(range(len(sigs)), key=lambda i: -serial[i])
        if args.top:
            rows = rows[:args.top]
        print(f"{len(sigs)} signatures, empty cache; CPU seconds (serial in declaration order"
              f"{', alone in a fork' if args.isolated else ''})")
        for i in rows:
            extra = f"  {alone[i]:6.2f}" if args.isolated else ""
            print(f"  {serial[i]:6.2f}{extra}  {_name(*sigs[i])}")
        print(f"sum serial {sum(serial):.1f} s; import {t_import:.2f} s; numba start-up "
              f"{t_start:.2f} s")
        if args.isolated:
            print(f"sum alone {sum(alone):.1f} s: {sum(alone) - sum(serial):.1f} s of callees "
                  "shared between signatures")
        if args.table:
            _print_table(sigs, serial)
        if args.load:
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
            out = subprocess.run([sys.executable, "-c", LOAD], check=True, env=env,
                                 capture_output=True, text=True)
            n, t_imp, t_load, wall = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"load from the cache in a new process: {n} overloads, {t_load:.2f} CPU s "
                  f"({wall:.2f} s wall; import {t_imp:.2f} s)")


if __name__ == "__main__":
    main()
