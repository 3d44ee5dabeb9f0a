"""Benchmark of solid voxelisation at the paper's resolution (10 mm voxels).

Person-shaped meshes (marching cubes of a smooth union of capsules, 1.8 m tall, about 20k, 50k
and 100k triangles) are voxelised by `mhvcsp.volumes.voxel.voxelize` and, in the same run, by trimesh's
``voxelized(p).fill()``; it prints milliseconds per frame, the ratio, and each method's volume
error against the mesh's exact volume. It also times a leaky copy (1 % of faces removed),
`build_mhv` over a walking segment and `frame_roots` at 10 and 20 mm (one thread), and the
loading of a binary PLY frame by the fast reader against trimesh's reader.

    .venv/bin/python benchmarks/bench_voxel.py [--pitch 0.01] [--repeat 20] [--frames 25]
                                               [--no-trimesh]
"""
from __future__ import annotations

import argparse
import time
from types import SimpleNamespace

import numpy as np
import trimesh


def _capsule_sdf(points, p0, p1, radius):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    t = np.clip(((points - p0) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - (p0 + t[:, None] * d), axis=1) - radius


def person_mesh(target_faces: int = 50_000, *, phase: float = 0.0,
                offset=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """A closed person-like mesh, 1.8 m tall, with about `target_faces` triangles.

    `phase` (radians) swings arms and legs, `offset` (metres) moves it: a walking capture.
    """
    from skimage.measure import marching_cubes

    s = np.sin(phase)
    caps = [
        ((0, 0, 0.95), (0, 0, 1.42), 0.15),                        # torso
        ((0, 0, 1.62), (0, 0, 1.68), 0.11),                        # head
        ((0, -0.1, 0.9), (0.2 * s, -0.1, 0.08), 0.075),            # legs
        ((0, 0.1, 0.9), (-0.2 * s, 0.1, 0.08), 0.075),
        ((0, -0.22, 1.42), (-0.25 * s, -0.26, 0.85), 0.05),        # arms
        ((0, 0.22, 1.42), (0.25 * s, 0.26, 0.85), 0.05),
    ]
    # calibrated: marching cubes of this figure gives about 5.4 / spacing^2 triangles
    spacing = float(np.sqrt(5.4 / target_faces))
    lo = np.array([-0.45, -0.45, -0.05])
    hi = np.array([0.45, 0.45, 1.85])
    axes = [np.arange(a, b + spacing, spacing) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    k = 0.04  # smooth-min blend, metres
    field = None
    for p0, p1, r in caps:
        d = _capsule_sdf(grid, p0, p1, r)
        if field is None:
            field = d
        else:
            h = np.clip(0.5 + 0.5 * (d - field) / k, 0.0, 1.0)
            field = d * (1 - h) + field * h - k * h * (1 - h)
    vol = field.reshape([len(a) for a in axes])
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(spacing,) * 3)
    mesh = trimesh.Trimesh(verts + lo + np.asarray(offset, float), faces[:, ::-1], process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _time(fn, repeat: int) -> float:
    """Median CPU seconds of this process per call: the machine is shared, and CPU time of a
    single-threaded call is what one core spends, whatever the load of the others."""
    fn()
    runs = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        runs.append(time.process_time() - t)
    return float(np.median(runs))


def bench_voxelize(pitch: float, repeat: int, with_trimesh: bool) -> list[dict]:
    from mhvcsp.volumes.voxel import voxelize

    rows = []
    for target in (20_000, 50_000, 100_000):
        mesh = person_mesh(target)
        true = mesh.volume
        ours = voxelize(mesh, pitch)
        t_ours = _time(lambda: voxelize(mesh, pitch), repeat)
        row = dict(faces=len(mesh.faces), watertight=mesh.is_watertight, ms=1e3 * t_ours,
                   err=len(ours) * pitch**3 / true - 1)
        rng = np.random.default_rng(0)
        leaky = trimesh.Trimesh(mesh.vertices, mesh.faces[rng.random(len(mesh.faces)) >= 0.01],
                                process=False)
        row["leaky_ms"] = 1e3 * _time(lambda: voxelize(leaky, pitch), max(3, repeat // 4))
        row["leaky_err"] = len(voxelize(leaky, pitch)) * pitch**3 / true - 1
        row["fast_ms"] = 1e3 * _time(lambda: voxelize(mesh, pitch, method="fast"), repeat)
        row["leaky_fast_err"] = len(voxelize(leaky, pitch, method="fast")) * pitch**3 / true - 1
        row["vote_ms"] = 1e3 * _time(lambda: voxelize(mesh, pitch, method="vote"), 3)
        if with_trimesh:
            t = time.process_time()
            filled = mesh.voxelized(pitch).fill()
            row["trimesh_ms"] = 1e3 * (time.process_time() - t)
            row["trimesh_err"] = int(filled.filled_count) * pitch**3 / true - 1
        rows.append(row)
    return rows


def bench_load(repeat: int) -> list[dict]:
    """CPU ms to load one binary PLY frame (float32 xyz, uchar rgb, uchar/int faces, as
    ``mhvcsp synth`` writes): the fast reader, ``load_mesh`` (reader + checks + a Trimesh) and
    trimesh's own PLY reader, in the same run."""
    import tempfile
    from pathlib import Path

    from mhvcsp.inputs import sequence
    from mhvcsp.inputs.ply import read_triangle_ply
    from mhvcsp.synth import write_ply

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for target in (20_000, 50_000, 100_000):
            mesh = person_mesh(target)
            path = Path(tmp) / f"frame_{target}.ply"
            colours = np.full((len(mesh.vertices), 3), 128, np.uint8)
            write_ply(path, mesh.vertices * 1000.0, mesh.faces, colours)
            rows.append(dict(
                faces=len(mesh.faces),
                fast_ms=1e3 * _time(lambda: read_triangle_ply(path), repeat),
                frame_ms=1e3 * _time(lambda: sequence._load_frame(path, units="mm", up="y"),
                                     repeat),
                load_mesh_ms=1e3 * _time(lambda: sequence.load_mesh(path, units="mm", up="y"),
                                         repeat),
                trimesh_ms=1e3 * _time(lambda: trimesh.load(str(path), process=False), repeat),
            ))
    return rows


def bench_mhv(pitch: float, n_frames: int) -> dict:
    from mhvcsp.volumes.mhv import build_mhv, frame_roots

    meshes = [person_mesh(50_000, phase=0.25 * t, offset=(0.02 * t, 0, 0))
              for t in range(n_frames)]
    frames = np.floor(np.arange(2 * n_frames) / 2).astype(int)  # normalisation repeats frames
    build_mhv(meshes[:2], [0, 1], pitch=pitch, non_interval_warn=None)  # kernels loaded
    frame_roots(SimpleNamespace(name="A", parts={"body": meshes[:1]}), [0], pitch=pitch)
    t = time.process_time()
    mhv = build_mhv(meshes, frames, pitch=pitch, non_interval_warn=None, workers=1)
    t_mhv = time.process_time() - t
    actor = SimpleNamespace(name="A", parts={"body": meshes})
    t = time.process_time()
    fine = frame_roots(actor, range(n_frames), pitch=pitch, workers=1)
    t_fine = time.process_time() - t
    t = time.process_time()
    coarse = frame_roots(actor, range(n_frames), pitch=2 * pitch, workers=1)
    t_coarse = time.process_time() - t
    return dict(frames=n_frames, tau=len(frames), voxels=len(mhv), non_interval=mhv.non_interval,
                mhv_ms=1e3 * t_mhv / n_frames, roots_ms=1e3 * t_fine / n_frames,
                coarse_ms=1e3 * t_coarse / n_frames,
                coarse_dev_mm=1e3 * float(np.abs(coarse - fine).max()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pitch", type=float, default=0.01, help="voxel pitch, metres")
    ap.add_argument("--repeat", type=int, default=20, help="timed repetitions (median)")
    ap.add_argument("--frames", type=int, default=25, help="source frames of the MHV bench")
    ap.add_argument("--no-trimesh", action="store_true", help="skip trimesh's voxelized().fill()")
    args = ap.parse_args(argv)

    print(f"solid voxelisation at {1e3 * args.pitch:g} mm: CPU ms per frame, median of "
          f"{args.repeat}, one core; err = voxel volume / exact mesh volume - 1")
    print("columns: auto (default) ms and error; trimesh voxelized().fill() ms and error; "
          "ratio trimesh/auto;\n  leaky = 1 % of faces removed (error against the closed "
          "mesh's volume); fast = z-only leak check; vote = six-way vote everywhere")
    print(f"{'faces':>7} {'auto ms':>8} {'err %':>7} {'trimesh ms':>10} {'err %':>7} "
          f"{'ratio':>6} {'leaky ms':>8} {'err %':>7} {'fast ms':>8} {'leaky err':>9} "
          f"{'vote ms':>8}")
    for r in bench_voxelize(args.pitch, args.repeat, not args.no_trimesh):
        tm = (f"{r['trimesh_ms']:10.1f} {100 * r['trimesh_err']:7.2f} "
              f"{r['trimesh_ms'] / r['ms']:6.0f}") if "trimesh_ms" in r else f"{'-':>10} {'-':>7} {'-':>6}"
        print(f"{r['faces']:7d} {r['ms']:8.2f} {100 * r['err']:7.3f} {tm} "
              f"{r['leaky_ms']:8.2f} {100 * r['leaky_err']:7.3f} {r['fast_ms']:8.2f} "
              f"{100 * r['leaky_fast_err']:9.3f} {r['vote_ms']:8.1f}")
    print("loading one binary PLY frame, CPU ms: fast reader arrays; frame arrays (metres z "
          "up, checked); load_mesh (+ a Trimesh); trimesh.load alone; ratio trimesh/frame")
    for r in bench_load(args.repeat):
        print(f"{r['faces']:7d} {r['fast_ms']:8.2f} {r['frame_ms']:8.2f} "
              f"{r['load_mesh_ms']:8.2f} {r['trimesh_ms']:8.2f} "
              f"{r['trimesh_ms'] / r['frame_ms']:6.1f}")
    m = bench_mhv(args.pitch, args.frames)
    print(f"build_mhv: {m['frames']} source frames (~50k faces), tau={m['tau']}: "
          f"{m['mhv_ms']:.1f} ms per source frame, {m['voxels']} voxels, "
          f"non_interval={m['non_interval']}")
    print(f"frame_roots: {m['roots_ms']:.1f} ms/frame at {1e3 * args.pitch:g} mm, "
          f"{m['coarse_ms']:.1f} ms/frame at {2e3 * args.pitch:g} mm "
          f"(max deviation {m['coarse_dev_mm']:.2f} mm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
