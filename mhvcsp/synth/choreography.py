"""The joint scene of the synthetic fight: both actors in one world, and how each was captured.

`make_choreography(size, seed)` lays out the fight of `design.PLANS` in the world (a place and
heading per group of linked key segments, walks between them), draws each actor's tempo per
segment and capture transform, and returns a `Choreography`: per true frame and actor the
`BodyPose`, the `MotionSegment`s, and the maps between true time and capture frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ScriptError
from ..inputs.capsules import transform_capsules
from ..timeline import normalise
from .design import (BIND_SHIFT, KEYS, PLANS, SIZES, KeyDesign, key_frames, neutral_arms,
                     replace_state)
from .humanoid import BodyPose, Build, eye_and_gaze, posed_parts

__all__ = ["MotionSegment", "Choreography", "BUILDS", "make_choreography"]

TEMPO_RANGE = (0.75, 1.35)
PAPER_TIMELINE = 425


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
class Track:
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
class MotionSegment:
    """One segment of the true timeline and its length in each capture."""

    kind: str           # "key" or "transitional"
    name: str
    start: int          # first true frame
    length: int         # true frames
    lengths: dict       # {"A": capture frames, "B": capture frames}
    design: KeyDesign | None = None
    between: tuple = ("A", "B")   # a key's two actors as its script names them; a scene's: all

    @property
    def tau(self) -> int:
        return min(self.lengths[a] for a in self.between)


@dataclass(frozen=True, eq=False)
class Choreography:
    """The joint scene: both actors in one world, and how each was captured.

    Attributes
    ----------
    size, seed : the generator settings.
    builds : {"A": Build, "B": Build}.
    segments : tuple of `MotionSegment`, in time order (transitional, key, ..., transitional).
    capture : {"A": (yaw radians, offset (2,) metres)}: world -> capture is
        ``p_c = R(yaw) p_w + (offset, 0)``.
    """

    size: str
    seed: int
    builds: dict
    segments: tuple
    capture: dict
    tracks: dict = field(repr=False)        # {"A": [Track per segment], "B": [...]}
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

    def pose(self, actor: str, u: float) -> BodyPose:
        """The skeleton pose of `actor` at true time `u` (fractional frames), in the world."""
        st = self._state(actor, u)
        feet = self._feet(actor, u, st)
        return BodyPose(root=st["root"], yaw=float(st["yaw"]), rhand=st["rhand"],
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


# -- building the choreography

BUILDS = {
    "A": Build(height=1.82, girth=1.05, shirt=(170, 40, 40), trousers=(40, 50, 90),
               skin=(224, 182, 150)),
    "B": Build(height=1.68, girth=0.95, shirt=(40, 130, 70), trousers=(110, 110, 110),
               skin=(170, 120, 90), leather=(60, 40, 30)),
}

_ROLES = {"counter": ("B", "A"), "push-back": ("B", "A")}   # (role 1, role 2); else (A, B)
SECOND_IS_ROLE_1 = frozenset(_ROLES)
"""The designs whose role 1 (its `key_frames`' first actor) is the key's second actor in the
script (its ``parts`` and ``type`` name role 2 first: push-back's glove is role 1's)."""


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
        k1, k2 = key_frames(name, builds[r1], builds[r2], shift, size=size)
        if name == "bind":
            shift += BIND_SHIFT
        keys = {r1: k1, r2: k2}
        R = np.array([[math.cos(rho), -math.sin(rho)], [math.sin(rho), math.cos(rho)]])
        world = {}
        for actor in "AB":
            world[actor] = tuple(
                (t, replace_state(st, root=W + R @ st["root"], yaw=st["yaw"] + rho), prof)
                for t, st, prof in keys[actor])
            check_reach(builds[actor], world[actor], name, actor)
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
            neutral = neutral_arms(builds[actor])
            if name in ("walk", "hold"):
                prev = key_tracks[ki - 1][actor][-1][1] if ki > 0 else None
                nxt = key_tracks[ki][actor][0][1] if ki < len(key_tracks) else None
                if prev is None:
                    ang = rng.uniform(0, 2 * math.pi)
                    prev = replace_state(
                        nxt, root=nxt["root"] + 1.8 * np.array([math.cos(ang), math.sin(ang)]),
                        yaw=nxt["yaw"] + rng.uniform(-1.5, 1.5), **neutral)
                if nxt is None:
                    ang = rng.uniform(0, 2 * math.pi)
                    nxt = replace_state(
                        prev, root=prev["root"] + 1.8 * np.array([math.cos(ang), math.sin(ang)]),
                        yaw=prev["yaw"] + rng.uniform(-1.5, 1.5), **neutral)
                tracks[actor].append(join_key(name, prev, nxt, key_tracks, ki, actor, neutral,
                                              rng, (0.25, 0.5)))
            else:
                tracks[actor].append(Track(keys=key_tracks[ki][actor]))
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
        segments.append(MotionSegment(kind=kind, name=name, start=start, length=int(dur), lengths=n,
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


def joining_track(name: str, prev: dict, nxt: dict, neutral: dict, rng, bend: tuple) -> Track:
    """The transitional track from state `prev` to `nxt`: a ``hold`` moves straight, a walk
    bulges sideways by a random `bend` ``(low, high)`` metres and relaxes the arms."""
    if name == "hold":
        return Track(keys=((0, prev, "lin"), (1, nxt, "lin")))
    b = rng.choice([-1, 1]) * rng.uniform(*bend)
    return Track(keys=((0, prev, "lin"), (1, nxt, "lin")), walk=True, bend=b, neutral=neutral)


def join_key(name: str, prev: dict, nxt: dict, key_tracks: list, ki: int, actor: str,
             neutral: dict, rng, bend: tuple) -> Track:
    """The transitional track of `actor` from state `prev` into key ``ki`` of `key_tracks`
    (``[{actor: keyframes}]``; past the last key, to `nxt`): the key's states are turned by
    whole turns to `prev`'s yaw (in place), so the walk does not spin, then `joining_track`."""
    nxt = unwrap_yaw(nxt, prev["yaw"])
    if ki < len(key_tracks):
        key_tracks[ki][actor] = tuple((t, unwrap_yaw(st, prev["yaw"]), p)
                                      for t, st, p in key_tracks[ki][actor])
        nxt = key_tracks[ki][actor][0][1]
    return joining_track(name, prev, nxt, neutral, rng, bend)


def unwrap_yaw(state: dict, ref_yaw: float) -> dict:
    k = round((ref_yaw - state["yaw"]) / (2 * math.pi))
    return replace_state(state, yaw=state["yaw"] + 2 * math.pi * k) if k else state


def check_reach(build: Build, keys, name: str, actor: str) -> None:
    for _, st, _ in keys:
        for side, hand in ((-1, st["rhand"]), (1, st["lhand"])):
            d = float(np.linalg.norm(np.asarray(hand) - build.shoulder(side)))
            if d > build.reach - 0.005:
                raise RuntimeError(f"key {name}: actor {actor} cannot reach {hand} ({d:.3f} m)")
