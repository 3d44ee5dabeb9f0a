"""Benchmark of the DP over key segments (mhvcsp.choice) and the path NLP (mhvcsp.paths).

Paper workload (METHOD.md 9): 9 key segments with a few thousand solutions each, and 18
transitional segments (2 actors x 9) of 20-40 frames. Data are random but shaped like real ones:
solution groups are subsets of the 10 mm x 2 degree pose grid around A, paths are smooth walks
with turning facings. Timings on a shared machine are noisy, so the naive loop DP is measured in
the same run and reported as a ratio.

    .venv/bin/python benchmarks/bench_choose_paths.py [--solutions 7000] [--huge] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mhvcsp import choice, paths
from mhvcsp.geometry import rigid


def solution_groups(rng, n_keys: int, n_solutions: int, *, half_width: float = 0.3, window_deg: float = 40.0):
    """Roots, facings and solution groups of a chain of key segments (grid-aligned poses)."""
    roots_a = np.c_[np.cumsum(rng.normal(0.0, 0.6, (n_keys, 2)), 0), rng.uniform(0.95, 1.05, n_keys)]
    roots_b = np.c_[np.cumsum(rng.normal(0.0, 0.6, (n_keys, 2)), 0), rng.uniform(0.95, 1.05, n_keys)]
    ang_a, ang_b = rng.uniform(-np.pi, np.pi, n_keys), rng.uniform(-np.pi, np.pi, n_keys)
    facings_a = np.c_[np.cos(ang_a), np.sin(ang_a)]
    facings_b = np.c_[np.cos(ang_b), np.sin(ang_b)]
    k = int(round(half_width / 0.01))
    n_phi = int(window_deg / 2.0) + 1
    groups = []
    for i in range(n_keys):
        centre = roots_a[i, :2] + 0.8 * rng.normal(size=2)
        phi0 = 2.0 * rng.integers(0, 180)
        n_all = (2 * k + 1) ** 2 * n_phi
        pick = rng.choice(n_all, size=min(n_solutions, n_all), replace=False)
        ij, a = np.divmod(pick, n_phi)
        gi, gj = np.divmod(ij, 2 * k + 1)
        x = roots_a[i, 0] + 0.01 * (np.round((centre[0] - roots_a[i, 0]) / 0.01) + gi - k)
        y = roots_a[i, 1] + 0.01 * (np.round((centre[1] - roots_a[i, 1]) / 0.01) + gj - k)
        phi = rigid.wrap_deg360(phi0 + 2.0 * (a - n_phi // 2))
        groups.append(np.c_[x, y, phi])
    return groups, roots_a, roots_b, facings_a, facings_b


def _timed(fn, *args, repeat: int = 3, **kwargs):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t)
    return best, out


def bench_choose(*, n_keys: int = 9, n_solutions: int = 7000, small: int = 150, seed: int = 0, huge: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    args = solution_groups(rng, n_keys, n_solutions)
    t_red, c_red = _timed(choice.choose_solutions, *args, reduce=True)
    t_full, c_full = _timed(choice.choose_solutions, *args, reduce=False)
    t_b, c_b = _timed(choice.choose_solutions, *args, anchor="B")
    if abs(c_red.cost - c_full.cost) > 1e-9:
        raise RuntimeError("reduced and full DP disagree; this is a bug")
    pairs = sum(len(a) * len(b) for a, b in zip(args[0][:-1], args[0][1:]))
    small_args = solution_groups(np.random.default_rng(seed + 1), n_keys, small)
    t_loop, c_loop = _timed(choice.choose_loop, *small_args, repeat=1)
    t_fast_small, c_fast_small = _timed(choice.choose_solutions, *small_args, reduce=False, repeat=5)
    if abs(c_loop.cost - c_fast_small.cost) > 1e-9:
        raise RuntimeError("loop DP and fast DP disagree; this is a bug")
    small_pairs = sum(len(a) * len(b) for a, b in zip(small_args[0][:-1], small_args[0][1:]))
    out = {
        "keys": n_keys,
        "solutions": [len(g) for g in args[0]],
        "reduced": c_red.reduced_sizes.tolist(),
        "dp_seconds_reduced": t_red,
        "dp_seconds_full": t_full,
        "dp_seconds_anchor_B": t_b,
        "dp_ns_per_pair_full": 1e9 * t_full / pairs,
        "loop_seconds_small": t_loop,
        "fast_seconds_small": t_fast_small,
        "loop_ns_per_pair": 1e9 * t_loop / small_pairs,
        "speedup_per_pair_full_vs_loop": (t_loop / small_pairs) / (t_full / pairs),
        "loop_extrapolated_seconds_full": t_loop / small_pairs * pairs,
    }
    if huge:
        big = solution_groups(np.random.default_rng(seed + 2), 2, 50_000, half_width=0.6)
        t_big, _ = _timed(choice.choose_solutions, *big, reduce=False, repeat=1)
        out["dp_seconds_2x50000_full"] = t_big
    return out


def transitional_walks(rng, n_segments: int, lengths=(20, 40)):
    """Original roots/facings and the two key edits of `n_segments` transitional segments."""
    out = []
    for _ in range(n_segments):
        m = int(rng.integers(lengths[0], lengths[1] + 1))
        heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0.0, 0.05, m + 1))
        speed = np.clip(rng.normal(0.03, 0.02, m + 1), 0.0, None) * (rng.uniform() < 0.8)
        steps = np.c_[np.cos(heading), np.sin(heading)] * speed[:, None]
        roots = np.c_[np.cumsum(steps, 0), np.full(m + 1, 1.0)]
        facings = np.c_[np.cos(heading + 0.2), np.sin(heading + 0.2)]
        e0 = np.r_[rng.uniform(-180, 180), rng.normal(0, 1.0, 2)]
        e1 = e0 + np.r_[rng.normal(0, 25.0), rng.normal(0, 0.3, 2)]
        out.append((roots, facings, e0, e1))
    return out


def bench_paths(*, n_segments: int = 18, seed: int = 0) -> dict:
    segs = transitional_walks(np.random.default_rng(seed), n_segments)
    tiny = transitional_walks(np.random.default_rng(seed), 1, lengths=(2, 2))[0]
    t = time.perf_counter()
    paths.transitional_path(tiny[0], tiny[1], edit_before=tiny[2], edit_after=tiny[3])
    t_first = time.perf_counter() - t  # import casadi, load the IPOPT plugin, one tiny build
    paths._cached_solver.cache_clear()
    t = time.perf_counter()
    cold = [paths.transitional_path(c, f, edit_before=a, edit_after=b) for c, f, a, b in segs]
    t_cold = time.perf_counter() - t
    t_warm, warm = _timed(lambda: [paths.transitional_path(c, f, edit_before=a, edit_after=b) for c, f, a, b in segs])
    t_lin, lin = _timed(lambda: [paths.linear_path(c, f, edit_0=a, edit_m=b) for c, f, a, b in segs])
    ratio = np.array([r.objective / max(b.objective, 1e-300) for r, b in zip(warm, lin)])
    return {
        "segments": n_segments,
        "frames": [len(s[0]) - 1 for s in segs],
        "solvers_built": paths._cached_solver.cache_info().currsize,
        "ipopt_first_use_seconds": t_first,
        "paths_seconds_cold": t_cold,
        "paths_seconds_warm": t_warm,
        "linear_seconds": t_lin,
        "succeeded": int(sum(r.success for r in cold)),
        "iterations_mean": float(np.mean([r.iterations for r in warm])),
        "f_ratio_nlp_over_linear_median": float(np.median(ratio)),
        "f_ratio_nlp_over_linear_max": float(np.max(ratio)),
        "accel_rms_nlp_mean": float(np.mean([r.metrics.acceleration_rms for r in warm])),
        "accel_rms_linear_mean": float(np.mean([b.metrics.acceleration_rms for b in lin])),
        "vel_rms_nlp_mean": float(np.mean([r.metrics.velocity_rms for r in warm])),
        "vel_rms_linear_mean": float(np.mean([b.metrics.velocity_rms for b in lin])),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keys", type=int, default=9)
    ap.add_argument("--solutions", type=int, default=7000)
    ap.add_argument("--segments", type=int, default=18)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--huge", action="store_true", help="also time one 50,000 x 50,000 stage (chunked)")
    a = ap.parse_args(argv)
    c = bench_choose(n_keys=a.keys, n_solutions=a.solutions, seed=a.seed, huge=a.huge)
    print(f"DP, {c['keys']} key segments x {c['solutions'][0]} solutions (reduced to {min(c['reduced'])}-{max(c['reduced'])}):")
    print(f"  fast DP, exact reduction   {c['dp_seconds_reduced']:.3f} s")
    print(f"  fast DP, no reduction      {c['dp_seconds_full']:.3f} s  ({c['dp_ns_per_pair_full']:.2f} ns per pair)")
    print(f"  fast DP, anchor B          {c['dp_seconds_anchor_B']:.3f} s")
    print(f"  loop DP, {c['keys']} x 150 solutions  {c['loop_seconds_small']:.3f} s ({c['loop_ns_per_pair']:.0f} ns per pair; "
          f"fast on the same {c['fast_seconds_small'] * 1e3:.2f} ms)")
    print(f"  per-pair speed-up of fast (full size) over loop: {c['speedup_per_pair_full_vs_loop']:.0f}x; "
          f"loop extrapolated to full size: {c['loop_extrapolated_seconds_full']:.0f} s")
    if "dp_seconds_2x50000_full" in c:
        print(f"  one 50,000 x 50,000 stage, chunked: {c['dp_seconds_2x50000_full']:.2f} s")
    p = bench_paths(n_segments=a.segments, seed=a.seed)
    print(f"Paths, {p['segments']} transitional segments of {min(p['frames'])}-{max(p['frames'])} frames "
          f"({p['solvers_built']} solvers built):")
    print(f"  first use of IPOPT (import, plugin load, one tiny build)  {p['ipopt_first_use_seconds']:.3f} s, once per process")
    print(f"  NLP cold (solvers built here)   {p['paths_seconds_cold']:.3f} s")
    print(f"  NLP warm (solvers cached)       {p['paths_seconds_warm']:.3f} s  "
          f"({p['succeeded']}/{p['segments']} succeeded, {p['iterations_mean']:.1f} iterations mean)")
    print(f"  linear baseline                 {p['linear_seconds']:.3f} s")
    print(f"  f(NLP)/f(linear): median {p['f_ratio_nlp_over_linear_median']:.3f}, max {p['f_ratio_nlp_over_linear_max']:.3f}")
    print(f"  accel RMS NLP {p['accel_rms_nlp_mean']:.2e} vs linear {p['accel_rms_linear_mean']:.2e} m/frame^2; "
          f"vel RMS NLP {p['vel_rms_nlp_mean']:.2e} vs linear {p['vel_rms_linear_mean']:.2e} m/frame")


if __name__ == "__main__":
    main()
