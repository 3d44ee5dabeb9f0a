"""Benchmark of the constraint layer on body-sized analytic MHVs: prints figures, returns them.

``python benchmarks/bench_constraints.py`` places, labels and ray-traces a walking "body" (torso,
head, legs, a swinging arm; 10 mm voxels, 25 frames) and times the reference constraints per
pose. Each figure is printed next to a baseline measured in the same run (a plain gather of
the same arrays), because the machine may be shared.
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["body_frames", "run"]


def body_frames(*, pitch: float = 0.01, tau: int = 25, walk: float = 0.5,
                origin=(0.0, 0.0)) -> list[np.ndarray]:
    """Voxel indices per frame of a crude walking body (about 1.7 m tall), metres -> voxels."""
    p = pitch
    ax = np.arange(-0.35, 0.35 + walk, p)
    ay = np.arange(-0.35, 0.35, p)
    az = np.arange(0.0, 1.75, p)
    X, Y, Z = np.meshgrid(ax, ay, az, indexing="ij")
    frames = []
    for t in range(tau):
        dx = walk * t / max(tau - 1, 1)
        swing = 0.6 * np.sin(2 * np.pi * t / tau)
        x, y, z = X - dx, Y, Z
        torso = (x ** 2 / 0.15 ** 2 + y ** 2 / 0.1 ** 2 <= 1) & (z > 0.85) & (z < 1.45)
        head = x ** 2 + y ** 2 + (z - 1.58) ** 2 <= 0.1 ** 2
        legs = (((x - 0.1 * swing) ** 2 + (y - 0.08) ** 2 <= 0.06 ** 2)
                | ((x + 0.1 * swing) ** 2 + (y + 0.08) ** 2 <= 0.06 ** 2)) & (z <= 0.85)
        ca, sa = np.cos(swing), np.sin(swing)
        ux, uz = x * ca + (z - 1.4) * sa, -x * sa + (z - 1.4) * ca
        arm = ((ux ** 2 + (y - 0.2) ** 2 <= 0.04 ** 2) & (uz > -0.6) & (uz < 0.0))
        occ = torso | head | legs | arm
        idx = np.stack([X[occ], Y[occ], Z[occ]], axis=1) + np.array([*origin, 0.0])
        frames.append(np.floor(idx / p + 1e-9).astype(np.int64))
    return frames


def _best(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(*, repeats: int = 5, out=print) -> dict:
    """Time placement, labelling, cone rays and reference checks; print and return figures."""
    from .constraints import (
        Fidelity, Interaction, KeyProblem, Pose, Visibility, place_mhv,
    )
    from .dictionary import interaction_type
    from .mhv import MHV, ActorVolumes
    from .rays import cone_hits
    from .surface import labelled_surface

    p = 0.01
    fa = body_frames(pitch=p)
    fb = body_frames(pitch=p, origin=(1.2, 0.0))
    tau = len(fa)
    A = ActorVolumes("A", {"body": MHV.from_frames(fa, pitch=p, name="A/body")},
                     eye=np.tile([0.25, 0.0, 1.6], (tau, 1)), gaze=np.tile([1.0, 0, 0], (tau, 1)))
    B = ActorVolumes("B", {"body": MHV.from_frames(fb, pitch=p, name="B/body")},
                     eye=np.tile([1.45, 0.0, 1.6], (tau, 1)), gaze=np.tile([1.0, 0, 0], (tau, 1)))
    m = B.whole
    src = np.arange(len(m))
    figures: dict = {"voxels": len(m), "tau": tau}
    figures["gather_baseline_s"] = _best(
        lambda: (m.ijk.take(src, axis=0), m.t_start.take(src), m.t_end.take(src),
                 m.frames.take(src, axis=0)), repeats)
    figures["place_mhv_s"] = _best(
        lambda: place_mhv(m, pivot=m.root, pose=Pose(0.7, 0.1, 37.0)), repeats)
    figures["labelled_surface_s"] = _best(lambda: labelled_surface(m).triangles, repeats)
    surf = labelled_surface(m)
    figures["surface_faces"] = int(len(surf.triangles))
    apex = np.array([0.25, 0.0, 1.6])
    t0 = time.perf_counter()
    hits = cone_hits(apex, np.array([1.0, 0, 0]), surf, half_angle=30.0, pitch=p)
    figures["cone_rays"] = int(len(hits.directions))
    figures["cone_s"] = time.perf_counter() - t0
    problem = KeyProblem("bench", A, B, (), step_xy=p, step_deg=2.0)
    pose = Pose(*(A.root[:2] + [0.45, 0.0]), 180.0)
    for name, c in (("interaction", Interaction(interaction_type("lateral&lateral", "sometimes"))),
                    ("fidelity", Fidelity()), ("visibility", Visibility()),
                    ("visibility_occlusion", Visibility(occlusion=True))):
        problem.placed(None, Pose(0, 0, 0))            # drop the placement cache
        t0 = time.perf_counter()
        ok = c.holds(problem, pose)
        figures[f"reference_{name}_s"] = time.perf_counter() - t0
        figures[f"reference_{name}"] = bool(ok)
    out(f"constraint layer on a walking body: {figures['voxels']} voxels, {tau} frames, 10 mm")
    out(f"  place_mhv          {1e3 * figures['place_mhv_s']:8.1f} ms  "
        f"(bare gather of the same arrays {1e3 * figures['gather_baseline_s']:.1f} ms, ratio "
        f"{figures['place_mhv_s'] / figures['gather_baseline_s']:.1f})")
    out(f"  labelled_surface   {1e3 * figures['labelled_surface_s']:8.1f} ms  "
        f"({figures['surface_faces']} triangles)")
    out(f"  cone 30 deg rays   {1e3 * figures['cone_s']:8.1f} ms  ({figures['cone_rays']} rays)")
    for name in ("interaction", "fidelity", "visibility", "visibility_occlusion"):
        out(f"  reference {name:<22s}{1e3 * figures[f'reference_{name}_s']:8.1f} ms  "
            f"-> {figures[f'reference_{name}']}")
    return figures


if __name__ == "__main__":
    run()
