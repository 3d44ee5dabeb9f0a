"""The interactive 4D viewer of a finished run: a self-contained folder for any browser.

`build_viewer` writes into ``RUN/viewer/`` (or `out`):

- ``index.html``, ``viewer.js``, ``viewer.css``: the player (no build step, no network);
- ``three/``: three.js, vendored from npm (version `THREE_VERSION`, its licence beside it);
- ``scene-000.glb``, ...: every actor's edited mesh per timeline frame (`render.gltf`), in
  pieces of `chunk_frames` frames, meshopt-compressed, without normals (computed in the page);
- ``viewer.json``: frames, source frames, edit transforms, eyes and gazes, key segments with
  their solution groups (x, y, phi; sampled evenly down to `max_points`), the poses on equally
  good chains (result.json ``choice.family``), chosen poses and the ground truth when
  ``ground_truth.json`` lies beside the script, and ``mhvcsp explain`` of those two poses (its
  verdicts, reasons and nearest solution, and the command that prints it).

Browsers load JavaScript modules only over HTTP, so open it with `serve` (``mhvcsp view RUN
--serve``) or any static server. ``index.html?frame=N&camera=orbit|A|B&naive=1&key=NAME&pose=I``
opens a given state (`pose` is a row of ``solutions/NAME.csv``, shown as a ghost of B, with the
``mhvcsp explain`` command of that pose; ``family=0`` hides the equally good poses, ``why=1``
opens the explanations).
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Callable

import numpy as np

from mhvcsp.errors import InputNotFoundError, OutputError

__all__ = ["THREE_VERSION", "ASSETS", "build_viewer", "viewer_data", "serve", "view", "write_run_glb"]

THREE_VERSION = "0.187.0"
ASSETS = Path(__file__).with_name("viewer")
_FILES = ("index.html", "viewer.js", "viewer.css")


def _read_solutions(path: Path) -> np.ndarray:
    """Columns x, y, phi of a solution CSV, ``(n, 3)`` float (metres, metres, degrees), exact."""
    from mhvcsp.search.result import read_solution_columns

    return read_solution_columns(path, ("x", "y", "phi"))


def _points(poses: np.ndarray, rows: np.ndarray, max_points: int) -> dict:
    """The poses of CSV `rows`, every k-th kept so at most `max_points` remain, rounded for
    drawing (0.01 mm, 0.0001 degree); ``index`` the CSV rows kept."""
    n = len(rows)
    step = max(1, math.ceil(n / max_points)) if max_points > 0 else max(1, n)
    keep = np.asarray(rows, dtype=np.int64)[::step]
    arr = poses[keep].reshape(-1, 3)
    return {"count": n, "step": step, "index": keep.tolist(), "x": np.round(arr[:, 0], 5).tolist(),
            "y": np.round(arr[:, 1], 5).tolist(), "phi": np.round(arr[:, 2], 4).tolist()}


def _pose(entry) -> dict | None:
    if not isinstance(entry, dict) or not all(k in entry for k in ("x", "y", "phi")):
        return None
    return {k: float(entry[k]) for k in ("x", "y", "phi")}


def _explained(row) -> dict:
    """A `mhvcsp.explain.RunPose` for the page (without the timings, so the file is the same
    on every build)."""
    e = None
    if row.explanation is not None:
        e = row.explanation.to_dict()
        e.pop("seconds", None)
    p = row.pose
    return {"what": row.what, "pose": {"x": p.x, "y": p.y, "phi": p.phi}, "command": row.pose_command,
            "same_as": row.command, "explanation": e,
            "text": None if row.explanation is None else str(row.explanation)}


def viewer_data(scene, *, max_points: int = 20000, explanations: bool | dict = True) -> dict:
    """What the page needs beside the meshes (see the module docstring); `scene` a `RunScene`.

    `explanations`: compute ``mhvcsp explain`` of the chosen pose and the truth per key segment
    (`mhvcsp.explain.explain_run`, from the run's cache), or take them when given as what that
    returns; False gives only the commands.
    """
    from mhvcsp.explain import POSE_PLACEHOLDER, explain_command, explain_run

    run = scene.run
    n = run.n_frames
    eye, gaze = {}, {}
    for a in run.actors:
        head = scene.actors[a].head
        src = run.source[a]
        eye[a] = np.round(np.asarray(head.eye, dtype=float)[src], 5).tolist()
        gaze[a] = np.round(np.asarray(head.gaze, dtype=float)[src], 5).tolist()
    why = explanations if isinstance(explanations, dict) else explain_run(run.folder, compute=bool(explanations))
    choice = run.result.get("choice") or {}
    families = {f.get("name"): f for f in choice.get("family") or [] if isinstance(f, dict)}
    keys = []
    for i, k in enumerate(run.result.get("key", []) or []):
        name = k.get("name", f"key{i}")
        frames = (k.get("frames") or {}).get("timeline")
        if not frames:
            continue
        # the choice's family and chosen index are rows of the refined group when refined
        csv_path = run.folder / "solutions" / f"{name}{'.refined' if k.get('refined') else ''}.csv"
        sols = family = grid = None
        group = None if k.get("refined") else getattr(scene, "groups", {}).get(name)
        if group is not None or csv_path.is_file():
            poses = (_read_solutions(csv_path) if group is None else
                     np.column_stack([np.asarray(getattr(group, c), float) for c in ("x", "y", "phi")]))
            sols = _points(poses, np.arange(len(poses)), max_points)
            # the exact coordinates on the grid, for the explain command of a picked pose
            grid = {c: np.unique(poses[:, j]).tolist() for j, c in enumerate(("x", "y", "phi"))}
            f = families.get(name)
            if f is not None:
                rows = np.asarray(f.get("rows") or [], dtype=np.int64)
                family = {**_points(poses, rows[(rows >= 0) & (rows < len(poses))], max_points),
                          "margin": f.get("margin")}
        rows = why.get(name, [])
        keys.append({"name": name, "start": int(frames[0]), "stop": int(frames[1]),
                     "between": list(k.get("between") or ("A", "B")),
                     "chosen": _pose(k.get("chosen")),
                     "chosen_index": (k.get("chosen") or {}).get("index"),
                     "truth": next(({"x": r.pose.x, "y": r.pose.y, "phi": r.pose.phi}
                                    for r in rows if r.what == "ground truth"), None),
                     "solutions": sols, "family": family, "grid": grid,
                     "explain": {"command": explain_command(run.script, name, pose=POSE_PLACEHOLDER,
                                                            run=run.folder),
                                 "poses": [_explained(r) for r in rows]}})
    box = scene.bounds(range(n))
    fps = float(getattr(scene.script, "fps", 25.0) or 25.0) if scene.script is not None else 25.0
    eg = choice.get("equally_good")
    return {
        "format": 2, "three": THREE_VERSION, "fps": fps, "frames": n, "actors": list(run.actors),
        "source": {a: run.source[a].tolist() for a in run.actors},
        "transform": {a: [np.round(m, 9).reshape(-1).tolist() for m in run.transform[a]] for a in run.actors},
        "eye": eye, "gaze": gaze, "keys": keys,
        "equally_good": {k: v for k, v in eg.items() if k != "margins"} if isinstance(eg, dict) else None,
        "box": np.round(box, 4).tolist(),
        "anchor": run.result.get("anchor", "A"),
    }


def build_viewer(folder, out=None, *, scene=None, compress: bool | None = None,
                 max_points: int = 20000, chunk_frames: int = 16, explanations: bool | dict = True,
                 progress: Callable[[str, int, int], None] | None = None) -> Path:
    """Write the viewer of the run in `folder` into `out` (default ``folder/viewer``), atomically.

    Returns the folder. `compress` as in `render.gltf.write_glb`; the scene is written in
    pieces of `chunk_frames` timeline frames (``scene-000.glb``, ...; the page loads the one
    of the requested frame first and draws it before the others arrive). `explanations` as in
    `viewer_data`.
    """
    from mhvcsp.io import atomic_output_dir, write_json

    from .gltf import write_glb
    from .run import RunScene, load_run

    if int(chunk_frames) < 1:
        raise ValueError(f"chunk_frames must be at least 1, got {chunk_frames}")
    for name in _FILES:
        if not (ASSETS / name).is_file():
            raise InputNotFoundError(f"viewer asset {ASSETS / name} is missing; reinstall mhvcsp")
    run = load_run(folder)
    scene = scene or RunScene(run)
    target = Path(out) if out is not None else run.folder / "viewer"
    with atomic_output_dir(target) as tmp:
        tmp.chmod(0o755)  # mkdtemp's 0700 would hide it from a server run by another user
        for name in _FILES:
            shutil.copy2(ASSETS / name, tmp / name)
        shutil.copytree(ASSETS / "three", tmp / "three")
        data = viewer_data(scene, max_points=max_points, explanations=explanations)
        n = run.n_frames
        chunks, total = [], {"bytes": 0, "meshes": 0, "triangles": 0, "nodes": 0}
        for c, start in enumerate(range(0, n, chunk_frames)):
            sel = range(start, min(n, start + chunk_frames))
            name = f"scene-{c:03d}.glb"
            if progress:
                progress("glTF pieces", c, math.ceil(n / chunk_frames))
            stats = write_glb(scene, tmp / name, frames=sel, compress=compress, normals=False, fps=data["fps"])
            chunks.append({"file": name, "start": sel.start, "stop": sel.stop, "bytes": stats["bytes"]})
            for k in total:
                total[k] += stats[k]
            compressed = stats["compressed"]
        data["glb"] = {"chunks": chunks, "compressed": compressed, **total}
        write_json(tmp / "viewer.json", data, indent=None)
    return Path(target).absolute()


def serve(folder, *, host: str = "127.0.0.1", port: int = 0, on_report: Callable[[dict], None] | None = None):
    """A threaded HTTP server for `folder` only, on `host`; returns (server, url of index.html).

    Call ``server.serve_forever()`` (or run it on a thread) and ``server.shutdown()``. A page
    opened with ``?report=1`` requests ``__report?state=..&ms=..&errors=..`` when it has drawn
    its first frame or failed; `on_report` receives those fields.
    """
    import functools
    import http.server
    import urllib.parse

    folder = Path(folder).absolute()
    if not (folder / "index.html").is_file():
        raise InputNotFoundError(f"{folder} holds no index.html; build it with 'mhvcsp view RUN'")

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def do_GET(self):
            url = urllib.parse.urlsplit(self.path)
            if url.path == "/__report":
                fields = {k: v[0] for k, v in urllib.parse.parse_qs(url.query, keep_blank_values=True).items()}
                if on_report is not None:
                    on_report(fields)
                self.send_response(204)
                self.end_headers()
                return
            super().do_GET()

    handler = functools.partial(Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer((host, int(port)), handler)
    h, p = server.server_address[:2]
    return server, f"http://{h}:{p}/index.html"


def write_run_glb(folder, path=None, *, compress: bool = False) -> Path:
    """The edited scene of the run in `folder` as ``folder/scene.glb`` (or `path`), for Blender
    and other tools: with normals, and by default without meshopt coding (not every importer
    reads it). Written beside and renamed, so a failure leaves no partial file."""
    import os

    from .gltf import write_glb
    from .run import RunScene, load_run

    run = load_run(folder)
    scene = RunScene(run)
    path = Path(path) if path is not None else run.folder / "scene.glb"
    tmp = path.with_name(f".{path.name}.partial")
    try:
        fps = float(getattr(scene.script, "fps", 25.0) or 25.0)
        write_glb(scene, tmp, compress=compress, normals=True, fps=fps)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path.absolute()


def view(run, *, out=None, serve_it: bool = False, port: int = 8000, explanations: bool = True,
         progress: Callable[[str, int, int], None] | None = None,
         on_stop: Callable[[], None] = lambda: None) -> int:
    """``mhvcsp view``: build the viewer of the run folder `run` (or take `run` as a built viewer
    folder) and, with `serve_it`, serve it on 127.0.0.1 until interrupted (Ctrl-C: `on_stop`
    is called, then 0 returned)."""
    run = Path(run)
    built = (run / "index.html").is_file() and (run / "viewer.json").is_file() and not (run / "timeline.json").exists()
    if built and out is None:
        folder = run.absolute()
    else:
        folder = build_viewer(run, out, explanations=explanations, progress=progress)
        print(f"viewer written to {folder}")
    if not serve_it:
        print(f"open it over HTTP: mhvcsp view {folder} --serve (browsers do not load modules from file://)")
        return 0
    def show(fields: dict) -> None:
        if fields.get("errors"):
            print(f"page error: {fields['errors']}", flush=True)

    try:
        server, url = serve(folder, port=port, on_report=show)
    except OSError as exc:
        raise OutputError(f"cannot serve on 127.0.0.1:{port} ({exc.strerror}); give another --port, "
                          "or --port 0 for any free one") from None
    print(f"serving {folder} at {url} (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        on_stop()   # the stop is handled here (mhvcsp.parallel.stop_on_signals)
    finally:
        server.server_close()
    return 0
