"""The performance benchmark (``mhvcsp bench``): every stage of the edit on the paper's workload.

It generates (or reuses) the synthetic capture of the requested size, runs the edit at the
script's resolution (10 mm, 2 degrees) with no cache, and times each stage; it measures the fast
search against the reference per-pose evaluation on the same sample of poses in the same run;
and, when given a render timer (the command line passes one from `render`), the render time per
frame at 640x480. Figures are printed beside the paper's (Core 2 Duo E6850).
"""
from __future__ import annotations

import json
import os
import platform
import resource
import time
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["run_bench", "run_scene_bench", "cold_edit", "format_table", "format_scene_table",
           "PAPER_MINUTES", "TARGETS"]

PAPER_MINUTES = {"mhv_per_object_segment": 1.0, "search_per_key": 5.0, "dp": 98.0,
                 "paths_per_transitional": 7.0, "total": 287.0}
"""The paper's timings (section 5.3), minutes."""

TARGETS = {"total": 6.0, "cold_extra": 15.0, "search": 3.0, "mhv": 1.5, "roots": 0.5, "dp": 1.0,
           "paths": 1.0, "collisions": 1.0, "refine": 1.5,
           "search_vs_reference": 1e4, "peak_memory_bytes": 4 * 2**30}
"""This project's targets on a 2-core machine (issue 20: seconds of the warm paper edit; the
cold edit, with an empty numba cache, at most `cold_extra` seconds slower; ratio, bytes)."""


def _peak_memory() -> int:
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return int(max(self_kb, child_kb) * 1024)


def _reference_ratio(problem, search_result, *, n_sample: int, seed: int = 0) -> dict:
    """Seconds per pose of the reference `KeyProblem.check` on a sample, against the search's."""
    from .geometry.placement import Pose

    rng = np.random.default_rng(seed)
    g = search_result.group
    window = search_result.survivors[0][1]
    poses = []
    if len(g):
        take = rng.choice(len(g), size=min(n_sample // 2, len(g)), replace=False)
        poses += [Pose(float(g.x[i]), float(g.y[i]), float(g.phi[i])) for i in sorted(take)]
    reach = 1.5
    while len(poses) < n_sample:
        i, j = rng.integers(-int(reach / problem.step_xy), int(reach / problem.step_xy), 2)
        k = int(rng.integers(0, problem.n_rotations))
        poses.append(problem.grid_pose(int(i), int(j), k))
    t0 = time.perf_counter()
    for p in poses:
        problem.check(p)
    ref = (time.perf_counter() - t0) / len(poses)
    fast = search_result.seconds / max(1, window)
    return {"reference_s_per_pose": ref, "search_s_per_pose": fast,
            "ratio": ref / fast if fast > 0 else float("inf"), "poses_sampled": len(poses)}


class _CompileMeter:
    """Seconds numba spends compiling (outermost compiles only) while it is installed."""

    def __enter__(self):
        from numba.core import event

        meter = self
        self.seconds, self.kernels, self._depth, self._t0 = 0.0, 0, 0, 0.0

        class Listener(event.Listener):
            def on_start(self, ev):
                if meter._depth == 0:
                    meter._t0 = time.perf_counter()
                meter._depth += 1

            def on_end(self, ev):
                meter._depth -= 1
                meter.kernels += 1
                if meter._depth == 0:
                    meter.seconds += time.perf_counter() - meter._t0

        self._listener = Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        from numba.core import event

        event.unregister("numba:compile", self._listener)
        return False


def _cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo`` on Linux), else the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its waited-for children so far."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _timed_edit(script, *, workers: int | None, progress=None):
    """The whole edit of `script` with no cache; ``(plan, problems, searches, result, timing)``.

    `timing` holds each stage's wall seconds, ``total``, ``cpu`` (this process and its workers)
    and what numba compiled in this process (``compile``: seconds, ``kernels``: count; the
    workers' compiles are in the stages' wall time but not counted here).
    """
    from .choice import choose_solutions  # noqa: F401  (imported before timing starts)
    from .edit import assemble, search_keys
    from .plan import plan_edit

    timing: dict[str, float] = {}
    with _CompileMeter() as meter:
        cpu0 = _cpu_seconds()
        t_start = time.perf_counter()
        plan = plan_edit(script)
        timing["load"] = time.perf_counter() - t_start
        searches, problems = search_keys(plan, workers=workers,
                                         progress=progress or (lambda *a: None), timing=timing,
                                         path_options=plan.script.path)
        result = assemble(plan, problems, searches, path_options=plan.script.path,
                          timing=timing)
        timing["total"] = time.perf_counter() - t_start
        timing["cpu"] = _cpu_seconds() - cpu0
    timing["compile"], timing["kernels"] = meter.seconds, meter.kernels
    return plan, problems, searches, result, timing


def _cold_child() -> None:
    """Entry point of the cold run's process: the edit of ``argv[1]``, its timing as JSON."""
    import sys

    workers = None if sys.argv[2] == "-" else int(sys.argv[2])
    *_, timing = _timed_edit(sys.argv[1], workers=workers)
    print(json.dumps(timing))


def cold_edit(script, *, workers: int | None = None) -> dict:
    """The whole edit of `script` in a new process with an empty numba cache (a fresh
    ``NUMBA_CACHE_DIR``, removed afterwards), as on a first run after installing: its timing
    (the keys of `_timed_edit`), with ``process`` the process's wall seconds from start to exit."""
    import subprocess
    import sys
    import tempfile

    from .errors import MhvcspError

    package_root = str(Path(__file__).absolute().parent.parent)
    with tempfile.TemporaryDirectory(prefix="mhvcsp-cold-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache,
                   PYTHONPATH=os.pathsep.join(filter(None, [package_root,
                                                            os.environ.get("PYTHONPATH")])))
        t0 = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-c", "from mhvcsp.bench import _cold_child; _cold_child()",
             str(script), "-" if workers is None else str(workers)],
            env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise MhvcspError(f"the cold-cache run of {script} failed (exit {done.returncode}): {tail}")
    timing = json.loads(done.stdout.strip().splitlines()[-1])
    timing["process"] = wall
    return timing


def run_bench(*, size: str = "paper", out="bench-out", workers: int | None = None,
              reference_sample: int = 8, render_timer: Callable | None = None,
              cold: bool = False, progress=None) -> dict:
    """Run the benchmark; return the figures (the ``--json`` document).

    With `cold`, the edit is first run once more in its own process with an empty numba cache
    (`cold_edit`), and its figures are kept under ``"cold"``.
    """
    from .parallel import default_workers
    from .synth import write_synthetic

    out = Path(out).absolute()
    data = out / f"data-{size}"
    if not (data / "edit.toml").exists():
        write_synthetic(data, size=size, seed=0, progress=progress is not None)
    cold_timing = None
    if cold:
        if progress:
            progress("cold run (empty numba cache, own process)", 0, 1)
        cold_timing = cold_edit(data / "edit.toml", workers=workers)
    plan, problems, searches, result, timing = _timed_edit(data / "edit.toml", workers=workers,
                                                           progress=progress)
    ratios = [_reference_ratio(p, s, n_sample=reference_sample)
              for p, s in zip(problems, searches)]
    ratio = float(np.median([r["ratio"] for r in ratios]))
    render_s = render_timer(data / "edit.toml", result) if render_timer else None
    tris = []
    for a in ("A", "B"):
        seq = plan.actors[a].parts["body"]
        for k in (0, len(seq) // 2, len(seq) - 1):
            tris.append(len(plan.actors[a].mesh(k).faces))
    n_trans = sum(1 for t in result.transitional if t.path.method == "ipopt")
    figures = {
        "seconds": {"mhv": timing.get("mhv", 0.0), "search": timing.get("search", 0.0),
                    "dp": timing.get("dp", 0.0), "refine": timing.get("refine"),
                    "paths": timing.get("paths", 0.0),
                    "roots": timing.get("roots", 0.0),
                    "collisions": timing.get("collisions", 0.0),
                    "check": timing.get("check", 0.0),
                    "load": timing.get("load", 0.0), "jit": timing.get("jit", 0.0),
                    "total": timing["total"],
                    "render_per_frame": render_s},
        "cpu_seconds": timing["cpu"],
        "compile": {"seconds": timing["compile"], "kernels": int(timing["kernels"])},
        "cold": cold_timing,
        "search_per_key": [round(s.seconds, 4) for s in searches],
        "solutions_per_key": [len(s.group) for s in searches],
        "search_vs_reference": ratio,
        "reference_detail": ratios,
        "peak_memory_bytes": _peak_memory(),
        "cores": os.cpu_count(),
        "workers": default_workers() if workers is None else workers,
        "machine": f"{_cpu_model()} ({platform.platform()})",
        "paper_minutes": PAPER_MINUTES,
        "workload": {"frames": int(plan.timeline.n_frames), "key_segments": len(problems),
                     "voxel": plan.script.grid.voxel, "step_xy": plan.script.grid.step_xy,
                     "step_deg": plan.script.grid.step_deg,
                     "triangles_per_frame": [int(min(tris)), int(max(tris))],
                     "transitional_segments_optimised": n_trans},
        "truth": result.result_json()["metrics"].get("truth"),
        "collisions": [c.to_json() for c in result.collisions],
        "frames_overlapping": result.check.summary()["frames_overlapping"] if result.check else None,
    }
    return figures


def format_table(f: dict) -> str:
    """The benchmark as a plain-text table: each stage warm and (with ``--cold``) with an empty
    numba cache, beside the paper's figures (speed-up = paper / ours) and the targets."""
    s = f["seconds"]
    k = f["workload"]["key_segments"]
    n_t = max(1, f["workload"]["transitional_segments_optimised"])
    pm = f["paper_minutes"]
    nan = float("nan")
    cold = f.get("cold")
    rows = [  # (label, timing key, paper seconds, target seconds)
        ("MHV building (all keys, both actors)", "mhv", pm["mhv_per_object_segment"] * 60 * 2 * k * 2,
         TARGETS["mhv"]),
        ("constraint search (all keys)", "search", pm["search_per_key"] * 60 * k, TARGETS["search"]),
        ("optimal solution choice (DP)", "dp", pm["dp"] * 60, TARGETS["dp"]),
        *([("sub-grid refinement (search, choice)", "refine", nan, TARGETS["refine"])]
          if s.get("refine") is not None else []),
        ("path optimisation (all)", "paths", pm["paths_per_transitional"] * 60 * n_t,
         TARGETS["paths"]),
        ("collision-free paths (check, re-solve)", "collisions", nan, TARGETS["collisions"]),
        ("per-frame overlap check (whole timeline)", "check", nan, TARGETS["collisions"]),
        ("frame roots of the transitional frames", "roots", nan, TARGETS["roots"]),
        ("whole edit", "total", pm["total"] * 60, TARGETS["total"]),
    ]
    lines = [f"workload: {f['workload']['frames']} timeline frames, {k} key segments, voxel "
             f"{f['workload']['voxel'] * 1000:g} mm, {f['workload']['step_deg']:g} deg, "
             f"{f['workload']['triangles_per_frame'][0]}-{f['workload']['triangles_per_frame'][1]} "
             f"triangles per frame; {f['cores']} cores ({f['workers']} workers); {f['machine']}",
             f"{'stage':40s} {'warm s':>9s} {'cold s':>9s} {'paper s':>9s} {'speed-up':>9s} "
             f"{'cold x':>9s} {'target s':>9s}"]

    def fmt(v, spec):
        return f"{'-':>9s}" if v is None or v != v else format(v, spec)

    for name, key, paper, target in rows:
        ours = s.get(key, 0.0)
        c = cold.get(key) if cold else None
        mark = "" if not ours > target else "  (target missed)"
        lines.append(f"{name:40s} {ours:9.3f} {fmt(c, '9.3f')} {fmt(paper, '9.0f')} "
                     f"{fmt(paper / max(ours, 1e-9), '9.0f')} "
                     f"{fmt(None if c is None else paper / max(c, 1e-9), '9.0f')} {target:9.2f}{mark}")
    if cold:
        target = s["total"] + TARGETS["cold_extra"]
        mark = "" if not cold["total"] > target else "  (target missed)"
        lines.append(f"{'whole edit, empty numba cache':40s} {cold['total']:9.3f} {'':9s} "
                     f"{pm['total'] * 60:9.0f} {pm['total'] * 60 / max(cold['total'], 1e-9):9.0f} "
                     f"{'':9s} {target:9.2f}{mark}")
    per_key = f["search_per_key"]
    lines.append(f"search per key (s, each on its own process): "
                 f"{', '.join(f'{v:.3f}' for v in per_key)}")
    if per_key:
        lines.append(f"search per key of the workload (all keys / {len(per_key)}): "
                     f"{s['search'] / len(per_key):.3f} s (target {TARGETS['search'] / len(per_key):.2f})")
    lines.append(f"fast search vs reference per-pose evaluation: {f['search_vs_reference']:.3g}x "
                 f"(target >= {TARGETS['search_vs_reference']:.0e})")
    if s.get("render_per_frame") is not None:
        lines.append(f"render 640x480, two actors, per frame: {s['render_per_frame'] * 1000:.1f} ms "
                     f"({1 / s['render_per_frame']:.1f} fps)")
    if cold:
        lines.append(f"empty numba cache (own process, fresh NUMBA_CACHE_DIR): edit {cold['total']:.1f} s, "
                     f"{cold['total'] - s['total']:+.1f} s on the warm run (target <= "
                     f"+{TARGETS['cold_extra']:g} s); its main process compiled {cold['kernels']} "
                     f"kernels in {cold['compile']:.1f} s; stages " +
                     ", ".join(f"{k} {cold[k]:.2f}" for k in ("jit", "mhv", "search", "dp", "roots",
                                                                "refine", "paths", "collisions",
                                                                "check")
                               if k in cold))
    if f.get("cpu_seconds") is not None:
        lines.append(f"CPU time of the edit (all processes): {f['cpu_seconds']:.1f} s warm"
                     + (f", {cold['cpu']:.1f} s cold" if cold else ""))
    comp = f.get("compile") or {}
    if comp.get("kernels"):
        lines.append(f"note: numba compiled {comp['kernels']} kernels ({comp['seconds']:.1f} s) "
                     "during the timed run (its cache was cold): rerun for warm figures")
    lines.append(f"peak memory: {f['peak_memory_bytes'] / 2**30:.2f} GiB")
    return "\n".join(lines)


def write_json_figures(figures: dict, path) -> None:
    Path(path).write_text(json.dumps(figures, indent=2) + "\n")


def run_scene_bench(*, size: str = "paper", out="bench-out", workers: int | None = None,
                    progress=None) -> dict:
    """The three-actor benchmark (``mhvcsp bench --actors 3``, issue 18): the edit of
    ``mhvcsp synth --actors 3`` of `size` (the fight's key segments over the three pairs) with
    no cache, the seconds of every stage and of every key's search, and the share of the
    whole that the key segments (MHVs and searches) take: a scene should cost about what its
    keys cost, not a product of grids."""
    from .parallel import default_workers
    from .scene import edit_scene, placement_truth
    from .synth import write_synthetic

    out = Path(out).absolute()
    data = out / f"data-{size}-3actors"
    if not (data / "edit.toml").exists():
        write_synthetic(data, size=size, seed=0, actors=3, progress=progress is not None)
    result = edit_scene(data / "edit.toml", workers=workers, progress=progress)
    t = result.timing
    keys = t.get("mhv", 0.0) + t.get("search", 0.0)
    check = result.check["summary"] if result.check else {}
    pairs = sorted({"-".join(sorted(k.between)) for k in result.plan.script.keys})
    return {
        "actors": list(result.plan.script.actor_names),
        "seconds": {k: float(v) for k, v in t.items()},
        "key_segments_s": keys,
        "key_share": keys / t["total"] if t.get("total") else None,
        "search_per_key": [round(s.seconds, 4) for s in result.searches],
        "solutions_per_key": [len(s.group) for s in result.searches],
        "workload": {"frames": int(result.plan.timeline.n_frames),
                     "key_segments": len(result.searches), "pairs": pairs,
                     "keys_per_pair": {p: sum("-".join(sorted(k.between)) == p
                                              for k in result.plan.script.keys) for p in pairs},
                     "voxel": result.plan.script.grid.voxel,
                     "step_xy": result.plan.script.grid.step_xy,
                     "step_deg": result.plan.script.grid.step_deg},
        "truth": result.result_json()["metrics"].get("truth"),
        "placement_truth": placement_truth(result),
        "overlap": {"collision_free": check.get("collision_free"),
                    "frames_overlapping": check.get("frames_overlapping"),
                    "worst_m3_per_pair": {k: v["worst_m3"]
                                          for k, v in (result.check or {}).get("pairs", {}).items()}},
        "peak_memory_bytes": _peak_memory(),
        "cores": os.cpu_count(),
        "workers": default_workers() if workers is None else workers,
        "cpu_seconds": time.process_time(),
    }


def format_scene_table(f: dict) -> str:
    """The three-actor benchmark as a plain-text table."""
    s, w = f["seconds"], f["workload"]
    lines = [f"workload: {len(f['actors'])} actors, {w['frames']} timeline frames, "
             f"{w['key_segments']} key segments ("
             + ", ".join(f"{p}: {n}" for p, n in w["keys_per_pair"].items())
             + f"), voxel {w['voxel'] * 1000:g} mm, {w['step_deg']:g} deg; {f['cores']} cores "
             f"({f['workers']} workers)",
             f"{'stage':40s} {'seconds':>9s}"]
    names = {"load": "load (all actors)", "mhv": "MHV building (all keys)",
             "search": "constraint search (all keys)", "choice": "choice over the key graph",
             "roots": "frame voxels (all shown frames)", "paths": "path optimisation (all)",
             "check": "per-frame overlap, every pair", "total": "whole edit"}
    for k, label in names.items():
        if k in s:
            lines.append(f"{label:40s} {s[k]:9.3f}")
    lines.append("search per key (s): " + ", ".join(f"{v:.3f}" for v in f["search_per_key"]))
    if f["key_share"] is not None:
        lines.append(f"key segments (MHV + search): {f['key_segments_s']:.2f} s, "
                     f"{100 * f['key_share']:.0f} % of the whole edit")
    if f["truth"]:
        inside = sum(r["truth_in_group"] for r in f["truth"])
        lines.append(f"ground truth in {inside} of {len(f['truth'])} groups; chosen poses within "
                     f"{max(r['error_mm'] for r in f['truth']):.1f} mm, "
                     f"{max(r['error_deg'] for r in f['truth']):.1f} deg")
    o = f["overlap"]
    lines.append(f"overlap: {'none in any frame' if o['collision_free'] else str(o['frames_overlapping']) + ' frames'}"
                 " (worst per pair " + ", ".join(f"{k} {v * 1e6:.1f} cm^3"
                                                 for k, v in o["worst_m3_per_pair"].items()) + ")")
    lines.append(f"peak memory: {f['peak_memory_bytes'] / 2**30:.2f} GiB; "
                 f"CPU {f['cpu_seconds']:.1f} s in this process")
    return "\n".join(lines)
