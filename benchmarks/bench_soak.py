"""Soak benchmark: many consecutive `mhvcsp.edit` calls in one Python process stay flat.

A notebook or a service that edits capture after capture calls `edit()` again and again in one
process. After every call this prints the resident memory, the open file descriptors, the
threads, the child processes and what is left in the temporary folder (a private one, so
other programs' files do not count) and in ``/dev/shm`` (hand-off folders of this process);
at the end, the memory after the last call against the memory after the second (the first
call loads compiled kernels and libraries once), and whether the other figures stayed constant.

    .venv/bin/python benchmarks/bench_soak.py [--script EDIT.toml] [--runs 20] [--workers N]

Without ``--script`` a demo-size synthetic capture is written first (``mhvcsp synth``); the
paper size is ``--script /work/base/paper/edit.toml --runs 5``. No cache: every call builds the
volumes, searches, chooses and optimises the paths again.
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path


def _figures(proc, tmp: Path) -> dict:
    from mhvcsp.search.handoff import PREFIX

    shm = [n for n in os.listdir("/dev/shm") if n.startswith(f"{PREFIX}{os.getpid()}-")] \
        if os.path.isdir("/dev/shm") else []
    return {"rss": proc.memory_info().rss, "fds": proc.num_fds(), "threads": proc.num_threads(),
            "children": len(proc.children(recursive=True)), "tmp": len(os.listdir(tmp)),
            "shm": len(shm)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--script", default=None, help="edit script (default: a demo synth)")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    import psutil

    private_tmp = Path(tempfile.mkdtemp(prefix="mhvcsp-soak-"))
    tmp = private_tmp / "tmp"
    tmp.mkdir()
    tempfile.tempdir = str(tmp)   # every temporary folder of the runs lands here
    os.environ["TMPDIR"] = str(tmp)

    from mhvcsp.edit import edit
    from mhvcsp.parallel import keep_freed_memory

    keep_freed_memory()   # as the command line does
    import warnings

    warnings.simplefilter("ignore")   # the demo's NonIntervalWarnings, 20 times over
    script = args.script
    if script is None:
        from mhvcsp.synth import write_synthetic

        data = write_synthetic(private_tmp / "data", size="demo", seed=0, progress=False)
        script = data / "edit.toml"
    proc = psutil.Process()
    rows = []
    print(f"soak: {args.runs} x edit({script}), workers={args.workers}", flush=True)
    print(f"{'run':>4} {'seconds':>8} {'RSS MiB':>8} {'fds':>4} {'threads':>7} {'children':>8} "
          f"{'tmp':>4} {'shm':>4}", flush=True)
    for run in range(1, args.runs + 1):
        t0 = time.perf_counter()
        result = edit(script, workers=args.workers)
        n_frames = result.plan.timeline.n_frames
        del result
        gc.collect()
        f = _figures(proc, tmp)
        f["seconds"] = time.perf_counter() - t0
        rows.append(f)
        print(f"{run:>4} {f['seconds']:>8.1f} {f['rss'] / 2**20:>8.1f} {f['fds']:>4} "
              f"{f['threads']:>7} {f['children']:>8} {f['tmp']:>4} {f['shm']:>4}", flush=True)
    ok = True
    if len(rows) >= 2:
        growth = rows[-1]["rss"] / rows[1]["rss"] - 1
        flat = {k: len({r[k] for r in rows[1:]}) == 1 for k in ("fds", "threads")}
        left = {k: rows[-1][k] for k in ("children", "tmp", "shm")}
        ok = abs(growth) <= 0.10 and all(flat.values()) and not any(left.values())
        print(f"soak ({n_frames} frames a run): RSS after run {len(rows)} "
              f"{rows[-1]['rss'] / 2**20:.1f} MiB vs after run 2 {rows[1]['rss'] / 2**20:.1f} MiB "
              f"({growth * 100:+.1f} %, limit 10 %); fds {rows[1]['fds']}..{rows[-1]['fds']} "
              f"({'constant' if flat['fds'] else 'CHANGED'}), threads "
              f"{rows[1]['threads']}..{rows[-1]['threads']} "
              f"({'constant' if flat['threads'] else 'CHANGED'}); left behind: "
              f"{left['children']} processes, {left['tmp']} temporary entries, "
              f"{left['shm']} /dev/shm folders: {'PASS' if ok else 'FAIL'}", flush=True)
    import shutil

    shutil.rmtree(private_tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
