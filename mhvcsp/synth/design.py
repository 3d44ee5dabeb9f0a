"""The design of the synthetic fight: its key segments, the plans of its sizes, the script's grid.

`KEYS` says what the edit script says of each key segment (`KeyDesign`), `PLANS` the order and
true length of the segments of each size, and `key_frames` how both actors move in a key
segment, in the *pair frame*: role 1 at the origin facing +x, role 2 at ``(D, 0)`` facing -x.
An actor's state is a dict ``{"root" (2,) metres, "yaw" radians, "rhand" (3,) metres, "sword"
(2,) radians, "lhand" (3,) metres}`` (the fields of `humanoid.BodyPose` but the feet).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..inputs.capsules import capsule_sdf
from .humanoid import BodyPose, Build, posed_parts

__all__ = [
    "FPS", "VOXEL", "STEP_XY", "STEP_DEG", "SIZES", "KeyDesign", "KEYS", "PLANS", "BIND_SHIFT",
    "PATH_LINES", "key_design_lines", "script_header_lines", "actor_script_lines",
    "key_script_lines", "make_state", "neutral_arms", "replace_state", "key_frames",
]

FPS = 25
VOXEL = 0.010
STEP_XY = 0.010
STEP_DEG = 2.0
SIZES = ("demo", "paper")


@dataclass(frozen=True)
class KeyDesign:
    """One key segment of the fight: what the edit script says about it."""

    name: str
    type: str
    parts: tuple
    forbid: tuple
    frames: int            # tolerance e_t
    contact: float         # tolerance e_c, metres
    mode: str | None = None


KEYS = {
    "attack-guard": KeyDesign("attack-guard", "end&end", ("sword", "sword"),
                              (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.010),
    "bind": KeyDesign("bind", "lateral&lateral", ("sword", "sword"),
                      (("body", "body"), ("sword", "body"), ("body", "sword")), 1, 0.010,
                      "always"),
    "after-guard": KeyDesign("after-guard", "start&start", ("sword", "sword"),
                             (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.010),
    "dodge": KeyDesign("dodge", "lateral&lateral", ("sword", "body"),
                       (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.010,
                       "never"),
    "punch": KeyDesign("punch", "end&lateral", ("glove", "body"),
                       (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.020),
    "after-punch": KeyDesign("after-punch", "start&lateral", ("glove", "body"),
                             (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.020),
    "push": KeyDesign("push", "end&start", ("glove", "body"),
                      (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.020),
    "push-back": KeyDesign("push-back", "start&end", ("body", "glove"),
                           (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.020),
    "counter": KeyDesign("counter", "end&end", ("sword", "sword"),
                         (("body", "body"), ("sword", "body"), ("body", "sword")), 2, 0.010),
}

# (segment name or key name, true duration in frames); "walk" and "hold" are transitional
PLANS = {
    "demo": [("walk", 14), ("attack-guard", 22), ("hold", 3), ("after-guard", 18),
             ("walk", 20), ("dodge", 26), ("walk", 20), ("punch", 20), ("walk", 14)],
    "paper": [("walk", 24), ("attack-guard", 22), ("hold", 3), ("bind", 20), ("hold", 3),
              ("after-guard", 18), ("walk", 30), ("dodge", 26), ("walk", 30), ("punch", 20),
              ("hold", 3), ("after-punch", 16), ("walk", 30), ("push", 20), ("walk", 30),
              ("push-back", 20), ("walk", 30), ("counter", 22), ("walk", None)],
}

AG_DISTANCE = 1.57
DODGE_DISTANCE = 1.10
BIND_SHIFT = 0.30
GLOVE_TARGET = np.array([0.54, 0.06, 1.30])
GLOVE_PENETRATION = 0.008
PRESS = 0.005   # metres a contact presses on while it is held
# The demo's own variants of two shared designs (the paper's data keeps the shared ones): in
# its dodge A thrusts from a less folded arm; in its punch B is already in place (it slides
# into the glove in the walk before) and both lower their sword hands by DEMO_LOWER; see
# `key_frames`.
DEMO_THRUST_FROM = np.array([0.12, -0.30, 1.30])
DEMO_LOWER = 0.06


PATH_LINES = ["[path]", "delta = 0.5", "lambda = 1.0", "alpha = 20.0", "v_k = 0.02",
              "r_k = 0.02", ""]


def script_header_lines(comment: str, *, anchor: str | None = None) -> list:
    """The lines of a synthetic edit script before its actors: `comment`, units, the grid."""
    return [comment, f"fps = {FPS}", 'units = "mm"', 'up = "y"',
            *([f'anchor = "{anchor}"'] if anchor is not None else []), "",
            "[grid]", f"voxel = {VOXEL:.3f}", f"step_xy = {STEP_XY:.3f}",
            f"step_deg = {STEP_DEG:.1f}", ""]


def actor_script_lines(name: str) -> list:
    """The ``[actors.NAME]`` table of a synthetic actor (body, sword and glove, head track)."""
    return [f"[actors.{name}]", f'frames = "{name}/body_{{frame:04d}}.ply"',
            f'parts = {{ sword = "{name}/sword_{{frame:04d}}.ply", '
            f'glove = "{name}/glove_{{frame:04d}}.ply" }}',
            f'head = "{name}/head.csv"', ""]


def key_script_lines(name: str, design, ranges: dict, *, between: bool) -> list:
    """A ``[[key]]`` table: `ranges` ``{actor: (start, stop)}`` of its two actors in order,
    ``between = [...]`` when `between` (a scene of more than two actors), the design's lines."""
    (p, rp), (q, rq) = ranges.items()
    return ["[[key]]", f'name = "{name}"', *([f'between = ["{p}", "{q}"]'] if between else []),
            f"{p} = [{rp[0]}, {rp[1]}]", f"{q} = [{rq[0]}, {rq[1]}]", *key_design_lines(design)]


def key_design_lines(d) -> list:
    """The lines of a ``[[key]]`` table after its frame ranges, from its `KeyDesign`."""
    forbid = ", ".join(f'["{x}", "{y}"]' for x, y in d.forbid)
    lines = [f'type = "{d.type}"'] + ([f'mode = "{d.mode}"'] if d.mode else [])
    return lines + [f'parts = ["{d.parts[0]}", "{d.parts[1]}"]', f"forbid = [{forbid}]",
                    "visibility = { half_angle = 40.0 }",
                    f"tolerance = {{ frames = {d.frames}, contact = {d.contact:.3f} }}", ""]


def make_state(root, yaw_deg, rhand, sword_deg, lhand) -> dict:
    return {"root": np.asarray(root, float), "yaw": math.radians(yaw_deg),
            "rhand": np.asarray(rhand, float), "sword": np.radians(np.asarray(sword_deg, float)),
            "lhand": np.asarray(lhand, float)}


def neutral_arms(build: Build) -> dict:
    h = build.height
    return {"rhand": np.array([0.12, -0.25, 0.55 * h]), "sword": np.radians([-15.0, -65.0]),
            "lhand": np.array([0.05, 0.28, 0.55 * h])}


def replace_state(state: dict, **kw) -> dict:
    out = dict(state)
    for k, v in kw.items():
        out[k] = np.asarray(v, float) if k != "yaw" else float(v)
    return out


def key_frames(kind: str, b1: Build, b2: Build, shift: float, *, size: str = "paper"
               ) -> tuple[list, list]:
    """Keyframes ``[(tau, state, profile)]`` of roles 1 and 2 in the pair frame.

    ``size="demo"`` gives the demo's variants of dodge and punch: every motion in them is
    one-directional, so no voxel is occupied in two intervals of frames (METHOD.md 2). The
    paper's thrust starts from a folded arm, whose upper arm then sweeps through where the
    hand was; its B slides 0.23 m sideways, so that limb, gap and limb pass over one voxel;
    its A holds the sword still, so the re-meshed capture's surface voxels flicker for longer
    than ``e_t``.
    """
    demo = size == "demo"
    n1, n2 = neutral_arms(b1), neutral_arms(b2)
    D = AG_DISTANCE
    if kind in ("attack-guard", "counter", "bind", "after-guard"):
        a_up = make_state((0, shift), 0, (0.10, -0.20, 1.62), (0, 105), n1["lhand"])
        # the blades meet at 0.78 and press 5 mm further into each other while held, so that
        # every voxel near the contact is occupied again by the last frame
        a_meet = replace_state(a_up, rhand=(0.45, -0.18, 1.300 + PRESS), sword=np.radians([0, 0]))
        a_hit = replace_state(a_up, rhand=(0.45, -0.18, 1.300), sword=np.radians([0, 0]))
        g_low = make_state((D, shift), 180, (0.32, -0.22, 1.00), (90, 0), n2["lhand"])
        g_meet = replace_state(g_low, rhand=(0.50, -0.22, 1.280 - PRESS))
        g_hit = replace_state(g_low, rhand=(0.50, -0.22, 1.280))
        if kind in ("attack-guard", "counter"):
            return ([(0, a_up, "lin"), (0.10, a_up, "lin"), (0.78, a_meet, "in3"), (1, a_hit, "lin")],
                    [(0, g_low, "lin"), (0.10, g_low, "lin"), (0.78, g_meet, "in3"), (1, g_hit, "lin")])
        if kind == "bind":
            a_end = replace_state(a_hit, root=(0, shift + BIND_SHIFT))
            g_end = replace_state(g_hit, root=(D, shift + BIND_SHIFT))
            return ([(0, a_hit, "lin"), (1, a_end, "smooth")],
                    [(0, g_hit, "lin"), (1, g_end, "smooth")])
        a_off = replace_state(a_hit, rhand=(0.12, -0.20, 1.60), sword=np.radians([0, 100]))
        g_off = replace_state(g_hit, rhand=(0.32, -0.22, 0.98), sword=np.radians([90, -10]))
        return ([(0, a_hit, "lin"), (0.7, a_off, "out3"), (1, a_off, "lin")],
                [(0, g_hit, "lin"), (0.7, g_off, "out3"), (1, g_off, "lin")])
    if kind == "dodge":
        # a thrust: every frame's blade overlaps the previous one along its axis, so the
        # swept volume is continuous however the normalisation samples it
        a0 = make_state((0, 0), 0, DEMO_THRUST_FROM if demo else (-0.05, -0.28, 1.40), (0, 8),
                        n1["lhand"])
        a1 = replace_state(a0, rhand=(0.50, -0.02, 1.47), sword=np.radians([2, 8]))
        d0 = make_state((DODGE_DISTANCE, 0), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
        d1 = replace_state(d0, root=(DODGE_DISTANCE + 0.55, 0))
        return ([(0, a0, "lin"), (0.50, a0, "lin"), (0.85, a1, "in2"), (1, a1, "lin")],
                [(0, d0, "lin"), (0.05, d0, "lin"), (0.38, d1, "smooth"), (1, d1, "lin")])
    if kind in ("punch", "after-punch", "push", "push-back"):
        D = _glove_distance(b1, b2, kind)
        yg = GLOVE_TARGET[1]
        p0 = make_state((0, 0), 0, n1["rhand"], np.degrees(n1["sword"]), (0.15, 0.24, 1.12))
        p1 = replace_state(p0, lhand=GLOVE_TARGET)
        p_meet = replace_state(p0, lhand=GLOVE_TARGET - [PRESS, 0, 0])
        if kind == "punch" and demo:
            # the sword hands move down at one speed through the whole segment
            d1 = make_state((D, yg + 0.05), 180, n2["rhand"], np.degrees(n2["sword"]),
                            n2["lhand"])
            d0 = replace_state(d1, rhand=n2["rhand"] + [0, 0, DEMO_LOWER])
            r0, lower = p0["rhand"], np.array([0, 0, -DEMO_LOWER])
            p0, p_meet, p1 = (replace_state(s, rhand=r0 + w * lower)
                              for s, w in ((p0, 0.0), (p_meet, 0.8), (p1, 1.0)))
            return ([(0, p0, "lin"), (0.80, p_meet, "lin"), (1, p1, "lin")],
                    [(0, d0, "lin"), (1, d1, "lin")])
        if kind == "punch":
            d0 = make_state((D, yg + 0.28), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
            d1 = replace_state(d0, root=(D, yg + 0.05))
            return ([(0, p0, "lin"), (0.15, p0, "lin"), (0.80, p_meet, "in2"), (1, p1, "lin")],
                    [(0, d0, "lin"), (0.10, d0, "lin"), (0.80, d1, "smooth"), (1, d1, "lin")])
        if kind == "after-punch":
            d0 = make_state((D, yg + 0.05), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
            d1 = replace_state(d0, root=(D, yg + 0.35))
            return ([(0, p1, "lin"), (0.6, p0, "out2"), (1, p0, "lin")],
                    [(0, d0, "lin"), (0.8, d1, "smooth"), (1, d1, "lin")])
        d0 = make_state((D, 0), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
        d1 = replace_state(d0, rhand=(0.15, -0.30, 1.45), sword=np.radians([-30, 75]),
                           lhand=(0.10, 0.32, 1.40))
        if kind == "push":
            # B gives way: it starts PRESS nearer and is pushed back to its place by 15 % of
            # the segment, so that every voxel of B near the glove's end is deep inside B at
            # the first frames. Held still, a voxel of its chest 0.1 mm inside the surface
            # flickered empty through the first 6 frames of the re-meshed capture (t_start 6 >
            # e_t), and the truth broke end&start (METHOD.md 2 closes gaps, not a late start)
            near = replace_state(d0, root=(D - PRESS, 0))
            return ([(0, p0, "lin"), (0.15, p0, "lin"), (0.80, p_meet, "in2"), (1, p1, "lin")],
                    [(0, near, "lin"), (0.15, d0, "out2"), (0.2, d0, "lin"),
                     (0.9, d1, "smooth"), (1, d1, "lin")])
        return ([(0, p0, "lin"), (0.15, p0, "lin"), (0.80, p_meet, "in2"), (1, p1, "lin")],
                [(0, d0, "lin"), (0.2, d0, "lin"), (0.9, d1, "smooth"), (1, d1, "lin")])
    raise ValueError(f"unknown key design {kind!r}")


def _glove_distance(b1: Build, b2: Build, kind: str) -> float:
    """Pair distance at which role 1's glove, at its target, sinks `GLOVE_PENETRATION` into
    role 2's body (role 2 at its final place of the segment)."""
    yg = GLOVE_TARGET[1]
    y2 = {"punch": yg + 0.05, "after-punch": yg + 0.05}.get(kind, 0.0)
    n2 = neutral_arms(b2)
    centre = GLOVE_TARGET.copy()

    def gap(D):
        pose = BodyPose(root=np.array([D, y2]), yaw=math.pi, rhand=n2["rhand"],
                        lhand=n2["lhand"], sword=n2["sword"])
        body = posed_parts(b2, pose)["body"][0]
        return float(capsule_sdf(centre, body, blend=b2.blend)[0]) - b1.glove_radius

    lo, hi = 0.4, 1.2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if gap(mid) < -GLOVE_PENETRATION:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
