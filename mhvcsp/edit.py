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

import contextlib
import functools
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .cache import Cache, fingerprint
from .errors import NoSolutionError
from .io import versions
from .plan import EditPlan, iter_key_problems, key_problem, plan_edit, shifted_plan

if TYPE_CHECKING:
    from concurrent.futures import Future

    from .search import SolutionGroup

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


def _cached_search_result(problem, cache: Cache, key: str | None):
    """The cached `SearchResult` of `problem` (`_problem_digest` `key`), or None."""
    from .search import SearchResult, SolutionGroup

    hit = None if key is None else cache.load("search", key)
    if hit is None:
        return None
    meta = json.loads(str(hit["meta"]))
    group = SolutionGroup(*(hit[c] for c in ("x", "y", "phi", "L", "theta_A", "theta_B",
                                             "k", "i", "j")))
    return SearchResult(name=problem.name, status=meta["status"], group=group,
                        survivors=tuple((s, int(n)) for s, n in meta["survivors"]),
                        seconds=float(meta["seconds"]), explanation=meta["explanation"])


def _save_search(key: str | None, cache: Cache, result) -> None:
    if key is None:
        return
    g = result.group
    cache.save("search", key, {
        "x": g.x, "y": g.y, "phi": g.phi, "L": g.L, "theta_A": g.theta_A, "theta_B": g.theta_B,
        "k": g.k, "i": g.i, "j": g.j,
        "meta": np.array(json.dumps({"status": result.status, "survivors": result.survivors,
                                     "seconds": result.seconds,
                                     "explanation": result.explanation})),
    })


# CPU seconds of each kernel's `ahead` signature compiled into an empty numba cache, one after
# the other in `kernel_modules` order (callees with their first caller; `benchmarks/
# bench_compile.py --table`): how `compile_kernels` deals them out to the processes
# (each row the median of three runs).
COMPILE_SECONDS = {
    "inputs.plykernel.has_area": 0.15,
    "inputs.plykernel.transform_in_place": 0.09,
    "inputs.plykernel.decode_body": 1.33,
    "volumes.voxel._raster3": 0.96,
    "volumes.voxel._maybe_duplicates": 0.53,
    "volumes.voxel._bucket": 0.43,
    "volumes.voxel._bounds": 0.11,
    "volumes.voxel._finish_lines": 0.55,
    "volumes.voxel._wind_fill": 0.31,
    "volumes.voxel._assemble_dense": 0.95,
    "volumes.voxel.voxel_bounds": 0.11,
    "volumes.voxel._closed_voxels": 1.64,
    "volumes.voxel._lattice_of": 0.00,
    "volumes.lut.add_frame": 0.15,
    "volumes.lut.sort_rows": 0.45,
    "volumes.lut.merge_rows": 0.39,
    "volumes.lut.centroid": 0.10,
    "volumes.lut.frame_sums": 0.27,
    "volumes.closing._close": 0.25,
    "volumes.frames._extents_kernel": 0.16,
    "volumes.frames._moments_kernel": 0.28,
    "geometry.columnmap.dense_targets": 0.86,
    "geometry.columnmap.sparse_targets": 0.97,
    "geometry.columnmap.column_boxes": 0.58,
    "geometry.overlapkernel.column_overlap": 0.28,
    "geometry.conerays.rays_reaching": 0.41,
    "search.kernels.keep_rows": 0.11,
    "search.kernels.columns_box": 0.33,
    "search.kernels.restrict_columns_within": 0.25,
    "search.kernels.verify_interaction": 0.54,
    "search.bits._field_runs": 0.50,
    "search.bits.column_runs": 0.43,
    "search.bits.layer_runs": 0.40,
    "search.bits.bits_to_list": 0.18,
    "search.bits._meet_each": 1.16,
    "search.fidelity.placed_signatures": 0.74,
    "search.fidelity._source_tables": 0.56,
    "search.fidelity.verify": 1.20,
    "search.cones._column_brick_starts": 0.14,
    "search.cones._placed_starts": 0.26,
    "search.cones._any_in_tree": 1.84,
    "search.cones._any_seen": 3.10,
    "search.cones.any_seen_from_table": 2.83,
    "search.finegrid.offsets_fidelity": 1.25,
    "search.finegrid.offsets_placed_bricks": 0.53,
    "choice.relative.transition": 1.54,
    "choice.margin.grid_cells": 0.08,
    "choice.margin._first_outside_kernel": 0.17,
}


def kernel_modules() -> tuple:
    """The modules whose numba kernels the edit calls (those with `mhvcsp.jit.ahead`
    signatures), in the order `compile_kernels` hands them to `mhvcsp.jit.compile_ahead`."""
    from .choice import margin, relative
    from .geometry import columnmap, conerays, overlapkernel
    from .inputs import plykernel
    from .search import bits, cones, fidelity, finegrid, kernels
    from .volumes import closing, frames, lut, voxel

    return (plykernel, voxel, lut, closing, frames, columnmap, overlapkernel, conerays, kernels,
            bits, fidelity, cones, finegrid, relative, margin)


def mhv_kernel_modules() -> tuple:
    """The modules of `kernel_modules` whose kernels the MHV stage calls (reading the frames,
    voxelising them, building the MHVs)."""
    from .inputs import plykernel
    from .volumes import closing, frames, lut, voxel

    return (plykernel, voxel, lut, closing, frames)


def _refines(plan: EditPlan) -> bool:
    """Whether the edit of `plan` runs sub-grid refinement: ``[grid] refine = true``, or unset
    for two actors (on by default there; a scene refines only when asked)."""
    refine = plan.script.grid.refine
    return refine is True or (refine is None and plan.script.is_pair)


def compile_kernels(*, workers: int | None = None, plan: EditPlan | None = None,
                    mhv_first: bool = False) -> dict:
    """Every numba kernel the edit calls, compiled where numba's cache lacks it on `workers`
    forked processes and loaded here, before any stage or worker needs it
    (`mhvcsp.jit.compile_ahead`, dealt out by `COMPILE_SECONDS`; ``{"compiled", "here",
    "loaded"}``). With a `plan`, only the kernels of the stages it runs: occlusion where a
    key asks for it, refinement where the grid does; the ``"sparse"`` stage's never (the
    plan cannot tell: `mhvcsp.geometry.columnmap.sparse_targets` compiles where first
    called, for footprints that fill little of their box). A cache written before a change to any
    module that uses numba is emptied first (`mhvcsp.jit.drop_stale_caches`). With
    `mhv_first`, only the MHV stage's kernels (`mhv_kernel_modules`) are loaded here (all are
    still compiled where missing), and ``"load_rest"`` is the function that loads the
    others' (`mhvcsp.jit.load_ahead`; returns how many), for a thread beside the MHVs."""
    from .jit import compile_ahead, drop_stale_caches, load_ahead

    drop_stale_caches(kernel_modules())
    skip = set()
    if plan is not None:
        skip.add("sparse")
        if not any(k.visibility is not None and k.visibility.occlusion for k in plan.script.keys):
            skip.add("occlusion")
        if not _refines(plan):
            skip.add("refine")
    modules, first = kernel_modules(), mhv_kernel_modules()
    done = compile_ahead(modules, workers=workers, skip=skip,
                         costs={f"mhvcsp.{k}": v for k, v in COMPILE_SECONDS.items()},
                         **({"load": first} if mhv_first else {}))
    if mhv_first:
        rest = [m for m in modules if m not in first]
        done["load_rest"] = lambda: load_ahead(*rest, skip=skip)
    return done


def search_keys(
    plan: EditPlan,
    *,
    keys: list[int] | None = None,
    cache: Cache | None = None,
    workers: int | None = None,
    client=None,
    progress: Progress = _noop,
    timing: dict | None = None,
    shifted: dict | None = None,
    path_options=None,
):
    """Build the MHVs and search every key segment (or those in `keys`).

    Returns ``(searches, problems)``, lists in script order. Nothing is raised for an empty
    group: its `SearchResult` says so and why. A key with a ``shift`` is searched at every
    ``dt``; the lists hold its ``dt = 0`` search, and `shifted` (a dict, when given) receives
    ``{n: [(dt, problem, result), ...]}`` for the n-th of them, by ``dt``. With
    `path_options` (`mhvcsp.inputs.script.PathOptions`, for an `assemble` to follow), the
    path NLP solvers of the plan's transitional segments are built beside the MHVs
    (`prepare_assemble`).
    """
    cache = cache or Cache(None)
    indices = list(range(len(plan.script.keys))) if keys is None else list(keys)
    timing = {} if timing is None else timing
    from .search import search_many

    t0 = time.perf_counter()
    jit = compile_kernels(workers=workers, plan=plan, mhv_first=True)
    timing["jit"] = time.perf_counter() - t0

    problems = []
    progress("mhv", 0, len(indices))
    t0 = time.perf_counter()
    # the other stages' kernels are loaded on a thread beside the MHVs (their frames are
    # voxelised in compiled code that leaves the interpreter free), not on one core before
    loading = _on_thread(_beside_mhvs, jit["load_rest"], plan, path_options)
    try:
        for n, problem in enumerate(iter_key_problems(plan, indices, cache=cache)):
            # the MHVs' roots once, here, while the pool voxelises the next keys' frames (not
            # after the last key, one core idle): the search's workers and the DP inherit them
            problem.A.root, problem.B.root
            problems.append(problem)
            progress("mhv", n + 1, len(indices))
    except BaseException:
        with contextlib.suppress(BaseException):
            loading.result()
        raise
    loading.result()   # before anything forks
    timing["mhv"] = timing.get("mhv", 0.0) + time.perf_counter() - t0
    alternatives = []   # (n, dt): the shifted problems, searched beside the keys
    t0 = time.perf_counter()
    for n, i in enumerate(indices):
        spec = plan.script.keys[i]
        if spec.shift is not None:
            for dt in range(spec.shift[0], spec.shift[1] + 1):
                if dt:
                    alternatives.append((n, dt))
                    problems.append(key_problem(shifted_plan(plan, {i: dt}), i, cache=cache))
    if alternatives:
        timing["mhv"] = timing.get("mhv", 0.0) + time.perf_counter() - t0
    t0 = time.perf_counter()
    # the digests hash every MHV: made once each, and not at all without a cache
    keys = [_problem_digest(p) if cache.root is not None else None for p in problems]
    searches = [_cached_search_result(p, cache, k) for p, k in zip(problems, keys)]
    todo = [n for n, r in enumerate(searches) if r is None]
    done = len(problems) - len(todo)
    progress("search", done, len(problems))
    found = search_many([problems[n] for n in todo], workers=workers, client=client,
                        progress=lambda d, _: progress("search", done + d, len(problems)),
                        prepared=plan.script.is_pair and _refines(plan))
    for n, r in zip(todo, found):
        _save_search(keys[n], cache, r)
        searches[n] = r
    timing["search"] = timing.get("search", 0.0) + time.perf_counter() - t0
    progress("search", len(problems), len(problems))
    if alternatives:
        out = shifted if shifted is not None else {}
        for m, (n, dt) in enumerate(alternatives):
            out.setdefault(n, [(0, problems[n], searches[n])]).append(
                (dt, problems[len(indices) + m], searches[len(indices) + m]))
        for n in out:
            out[n].sort(key=lambda alt: alt[0])
        problems, searches = problems[:len(indices)], searches[:len(indices)]
    return searches, problems


def _beside_mhvs(load_rest: Callable[[], int], plan: EditPlan, path_options) -> int:
    """The thread beside the MHVs: the other stages' kernels loaded, then (with
    `path_options`) `prepare_assemble`. Joined before anything forks."""
    loaded = load_rest()
    if path_options is not None:
        prepare_assemble(plan, path_options)
    return loaded


def prepare_assemble(plan: EditPlan, options) -> None:
    """What `assemble` would otherwise do first on one core, done ahead (the results the same):
    the DP's and the paths' imports (`scipy.spatial`, CasADi) and the cached path NLP solver
    (`mhvcsp.paths.path_solver`) of every capacity the plan's transitional segments need
    (with both ends fixed and an interior frame) under `options` (`PathOptions`)."""
    import scipy.spatial  # noqa: F401  (the equally good chains' k-d trees)

    from .paths import path_solver, solver_capacity

    keys = plan.timeline.keys
    sizes = {solver_capacity(len(seg.frames[a]) + 1)   # m: the inner frames and both ends
             for seg in plan.timeline.transitionals for a in ("A", "B")
             if 0 < seg.index < len(keys) and len(seg.frames[a]) >= 1}
    for capacity in sorted(sizes):
        path_solver(capacity, covariant=options.covariant, tol=options.tol,
                    max_iter=options.max_iter)


# ---------------------------------------------------------------------------------------------
# stage 2 and 3: the choice and the paths
# ---------------------------------------------------------------------------------------------
def _facings(actor, frames: np.ndarray) -> np.ndarray:
    g = np.asarray(actor.head.gaze, dtype=float)[frames][:, :2]
    n = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.where(n > 0, n, 1.0)


def _transitional_frames(plan: EditPlan) -> dict:
    """``{actor: [source frame]}``: the frames of every transitional segment and the key
    segments' frames beside them (the paths' boundary frames)."""
    keys = plan.timeline.keys
    needed: dict = {"A": [], "B": []}
    for seg in plan.timeline.transitionals:
        i = seg.index
        for a in ("A", "B"):
            needed[a].extend(np.asarray(seg.frames[a]).tolist())
            if i > 0:
                needed[a].append(int(keys[i - 1].frames[a][-1]))
            if i < len(keys):
                needed[a].append(int(keys[i].frames[a][0]))
    return needed


def _load_frame_shapes(plan: EditPlan, todo: dict, workers: int, report=None) -> dict:
    """`frame_shapes_of` of ``todo = {actor: (frames, cache key)}`` on `workers` processes."""
    from .volumes.frames import frame_shapes_of

    return frame_shapes_of({a: (plan.actors[a], fr) for a, (fr, _) in todo.items()},
                           workers=workers)


@contextlib.contextmanager
def _frame_store_beside(plan: EditPlan, needed: dict, cache: Cache, workers: int | None):
    """The `mhvcsp.volumes.frames.FrameStore` of the given source frames of each actor, loaded
    on a forked process (`mhvcsp.parallel.beside`, with the cores but one: the ``with`` body
    runs here meanwhile, on the other): each frame's meshes loaded once for its root, volume
    and part boxes, cached on disk when their files identify them; voxels on demand. Yields
    the function that waits for the store. With one worker (or no fork) they are loaded here
    when asked for."""
    from .parallel import beside, default_workers
    from .volumes.frames import FrameShape, FrameStore

    shapes: dict = {}
    todo: dict = {}     # actor -> (frames, cache key), loaded together below
    for a, frames in needed.items():
        frames = np.unique(np.asarray(frames, dtype=np.int64))
        act = plan.actors[a]
        files = [fingerprint(s, frames) for s in act.parts.values()]
        key = None
        if all(f is not None for f in files):
            key = Cache.key({"v": 5, "frame-shapes": a, "frames": frames.tolist(),
                             "files": files, "units": plan.script.units, "up": plan.script.up})
            hit = cache.load("frames", key)
            if hit is not None and len(hit["frames"]) == len(frames):
                parts = [str(p) for p in hit["parts"]]
                shapes[a] = {f: FrameShape(frame=f, root=hit["roots"][n],
                                           volume=float(hit["volumes"][n]),
                                           boxes={p: hit["boxes"][n, k] for k, p in enumerate(parts)},
                                           extents={p: hit["extents"][n, k]
                                                    for k, p in enumerate(parts)})
                             for n, f in enumerate(frames.tolist())}
                continue
        todo[a] = (frames, key)

    def store(loaded: dict):
        for a, (frames, key) in todo.items():
            shapes[a] = loaded[a]
            act = plan.actors[a]
            if key is not None:
                parts = list(act.parts)
                fl = frames.tolist()
                cache.save("frames", key, {
                    "frames": frames, "parts": np.array(parts),
                    "roots": np.stack([shapes[a][f].root for f in fl]),
                    "volumes": np.array([shapes[a][f].volume for f in fl]),
                    "boxes": np.stack([np.stack([shapes[a][f].boxes[p] for p in parts])
                                       for f in fl]),
                    "extents": np.stack([np.stack([shapes[a][f].extents[p] for p in parts])
                                         for f in fl])})
        return FrameStore(plan.actors, {a: shapes[a] for a in needed}, plan.pitch)

    if not todo:
        yield lambda: store({})
        return
    n = default_workers() if workers is None else int(workers)
    with beside(_load_frame_shapes, (plan, todo, max(1, n - 1)), workers=n) as loaded:
        yield lambda: store(loaded())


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
    frame_voxels: Any = None  # mhvcsp.volumes.frames.FrameStore: {actor: {source frame: FrameVoxels}}
    check: Any = None  # mhvcsp.overlap.TimelineCheck of every timeline frame
    collisions: list = field(default_factory=list)  # mhvcsp.avoid.SegmentAvoidance
    refined: list | None = None  # SearchResult per key on the fine grid ([grid] refine)
    refinement: dict | None = None  # what the refinement did: done, fine_poses per key, reason
    shifts: dict | None = None   # key index -> `choose_shifts` record (keys with a shift)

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
            add_shift_and_refined(entry, i, self.shifts, self.refined)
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
            "collisions": [c.to_json() for c in self.collisions],
            "choice": {"objective": self.objective, "cost": float(self.choice.cost),
                       **self.choice.objective.as_dict(),
                       "group_sizes": self.choice.group_sizes.tolist(),
                       "reduced_sizes": self.choice.reduced_sizes.tolist(),
                       **({"equally_good": {k: v for k, v in self.choice.equally_good.items()
                                            if k != "keys"}}
                          if self.choice.equally_good is not None else {}),
                       **self._family_json(),
                       **({"refinement": self.refinement} if self.refinement else {})},
            "metrics": quality_metrics(self),
            "timing": {k: round(float(v), 4) for k, v in self.timing.items()},
            "versions": versions(),
        }
        return out

    def _family_json(self) -> dict:
        """``{"family": [...]}``: per key the rows of solutions/NAME.csv that an equally good
        chain passes through (the exact family), how far they spread from their centre (mm,
        degrees) and the chosen pose's margin (grid steps, METHOD.md 7)."""
        fam, eg = self.choice.family, self.choice.equally_good or {}
        if fam is None:
            return {}
        margins = eg.get("margins") or [None] * len(fam)
        spread = eg.get("keys") or [{}] * len(fam)
        return {"family": [{"name": s.name, "poses": int(len(rows)), "margin": m,
                            **{k: sp[k] for k in ("spread_mm", "spread_deg") if k in sp},
                            "rows": [int(r) for r in rows]}
                           for s, rows, m, sp in zip(self.searches, fam, margins, spread)]}

    def write(self, out, *, meshes: bool = False, usd: bool = False) -> Path:
        """Write result.json, timeline.json, solutions/NAME.csv into `out` (atomically)."""
        from .io import atomic_output_dir

        with atomic_output_dir(out, keep=("cache", "renders")) as tmp:
            self.write_into(tmp, meshes=meshes, usd=usd)
        return Path(out).absolute()

    def solution_groups(self) -> dict[str, tuple[SolutionGroup, Any]]:
        """Key name -> (the group written to ``solutions/NAME.csv``, its ``dt`` column or None):
        a shifted key's group over every shift, else the search's group."""
        out = {}
        for i, s in enumerate(self.searches):
            shifted = self.shifts is not None and i in self.shifts
            out[s.name] = self.shifts[i]["group"] if shifted else (s.group, None)
        return out

    def write_into(self, folder: Path, *, meshes: bool = False, usd: bool = False,
                   solutions: bool = True) -> None:
        from .io import write_json

        folder = Path(folder)
        jobs = []
        if solutions:
            (folder / "solutions").mkdir(parents=True, exist_ok=True)
            jobs = [(group, folder / "solutions" / f"{name}.csv", dt)
                    for name, (group, dt) in self.solution_groups().items()]
            jobs += [(s.group, folder / "solutions" / f"{s.name}.refined.csv", None)
                     for s in self.refined or ()]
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
        write_json(folder / "result.json", write_csvs_beside(jobs, self.result_json))


def write_csvs_beside(jobs: list, summary: Callable[[], Any]) -> Any:
    """``SolutionGroup.to_csv`` of every ``(group, path, dt)`` job and ``summary()`` (result.json:
    its metrics cast rays, about 1.5 s on the paper workload) on forked processes, the summary
    and then the largest groups first (a million rows take about 2 s to format); the summary's
    value."""
    from .parallel import forked_map

    tasks = [summary] + [functools.partial(_write_one_csv, *j)
                         for j in sorted(jobs, key=lambda j: -len(j[0]))]
    return forked_map(_call, tasks, one_by_one=True)[0]


def _call(fn: Callable[[], Any]) -> Any:
    return fn()


def _write_one_csv(group, path, dt) -> None:
    group.to_csv(path, dt=dt)


def add_shift_and_refined(entry: dict, i: int, shifts: dict | None,
                           refined: list | None) -> None:
    """Key `i`'s ``chosen.dt`` and ``shift`` (a key with a shift) and ``refined`` (an edit that
    refined) added to its result.json entry `entry` (which has ``chosen``)."""
    if shifts is not None and i in shifts:
        rec = shifts[i]
        entry["chosen"]["dt"] = int(rec["dt"])
        entry["shift"] = {"dt": int(rec["dt"]), "equally_good": rec["equally_good"],
                          "candidates": rec["candidates"]}
    if refined is not None:
        r = refined[i].to_json()
        entry["refined"] = {n: r[n] for n in ("solutions", "survivors", "seconds")}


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
    shifted: dict | None = None,
) -> EditResult:
    """Choose one solution per key segment (DP) and optimise every transitional path.

    `shifted` (from `search_keys`) holds the searches of the keys with a ``shift``: their
    ``dt`` is chosen first (`choose_shifts`), and the plan's timeline follows it.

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
    for n, s in enumerate(searches):
        if len(s.group) == 0 and n not in (shifted or {}):
            raise NoSolutionError(
                f"key segment {s.name!r} has no solution: {s.explanation or 'no pose survived'}")
    options = path_options or plan.script.path
    lam = float(options.lam if lam is None else lam)

    progress("choose", 0, 1)
    t0 = time.perf_counter()
    shifts = None
    if shifted:
        problems, searches = list(problems), list(searches)
        shifts = choose_shifts(plan, problems, searches, shifted, lam=lam, anchor=anchor,
                                objective=objective)
        plan = shifted_plan(plan, {i: rec["dt"] for i, rec in shifts.items()})
        timing["shift_choice"] = time.perf_counter() - t0
        t0 = time.perf_counter()
    t_roots = time.perf_counter()
    with _frame_store_beside(plan, _transitional_frames(plan), cache, workers) as frame_store:
        timing["roots"] = time.perf_counter() - t_roots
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
        refined = refinement = None
        if _refines(plan):
            t0 = time.perf_counter()
            refined, choice, refinement = refine_keys(plan, problems, searches, choice, lam=lam,
                                                  anchor=anchor, objective=objective,
                                                  workers=workers, progress=progress,
                                                  forced=plan.script.grid.refine is True)
            timing["refine"] = time.perf_counter() - t0
        # the key frames' roots on a thread beside the paths, which run on one core (numpy's
        # casts and products there leave the interpreter free)
        key_roots = _on_thread(_key_frame_roots, plan.timeline, problems)
        t0 = time.perf_counter()
        frame_vox = frame_store()   # loaded beside the choice, on a core the DP leaves idle
        timing["roots"] += time.perf_counter() - t0

    tl = plan.timeline
    n = tl.n_frames
    edits = {a: np.zeros((n, 3)) for a in ("A", "B")}
    roots = {a: np.full((n, 3), np.nan) for a in ("A", "B")}
    key_edits = {"A": choice.edits_A, "B": choice.edits_B}
    for i, seg in enumerate(tl.keys):
        for a in ("A", "B"):
            edits[a][seg.start:seg.stop] = key_edits[a][i]

    keys = tl.keys
    t0 = time.perf_counter()
    outcomes = []
    collision_inputs: list = []  # (segment, {actor: path inputs}) for mhvcsp.avoid
    base_roots: dict = {}
    trans = [s for s in tl.transitionals]
    total = 2 * len(trans)
    done = 0
    for seg in trans:
        i = seg.index  # T_i lies between key i-1 and key i
        before = keys[i - 1] if i > 0 else None
        after = keys[i] if i < len(keys) else None
        collision_inputs.append((seg, {}))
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
            roots_ = np.stack([frame_vox.root(a, int(f)) for f in frames])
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
            if len(inner) and len(frames) > 2:
                collision_inputs[-1][1][a] = {"frames": frames, "roots": roots_,
                                              "facings": facings, "first": first,
                                              "before": before is not None,
                                              "after": after is not None, "path": path}
    progress("paths", total, total)
    for a, rows in key_roots.result().items():   # before any fork: the thread is done
        for seg in tl.keys:
            roots[a][seg.start:seg.stop] = rows[seg.start:seg.stop]
    timing["paths"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from .avoid import avoid_collisions, replace_paths

    collisions, replaced = avoid_collisions(plan, problems, frame_vox, collision_inputs, edits,
                                            options, workers=workers)
    outcomes = replace_paths(outcomes, replaced)
    retimed = [(next(s for s in trans if s.name == r.segment), r.retimed) for r in collisions
               if r.retimed]
    if retimed:  # [path] stretch re-timed an actor there: the timeline shows its new frames
        import dataclasses

        from .avoid import retimed_timeline

        for seg, rec in retimed:
            shown = np.asarray(rec["source_frames"], dtype=np.int64)
            tl = retimed_timeline(tl, rec["actor"], seg, shown)
            roots[rec["actor"]][seg.start:seg.stop] = np.stack(
                [frame_vox.root(rec["actor"], int(f)) for f in shown])
        plan = dataclasses.replace(plan, timeline=tl)
    timing["collisions"] = time.perf_counter() - t0
    transforms = {a: transform_4x4(edits[a]) for a in ("A", "B")}
    baseline = {}
    for a in ("A", "B"):
        moved = np.einsum("nij,nj->ni", transforms[a][:, :3, :3], roots[a]) + transforms[a][:, :3, 3]
        for seg in trans:
            part = base_roots.get((a, seg.index))
            if part is not None:
                moved[seg.start:seg.stop] = part
        baseline[a] = moved
    t0 = time.perf_counter()
    from .overlap import FrameSource, check_timeline

    check = check_timeline(FrameSource(tl, problems, frame_vox, plan.pitch), transforms,
                           plan.script.keys)
    timing["check"] = time.perf_counter() - t0
    return EditResult(plan=plan, problems=problems, searches=searches, choice=choice,
                      transitional=outcomes, transforms=transforms, timing=timing,
                      roots=roots, baseline_roots=baseline, objective=objective,
                      frame_voxels=frame_vox, check=check, collisions=collisions,
                      refined=refined, refinement=refinement, shifts=shifts)


def _key_frame_roots(timeline, problems: list) -> dict:
    """``{actor: (n_frames, 3) float}``, metres: at every frame of a key segment the root of
    the actor there, the centroid of its whole MHV's voxels occupied at that frame; NaN at
    the other frames."""
    roots = {a: np.full((timeline.n_frames, 3), np.nan) for a in ("A", "B")}
    for i, seg in enumerate(timeline.keys):
        for a, vol in (("A", problems[i].A), ("B", problems[i].B)):
            roots[a][seg.start:seg.stop] = frame_centroids(vol.whole)
    return roots


def frame_centroids(mhv) -> np.ndarray:
    """``(tau, 3) float``, metres: per frame of `mhv` (an `mhvcsp.volumes.mhv.MHV`) the
    centroid of the voxels occupied then (0 at a frame with none). The voxel indices are summed
    exactly, in integers (`mhvcsp.volumes.lut.frame_sums`, one compiled pass): every voxel adds
    its ``ijk`` from ``t_start`` to ``t_end``, and the few not occupied over that whole interval
    take back the frames they miss."""
    from .volumes.lut import frame_sums

    tau = int(mhv.tau)
    counts, sums = np.zeros(tau + 1, np.int64), np.zeros((tau + 1, 3), np.int64)
    frame_sums(np.ascontiguousarray(mhv.ijk, dtype=np.int32),
               np.ascontiguousarray(mhv.t_start, dtype=np.int32),
               np.ascontiguousarray(mhv.t_end, dtype=np.int32),
               np.ascontiguousarray(mhv.frames, dtype=np.uint64), counts, sums)
    counts, sums = counts[:tau], sums[:tau]
    out = (sums / np.maximum(counts, 1)[:, None] + 0.5) * float(mhv.pitch)
    out[counts == 0] = 0.0
    return out


def _on_thread(fn: Callable, *args) -> Future:
    """``fn(*args)`` started on a thread of its own; its `concurrent.futures.Future`
    (``.result()`` waits for the value and raises what `fn` raised)."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"mhvcsp-{fn.__name__}")
    try:
        return pool.submit(fn, *args)
    finally:
        pool.shutdown(wait=False)   # the thread ends when `fn` returns


def choose_shifts(plan: EditPlan, problems: list, searches: list, shifted: dict, *, lam: float,
                   anchor: str, objective: str, score=None) -> dict:
    """Choose ``dt`` of every key with a shift (METHOD.md section 7); `problems` and `searches`
    are updated in place to the chosen ``dt``.

    Key by key in script order, each ``dt`` with solutions is scored by the optimum of the
    whole chain (the DP with the other keys as chosen so far); the ``dt`` within the tie
    (``step_xy**2``) of the best form the equally good shifts, and the one deepest inside them
    is taken: the margin rule along ``dt`` (one frame one step; a shift outside ``[lo, hi]`` or
    without an equally good chain is outside), ties to the smallest ``|dt|``, then the smaller.
    Returns per key index ``{"dt", "equally_good", "candidates": [{"dt", "solutions",
    "seconds", "optimum"}], "group": (SolutionGroup of every dt, (n,) dt)}``.
    `score(problems, searches, dts)`, when given, is the optimum of the whole choice instead of
    the two-actor DP's (a scene's, `mhvcsp.scene`; `dts` the shift of every key scored so far,
    this one's included), or None when that ``dt`` leaves no choice.
    """
    from .choice import choose_solutions
    from .search import SolutionGroup

    tie = float(plan.script.grid.step_xy) ** 2
    out, dts = {}, {}
    for n in sorted(shifted):
        alts = shifted[n]
        cands, optima = [], {}
        for dt, p, r in alts:
            entry = {"dt": int(dt), "solutions": len(r.group), "seconds": round(r.seconds, 6)}
            if len(r.group):
                probs = list(problems)
                probs[n] = p
                if score is not None:
                    trial = list(searches)
                    trial[n] = r
                    value = score(probs, trial, {**dts, n: int(dt)})
                    if value is not None:
                        optima[dt] = entry["optimum"] = float(value)
                    cands.append(entry)
                    continue
                groups = [s.group for s in searches]
                groups[n] = r.group
                c = choose_solutions(
                    groups, np.stack([q.A.root for q in probs]), np.stack([q.B.root for q in probs]),
                    np.stack([q.A.facing for q in probs]), np.stack([q.B.facing for q in probs]),
                    lam=lam, anchor=anchor, objective=objective,
                    step_xy=float(plan.script.grid.step_xy))
                optima[dt] = float((c.equally_good or {}).get("optimum", c.cost))
                entry["optimum"] = optima[dt]
            cands.append(entry)
        if not optima:
            raise NoSolutionError(f"key segment {searches[n].name!r} has no solution at any "
                                  f"shift: {searches[n].explanation or 'no pose survived'}")
        best = min(optima.values())
        good = sorted(dt for dt, v in optima.items() if v <= best + tie)
        all_dt = [a[0] for a in alts]
        outside = [d for d in range(min(all_dt) - 1, max(all_dt) + 2) if d not in good]
        dt = max(good, key=lambda d: (min(abs(d - o) for o in outside), -abs(d), -d))
        pick = next(a for a in alts if a[0] == dt)
        problems[n], searches[n] = pick[1], pick[2]
        dts[n] = int(dt)
        with_rows = [a for a in alts if len(a[2].group)]
        cols = {c: np.concatenate([getattr(a[2].group, c) for a in with_rows])
                for c in ("x", "y", "phi", "L", "theta_A", "theta_B")}
        dts = np.concatenate([np.full(len(a[2].group), a[0], np.int64) for a in with_rows])
        out[n] = {"dt": int(dt), "equally_good": [int(d) for d in good], "candidates": cands,
                  "group": (SolutionGroup(**cols), dts)}
    return out


AUTO_REFINE_MAX_POSES = 1_000_000
"""Fine grid poses of one key's refinement region above which the default refinement
(``[grid] refine`` not given) is skipped: a family that broad is ambiguous in the data itself,
so a finer grid costs minutes without pinning the placement (the demo's regions are 1.6-3.1
million poses a key; the paper workload's, which its 9 keys pin, 46-152 thousand in the
search window). ``refine = true`` refines whatever the size."""


def fine_regions(problems: list, searches: list, choice) -> list:
    """Per key the `mhvcsp.search.refine.FineRegion` `refine_keys` searches: within one coarse
    step of the key's equally good poses of `choice` (the chosen one without a family)."""
    from .search.refine import fine_region

    regions = []
    for i, s in enumerate(searches):
        rows = (np.asarray(choice.family[i]) if choice.family is not None
                else np.array([choice.indices[i]]))
        g = s.group
        regions.append(fine_region(g.k[rows], g.i[rows], g.j[rows], problems[i].n_rotations))
    return regions


def refine_keys(plan: EditPlan, problems: list, searches: list, choice, *, lam: float, anchor: str,
            objective: str, workers: int | None, progress: Progress, forced: bool = False,
            chooser=None):
    """Sub-grid refinement (METHOD.md section 7): every key searched again on the grid a quarter
    of ``step_xy`` and ``step_deg`` within one coarse step of its equally good poses (the chosen
    one without a family), and the choice made again on the refined groups. Unless `forced`,
    skipped when a key's region exceeds `AUTO_REFINE_MAX_POSES`. Returns ``(refined
    SearchResults or None, Choice, {"done", "fine_poses", "reason"?})``. `chooser(refined)`,
    when given, makes the choice on the refined groups instead of `choose_solutions` (a scene's,
    `mhvcsp.scene.refine_scene`; `choice` then needs only ``family`` and ``indices``)."""
    from .choice import choose_solutions
    from .parallel import forked_map
    from .search.handoff import hand_back, handoff_folder, take_back
    from .search.refine import FACTOR, estimated_seconds, refine

    # what the coarse searches prepared and the fine ones reuse, let go once used (or skipped)
    shared = [None if s.prepared is None else s.prepared.take() for s in searches]
    regions = fine_regions(problems, searches, choice)
    sizes = [int(r.poses) for r in regions]
    if not forced and max(sizes) > AUTO_REFINE_MAX_POSES:
        broad = [p.name for p, n in zip(problems, sizes) if n > AUTO_REFINE_MAX_POSES]
        return None, choice, {
            "done": False, "fine_poses": sizes,
            "reason": (f"skipped: the equally good family of {', '.join(broad)} spans more than "
                       f"{AUTO_REFINE_MAX_POSES:,} fine grid poses, too broad for a finer grid "
                       f"to pin; [grid] refine = true refines anyway")}
    progress("refine", 0, len(problems))
    # the dearest first (`estimated_seconds`), each key to the first free worker, so the last
    # is a quick one
    cost = [estimated_seconds(p, r) for p, r in zip(problems, regions)]
    order = sorted(range(len(problems)), key=lambda n: (-cost[n], n))
    with _frozen_heap(), handoff_folder() as folder:
        # the refined groups (48 MB on the paper workload) come back through shared memory
        done = forked_map(lambda n: hand_back(refine(problems[n], regions[n], shared=shared[n]),
                                              folder), order, workers, one_by_one=True)
        shared.clear()
        refined = [take_back(r) for _, r in sorted(zip(order, done), key=lambda t: t[0])]
        progress("refine", len(problems), len(problems))
        for r in refined:
            if len(r.group) == 0:   # cannot happen: the coarse solutions are on the fine grid
                raise NoSolutionError(
                    f"key segment {r.name!r} has no solution on the refined grid")
        fine = chooser(refined) if chooser is not None else choose_solutions(
            [r.group for r in refined],
            np.stack([p.A.root for p in problems]), np.stack([p.B.root for p in problems]),
            np.stack([p.A.facing for p in problems]), np.stack([p.B.facing for p in problems]),
            lam=lam, anchor=anchor, objective=objective,
            step_xy=float(plan.script.grid.step_xy) / FACTOR,
            step_deg=float(plan.script.grid.step_deg) / FACTOR,
        )
    return refined, fine, {"done": True, "fine_poses": sizes}


@contextlib.contextmanager
def _frozen_heap():
    """The objects alive on entry moved out of the cyclic garbage collector's reach until the
    exit (`gc.freeze`): its full passes during the refinement, here and in the workers forked
    from here (where walking them also copies their pages), no longer walk the whole edit's
    heap (measured: about 12 % of the stage's CPU). Nothing frozen is lost: `gc.unfreeze` puts
    it back in the oldest generation."""
    import gc

    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def edit(script, *, anchor: str = "A", objective: str = "relative", workers: int | None = None,
         client=None, cache: Cache | None = None, path_options=None, hold_frames: bool = False,
         progress: Progress = _noop) -> EditResult:
    """The whole edit of a script (an `EditScript` or a TOML path), in memory; `hold_frames`:
    the plan's actors keep every frame read (`mhvcsp.inputs.actors.load_actor`)."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    plan = plan_edit(script, hold_frames=hold_frames)
    if not plan.script.is_pair:
        from .errors import ScriptError

        raise ScriptError(f"{plan.script.source}: is a scene of {len(plan.script.actors)} actors "
                          f"({', '.join(plan.script.actors)}); edit it with mhvcsp.scene."
                          f"edit_scene (mhvcsp edit does)")
    timing["load"] = time.perf_counter() - t0
    shifted: dict = {}
    cache = cache or Cache(None)
    with cache.writing_behind():   # the MHVs and groups cached beside the stages
        searches, problems = search_keys(plan, cache=cache, workers=workers, client=client,
                                         progress=progress, timing=timing, shifted=shifted,
                                         path_options=path_options or plan.script.path)
        result = assemble(plan, problems, searches, anchor=anchor, objective=objective,
                          path_options=path_options, cache=cache, workers=workers,
                          progress=progress, timing=timing, shifted=shifted)
    timing["total"] = time.perf_counter() - t0
    return result


def run_edit(script_path, out, *, anchor: str = "A", objective: str = "relative",
             workers: int | None = None, client=None, meshes: bool = False, usd: bool = False,
             hold_frames: bool = False, solutions: bool = True,
             progress: Progress = _noop) -> EditResult:
    """`mhvcsp edit`: the edit with its cache in ``out/cache``, written atomically to `out`
    (`hold_frames` as in `edit`; without `solutions` no ``solutions/*.csv``, for a caller that
    keeps the groups in memory, as the demo does).

    Everything, the cache included, is built in a temporary folder beside `out` that replaces it
    at the end; an earlier run's cache is read, and its entries carried over. An interrupted or
    failed run leaves `out` exactly as it was.
    """
    from .io import atomic_output_dir, check_output_dir

    out = check_output_dir(out)
    with atomic_output_dir(out, keep=("renders",)) as tmp:
        cache = Cache(tmp / "cache", previous=out / "cache")
        with cache.writing_behind():   # the last entries written beside the result's files
            result = edit(script_path, anchor=anchor, objective=objective, workers=workers,
                          client=client, cache=cache, hold_frames=hold_frames,
                          progress=progress)
            result.write_into(tmp, meshes=meshes, usd=usd, solutions=solutions)
        cache.adopt_previous()
    return result
