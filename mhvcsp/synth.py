"""A synthetic, separately captured two-actor sword fight with its edit script and ground truth.

Two humanoids (`mhvcsp.humanoid`: A 1.82 m, B 1.68 m, different girths and colours; parts
``body``, ``sword`` and ``glove``) perform one choreographed fight *together* in one world at
25 fps. Each actor is then written *as if captured alone*: in its own capture coordinates, at
its own tempo per segment, as frame-wise unstructured meshes. The edit script pairs the key
segments, and the ground truth says where the editor should put B.

In memory: `make_choreography(size, seed)` returns the joint scene (`Choreography`): per true
frame and actor the skeleton `Pose`, the segments, tempos and capture transforms; its methods
give capsules, meshes, head tracks, normalised frames and the ground truth. `check_key` is a
slow, obvious evaluation of every interaction and fidelity condition of a key segment on the
signed distance field, which the tests use to prove the data right.
On disk: `write_synthetic(out, size=..., seed=...)` (command ``mhvcsp synth``).

The fight (key segments, in order; ``demo`` has the first four marked *)
-------------------------------------------------------------------------
============== ================= ======================= ==========================================
name           type              parts (A, B)            what happens
============== ================= ======================= ==========================================
attack-guard*  end&end           sword, sword            A slashes down, B raises a horizontal
                                                         guard; the blades meet only at the end
bind           lateral&lateral   sword, sword            blades crossed, both side-step together
               always                                    (paper only)
after-guard*   start&start       sword, sword            the blades start together and part
dodge*         lateral&lateral   sword, body             A thrusts at head height through where B's
               never                                     head was, after B stepped back
punch*         end&lateral       glove, body             A's glove ends on B's chest while B
                                                         moves sideways into it
after-punch    start&lateral     glove, body             the glove starts on B and withdraws, B
                                                         moves on sideways (paper only)
push           end&start         glove, body             A's glove reaches B's still chest at the
                                                         end; B raises its arms (paper only)
push-back      start&end         body, glove             the same with roles swapped (paper only)
counter        end&end           sword, sword            attack-guard with B attacking (paper)
============== ================= ======================= ==========================================

Every contact is designed with margin: motions towards a contact accelerate into it and then
hold the contact pose for the last ~20 % of the segment (the temporal normalisation of
METHOD.md section 1 may drop the last frames of the longer actor), motions leaving a contact
start at full speed, and the fidelity pairs (bodies, swords against bodies) keep more than
one voxel apart in every key frame. Between key segments the actors walk (a curved path with a
gait) and turn to the next place of the fight; within a linked group (attack-guard, bind,
after-guard; punch, after-punch) three held frames separate the key segments.

Files written by `write_synthetic`
----------------------------------
``A/body_0000.ply``, ``A/sword_0000.ply``, ``A/glove_0000.ply``, ... (and ``B/...``)
    binary little-endian PLY per part and capture frame: float32 vertices in millimetres,
    y up (file ``(x, y, z) = 1000 * (x, z, -y)`` of the capture coordinates, z up), uint8
    vertex colours, triangle faces. Marching cubes of the signed distance field on a grid
    with a random sub-voxel offset per frame, so vertex counts and topology change every
    frame. A few transitional frames have small holes punched in the back.
``A/head.csv``, ``B/head.csv``
    ``frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z`` (FORMATS.md): eye = midpoint of the eyes
    in mm, gaze = unit head-forward direction, both in the file axes.
``edit.toml``
    the edit script (FORMATS.md), key ranges in each actor's own frame numbers.
``ground_truth.json``
    ``generator``: ``{"size", "seed", "version"}``.
    ``fps``, ``voxel`` (metres, the script's pitch used for the roots).
    ``key``: list in script order, each with ``name``, ``type``, ``x``, ``y`` (metres),
    ``phi`` (degrees in [0, 360)), ``L`` (metres), ``theta_A``, ``theta_B`` (degrees in
    (-180, 180]) in the pose convention of FORMATS.md; ``grid_pose``: the same rounded to the
    search grid (``x - C^A_x`` a multiple of ``step_xy``, ``phi`` of ``step_deg``);
    ``root_A``, ``root_B`` (3,): MHV roots in A's and in B's capture coordinates (metres,
    z up); ``facing_A``, ``facing_B`` (2,): mean facings in the same coordinates; ``A``,
    ``B``: capture frame ranges ``[start, stop)``; ``tau``: normalised length; ``true``:
    the true frame range.
    ``segments``: every segment in order with ``kind`` (key or transitional), ``name``,
    ``true`` ``[start, stop)``, ``A`` and ``B`` capture ranges, ``tempo`` (capture length /
    true length per actor) and ``timeline`` ``[start, stop)`` after normalisation.
    ``frames``: ``{"true", "timeline", "A", "B"}`` frame counts.
    ``correspondence``: ``{"A": [...], "B": [...]}``, for each true frame the capture frame
    showing the nearest instant; ``source_time``: for each capture frame its true time
    (fractional true frames).
    ``capture``: per actor ``yaw_deg``, ``offset`` (metres) and ``matrix`` (4x4), the rigid
    map world -> capture coordinates (metres, z up), and ``height``.
    ``relative``: ``matrix`` (4x4) B capture -> A capture and ``phi`` (degrees): the one rigid
    edit that restores the true scene for every key segment.

The true placement holds for every key: B's root ``C^B`` (in B's capture) mapped by
``relative`` is ``(x, y)`` and ``phi`` is its rotation, so ``q' = R(phi) (q - C^B) + (x, y,
C^B_z)`` (docs/internals.md) is exactly ``relative`` applied to ``q``.
"""
from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ScriptError
from .humanoid import (SHIRT, SHOES, SKIN, TROUSERS, Build, Pose, eye_and_gaze,
                       occupied_voxels, posed_parts, surface_mesh, transform_capsules,
                       _capsule_distance)

__all__ = [
    "Choreography",
    "KeyDesign",
    "KeyCheck",
    "make_choreography",
    "write_synthetic",
    "check_key",
    "grid_pose",
    "SIZES",
]

FPS = 25
VOXEL = 0.010
STEP_XY = 0.010
STEP_DEG = 2.0
TEMPO_RANGE = (0.75, 1.35)
PAPER_TIMELINE = 425
SPACING = {"body": 0.013, "sword": 0.008, "glove": 0.008}
PARTS = ("body", "sword", "glove")
SIZES = ("demo", "paper")


# ---------------------------------------------------------------------------------------
# key segment designs (pair frame: role 1 at the origin facing +x, role 2 at (D, 0) facing -x)
# ---------------------------------------------------------------------------------------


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


def _state(root, yaw_deg, rhand, sword_deg, lhand) -> dict:
    return {"root": np.asarray(root, float), "yaw": math.radians(yaw_deg),
            "rhand": np.asarray(rhand, float), "sword": np.radians(np.asarray(sword_deg, float)),
            "lhand": np.asarray(lhand, float)}


def _neutral(build: Build) -> dict:
    h = build.height
    return {"rhand": np.array([0.12, -0.25, 0.55 * h]), "sword": np.radians([-15.0, -65.0]),
            "lhand": np.array([0.05, 0.28, 0.55 * h])}


def _with(state: dict, **kw) -> dict:
    out = dict(state)
    for k, v in kw.items():
        out[k] = np.asarray(v, float) if k != "yaw" else float(v)
    return out


def _key_frames(kind: str, b1: Build, b2: Build, shift: float) -> tuple[list, list]:
    """Keyframes ``[(tau, state, profile)]`` of roles 1 and 2 in the pair frame."""
    n1, n2 = _neutral(b1), _neutral(b2)
    D = AG_DISTANCE
    if kind in ("attack-guard", "counter", "bind", "after-guard"):
        a_up = _state((0, shift), 0, (0.10, -0.20, 1.62), (0, 105), n1["lhand"])
        # the blades meet at 0.78 and press 5 mm further into each other while held, so that
        # every voxel near the contact is occupied again by the last frame
        a_meet = _with(a_up, rhand=(0.45, -0.18, 1.300 + PRESS), sword=np.radians([0, 0]))
        a_hit = _with(a_up, rhand=(0.45, -0.18, 1.300), sword=np.radians([0, 0]))
        g_low = _state((D, shift), 180, (0.32, -0.22, 1.00), (90, 0), n2["lhand"])
        g_meet = _with(g_low, rhand=(0.50, -0.22, 1.280 - PRESS))
        g_hit = _with(g_low, rhand=(0.50, -0.22, 1.280))
        if kind in ("attack-guard", "counter"):
            return ([(0, a_up, "lin"), (0.10, a_up, "lin"), (0.78, a_meet, "in3"), (1, a_hit, "lin")],
                    [(0, g_low, "lin"), (0.10, g_low, "lin"), (0.78, g_meet, "in3"), (1, g_hit, "lin")])
        if kind == "bind":
            a_end = _with(a_hit, root=(0, shift + BIND_SHIFT))
            g_end = _with(g_hit, root=(D, shift + BIND_SHIFT))
            return ([(0, a_hit, "lin"), (1, a_end, "smooth")],
                    [(0, g_hit, "lin"), (1, g_end, "smooth")])
        a_off = _with(a_hit, rhand=(0.12, -0.20, 1.60), sword=np.radians([0, 100]))
        g_off = _with(g_hit, rhand=(0.32, -0.22, 0.98), sword=np.radians([90, -10]))
        return ([(0, a_hit, "lin"), (0.7, a_off, "out3"), (1, a_off, "lin")],
                [(0, g_hit, "lin"), (0.7, g_off, "out3"), (1, g_off, "lin")])
    if kind == "dodge":
        # a thrust: every frame's blade overlaps the previous one along its axis, so the
        # swept volume is continuous however the normalisation samples it
        a0 = _state((0, 0), 0, (-0.05, -0.28, 1.40), (0, 8), n1["lhand"])
        a1 = _with(a0, rhand=(0.50, -0.02, 1.47), sword=np.radians([2, 8]))
        d0 = _state((DODGE_DISTANCE, 0), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
        d1 = _with(d0, root=(DODGE_DISTANCE + 0.55, 0))
        return ([(0, a0, "lin"), (0.50, a0, "lin"), (0.85, a1, "in2"), (1, a1, "lin")],
                [(0, d0, "lin"), (0.05, d0, "lin"), (0.38, d1, "smooth"), (1, d1, "lin")])
    if kind in ("punch", "after-punch", "push", "push-back"):
        D = _glove_distance(b1, b2, kind)
        yg = GLOVE_TARGET[1]
        p0 = _state((0, 0), 0, n1["rhand"], np.degrees(n1["sword"]), (0.15, 0.24, 1.12))
        p1 = _with(p0, lhand=GLOVE_TARGET)
        p_meet = _with(p0, lhand=GLOVE_TARGET - [PRESS, 0, 0])
        if kind == "punch":
            d0 = _state((D, yg + 0.28), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
            d1 = _with(d0, root=(D, yg + 0.05))
            return ([(0, p0, "lin"), (0.15, p0, "lin"), (0.80, p_meet, "in2"), (1, p1, "lin")],
                    [(0, d0, "lin"), (0.10, d0, "lin"), (0.80, d1, "smooth"), (1, d1, "lin")])
        if kind == "after-punch":
            d0 = _state((D, yg + 0.05), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
            d1 = _with(d0, root=(D, yg + 0.35))
            return ([(0, p1, "lin"), (0.6, p0, "out2"), (1, p0, "lin")],
                    [(0, d0, "lin"), (0.8, d1, "smooth"), (1, d1, "lin")])
        d0 = _state((D, 0), 180, n2["rhand"], np.degrees(n2["sword"]), n2["lhand"])
        d1 = _with(d0, rhand=(0.15, -0.30, 1.45), sword=np.radians([-30, 75]),
                   lhand=(0.10, 0.32, 1.40))
        return ([(0, p0, "lin"), (0.15, p0, "lin"), (0.80, p_meet, "in2"), (1, p1, "lin")],
                [(0, d0, "lin"), (0.2, d0, "lin"), (0.9, d1, "smooth"), (1, d1, "lin")])
    raise ValueError(f"unknown key design {kind!r}")


def _glove_distance(b1: Build, b2: Build, kind: str) -> float:
    """Pair distance at which role 1's glove, at its target, sinks `GLOVE_PENETRATION` into
    role 2's body (role 2 at its final place of the segment)."""
    yg = GLOVE_TARGET[1]
    y2 = {"punch": yg + 0.05, "after-punch": yg + 0.05}.get(kind, 0.0)
    n2 = _neutral(b2)
    centre = GLOVE_TARGET.copy()

    def gap(D):
        pose = Pose(root=np.array([D, y2]), yaw=math.pi, rhand=n2["rhand"], lhand=n2["lhand"],
                    sword=n2["sword"])
        body = posed_parts(b2, pose)["body"][0]
        from .humanoid import capsule_sdf
        return float(capsule_sdf(centre, body, blend=b2.blend)[0]) - b1.glove_radius

    lo, hi = 0.4, 1.2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if gap(mid) < -GLOVE_PENETRATION:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------------------
# tracks: keyframes per segment, evaluated at continuous true time
# ---------------------------------------------------------------------------------------

_PROFILES = {
    "lin": lambda t: t,
    "smooth": lambda t: t * t * (3 - 2 * t),
    "in2": lambda t: t * t,
    "in3": lambda t: t * t * t,
    "out2": lambda t: 1 - (1 - t) ** 2,
    "out3": lambda t: 1 - (1 - t) ** 3,
}


def _lerp_state(s0: dict, s1: dict, w: float) -> dict:
    return {k: s0[k] + (s1[k] - s0[k]) * w for k in s0}


@dataclass(frozen=True, eq=False)
class _Track:
    """One segment of one actor: keyframes in the world, or a walk between two states."""

    keys: tuple                 # ((tau, state, profile), ...)
    walk: bool = False
    bend: float = 0.0           # walk: lateral bulge of the path, metres
    neutral: dict | None = None

    def at(self, tau: float) -> dict:
        tau = min(max(tau, 0.0), 1.0)
        if self.walk:
            (_, s0, _), (_, s1, _) = self.keys
            w = _PROFILES["smooth"](tau)
            out = _lerp_state(s0, s1, w)
            p0, p1 = s0["root"], s1["root"]
            d = p1 - p0
            perp = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
            ctrl = 0.5 * (p0 + p1) + perp * self.bend
            out["root"] = (1 - w) ** 2 * p0 + 2 * w * (1 - w) * ctrl + w * w * p1
            relax = math.sin(math.pi * tau) ** 2
            for k in ("rhand", "sword", "lhand"):
                out[k] = out[k] + (self.neutral[k] - out[k]) * relax
            return out
        keys = self.keys
        for (t0, s0, _), (t1, s1, prof) in zip(keys[:-1], keys[1:]):
            if tau <= t1 or t1 >= 1.0:
                w = 0.0 if t1 <= t0 else _PROFILES[prof](min(max((tau - t0) / (t1 - t0), 0), 1))
                return _lerp_state(s0, s1, w)
        return dict(keys[-1][1])


@dataclass(frozen=True)
class Segment:
    """One segment of the true timeline and its length in each capture."""

    kind: str           # "key" or "transitional"
    name: str
    start: int          # first true frame
    length: int         # true frames
    lengths: dict       # {"A": capture frames, "B": capture frames}
    design: KeyDesign | None = None

    @property
    def tau(self) -> int:
        return min(self.lengths["A"], self.lengths["B"])


@dataclass(frozen=True, eq=False)
class Choreography:
    """The joint scene: both actors in one world, and how each was captured.

    Attributes
    ----------
    size, seed : the generator settings.
    builds : {"A": Build, "B": Build}.
    segments : tuple of `Segment`, in time order (transitional, key, ..., transitional).
    capture : {"A": (yaw radians, offset (2,) metres)}: world -> capture is
        ``p_c = R(yaw) p_w + (offset, 0)``.
    """

    size: str
    seed: int
    builds: dict
    segments: tuple
    capture: dict
    tracks: dict = field(repr=False)        # {"A": [_Track per segment], "B": [...]}
    gait: dict = field(repr=False)          # {"A": (times, cumulative distance)}

    # -- time ------------------------------------------------------------------------------
    @property
    def n_true(self) -> int:
        return sum(s.length for s in self.segments)

    def n_frames(self, actor: str) -> int:
        """Number of frames of the actor's capture."""
        return sum(s.lengths[actor] for s in self.segments)

    @property
    def n_timeline(self) -> int:
        return sum(s.tau for s in self.segments)

    @property
    def keys(self) -> list:
        return [s for s in self.segments if s.kind == "key"]

    def capture_range(self, actor: str, seg: int) -> tuple[int, int]:
        """``(start, stop)`` of segment `seg` in the actor's capture frames."""
        start = sum(s.lengths[actor] for s in self.segments[:seg])
        return start, start + self.segments[seg].lengths[actor]

    def source_time(self, actor: str, frame: int) -> float:
        """True time (fractional true frames) shown by capture frame `frame` of `actor`."""
        seg, local = self._locate(actor, frame)
        s = self.segments[seg]
        n = s.lengths[actor]
        return s.start + (local * (s.length - 1) / (n - 1) if n > 1 else 0.0)

    def _locate(self, actor: str, frame: int) -> tuple[int, int]:
        start = 0
        for i, s in enumerate(self.segments):
            if frame < start + s.lengths[actor]:
                return i, frame - start
            start += s.lengths[actor]
        raise IndexError(f"frame {frame} outside the {start} frames of actor {actor}")

    def normalised_frames(self, actor: str, seg: int) -> np.ndarray:
        """(tau,) int: the capture frames the editor keeps of segment `seg` (METHOD.md 1)."""
        from .timeline import normalise

        s = self.segments[seg]
        return self.capture_range(actor, seg)[0] + normalise(s.lengths[actor], s.tau)

    def correspondence(self, actor: str) -> np.ndarray:
        """(n_true,) int: for each true frame the capture frame showing the nearest instant."""
        out = []
        for i, s in enumerate(self.segments):
            n = s.lengths[actor]
            start = self.capture_range(actor, i)[0]
            u = np.arange(s.length)
            out.append(start + np.rint(u * (n - 1) / max(s.length - 1, 1)).astype(int))
        return np.concatenate(out)

    # -- poses -----------------------------------------------------------------------------
    def _state(self, actor: str, u: float) -> dict:
        u = min(max(u, 0.0), self.n_true - 1.0)
        for i, s in enumerate(self.segments):
            if u <= s.start + s.length - 1 or i == len(self.segments) - 1:
                tau = (u - s.start) / (s.length - 1) if s.length > 1 else 0.0
                if tau < 0 and i > 0:   # between the last frame of i-1 and the first of i
                    prev = self.segments[i - 1]
                    w = u - (prev.start + prev.length - 1)
                    return _lerp_state(self.tracks[actor][i - 1].at(1.0),
                                       self.tracks[actor][i].at(0.0), w)
                return self.tracks[actor][i].at(tau)
        raise AssertionError("unreachable")

    def pose(self, actor: str, u: float) -> Pose:
        """The skeleton pose of `actor` at true time `u` (fractional frames), in the world."""
        st = self._state(actor, u)
        feet = self._feet(actor, u, st)
        return Pose(root=st["root"], yaw=float(st["yaw"]), rhand=st["rhand"],
                    lhand=st["lhand"], sword=st["sword"], feet=feet)

    def _feet(self, actor: str, u: float, st: dict) -> np.ndarray:
        build = self.builds[actor]
        times, dist = self.gait[actor]
        h = 0.05
        ra = self._state(actor, u - h)["root"]
        rb = self._state(actor, u + h)["root"]
        vel = (rb - ra) / (2 * h)
        speed = float(np.hypot(*vel))
        ramp = min(1.0, speed / 0.02)
        phase = math.pi * float(np.interp(u, times, dist)) / (0.36 * build.s)
        c, s = math.cos(-st["yaw"]), math.sin(-st["yaw"])
        d = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]]) / max(speed, 1e-9)
        feet = build.stance()
        amp = 0.13 * build.s * ramp * math.sin(phase)
        lift = 0.06 * build.s * ramp
        feet[1, :2] += d * amp
        feet[0, :2] -= d * amp
        feet[1, 2] += lift * max(0.0, math.cos(phase))
        feet[0, 2] += lift * max(0.0, -math.cos(phase))
        return feet

    # -- geometry --------------------------------------------------------------------------
    def capture_matrix(self, actor: str) -> np.ndarray:
        """(4, 4): world -> the actor's capture coordinates (metres, z up)."""
        yaw, off = self.capture[actor]
        m = np.eye(4)
        c, s = math.cos(yaw), math.sin(yaw)
        m[:2, :2] = [[c, -s], [s, c]]
        m[:2, 3] = off
        return m

    def relative_matrix(self) -> np.ndarray:
        """(4, 4): B's capture coordinates -> A's capture coordinates (the true edit of B)."""
        return self.capture_matrix("A") @ np.linalg.inv(self.capture_matrix("B"))

    def parts_at(self, actor: str, u: float, *, frame: str = "capture",
                 matrix: np.ndarray | None = None) -> dict:
        """``{part: (caps (n, 7), groups)}`` of `actor` at true time `u`.

        `frame` is ``"world"`` or ``"capture"`` (the actor's own); `matrix` (4, 4) overrides
        it with any map from the world.
        """
        parts = posed_parts(self.builds[actor], self.pose(actor, u))
        if matrix is None:
            if frame == "world":
                return parts
            matrix = self.capture_matrix(actor)
        R, t = matrix[:3, :3], matrix[:3, 3]
        return {k: (transform_capsules(c, R, t), g) for k, (c, g) in parts.items()}

    def head(self, actor: str, u: float) -> tuple[np.ndarray, np.ndarray]:
        """Eye (3,) and gaze (3,) at true time `u` in the actor's capture coordinates."""
        eye, gaze = eye_and_gaze(self.builds[actor], self.pose(actor, u))
        m = self.capture_matrix(actor)
        return m[:3, :3] @ eye + m[:3, 3], m[:3, :3] @ gaze


# ---------------------------------------------------------------------------------------
# building the choreography
# ---------------------------------------------------------------------------------------

BUILDS = {
    "A": Build(height=1.82, girth=1.05, shirt=(170, 40, 40), trousers=(40, 50, 90),
               skin=(224, 182, 150)),
    "B": Build(height=1.68, girth=0.95, shirt=(40, 130, 70), trousers=(110, 110, 110),
               skin=(170, 120, 90), leather=(60, 40, 30)),
}

_ROLES = {"counter": ("B", "A"), "push-back": ("B", "A")}   # (role 1, role 2); else (A, B)


def make_choreography(size: str = "demo", seed: int = 0) -> Choreography:
    """The joint scene of the synthetic fight (no files).

    Parameters
    ----------
    size : ``"demo"`` (4 key segments, about 140 timeline frames) or ``"paper"`` (9 key
        segments, exactly 425 timeline frames after normalisation).
    seed : places of the fight, walking paths, tempos and capture transforms.
    """
    if size not in PLANS:
        raise ScriptError(f"synthetic size {size!r} is not known; use one of {list(SIZES)}")
    rng = np.random.default_rng([int(seed), 7919])
    plan = PLANS[size]
    builds = dict(BUILDS)

    # one pair frame per group of linked key segments
    W, rho = np.zeros(2), rng.uniform(0, 2 * math.pi)
    key_tracks, names = [], []
    shift = 0.0
    prev_kind = None
    for name, _ in plan:
        if name in ("walk", "hold"):
            prev_kind = name
            continue
        if prev_kind == "walk" and names:
            step = rng.uniform(1.3, 2.0)
            ang = rng.uniform(0, 2 * math.pi)
            W = W + step * np.array([math.cos(ang), math.sin(ang)])
            W = np.clip(W, -3.5, 3.5)
            rho = rho + rng.choice([-1, 1]) * rng.uniform(math.radians(40), math.radians(120))
            shift = 0.0
        r1, r2 = _ROLES.get(name, ("A", "B"))
        k1, k2 = _key_frames(name, builds[r1], builds[r2], shift)
        if name == "bind":
            shift += BIND_SHIFT
        keys = {r1: k1, r2: k2}
        R = np.array([[math.cos(rho), -math.sin(rho)], [math.sin(rho), math.cos(rho)]])
        world = {}
        for actor in "AB":
            world[actor] = tuple(
                (t, _with(st, root=W + R @ st["root"], yaw=st["yaw"] + rho), prof)
                for t, st, prof in keys[actor])
            _check_reach(builds[actor], world[actor], name, actor)
        key_tracks.append(world)
        names.append(name)
        prev_kind = name

    # segments and tracks; transitional segments connect the key states
    tracks = {"A": [], "B": []}
    ki = 0
    durations = []
    for idx, (name, dur) in enumerate(plan):
        durations.append(dur)
        for actor in "AB":
            neutral = _neutral(builds[actor])
            if name in ("walk", "hold"):
                prev = key_tracks[ki - 1][actor][-1][1] if ki > 0 else None
                nxt = key_tracks[ki][actor][0][1] if ki < len(key_tracks) else None
                if prev is None:
                    ang = rng.uniform(0, 2 * math.pi)
                    prev = _with(nxt, root=nxt["root"] + 1.8 * np.array([math.cos(ang), math.sin(ang)]),
                                 yaw=nxt["yaw"] + rng.uniform(-1.5, 1.5), **neutral)
                if nxt is None:
                    ang = rng.uniform(0, 2 * math.pi)
                    nxt = _with(prev, root=prev["root"] + 1.8 * np.array([math.cos(ang), math.sin(ang)]),
                                yaw=prev["yaw"] + rng.uniform(-1.5, 1.5), **neutral)
                nxt = _unwrap(nxt, prev["yaw"])
                if ki < len(key_tracks):
                    key_tracks[ki][actor] = tuple((t, _unwrap(st, prev["yaw"]), p)
                                                  for t, st, p in key_tracks[ki][actor])
                    nxt = key_tracks[ki][actor][0][1]
                if name == "hold":
                    tracks[actor].append(_Track(keys=((0, prev, "lin"), (1, nxt, "lin"))))
                else:
                    bend = rng.choice([-1, 1]) * rng.uniform(0.25, 0.5)
                    tracks[actor].append(_Track(keys=((0, prev, "lin"), (1, nxt, "lin")),
                                                walk=True, bend=bend, neutral=neutral))
            else:
                tracks[actor].append(_Track(keys=key_tracks[ki][actor]))
        if name not in ("walk", "hold"):
            ki += 1

    # tempos: capture lengths per segment and actor
    lengths = []
    for name, dur in plan:
        if dur is None:
            lengths.append(None)
            continue
        n = {a: max(2, int(round(dur * rng.uniform(*TEMPO_RANGE)))) for a in "AB"}
        lengths.append(n)
    if None in lengths:
        i = lengths.index(None)
        rest = PAPER_TIMELINE - sum(min(n.values()) for n in lengths if n is not None)
        if rest < 4:
            raise RuntimeError("the paper plan's segments are too long for 425 frames")
        s = {a: rng.uniform(*TEMPO_RANGE) for a in "AB"}
        short = min(s, key=s.get)
        dur = max(2, int(round(rest / s[short])))
        n = {short: rest}
        other = "B" if short == "A" else "A"
        n[other] = max(rest, int(round(dur * s[other])))
        lengths[i] = n
        durations[i] = dur
    segments, start = [], 0
    for (name, _), dur, n in zip(plan, durations, lengths):
        kind = "transitional" if name in ("walk", "hold") else "key"
        segments.append(Segment(kind=kind, name=name, start=start, length=int(dur), lengths=n,
                                design=KEYS.get(name)))
        start += int(dur)

    capture = {a: (rng.uniform(0, 2 * math.pi), rng.uniform(-2.0, 2.0, 2)) for a in "AB"}
    choreo = Choreography(size=size, seed=int(seed), builds=builds, segments=tuple(segments),
                          capture=capture, tracks=tracks, gait={})
    for actor in "AB":
        times = np.linspace(0, choreo.n_true - 1, 8 * choreo.n_true)
        roots = np.array([choreo._state(actor, u)["root"] for u in times])
        dist = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(roots, axis=0).T))])
        choreo.gait[actor] = (times, dist)
    return choreo


def _unwrap(state: dict, ref_yaw: float) -> dict:
    k = round((ref_yaw - state["yaw"]) / (2 * math.pi))
    return _with(state, yaw=state["yaw"] + 2 * math.pi * k) if k else state


def _check_reach(build: Build, keys, name: str, actor: str) -> None:
    for _, st, _ in keys:
        for side, hand in ((-1, st["rhand"]), (1, st["lhand"])):
            d = float(np.linalg.norm(np.asarray(hand) - build.shoulder(side)))
            if d > build.reach - 0.005:
                raise RuntimeError(f"key {name}: actor {actor} cannot reach {hand} ({d:.3f} m)")


# ---------------------------------------------------------------------------------------
# ground truth
# ---------------------------------------------------------------------------------------


def _signed_deg(a: np.ndarray, b: np.ndarray) -> float:
    ang = math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))
    return 180.0 if ang <= -180.0 else ang


def _rot2(deg: float) -> np.ndarray:
    r = math.radians(deg)
    return np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])


def segment_voxels(choreo: Choreography, actor: str, seg: int, *, pitch: float = VOXEL,
                   matrix: np.ndarray | None = None) -> dict:
    """Per part, the occupied voxels of every normalised frame of segment `seg`.

    Returns ``{part: [ (m_t, 3) int64 per frame ]}``, in the actor's capture coordinates
    (or those of `matrix`, a 4x4 map from the world).
    """
    out = {p: [] for p in PARTS}
    for f in choreo.normalised_frames(actor, seg):
        parts = choreo.parts_at(actor, choreo.source_time(actor, int(f)), matrix=matrix)
        for p in PARTS:
            blend = choreo.builds[actor].blend if p == "body" else 0.0
            out[p].append(occupied_voxels(parts[p][0], pitch, blend=blend))
    return out


_KEY_BITS = 21


def _encode(v: np.ndarray) -> np.ndarray:
    """(m,) int64 keys of voxel indices (m, 3), order-preserving (lexicographic)."""
    v = np.asarray(v, np.int64) + (1 << (_KEY_BITS - 1))
    return (v[:, 0] << (2 * _KEY_BITS)) | (v[:, 1] << _KEY_BITS) | v[:, 2]


def _decode(k: np.ndarray) -> np.ndarray:
    mask = (1 << _KEY_BITS) - 1
    v = np.stack([k >> (2 * _KEY_BITS), (k >> _KEY_BITS) & mask, k & mask], axis=1)
    return v - (1 << (_KEY_BITS - 1))


def _root(frames: dict, pitch: float) -> np.ndarray:
    keys = np.unique(np.concatenate([_encode(v) for p in frames.values() for v in p]))
    return (_decode(keys).mean(axis=0) + 0.5) * pitch


def head_track(choreo: Choreography, actor: str) -> tuple[np.ndarray, np.ndarray]:
    """Eye ``(n, 3)`` (mm) and gaze ``(n, 3)`` (unit) per capture frame in the *file* axes
    (y up), rounded as written to ``head.csv``."""
    eyes, gazes = [], []
    for f in range(choreo.n_frames(actor)):
        e, g = choreo.head(actor, choreo.source_time(actor, f))
        eyes.append(_to_file(e) * 1000.0)
        gazes.append(_to_file(g))
    return np.round(np.array(eyes), 3), np.round(np.array(gazes), 6)


def _to_file(p: np.ndarray) -> np.ndarray:
    """Capture coordinates (z up) -> file axes (y up): (x, y, z) -> (x, z, -y)."""
    p = np.asarray(p, float)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def _facing(gaze_file: np.ndarray) -> np.ndarray:
    g = np.stack([gaze_file[:, 0], -gaze_file[:, 2]], axis=1)    # back to capture (x, y)
    g = g / np.linalg.norm(g, axis=1, keepdims=True)
    m = g.mean(axis=0)
    return m / np.hypot(*m)


def grid_pose(pose: dict, root_A: np.ndarray, *, step_xy: float = STEP_XY,
              step_deg: float = STEP_DEG) -> dict:
    """The search-grid pose nearest to a continuous pose ``{"x", "y", "phi"}``."""
    x = root_A[0] + round((pose["x"] - root_A[0]) / step_xy) * step_xy
    y = root_A[1] + round((pose["y"] - root_A[1]) / step_xy) * step_xy
    phi = (round(pose["phi"] / step_deg) * step_deg) % 360.0
    return {"x": float(x), "y": float(y), "phi": float(phi)}


def ground_truth(choreo: Choreography, *, pitch: float = VOXEL, voxels: dict | None = None) -> dict:
    """The ``ground_truth.json`` content (see the module docstring).

    `voxels` may hold ``{(actor, seg): segment_voxels(...)}`` already computed.
    """
    rel = choreo.relative_matrix()
    phi = math.degrees(math.atan2(rel[1, 0], rel[0, 0])) % 360.0
    gaze = {a: head_track(choreo, a)[1] for a in "AB"}
    keys = []
    for i, s in enumerate(choreo.segments):
        if s.kind != "key":
            continue
        roots, facings = {}, {}
        for a in "AB":
            vox = (voxels or {}).get((a, i)) or segment_voxels(choreo, a, i, pitch=pitch)
            roots[a] = _root(vox, pitch)
            facings[a] = _facing(gaze[a][choreo.normalised_frames(a, i)])
        cb = rel[:3, :3] @ roots["B"] + rel[:3, 3]
        d = cb[:2] - roots["A"][:2]
        fb = _rot2(phi) @ facings["B"]
        entry = {
            "name": s.name, "type": s.design.type,
            "x": float(cb[0]), "y": float(cb[1]), "phi": float(phi),
            "L": float(np.hypot(*d)),
            "theta_A": _signed_deg(facings["A"], d), "theta_B": _signed_deg(fb, -d),
        }
        entry["grid_pose"] = grid_pose(entry, roots["A"])
        entry.update({
            "root_A": roots["A"].tolist(), "root_B": roots["B"].tolist(),
            "facing_A": facings["A"].tolist(), "facing_B": facings["B"].tolist(),
            "A": list(choreo.capture_range("A", i)), "B": list(choreo.capture_range("B", i)),
            "tau": s.tau, "true": [s.start, s.start + s.length],
        })
        keys.append(entry)
    segs, t0 = [], 0
    for i, s in enumerate(choreo.segments):
        segs.append({"kind": s.kind, "name": s.name, "true": [s.start, s.start + s.length],
                     "A": list(choreo.capture_range("A", i)),
                     "B": list(choreo.capture_range("B", i)),
                     "tempo": {a: s.lengths[a] / s.length for a in "AB"},
                     "timeline": [t0, t0 + s.tau]})
        t0 += s.tau
    from . import __version__ as version
    return {
        "generator": {"size": choreo.size, "seed": choreo.seed, "version": version},
        "fps": FPS, "voxel": pitch,
        "key": keys,
        "segments": segs,
        "frames": {"true": choreo.n_true, "timeline": choreo.n_timeline,
                   "A": choreo.n_frames("A"), "B": choreo.n_frames("B")},
        "correspondence": {a: choreo.correspondence(a).tolist() for a in "AB"},
        "source_time": {a: [round(choreo.source_time(a, f), 6)
                            for f in range(choreo.n_frames(a))] for a in "AB"},
        "capture": {a: {"yaw_deg": math.degrees(choreo.capture[a][0]) % 360.0,
                        "offset": [float(v) for v in choreo.capture[a][1]],
                        "matrix": choreo.capture_matrix(a).tolist(),
                        "height": choreo.builds[a].height} for a in "AB"},
        "relative": {"matrix": rel.tolist(), "phi": phi},
    }


# ---------------------------------------------------------------------------------------
# reference check of a key segment on the signed distance field
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyCheck:
    """What `check_key` found for one key segment at one placement of B.

    contacts : number of contacting voxel pairs ``X``.
    violations : pairs of ``X`` that break the interaction condition (for ``always`` /
        ``sometimes``: frames without a contact, resp. 1 when no frame has one).
    overlaps : ``{(A part, B part): frames in which the two volumes share a voxel}``.
    """

    name: str
    type: str
    contacts: int
    violations: int
    overlaps: dict

    @property
    def ok(self) -> bool:
        return self.contacts > 0 and self.violations == 0 and not any(self.overlaps.values())


def _mhv(frames, pitch, name):
    from .volumes.mhv import MHV

    keys = [_encode(v) for v in frames]
    uniq = np.unique(np.concatenate(keys))
    occ = np.zeros((len(uniq), len(frames)), bool)
    for t, k in enumerate(keys):
        occ[np.searchsorted(uniq, k), t] = True
    return MHV.from_occupancy(_decode(uniq), occ, pitch=pitch, name=name)


def _contact_pairs(a, b, e_c: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ia, ib)`` of voxels of MHVs `a`, `b` with ``b - a`` in the neighbourhood."""
    r = int(math.floor(e_c / pitch + 1e-9))
    rng = np.arange(-r, r + 1)
    offs = np.array([(i, j, k) for i in rng for j in rng for k in rng
                     if i * i + j * j + k * k <= (e_c / pitch) ** 2 + 1e-9])
    enc = _encode
    kb = enc(b.ijk)
    order = np.argsort(kb)
    kb_sorted = kb[order]
    ia, ib = [], []
    for d in offs:
        q = enc(a.ijk + d)
        pos = np.clip(np.searchsorted(kb_sorted, q), 0, len(kb_sorted) - 1)
        hit = kb_sorted[pos] == q if len(kb_sorted) else np.zeros(len(q), bool)
        ia.append(np.nonzero(hit)[0])
        ib.append(order[pos[hit]])
    return np.concatenate(ia), np.concatenate(ib)


def check_key(choreo: Choreography, key: int | str, *, pose: dict | None = None,
              pitch: float = VOXEL, voxels: dict | None = None) -> KeyCheck:
    """Evaluate a key segment's interaction and fidelity conditions at a placement of B.

    The slow, obvious reference: both actors are voxelised from their signed distance fields
    at voxel centres (`pitch`) on their normalised frames, in A's capture coordinates; B is
    placed by `pose` ``{"x", "y", "phi"}`` (default: the true placement) applied to its
    capture coordinates with the convention of docs/internals.md. Contact neighbourhood,
    tolerances and conditions are those of METHOD.md section 4 and docs/internals.md.
    """
    seg_idx = [i for i, s in enumerate(choreo.segments) if s.kind == "key"]
    if isinstance(key, str):
        names = [choreo.segments[i].name for i in seg_idx]
        key = names.index(key)
    i = seg_idx[key]
    seg = choreo.segments[i]
    des = seg.design
    vox_a = (voxels or {}).get(("A", i)) or segment_voxels(choreo, "A", i, pitch=pitch)
    vox_b_own = (voxels or {}).get(("B", i)) or segment_voxels(choreo, "B", i, pitch=pitch)
    root_b = _root(vox_b_own, pitch)
    if pose is None:
        rel = choreo.relative_matrix()
    else:
        rel = np.eye(4)
        R = _rot2(pose["phi"])
        rel[:2, :2] = R
        rel[:2, 3] = np.array([pose["x"], pose["y"]]) - R @ root_b[:2]
    placed = rel @ choreo.capture_matrix("B")
    vox_b = segment_voxels(choreo, "B", i, pitch=pitch, matrix=placed)
    T, e = seg.tau - 1, des.frames
    ma = {p: _mhv(vox_a[p], pitch, f"A/{p}") for p in PARTS}
    mb = {p: _mhv(vox_b[p], pitch, f"B/{p}") for p in PARTS}
    a, b = ma[des.parts[0]], mb[des.parts[1]]
    ia, ib = _contact_pairs(a, b, des.contact, pitch)
    tsa, tea, tsb, teb = a.t_start[ia], a.t_end[ia], b.t_start[ib], b.t_end[ib]
    cond = {
        "end&start": (tea >= T - e) & (tsb <= e),
        "start&end": (tsa <= e) & (teb >= T - e),
        "end&end": (tea >= T - e) & (teb >= T - e),
        "start&start": (tsa <= e) & (tsb <= e),
        "end&lateral": tea >= T - e,
        "lateral&end": teb >= T - e,
        "start&lateral": tsa <= e,
        "lateral&start": tsb <= e,
    }
    if des.type in cond:
        violations = int(np.count_nonzero(~cond[des.type]))
    elif des.mode == "never":
        violations = int(np.count_nonzero(~(tsa > teb - e)))
    else:
        both = a.occupancy[ia] & b.occupancy[ib]
        per_frame = both.any(axis=0) if len(ia) else np.zeros(seg.tau, bool)
        if des.mode == "always":
            violations = int(np.count_nonzero(~per_frame))
        else:
            violations = int(not per_frame.any())
    overlaps = {}
    for pa, pb in des.forbid:
        ja, jb = _contact_pairs(ma[pa], mb[pb], 0.0, pitch)
        shared = ma[pa].occupancy[ja] & mb[pb].occupancy[jb]
        overlaps[(pa, pb)] = int(np.count_nonzero(shared.any(axis=0))) if len(ja) else 0
    return KeyCheck(name=seg.name, type=des.type, contacts=int(len(ia)),
                    violations=violations, overlaps=overlaps)


# ---------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------


def _colours(build: Build, part: str, verts: np.ndarray, caps: np.ndarray,
             groups: np.ndarray) -> np.ndarray:
    if part == "sword":
        return np.tile(np.array(build.metal, np.uint8), (len(verts), 1))
    if part == "glove":
        return np.tile(np.array(build.leather, np.uint8), (len(verts), 1))
    d = np.stack([_capsule_distance(verts[:, 0], verts[:, 1], verts[:, 2], c) for c in caps])
    table = np.zeros((4, 3), np.uint8)
    table[SKIN], table[SHIRT] = build.skin, build.shirt
    table[TROUSERS], table[SHOES] = build.trousers, build.shoes
    return table[groups[np.argmin(d, axis=0)]]


def write_ply(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray,
              colours: np.ndarray) -> None:
    """Binary little-endian PLY: float32 x, y, z, uint8 red, green, blue; uchar/int faces."""
    v = np.zeros(len(verts), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    v["p"], v["c"] = verts, colours
    f = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    f["n"], f["i"] = 3, faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment mhvcsp synthetic capture\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def frame_meshes(choreo: Choreography, actor: str, frame: int) -> dict:
    """``{part: (vertices (v, 3) float, mm, y up), faces (f, 3), colours (v, 3) uint8)}`` of
    one capture frame, exactly as written."""
    rng = np.random.default_rng([choreo.seed, ord(actor), frame, 31337])
    u = choreo.source_time(actor, frame)
    parts = choreo.parts_at(actor, u)
    build = choreo.builds[actor]
    holes = _hole_frames(choreo, actor)
    out = {}
    for p in PARTS:
        caps, groups = parts[p]
        verts, faces = surface_mesh(caps, SPACING[p], blend=build.blend if p == "body" else 0.0,
                                    offset=rng.random(3))
        if p == "body" and frame in holes:
            faces = _punch_holes(choreo, actor, u, verts, faces, rng)
        cols = _colours(build, p, verts, caps, groups)
        out[p] = (_to_file(verts) * 1000.0, faces, cols)
    return out


def _hole_frames(choreo: Choreography, actor: str) -> set:
    frames = set()
    for i, s in enumerate(choreo.segments):
        if s.kind == "transitional" and s.name == "walk" and s.lengths[actor] >= 8:
            a, b = choreo.capture_range(actor, i)
            frames.add(a + (b - a) // 2)
    return frames


def _punch_holes(choreo, actor, u, verts, faces, rng) -> np.ndarray:
    """Remove the faces within 3 cm of two points on the actor's back (a leaky capture)."""
    build = choreo.builds[actor]
    pose = choreo.pose(actor, u)
    m = choreo.capture_matrix(actor)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    keep = np.ones(len(faces), bool)
    centroids = verts[faces].mean(axis=1)
    for z in (build.hip_height + 0.15 * build.s, build.shoulder_height - 0.2 * build.s):
        local = np.array([-0.11 * build.r, rng.uniform(-0.05, 0.05), z])
        world = np.array([c * local[0] - s * local[1] + pose.root[0],
                          s * local[0] + c * local[1] + pose.root[1], z])
        p = m[:3, :3] @ world + m[:3, 3]
        keep &= np.linalg.norm(centroids - p, axis=1) > 0.03
    return faces[keep]


def _write_frame(args) -> tuple[str, int, dict]:
    choreo, actor, frame, folder = args
    meshes = frame_meshes(choreo, actor, frame)
    counts = {}
    for p, (v, f, c) in meshes.items():
        write_ply(Path(folder) / actor / f"{p}_{frame:04d}.ply", v, f, c)
        counts[p] = len(f)
    return actor, frame, counts


def _voxel_job(args):
    choreo, actor, seg = args
    return (actor, seg), segment_voxels(choreo, actor, seg)


_POOL_CHOREO = None


def _pool_init(choreo):
    global _POOL_CHOREO
    _POOL_CHOREO = choreo


def _pool_call(job):
    fn, args = job
    return fn((_POOL_CHOREO, *args))


def edit_toml(choreo: Choreography) -> str:
    """The edit script of the data set (FORMATS.md), key ranges in each capture's frames."""
    lines = [
        "# synthetic two-actor capture written by `mhvcsp synth` "
        f"(size {choreo.size!r}, seed {choreo.seed}); ground truth in ground_truth.json",
        f"fps = {FPS}", 'units = "mm"', 'up = "y"', "",
        "[grid]", f"voxel = {VOXEL:.3f}", f"step_xy = {STEP_XY:.3f}", f"step_deg = {STEP_DEG:.1f}",
        "",
    ]
    for a in "AB":
        lines += [f"[actors.{a}]", f'frames = "{a}/body_{{frame:04d}}.ply"',
                  f'parts = {{ sword = "{a}/sword_{{frame:04d}}.ply", '
                  f'glove = "{a}/glove_{{frame:04d}}.ply" }}',
                  f'head = "{a}/head.csv"', ""]
    for i, s in enumerate(choreo.segments):
        if s.kind != "key":
            continue
        d = s.design
        ra, rb = choreo.capture_range("A", i), choreo.capture_range("B", i)
        forbid = ", ".join(f'["{x}", "{y}"]' for x, y in d.forbid)
        lines += ["[[key]]", f'name = "{s.name}"', f"A = [{ra[0]}, {ra[1]}]",
                  f"B = [{rb[0]}, {rb[1]}]", f'type = "{d.type}"']
        if d.mode:
            lines.append(f'mode = "{d.mode}"')
        lines += [f'parts = ["{d.parts[0]}", "{d.parts[1]}"]', f"forbid = [{forbid}]",
                  "visibility = { half_angle = 40.0 }",
                  f"tolerance = {{ frames = {d.frames}, contact = {d.contact:.3f} }}", ""]
    lines += ["[path]", "delta = 0.5", "lambda = 1.0", "alpha = 20.0", "v_k = 0.02",
              "r_k = 0.02", ""]
    return "\n".join(lines)


def write_synthetic(out: str | os.PathLike, *, size: str = "demo", seed: int = 0,
                    progress: bool = True, workers: int | None = None) -> Path:
    """Write the synthetic capture, its edit script and ground truth into folder `out`.

    The folder is written atomically (`mhvcsp.io.atomic_output_dir`); the same `size` and
    `seed` always give the same bytes. `workers` processes build the frames (default: the
    CPU count, at most 4; 1 = in this process). Returns the folder (absolute path).
    """
    from .io import atomic_output_dir, write_json

    if size not in PLANS:
        raise ScriptError(f"--size {size!r} is not known; use one of {list(SIZES)}")
    choreo = make_choreography(size, seed)
    jobs = [(_write_frame, (a, f, None)) for a in "AB" for f in range(choreo.n_frames(a))]
    vjobs = [(_voxel_job, (a, i)) for i, s in enumerate(choreo.segments) if s.kind == "key"
             for a in "AB"]
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    with atomic_output_dir(out) as tmp:
        for a in "AB":
            (tmp / a).mkdir()
        jobs = [(fn, (a, f, str(tmp))) for fn, (a, f, _) in jobs]
        voxels, counts = {}, {}
        total = len(jobs) + len(vjobs)
        done = 0

        tty = sys.stderr.isatty()

        def report():
            # a terminal gets one line rewritten in place, a log file a line per quarter
            if progress and (done == total or done % max(1, total // (20 if tty else 4)) == 0):
                print(f"{chr(13) if tty else ''}synth {size}: {done}/{total} frames and key "
                      "volumes", end="" if tty else "\n", file=sys.stderr, flush=True)

        if workers == 1:
            _pool_init(choreo)
            results = map(_pool_call, vjobs + jobs)
            for r in results:
                _collect(r, voxels, counts)
                done += 1
                report()
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"),
                                        initializer=_pool_init, initargs=(choreo,)) as ex:
                for r in ex.map(_pool_call, vjobs + jobs, chunksize=4):
                    _collect(r, voxels, counts)
                    done += 1
                    report()
        if progress and tty:
            print(file=sys.stderr)
        for a in "AB":
            eye, gaze = head_track(choreo, a)
            with open(tmp / a / "head.csv", "w", encoding="ascii") as fh:
                fh.write("frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n")
                for f in range(len(eye)):
                    fh.write(f"{f},{eye[f, 0]:.3f},{eye[f, 1]:.3f},{eye[f, 2]:.3f},"
                             f"{gaze[f, 0]:.6f},{gaze[f, 1]:.6f},{gaze[f, 2]:.6f}\n")
        truth = ground_truth(choreo, voxels=voxels)
        truth["triangles"] = {a: {p: [counts[(a, f)][p] for f in range(choreo.n_frames(a))]
                                  for p in PARTS} for a in "AB"}
        (tmp / "edit.toml").write_text(edit_toml(choreo), encoding="utf-8")
        write_json(tmp / "ground_truth.json", truth)
    return Path(out).expanduser().absolute()


def _collect(result, voxels, counts):
    if len(result) == 2:
        voxels[result[0]] = result[1]
    else:
        actor, frame, c = result
        counts[(actor, frame)] = c
