"""The edit of a multi-party scene: three or more actors, each key between two of them (issue 18).

The stages are the two-actor edit's (`mhvcsp.edit`), for every actor:

1. the plan and its timeline (`mhvcsp.plan`, `mhvcsp.timeline.build_scene_timeline`);
2. one search per key segment, for the pose of its second actor relative to its first, the
   two-actor search unchanged (`mhvcsp.edit.search_keys`);
3. the choice over the graph of keys between actors (`mhvcsp.choice.scene.choose_scene`: one
   exact chain per placed actor, cycles checked against the composition), with fidelity against
   the actors already placed (`fidelity_filter`: in each key, the solutions that would put the
   actor being placed into an actor placed before it and not in the key, body/body in some
   frame of the key, are dropped: lazily, the chain is solved, its chosen rows and equally
   good family tested, the failing ones dropped and the chain solved again until they pass);
4. every actor's transform per timeline frame: at its keys the chosen edit; in each of its own
   transitional segments between two keys the path NLP of METHOD.md 8 (`mhvcsp.paths.
   transitional_path`, per actor, from the frame roots and facings, the two key edits fixed;
   an empty one reports its jump), carried rigidly before its first and after its last key
   (`scene_paths`; while the choice is made, a placed actor's transitions are taken as the
   linear blend of its key edits, `_span_edits`);
5. collision-free transitions for every pair (`avoid_scene`): where two actors overlap in a
   frame where one of them is in transition, the transitions in progress at the same time are
   re-solved together (`mhvcsp.collisions.joint_paths`) with non-penetration constraints
   between every such pair, actors fixed there (in a key, the anchor) as obstacles; a rigid
   head or tail that collides is re-solved the same way, free but for its key's frame
   (`scene_ends`);
6. the check of every pair of actors in every timeline frame (`check_scene`): the overlap
   volume of its forbidden parts on the edited frames, at the MHV pitch: in a key, its own
   ``forbid`` for its two actors; every other pair, and every pair outside keys, body/body.

Time shifts (``shift``) and sub-grid refinement (``refine = true``) are those of two actors,
scored and chosen over the whole scene (`scene_shifts`, `refine_scene`, README "Time shifts and
sub-grid refinement in a scene"); refinement is not on by default (`SCENE_REFINE_OFF`).

Not yet (issue 18): a refinement that improves a scene (`SCENE_REFINE_OFF` says why it is not
on by default). A two-actor script goes to `mhvcsp.edit` as before.

    from mhvcsp.scene import edit_scene
    result = edit_scene("group/edit.toml")
    result.write("run")    # result.json, timeline.json, solutions/NAME.csv
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .cache import Cache
from .errors import NoSolutionError
from .io import versions

__all__ = ["SceneResult", "scene_keys", "choose", "refine_scene", "fidelity_filter", "scene_transforms",
           "check_scene", "avoid_scene", "watch_report", "WatchWarning", "placement_truth",
           "edit_scene", "run_scene_edit", "scene_shifts", "scene_ends"]


def scene_keys(plan, problems: list, searches: list) -> list:
    """The `SceneKey` of every key segment (script order) from its problem and search."""
    from .choice.scene import SceneKey

    out = []
    for spec, seg, p, s in zip(plan.script.keys, plan.timeline.keys, problems, searches):
        out.append(SceneKey(name=spec.name, between=spec.between, group=s.group,
                            roots=(p.A.root, p.B.root), facings=(p.A.facing, p.B.facing),
                            time=float(seg.start)))
    return out


def choose(plan, problems: list, searches: list, *, lam: float | None = None,
           cycles: str = "error", fidelity: bool = True, workers: int | None = None,
           lazy: bool = True, exclude=None, factor: int = 1):
    """The `SceneChoice` of a scene's searches (the relative objective, the margin rule); with
    `fidelity`, no actor placed into one placed before it in a key they do not share
    (`fidelity_filter`, or the `exclude` given), tested on the rows the choice reaches (`lazy`,
    `choose_scene`) or on every row first. `factor`: the groups lie on the grid `factor` times
    finer than the script's (refined, `refine_scene`); a cycle closes within the same distance,
    `factor` fine steps."""
    from .choice.scene import choose_scene

    for s in searches:
        if len(s.group) == 0:
            raise NoSolutionError(f"key segment {s.name!r} has no solution: "
                                  f"{s.explanation or 'no pose survived'}")
    grid = plan.script.grid
    if fidelity and exclude is None:
        exclude = fidelity_filter(plan, problems, workers=workers)
    return choose_scene(scene_keys(plan, problems, searches), plan.script.actor_names,
                        anchor=plan.script.anchor,
                        lam=float(plan.script.path.lam if lam is None else lam),
                        step_xy=float(grid.step_xy) / factor,
                        step_deg=float(grid.step_deg) / factor, cycles=cycles,
                        cycle_steps=float(factor), exclude=exclude if fidelity else None,
                        lazy=lazy)


SCENE_REFINE_OFF = ("not by default in a scene ([grid] refine = true refines): where a key's "
                    "equally good family is broad, the margin rule on the refined groups is "
                    "drawn to the centre of the refinement region, not of the group, and the "
                    "placement moves away from the truth (mhvcsp synth --actors 3 --size paper, "
                    "seeds 13, 17, 11, 5: median 6.9, 10.9, 16.7, 23.6 mm coarse, 30.6, 15.9, "
                    "20.0, 26.1 mm refined)")
"""Why a scene is not refined unless its script says ``refine = true`` (`refine_scene`)."""


def refine_scene(plan, problems: list, searches: list, choice, *, cycles: str = "error",
                 exclude=None, workers: int | None = None, progress=None):
    """Sub-grid refinement of a scene (METHOD.md 7; module docstring, 3): every key searched
    again on the grid a quarter of ``step_xy`` and ``step_deg`` within one coarse step of its
    equally good family (`SceneChoice.family`), by the two-actor driver (`mhvcsp.edit.refine_keys`:
    skipped as there when a key's region is too broad and ``[grid] refine`` is not given), and
    the scene's choice made again on the refined groups (`choose` on the fine grid, `exclude`
    the fidelity filter). Returns ``(refined SearchResults or None, SceneChoice, {"done",
    "fine_poses", "reason"?})``."""
    from .edit import refine_keys
    from .search.refine import FACTOR

    refined, fine, rec = refine_keys(
        plan, problems, searches, choice, lam=float(plan.script.path.lam),
        anchor=plan.script.anchor, objective="relative", workers=workers,
        progress=progress or (lambda stage, done, total: None),
        forced=plan.script.grid.refine is True,
        chooser=lambda found: choose(plan, problems, found, cycles=cycles, exclude=exclude,
                                     workers=workers, factor=FACTOR))
    return refined, (choice if refined is None else fine), rec


def scene_shifts(plan, problems: list, searches: list, shifted: dict, *,
                 cycles: str = "error"):
    """Choose ``dt`` of every key with a ``shift`` (METHOD.md 7, as the two-actor
    `mhvcsp.edit.choose_shifts`: key by key in script order, each ``dt`` scored by the optimum
    of the whole scene's choice with the other keys as chosen so far, the equally good shifts
    within ``step_xy**2`` of the best, the deepest of them taken); the scene's optimum is the sum
    of its chains' optima (`choose` on the timeline of those shifts, without the fidelity filter
    against third actors, which the final choice applies), and a ``dt`` whose keys form an
    inconsistent cycle has none. `shifted` as `mhvcsp.edit.search_keys` fills it. Returns
    ``(plan, problems, searches, shifts)``: the plan whose timeline follows the chosen shifts,
    the lists at the chosen ``dt``, and per key index the `choose_shifts` record."""
    import warnings

    from .choice.scene import CycleError, CycleWarning
    from .edit import choose_shifts
    from .plan import shifted_plan

    problems, searches = list(problems), list(searches)
    failed: list = []

    def score(probs, trial, dts):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CycleWarning)
                c = choose(shifted_plan(plan, dts), probs, trial, fidelity=False, cycles=cycles)
        except CycleError as exc:
            failed.append(exc)
            return None
        return sum(float((ch.equally_good or {}).get("optimum", ch.cost))
                   for ch in c.chains.values())

    try:
        shifts = choose_shifts(plan, problems, searches, shifted, lam=float(plan.script.path.lam),
                                anchor=plan.script.anchor, objective="relative", score=score)
    except NoSolutionError:
        if failed:   # every shift with solutions closes a cycle inconsistently: say that
            raise failed[-1] from None
        raise
    return (shifted_plan(plan, {i: rec["dt"] for i, rec in shifts.items()}), problems,
            searches, shifts)


def _blend(e0: np.ndarray, e1: np.ndarray, pivot: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Edits ``(n, 3)`` between `e0` and `e1`: `pivot` (2,) moves along the straight line
    between its two edited places, the turn goes proportionally (weights `w` (n,) in [0, 1])."""
    from .geometry.rigid import apply_edit, rotate_2d, wrap_deg

    p0, p1 = apply_edit(e0, pivot), apply_edit(e1, pivot)
    phi = e0[0] + w * wrap_deg(e1[0] - e0[0])
    pos = (1 - w)[:, None] * p0 + w[:, None] * p1
    return np.column_stack([phi, pos - rotate_2d(np.broadcast_to(pivot, pos.shape), phi)])


def _volume(plan, problems: list, key: int, actor: str):
    """`actor`'s `ActorVolumes` in key `key` (one of its two actors)."""
    p = problems[key]
    return p.A if plan.script.keys[key].between[0] == actor else p.B


def _span_edits(plan, problems: list, sp, edit) -> np.ndarray:
    """(sp.length, 3) edits of one actor's span (`mhvcsp.timeline.Span`), `edit(key)` giving
    its edit at each of its keys (module docstring, 4)."""
    tl = plan.timeline
    if sp.kind == "key":
        return np.tile(edit(sp.key), (sp.length, 1))
    ends = [k for k in (sp.before, sp.after) if k is not None]
    if len(ends) == 1 or sp.length == 0:
        return np.tile(edit(ends[0]), (sp.length, 1))
    k0, k1 = sp.before, sp.after
    t0, t1 = tl.keys[k0].stop - 1, tl.keys[k1].start
    w = (np.arange(sp.start, sp.stop) - t0) / float(t1 - t0)
    pivot = np.asarray(_volume(plan, problems, k1, sp.actor).root)[:2]
    return _blend(edit(k0), edit(k1), pivot, w)


def scene_transforms(plan, problems: list, choice, paths: dict | None = None) -> dict:
    """Per actor ``(n_frames, 4, 4)`` float: the transform of each timeline frame's mesh
    (metres, z up, the actor's capture coordinates) into the scene (module docstring, 4).
    `paths` (`scene_paths`) gives the transitional segments' edits; without it they are the
    linear blend of the key edits around them."""
    from .geometry.rigid import transform_4x4

    tl = plan.timeline
    out = {}
    for a in plan.script.actor_names:
        edits = np.zeros((tl.n_frames, 3))
        for sp in tl.spans(a):
            edits[sp.start:sp.stop] = _span_edits(plan, problems, sp,
                                                  lambda k, a=a: choice.edit(a, k))
            done = (paths or {}).get((a, sp.start, sp.stop))
            if done is not None and sp.length:
                edits[sp.start:sp.stop] = done["edits"]
        out[a] = transform_4x4(edits)
    return out


def scene_voxels(plan, *, workers: int | None = None) -> dict:
    """``{actor: {source frame: FrameVoxels}}`` of every frame the timeline shows."""
    from .volumes.frames import frame_voxels

    return {a: frame_voxels(plan.actors[a], plan.timeline.source[a], pitch=plan.pitch,
                            workers=workers) for a in plan.script.actor_names}


def scene_paths(plan, choice, voxels: dict) -> dict:
    """The path NLP of every actor's transitional segment between two of its keys (METHOD.md
    8, without the non-penetration constraints): ``{(actor, start, stop): {"edits" (length, 3),
    "path": PathResult, "before", "after"}}`` keyed by the span's timeline frames."""
    from .paths import transitional_path

    tl = plan.timeline
    out = {}
    for a in plan.script.actor_names:
        gaze = np.asarray(plan.actors[a].head.gaze, dtype=float)[:, :2]
        for sp in tl.spans(a):
            if sp.kind != "transitional" or sp.before is None or sp.after is None:
                continue
            frames = np.r_[tl.source[a][tl.keys[sp.before].stop - 1],
                           tl.source[a][sp.start:sp.stop], tl.source[a][tl.keys[sp.after].start]]
            roots = np.stack([voxels[a][int(f)].root for f in frames])
            f = gaze[frames]
            f = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
            path = transitional_path(roots, f, edit_before=choice.edit(a, sp.before),
                                     edit_after=choice.edit(a, sp.after), options=plan.script.path)
            out[(a, sp.start, sp.stop)] = {"edits": path.edits[1:-1], "path": path,
                                           "before": sp.before, "after": sp.after,
                                           "roots": roots, "facings": f,
                                           "offset": sp.start - 1, "inner": (1, len(frames) - 1),
                                           "fixed": (True, True)}
    return out


def scene_ends(plan, choice, voxels: dict) -> dict:
    """Every actor's rigid head and tail (its transitional span before its first or after its
    last key), as `scene_paths` gives a transition: ``{(actor, start, stop): {"edits" (length,
    3), "path", "before", "after", "roots", "facings", "offset", "inner", "fixed"}}``, the path
    the key's edit carried rigidly (`mhvcsp.paths.carry_path`, the edits `scene_transforms`
    gives it without one) over the span's frames and the key's frame beside it (``fixed``: only
    that one); for `avoid_scene` to bend where it collides."""
    from .paths import transitional_path

    tl = plan.timeline
    out = {}
    for a in plan.script.actor_names:
        gaze = np.asarray(plan.actors[a].head.gaze, dtype=float)[:, :2]
        for sp in tl.spans(a):
            if sp.kind != "transitional" or sp.length == 0 or \
                    (sp.before is None) == (sp.after is None):
                continue
            inner = tl.source[a][sp.start:sp.stop]
            if sp.before is not None:    # a tail: the key's last frame, then the span
                frames = np.r_[tl.source[a][tl.keys[sp.before].stop - 1], inner]
                offset, lo, fixed = sp.start - 1, 1, (True, False)
            else:                        # a head: the span, then the key's first frame
                frames = np.r_[inner, tl.source[a][tl.keys[sp.after].start]]
                offset, lo, fixed = sp.start, 0, (False, True)
            roots = np.stack([voxels[a][int(f)].root for f in frames])
            f = gaze[frames]
            f = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
            key = sp.before if sp.before is not None else sp.after
            path = transitional_path(roots, f, edit_before=choice.edit(a, key) if fixed[0]
                                     else None, edit_after=None if fixed[0]
                                     else choice.edit(a, key), options=plan.script.path)
            out[(a, sp.start, sp.stop)] = {"edits": path.edits[lo:lo + sp.length], "path": path,
                                           "before": sp.before, "after": sp.after,
                                           "roots": roots, "facings": f, "offset": offset,
                                           "inner": (lo, lo + sp.length), "fixed": fixed}
    return out


def _pair_forbid(plan, a: str, b: str, key: int):
    """The forbidden part pairs ``(a part, b part)`` of actors `a`, `b` in a timeline frame of
    key `key` (-1: no key): the key's own ``forbid`` for its two actors, else body/body."""
    from .overlap import DEFAULT_PAIRS

    spec = plan.script.keys[key] if key >= 0 else None
    if spec is not None and set(spec.between) == {a, b}:
        return spec.forbid if spec.between == (a, b) else tuple((pb, pa) for pa, pb in spec.forbid)
    return DEFAULT_PAIRS


class _PairOverlap:
    """The overlap volume (m^3) of two placed actors at a timeline frame (`check_scene`)."""

    def __init__(self, plan, voxels: dict):
        tl = plan.timeline
        self.plan, self.vox, self.memo = plan, voxels, {}
        self.key_of = np.full(tl.n_frames, -1, np.int64)
        for i, seg in enumerate(tl.keys):
            self.key_of[seg.start:seg.stop] = i

    def runs(self, a, t, part):
        from .volumes.frames import runs_of

        f = int(self.plan.timeline.source[a][t])
        if (a, f, part) not in self.memo:
            fv = self.vox[a][f]
            self.memo[(a, f, part)] = runs_of(fv.voxels(None)) if part is None else fv.runs[part]
        return self.memo[(a, f, part)]

    def __call__(self, a, b, t, transforms) -> float:
        from .geometry.interpenetration import voxel_overlap

        plan, pitch, vol = self.plan, self.plan.pitch, 0.0
        for pa, pb in _pair_forbid(plan, a, b, int(self.key_of[t])):
            if (pa is not None and pa not in plan.actors[a].parts) or \
                    (pb is not None and pb not in plan.actors[b].parts):
                continue
            n = voxel_overlap(self.runs(a, t, pa), transforms[a][t], self.runs(b, t, pb),
                              transforms[b][t], pitch)
            vol = max(vol, n * pitch ** 3)
        return vol


AVOID_ROUNDS = 8
"""Re-solves of the scene's transitions at most (`avoid_scene`)."""

AVOID_NEIGHBOURS = 3
"""Frames on each side of an overlapping frame that are constrained too."""


def avoid_scene(plan, problems: list, choice, voxels: dict, paths: dict, *,
                tolerance_m3: float | None = None, ends: dict | None = None
                ) -> tuple[dict, list]:
    """Make the scene's transitions collision-free for every pair of actors where the roots can
    do it (METHOD.md 8, pairwise; the two-actor `mhvcsp.avoid`, generalised).

    Every timeline frame where an actor is in a transitional segment of `paths` (between two of
    its keys) is checked against every other actor (`_PairOverlap`: body/body outside a key
    shared by the pair). Where a pair overlaps, the transitions of the actors in transition at
    that frame are re-solved together (`mhvcsp.collisions.joint_paths`), one NLP per connected
    set of transitions (two transitions are connected by a constrained pair of frames), with
    non-penetration constraints between body proxies on the overlapping frames and their
    neighbours; an actor fixed at a frame (in a key segment, the anchor, a rigid head or tail)
    is an obstacle there. Overlaps left after a solve raise the clearance targets (up to the
    script's ``path.clearance``) or join the constrained set, up to `AVOID_ROUNDS` times; the
    best round (least overlap) is kept. Paths that never overlap are kept exactly. `ends`
    (`scene_ends`): the rigid heads and tails are checked and re-solved the same way (free but
    for their key's frame; carried rigidly until then).

    Returns
    -------
    (paths, reports)
        `paths` with the re-solved transitions swapped in, and the heads and tails that were
        re-solved added, and per connected set one report (``result.json``'s ``"collisions"``).
    """
    from .collisions import fit_proxy, joint_paths, proxy_gaps
    from .overlap import DEFAULT_PAIRS, TOLERANCE_M3

    opt = plan.script.path
    ends = ends or {}
    if not opt.collisions or not (paths or ends):
        return paths, []
    start = {**paths, **ends}
    tol = TOLERANCE_M3 if tolerance_m3 is None else float(tolerance_m3)
    tl, pitch = plan.timeline, plan.pitch
    actors = plan.script.actor_names
    free: dict = {}   # (actor, timeline frame) -> span key of its optimised transition
    for span in start:
        for t in range(span[1], span[2]):
            free[(span[0], t)] = span
    overlap = _PairOverlap(plan, voxels)
    (part_a, part_b), = DEFAULT_PAIRS
    proxy_memo: dict = {}

    def proxy(a, t):
        f = int(tl.source[a][t])
        if (a, f) not in proxy_memo:
            proxy_memo[(a, f)] = fit_proxy(voxels[a][f].runs[part_a], pitch)
        return proxy_memo[(a, f)]

    def frames_of(span):
        return range(span[1], span[2])

    def bad_pairs(current):
        transforms = scene_transforms(plan, problems, choice, current)
        out, seen = {}, set()
        for (a, t) in sorted(free, key=lambda k: (k[1], k[0])):
            for b in actors:
                if b == a or (min(a, b), max(a, b), t) in seen:
                    continue
                seen.add((min(a, b), max(a, b), t))
                if part_b not in plan.actors[b].parts or part_a not in plan.actors[a].parts:
                    continue
                v = overlap(a, b, t, transforms)
                if v > tol:
                    out[(a, b, t) if (b, t) not in free or a < b else (b, a, t)] = v
        return out, transforms

    def name(span):
        return f"{span[0]}:{span[1]}"

    def placed_gap(a, b, t, current, transforms):
        def frame(x):
            if (x, t) in free:
                rec = current[free[(x, t)]]
                j = t - rec["offset"]
                return (rec["roots"][j], rec["facings"][j], rec["path"].roots[j],
                        rec["path"].facings[j])
            return None
        fa, fb = frame(a), frame(b)
        pa, pb = proxy(a, t), proxy(b, t)
        if fb is None:
            return proxy_gaps(pa, fa, _placed_proxy(pb, transforms[b][t]),
                              ((0.0, 0.0), (1.0, 0.0), (0.0, 0.0), (1.0, 0.0)))
        return proxy_gaps(pa, fa, pb, fb)

    def step(volume):  # how much farther apart: about the overlap's depth, two voxels at least
        return max(2 * pitch, float(volume) ** (1 / 3))

    bad, transforms = bad_pairs(start)
    if not bad:
        return paths, []
    before = dict(bad)
    clear = float(opt.clearance)
    constrained: dict = {}

    def constrain(a, b, t, v, current, transforms, first: bool):
        width = AVOID_NEIGHBOURS if first else 1
        raised = False
        for u in range(t - width, t + width + 1):
            if (a, u) not in free and (b, u) not in free:
                continue
            x, y = (a, b) if (a, u) in free else (b, a)
            if (y, u) in free and (x, u) in free and y < x:
                x, y = y, x
            now = placed_gap(x, y, u, current, transforms)
            k = (x, y, u)
            if first:
                want = now + (step(v) if u == t else 0.5 * step(v))
                want = min(clear, max(constrained.get(k, -np.inf), want))
            else:
                want = min(clear, max(constrained.get(k, -np.inf), now) + step(v))
            if want > constrained.get(k, -np.inf) + 1e-9:
                constrained[k] = want
                raised = True
        return raised

    for (a, b, t), v in bad.items():
        constrain(a, b, t, v, start, transforms, True)
    current = dict(start)
    best, best_vol, rounds, status = dict(start), float(sum(bad.values())), 0, {}
    remaining = dict(bad)
    solvers: dict = {}
    for rounds in range(1, AVOID_ROUNDS + 1):
        comps = _components(constrained, free)
        for comp in comps:
            spans = sorted(comp)
            segs, prox, obst, cons = {}, {}, {}, {}
            for sp in spans:
                rec = current[sp]
                m = len(rec["roots"]) - 1
                fixed = np.zeros(m + 1, bool)
                fixed[[0, m]] = rec["fixed"]
                segs[name(sp)] = {"roots": rec["roots"], "facings": rec["facings"],
                                  "fixed": fixed, "offset": rec["offset"],
                                  "start_roots": rec["path"].roots[:, :2],
                                  "start_facings": rec["path"].facings}
                prox[name(sp)] = {}
            for (x, y, u), c in constrained.items():
                if free.get((x, u)) not in comp:
                    continue
                nx = name(free[(x, u)])
                prox[nx][u] = proxy(x, u)
                if (y, u) in free:
                    ny = name(free[(y, u)])
                    prox[ny][u] = proxy(y, u)
                else:
                    ny = f"{y}@fixed"
                    obst.setdefault(ny, {})[u] = _placed_proxy(proxy(y, u), transforms[y][u])
                cons[(nx, ny, u)] = c
            key = tuple(spans)
            res = joint_paths(segs, prox, cons, options=opt, cache=solvers.setdefault(key, {}),
                              obstacles=obst)
            status[key] = res.status
            for sp in spans:
                p = res.paths[name(sp)]
                lo, hi = current[sp]["inner"]
                current[sp] = {**current[sp], "edits": p.edits[lo:hi], "path": p}
        still, transforms = bad_pairs(current)
        vol = float(sum(still.values()))
        if vol < best_vol:
            best, best_vol, remaining = dict(current), vol, still
        if not still:
            break
        raised = False
        for (a, b, t), v in still.items():
            first = not any(k[2] == t and {k[0], k[1]} == {a, b} for k in constrained)
            raised |= constrain(a, b, t, v, current, transforms, first)
        if not raised:
            break
    reports = []
    solved = set()
    for comp in _components(constrained, free):
        spans = sorted(comp)
        solved |= set(spans)
        f0 = {sp: float(start[sp]["path"].objective) for sp in spans}
        f1 = {sp: float(best[sp]["path"].objective) for sp in spans}

        def touch(k):
            return free.get((k[0], k[2])) in comp or free.get((k[1], k[2])) in comp

        reports.append({
            "segments": [{"actor": sp[0], "frames": {"timeline": [sp[1], sp[2]]},
                          "objective": {"unconstrained": f0[sp], "constrained": f1[sp]}}
                         for sp in spans],
            "overlapping_before": [{"pair": f"{k[0]}-{k[1]}", "frame": k[2], "volume_m3": v}
                                   for k, v in sorted(before.items(), key=lambda kv: kv[0][2])
                                   if touch(k)],
            "constrained": len([k for k in constrained if touch(k)]),
            "rounds": rounds,
            "status": status.get(tuple(spans), "not solved"),
            "objective": {"unconstrained": sum(f0.values()), "constrained": sum(f1.values()),
                          "increase": sum(f1.values()) - sum(f0.values())},
            "remaining": [{"pair": f"{k[0]}-{k[1]}", "frame": k[2], "volume_m3": v,
                           "suggestion": "the motions walk into each other here with no room "
                           "to pass by moving the roots: move a key segment next to it or "
                           "shorten the transition"}
                          for k, v in sorted(remaining.items(), key=lambda kv: kv[0][2])
                          if touch(k)],
            "collision_free": not any(touch(k) for k in remaining)})
    return {k: v for k, v in best.items() if k in paths or k in solved}, reports


def _placed_proxy(proxy, transform):
    """`proxy` (capture coordinates) placed by a (4, 4) transform (world coordinates)."""
    from .collisions import BodyProxy

    c = proxy.centres @ np.asarray(transform)[:2, :2].T + np.asarray(transform)[:2, 3]
    return BodyProxy(c, proxy.radii, proxy.bands)


def _components(constrained: dict, free: dict) -> list:
    """The connected sets of transitions (span keys) joined by a constrained pair of frames."""
    parent: dict = {}

    def root(x):
        while parent.setdefault(x, x) != x:
            x = parent[x]
        return x

    for (x, y, u) in constrained:
        sx = free.get((x, u))
        if sx is None:
            continue
        root(sx)
        sy = free.get((y, u))
        if sy is not None:
            parent[root(sy)] = root(sx)
    groups: dict = {}
    for sp in parent:
        groups.setdefault(root(sp), set()).add(sp)
    return [groups[k] for k in sorted(groups)]


def fidelity_filter(plan, problems: list, *, workers: int | None = None):
    """The `exclude` of `choose_scene`: a solution of key ``i`` is dropped when it puts the actor
    being placed into an actor placed before it that is not in the key, in some frame of the
    key (body/body, `mhvcsp.overlap.DEFAULT_PAIRS`, on the key's MHV frames and the other's
    frame voxels, placed by its edits so far). Rows whose actors stand too far apart to touch
    are kept without the voxel test."""
    from .geometry.interpenetration import voxel_overlap
    from .geometry.rigid import apply_edit, transform_4x4
    from .overlap import DEFAULT_PAIRS
    from .volumes.frames import frame_voxels, runs_of

    tl, pitch = plan.timeline, plan.pitch
    vox: dict = {}

    def voxels(r, frames):
        have = vox.setdefault(r, {})
        todo = [int(f) for f in frames if int(f) not in have]
        if todo:
            have.update(frame_voxels(plan.actors[r], todo, pitch=pitch, workers=workers))
        return [have[int(f)] for f in frames]

    def radius(points_xy, centre):
        return float(np.max(np.hypot(*(points_xy - centre).T))) if len(points_xy) else 0.0

    def exclude(i, actor, edits, edit_of, placed):
        spec, seg = plan.script.keys[i], tl.keys[i]
        keep = np.ones(len(edits), bool)
        (pa, pb), = DEFAULT_PAIRS
        vol = _volume(plan, problems, i, actor)
        if pa not in vol.parts:
            return keep
        mhv = vol.part(pa)
        root_v = np.asarray(vol.root, float)
        r_v = radius(mhv.centers[:, :2], root_v[:2])
        placed_roots = apply_edit(edits, root_v[:2])
        frames_v = [runs_of(mhv.at_frame(m), is_sorted=True) for m in range(seg.length)]
        for r in placed:
            if r in spec.between or pb not in plan.actors[r].parts:
                continue
            sp = next(x for x in tl.spans(r) if x.start <= seg.start < x.stop)
            e_r = _span_edits(plan, problems, sp, lambda k, r=r: edit_of(r, k))
            t_r = transform_4x4(e_r[seg.start - sp.start:seg.stop - sp.start])
            fvs = voxels(r, tl.source[r][seg.start:seg.stop])
            near = np.zeros(len(edits), bool)
            for m, fv in enumerate(fvs):
                c = (t_r[m] @ np.r_[fv.root, 1.0])[:2]
                pts = fv.voxels(pb)[:, :2] * pitch + pitch / 2
                reach = r_v + radius(pts, fv.root[:2]) + 2 * pitch
                near |= np.hypot(*(placed_roots - c).T) <= reach
            for j in np.flatnonzero(near & keep):
                t_v = transform_4x4(edits[j])
                for m, fv in enumerate(fvs):
                    if voxel_overlap(frames_v[m], t_v, fv.runs[pb], t_r[m], pitch):
                        keep[j] = False
                        break
        return keep

    return exclude


def check_scene(plan, transforms: dict, *, workers: int | None = None,
                tolerance_m3: float | None = None, voxels: dict | None = None) -> dict:
    """The overlap of every pair of actors in every timeline frame (module docstring, 6).

    Each actor's source frames are voxelised at the script's pitch (`frame_voxels`), placed by
    `transforms` and tested against the other actor's (`voxel_overlap`). Returns the
    ``metrics.frames`` of result.json: per pair ``"A-B"`` the volume per frame (m^3) and its
    worst, and a summary (frames overlapping by more than `tolerance_m3`, default
    `mhvcsp.overlap.TOLERANCE_M3`, and the worst frame and pair). `voxels` (`scene_voxels`)
    spares the voxelisation.
    """
    from itertools import combinations

    from .overlap import TOLERANCE_M3

    tol = TOLERANCE_M3 if tolerance_m3 is None else float(tolerance_m3)
    tl, pitch = plan.timeline, plan.pitch
    actors = plan.script.actor_names
    overlap = _PairOverlap(plan, voxels if voxels is not None
                           else scene_voxels(plan, workers=workers))
    pairs = {}
    worst = (0.0, -1, None)
    bad = np.zeros(tl.n_frames, bool)
    for a, b in combinations(actors, 2):
        vol = np.array([overlap(a, b, t, transforms) for t in range(tl.n_frames)])
        name = f"{a}-{b}"
        pairs[name] = {"volume_m3": [float(v) for v in vol], "worst_m3": float(vol.max()),
                       "frames_overlapping": int(np.sum(vol > tol))}
        bad |= vol > tol
        t = int(np.argmax(vol))
        if vol[t] > worst[0]:
            worst = (float(vol[t]), t, name)
    return {"unit": "m3", "method": "voxels", "pitch_m": pitch, "tolerance_m3": tol,
            "pairs": pairs,
            "summary": {"frames": int(tl.n_frames), "frames_overlapping": int(bad.sum()),
                        "collision_free": bool(not bad.any()), "worst_m3": worst[0],
                        "worst_frame": worst[1], "worst_pair": worst[2]}}


class WatchWarning(UserWarning):
    """A key's watcher (``watch = ["C"]``) does not see the key's actors at the chosen
    placement (`watch_report`)."""


def watch_report(plan, transforms: dict, voxels: dict) -> list:
    """Per key segment (script order) the check of its watchers (``watch = ["C"]``) on the
    chosen placement: in every timeline frame of the key, each watcher's view cone (its edited
    eye and gaze, the key's ``visibility`` half-angle and range, else the defaults of
    `VisibilitySpec`) must hold the root (volume centroid) of each of the key's two actors.
    A cone test of points: occlusion is not considered. It is a check after the choice, not a
    constraint of the search; a watcher that does not see gives a `WatchWarning`. Each entry is
    ``[{"actor", "half_angle_deg", "range_m", "sees": {X: {"frames", "frames_seen",
    "worst_angle_deg", "farthest_m"}}, "ok"}]`` (empty without watchers)."""
    import warnings

    from .inputs.script import VisibilitySpec

    tl = plan.timeline
    out = []
    for spec, seg in zip(plan.script.keys, tl.keys):
        vis = spec.visibility or VisibilitySpec()
        rows = []
        for w in spec.watch:
            head = plan.actors[w].head
            sees = {}
            for x in spec.between:
                angles, dists = [], []
                for t in range(seg.start, seg.stop):
                    m_w, m_x = transforms[w][t], transforms[x][t]
                    f = int(tl.source[w][t])
                    eye = m_w[:3, :3] @ np.asarray(head.eye[f], float) + m_w[:3, 3]
                    gaze = m_w[:3, :3] @ np.asarray(head.gaze[f], float)
                    root = voxels[x][int(tl.source[x][t])].root
                    d = m_x[:3, :3] @ np.asarray(root, float) + m_x[:3, 3] - eye
                    n = float(np.linalg.norm(d))
                    cos = float(gaze @ d) / max(n * float(np.linalg.norm(gaze)), 1e-12)
                    angles.append(float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
                    dists.append(n)
                a, dd = np.array(angles), np.array(dists)
                seen = (a <= vis.half_angle) & (dd <= (np.inf if vis.range is None
                                                       else vis.range))
                sees[x] = {"frames": int(len(a)), "frames_seen": int(seen.sum()),
                           "worst_angle_deg": round(float(a.max()), 3) if len(a) else 0.0,
                           "farthest_m": round(float(dd.max()), 4) if len(dd) else 0.0}
            ok = all(v["frames_seen"] == v["frames"] for v in sees.values())
            rows.append({"actor": w, "half_angle_deg": float(vis.half_angle),
                         "range_m": None if vis.range is None else float(vis.range),
                         "sees": sees, "ok": ok})
            if not ok:
                miss = "; ".join(f"{x} in {v['frames'] - v['frames_seen']} of {v['frames']} "
                                 f"frames (up to {v['worst_angle_deg']:.0f} deg off its gaze)"
                                 for x, v in sees.items() if v["frames_seen"] < v["frames"])
                warnings.warn(WatchWarning(
                    f"key {spec.name!r}: watcher {w} does not see {miss} at the chosen "
                    f"placement (half-angle {vis.half_angle:g} deg); watching is checked, not "
                    f"searched for: move {w}'s keys or widen the key's visibility.half_angle"),
                    stacklevel=2)
        out.append(rows)
    return out


@dataclass(frozen=True, eq=False)
class SceneResult:
    """A finished multi-party edit.

    Attributes
    ----------
    plan : mhvcsp.plan.EditPlan
    problems, searches : lists in script order
    choice : mhvcsp.choice.scene.SceneChoice
    transforms : dict[str, (n_frames, 4, 4) float]
        Per actor and timeline frame (FORMATS.md timeline.json).
    timing : dict[str, float]
    """

    plan: Any
    problems: list
    searches: list
    choice: Any
    transforms: dict
    timing: dict = field(default_factory=dict)
    check: dict | None = None   # `check_scene`
    paths: dict = field(default_factory=dict)   # `scene_paths`, `avoid_scene`
    collisions: list = field(default_factory=list)   # `avoid_scene` reports
    watch: list = field(default_factory=list)   # `watch_report`, per key
    refined: list | None = None   # SearchResult per key on the fine grid (`refine_scene`)
    refinement: dict | None = None   # what the refinement did: done, fine_poses, reason
    shifts: dict | None = None   # key index -> `scene_shifts` record (keys with a shift)

    def timeline_json(self) -> dict:
        tl = self.plan.timeline
        actors = self.plan.script.actor_names
        return {"frames": [{a: {"source": int(tl.source[a][t]),
                                "transform": np.round(self.transforms[a][t], 9).tolist()}
                            for a in actors} for t in range(tl.n_frames)]}

    def result_json(self) -> dict:
        from .edit import add_shift_and_refined

        keys = []
        for i, (s, p) in enumerate(zip(self.searches, self.problems)):
            entry = s.to_json()
            x, y, phi = (float(v) for v in self.choice.poses[i])
            L, ta, tb = p.relative_arrays(np.array([x]), np.array([y]), np.array([phi]))
            spec, seg = self.plan.script.keys[i], self.plan.timeline.keys[i]
            entry["between"] = list(spec.between)
            if spec.watch:
                entry["watch"] = self.watch[i] if i < len(self.watch) else []
            entry["chosen"] = {"L": float(L[0]), "theta_A": float(ta[0]),
                               "theta_B": float(tb[0]), "x": x, "y": y, "phi": phi,
                               "index": int(self.choice.indices[i])}
            entry["frames"] = {"timeline": [seg.start, seg.stop],
                               **{a: list(seg.source[a]) for a in spec.between}}
            add_shift_and_refined(entry, i, self.shifts, self.refined)
            keys.append(entry)
        return {
            "script": str(Path(self.plan.script.source).absolute()),
            "frames": int(self.plan.timeline.n_frames),
            "actors": list(self.plan.script.actor_names),
            "anchor": self.choice.anchor,
            "key": keys,
            "transitional": [self._path_json(k, v) for k, v in self.paths.items()],
            "collisions": self.collisions,
            "choice": {"objective": "relative", **self.choice.summary(),
                       **({"refinement": self.refinement} if self.refinement else {})},
            "metrics": self._metrics(),
            "timing": {k: round(float(v), 4) for k, v in self.timing.items()},
            "versions": versions(),
        }

    def _metrics(self) -> dict:
        from .metrics import truth_comparison

        out = {"frames": self.check} if self.check is not None else {}
        truth = truth_comparison(self)
        if truth is not None:
            out["truth"] = truth
            placed = placement_truth(self)
            if placed is not None:
                out["placement_truth"] = placed
        return out

    @staticmethod
    def _path_json(span: tuple, rec: dict) -> dict:
        (actor, start, stop), path = span, rec["path"]
        return {"actor": actor, "between_keys": [None if rec[k] is None else int(rec[k])
                                                 for k in ("before", "after")],
                "frames": {"timeline": [int(start), int(stop)]},
                "method": path.method, "objective": float(path.objective),
                "status": path.status, "success": bool(path.success),
                "iterations": int(path.iterations),
                "jump": {"metres": float(path.jump_distance), "degrees": float(path.jump_deg)}}

    def write(self, out, *, meshes: bool = False, usd: bool = False) -> Path:
        """Write result.json, timeline.json, solutions/NAME.csv into `out` (atomically); with
        `meshes` every actor's edited frames as PLY (``meshes/``), with `usd` ``scene.usdc``
        (`mhvcsp.export`)."""
        from .io import atomic_output_dir

        with atomic_output_dir(out, keep=("cache", "renders")) as tmp:
            self.write_into(tmp, meshes=meshes, usd=usd)
        return Path(out).absolute()

    def write_into(self, folder: Path, *, meshes: bool = False, usd: bool = False) -> None:
        from .io import write_json

        folder = Path(folder)
        if meshes or usd:
            from . import export

            t0 = time.perf_counter()
            if meshes:
                export.write_meshes(self, folder / "meshes")
            if usd:
                export.write_usd(self, folder / "scene.usdc")
            self.timing["export"] = time.perf_counter() - t0
        from .edit import write_csvs_beside

        (folder / "solutions").mkdir(parents=True, exist_ok=True)
        jobs = []
        for i, s in enumerate(self.searches):
            group, dt = (self.shifts[i]["group"] if self.shifts is not None and i in self.shifts
                         else (s.group, None))
            jobs.append((group, folder / "solutions" / f"{s.name}.csv", dt))
        jobs += [(s.group, folder / "solutions" / f"{s.name}.refined.csv", None)
                 for s in self.refined or ()]
        write_json(folder / "timeline.json", self.timeline_json(), indent=None)
        write_json(folder / "result.json", write_csvs_beside(jobs, self.result_json))


def placement_truth(result) -> dict | None:
    """Every placed actor's chosen edit at each of its keys against the ``edits`` of
    ``ground_truth.json`` beside the script (`mhvcsp synth --actors 3`), or None: per actor and
    key the distance (mm) between where the chosen and the true edit put its root, and the
    difference of their turns (degrees); and the worst of each."""
    import json

    from .geometry.rigid import apply_edit, wrap_deg

    path = Path(result.plan.script.base_dir) / "ground_truth.json"
    try:
        edits = json.loads(path.read_text())["edits"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    rows = []
    for i, spec in enumerate(result.plan.script.keys):
        for a in spec.between:
            if a == result.choice.anchor or a not in edits:
                continue
            got, want = result.choice.edit(a, i), np.asarray(edits[a]["edit"], float)
            root = np.asarray(_volume(result.plan, result.problems, i, a).root)[:2]
            err = float(np.hypot(*(apply_edit(got, root) - apply_edit(want, root))))
            rows.append({"actor": a, "key": spec.name, "error_mm": round(err * 1000.0, 3),
                         "error_deg": round(abs(float(wrap_deg(got[0] - want[0]))), 4)})
    return {"rows": rows, "worst_mm": max((r["error_mm"] for r in rows), default=0.0),
            "worst_deg": max((r["error_deg"] for r in rows), default=0.0)}



def edit_scene(script, *, workers: int | None = None, client=None, cache: Cache | None = None,
               cycles: str = "error", progress=None) -> SceneResult:
    """The whole edit of a multi-party script (an `EditScript` or a TOML path), in memory."""
    from .edit import search_keys
    from .plan import plan_edit

    progress = progress or (lambda stage, done, total: None)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    plan = plan_edit(script)
    timing["load"] = time.perf_counter() - t0
    shifted: dict = {}
    searches, problems = search_keys(plan, cache=cache, workers=workers, client=client,
                                     progress=progress, timing=timing, shifted=shifted)
    t1 = time.perf_counter()
    progress("choose", 0, 1)
    shifts = None
    if shifted:
        plan, problems, searches, shifts = scene_shifts(plan, problems, searches, shifted,
                                                        cycles=cycles)
        timing["shift_choice"] = time.perf_counter() - t1
        t1 = time.perf_counter()
    exclude = fidelity_filter(plan, problems, workers=workers)
    choice = choose(plan, problems, searches, cycles=cycles, workers=workers, exclude=exclude)
    progress("choose", 1, 1)
    timing["choice"] = time.perf_counter() - t1
    refined = refinement = None
    if plan.script.grid.refine is None:
        refinement = {"done": False, "reason": SCENE_REFINE_OFF}
    elif plan.script.grid.refine:
        t1 = time.perf_counter()
        refined, choice, refinement = refine_scene(plan, problems, searches, choice,
                                                   cycles=cycles, exclude=exclude,
                                                   workers=workers, progress=progress)
        timing["refine"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    progress("paths", 0, 1)
    voxels = scene_voxels(plan, workers=workers)
    timing["roots"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    paths = scene_paths(plan, choice, voxels)
    progress("paths", 1, 1)
    timing["paths"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    paths, collisions = avoid_scene(plan, problems, choice, voxels, paths,
                                    ends=scene_ends(plan, choice, voxels))
    transforms = scene_transforms(plan, problems, choice, paths)
    timing["collisions"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    check = check_scene(plan, transforms, voxels=voxels)
    watch = watch_report(plan, transforms, voxels)
    timing["check"] = time.perf_counter() - t1
    timing["total"] = time.perf_counter() - t0
    return SceneResult(plan=plan, problems=problems, searches=searches, choice=choice,
                       transforms=transforms, timing=timing, check=check, paths=paths,
                       collisions=collisions, watch=watch, refined=refined,
                       refinement=refinement, shifts=shifts)


def run_scene_edit(script_path, out, *, workers: int | None = None, client=None,
                   cycles: str = "error", meshes: bool = False, usd: bool = False,
                   progress=None) -> SceneResult:
    """`mhvcsp edit` of a multi-party script: the cache in ``out/cache``, written atomically
    (`meshes`, `usd` as `SceneResult.write`)."""
    from .io import atomic_output_dir, check_output_dir

    out = check_output_dir(out)
    with atomic_output_dir(out, keep=("renders",)) as tmp:
        cache = Cache(tmp / "cache", previous=out / "cache")
        result = edit_scene(script_path, workers=workers, client=client, cache=cache,
                            cycles=cycles, progress=progress)
        result.write_into(tmp, meshes=meshes, usd=usd)
        cache.adopt_previous()
    return result
