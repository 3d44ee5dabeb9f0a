"""The actors of an edit script: `load_actor` builds an `Actor` from a validated `EditScript`.

An actor given by frame files (``frames``, ``parts``, ``head``) becomes file sequences
(`mhvcsp.inputs.sequence`); one given by ``bvh = "file.bvh"`` becomes capsule bodies generated
from the clip (`mhvcsp.inputs.bvh`). Only files are listed here; no mesh is opened.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from .sequence import UNIT_SCALE, Actor, HeadTrack, MeshSequence, convert_directions

if TYPE_CHECKING:  # pragma: no cover
    from .script import EditScript

__all__ = ["load_actor"]


def load_actor(script: "EditScript", name: str, *, cache_size: int = 16,
               hold_frames: bool = False) -> Actor:
    """Build actor `name` ("A" or "B") of a validated script; lists files, opens no mesh.

    Each part keeps its last `cache_size` frames read; `hold_frames` keeps every frame once
    read (a process that reads each frame several times, as ``mhvcsp demo``'s renders, figures
    and viewer do; memory grows with the capture)."""
    if name not in script.actors:
        raise KeyError(f"the script has no actor {name!r}; it has {sorted(script.actors)}")
    spec = script.actors[name]
    if getattr(spec, "bvh", None) is not None:
        return _held(_bvh_actor(script, name, cache_size=cache_size), hold_frames)
    parts = {}
    for part, source in spec.parts.items():
        where = f"actors.{name}.frames" if part == "body" else f"actors.{name}.parts.{part}"
        parts[part] = MeshSequence.from_source(
            source, name=f"{name}.{part}", units=script.units, up=script.up,
            cache_size=cache_size, what=f"{script.source}: {where}",
        )
    n = len(parts["body"])
    head = None
    if spec.head is not None:
        head = HeadTrack.from_csv(spec.head, units=script.units, up=script.up, n_frames=n)
    gaze = convert_directions(spec.gaze, up=script.up)[0]
    return _held(Actor(name, parts, head, fallback_gaze=gaze,
                       eye_height=spec.eye_height * UNIT_SCALE[script.units]), hold_frames)


def _held(actor: Actor, hold_frames: bool) -> Actor:
    """`actor`, its parts' frame caches as long as the parts when `hold_frames`."""
    if hold_frames:
        for seq in actor.parts.values():
            seq.cache_size = max(seq.cache_size, len(seq))
    return actor


def _bvh_actor(script: "EditScript", name: str, *, cache_size: int) -> Actor:
    """Actor `name` of a script that gives it as ``bvh = "file.bvh"`` (`bvh.bvh_actor`)."""
    from .bvh import Prop, bvh_actor

    b = script.actors[name].bvh
    props = {part: Prop(joint=p.joint, length=p.length, offset=p.offset, axis=p.axis,
                        radius=p.radius) for part, p in b.props.items()}
    return bvh_actor(name, b.path, fps=script.fps, scale=b.scale, up=b.up, start=b.start,
                     stop=b.stop, mirror=b.mirror, delay=b.delay, radius=b.radius,
                     remesh=b.remesh, props=props, gaze_axis=b.gaze_axis,
                     head_joint=b.head_joint, cache_size=cache_size,
                     what=f"{script.source}: actors.{name}")
