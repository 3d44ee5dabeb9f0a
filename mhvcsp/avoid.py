"""Transitional segments made collision-free (METHOD.md section 8): check, constrain, re-solve.

For every transitional segment with frames of its own, the paths from `mhvcsp.paths` (each
actor alone, the paper's NLP, or the rigid carry of a head or tail) are checked frame by frame
on the actual voxels (`mhvcsp.overlap`). Where a frame overlaps, both actors' paths over the
segment are re-solved together (`mhvcsp.collisions.joint_paths`) with non-penetration
constraints on the overlapping frames and their neighbours, and checked again; frames still
overlapping get a larger clearance or join the constrained set, up to `ROUNDS` times. What stays
overlapping is reported per frame with a suggestion, never hidden. A segment without overlap
keeps its paths exactly.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .overlap import (
    DEFAULT_PAIRS,
    TOLERANCE_M3,
    FrameSource,
    check_frames,
    frames_apart,
)

__all__ = ["NEIGHBOURS", "ROUNDS", "STRETCH_STEPS", "SegmentAvoidance", "avoid_collisions",
           "replace_paths", "retimed_timeline", "warp"]

ROUNDS = 8
"""Re-solves per segment at most."""

NEIGHBOURS = 3
"""Frames on each side of an overlapping frame that are constrained too."""

LEAD = 10
"""Frames of a head or tail optimised beyond its constrained ones; the rest carry their edit."""


@dataclass(frozen=True)
class SegmentAvoidance:
    """What the collision-free paths did on one transitional segment (``result.json``'s
    ``"collisions"`` entries)."""

    segment: str
    frames: list            # timeline frames that overlapped before
    constrained: list       # timeline frames constrained in the last solve
    rounds: int
    status: str
    objective: dict         # {"unconstrained", "constrained", "increase", "A", "B"}
    worst_before_m3: float
    remaining: list         # [{"frame", "volume_m3", "suggestion"}]
    seconds: float
    retimed: dict | None = None  # {"actor", "factor", "bend", "slow_first", "source_frames"}

    def to_json(self) -> dict:
        return {"segment": self.segment, "overlapping_before": self.frames,
                "worst_before_m3": self.worst_before_m3, "constrained": self.constrained,
                "rounds": self.rounds, "status": self.status, "objective": self.objective,
                "remaining": self.remaining, "collision_free": not self.remaining,
                **({"retimed": self.retimed} if self.retimed else {})}


def _suggestion(seg, keys, before: bool, after: bool, stretch: float = 1.0) -> str:
    near = []
    if before:
        near.append(f"key segment {keys[seg.index - 1].name!r} before it")
    if after:
        near.append(f"key segment {keys[seg.index].name!r} after it")
    where = " or ".join(near) if near else "a key segment"
    return (f"the original motions walk into each other here with no room to pass by moving the "
            f"roots: move {where} (its edit sets where the actors start), shorten {seg.name} "
            f"(end or start its source ranges where they still pass), or "
            + (f"let its timing stretch further than [path] stretch = {stretch:g} (at most 8)"
               if stretch > 1.0 else "let its timing stretch ([path] stretch = 2 in the edit "
               "script: one actor may wait or hurry, up to that factor)"))


def _transforms_with(edits: dict, seg, first: int, paths: dict):
    from .geometry.rigid import transform_4x4

    out = {}
    for a, e in edits.items():
        e = e.copy()
        e[seg.start:seg.stop] = paths[a].edits[first:first + seg.length]
        out[a] = transform_4x4(e)
    return out


class _LazyProxies(dict):
    """``{actor: {path frame: BodyProxy}}`` fitted on first use (only constrained frames)."""

    def __init__(self, per, frame_voxels, parts, pitch):
        super().__init__()
        for a in ("A", "B"):
            self[a] = _ActorProxies(per[a]["frames"], frame_voxels[a], parts[a], pitch)


class _ActorProxies(dict):
    def __init__(self, frames, voxels, part, pitch):
        super().__init__()
        self.frames, self.voxels, self.part, self.pitch = frames, voxels, part, pitch

    def __missing__(self, j):
        from .collisions import fit_proxy
        from .volumes.frames import runs_of

        fv = self.voxels[int(self.frames[j])]
        runs = fv.runs[self.part] if self.part is not None else runs_of(fv.voxels(None))
        self[j] = fit_proxy(runs, self.pitch)
        return self[j]


def _dilate(frames, free: set, width: int) -> set:
    out = set()
    for j in frames:
        out.update(k for k in range(j - width, j + width + 1) if k in free)
    return out


def avoid_collisions(plan, problems, frame_voxels: dict, segments: list, edits: dict, options,
                     *, pairs=DEFAULT_PAIRS, tolerance_m3: float = TOLERANCE_M3,
                     workers: int | None = None) -> tuple[list, list]:
    """Make every transitional segment collision-free where the roots can do it.

    Parameters
    ----------
    segments : list of (Segment, {actor: dict})
        Per transitional segment with frames of its own, per actor: ``frames`` (the path's
        source frames 0..m), ``roots``, ``facings`` (as captured), ``first`` (path index of the
        segment's first timeline frame), ``before`` / ``after`` (whether a key segment fixes
        frame 0 / frame m) and ``path`` (the `PathResult` so far).
    edits : {actor: (n_frames, 3)}
        Per timeline frame edits; updated in place for the segments re-solved.
    workers : int, optional
        Segments are re-solved on this many forked processes (default: every core); the
        result does not depend on it.

    Returns
    -------
    (reports, new_paths)
        A `SegmentAvoidance` per segment that overlapped, and ``(segment index, actor,
        PathResult)`` of every path replaced.
    """
    if not options.collisions:
        return [], []
    source = FrameSource(plan.timeline, problems, frame_voxels, plan.pitch)
    work = [(seg, per) for seg, per in segments if seg.length and set(per) == {"A", "B"}]
    store_memo = getattr(frame_voxels, "voxelised", None)

    def one(item):
        return _avoid_segment(*item, source=source, plan=plan, edits=edits, options=options,
                              pairs=pairs, tolerance_m3=tolerance_m3, frame_voxels=frame_voxels)

    # a segment whose frames are all proven apart by the culling bounds overlaps nowhere and
    # keeps its paths (exact); the others are taken costliest first (most frames left to
    # count), one at a time, here and on one process forked beside (`_shared_map`)
    near = [_frames_left(source, seg, per, edits, plan.script.keys, pairs) for seg, per in work]
    order = sorted((k for k in range(len(work)) if near[k]), key=lambda k: (-near[k], k))
    results, made = _shared_map(one, [work[k] for k in order], workers, store_memo)
    if made and hasattr(frame_voxels, "adopt"):
        frame_voxels.adopt(made)   # the voxels made beside serve the whole-timeline check
    done = dict(zip(order, results))
    reports, replaced = [], []
    for report, rep, new_edits in (done[k] for k in sorted(done)):
        if report is None:
            continue
        seg = next(s for s, _ in work if s.name == report.segment)
        for a, e in new_edits.items():
            edits[a][seg.start:seg.stop] = e
        reports.append(report)
        replaced.extend(rep)
    return reports, replaced


def _claim_each(fn, items: list, claims, memo, report=None) -> tuple[dict, dict | None]:
    """`_shared_map`'s loop, in both processes: ``({item: (value, warnings) or exception},
    memo())`` of the items this process claimed first, up to its first failing one."""
    import warnings

    out: dict = {}
    for k in range(len(items)):
        if not claims.claim(k):
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                out[k] = (fn(items[k]), [(w.category, str(w.message)) for w in caught])
            except Exception as exc:  # noqa: BLE001  (raised by the caller, in item order)
                out[k] = exc
                break
    return out, (memo() if memo is not None else None)


def _shared_map(fn, items: list, workers: int | None, memo=None) -> tuple[list, dict | None]:
    """``([fn(x) for x in items], memo of the process beside)``: the items taken one at a
    time, in order, by whichever of this process and one forked beside it (`mhvcsp.parallel.
    beside`, `Claims`) is free first; the process beside returns `memo()` (the voxels it
    made). With one worker, one item or no fork, all here; with more than two workers on a
    `forked_map` pool. Saves a pool's second fork and its executor; as `forked_map`, the first failing item, in order, raises and
    the warnings are given again in item order."""
    import warnings

    from .parallel import Claims, beside, can_fork, default_workers

    n = default_workers() if workers is None else int(workers)
    if n <= 1 or len(items) < 2 or not can_fork():
        return [fn(x) for x in items], None
    if n > 2:   # more cores: a pool of them, each item's process handing back its memo
        from .parallel import forked_map

        both = forked_map(lambda x: (fn(x), memo() if memo is not None else None), items, n,
                          one_by_one=True)
        made: dict = {}
        for _, m in both:
            for a, frames in (m or {}).items():
                for f, runs in frames.items():
                    made.setdefault(a, {}).setdefault(f, {}).update(runs)
        return [v for v, _ in both], made
    claims = Claims(range(len(items)))
    with beside(_claim_each, (fn, items, claims, memo), workers=2) as theirs:
        mine, _ = _claim_each(fn, items, claims, None)
        done, made = theirs()
    done.update(mine)
    out = []
    for k in range(len(items)):
        got = done.get(k)
        if isinstance(got, Exception) or got is None:
            raise got if got is not None else RuntimeError(f"item {k} was not done")
        value, caught = got
        for category, message in caught:
            warnings.warn(message, category, stacklevel=3)
        out.append(value)
    return out, made


def _frames_left(source, seg, per, edits, script_keys, pairs) -> int:
    """Frames of `seg` that its paths so far leave for the voxel count: not proven apart for
    some forbidden pair by `mhvcsp.overlap.frames_apart`."""
    frames_t = list(range(seg.start, seg.stop))
    transforms = _transforms_with(edits, seg, per["A"]["first"], {a: per[a]["path"]
                                                                  for a in ("A", "B")})
    left = np.zeros(len(frames_t), bool)
    by_pair: dict = {}
    for n, t in enumerate(frames_t):
        for pair in source.pairs(t, script_keys, pairs):
            if source.has_part("A", pair[0]) and source.has_part("B", pair[1]):
                by_pair.setdefault(tuple(pair), []).append(n)
    for pair, rows in by_pair.items():
        left[rows] |= ~frames_apart(source, transforms, [frames_t[n] for n in rows], pair)
    return int(np.count_nonzero(left))


def _avoid_segment(seg, per, *, source, plan, edits, options, pairs, tolerance_m3, frame_voxels):
    """`avoid_collisions` of one segment: ``(SegmentAvoidance or None, [(segment index, actor,
    PathResult)], {actor: (seg.length, 3) edits})``."""

    keys = plan.timeline.keys
    t_start = time.perf_counter()
    first = per["A"]["first"]
    frames_t = list(range(seg.start, seg.stop))
    current = {a: per[a]["path"] for a in ("A", "B")}
    vol, _ = check_frames(source, _transforms_with(edits, seg, first, current), frames_t,
                          plan.script.keys, default=pairs)
    bad = [t for t, v in zip(frames_t, vol) if v > tolerance_m3]
    if not bad:
        return None, [], {}
    m = len(per["A"]["frames"]) - 1
    fixed = np.zeros(m + 1, bool)
    fixed[0] = per["A"]["before"]
    fixed[m] = fixed[m] or per["A"]["after"]
    ctx = _Context(seg=seg, first=first, frames_t=frames_t, fixed=fixed, source=source,
                   plan=plan, edits=edits, options=options, pairs=pairs,
                   tolerance_m3=tolerance_m3, frame_voxels=frame_voxels)
    best, remaining, rounds, status, constrained = _rounds(ctx, per, current, vol)
    retimed: dict = {}
    if remaining and options.stretch > 1.0:
        found = _retime(ctx, per, current, remaining)
        if found is not None:
            best, remaining, rounds2, status, retimed = found
            rounds += rounds2
    to_j = ctx.to_j
    before_f = {a: float(current[a].objective) for a in ("A", "B")}
    objective = {"unconstrained": sum(before_f.values())}
    replaced, new_edits = [], {}
    if best is not None:
        for a in ("A", "B"):
            new_edits[a] = best[a].edits[first:first + seg.length]
            replaced.append((seg.index, a, best[a]))
        after_f = {a: float(best[a].objective) for a in ("A", "B")}
        objective.update({"constrained": sum(after_f.values()),
                          "increase": sum(after_f.values()) - sum(before_f.values()),
                          **{a: {"unconstrained": before_f[a], "constrained": after_f[a]}
                             for a in ("A", "B")}})
    suggestion = _suggestion(seg, keys, bool(per["A"]["before"]), bool(per["A"]["after"]),
                             options.stretch)
    report = SegmentAvoidance(
        segment=seg.name, frames=bad, constrained=sorted(t for t in frames_t
                                                         if to_j[t] in constrained),
        rounds=rounds, status=status, objective=objective,
        worst_before_m3=float(np.max(vol)),
        remaining=[{"frame": t, "volume_m3": v, "suggestion": suggestion}
                   for t, v in remaining],
        seconds=time.perf_counter() - t_start, retimed=retimed or None)
    return report, replaced, new_edits


@dataclass(frozen=True, eq=False)
class _Context:
    """What every solve of one segment shares."""

    seg: object
    first: int
    frames_t: list
    fixed: np.ndarray
    source: object
    plan: object
    edits: dict
    options: object
    pairs: tuple
    tolerance_m3: float
    frame_voxels: object

    @property
    def m(self) -> int:
        return len(self.fixed) - 1

    @property
    def free(self) -> set:
        return {j for j in range(self.m + 1) if not self.fixed[j]}

    @property
    def to_j(self) -> dict:
        return {t: self.first + (t - self.seg.start) for t in self.frames_t}

    def check(self, paths, source=None) -> np.ndarray:
        """(len(frames_t),) m^3: the segment's frames with these paths."""
        return check_frames(source or self.source,
                            _transforms_with(self.edits, self.seg, self.first, paths),
                            self.frames_t, self.plan.script.keys, default=self.pairs)[0]


def _rounds(ctx: _Context, per: dict, current: dict, vol: np.ndarray, source=None):
    """The joint re-solve of one segment, raising the constraints' targets up to `ROUNDS`
    times: ``(best paths {actor: PathResult} or None, remaining [(frame, m^3)], rounds, status,
    constrained {path frame: clearance})``."""
    from .collisions import joint_paths, proxy_gaps

    pitch = ctx.plan.pitch
    free, fixed, m, to_j = ctx.free, ctx.fixed, ctx.m, ctx.to_j
    tolerance_m3, options = ctx.tolerance_m3, ctx.options
    part_a, part_b = ctx.pairs[0]
    proxies = _LazyProxies(per, ctx.frame_voxels, {"A": part_a, "B": part_b}, pitch)
    seg_in = {a: {"roots": per[a]["roots"], "facings": per[a]["facings"], "fixed": fixed,
                  "start_roots": current[a].roots[:, :2], "start_facings": current[a].facings}
              for a in ("A", "B")}
    clear = float(options.clearance)

    def gap(j, paths):
        return proxy_gaps(*(x for a in ("A", "B") for x in (
            proxies[a][j], (per[a]["roots"][j], per[a]["facings"][j], paths[a].roots[j],
                            paths[a].facings[j]))))

    def step(volume):  # how much farther apart: about the overlap's depth, two voxels at least
        return max(2 * pitch, float(volume) ** (1 / 3))

    # targets for the proxies' gap, raised only as far as the voxels need (at most to the
    # clearance, where the proxies alone guarantee no overlap)
    constrained: dict = {}
    for t, v in zip(ctx.frames_t, vol):
        if v > tolerance_m3:
            for j in _dilate([to_j[t]], free, NEIGHBOURS):
                want = gap(j, current) + (step(v) if j == to_j[t] else 0.5 * step(v))
                constrained[j] = min(clear, max(constrained.get(j, -np.inf), want))
    best, best_vol, rounds, status = None, float(np.sum(vol)), 0, "not solved"
    remaining = [(t, float(v)) for t, v in zip(ctx.frames_t, vol) if v > tolerance_m3]
    solvers: dict = {}
    start = seg_in
    for rounds in range(1, ROUNDS + 1):
        window = None
        if options.covariant and fixed[0] != fixed[m]:  # a tail or a head: bend, then carry
            hi = min(m, max(constrained) + LEAD) if fixed[0] else m
            lo = 0 if fixed[0] else max(0, min(constrained) - LEAD)
            window = (lo, hi)
        res = joint_paths(start, proxies, constrained, options=options, cache=solvers,
                          window=window)
        if res.success:  # the next round starts where this one ended
            start = {a: {**seg_in[a], "start_roots": res.paths[a].roots[:, :2],
                         "start_facings": res.paths[a].facings} for a in ("A", "B")}
        status = res.status
        v2 = ctx.check(res.paths, source)
        still = [(t, float(v)) for t, v in zip(ctx.frames_t, v2) if v > tolerance_m3]
        if float(np.sum(v2)) < best_vol or (not still and best is None):
            best, best_vol, remaining = res.paths, float(np.sum(v2)), still
        if not still:
            break
        raised = False
        for t, v in still:
            j = to_j[t]
            for k in _dilate([j], free, 1):
                now = gap(k, res.paths)
                want = min(clear, max(constrained.get(k, -np.inf), now) + step(v))
                if want > constrained.get(k, -np.inf) + 1e-9:
                    constrained[k] = want
                    raised = True
        if not raised:
            break  # every target is at the clearance already: the proxies cannot help more
    return best, remaining, rounds, status, constrained


STRETCH_STEPS = (1.25, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
"""Re-timing factors tried, smallest first, up to the script's ``stretch``."""

BENDS = (0.5, 0.25, 0.75)
"""Where (fraction of the segment) a re-timing changes from its slow part to its fast one."""


def warp(m: int, factor: float, bend: float, slow_first: bool) -> np.ndarray | None:
    """(m+1,) int64: the path frame shown at each path frame ``0..m`` under a re-timing.

    Piecewise linear, monotone, both ends kept: slope ``1 / factor`` up to `bend` (of the
    segment) and the rest as fast as needed to catch up (`slow_first`: the actor waits
    first, then hurries), or mirrored (hurries first, then waits). None when catching up would
    need a slope above `factor`, or when it changes no frame."""
    if not (factor > 1.0 and 0.0 < bend < 1.0 and m >= 2):
        return None
    u = np.arange(m + 1) / m
    b = bend if slow_first else 1.0 - bend
    v_b = b / factor if slow_first else 1.0 - (1.0 - b) / factor
    if v_b / b > factor + 1e-12 or (1.0 - v_b) / (1.0 - b) > factor + 1e-12:
        return None
    g = np.where(u <= b, u * v_b / b, v_b + (u - b) * (1.0 - v_b) / (1.0 - b))
    w = np.clip(np.floor(g * m + 0.5).astype(np.int64), 0, m)
    w[0], w[m] = 0, m
    w = np.maximum.accumulate(w)
    return None if np.array_equal(w, np.arange(m + 1)) else w


def retimed_timeline(timeline, actor: str, seg, shown: np.ndarray):
    """`timeline` with `actor`'s source frames at `seg`'s timeline frames replaced."""
    import dataclasses

    source = {a: np.array(s) for a, s in timeline.source.items()}
    source[actor][seg.start:seg.stop] = shown
    for s in source.values():
        s.setflags(write=False)
    if not dataclasses.is_dataclass(timeline):   # a stand-in (tests)
        out = type(timeline)(**vars(timeline))
        out.source = source
        return out
    segments = tuple(dataclasses.replace(s, frames={**s.frames, actor: np.array(shown)})
                     if s is seg or (s.kind == seg.kind and s.index == seg.index) else s
                     for s in timeline.segments)
    return dataclasses.replace(timeline, segments=segments, source=source)


def _retime(ctx: _Context, per: dict, current: dict, remaining: list):
    """Re-time one actor's source frames over the segment (`warp`, factors up to the script's
    ``stretch``, smallest first) where the roots alone left frames overlapping: each re-timing
    is tried with the paper's path of the re-timed actor, then (for the two closest) with the
    joint re-solve. ``(paths, remaining, rounds, status, retimed)`` of the first that frees
    every frame, or None (nothing is changed)."""
    from .paths import transitional_path

    seg, m, first = ctx.seg, ctx.m, ctx.first
    options = ctx.options
    tried = []
    for factor in [f for f in STRETCH_STEPS if f < options.stretch] + [float(options.stretch)]:
        for actor in ("A", "B"):
            for slow_first in (True, False):
                for bend in BENDS:
                    w = warp(m, factor, bend, slow_first)
                    if w is None or any(np.array_equal(w, x[2]) and actor == x[1]
                                        for x in tried):
                        continue
                    p = per[actor]
                    mine = {**p, "frames": np.asarray(p["frames"])[w], "roots": p["roots"][w],
                            "facings": p["facings"][w]}
                    e = current[actor].edits
                    path = transitional_path(
                        mine["roots"], mine["facings"],
                        edit_before=e[0] if p["before"] else None,
                        edit_after=e[m] if p["after"] else None, options=options)
                    mine["path"] = path
                    per_w = {**per, actor: mine}
                    paths = {**current, actor: path}
                    shown = mine["frames"][first:first + seg.length]
                    src = FrameSource(retimed_timeline(ctx.source.timeline, actor, seg, shown),
                                      ctx.source.problems, ctx.source.frames, ctx.source.pitch)
                    vol = ctx.check(paths, src)
                    record = {"actor": actor, "factor": float(factor), "bend": float(bend),
                              "slow_first": bool(slow_first),
                              "source_frames": [int(f) for f in shown]}
                    if not np.any(vol > ctx.tolerance_m3):
                        return paths, [], 0, path.status, record
                    tried.append((float(np.sum(vol)), actor, w, per_w, paths, src, vol, record))
    tried.sort(key=lambda x: x[0])
    for _, actor, w, per_w, paths, src, vol, record in tried[:2]:
        best, still, rounds, status, _ = _rounds(ctx, per_w, paths, vol, src)
        if best is not None and not still:
            return best, [], rounds, status, record
    return None


def replace_paths(outcomes: list, replaced: list) -> list:
    """`outcomes` (edit's TransitionalOutcome) with the re-solved paths swapped in."""
    new = {(i, a): p for i, a, p in replaced}
    return [replace(o, path=new[(o.segment.index, o.actor)])
            if (o.segment.index, o.actor) in new else o for o in outcomes]
