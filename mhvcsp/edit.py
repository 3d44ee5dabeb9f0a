"""The whole edit (METHOD.md sections 1-9): search every key segment, choose one solution per
key segment by dynamic programming, optimise every transitional path, and write the result.

The Python API in a few calls::

    from mhvcsp.edit import edit
    result = edit("synth/edit.toml", workers=2)          # an EditResult
    result.write("run")                                  # result.json, timeline.json, solutions/

or stage by stage (to inspect a solution group, or to rerun only the paths with other weights)::

    from mhvcsp.cache import Cache
    from mhvcsp.plan import plan_edit
    from mhvcsp.edit import search_keys, assemble
    from mhvcsp.inputs.script import PathOptions
    plan = plan_edit("synth/edit.toml")
    searches, problems = search_keys(plan, cache=Cache("run/cache"))
    result = assemble(plan, problems, searches, path_options=PathOptions(delta=0.8))

`run_edit` is what ``mhvcsp edit`` calls: the same, with progress, caching in ``DIR/cache`` and
an atomic output folder.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .cache import Cache, fingerprint
from .errors import NoSolutionError
from .io import versions
from .plan import EditPlan, key_problem, plan_edit

__all__ = ["EditResult", "edit", "search_keys", "assemble", "run_edit"]

Progress = Callable[[str, int, int], None]


def _noop(stage: str, done: int, total: int) -> None:
    pass


# ---------------------------------------------------------------------------------------------
# stage 1: the key segments' searches
# ---------------------------------------------------------------------------------------------
def _problem_digest(problem) -> str:
    h = hashlib.sha256()
    for actor in (problem.A, problem.B):
        for name, m in actor.parts.items():
            h.update(name.encode())
            for arr in (m.ijk, m.t_start, m.t_end, m.frames, m.facing):
                h.update(np.ascontiguousarray(arr).tobytes())
        h.update(np.ascontiguousarray(actor.eye, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(actor.gaze, dtype=np.float64).tobytes())
    h.update(repr((problem.constraints, problem.step_xy, problem.step_deg, 2)).encode())
    return h.hexdigest()[:32]


def _cached_search_result(problem, cache: Cache):
    """The cached `SearchResult` of `problem`, or None."""
    from .search import SearchResult, SolutionGroup

    hit = cache.load("search", _problem_digest(problem))
    if hit is None:
        return None
    meta = json.loads(str(hit["meta"]))
    group = SolutionGroup(*(hit[c] for c in ("x", "y", "phi", "L", "theta_A", "theta_B",
                                             "k", "i", "j")))
    return SearchResult(name=problem.name, status=meta["status"], group=group,
                        survivors=tuple((s, int(n)) for s, n in meta["survivors"]),
                        seconds=float(meta["seconds"]), explanation=meta["explanation"])


def _save_search(problem, cache: Cache, result) -> None:
    key = _problem_digest(problem)
    g = result.group
    cache.save("search", key, {
        "x": g.x, "y": g.y, "phi": g.phi, "L": g.L, "theta_A": g.theta_A, "theta_B": g.theta_B,
        "k": g.k, "i": g.i, "j": g.j,
        "meta": np.array(json.dumps({"status": result.status, "survivors": result.survivors,
                                     "seconds": result.seconds,
                                     "explanation": result.explanation})),
    })


def search_keys(
    plan: EditPlan,
    *,
    keys: list[int] | None = None,
    cache: Cache | None = None,
    workers: int | None = None,
    client=None,
    progress: Progress = _noop,
    timing: dict | None = None,
):
    """Build the MHVs and search every key segment (or those in `keys`).

    Returns ``(searches, problems)``, lists in script order. Nothing is raised for an empty
    group: its `SearchResult` says so and why.
    """
    cache = cache or Cache(None)
    indices = list(range(len(plan.script.keys))) if keys is None else list(keys)
    timing = {} if timing is None else timing
    from .search import search_many

    problems = []
    for n, i in enumerate(indices):
        progress("mhv", n, len(indices))
        t0 = time.perf_counter()
        problems.append(key_problem(plan, i, cache=cache))
        timing["mhv"] = timing.get("mhv", 0.0) + time.perf_counter() - t0
    progress("mhv", len(indices), len(indices))
    t0 = time.perf_counter()
    searches = [_cached_search_result(p, cache) for p in problems]
    todo = [n for n, r in enumerate(searches) if r is None]
    done = len(indices) - len(todo)
    progress("search", done, len(indices))
    found = search_many([problems[n] for n in todo], workers=workers, client=client,
                        progress=lambda d, _: progress("search", done + d, len(indices)))
    for n, r in zip(todo, found):
        _save_search(problems[n], cache, r)
        searches[n] = r
    timing["search"] = timing.get("search", 0.0) + time.perf_counter() - t0
    progress("search", len(indices), len(indices))
    return searches, problems


# ---------------------------------------------------------------------------------------------
# stage 2 and 3: the choice and the paths
# ---------------------------------------------------------------------------------------------
def _facings(actor, frames: np.ndarray) -> np.ndarray:
    g = np.asarray(actor.head.gaze, dtype=float)[frames][:, :2]
    n = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.where(n > 0, n, 1.0)


def _frame_roots(plan: EditPlan, needed: dict, cache: Cache, workers: int | None) -> dict:
    """Roots of the given source frames of each actor: ``{actor: {frame: (3,) root}}``.

    Frames are voxelised on `workers` processes (all cores by default, `mhvcsp.volumes.mhv.frame_roots`)
    and cached on disk when their files identify them.
    """
    from .volumes.mhv import frame_roots

    out: dict = {}
    for a, frames in needed.items():
        frames = np.unique(np.asarray(frames, dtype=np.int64))
        act = plan.actors[a]
        files = [fingerprint(s, frames) for s in act.parts.values()]
        key = None
        if all(f is not None for f in files):
            key = Cache.key({"v": 2, "roots": a, "pitch": plan.pitch, "frames": frames.tolist(),
                             "files": files, "units": plan.script.units, "up": plan.script.up})
            hit = cache.load("roots", key)
            if hit is not None:
                out[a] = dict(zip(frames.tolist(), hit["roots"]))
                continue
        roots = frame_roots(act, frames, pitch=plan.pitch, workers=workers)
        if key is not None:
            cache.save("roots", key, {"roots": roots})
        out[a] = dict(zip(frames.tolist(), roots))
    return out


@dataclass(frozen=True, eq=False)
class TransitionalOutcome:
    """The edited path of one actor over one transitional segment."""

    segment: Any  # mhvcsp.timeline.Segment
    actor: str
    path: Any  # mhvcsp.paths.PathResult, over frames 0..m (boundary frames included)
    baseline: Any  # the linear-interpolation PathResult (None for one fixed end)
    first: int  # index in `path` of the segment's first timeline frame


@dataclass(frozen=True, eq=False)
class EditResult:
    """A finished edit.

    Attributes
    ----------
    plan : EditPlan
    problems : list of KeyProblem
    searches : list of SearchResult
    choice : mhvcsp.choice.Choice
    transitional : list of TransitionalOutcome
    transforms : dict[str, (n_frames, 4, 4) float]
        Per timeline frame and actor, the rigid transform that maps the loaded mesh (metres,
        z up, that actor's capture coordinates) into the edited scene.
    timing : dict[str, float]
        Seconds per stage.
    """

    plan: EditPlan
    problems: list
    searches: list
    choice: Any
    transitional: list
    transforms: dict
    timing: dict = field(default_factory=dict)
    roots: dict = field(default_factory=dict)
    baseline_roots: dict = field(default_factory=dict)
    objective: str = "relative"

    def roots_json(self) -> dict:
        """Per actor and timeline frame: original root (capture coordinates), edited root, and
        the root under plain linear interpolation of the key edits (the baseline; equal to the
        edited root inside key segments and at free ends). Metres."""
        out = {}
        for a in ("A", "B"):
            orig = self.roots[a]
            edited = np.einsum("nij,nj->ni", self.transforms[a][:, :3, :3], orig) \
                + self.transforms[a][:, :3, 3]
            out[a] = {"original": np.round(orig, 6).tolist(),
                      "edited": np.round(edited, 6).tolist(),
                      "linear": np.round(self.baseline_roots[a], 6).tolist()}
        return out

    # -- files ------------------------------------------------------------------------------
    def timeline_json(self) -> dict:
        tl = self.plan.timeline
        frames = []
        for t in range(tl.n_frames):
            frames.append({a: {"source": int(tl.source[a][t]),
                               "transform": np.round(self.transforms[a][t], 9).tolist()}
                           for a in ("A", "B")})
        return {"frames": frames}

    def result_json(self) -> dict:
        from .metrics import quality_metrics

        keys = []
        for i, (s, p) in enumerate(zip(self.searches, self.problems)):
            entry = s.to_json()
            x, y, phi = (float(v) for v in self.choice.poses[i])
            L, ta, tb = _relative_placement_at(p, x, y, phi)
            entry["chosen"] = {"L": L, "theta_A": ta, "theta_B": tb, "x": x, "y": y, "phi": phi,
                               "index": int(self.choice.indices[i])}
            seg = self.plan.timeline.keys[i]
            entry["frames"] = {"timeline": [seg.start, seg.stop],
                               "A": list(seg.source["A"]), "B": list(seg.source["B"])}
            keys.append(entry)
        trans = []
        for tr in self.transitional:
            seg, path = tr.segment, tr.path
            item = {
                "name": seg.name, "actor": tr.actor,
                "frames": {"timeline": [seg.start, seg.stop], "A": list(seg.source["A"]),
                           "B": list(seg.source["B"])},
                "method": path.method, "objective": float(path.objective),
                "status": path.status, "success": bool(path.success),
                "iterations": int(path.iterations),
                "jump": {"metres": float(path.jump_distance), "degrees": float(path.jump_deg)},
            }
            trans.append(item)
        out = {
            "script": str(Path(self.plan.script.source).absolute()),
            "frames": int(self.plan.timeline.n_frames),
            "anchor": self.choice.anchor,
            "key": keys,
            "transitional": trans,
            "choice": {"objective": self.objective, "cost": float(self.choice.cost),
                       **self.choice.objective.as_dict(),
                       "group_sizes": self.choice.group_sizes.tolist(),
                       "reduced_sizes": self.choice.reduced_sizes.tolist(),
                       **({"equally_good": self.choice.equally_good}
                          if self.choice.equally_good is not None else {}),
                       **self._family_json()},
            "metrics": quality_metrics(self),
            "timing": {k: round(float(v), 4) for k, v in self.timing.items()},
            "versions": versions(),
        }
        return out

    def _family_json(self) -> dict:
        """``{"family": [...]}``: per key the rows of solutions/NAME.csv that an equally good
        chain passes through and the chosen pose's margin (grid steps, METHOD.md 7)."""
        fam, eg = self.choice.family, self.choice.equally_good or {}
        if fam is None:
            return {}
        margins = eg.get("margins") or [None] * len(fam)
        return {"family": [{"name": s.name, "poses": int(len(rows)), "margin": m,
                            "rows": [int(r) for r in rows]}
                           for s, rows, m in zip(self.searches, fam, margins)]}

    def write(self, out, *, meshes: bool = False, usd: bool = False) -> Path:
        """Write result.json, timeline.json, solutions/NAME.csv into `out` (atomically)."""
        from .io import atomic_output_dir

        with atomic_output_dir(out, keep=("cache", "renders")) as tmp:
            self.write_into(tmp, meshes=meshes, usd=usd)
        return Path(out).absolute()

    def write_into(self, folder: Path, *, meshes: bool = False, usd: bool = False) -> None:
        from .io import write_json

        folder = Path(folder)
        (folder / "solutions").mkdir(parents=True, exist_ok=True)
        for s in self.searches:
            s.group.to_csv(folder / "solutions" / f"{s.name}.csv")
        write_json(folder / "timeline.json", self.timeline_json(), indent=None)
        if self.roots:
            write_json(folder / "roots.json", self.roots_json(), indent=None)
        t0 = time.perf_counter()
        if meshes or usd:
            from . import export

            if meshes:
                export.write_meshes(self, folder / "meshes")
            if usd:
                export.write_usd(self, folder / "scene.usdc")
        self.timing["export"] = time.perf_counter() - t0
        write_json(folder / "result.json", self.result_json())


def _relative_placement_at(problem, x, y, phi):
    """``(L, theta_A, theta_B)`` of the one pose ``(x, y, phi)`` of `problem` (a KeyProblem)."""
    L, ta, tb = problem.relative_arrays(np.array([x]), np.array([y]), np.array([phi]))
    return float(L[0]), float(ta[0]), float(tb[0])


def assemble(
    plan: EditPlan,
    problems: list,
    searches: list,
    *,
    anchor: str = "A",
    lam: float | None = None,
    objective: str = "relative",
    path_options=None,
    cache: Cache | None = None,
    workers: int | None = None,
    progress: Progress = _noop,
    timing: dict | None = None,
) -> EditResult:
    """Choose one solution per key segment (DP) and optimise every transitional path.

    `objective` is the DP's form of eq. 16: ``"relative"`` (default; invariant to the capture
    coordinates, see `mhvcsp.choice.relative`) or ``"paper"`` (eq. 16 as written).

    Raises `NoSolutionError` when a key segment's group is empty, with the search's
    explanation of which constraint to relax.
    """
    from .choice import choose_solutions
    from .paths import linear_path, transitional_path
    from .geometry.rigid import transform_4x4

    cache = cache or Cache(None)
    timing = {} if timing is None else timing
    for s in searches:
        if len(s.group) == 0:
            raise NoSolutionError(
                f"key segment {s.name!r} has no solution: {s.explanation or 'no pose survived'}")
    options = path_options or plan.script.path
    lam = float(options.lam if lam is None else lam)

    progress("choose", 0, 1)
    t0 = time.perf_counter()
    choice = choose_solutions(
        [s.group for s in searches],
        np.stack([p.A.root for p in problems]), np.stack([p.B.root for p in problems]),
        np.stack([p.A.facing for p in problems]), np.stack([p.B.facing for p in problems]),
        lam=lam, anchor=anchor, objective=objective, step_xy=float(plan.script.grid.step_xy),
        step_deg=float(plan.script.grid.step_deg),
    )
    timing["dp"] = time.perf_counter() - t0
    progress("choose", 1, 1)

    tl = plan.timeline
    n = tl.n_frames
    edits = {a: np.zeros((n, 3)) for a in ("A", "B")}
    roots = {a: np.full((n, 3), np.nan) for a in ("A", "B")}
    key_edits = {"A": choice.edits_A, "B": choice.edits_B}
    for i, seg in enumerate(tl.keys):
        for a, vol in (("A", problems[i].A), ("B", problems[i].B)):
            edits[a][seg.start:seg.stop] = key_edits[a][i]
            whole = vol.whole
            occ = whole.occupancy.astype(np.float64)  # (n_vox, tau): per-frame centroids
            counts = np.maximum(occ.sum(axis=0), 1.0)
            roots[a][seg.start:seg.stop] = (occ.T @ whole.centers) / counts[:, None]

    t0 = time.perf_counter()
    keys = tl.keys
    needed: dict = {"A": [], "B": []}
    for seg in tl.transitionals:
        i = seg.index
        for a in ("A", "B"):
            needed[a].extend(np.asarray(seg.frames[a]).tolist())
            if i > 0:
                needed[a].append(int(keys[i - 1].frames[a][-1]))
            if i < len(keys):
                needed[a].append(int(keys[i].frames[a][0]))
    root_of = _frame_roots(plan, needed, cache, workers)
    timing["roots"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    outcomes = []
    base_roots: dict = {}
    trans = [s for s in tl.transitionals]
    total = 2 * len(trans)
    done = 0
    for seg in trans:
        i = seg.index  # T_i lies between key i-1 and key i
        before = keys[i - 1] if i > 0 else None
        after = keys[i] if i < len(keys) else None
        for a in ("A", "B"):
            progress("paths", done, total)
            done += 1
            inner = np.asarray(seg.frames[a], dtype=np.int64)
            frames = list(inner)
            first = 0
            if before is not None:
                frames = [int(before.frames[a][-1])] + frames
                first = 1
            if after is not None:
                frames = frames + [int(after.frames[a][0])]
            frames = np.asarray(frames, dtype=np.int64)
            if len(inner) == 0 and (before is None or after is None):
                continue  # nothing before the first / after the last key segment
            actor = plan.actors[a]
            roots_ = np.stack([root_of[a][int(f)] for f in frames])
            facings = _facings(actor, frames)
            e_before = key_edits[a][i - 1] if before is not None else None
            e_after = key_edits[a][i] if after is not None else None
            path = transitional_path(roots_, facings, edit_before=e_before, edit_after=e_after,
                                     options=options)
            baseline = None
            if e_before is not None and e_after is not None and len(frames) > 2:
                baseline = linear_path(roots_, facings, edit_0=e_before, edit_m=e_after,
                                       options=options)
            if len(inner):
                edits[a][seg.start:seg.stop] = path.edits[first:first + len(inner)]
                roots[a][seg.start:seg.stop] = np.asarray(roots_)[first:first + len(inner)]
                if baseline is not None:
                    base_roots[(a, seg.index)] = baseline.roots[first:first + len(inner)]
            outcomes.append(TransitionalOutcome(seg, a, path, baseline, first))
    progress("paths", total, total)
    timing["paths"] = time.perf_counter() - t0
    transforms = {a: transform_4x4(edits[a]) for a in ("A", "B")}
    baseline = {}
    for a in ("A", "B"):
        moved = np.einsum("nij,nj->ni", transforms[a][:, :3, :3], roots[a]) + transforms[a][:, :3, 3]
        for seg in trans:
            part = base_roots.get((a, seg.index))
            if part is not None:
                moved[seg.start:seg.stop] = part
        baseline[a] = moved
    return EditResult(plan=plan, problems=problems, searches=searches, choice=choice,
                      transitional=outcomes, transforms=transforms, timing=timing,
                      roots=roots, baseline_roots=baseline, objective=objective)


def edit(script, *, anchor: str = "A", objective: str = "relative", workers: int | None = None,
         client=None, cache: Cache | None = None, path_options=None,
         progress: Progress = _noop) -> EditResult:
    """The whole edit of a script (an `EditScript` or a TOML path), in memory."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    plan = plan_edit(script)
    timing["load"] = time.perf_counter() - t0
    searches, problems = search_keys(plan, cache=cache, workers=workers, client=client,
                                     progress=progress, timing=timing)
    result = assemble(plan, problems, searches, anchor=anchor, objective=objective,
                      path_options=path_options, cache=cache, workers=workers,
                      progress=progress, timing=timing)
    timing["total"] = time.perf_counter() - t0
    return result


def run_edit(script_path, out, *, anchor: str = "A", objective: str = "relative",
             workers: int | None = None, client=None, meshes: bool = False, usd: bool = False,
             progress: Progress = _noop) -> EditResult:
    """`mhvcsp edit`: the edit with its cache in ``out/cache``, written atomically to `out`.

    Everything, the cache included, is built in a temporary folder beside `out` that replaces it
    at the end; an earlier run's cache is read, and its entries carried over. An interrupted or
    failed run leaves `out` exactly as it was.
    """
    from .io import atomic_output_dir, check_output_dir

    out = check_output_dir(out)
    with atomic_output_dir(out, keep=("renders",)) as tmp:
        cache = Cache(tmp / "cache", previous=out / "cache")
        result = edit(script_path, anchor=anchor, objective=objective, workers=workers,
                      client=client, cache=cache, progress=progress)
        result.write_into(tmp, meshes=meshes, usd=usd)
        cache.adopt_previous()
    return result
