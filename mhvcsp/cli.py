"""The command line: a thin layer of argparse subcommands over the Python API.

Each subcommand parses its options, calls one API function and turns a `MhvcspError` into one
sentence on stderr and a non-zero exit. This is the only engine module that reaches the
`render` package, and only lazily inside the commands that render.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Callable, Sequence

from .errors import Interrupted, MhvcspError

__all__ = ["main", "build_parser"]


class NotBuiltYet(MhvcspError, NotImplementedError):
    """A stage of the pipeline that this version does not have yet."""

    exit_code = 4


def _not_built(what: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        raise NotBuiltYet(f"'mhvcsp {what}' is not built yet in this version")

    return run


# ---------------------------------------------------------------------------------------
# subcommands: each `_cmd_X(args) -> int` calls the API and returns the exit status
# ---------------------------------------------------------------------------------------


def _cmd_synth(args: argparse.Namespace) -> int:
    from .synth import write_synthetic

    path = write_synthetic(args.out, size=args.size, seed=args.seed, actors=args.actors,
                           progress=_progress(args))
    print(f"synthetic capture written to {path} (edit script: {path / 'edit.toml'})")
    return 0


def _cmd_warm(args: argparse.Namespace) -> int:
    from .edit import compile_kernels
    from .io import write_bytecode

    done = compile_kernels(workers=args.workers)
    write_bytecode()
    print(f"numba kernels of the edit: {done['compiled']} compiled into numba's cache, "
          f"{done['loaded']} loaded from it")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .inputs.script import load_script
    from .inputs.actors import load_actor
    from .timeline import Timeline

    script = load_script(args.script)
    open_frames = bool(getattr(args, "open_frames", False))
    actors = {name: load_actor(script, name) for name in script.actors}
    timeline = Timeline.from_script(script)
    # every check first, so that nothing says "valid" before an error
    opened = {name: actor.check_frames(progress=None) if open_frames else 0
              for name, actor in actors.items()}
    print(f"{args.script}: valid edit script ({script.units}, {script.up} up, {script.fps:g} fps, "
          f"voxel {script.grid.voxel:g} m, steps {script.grid.step_xy:g} m / "
          f"{script.grid.step_deg:g} deg)")
    for name, actor in actors.items():
        head = "head track" if actor.has_head_track else "constant gaze"
        print(f"  actor {name}: {actor.n_frames} frames, parts {', '.join(actor.parts)}, {head}")
        if open_frames:
            print(f"    opened all {opened[name]} frame files: every mesh is readable")
    for key in script.keys:
        mode = f" ({key.mode})" if key.mode else ""
        parts = "/".join(p or "*" for p in key.parts)
        print(f"  key {key.name}: A {key.A[0]}..{key.A[1] - 1}, B {key.B[0]}..{key.B[1] - 1}, "
              f"{key.type}{mode}, parts {parts}, {len(key.forbid)} forbidden pair(s)"
              f"{', visibility' if key.visibility else ''}")
    print(f"  timeline: {timeline.n_frames} frames in {len(timeline.segments)} segments")
    return 0


def _progress(args: argparse.Namespace):
    """The command's progress (`mhvcsp.progress.Reporter`, silent with ``-q``), one for all
    its stages (their lines count time from the command's start); `_run` closes it."""
    if getattr(args, "reporter", None) is None:
        from .progress import Reporter

        args.reporter = Reporter(not args.quiet)
    return args.reporter


def _cmd_mhv(args: argparse.Namespace) -> int:
    from .mhvdump import write_key_mhvs

    out = write_key_mhvs(args.script, args.key, args.out, progress=_progress(args))
    print(f"MHVs and labelled surfaces of key segment {args.key!r} written to {out}")
    return 0
def _cmd_explain(args: argparse.Namespace) -> int:
    import json
    import time

    from .explain import PoseError, chosen_pose, explain, key_index, parse_pose, truth_pose
    from .plan import plan_edit

    t0 = time.perf_counter()
    given = [n for n in ("pose", "truth", "chosen") if getattr(args, n)]
    if len(given) != 1:
        raise PoseError("give exactly one of --pose X,Y,PHI, --truth or --chosen")
    pose = parse_pose(args.pose) if args.pose else None
    if args.chosen and not args.run_dir:
        raise PoseError("--chosen reads the chosen pose from an edit's result.json: give --run DIR")
    plan = plan_edit(args.script)
    key_index(plan, args.key)
    if not args.verbose:   # the edit and search report them; here they only distract
        import warnings

        from .volumes.mhv import NonIntervalWarning

        warnings.simplefilter("ignore", NonIntervalWarning)
    if args.truth:
        pose, source = truth_pose(plan, args.key), "ground truth"
    elif args.chosen:
        pose, source = chosen_pose(args.run_dir, args.key), "chosen"
    else:
        source = "given"
    cache = args.cache or (os.path.join(args.run_dir, "cache") if args.run_dir else None)
    result = explain(plan, args.key, pose, cache=cache, workers=args.workers, source=source,
                     reference=args.reference)
    total = time.perf_counter() - t0
    if args.json:
        out = result.to_dict()
        out["seconds"]["command"] = round(total, 6)
        print(json.dumps(out, indent=1))
    else:
        print(result)
    if args.verbose:
        s = result.seconds
        print(f"timing: {total:.3f} s in all; explain {sum(s.values()):.3f} s (" +
              ", ".join(f"{k} {v:.3f} s" for k, v in s.items()) + ")", file=sys.stderr)
    return 0


def _cmd_search(args: argparse.Namespace) -> int:
    from rich.console import Console

    from .searchrun import run_search

    results = run_search(args.script, args.key, args.out, workers=args.workers,
                         client=args.scheduler, progress=_progress(args),
                         console=Console(stderr=False))
    empty = [r.name for r in results if r.status == "empty"]
    print(f"search written to {os.path.abspath(args.out)} ({len(results)} key segment(s)"
          + (f", no solution for {', '.join(empty)}" if empty else "") + ")")
    return 3 if empty else 0


def _print_edit_summary(result) -> None:
    eg = result.choice.equally_good or {}
    margins = eg.get("margins") or [None] * len(result.searches)
    family = result.choice.family or [None] * len(result.searches)
    spread = eg.get("keys") or [None] * len(result.searches)
    for s, pose, m, fam, sp in zip(result.searches, result.choice.poses, margins, family, spread):
        deep = "" if m is None else f", margin {m:.2f} grid steps"
        among = "" if fam is None or len(fam) < 2 else (
            f" of {len(fam)} equally good poses" + ("" if sp is None else
                                                    f" (up to {sp['spread_mm']:.0f} mm and "
                                                    f"{sp['spread_deg']:.1f} deg from their centre)"))
        print(f"  {s.name}: {len(s.group)} solutions in {s.seconds:.2f} s; chosen x={pose[0]:.3f} "
              f"y={pose[1]:.3f} phi={pose[2]:.1f}{among}{deep}")
    if eg and eg.get("poses", eg["solutions"]) > len(result.searches):
        rule = (f"the one deepest inside the groups was chosen (margin {eg['margin']:.2f} grid "
                "steps)" if "margin" in eg else "the most central one was chosen")
        print(f"  equally good chains (within {eg['tie']:.2g} m^2 of the optimum) pass through "
              f"{eg.get('poses', '?')} poses and end at {eg['solutions']}, up to "
              f"{eg['spread_m'] * 1000:.0f} mm and {eg['spread_deg']:.1f} degrees from their "
              f"key's centre; {rule}; add a key segment or bounds to pin it down")
    ref = getattr(result, "refinement", None)
    if ref:
        print("  sub-grid refinement: " + (
            f"done ({sum(ref['fine_poses']):,} fine grid poses searched)" if ref["done"]
            else ref["reason"]))
    if getattr(result, "check", None) is not None:
        print(f"  interpenetration: {result.check.line()}")
    for c in getattr(result, "collisions", []):
        inc = c.objective.get("increase")
        done = "kept apart" if not c.remaining else "NOT collision-free"
        print(f"  {c.segment}: bodies overlapped at {len(c.frames)} frame(s); re-solved both paths "
              f"together, {done}" + (f" (path objective +{inc:.3g})" if inc is not None else ""))
        if getattr(c, "retimed", None):
            rt = c.retimed
            print(f"    re-timed {rt['actor']} there ([path] stretch): "
                  + ("waits, then hurries" if rt["slow_first"] else "hurries, then waits")
                  + f", by a factor of {rt['factor']:g} at most")
        for r in c.remaining:
            print(f"    warning: frame {r['frame']} still overlaps by {r['volume_m3'] * 1e6:.1f} cm^3: "
                  f"{r['suggestion']}")
    failed = [t for t in result.transitional if not t.path.success]
    for t in failed:
        print(f"  warning: path of {t.actor} in {t.segment.name} did not converge: {t.path.status}")


def _cmd_edit(args: argparse.Namespace) -> int:
    from .edit import run_edit
    from .inputs.script import load_script

    if not load_script(args.script, check_inputs=False).is_pair:
        return _cmd_scene_edit(args)

    result = run_edit(args.script, args.out, anchor=args.anchor, objective=args.objective,
                      workers=args.workers,
                      client=args.scheduler, meshes=args.meshes, usd=args.usd,
                      progress=_progress(args))
    if args.gltf:
        from render.viewer import write_run_glb

        print(f"glTF scene: {write_run_glb(args.out)}")
    print(f"edit written to {os.path.abspath(args.out)} ({result.plan.timeline.n_frames} frames, "
          f"{len(result.searches)} key segments, {result.timing.get('total', 0):.1f} s)")
    _print_edit_summary(result)
    return 0


def _cmd_scene_edit(args: argparse.Namespace) -> int:
    """`mhvcsp edit` of a script with three or more actors (`mhvcsp.scene`)."""
    from .scene import run_scene_edit

    result = run_scene_edit(args.script, args.out, workers=args.workers, client=args.scheduler,
                            meshes=args.meshes, usd=args.usd, progress=_progress(args))
    if args.gltf:
        from render.viewer import write_run_glb

        print(f"glTF scene: {write_run_glb(args.out)}")
    c = result.choice
    print(f"edit written to {os.path.abspath(args.out)} ({result.plan.timeline.n_frames} frames, "
          f"{len(result.searches)} key segments, {len(c.actors)} actors, anchor {c.anchor}, "
          f"{result.timing.get('total', 0):.1f} s)")
    for i, (s, spec, pose) in enumerate(zip(result.searches, result.plan.script.keys, c.poses)):
        dt = f" dt={result.shifts[i]['dt']:+d}" if result.shifts and i in result.shifts else ""
        print(f"  {s.name} ({spec.between[0]}-{spec.between[1]}): {len(s.group)} solutions in "
              f"{s.seconds:.2f} s; chosen x={pose[0]:.3f} y={pose[1]:.3f} phi={pose[2]:.1f}{dt}")
    ref = result.refinement
    if ref and ref["done"]:
        print(f"  sub-grid refinement: done ({sum(ref['fine_poses']):,} fine grid poses "
              f"searched); the chosen poses are the refined choice's")
    for a in c.actors:
        if a != c.anchor:
            print(f"  {a} placed through {c.parent[a]} by {len(c.placing[a])} key(s)")
    for rep in result.collisions:
        who = ", ".join(f"{x['actor']} {x['frames']['timeline'][0]}..{x['frames']['timeline'][1]}"
                        for x in rep["segments"])
        pairs = sorted({o["pair"] for o in rep["overlapping_before"]})
        print(f"  transitions {who}: pairs {', '.join(pairs)} overlapped at "
              f"{len(rep['overlapping_before'])} frame(s); re-solved together, " +
              ("kept apart" if rep["collision_free"] else
               f"{len(rep['remaining'])} still overlapping") +
              f" (path objective {rep['objective']['increase']:+.3g})")
    if result.check is not None:
        sm = result.check["summary"]
        print("  interpenetration: " + (
            f"no pair of actors overlaps in any of the {sm['frames']} timeline frames"
            if sm["collision_free"] else
            f"{sm['frames_overlapping']} of {sm['frames']} timeline frames overlap (worst "
            f"{sm['worst_m3'] * 1e6:.1f} cm^3, {sm['worst_pair']}, frame {sm['worst_frame']})"))
    metrics = result.result_json()["metrics"]
    if "truth" in metrics:
        rows = metrics["truth"]
        inside = sum(r["truth_in_group"] for r in rows)
        print(f"  ground truth: in {inside} of {len(rows)} solution groups; chosen poses within "
              f"{max(r['error_mm'] for r in rows):.1f} mm and "
              f"{max(r['error_deg'] for r in rows):.1f} deg of it")
        placed = metrics.get("placement_truth")
        if placed:
            print(f"  placed actors within {placed['worst_mm']:.1f} mm and "
                  f"{placed['worst_deg']:.1f} deg of their true placement at every key")
    for cyc in c.cycles:
        state = "consistent" if cyc["consistent"] else "INCONSISTENT"
        print(f"  cycle {'-'.join(cyc['cycle'])} closed by {cyc['name']}: {state}, "
              f"{cyc['distance_steps']:.2f} grid steps from the composition")
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from render.run import render_run

    files = render_run(args.dir, views=args.views.split(","), size=args.size, frames=args.frames,
                       progress=_progress(args))
    for view, paths in files.items():
        print(f"{view}: {len(paths)} file(s)" + (f" in {paths[0].parent}" if paths else ""))
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from render.viewer import view

    return view(args.dir, out=args.out, serve_it=args.serve, port=args.port,
                on_stop=getattr(args, 'handled', lambda: None), explanations=not args.no_explain,
                progress=_progress(args))


def _cmd_compare(args: argparse.Namespace) -> int:
    from render.compare import compare

    options = {k: getattr(args, k) for k in ("fail", "failpercent", "hardfail")
               if getattr(args, k) is not None}
    result = compare(args.actual, args.reference, name=os.path.basename(args.actual), **options)
    print(result.message)
    return 0 if result.passed else 1


def _demo_viewer_and_plots(run, viewer, scene, why, groups, claims, progress):
    """The demo's viewer and the report's group plots (`mhvcsp.report.report_plots`) that the
    renders' process has not claimed by then: (folder, plots)."""
    from render.viewer import build_viewer

    from .report import report_plots

    folder = build_viewer(run, viewer, scene=scene, explanations=why, progress=progress)
    return folder, report_plots(run, groups=groups, which=("group",), claim=claims.claim)


def _cmd_demo(args: argparse.Namespace) -> int:
    """Synthetic capture -> edit -> renders -> report, in ``--out``; data is reused."""
    import json
    import shutil
    import time

    from .edit import run_edit
    from .io import check_output_dir
    from .report import PLOTS, report_plots, write_report
    from .synth import write_synthetic

    out = check_output_dir(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = check_output_dir(args.data) if args.data else out / "data"
    if not (data / "edit.toml").exists() or not (data / "ground_truth.json").exists():
        if not args.quiet:
            print(f"building the synthetic two-actor capture in {data} (mhvcsp synth --size "
                  "demo) ...", file=sys.stderr)
        write_synthetic(data, size="demo", seed=0, progress=_progress(args))
    run = out / "run"
    # renders, figures and viewer read each frame once; they take the groups from memory, so
    # the solution CSVs are written only when kept
    result = run_edit(data / "edit.toml", run, workers=None, hold_frames=True,
                      solutions=args.keep_solutions, progress=_progress(args))
    from render.run import RunScene, load_run, render_run

    from .explain import explain_run
    from .parallel import Claims, beside

    n = result.plan.timeline.n_frames
    volumes = {p.name: {p.A.name: p.A.whole, p.B.name: p.B.whole} for p in result.problems}
    groups = {name: g for name, (g, _) in result.solution_groups().items()}
    scene = RunScene(load_run(run), actors=result.plan.actors, script=result.plan.script,
                     volumes=volumes, groups=groups)
    why = explain_run(run)    # once, for the viewer and the report; before the cache goes
    # the viewer and the report's group plots in a forked process (it inherits the frames held
    # in memory) while this one renders in its one OpenGL context, then draws the group plots
    # the other has not begun: both cores busy to the end
    claims = Claims(k["name"] for k in json.loads((run / "result.json").read_text())["key"])
    with beside(_demo_viewer_and_plots, (run, out / "viewer", scene, why, groups, claims),
                _progress(args)) as side:
        render_run(run, views=("figures", "sheet"), size=(480, 360), progress=_progress(args),
                   scene=scene)
        plots = report_plots(run, groups=groups, claim=claims.claim)   # and paths, frames
        viewer, theirs = side()
    report = write_report(run, out / "report.html", title="mhvcsp demo: a synthetic sword fight",
                          viewer="viewer", explanations=why, groups=groups,
                          plots={**plots, **theirs}, given=PLOTS)
    dropped = [] if args.keep_solutions else ["solutions"]
    if not args.keep_cache and (run / "cache").exists():
        shutil.rmtree(run / "cache")
        dropped.insert(0, "cache")
    summary = json.loads((run / "result.json").read_text())
    truth = summary["metrics"].get("truth", [])
    print(f"report: {report}")
    print(f"viewer: {viewer} (mhvcsp view {viewer} --serve)")
    print(f"edited {n} timeline frames, {len(result.searches)} key segments in "
          f"{time.perf_counter() - t0:.1f} s (search {result.timing.get('search', 0):.2f} s, "
          f"paths {result.timing.get('paths', 0):.2f} s)")
    sizes = ", ".join(f"{s.name} {len(s.group)}" for s in result.searches)
    print(f"solution groups: {sizes}")
    if dropped and not args.quiet:
        print(f"left out of {run}: " + " and ".join(
            {"cache": "the cache (--keep-cache keeps it for a faster rerun)",
             "solutions": "the solution groups' CSVs (--keep-solutions)"}[d] for d in dropped))
    if truth:
        worst_mm = max(t["error_mm"] for t in truth)
        worst_deg = max(t["error_deg"] for t in truth)
        inside = sum(t["truth_in_group"] for t in truth)
        print(f"against the ground truth: truth in {inside}/{len(truth)} groups; chosen placements "
              f"within {worst_mm:.0f} mm and {worst_deg:.0f} degrees")
    return 0
def _render_timer(n_frames: int = 40, size: tuple[int, int] = (640, 480)):
    """Seconds per frame to load, upload and render both actors of an edit at `size`."""

    def timer(script_path, result) -> float:
        import tempfile
        import time

        from render.camera import orbit
        from render.run import RunScene, load_run
        from render.scene import Renderer

        with tempfile.TemporaryDirectory() as tmp:
            result.write(tmp)
            scene = RunScene(load_run(tmp))
            frames = range(min(n_frames, scene.n_frames))
            box = scene.bounds(frames)
            centre = (box[0] + box[1]) / 2
            radius = float(np.linalg.norm(box[1][:2] - box[0][:2])) + 1.0
            cams = orbit(centre, radius=radius, height=float(box[1][2]) + 0.5, n=len(frames))
            with Renderer(*size, ground_center=centre[:2]) as r:
                r.set_frame(scene.items(frames[0]))
                r.render(cams[0])  # warm-up: shaders, first upload
                t0 = time.perf_counter()
                for cam, t in zip(cams, frames):
                    r.set_frame(scene.items(t))
                    r.render(cam)
                return (time.perf_counter() - t0) / len(frames)

    import numpy as np

    return timer


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import format_table, run_bench, write_json_figures

    if args.actors == 3:
        from .bench import format_scene_table, run_scene_bench

        if args.cold:
            print("mhvcsp bench: error: --cold is not yet available with --actors 3; run "
                  "without one of them", file=sys.stderr)
            return 2
        figures = run_scene_bench(size=args.size, out=args.out, workers=args.workers,
                                  progress=_progress(args))
        print(format_scene_table(figures))
        if args.json:
            write_json_figures(figures, args.json)
            print(f"figures written to {args.json}")
        return 0
    figures = run_bench(size=args.size, out=args.out, workers=args.workers,
                        render_timer=None if args.no_render else _render_timer(),
                        cold=args.cold, progress=_progress(args))
    print(format_table(figures))
    if args.json:
        write_json_figures(figures, args.json)
        print(f"figures written to {args.json}")
    return 0


# ---------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive whole number, e.g. 2")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number >= 0, e.g. 0.02")
    return value


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w <= 0 or h <= 0:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"size {text!r} is not WIDTHxHEIGHT, e.g. 640x480") from None
    return w, h


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mhvcsp",
        description="Spatiotemporal editing of separately captured 3D videos into one "
        "multi-party interaction scene (Shi, Nobuhara, Matsuyama 2013).",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="build the bundled synthetic capture, edit it, render, report")
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the synthetic capture, written once and reused (default: OUT/data; "
                   "about 240 MB)")
    p.add_argument("--keep-cache", action="store_true",
                   help="keep OUT/run/cache (MHVs and solution groups, about 140 MB): a rerun "
                   "then skips the MHVs and the search")
    p.add_argument("--keep-solutions", action="store_true",
                   help="keep OUT/run/solutions/*.csv (every solution of every key, about 150 MB)")
    p.set_defaults(run=lambda a: _cmd_demo(a))

    p = sub.add_parser("synth", help="write a synthetic separately-captured two-actor data set")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--size", choices=["demo", "paper"], default="demo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actors", type=int, choices=[2, 3], default=2,
                   help="2: the sword fight; 3: a key segment per pair, the third watching")
    p.set_defaults(run=lambda a: _cmd_synth(a))

    p = sub.add_parser("warm", help="compile the edit's numba kernels into numba's cache once "
                       "(what the first edit would otherwise do)")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="local processes (default: all cores)")
    p.set_defaults(run=lambda a: _cmd_warm(a))

    p = sub.add_parser("validate", help="check an edit script and its inputs without editing")
    p.add_argument("script", help="edit script (TOML)")
    p.add_argument("--open-frames", action="store_true",
                   help="also open every frame file and check it is a usable mesh")
    p.set_defaults(run=lambda a: _cmd_validate(a))

    p = sub.add_parser("mhv", help="write the MHVs and labelled surfaces of one key segment")
    p.add_argument("script", help="edit script (TOML)")
    p.add_argument("--key", required=True, help="name of the key segment")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(run=lambda a: _cmd_mhv(a))

    p = sub.add_parser("search", help="the placement search of the key segments only")
    p.add_argument("script", help="edit script (TOML)")
    p.add_argument("--key", action="append", help="only this key segment (repeatable)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=_positive_int, default=None, help="local processes (default: all cores)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port")
    p.set_defaults(run=lambda a: _cmd_search(a))

    p = sub.add_parser("explain", help="why a placement of B is (not) a solution of one key "
                       "segment, and the nearest solution")
    p.add_argument("script", help="edit script (TOML)")
    p.add_argument("--key", required=True, help="name of the key segment")
    p.add_argument("--pose", default=None, metavar="X,Y,PHI",
                   help="B's pose (metres, metres, degrees); write --pose=-1.2,0.5,90 when X "
                   "is negative")
    p.add_argument("--truth", action="store_true",
                   help="the pose of ground_truth.json beside the script (mhvcsp synth)")
    p.add_argument("--chosen", action="store_true",
                   help="the pose the edit in --run chose for the key segment")
    p.add_argument("--run", dest="run_dir", default=None, metavar="DIR",
                   help="an 'mhvcsp edit' output folder: its cache (MHVs, solution groups) is used")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="a cache folder to read and write instead")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="local processes when the group has to be searched")
    p.add_argument("--reference", action="store_true",
                   help="also show the slow reference evaluation of every constraint")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("-v", "--verbose", action="store_true", help="print the timing to stderr")
    p.set_defaults(run=lambda a: _cmd_explain(a))

    p = sub.add_parser("edit", help="one scripted editing run (METHOD.md sections 1-8)")
    p.add_argument("script", help="edit script (TOML)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=_positive_int, default=None, help="local processes (default: all cores)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port")
    p.add_argument("--anchor", choices=["A", "B"], default="A", help="the actor that stays put")
    p.add_argument("--objective", choices=["relative", "paper"], default="relative",
                   help="DP objective: eq. 16 invariant to the capture coordinates (default) or "
                   "as written in the paper")
    p.add_argument("--meshes", action="store_true", help="also write edited meshes (PLY)")
    p.add_argument("--usd", action="store_true", help="also write a USD stage (extra 'usd')")
    p.add_argument("--gltf", action="store_true", help="also write the edited scene as scene.glb")
    p.set_defaults(run=lambda a: _cmd_edit(a))

    p = sub.add_parser("view", help="the interactive 4D viewer of a finished run (a folder for the browser)")
    p.add_argument("dir", metavar="RUN", help="folder of a finished 'mhvcsp edit' run (or a viewer folder, to serve it)")
    p.add_argument("--out", default=None, help="viewer folder (default: RUN/viewer)")
    p.add_argument("--serve", action="store_true", help="serve it on 127.0.0.1 and print the address")
    p.add_argument("--port", type=int, default=8000, help="port for --serve (0: any free one)")
    p.add_argument("--no-explain", action="store_true",
                   help="leave out the explanations of the chosen pose and the truth (their commands stay); "
                   "they take a few seconds, reading the run's cache")
    p.set_defaults(run=lambda a: _cmd_view(a))

    p = sub.add_parser("render", help="headless renders of a finished run")
    p.add_argument("dir", help="folder of a finished 'mhvcsp edit' run")
    p.add_argument("--views", default="orbit,first-person,figures",
                   help="comma-separated: orbit, first-person, figures, sheet, video")
    p.add_argument("--size", type=_size, default=(640, 480), help="WIDTHxHEIGHT")
    p.add_argument("--frames", default=None, help="timeline frames a:b (end exclusive)")
    p.set_defaults(run=lambda a: _cmd_render(a))

    p = sub.add_parser("compare", help="compare two images with the three-threshold rule")
    p.add_argument("actual")
    p.add_argument("reference")
    p.add_argument("--fail", type=_non_negative, default=None, help="per-pixel failure threshold")
    p.add_argument("--failpercent", type=_non_negative, default=None, help="allowed failing pixels, %%")
    p.add_argument("--hardfail", type=_non_negative, default=None, help="hard maximum difference")
    p.set_defaults(run=lambda a: _cmd_compare(a))

    p = sub.add_parser("bench", help="the performance benchmark on the paper's workload")
    p.add_argument("--size", choices=["demo", "paper"], default="paper")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.add_argument("--out", default="bench-out", help="working folder (data is reused)")
    p.add_argument("--workers", type=_positive_int, default=None, help="local processes (default: all cores)")
    p.add_argument("--no-render", action="store_true", help="skip the render timing")
    p.add_argument("--cold", action="store_true",
                   help="also time the edit in a new process with an empty numba cache (a fresh "
                   "NUMBA_CACHE_DIR), as on the first run after installing; about a minute more")
    p.add_argument("--actors", type=int, choices=[2, 3], default=2,
                   help="3: the three-actor scene of `mhvcsp synth --actors 3` (no render)")
    p.set_defaults(run=lambda a: _cmd_bench(a))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from .parallel import stop_on_signals

    with stop_on_signals() as handled:   # Ctrl-C, SIGTERM, SIGHUP, from here on
        try:
            code = _main(argv, handled)
        except Interrupted as exc:   # before a command started: nothing to clean up
            handled()
            print(f"mhvcsp: {exc}", file=sys.stderr)
            code = 128 + exc.signum
    if argv is None:   # the command line's process: nothing is left to run after this
        _exit_now(code, wait=code <= 128)
    return code


def _exit_now(code: int, *, wait: bool = False) -> None:
    """End the process now that its command is done: its cleanup is done, and finalising the
    interpreter would take a while more for nothing (every object of the command freed one
    by one, native libraries' threads and destructors: some 0.2-0.6 s after a paper edit,
    seconds after a signal). `wait`: first end the threads that are not daemons, as the
    interpreter's own exit would (none are busy after a finished command); the `atexit`
    functions run (`multiprocessing`'s, `weakref.finalize`'s), the standard streams are
    flushed; files are closed by every writer before it returns."""
    import atexit
    import threading

    if wait:   # what the interpreter's own exit does first: idle thread pools woken and
        threading._shutdown()   # ended, then every thread that is not a daemon joined
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _main(argv: Sequence[str] | None, handled=lambda: None) -> int:
    from .parallel import keep_freed_memory

    parser = build_parser()
    args = parser.parse_args(argv)
    keep_freed_memory()
    import warnings

    def one_line(message, category, filename, lineno, file=None, line=None):
        print(f"mhvcsp {args.command}: warning: {message}", file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        if not args.debug:
            warnings.showwarning = one_line
        return _run(args, handled)


def _run(args: argparse.Namespace, handled=lambda: None) -> int:
    try:
        try:
            args.handled = handled
            return int(args.run(args) or 0)
        except BaseException:
            handled()   # the command is over: no stop is delivered again from here on
            raise
        finally:
            if getattr(args, "reporter", None) is not None:
                args.reporter.close()
    except MhvcspError as exc:
        if args.debug:
            raise
        print(f"mhvcsp {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except Interrupted as exc:   # Ctrl-C, SIGTERM, SIGHUP (mhvcsp.parallel.stop_on_signals)
        print(f"mhvcsp {args.command}: {exc}; no partial output was kept", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"mhvcsp {args.command}: interrupted; no partial output was kept", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one sentence, the traceback only with --debug
        if args.debug or os.environ.get("MHVCSP_DEBUG"):
            raise
        print(
            f"mhvcsp {args.command}: internal error {type(exc).__name__}: {exc} "
            "(rerun with --debug for the traceback and report it)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
