"""Benchmark of the inputs layer: listing, lazy loading, caching, script validation.

Writes a capture of `--frames` frames of a closed ~50k-triangle mesh with vertex colours
(millimetres, y up, binary PLY) to a temporary folder, then prints:

- the cost of listing the frames (pattern and folder) and of `load_script` + `load_actor`
  (which must not open any mesh);
- milliseconds per cold frame through `MeshSequence` against ``trimesh.load`` of the same
  files in the same run, with and without ``force="mesh"`` (the ratio to the bare load is the
  overhead of validation and conversion), and per cache hit (a copy);
- the memory the cache holds after touching every frame (bounded by `--cache`);
- cold-load milliseconds per file format.

    .venv/bin/python benchmarks/bench_inputs.py [--frames 60] [--faces 50000] [--cache 16]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh


def _mesh(faces: int) -> trimesh.Trimesh:
    sub = max(1, int(round(np.log(faces / 20) / np.log(4))))
    mesh = trimesh.creation.icosphere(subdivisions=sub)
    mesh.vertices *= np.array([250.0, 850.0, 150.0])   # mm, y up: a person-sized ellipsoid
    mesh.vertices += np.array([0.0, 850.0, 0.0])
    rng = np.random.default_rng(0)
    mesh.visual.vertex_colors = rng.integers(0, 255, (len(mesh.vertices), 4), dtype=np.uint8)
    return mesh


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None) -> None:
    from mhvcsp.inputs.script import load_script
    from mhvcsp.inputs.actors import load_actor
    from mhvcsp.inputs.sequence import MeshSequence, frame_files

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--faces", type=int, default=50_000)
    ap.add_argument("--cache", type=int, default=16)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        mesh = _mesh(args.faces)
        for actor in "AB":
            (root / actor).mkdir()
            for k in range(args.frames):
                mesh.export(root / actor / f"body_{k:04d}.ply")
        (root / "edit.toml").write_text(
            'units = "mm"\nup = "y"\n[actors.A]\nframes = "A/body_{frame:04d}.ply"\n'
            '[actors.B]\nframes = "B"\n[[key]]\nA = [0, 10]\nB = [0, 12]\ntype = "end&end"\n')
        print(f"capture: 2 actors x {args.frames} frames x {len(mesh.faces)} triangles "
              f"(binary PLY, mm, y up)")

        pattern = str(root / "A/body_{frame:04d}.ply")
        t_pat = _best(lambda: frame_files(pattern), 5)
        t_dir = _best(lambda: frame_files(root / "A"), 5)
        print(f"list frames: pattern {t_pat * 1e3:.2f} ms, folder {t_dir * 1e3:.2f} ms "
              f"({args.frames} files)")

        def setup():
            s = load_script(root / "edit.toml")
            return load_actor(s, "A"), load_actor(s, "B")

        t_setup = _best(setup, 3)
        a, _ = setup()
        print(f"load_script + 2 x load_actor: {t_setup * 1e3:.2f} ms, meshes opened: "
              f"{a.parts['body'].loads}")

        files = frame_files(pattern)
        n = min(args.frames, 20)
        t = time.perf_counter()
        for f in files[:n]:
            trimesh.load(f, force="mesh", process=False)
        forced = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for f in files[:n]:
            trimesh.load(f, process=False)
        bare = (time.perf_counter() - t) / n
        seq = MeshSequence.from_source(pattern, units="mm", up="y", cache_size=args.cache)
        t = time.perf_counter()
        for k in range(n):
            seq[k]
        cold = (time.perf_counter() - t) / n
        t_hit = _best(lambda: seq[n - 1], 10)
        print(f"per frame: trimesh.load(force='mesh') {forced * 1e3:.1f} ms, bare "
              f"trimesh.load {bare * 1e3:.1f} ms, MeshSequence cold {cold * 1e3:.1f} ms "
              f"(x{cold / bare:.2f} of bare, x{cold / forced:.2f} of forced), cache hit "
              f"{t_hit * 1e3:.2f} ms")

        for k in range(args.frames):
            seq[k]
        held = sum(m.vertices.nbytes + m.faces.nbytes for m in seq._cache.values())
        one = mesh.vertices.nbytes + mesh.faces.nbytes
        print(f"cache after touching {args.frames} frames: {len(seq.cached)} meshes, "
              f"{held / 2**20:.1f} MiB of arrays (all frames would be "
              f"{one * args.frames / 2**20:.1f} MiB)")

        for ext in ("ply", "obj", "stl", "off", "glb"):
            path = root / f"f.{ext}"
            mesh.export(path)
            s = MeshSequence([path], units="mm", up="y", cache_size=1)
            t = time.perf_counter()
            s[0]
            print(f"  cold load {ext}: {(time.perf_counter() - t) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
