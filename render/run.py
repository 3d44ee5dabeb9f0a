"""Renders of a finished run folder: the thin layer between result files and the renderer.

`load_run` reads ``timeline.json`` and ``result.json``; `RunScene` turns a timeline frame into
scene items and first-person cameras using the actors of the run's edit script;
`render_run` writes every requested view into ``DIR/renders/`` (layout in `render`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from mhvcsp.errors import InputNotFoundError, ScriptError

from .camera import Camera, first_person, orbit
from .scene import ACTOR_COLORS, DEFAULT_COLOR, SceneItem

__all__ = ["RunData", "load_run", "RunScene", "render_run", "VIEWS", "parse_frames"]

VIEWS = ("orbit", "first-person", "figures", "sheet", "video")
SHEET_MAX = 64  # thumbnails on a contact sheet; longer sequences are sampled evenly


@dataclass(frozen=True, eq=False)
class RunData:
    """The files of a finished run.

    Attributes
    ----------
    folder : Path
    actors : tuple of str
        Actor names in timeline order (``("A", "B")``).
    source : dict[str, (n,) int]
        Source frame of each actor per timeline frame.
    transform : dict[str, (n, 4, 4) float]
        Edit transform of each actor per timeline frame (capture -> edited scene, metres).
    script : Path
        The edit script (``result.json["script"]``).
    result : dict
        ``result.json`` as read.
    """

    folder: Path
    actors: tuple
    source: dict
    transform: dict
    script: Path
    result: dict

    @property
    def n_frames(self) -> int:
        return int(len(next(iter(self.source.values()))))


def _read_json(path: Path, fix: str) -> dict:
    if not path.is_file():
        raise InputNotFoundError(f"{path} does not exist; {fix}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ScriptError(f"{path} is not valid JSON (line {exc.lineno}: {exc.msg}); rerun 'mhvcsp edit'") from None


def load_run(folder: str | Path) -> RunData:
    """Read and validate the timeline and result of the run in `folder`."""
    folder = Path(folder).expanduser().absolute()
    if not folder.is_dir():
        raise InputNotFoundError(f"run folder {folder} does not exist; give the --out folder of 'mhvcsp edit'")
    fix = "give the folder of a finished 'mhvcsp edit' run"
    timeline = _read_json(folder / "timeline.json", fix)
    result = _read_json(folder / "result.json", fix)
    frames = timeline.get("frames") if isinstance(timeline, dict) else None
    if not isinstance(frames, list) or not frames:
        raise ScriptError(f"{folder / 'timeline.json'}: 'frames' must be a non-empty list; rerun 'mhvcsp edit'")
    actors = tuple(frames[0])
    source = {a: np.zeros(len(frames), dtype=np.int64) for a in actors}
    transform = {a: np.zeros((len(frames), 4, 4)) for a in actors}
    for t, entry in enumerate(frames):
        for a in actors:
            try:
                source[a][t] = int(entry[a]["source"])
                m = np.asarray(entry[a]["transform"], dtype=float)
                if m.shape != (4, 4) or not np.all(np.isfinite(m)):
                    raise ValueError("not a finite 4x4 matrix")
                transform[a][t] = m
            except (KeyError, TypeError, ValueError) as exc:
                raise ScriptError(
                    f"{folder / 'timeline.json'}: frames[{t}].{a} is malformed ({exc}); each entry needs "
                    "'source' (int) and 'transform' (4x4); rerun 'mhvcsp edit'"
                ) from None
    script = result.get("script")
    if not script:
        raise ScriptError(f"{folder / 'result.json'} has no 'script'; rerun 'mhvcsp edit' with this version")
    return RunData(folder, actors, source, transform, Path(script), result)


def parse_frames(text: str | None, n: int) -> range:
    """Timeline frames ``a:b`` (end exclusive, either side optional, negatives from the end)."""
    if text is None or text == "":
        return range(n)
    try:
        parts = text.split(":")
        if len(parts) == 1:
            a = int(parts[0])
            sl = slice(a, a + 1 if a != -1 else None)
        elif len(parts) == 2:
            sl = slice(int(parts[0]) if parts[0] else None, int(parts[1]) if parts[1] else None)
        else:
            raise ValueError
    except ValueError:
        raise ScriptError(f"--frames {text!r} is not a:b; give e.g. 0:100") from None
    r = range(n)[sl]
    if len(r) == 0:
        raise ScriptError(f"--frames {text!r} selects no frame of the {n}-frame timeline; give a range inside 0:{n}")
    return r


class RunScene:
    """Scene items and cameras of a run's timeline frames.

    Parameters
    ----------
    run : RunData
    actors : dict[str, Actor], optional
        Objects with ``parts: dict[str, sequence of trimesh]`` and ``head.eye``/``head.gaze``
        (`mhvcsp.inputs.sequence.Actor`); loaded from the run's script when omitted.
    script : EditScript, optional
        The run's script, when `actors` are given (an edit's ``plan.script``): the figures need it.
    volumes : dict[str, dict[str, MHV]], optional
        Key name -> actor -> that actor's whole MHV over the key segment, as the edit built it
        (``EditResult.problems``); the figures draw these instead of rebuilding them.
    groups : dict[str, SolutionGroup], optional
        Key name -> its solution group as the edit made it (``EditResult.searches``); the viewer
        takes the poses from these instead of reading ``solutions/NAME.csv`` (the same values).
    """

    def __init__(self, run: RunData, actors: Mapping | None = None, script=None,
                 volumes: Mapping | None = None, groups: Mapping | None = None):
        self.run = run
        self.script = script
        self.volumes = {k: dict(v) for k, v in (volumes or {}).items()}
        self.groups = dict(groups or {})
        if actors is None:
            from mhvcsp.inputs.script import load_script
            from mhvcsp.inputs.actors import load_actor

            self.script = load_script(run.script)
            actors = {a: load_actor(self.script, a) for a in run.actors}
        self.actors = dict(actors)

    @property
    def n_frames(self) -> int:
        return self.run.n_frames

    def items(self, t: int, *, naive: bool = False) -> list[SceneItem]:
        """The parts of every actor at timeline frame `t`; `naive` = identity transforms."""
        out = []
        for a in self.run.actors:
            actor = self.actors[a]
            k = int(self.run.source[a][t])
            m = np.eye(4) if naive else self.run.transform[a][t]
            for i, (part, seq) in enumerate(actor.parts.items()):
                mesh = seq[k]
                color = None
                if getattr(mesh.visual, "kind", None) != "vertex":
                    shade = 1.0 if i == 0 else 0.6
                    color = tuple(shade * c for c in ACTOR_COLORS.get(a, DEFAULT_COLOR))
                out.append(SceneItem(f"{a}/{part}", mesh, m, color))
        return out

    def first_person(self, t: int, actor: str, *, yfov: float = 70.0, naive: bool = False) -> Camera:
        """The camera at `actor`'s eye at timeline frame `t`, looking along its gaze."""
        k = int(self.run.source[actor][t])
        head = self.actors[actor].head
        m = np.eye(4) if naive else self.run.transform[actor][t]
        return first_person(head.eye[k], head.gaze[k], m, yfov=yfov, name=f"first-person {actor}")

    def head_cut(self, t: int, actor: str, *, radius: float = 0.2):
        """The `HeadCut` that leaves `actor`'s own head out of its first-person view at `t`."""
        from .scene import HeadCut

        cam = self.first_person(t, actor)
        return HeadCut(tuple(f"{actor}/{p}" for p in self.actors[actor].parts), cam.eye, radius)

    def center(self, t: int) -> np.ndarray:
        """(3,) float, metres: mean of the actors' edited roots at `t`, at half body height."""
        pts = []
        for a in self.run.actors:
            k = int(self.run.source[a][t])
            head = self.actors[a].head
            eye = np.asarray(head.eye[k], dtype=float)
            m = self.run.transform[a][t]
            pts.append(m[:3, :3] @ eye + m[:3, 3])
        c = np.mean(pts, axis=0)
        return np.array([c[0], c[1], 0.55 * c[2]])

    def bounds(self, frames: Iterable[int], *, naive: bool = False, samples: int = 6) -> np.ndarray:
        """(2, 3) float, metres: box around the actors at up to `samples` of `frames`."""
        frames = list(frames)
        pick = sorted({frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, min(samples, len(frames)))})
        pts = []
        for t in pick:
            for it in self.items(t, naive=naive):
                lo, hi = np.asarray(it.mesh.bounds)
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
                pts.append(corners @ it.transform[:3, :3].T + it.transform[:3, 3])
        pts = np.concatenate(pts)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])


def _orbit_cameras(scene: RunScene, frames: range, aspect: float, *, yfov: float = 45.0,
                   elevation: float = 20.0, follow: float = 0.15) -> list[Camera]:
    """One turn over `frames` around the actors, following them as they move.

    The distance frames the largest per-frame bounding sphere of a few sampled frames; the
    centre follows the actors' eyes (`RunScene.center`, smoothed by an exponential
    average with weight `follow` per frame), so the view does not pump or jerk.
    """
    pick = sorted({frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, min(8, len(frames)))})
    r = max(0.9, max(float(np.linalg.norm(np.subtract(*scene.bounds([t])[::-1]))) / 2 for t in pick))
    half = math.radians(yfov) / 2
    half = min(half, math.atan(math.tan(half) * aspect))
    dist = 0.8 * r / math.sin(half)  # the sphere is loose around two standing people
    e = math.radians(elevation)
    centers, c = [], None
    for t in frames:
        target = scene.center(t)
        c = target if c is None else c + follow * (target - c)
        centers.append(c)
    return orbit(np.array(centers), radius=dist * math.cos(e), height=dist * math.sin(e), n=len(frames),
                 start_deg=-90.0, yfov=yfov)


def _side_camera(box: np.ndarray, aspect: float, name: str) -> Camera:
    from .figures import fit_camera

    return fit_camera(box[0], box[1], direction=(0.35, -1.0, 0.45), yfov=40.0, aspect=aspect, margin=1.05, name=name)


def render_run(
    folder: str | Path,
    *,
    views: Sequence[str] = ("orbit", "first-person", "figures"),
    size: tuple[int, int] = (640, 480),
    frames: str | range | None = None,
    fov: float = 70.0,
    camera_path: str | Path | None = None,
    progress=True,
    scene: RunScene | None = None,
) -> dict[str, list[Path]]:
    """Render the views of the run in `folder` into ``folder/renders``; returns the files by view.

    Parameters
    ----------
    views : names from `VIEWS`
    size : (width, height) pixels
    frames : ``"a:b"`` or a range of timeline frames (default all)
    fov : vertical field of view of the first-person cameras, degrees
    camera_path : CSV or JSON of one camera per selected frame (`render.camera.load_camera_path`);
        adds the view ``path`` (``renders/path/frame_TTTT.png``)
    progress : show it (`mhvcsp.progress.Reporter`), or the reporter to show it on
    """
    from mhvcsp.errors import suggest
    from mhvcsp.io import atomic_output_dir, write_json

    from .images import VideoWriter, write_image
    from .scene import Renderer

    views = [v.strip() for v in views if v.strip()]
    for v in views:
        if v not in VIEWS:
            raise ScriptError(f"unknown view {v!r}{suggest(v, VIEWS)}; choose from {', '.join(VIEWS)}")
    run = load_run(folder)
    scene = scene or RunScene(run)
    sel = frames if isinstance(frames, range) else parse_frames(frames, run.n_frames)
    w, h = int(size[0]), int(size[1])
    aspect = w / h
    fps = float(getattr(scene.script, "fps", 25.0) or 25.0)
    box = scene.bounds(sel)
    orbit_cams = _orbit_cameras(scene, sel, aspect)
    sheet_step = max(1, math.ceil(len(sel) / SHEET_MAX))
    sheet_frames = set(sel[::sheet_step]) if "sheet" in views else set()
    every_frame = any(v in views for v in ("orbit", "video", "first-person")) or camera_path is not None
    path_cams = None
    if camera_path is not None:
        from .camera import load_camera_path

        path_cams = load_camera_path(camera_path)
        if len(path_cams) < len(sel):
            raise ScriptError(f"camera path {camera_path} has {len(path_cams)} cameras for {len(sel)} "
                              "frames; give one camera per rendered frame or fewer --frames")
        views = [*views, "path"]
    files: dict[str, list[Path]] = {v: [] for v in views}
    keep = tuple(v for v in (*VIEWS, "path") if v not in views)

    with atomic_output_dir(run.folder / "renders", keep=keep) as out, \
            _progress(progress) as bar, Renderer(
                w, h, ground_center=(box[0][:2] + box[1][:2]) / 2,
                ground_extent=max(8.0, 2.0 * float((box[1] - box[0])[:2].max()) + 4.0)) as r:
        videos = {}
        if "video" in views:
            videos["orbit"] = VideoWriter(out / "video" / "orbit.mp4", fps=fps)
            if "first-person" in views:
                for a in run.actors:
                    videos[a] = VideoWriter(out / "video" / f"first-person_{a}.mp4", fps=fps)
        thumbs, thumb_labels = [], []
        task = bar.add_task("rendering frames", total=len(sel))
        try:
            for i, t in enumerate(sel):
                if not every_frame and t not in sheet_frames:
                    bar.advance(task)
                    continue
                r.set_frame(scene.items(t))
                meta = {"frame": t, **{f"source_{a}": int(run.source[a][t]) for a in run.actors}}
                if "orbit" in views or "video" in views or t in sheet_frames:
                    v = r.render(orbit_cams[i])
                    if "orbit" in views:
                        md = {**meta, "view": "orbit", "camera_pose": v.camera.pose}
                        files["orbit"].append(write_image(out / "orbit" / f"frame_{t:04d}.png", v.color, metadata=md))
                        files["orbit"].append(write_image(out / "orbit" / f"frame_{t:04d}.exr", v.color, depth=v.depth, metadata=md))
                    if t in sheet_frames:
                        thumbs.append(_thumb(v.color, 320))
                        thumb_labels.append(f"{t}")
                    if "orbit" in videos:
                        videos["orbit"].append(v.color)
                if path_cams is not None:
                    v = r.render(path_cams[i])
                    md = {**meta, "view": "path", "camera_pose": v.camera.pose}
                    files["path"].append(write_image(out / "path" / f"frame_{t:04d}.png", v.color, metadata=md))
                if "first-person" in views:
                    for a in run.actors:
                        cam = scene.first_person(t, a, yfov=fov)
                        v = r.render(cam, cut=scene.head_cut(t, a))
                        md = {**meta, "view": "first-person", "actor": a, "camera_pose": cam.pose, "yfov": fov}
                        files["first-person"].append(
                            write_image(out / "first-person" / f"{a}_{t:04d}.png", v.color, metadata=md))
                        if a in videos:
                            videos[a].append(v.color)
                bar.advance(task)
        finally:
            for vw in videos.values():
                vw.close()
        if "video" in views:
            files["video"] = [vw.path for vw in videos.values()]
        if "sheet" in views:
            from .figures import contact_sheet

            sheet = contact_sheet(thumbs, [f"frame {s}" for s in thumb_labels], columns=8, thumb_width=160)
            files["sheet"].append(write_image(out / "sheet" / "orbit.png", sheet, metadata={"view": "sheet"}))
        if "figures" in views:
            files["figures"] = _figures(scene, out / "figures", r, (w, h), fov, bar)
        write_json(out / "index.json", {k: [str(p.relative_to(out)) for p in v] for k, v in files.items()})
    final = run.folder / "renders"
    return {k: [final / p.relative_to(out) for p in v] for k, v in files.items()}


def _thumb(img: np.ndarray, width: int) -> np.ndarray:
    """Every k-th pixel, at least `width` wide: small enough to keep 64 of, resized later."""
    step = max(1, img.shape[1] // width)
    return np.ascontiguousarray(img[::step, ::step])


def _figures(scene: RunScene, out: Path, r, size, fov: float, bar) -> list[Path]:
    """Fig. 3, 4, 7 and 8 for every key segment of the run's script."""
    from mhvcsp.timeline import Timeline
    from mhvcsp.volumes.mhv import build_actor_volumes
    from mhvcsp.volumes.surface import labelled_surface

    from .figures import first_person_pair, naive_vs_edited, render_mhv
    from .images import write_image

    if scene.script is None:
        return []
    timeline = Timeline.from_script(scene.script)
    keys = timeline.keys
    task = bar.add_task("figures", total=len(keys))
    written = []
    w, h = size
    for seg, spec in zip(keys, scene.script.keys):
        t = seg.stop - 1  # the end of the key segment: where its interaction happens
        if t >= scene.n_frames:
            continue
        box = np.concatenate([scene.bounds([t]), scene.bounds([t], naive=True)])
        box = np.stack([box.min(axis=0), box.max(axis=0)])
        cam = _side_camera(box, w / h, f"key {seg.name}")
        img = naive_vs_edited(scene.items(t, naive=True),
                              scene.items(t) + _contact_markers(scene, seg.name, t,
                                                                spec.between[0]), cam,
                              renderer=r)
        written.append(write_image(out / f"fig7_naive_vs_edited_{seg.name}.png", img,
                                   metadata={"frame": t, "view": "fig7", "key": seg.name}))
        pair = tuple(spec.between)  # the key's two actors (A, B in a two-actor script)
        cams = {a: scene.first_person(t, a, yfov=fov) for a in pair}
        cuts = {a: scene.head_cut(t, a) for a in pair}
        img = first_person_pair(scene.items(t), cams, renderer=r, cuts=cuts)
        written.append(write_image(out / f"fig8_first_person_{seg.name}.png", img,
                                   metadata={"frame": t, "view": "fig8", "key": seg.name}))
        for a in pair:
            vol = scene.volumes.get(seg.name, {}).get(a)
            if vol is None:
                vol = build_actor_volumes(scene.actors[a], seg.frames[a], pitch=scene.script.grid.voxel,
                                          name=a, non_interval_warn=None).whole
            surface = labelled_surface(vol, frames_tol=spec.tolerance.frames)   # for both
            for by, fig in (("t_end", "fig3_mhv_t_end"), ("labels", "fig4_labels")):
                img = render_mhv(vol, color_by=by, size=size, frames_tol=spec.tolerance.frames,
                                 renderer=r, surface=surface,
                                 title=f"{seg.name} {a}: " + ("t_end / T_end" if by == "t_end"
                                                             else "start blue, end red, lateral grey"))
                written.append(write_image(out / f"{fig}_{seg.name}_{a}.png", img,
                                           metadata={"view": fig, "key": seg.name, "actor": a}))
        bar.advance(task)
    return written


CONTACT_COLOR = (1.0, 0.85, 0.0)


def _contact_markers(scene: RunScene, key: str, t: int, first: str = "A") -> list[SceneItem]:
    """Small yellow balls at the ray contact points of `key` (``metrics.key[].contact
    .positions``, the capture coordinates of the key's first actor `first`) moved with it at
    timeline frame `t`."""
    import trimesh

    metrics = (scene.run.result.get("metrics") or {}).get("key") or []
    entry = next((m for m in metrics if m.get("name") == key), None)
    pts = np.asarray((entry or {}).get("contact", {}).get("positions") or [], dtype=float)
    if pts.size == 0 or first not in scene.run.actors:
        return []
    radius = 1.5 * float(scene.script.grid.voxel) if scene.script is not None else 0.015
    balls = [trimesh.creation.icosphere(subdivisions=1, radius=radius) for _ in pts]
    for ball, q in zip(balls, pts.reshape(-1, 3)):
        ball.apply_translation(q)
    return [SceneItem(f"contact/{key}", trimesh.util.concatenate(balls),
                      scene.run.transform[first][t], CONTACT_COLOR)]


def _progress(show):
    """`show` if it is a `mhvcsp.progress.Reporter` (the command's, shared by its stages), else
    a new one, silent when `show` is false (the bars of a terminal, timed lines otherwise)."""
    from mhvcsp.progress import Reporter

    return _Shared(show) if isinstance(show, Reporter) else Reporter(bool(show))


class _Shared:
    """A reporter used as a context manager without closing it (its owner does)."""

    def __init__(self, reporter):
        self.reporter = reporter

    def __enter__(self):
        return self.reporter

    def __exit__(self, *exc):
        return False
