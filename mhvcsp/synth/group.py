"""A synthetic three-actor scene (``mhvcsp synth --actors 3``, issue 18).

Three humanoids (A and B of the two-actor fight, and C, 1.75 m) meet pair by pair: every key
segment is one of the fight's designs (`design.KEYS`; a key named apart from its design in
`DESIGN_OF`) between two of them, in the pair frame of `design.key_frames` (its first actor in
role 1), and every pair meets at least once. The paper plan pins each placed actor as the
fight's keys pin B: its keys with the anchor lie in three or four places, three of them glove
contacts. While two
actors are in a key, the third stands and watches from `WAIT` metres beside the pair; between
keys all three walk to their next places. Each actor is written as captured alone, as in the
two-actor data set (`mhvcsp.synth.write`).

The layout is drawn from the seed and redrawn until no two bodies come closer than
`CLEARANCE` in any frame of the edited timeline at the true placement (the timeline the editor
builds, `mhvcsp.timeline.build_scene_timeline`, shows an actor's transitional frames resampled,
so the check is made on what it shows, not on the true time).

The ground truth (``ground_truth.json``): ``actors``, ``anchor``; per key ``name``, ``type``,
``between``, the true pose ``x``, ``y``, ``phi`` of its second actor's root in its first actor's
capture coordinates (the pose convention of FORMATS.md), ``L``, ``theta_A``/``theta_B`` (first,
second), ``grid_pose``, ``roots`` and ``facings`` by actor (own capture coordinates), ``frames``
by actor (capture ranges), ``tau``, ``true``; ``edits``: per actor the one rigid edit
``[phi_deg, tx, ty]`` (and its ``matrix``) of its capture coordinates into the anchor's that
restores the true scene; ``capture`` and ``frames`` per actor, ``timeline`` frames, segments.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import ScriptError
from .choreography import (BUILDS, SECOND_IS_ROLE_1, Choreography, MotionSegment, Track,
                           check_reach, join_key)
from .design import (FPS, KEYS, PATH_LINES, STEP_DEG, STEP_XY, VOXEL, actor_script_lines,
                     key_frames,
                     key_script_lines, neutral_arms, replace_state, script_header_lines)
from .humanoid import Build, posed_parts

__all__ = ["GROUP_PLANS", "GROUP_SIZES", "BUILD_C", "WAIT", "CLEARANCE",
           "make_group_choreography", "group_timeline", "closest_bodies", "group_edit_toml",
           "group_truth"]

BUILD_C = Build(height=1.75, girth=1.0, shirt=(60, 80, 170), trousers=(70, 45, 30),
                skin=(200, 150, 115), leather=(90, 60, 20))

WAIT = 2.0
"""Metres from the pair's middle, sideways, where the third actor watches a key."""
CLEARANCE = 0.10
"""Least distance (metres) between two bodies not in a key together, in every timeline frame
(`NEAR_KEY` in the transitional pieces next to a key of the pair, where the key leaves them)."""
NEAR_KEY = 0.010

# (segment or key name, true frames, (role 1, role 2) of a key: `key_frames`' actors; the
# script's `between` is (role 2, role 1) for the designs of `SECOND_IS_ROLE_1`, as in the fight)
GROUP_PLANS = {
    "demo": [("walk", 14, None), ("attack-guard", 22, ("A", "B")), ("walk", 24, None),
             ("dodge", 26, ("B", "C")), ("walk", 24, None), ("punch", 20, ("C", "A")),
             ("walk", 14, None)],
    # every placed actor is pinned as B in the fight, by its keys with A in four or three
    # places, three of each actor's places a glove contact (their groups are thin): B by the
    # sword exchange, push, punch/after-punch and push-back, C by push-ca (C pushes A),
    # punch-ca/after-punch-ca and push-ac (A pushes C); the one B-C key (C dodges B's thrust)
    # lies between B's placing keys and after C's, where the choice closes it exactly with B's
    # edit (`mhvcsp.choice.scene`); a key's name ends in its roles when its design is reused
    "paper": [("walk", 24, None), ("attack-guard", 22, ("A", "B")), ("hold", 3, None),
              ("bind", 20, ("A", "B")), ("hold", 3, None), ("after-guard", 18, ("A", "B")),
              ("walk", 30, None), ("push-ca", 20, ("C", "A")), ("walk", 30, None),
              ("push", 20, ("A", "B")), ("walk", 30, None), ("punch-ca", 20, ("C", "A")),
              ("hold", 3, None), ("after-punch-ca", 16, ("C", "A")), ("walk", 30, None),
              ("push-ac", 20, ("A", "C")), ("walk", 30, None), ("dodge-bc", 26, ("B", "C")),
              ("walk", 30, None), ("punch", 20, ("A", "B")), ("hold", 3, None),
              ("after-punch", 16, ("A", "B")), ("walk", 30, None), ("push-back", 20, ("B", "A")),
              ("walk", 24, None)],
}
GROUP_SIZES = tuple(GROUP_PLANS)
DESIGN_OF = {"push-ca": "push", "punch-ca": "punch", "after-punch-ca": "after-punch",
             "push-ac": "push", "dodge-bc": "dodge"}
"""Keys of a plan named apart from the design (`design.KEYS`) they perform."""
ACTORS = ("A", "B", "C")
TEMPO_RANGE = (0.75, 1.35)
ATTEMPTS = 400


def _wait_state(k1: list, k2: list, side: int, build: Build) -> dict:
    """Where the third actor watches a key from, in the pair frame, facing the pair."""
    mid = 0.5 * (np.asarray(k1[0][1]["root"]) + np.asarray(k2[0][1]["root"]))
    n = neutral_arms(build)
    return {"root": mid + np.array([0.0, side * WAIT]), "yaw": -side * math.pi / 2, **n}


def _placed(name, roles, builds, shift, side, W, rho) -> dict:
    """Every actor's keyframes of one key in the world: the pair in its pair frame at `W`
    turned by `rho`, the third watching from `side`."""
    r1, r2 = roles
    k1, k2 = key_frames(_design(name), builds[r1], builds[r2], shift)
    (third,) = [a for a in ACTORS if a not in roles]
    wait = _wait_state(k1, k2, side, builds[third])
    keys = {r1: k1, r2: k2, third: [(0, wait, "lin"), (1, wait, "lin")]}
    R = np.array([[math.cos(rho), -math.sin(rho)], [math.sin(rho), math.cos(rho)]])
    return {a: tuple((t, replace_state(st, root=W + R @ st["root"], yaw=st["yaw"] + rho), prof)
                     for t, st, prof in keys[a]) for a in ACTORS}


def _walk_gap(prev: dict, nxt: dict) -> float:
    """Least root distance of the three actors walking straight and in step from `prev` to
    `nxt` (``{actor: (2,)}``), metres."""
    w = np.linspace(0, 1, 21)[:, None]
    path = {a: prev[a] * (1 - w) + nxt[a] * w for a in ACTORS}
    return min(float(np.hypot(*(path[a] - path[b]).T).min())
               for i, a in enumerate(ACTORS) for b in ACTORS[i + 1:])


CANDIDATES = 24


def _layout(plan, builds, rng, size, seed) -> Choreography:
    W, rho = np.zeros(2), rng.uniform(0, 2 * math.pi)
    key_tracks, shift, prev_kind, side = [], 0.0, None, 1
    for name, _, roles in plan:
        if roles is None:
            prev_kind = name
            continue
        if prev_kind == "walk" and key_tracks:
            # of a few draws of the next place, the one whose walks keep the actors apart
            shift = 0.0
            end = {a: key_tracks[-1][a][-1][1]["root"] for a in ACTORS}
            best = None
            for _ in range(CANDIDATES):
                step, ang = rng.uniform(1.0, 2.0), rng.uniform(0, 2 * math.pi)
                W1 = np.clip(W + step * np.array([math.cos(ang), math.sin(ang)]), -3.5, 3.5)
                rho1 = rho + rng.choice([-1, 1]) * rng.uniform(math.radians(40),
                                                               math.radians(120))
                side1 = int(rng.choice([-1, 1]))
                world = _placed(name, roles, builds, shift, side1, W1, rho1)
                gap = _walk_gap(end, {a: world[a][0][1]["root"] for a in ACTORS})
                if best is None or gap > best[0]:
                    best = (gap, W1, rho1, side1)
            _, W, rho, side = best
        elif not key_tracks:
            side = int(rng.choice([-1, 1]))
        world = _placed(name, roles, builds, shift, side, W, rho)
        if name == "bind":
            shift += 0.30
        for actor in ACTORS:
            check_reach(builds[actor], world[actor], name, actor)
        key_tracks.append(world)
        prev_kind = name

    tracks = {a: [] for a in ACTORS}
    ki = 0
    for name, _, roles in plan:
        for actor in ACTORS:
            neutral = neutral_arms(builds[actor])
            if roles is not None:
                tracks[actor].append(Track(keys=key_tracks[ki][actor]))
                continue
            prev = key_tracks[ki - 1][actor][-1][1] if ki > 0 else None
            nxt = key_tracks[ki][actor][0][1] if ki < len(key_tracks) else None
            if prev is None or nxt is None:
                ref = nxt if prev is None else prev
                centre = np.mean([key_tracks[0 if prev is None else -1][b][0 if prev is None
                                  else -1][1]["root"] for b in ACTORS], axis=0)
                out = ref["root"] - centre
                ang = math.atan2(out[1], out[0]) + rng.uniform(-0.4, 0.4)
                far = replace_state(
                    ref, root=ref["root"] + 1.8 * np.array([math.cos(ang), math.sin(ang)]),
                    yaw=ref["yaw"] + rng.uniform(-1.5, 1.5), **neutral)
                prev, nxt = (far, nxt) if prev is None else (prev, far)
            tracks[actor].append(join_key(name, prev, nxt, key_tracks, ki, actor, neutral, rng,
                                          (0.05, 0.2)))
        if roles is not None:
            ki += 1

    segments, start = [], 0
    for name, dur, roles in plan:
        n = {a: max(2, int(round(dur * rng.uniform(*TEMPO_RANGE)))) for a in ACTORS}
        kind = "transitional" if roles is None else "key"
        segments.append(MotionSegment(kind=kind, name=name, start=start, length=int(dur),
                                      lengths=n, design=KEYS.get(_design(name)),
                                      between=ACTORS if roles is None else
                                      _script_between(name, roles)))
        start += int(dur)
    capture = {a: (rng.uniform(0, 2 * math.pi), rng.uniform(-2.0, 2.0, 2)) for a in ACTORS}
    choreo = Choreography(size=size, seed=int(seed), builds=builds, segments=tuple(segments),
                          capture=capture, tracks=tracks, gait={})
    for actor in ACTORS:
        times = np.linspace(0, choreo.n_true - 1, 8 * choreo.n_true)
        roots = np.array([choreo._state(actor, u)["root"] for u in times])
        dist = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(roots, axis=0).T))])
        choreo.gait[actor] = (times, dist)
    return choreo


def _script_between(name: str, roles: tuple) -> tuple:
    """A key's two actors in script order (its design's parts and type name them so)."""
    return tuple(roles[::-1]) if _design(name) in SECOND_IS_ROLE_1 else tuple(roles)


def _design(name: str) -> str:
    """The `design.KEYS` design a plan's key `name` performs."""
    return DESIGN_OF.get(name, name)


def group_timeline(choreo: Choreography):
    """The `mhvcsp.timeline.Timeline` the editor builds from the written script."""
    from ..timeline import build_scene_timeline

    keys, names = [], []
    for i, s in enumerate(choreo.segments):
        if s.kind == "key":
            p, q = s.between
            keys.append(((p, q), choreo.capture_range(p, i), choreo.capture_range(q, i)))
            names.append(s.name)
    counts = {a: choreo.n_frames(a) for a in choreo.builds}
    return build_scene_timeline(keys, counts, names)


def _capsule_gap(ca: np.ndarray, cb: np.ndarray, samples: int = 9) -> float:
    """Least distance (metres) between two unions of capsules ``(n, 7)``, from points along
    their axes (exact to within the sampling: at most a few millimetres short)."""
    t = np.linspace(0.0, 1.0, samples)[:, None]

    def points(c):
        p = c[:, None, :3] * (1 - t) + c[:, None, 3:6] * t
        return p.reshape(-1, 3), np.repeat(c[:, 6], samples)

    pa, ra = points(ca)
    pb, rb = points(cb)
    d = np.linalg.norm(pa[:, None] - pb[None], axis=2) - ra[:, None] - rb[None]
    return float(d.min())


def closest_bodies(choreo: Choreography, timeline=None, *, stop: bool = False) -> dict:
    """Per pair ``"A-B"``: the least body/body gap (metres), its timeline frame and the gap it
    needs (`CLEARANCE`, or `NEAR_KEY` next to a key of the pair), over the frames in which the
    pair is not in a key together, at the true placement. With `stop`, it returns at the first
    frame short of its need (``"ok": False``)."""
    tl = group_timeline(choreo) if timeline is None else timeline
    piece = np.zeros(tl.n_frames, np.int64)
    for p, seg in enumerate(tl.segments):
        piece[seg.start:seg.stop] = p
    between = [s.between for s in choreo.segments if s.kind == "key"]

    def key_pair(p):   # the two actors of piece p when it is a key, else None
        return set(between[p // 2]) if p % 2 and p // 2 < len(between) else None

    bodies = {}

    def body(a, t):
        if (a, t) not in bodies:
            u = choreo.source_time(a, int(tl.source[a][t]))
            bodies[(a, t)] = posed_parts(choreo.builds[a], choreo.pose(a, u))["body"][0]
        return bodies[(a, t)]

    out = {f"{a}-{b}": {"gap_m": float("inf"), "frame": -1, "need_m": CLEARANCE}
           for i, a in enumerate(ACTORS) for b in ACTORS[i + 1:]}
    for t in range(tl.n_frames):
        p = int(piece[t])
        for i, a in enumerate(ACTORS):
            for b in ACTORS[i + 1:]:
                if key_pair(p) == {a, b}:
                    continue
                need = NEAR_KEY if {a, b} in (key_pair(p - 1), key_pair(p + 1)) else CLEARANCE
                ca, cb = body(a, t), body(b, t)
                if np.hypot(*(ca[0, :2] - cb[0, :2])) > 2.5:
                    continue
                g = _capsule_gap(ca, cb)
                rec = out[f"{a}-{b}"]
                if g - need < rec["gap_m"] - rec["need_m"]:
                    rec.update(gap_m=float(g), frame=int(t), need_m=need)
                if stop and g < need:
                    return {"ok": False, **out}
    return {"ok": True, **out}


def make_group_choreography(size: str = "demo", seed: int = 0) -> Choreography:
    """The joint scene of three actors (no files); `size` ``"demo"`` (3 keys, one per pair)
    or ``"paper"`` (12 keys: seven A-B in four places, four C-A in three, one B-C)."""
    if size not in GROUP_PLANS:
        raise ScriptError(f"synthetic size {size!r} is not known; use one of {list(GROUP_SIZES)}")
    rng = np.random.default_rng([int(seed), 7919, 3])
    builds = {"A": BUILDS["A"], "B": BUILDS["B"], "C": BUILD_C}
    for _ in range(ATTEMPTS):
        choreo = _layout(GROUP_PLANS[size], builds, rng, size, seed)
        if closest_bodies(choreo, stop=True)["ok"]:
            return choreo
    raise RuntimeError(f"no collision-free layout of the {size} scene in {ATTEMPTS} draws "
                       f"(seed {seed})")


def group_edit_toml(choreo: Choreography) -> str:
    """The edit script of the three-actor data set (FORMATS.md), key ranges by actor."""
    lines = script_header_lines(
        "# synthetic three-actor capture written by `mhvcsp synth --actors 3` "
        f"(size {choreo.size!r}, seed {choreo.seed}); ground truth in ground_truth.json",
        anchor="A")
    for a in choreo.builds:
        lines += actor_script_lines(a)
    for i, s in enumerate(choreo.segments):
        if s.kind == "key":
            lines += key_script_lines(s.name, s.design, {a: choreo.capture_range(a, i)
                                                         for a in s.between}, between=True)
    return "\n".join(lines + PATH_LINES)


def _edit_of(m: np.ndarray) -> list:
    return [math.degrees(math.atan2(m[1, 0], m[0, 0])), float(m[0, 3]), float(m[1, 3])]


def group_truth(choreo: Choreography, *, pitch: float = VOXEL, voxels: dict | None = None,
                anchor: str = "A") -> dict:
    """The ``ground_truth.json`` content of a three-actor scene (module docstring)."""
    from .. import __version__ as version
    from .capture import head_track
    from .truth import grid_pose, mean_facing, rot2, segment_voxels, signed_deg, voxel_root

    actors = tuple(choreo.builds)
    cap = {a: choreo.capture_matrix(a) for a in actors}
    gaze = {a: head_track(choreo, a)[1] for a in actors}
    keys = []
    for i, s in enumerate(choreo.segments):
        if s.kind != "key":
            continue
        p, q = s.between
        roots, facings = {}, {}
        for a in (p, q):
            vox = (voxels or {}).get((a, i)) or segment_voxels(choreo, a, i, pitch=pitch)
            roots[a] = voxel_root(vox, pitch)
            facings[a] = mean_facing(gaze[a][choreo.normalised_frames(a, i)])
        rel = cap[p] @ np.linalg.inv(cap[q])
        phi = math.degrees(math.atan2(rel[1, 0], rel[0, 0])) % 360.0
        cq = rel[:3, :3] @ roots[q] + rel[:3, 3]
        d = cq[:2] - roots[p][:2]
        entry = {"name": s.name, "type": s.design.type, "between": [p, q],
                 "x": float(cq[0]), "y": float(cq[1]), "phi": float(phi),
                 "L": float(np.hypot(*d)), "theta_A": signed_deg(facings[p], d),
                 "theta_B": signed_deg(rot2(phi) @ facings[q], -d)}
        entry["grid_pose"] = grid_pose(entry, roots[p], step_xy=STEP_XY, step_deg=STEP_DEG)
        entry.update({"roots": {a: roots[a].tolist() for a in (p, q)},
                      "facings": {a: facings[a].tolist() for a in (p, q)},
                      "frames": {a: list(choreo.capture_range(a, i)) for a in (p, q)},
                      "tau": s.tau, "true": [s.start, s.start + s.length]})
        keys.append(entry)
    tl = group_timeline(choreo)
    edits = {}
    for a in actors:
        m = cap[anchor] @ np.linalg.inv(cap[a])
        edits[a] = {"edit": _edit_of(m), "matrix": m.tolist()}
    segs = [{"kind": s.kind, "name": s.name, "between": list(s.between) if s.kind == "key"
             else None, "true": [s.start, s.start + s.length],
             **{a: list(choreo.capture_range(a, i)) for a in actors}}
            for i, s in enumerate(choreo.segments)]
    return {
        "generator": {"size": choreo.size, "seed": choreo.seed, "actors": len(actors),
                      "version": version},
        "fps": FPS, "voxel": pitch, "actors": list(actors), "anchor": anchor,
        "key": keys, "edits": edits, "segments": segs,
        "frames": {"true": choreo.n_true, "timeline": int(tl.n_frames),
                   **{a: choreo.n_frames(a) for a in actors}},
        "clearance": closest_bodies(choreo, tl),
        "source_time": {a: [round(choreo.source_time(a, f), 6)
                            for f in range(choreo.n_frames(a))] for a in actors},
        "capture": {a: {"yaw_deg": math.degrees(choreo.capture[a][0]) % 360.0,
                        "offset": [float(v) for v in choreo.capture[a][1]],
                        "matrix": cap[a].tolist(), "height": choreo.builds[a].height}
                    for a in actors},
    }
