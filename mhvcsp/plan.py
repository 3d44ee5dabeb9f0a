"""From a validated edit script to the problems the engine solves.

An `EditPlan` holds the script, the two (lazily loaded) actors and the shared timeline.
`key_problem` builds the `KeyProblem` of one key segment: the MHVs of both actors over the
normalised key frames and the constraint values the script asks for. Both `mhvcsp search` and
`mhvcsp edit` start here, so a key segment means the same thing to both.

MHVs are expensive, so `key_volumes` keeps them in a `mhvcsp.cache.Cache`, keyed by everything
they depend on (the frame files' paths, sizes and modification times, the frames used, the
pitch, units and axes, and the key's time tolerance, which closes flicker: METHOD.md 2).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .cache import Cache, fingerprint, mhv_from_arrays, mhv_to_arrays
from .volumes.mhv import MHV, ActorVolumes

__all__ = ["EditPlan", "plan_edit", "key_problem", "key_volumes", "iter_key_problems",
           "iter_key_volumes", "constraints_of", "shifted_plan"]


@dataclass(frozen=True, eq=False)
class EditPlan:
    """A validated script with its actors and timeline.

    Attributes
    ----------
    script : mhvcsp.inputs.script.EditScript
    actors : dict[str, mhvcsp.inputs.sequence.Actor]
        Every actor of the script by name (``"A"`` and ``"B"`` in a classic script), frames
        loaded on demand.
    timeline : mhvcsp.timeline.Timeline
    """

    script: Any
    actors: dict
    timeline: Any

    @property
    def pitch(self) -> float:
        return float(self.script.grid.voxel)


def plan_edit(script, *, hold_frames: bool = False) -> EditPlan:
    """The plan of a script (an `EditScript`, or the path of a TOML file to load);
    `hold_frames` as in `mhvcsp.inputs.actors.load_actor`."""
    from .inputs.script import EditScript, load_script
    from .inputs.actors import load_actor
    from .timeline import Timeline

    if not isinstance(script, EditScript):
        script = load_script(script)
    actors = {name: load_actor(script, name, hold_frames=hold_frames) for name in script.actors}
    timeline = Timeline.from_script(
        script, counts={n: len(a.parts["body"]) for n, a in actors.items()})
    plan = EditPlan(script=script, actors=actors, timeline=timeline)
    _check_shifts(plan)
    return plan


def _check_shifts(plan: EditPlan) -> None:
    """Every key's shifted second-actor ranges stay inside its capture and keep the keys in
    order."""
    from .inputs.script import KeyRangeError

    for i, k in enumerate(plan.script.keys):
        if k.shift is None:
            continue
        lo, hi = k.shift
        b = k.between[1]
        n_b = len(plan.actors[b].parts["body"])
        if k.B[1] + hi > n_b:
            raise KeyRangeError(
                f"{plan.script.source}: key[{i}].shift = [{lo}, {hi}] slides {b} = [{k.B[0]}, "
                f"{k.B[1]}] beyond {b}'s capture of {n_b} frames; use hi <= {n_b - k.B[1]}")
        for dt in (lo, hi):
            try:
                shifted_plan(plan, {i: dt})
            except Exception as exc:
                raise KeyRangeError(f"{plan.script.source}: key[{i}].shift = [{lo}, {hi}]: {b}'s "
                                    f"range slid by {dt} frames is not valid: {exc}") from exc


def shifted_plan(plan: EditPlan, dts: dict) -> EditPlan:
    """`plan` with the second actor's range of key ``i`` slid by ``dts[i]`` frames (METHOD.md
    section 7, time shifts): the timeline is rebuilt from the shifted ranges, so the key
    segment's normalised frames and the transitional segments around it follow."""
    import dataclasses

    from .timeline import Timeline

    if not any(dts.values()):
        return plan
    keys = tuple(dataclasses.replace(k, B=(k.B[0] + int(dts.get(i, 0)), k.B[1] + int(dts.get(i, 0))))
                 for i, k in enumerate(plan.script.keys))
    script = dataclasses.replace(plan.script, keys=keys)
    timeline = Timeline.from_script(
        script, counts={n: len(a.parts["body"]) for n, a in plan.actors.items()})
    return EditPlan(script=script, actors=plan.actors, timeline=timeline)


def _warn_non_interval(key: str, actor: str, parts: dict, fraction: float = 0.01,
                       e_t: int = 0) -> None:
    """One `NonIntervalWarning` per key segment and actor, naming the parts above `fraction`
    (METHOD.md section 2); the same whether the MHVs were built or read from the cache."""
    import warnings

    from .volumes.mhv import NonIntervalWarning

    bad = [(p, m.non_interval, len(m)) for p, m in parts.items()
           if len(m) and m.non_interval > fraction * len(m)]
    if not bad:
        return
    what = ", ".join(f"{100.0 * n / total:.1f} % of its {p} voxels ({n} of {total})"
                     for p, n, total in bad)
    warnings.warn(f"key {key!r}, actor {actor}: {what} are occupied in more than one interval "
                  "of frames: either the motion is not one-directional (split the key segment "
                  "where it turns back) or a still part flickers in the capture with a late "
                  f"start or a gap longer than e_t = {e_t} frames (raise the key's "
                  "tolerance.frames or check the capture for flicker)", NonIntervalWarning,
                  stacklevel=3)


def key_volumes(plan: EditPlan, index: int, actor: str, *, cache: Cache | None = None
                ) -> ActorVolumes:
    """`ActorVolumes` over the normalised key segment `index` of its first (`actor` = "A") or
    second ("B") actor of ``between``; they carry that actor's name."""
    return next(iter_key_volumes(plan, [(index, actor)], cache=cache))


def iter_key_volumes(plan: EditPlan, wanted, *, cache: Cache | None = None):
    """`key_volumes` of every ``(index, actor)`` of `wanted`, in order, as an iterator.

    The parts not in the cache are built by one `mhvcsp.volumes.mhv.iter_actor_volumes` over
    all of them (one thread pool for every key and actor, no pause between them); each is
    saved to the cache and warned about (`NonIntervalWarning`) as it is reached.
    """
    from .volumes.mhv import iter_actor_volumes

    cache = cache or Cache(None)
    todo = []       # (index, actor name, frames, parts from the cache, keys, missing parts)
    requests = []
    for index, which in wanted:
        actor = plan.script.keys[index].between["AB".index(which)]
        frames = np.asarray(plan.timeline.keys[index].frames[actor], dtype=np.int64)
        e_t = int(plan.script.keys[index].tolerance.frames)  # the flicker closing (METHOD.md 2)
        act = plan.actors[actor]
        parts: dict[str, MHV] = {}
        missing = []
        keys = {}
        for part, seq in act.parts.items():
            files = fingerprint(seq, frames)
            desc = {"v": 1, "part": part, "files": files,
                    "frames": frames.tolist(), "pitch": plan.pitch,
                    "units": plan.script.units, "up": plan.script.up, "e_t": e_t}
            keys[part] = Cache.key(desc) if files is not None else None
            hit = cache.load("mhv", keys[part]) if keys[part] is not None else None
            if hit is None:
                missing.append(part)
            else:
                parts[part] = mhv_from_arrays(hit, f"{actor}/{part}")
        if missing:
            class _Subset:  # the actor restricted to the parts still to build
                name = act.name
                head = act.head
                parts = {p: act.parts[p] for p in missing}

            requests.append((_Subset, frames, dict(pitch=plan.pitch, name=actor,
                                                   non_interval_warn=None, e_t=e_t)))
        todo.append((index, actor, frames, parts, keys, missing))
    built = iter_actor_volumes(requests)
    try:
        for index, actor, frames, parts, keys, missing in todo:
            act = plan.actors[actor]
            if missing:
                vol = next(built)
                for part in missing:
                    parts[part] = vol.parts[part]
                    if keys[part] is not None:
                        cache.save("mhv", keys[part], mhv_to_arrays(vol.parts[part]))
            ordered = {p: parts[p] for p in act.parts}
            _warn_non_interval(plan.timeline.keys[index].name, actor, ordered, e_t=e_t)
            eye = np.asarray(act.head.eye, dtype=float)[frames]
            gaze = np.asarray(act.head.gaze, dtype=float)[frames]
            yield ActorVolumes(name=actor, parts=ordered, eye=eye, gaze=gaze)
    finally:
        built.close()


def constraints_of(key_spec, *, voxel: float) -> tuple:
    """The constraint values of one script key (`mhvcsp.inputs.script.KeySpec`), in search order."""
    from .constraints import build_constraints

    vis = None
    if key_spec.visibility is not None:
        v = key_spec.visibility
        vis = {"half_angle": v.half_angle, "max_range": v.range, "occlusion": v.occlusion,
               "frames": v.frames}
    bounds = None
    if key_spec.bounds:
        bounds = {n: getattr(key_spec.bounds, n) for n in ("L", "theta_A", "theta_B")
                  if getattr(key_spec.bounds, n) is not None}
    return build_constraints(
        type=key_spec.type, mode=key_spec.mode, parts=key_spec.parts,
        forbid=key_spec.forbid, visibility=vis,
        tolerance={"frames": key_spec.tolerance.frames, "contact": key_spec.tolerance.contact},
        bounds=bounds,
    )


def key_problem(plan: EditPlan, index: int, *, cache: Cache | None = None):
    """The `KeyProblem` of key segment `index` (script order)."""
    return next(iter_key_problems(plan, [index], cache=cache))


def iter_key_problems(plan: EditPlan, indices, *, cache: Cache | None = None):
    """`key_problem` of every key segment of `indices`, in order, as an iterator; the MHVs of
    all of them are built together (`iter_key_volumes`)."""
    from .constraints import KeyProblem

    indices = list(indices)
    volumes = iter_key_volumes(plan, [(i, a) for i in indices for a in "AB"], cache=cache)
    try:
        for index in indices:
            spec = plan.script.keys[index]
            yield KeyProblem(
                name=spec.name,
                A=next(volumes),
                B=next(volumes),
                constraints=constraints_of(spec, voxel=plan.pitch),
                step_xy=plan.script.grid.step_xy,
                step_deg=plan.script.grid.step_deg,
            )
    finally:
        volumes.close()
