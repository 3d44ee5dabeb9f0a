"""Benchmark of the placement search at the paper's resolution (10 mm voxels, 2 degree steps).

Builds two paper-like actors from analytic voxel sets: capsule-limbed figures, each with a
sword, over a key segment of ``tau`` frames (A swings its sword down onto B's raised guard, an
``end&end`` attack & guard with fidelity on body/body and sword/body), times the fast search,
and times the reference ``KeyProblem.check`` on a random sample of grid poses in the same run.

    .venv/bin/python benchmarks/bench_search.py [--tau 40] [--step-deg 2] [--workers N]
                                                [--sample 6] [--visibility]

With ``--script EDIT.toml`` it times instead every key segment of an edit script (e.g. the
paper-size synthetic capture of ``mhvcsp synth --size paper``): per key the preparation, the
search in one process and with ``--workers`` processes (default 2), and the survivors; both
searches must agree.

    .venv/bin/python benchmarks/bench_search.py --script /tmp/data-paper/edit.toml [--keys a,b]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

PITCH = 0.010


def capsule_voxels(p0, p1, radius: float, pitch: float = PITCH) -> np.ndarray:
    """(n, 3) int voxel indices whose centres lie within `radius` of segment p0-p1 (metres)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    lo = np.floor((np.minimum(p0, p1) - radius) / pitch).astype(int)
    hi = np.floor((np.maximum(p0, p1) + radius) / pitch).astype(int)
    ax = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
    g = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    c = (g + 0.5) * pitch
    d = p1 - p0
    t = np.clip(((c - p0) @ d) / max(d @ d, 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(c - (p0 + t[:, None] * d), axis=1)
    return g[dist <= radius]


def figure_frames(origin, facing_deg: float, tau: int, *, step: float, sword_from, sword_to):
    """Per frame: body voxels and sword voxels of a capsule figure.

    The figure stands at `origin` (metres, ground), faces `facing_deg`, steps `step` metres
    forward over the segment; its sword (1 m) turns about the right hand from elevation
    `sword_from` to `sword_to` (degrees above horizontal, pointing forward).
    """
    f = np.radians(facing_deg)
    fwd = np.array([np.cos(f), np.sin(f), 0.0])
    side = np.array([-np.sin(f), np.cos(f), 0.0])
    body, sword = [], []
    for t in range(tau):
        u = t / max(tau - 1, 1)
        base = np.asarray(origin, float) + fwd * step * u
        hip = base + [0, 0, 0.9]
        neck = base + [0, 0, 1.45]
        parts = [
            capsule_voxels(hip, neck, 0.14),
            capsule_voxels(neck + [0, 0, 0.12], neck + [0, 0, 0.2], 0.10),
            capsule_voxels(hip - 0.1 * side, base - 0.1 * side + fwd * 0.15 * np.sin(6 * u), 0.07),
            capsule_voxels(hip + 0.1 * side, base + 0.1 * side - fwd * 0.15 * np.sin(6 * u), 0.07),
            capsule_voxels(neck + 0.2 * side, neck + 0.2 * side - [0, 0, 0.55], 0.05),
        ]
        shoulder = neck - 0.2 * side
        e = np.radians(sword_from + (sword_to - sword_from) * u)
        hand = shoulder + fwd * 0.45 - [0, 0, 0.15]
        parts.append(capsule_voxels(shoulder, hand, 0.05))
        tip = hand + 1.0 * (np.cos(e) * fwd + np.sin(e) * np.array([0, 0, 1.0]))
        body.append(np.concatenate(parts))
        sword.append(capsule_voxels(hand, tip, 0.02))
    return body, sword, fwd


def mhv_from_frames(frames, *, facing, name):
    """`MHV.from_occupancy` of per-frame voxel lists, deduplicated on 1-D keys (fast)."""
    from mhvcsp.volumes.mhv import MHV

    tau = len(frames)
    allv = np.concatenate(frames).astype(np.int64)
    tt = np.repeat(np.arange(tau), [len(f) for f in frames])
    lo = allv.min(axis=0)
    span = allv.max(axis=0) - lo + 1
    key = ((allv[:, 0] - lo[0]) * span[1] + (allv[:, 1] - lo[1])) * span[2] + (allv[:, 2] - lo[2])
    uniq, inv = np.unique(key, return_inverse=True)
    occ = np.zeros((len(uniq), tau), dtype=bool)
    occ[inv.reshape(-1), tt] = True
    ijk = np.stack([uniq // (span[1] * span[2]), (uniq // span[2]) % span[1], uniq % span[2]], 1)
    return MHV.from_occupancy(ijk + lo, occ, pitch=PITCH, facing=facing, name=name)


def build_problem(*, tau: int = 40, step_deg: float = 2.0, visibility: bool = False):
    from mhvcsp.constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility
    from mhvcsp.constraints.dictionary import interaction_type
    from mhvcsp.volumes.mhv import ActorVolumes

    def actor(name, origin, facing_deg, step, s0, s1):
        body, sword, fwd = figure_frames(origin, facing_deg, tau, step=step, sword_from=s0,
                                         sword_to=s1)
        b = mhv_from_frames(body, facing=fwd[:2], name=f"{name}/body")
        s = mhv_from_frames(sword, facing=fwd[:2], name=f"{name}/sword")
        eye = np.tile(np.asarray(origin, float) + [0, 0, 1.62], (tau, 1))
        eye[:, :2] += np.linspace(0, step, tau)[:, None] * fwd[:2]
        gaze = np.tile(fwd, (tau, 1))
        return ActorVolumes(name, {"body": b, "sword": s}, eye, gaze)

    A = actor("A", (0.3, -0.2, 0.0), 0.0, 0.25, 80.0, 5.0)    # attack: sword comes down
    B = actor("B", (5.0, 3.0, 0.0), 120.0, 0.05, -30.0, 25.0)  # guard: sword comes up
    cons = [Interaction(interaction_type("end&end"), parts=("sword", "sword")),
            Fidelity((("body", "body"), ("sword", "body"), ("body", "sword")))]
    if visibility:
        cons.append(Visibility(half_angle=30.0))
    cons.append(Bounds(L=(0.3, 2.5)))
    return KeyProblem("attack-guard", A, B, tuple(cons), step_xy=PITCH, step_deg=step_deg)


def bench_script(path: str, keys: str | None, workers: int) -> int:
    """Per key segment of the script: prepare, search (1 process, `workers`), survivors."""
    import warnings

    from mhvcsp.plan import key_problem, plan_edit
    from mhvcsp.search import search
    from mhvcsp.search.cascade import prepare

    warnings.simplefilter("ignore")   # the capture's non-interval voxels are reported elsewhere
    plan = plan_edit(path)
    names = [k.name for k in plan.script.keys]
    chosen = names if not keys else [n for n in names if n in keys.split(",")]
    problems = {n: key_problem(plan, names.index(n)) for n in chosen}
    search(problems[chosen[0]], workers=1)   # compile / load the kernels once
    print(f"{'key':14s} {'prepare':>8s} {'1 proc':>8s} {f'{workers} proc':>8s}  survivors")
    tot1 = totn = 0.0
    for n in chosen:
        t0 = time.perf_counter()
        prepare(problems[n])
        t_prep = time.perf_counter() - t0
        one = search(problems[n], workers=1)
        par = search(problems[n], workers=workers)
        if par.survivors != one.survivors or par.group.keys() != one.group.keys():
            raise SystemExit(f"{n}: the parallel search disagrees with the in-process one")
        tot1 += one.seconds
        totn += par.seconds
        print(f"{n:14s} {t_prep:8.2f} {one.seconds:8.2f} {par.seconds:8.2f}  "
              + ", ".join(f"{s} {c:,}" for s, c in one.survivors))
    print(f"{'total':14s} {'':8s} {tot1:8.2f} {totn:8.2f}  ({len(chosen)} keys; "
          f"mean {totn / len(chosen):.2f} s per key with {workers} processes)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--script", help="time every key segment of this edit script instead")
    ap.add_argument("--keys", help="with --script: comma-separated key names (default all)")
    ap.add_argument("--tau", type=int, default=40)
    ap.add_argument("--step-deg", type=float, default=2.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--sample", type=int, default=6, help="reference poses to time")
    ap.add_argument("--visibility", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.script:
        return bench_script(args.script, args.keys, args.workers or 2)

    from mhvcsp.search import search
    from mhvcsp.search.cascade import prepare

    t0 = time.perf_counter()
    problem = build_problem(tau=args.tau, step_deg=args.step_deg, visibility=args.visibility)
    for side in (problem.A, problem.B):
        print(f"{side.name}: " + ", ".join(f"{n} {len(m)} voxels" for n, m in side.parts.items())
              + f", whole {len(side.whole)}, tau {side.tau}")
    print(f"built the MHVs in {time.perf_counter() - t0:.1f} s")

    small = build_problem(tau=4, step_deg=90.0)
    search(small, workers=1)  # compile the kernels (cached on disk after the first run)

    res = search(problem, workers=1)
    res_par = search(problem, workers=args.workers)
    if res_par.group.keys() != res.group.keys() or res_par.survivors != res.survivors:
        raise SystemExit("parallel search disagrees with the in-process one")
    window = res.survivors[0][1]
    print("survivors: " + ", ".join(f"{n} {c}" for n, c in res.survivors))
    print(f"solutions: {len(res.group)}")
    print(f"fast search, 1 process : {res.seconds:.3f} s  ({window / res.seconds:,.0f} poses/s)")
    print(f"fast search, parallel  : {res_par.seconds:.3f} s  ({window / res_par.seconds:,.0f} poses/s)")

    rng = np.random.default_rng(args.seed)
    sols = np.stack([res.group.k, res.group.i, res.group.j], 1) if len(res.group) else None
    ranges = [(k, r) for k, r in prepare(problem).windows.items() if r is not None]
    picks = []
    for _ in range(args.sample):
        k, (i0, i1, j0, j1) = ranges[rng.integers(len(ranges))]
        picks.append((k, rng.integers(i0, i1 + 1), rng.integers(j0, j1 + 1)))
    if sols is not None:  # include solutions: the reference then runs every constraint
        picks += [tuple(sols[q]) for q in rng.choice(len(sols), size=min(2, len(sols)),
                                                     replace=False)]
    sample = np.array(picks, dtype=np.int64)
    t0 = time.perf_counter()
    verdict = [problem.check(problem.grid_pose(int(i), int(j), int(k)))[0] for k, i, j in sample]
    ref_s = time.perf_counter() - t0
    fast_set = res.group.keys()
    agree = all(v == ((int(k), int(i), int(j)) in fast_set) for v, (k, i, j) in zip(verdict, sample))
    ref_rate = len(sample) / ref_s
    fast_rate = window / res.seconds
    print(f"reference: {len(sample)} poses in {ref_s:.2f} s ({ref_rate:.2f} poses/s); "
          f"agrees with the fast search: {agree}")
    print(f"ratio fast (1 process) / reference per pose: {fast_rate / ref_rate:,.0f}x; "
          f"parallel: {(window / res_par.seconds) / ref_rate:,.0f}x")
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
