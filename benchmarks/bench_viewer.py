"""Size and load time of the browser viewer of a finished run (default: the demo's).

    .venv/bin/python benchmarks/bench_viewer.py [RUN] [--repeat 3]

Builds the viewer of RUN (default ``demo-out/run``; run ``mhvcsp demo`` first) into a
temporary folder and prints, measured in the same run:

* the folder's size and its parts (scene.glb, viewer.json, three.js), beside the same scene's
  glb without meshopt coding and the raw size (float32 positions and normals, 8-bit colours,
  32-bit indices: what an unquantised, uncompressed glb would hold);
* the time from navigation to the first frame drawn (the page's own ``performance.now()``
  after ``gl.finish()``) in headless chromium with SwiftShader, 640x480, median of `--repeat`
  fresh browser processes, and the wall time until the page reported.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", default="demo-out/run")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)

    from browser_helpers import CHROMIUM, Browser
    from render.gltf import write_glb
    from render.run import RunScene, load_run
    from render.viewer import build_viewer

    scene = RunScene(load_run(args.run))
    with tempfile.TemporaryDirectory(prefix="bench-viewer-") as tmp:
        t0 = time.perf_counter()
        folder = build_viewer(args.run, Path(tmp) / "viewer", scene=scene)
        build_s = time.perf_counter() - t0
        data = json.loads((folder / "viewer.json").read_text())
        plain = write_glb(scene, Path(tmp) / "plain.glb", compress=False, normals=False)
        glb = data["glb"]
        verts = 0
        for chunk in glb["chunks"]:
            head = (folder / chunk["file"]).read_bytes()
            gl = json.loads(head[20:20 + int.from_bytes(head[12:16], "little")])
            for m in gl["meshes"]:
                verts += gl["accessors"][m["primitives"][0]["attributes"]["POSITION"]]["count"]
        raw = verts * (12 + 12 + 4) + glb["triangles"] * 12
        mb = 1e6
        print(f"run {Path(args.run).absolute()}: {data['frames']} timeline frames, {glb['meshes']} meshes, "
              f"{glb['triangles']} triangles, {verts} vertices")
        print(f"viewer folder       {_size(folder) / mb:8.1f} MB  (built in {build_s:.1f} s)")
        sizes = [c["bytes"] / mb for c in glb["chunks"]]
        print(f"  scene-*.glb       {sum(sizes):8.1f} MB  in {len(sizes)} pieces of {min(sizes):.1f}-{max(sizes):.1f} MB "
              f"(meshopt {'on' if glb['compressed'] else 'OFF: meshoptimizer not installed'})")
        print(f"  viewer.json       {(folder / 'viewer.json').stat().st_size / mb:8.1f} MB")
        print(f"  three/            {_size(folder / 'three') / mb:8.1f} MB")
        print(f"quantised, no meshopt {plain['bytes'] / mb:6.1f} MB")
        print(f"raw (float32, no quantisation) {raw / mb:6.1f} MB")
        if CHROMIUM is None:
            print("chromium is not installed: no load time")
            return 0
        page = Browser(folder)
        try:
            ms, wall = [], []
            for _ in range(args.repeat):
                r = page.first_report("frame=0")
                if r["state"] != "ready":
                    print(f"page failed: {r}")
                    return 1
                ms.append(float(r["ms"]))
                print(f"  load phases (ms after navigation): {r.get('phases')}")
                wall.append(r["wall_s"])
        finally:
            page.close()
        print(f"first frame drawn   {statistics.median(ms) / 1000:8.2f} s after navigation (median of "
              f"{len(ms)}: {', '.join(f'{m / 1000:.2f}' for m in ms)}); browser start to report "
              f"{statistics.median(wall):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
