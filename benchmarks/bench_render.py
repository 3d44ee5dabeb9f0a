"""Rendering speed: frames per second of a two-actor sequence loaded from PLY files.

    .venv/bin/python benchmarks/bench_render.py [--frames 40] [--faces 50000] [--size 640x480]

Writes two actors of `--faces` triangles per frame (a different mesh every frame, with vertex
colours, binary PLY) into a temporary folder, then measures in the same run:

* static: the same two meshes rendered again and again (no upload), the baseline;
* sequence: per frame, load both PLY files from disk, upload them and render (the real job);
* sequence+depth-exr: the same, also writing colour PNG and depth EXR.

It prints milliseconds per frame, frames per second and the ratio sequence/static.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def actor_frames(out: Path, name: str, n: int, faces: int, offset: float, seed: int) -> list[Path]:
    """Write `n` deformed, vertex-coloured ellipsoid 'actors' of about `faces` triangles."""
    import trimesh

    rng = np.random.default_rng(seed)
    k = int(np.sqrt(faces / 4)) + 1
    base = trimesh.creation.uv_sphere(radius=1.0, count=[k, k])
    paths = []
    for i in range(n):
        v = base.vertices * [0.25, 0.18, 0.85]
        phase = 2 * np.pi * i / max(n, 1)
        v = v + 0.03 * np.sin(6 * v[:, [2, 0, 1]] + phase) + [offset, 0.0, 0.9]
        perm = rng.permutation(len(base.faces))  # frame-wise unstructured: face order changes
        colors = np.clip(128 + 100 * np.sin(3 * v + phase), 0, 255).astype(np.uint8)
        m = trimesh.Trimesh(v, base.faces[perm], vertex_colors=colors, process=False)
        p = out / f"{name}_{i:04d}.ply"
        m.export(p, encoding="binary")
        paths.append(p)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--faces", type=int, default=50000)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    w, h = (int(x) for x in args.size.split("x"))

    import trimesh
    from render.camera import Camera
    from render.images import write_image
    from render.scene import Renderer, SceneItem

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        pa = actor_frames(tmp, "A", args.frames, args.faces, 0.0, 0)
        pb = actor_frames(tmp, "B", args.frames, args.faces, 0.9, 1)
        first = trimesh.load(pa[0], process=False)
        print(f"data: 2 actors x {args.frames} frames x {len(first.faces)} triangles "
              f"({os.path.getsize(pa[0]) / 1e6:.1f} MB per PLY), written in {time.perf_counter() - t0:.1f} s")
        cam = Camera((3.0, -3.5, 2.0), (0.45, 0.0, 0.9), yfov=40)
        with Renderer(w, h) as r:
            a0, b0 = trimesh.load(pa[0], process=False), trimesh.load(pb[0], process=False)
            r.set_frame([SceneItem("A", a0), SceneItem("B", b0)])
            r.render(cam)
            t = time.perf_counter()
            for _ in range(args.frames):
                r.render(cam)
            static = (time.perf_counter() - t) / args.frames

            parts = {"load": 0.0, "upload": 0.0, "render": 0.0}
            t = time.perf_counter()
            for i in range(args.frames):
                t1 = time.perf_counter()
                a, b = trimesh.load(pa[i], process=False), trimesh.load(pb[i], process=False)
                t2 = time.perf_counter()
                r.set_frame([SceneItem("A", a), SceneItem("B", b)])
                t3 = time.perf_counter()
                r.render(cam)
                t4 = time.perf_counter()
                parts["load"] += t2 - t1
                parts["upload"] += t3 - t2
                parts["render"] += t4 - t3
            seq = (time.perf_counter() - t) / args.frames

            t = time.perf_counter()
            for i in range(args.frames):
                a, b = trimesh.load(pa[i], process=False), trimesh.load(pb[i], process=False)
                r.set_frame([SceneItem("A", a), SceneItem("B", b)])
                v = r.render(cam)
                write_image(tmp / f"f_{i:04d}.png", v.color, metadata={"frame": i})
                write_image(tmp / f"f_{i:04d}.exr", v.color, depth=v.depth, metadata={"frame": i})
            seq_io = (time.perf_counter() - t) / args.frames

        import pyrender

        from render.scene import _primitive_mesh

        conv = {"pyrender.Mesh.from_trimesh": 0.0, "render.scene (own normals)": 0.0}
        for i in range(args.frames):
            fresh, fresh2 = trimesh.load(pa[i], process=False), trimesh.load(pa[i], process=False)
            t1 = time.perf_counter()
            pyrender.Mesh.from_trimesh(fresh, smooth=True)  # fresh meshes: no cached normals
            t2 = time.perf_counter()
            _primitive_mesh(fresh2, None)
            conv["pyrender.Mesh.from_trimesh"] += t2 - t1
            conv["render.scene (own normals)"] += time.perf_counter() - t2

    print(f"size {w}x{h}")
    print(f"static scene (baseline)     {static * 1e3:7.1f} ms/frame  {1 / static:6.1f} fps")
    print(f"sequence load+upload+render {seq * 1e3:7.1f} ms/frame  {1 / seq:6.1f} fps  "
          f"ratio {seq / static:.2f}x static")
    print("   per stage: " + ", ".join(f"{k} {v / args.frames * 1e3:.1f} ms" for k, v in parts.items())
          + " (render includes the upload to the GPU context)")
    print(f"sequence + PNG + EXR        {seq_io * 1e3:7.1f} ms/frame  {1 / seq_io:6.1f} fps")
    print("mesh conversion per actor-frame: " + ", ".join(
        f"{k} {v / args.frames * 1e3:.1f} ms" for k, v in conv.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
