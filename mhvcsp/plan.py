"""From a validated edit script to the problems the engine solves.

An `EditPlan` holds the script, the two (lazily loaded) actors and the shared timeline.
`key_problem` builds the `KeyProblem` of one key segment: the MHVs of both actors over the
normalised key frames and the constraint values the script asks for. Both `mhvcsp search` and
`mhvcsp edit` start here, so a key segment means the same thing to both.

MHVs are expensive, so `Cache` keeps them on disk keyed by everything they depend on (the frame
files' paths, sizes and modification times, the frames used, the pitch, units and axes).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .volumes.mhv import MHV, ActorVolumes

__all__ = ["EditPlan", "plan_edit", "key_problem", "key_volumes", "constraints_of", "Cache"]


@dataclass(frozen=True, eq=False)
class EditPlan:
    """A validated script with its actors and timeline.

    Attributes
    ----------
    script : mhvcsp.inputs.script.EditScript
    actors : dict[str, mhvcsp.inputs.sequence.Actor]
        ``"A"`` and ``"B"``, frames loaded on demand.
    timeline : mhvcsp.timeline.Timeline
    """

    script: Any
    actors: dict
    timeline: Any

    @property
    def pitch(self) -> float:
        return float(self.script.grid.voxel)


def plan_edit(script) -> EditPlan:
    """The plan of a script (an `EditScript`, or the path of a TOML file to load)."""
    from .inputs.script import EditScript, load_script
    from .inputs.actors import load_actor
    from .timeline import Timeline

    if not isinstance(script, EditScript):
        script = load_script(script)
    actors = {name: load_actor(script, name) for name in ("A", "B")}
    timeline = Timeline.from_script(
        script, len(actors["A"].parts["body"]), len(actors["B"].parts["body"])
    )
    return EditPlan(script=script, actors=actors, timeline=timeline)


class Cache:
    """A folder of ``.npz`` files keyed by the SHA-256 of a JSON description of their inputs.

    ``Cache(None)`` caches nothing. Writes are atomic (temporary file, then rename), so a run
    that is interrupted leaves no corrupt entry. With `previous`, entries are also read from
    that folder (an earlier run's cache) but only ever written to `root`; `adopt_previous`
    then moves the entries of `previous` that `root` lacks into `root`.
    """

    def __init__(self, root: str | os.PathLike | None, *,
                 previous: str | os.PathLike | None = None):
        self.root = None if root is None else Path(root)
        self.previous = None if previous is None else Path(previous)

    def adopt_previous(self) -> None:
        """Move the earlier run's entries that this cache does not have into it."""
        if self.root is None or self.previous is None or not self.previous.is_dir():
            return
        for src in self.previous.glob("*/*.npz"):
            dst = self.root / src.parent.name / src.name
            if not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)

    @staticmethod
    def key(description: Any) -> str:
        text = json.dumps(description, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        if self.root is None:
            return None
        path = self.root / kind / f"{key}.npz"
        if not path.exists() and self.previous is not None:
            path = self.previous / kind / f"{key}.npz"
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except Exception:  # a damaged entry is recomputed, never trusted
            return None

    def save(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        if self.root is None:
            return
        folder = self.root / kind
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{key}.{os.getpid()}.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, folder / f"{key}.npz")


def _fingerprint(seq, frames: np.ndarray) -> list | None:
    """Paths, sizes and mtimes of the distinct source frames of a mesh sequence.

    None for a sequence without files (in memory, or generated from a BVH clip): its results
    are not cached, since nothing on disk identifies them.
    """
    out = []
    for k in np.unique(frames).tolist():
        path = seq.path(k) if hasattr(seq, "path") else None
        if path is None:
            return None
        st = os.stat(path)
        out.append((str(path), st.st_size, st.st_mtime_ns))
    return out


def _mhv_arrays(m: MHV) -> dict[str, np.ndarray]:
    return {"ijk": m.ijk, "t_start": m.t_start, "t_end": m.t_end, "frames": m.frames,
            "facing": m.facing, "meta": np.array([m.pitch, m.tau], dtype=np.float64)}


def _mhv_from_arrays(d: dict[str, np.ndarray], name: str) -> MHV:
    pitch, tau = d["meta"]
    return MHV(pitch=float(pitch), tau=int(tau), ijk=d["ijk"], t_start=d["t_start"],
               t_end=d["t_end"], frames=d["frames"], facing=d["facing"], name=name)


def _warn_non_interval(key: str, actor: str, parts: dict, fraction: float = 0.01) -> None:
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
                  "of frames, so the motion is not one-directional; split the key segment "
                  "where the motion turns back", NonIntervalWarning, stacklevel=3)


def key_volumes(plan: EditPlan, index: int, actor: str, *, cache: Cache | None = None
                ) -> ActorVolumes:
    """`ActorVolumes` of `actor` ("A"/"B") over the normalised key segment `index`."""
    from .volumes.mhv import build_actor_volumes

    seg = plan.timeline.keys[index]
    frames = np.asarray(seg.frames[actor], dtype=np.int64)
    act = plan.actors[actor]
    cache = cache or Cache(None)
    parts: dict[str, MHV] = {}
    missing = []
    keys = {}
    for part, seq in act.parts.items():
        files = _fingerprint(seq, frames)
        desc = {"v": 1, "part": part, "files": files,
                "frames": frames.tolist(), "pitch": plan.pitch,
                "units": plan.script.units, "up": plan.script.up}
        keys[part] = Cache.key(desc) if files is not None else None
        hit = cache.load("mhv", keys[part]) if keys[part] is not None else None
        if hit is None:
            missing.append(part)
        else:
            parts[part] = _mhv_from_arrays(hit, f"{actor}/{part}")
    if missing:
        class _Subset:  # the actor restricted to the parts still to build
            name = act.name
            head = act.head
            parts = {p: act.parts[p] for p in missing}

        built = build_actor_volumes(_Subset, frames, pitch=plan.pitch, name=actor,
                                    non_interval_warn=None)
        for part in missing:
            parts[part] = built.parts[part]
            if keys[part] is not None:
                cache.save("mhv", keys[part], _mhv_arrays(built.parts[part]))
    ordered = {p: parts[p] for p in act.parts}
    _warn_non_interval(seg.name, actor, ordered)
    eye = np.asarray(act.head.eye, dtype=float)[frames]
    gaze = np.asarray(act.head.gaze, dtype=float)[frames]
    return ActorVolumes(name=actor, parts=ordered, eye=eye, gaze=gaze)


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
    from .constraints import KeyProblem

    spec = plan.script.keys[index]
    return KeyProblem(
        name=spec.name,
        A=key_volumes(plan, index, "A", cache=cache),
        B=key_volumes(plan, index, "B", cache=cache),
        constraints=constraints_of(spec, voxel=plan.pitch),
        step_xy=plan.script.grid.step_xy,
        step_deg=plan.script.grid.step_deg,
    )
