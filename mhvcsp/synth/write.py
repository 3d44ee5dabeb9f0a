"""The synthetic capture on disk (command ``mhvcsp synth``; files listed in `mhvcsp.synth`)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import ScriptError
from ..io import atomic_output_dir, write_json
from ..parallel import forked_pool, inherited
from .capture import frame_meshes, head_track
from .choreography import Choreography, make_choreography
from .design import (PATH_LINES, PLANS, SIZES, actor_script_lines, key_script_lines,
                     script_header_lines)
from .humanoid import PARTS
from .truth import ground_truth, segment_voxels

__all__ = ["write_ply", "edit_toml", "write_synthetic"]


def write_ply(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray,
              colours: np.ndarray) -> None:
    """Binary little-endian PLY: float32 x, y, z, uint8 red, green, blue; uchar/int faces."""
    v = np.zeros(len(verts), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    v["p"], v["c"] = verts, colours
    f = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    f["n"], f["i"] = 3, faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment mhvcsp synthetic capture\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def _write_frame(choreo: Choreography, actor: str, frame: int,
                 folder: str) -> tuple[str, int, dict]:
    meshes = frame_meshes(choreo, actor, frame)
    counts = {}
    for p, (v, f, c) in meshes.items():
        write_ply(Path(folder) / actor / f"{p}_{frame:04d}.ply", v, f, c)
        counts[p] = len(f)
    return actor, frame, counts


def _voxel_job(choreo: Choreography, actor: str, seg: int):
    return (actor, seg), segment_voxels(choreo, actor, seg)


def _run_inherited(job):
    """A job ``(fn, args)`` in a worker of `forked_pool`: ``fn(choreography, *args)``."""
    fn, args = job
    return fn(inherited(), *args)


def edit_toml(choreo: Choreography) -> str:
    """The edit script of the data set (FORMATS.md), key ranges in each capture's frames."""
    lines = script_header_lines(
        "# synthetic two-actor capture written by `mhvcsp synth` "
        f"(size {choreo.size!r}, seed {choreo.seed}); ground truth in ground_truth.json")
    for a in "AB":
        lines += actor_script_lines(a)
    for i, s in enumerate(choreo.segments):
        if s.kind == "key":
            lines += key_script_lines(s.name, s.design, {a: choreo.capture_range(a, i)
                                                         for a in "AB"}, between=False)
    return "\n".join(lines + PATH_LINES)



def write_synthetic(out: str | os.PathLike, *, size: str = "demo", seed: int = 0,
                    actors: int = 2, progress=True, workers: int | None = None) -> Path:
    """Write the synthetic capture, its edit script and ground truth into folder `out`.

    `progress`: show it (`mhvcsp.progress.Reporter`), or the reporter to show it on.

    `actors` is 2 (the sword fight) or 3 (`mhvcsp.synth.group`: a key per pair, the third
    actor watching). The folder is written atomically (`mhvcsp.io.atomic_output_dir`); the
    same `size`, `seed` and `actors` always give the same bytes. `workers` processes build the
    frames (default: the CPU count, at most 4; 1 = in this process). Returns the folder
    (absolute path).
    """
    if size not in PLANS:
        raise ScriptError(f"--size {size!r} is not known; use one of {list(SIZES)}")
    if isinstance(actors, bool) or actors not in (2, 3):
        raise ScriptError(f"--actors {actors!r} is not supported; use 2 or 3")
    if actors == 3:
        from .group import group_edit_toml, group_truth, make_group_choreography

        choreo = make_group_choreography(size, seed)
        script_of, truth_of = group_edit_toml, group_truth
    else:
        choreo = make_choreography(size, seed)
        script_of, truth_of = edit_toml, ground_truth
    names = tuple(choreo.builds)
    jobs = [(_write_frame, (a, f, None)) for a in names for f in range(choreo.n_frames(a))]
    vjobs = [(_voxel_job, (a, i)) for i, s in enumerate(choreo.segments) if s.kind == "key"
             for a in (names if actors == 2 else s.between)]
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    with atomic_output_dir(out) as tmp:
        for a in names:
            (tmp / a).mkdir()
        jobs = [(fn, (a, f, str(tmp))) for fn, (a, f, _) in jobs]
        voxels, counts = {}, {}
        total = len(jobs) + len(vjobs)
        done = 0

        from ..progress import Reporter

        shown = progress if isinstance(progress, Reporter) else Reporter(bool(progress))
        stage = f"synth {size}: frames and key volumes"
        shown(stage, 0, total)

        def report():
            shown(stage, done, total)

        if workers == 1:
            for r in (fn(choreo, *args) for fn, args in vjobs + jobs):
                _collect(r, voxels, counts)
                done += 1
                report()
        else:
            with forked_pool(workers, choreo) as pool:
                for r in pool.map(_run_inherited, vjobs + jobs, chunksize=4):
                    _collect(r, voxels, counts)
                    done += 1
                    report()
        if shown is not progress:
            shown.close()
        for a in names:
            eye, gaze = head_track(choreo, a)
            with open(tmp / a / "head.csv", "w", encoding="ascii") as fh:
                fh.write("frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n")
                for f in range(len(eye)):
                    fh.write(f"{f},{eye[f, 0]:.3f},{eye[f, 1]:.3f},{eye[f, 2]:.3f},"
                             f"{gaze[f, 0]:.6f},{gaze[f, 1]:.6f},{gaze[f, 2]:.6f}\n")
        truth = truth_of(choreo, voxels=voxels)
        truth["triangles"] = {a: {p: [counts[(a, f)][p] for f in range(choreo.n_frames(a))]
                                  for p in PARTS} for a in names}
        (tmp / "edit.toml").write_text(script_of(choreo), encoding="utf-8")
        write_json(tmp / "ground_truth.json", truth)
    return Path(out).expanduser().absolute()


def _collect(result, voxels, counts):
    if len(result) == 2:
        voxels[result[0]] = result[1]
    else:
        actor, frame, c = result
        counts[(actor, frame)] = c
