"""Motion capture (BVH) as input: skeletons, forward kinematics, capsule bodies per frame.

A Biovision Hierarchy file is read by `read_bvh` into a `BvhClip` (the skeleton and the raw
channel table). `forward_kinematics` poses it at any, possibly fractional, source frames
(rotations slerped, translations interpolated linearly), vectorised over frames, and converts to
the toolkit's frame once: metres (a `scale` in metres per file unit), z up (BVH is y up by
convention: ``(x, y, z) -> (x, -z, y)``, see `mhvcsp.inputs.sequence`). `bvh_actor` turns a clip
into an ordinary `mhvcsp.inputs.sequence.Actor` whose body is a set of capsules around the bones
(and optional props attached to joints), built lazily per frame and cached like file sequences.

Reading conventions
-------------------
- ``CHANNELS`` may list positions and rotations in any order; rotations compose in the listed
  order, intrinsically (``Zrotation Yrotation Xrotation`` is ``Rz @ Ry @ Rx``), degrees.
- A joint with position channels takes them as its translation (axes it has no channel for
  keep their ``OFFSET``); other joints translate by their ``OFFSET``.
- ``End Site`` becomes a joint without channels named ``<parent>_End`` (``_End2`` ... when a
  joint has several), so the last bone of each chain has a length.
- CRLF or CR line endings are accepted. When ``Frames:`` disagrees with the number of motion
  rows, the rows that are there are used and a `BvhWarning` says so; a truncated last row is
  dropped the same way.

Units: ``BVH_UNITS`` names the common ones; ``"cmu"`` is the unit of the CMU database
conversions, inches / 0.45 (about 5.64 cm).
"""
from __future__ import annotations

import collections
import math
import os
import re
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import MhvcspError, suggest
from .sequence import Y_UP, Actor, HeadTrack, InputWarning, MeshSequence, validate_mesh

__all__ = [
    "BvhError", "BvhWarning", "BVH_UNITS", "Skeleton", "BvhClip", "Motion", "Prop",
    "read_bvh", "forward_kinematics", "guess_units", "resample_frames", "mirror_motion",
    "mirror_name", "bone_radius", "body_segments", "prop_segments", "BvhBody",
    "generated_sequence", "part_capsules", "bvh_motion", "bvh_actor", "head_track",
]

BVH_UNITS: dict[str, float] = {
    "m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "inch": 0.0254, "inches": 0.0254,
    "cmu": 0.0254 / 0.45,
}
TYPICAL_HEIGHT_M = 1.7

_AXES = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class BvhError(MhvcspError, ValueError):
    """A BVH file is malformed or a joint it names does not exist."""


class BvhWarning(InputWarning):
    """A BVH file is usable but inconsistent (e.g. its frame count disagrees with its rows)."""


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Skeleton:
    """The joint hierarchy of a BVH file, in parse order (every parent before its children).

    Attributes
    ----------
    names : tuple of str
        Joint names; end sites are ``<parent>_End``.
    parents : (n,) int
        Parent index, -1 for the root.
    offsets : (n, 3) float, file units
        ``OFFSET`` of each joint in its parent's frame (BVH axes).
    channels : tuple of tuple of str
        Channel names of each joint (empty for end sites).
    end : (n,) bool
        True for end sites.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def index(self, name: str, *, what: str = "") -> int:
        """Index of joint `name`; `BvhError` naming the closest joint otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            joints = [n for n, e in zip(self.names, self.end) if not e]
            lead = f"{what}: " if what else ""
            raise BvhError(f"{lead}the skeleton has no joint {name!r}{suggest(name, joints)}; "
                           f"its joints are {', '.join(joints)}") from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]


@dataclass(frozen=True, eq=False)
class BvhClip:
    """A parsed BVH file: `skeleton`, `motion` ``(f, c)`` float channel values (file units,
    degrees) in file order, `frame_time` seconds, `path` for messages."""

    skeleton: Skeleton
    motion: np.ndarray
    frame_time: float
    path: str = ""

    @property
    def n_frames(self) -> int:
        return len(self.motion)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def _tokens(text: str):
    return re.findall(r"[{}]|[^\s{}]+", text)


def _parse_hierarchy(tokens: list[str], label: str):
    names, parents, offsets, channels, ends = [], [], [], [], []
    i = 0

    def expect(tok):
        nonlocal i
        if i >= len(tokens) or tokens[i] != tok:
            got = tokens[i] if i < len(tokens) else "the end of the hierarchy"
            raise BvhError(f"{label}: expected {tok!r} in HIERARCHY but found {got!r}; the "
                           f"file is malformed or truncated, re-export it")
        i += 1

    def numbers(n, what):
        nonlocal i
        try:
            vals = [float(t) for t in tokens[i:i + n]]
        except ValueError:
            raise BvhError(f"{label}: {what} has a value that is not a number near "
                           f"{' '.join(tokens[i:i + n])!r}; fix the HIERARCHY") from None
        if len(vals) != n:
            raise BvhError(f"{label}: {what} is truncated; re-export the file")
        i += n
        return vals

    def joint(parent, is_end, name=None):
        nonlocal i
        if name is None:
            if i >= len(tokens) or tokens[i] in "{}":
                raise BvhError(f"{label}: a JOINT has no name; the HIERARCHY is malformed")
            name = tokens[i]
            i += 1
        me = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append([0.0, 0.0, 0.0])
        channels.append(())
        ends.append(is_end)
        expect("{")
        while i < len(tokens) and tokens[i] != "}":
            tok = tokens[i]
            i += 1
            if tok == "OFFSET":
                offsets[me] = numbers(3, f"OFFSET of {name}")
            elif tok == "CHANNELS" and not is_end:
                (n,) = numbers(1, f"CHANNELS of {name}")
                chans = tuple(tokens[i:i + int(n)])
                i += int(n)
                for c in chans:
                    if c not in _AXES and c not in _POS:
                        raise BvhError(f"{label}: joint {name} has the unknown channel {c!r}"
                                       f"{suggest(c, list(_AXES) + list(_POS))}; channels are "
                                       f"X/Y/Zposition and X/Y/Zrotation")
                channels[me] = chans
            elif tok in ("JOINT", "ROOT") and not is_end:
                joint(me, False)
            elif tok == "End" and not is_end:
                expect("Site")
                k = sum(1 for p, e in zip(parents, ends) if p == me and e)
                joint(me, True, f"{name}_End" + (str(k + 1) if k else ""))
            else:
                raise BvhError(f"{label}: unexpected {tok!r} inside joint {name}; expected "
                               f"OFFSET, CHANNELS, JOINT, End Site or '}}'")
        expect("}")

    expect("HIERARCHY")
    if i >= len(tokens) or tokens[i] != "ROOT":
        raise BvhError(f"{label}: HIERARCHY must start with ROOT <name>; the file is not BVH")
    i += 1
    joint(-1, False)
    if len(names) < 2:
        raise BvhError(f"{label}: the skeleton has a single joint; a body needs bones")
    return Skeleton(names=tuple(names), parents=np.array(parents, dtype=np.int64),
                    offsets=np.array(offsets, dtype=float), channels=tuple(channels),
                    end=np.array(ends, dtype=bool))


_CACHE: dict = {}
_CACHE_LOCK = threading.Lock()


def read_bvh(path: str | os.PathLike) -> BvhClip:
    """Read a BVH file (see the module notes for the conventions and leniencies).

    The result is cached per path, size and modification time, so the script validator and the
    actor loader parse a file once.
    """
    path = Path(path)
    if not path.is_file():
        raise BvhError(f"BVH file {path} does not exist; check the path") if not path.exists() \
            else BvhError(f"{path} is a folder, not a BVH file; name the .bvh file")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    with _CACHE_LOCK:
        if key in _CACHE:
            return _CACHE[key]
    clip = _read(path)
    with _CACHE_LOCK:
        if len(_CACHE) > 8:
            _CACHE.clear()
        _CACHE[key] = clip
    return clip


def _read(path: Path) -> BvhClip:
    label = str(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if m is None:
        raise BvhError(f"{label}: has no MOTION section; the file is truncated or not BVH")
    skeleton = _parse_hierarchy(_tokens(text[:m.start()]), label)
    lines = text[m.end():].split("\n")
    header: dict[str, str] = {}
    row0 = 0
    for row0, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        low = s.lower()
        if low.startswith("frames:"):
            header["frames"] = s.split(":", 1)[1].strip()
        elif low.startswith("frame time:"):
            header["time"] = s.split(":", 1)[1].strip()
        else:
            break
    else:
        row0 = len(lines)
    if "time" not in header:
        raise BvhError(f"{label}: MOTION has no 'Frame Time:' line; add the seconds per frame")
    try:
        frame_time = float(header["time"])
    except ValueError:
        raise BvhError(f"{label}: Frame Time {header['time']!r} is not a number; fix it") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BvhError(f"{label}: Frame Time is {frame_time:g}; it must be a positive number of "
                       f"seconds")
    rows = [ln for ln in lines[row0:] if ln.strip()]
    nc = skeleton.n_channels
    counts = np.array([len(r.split()) for r in rows], dtype=np.int64)
    bad = np.flatnonzero(counts != nc)
    if bad.size and bad[0] == len(rows) - 1:
        warnings.warn(f"{label}: the last motion row has {counts[-1]} values, not {nc}; it is "
                      f"truncated and dropped", BvhWarning, stacklevel=3)
        rows, counts, bad = rows[:-1], counts[:-1], bad[:-1]
    if bad.size:
        raise BvhError(f"{label}: motion row {int(bad[0])} has {int(counts[bad[0]])} values but "
                       f"the HIERARCHY declares {nc} channels; fix the row or the CHANNELS")
    if not rows:
        raise BvhError(f"{label}: MOTION has no frames; export at least one")
    try:
        motion = np.array(" ".join(rows).split(), dtype=float).reshape(len(rows), nc)
    except ValueError:
        raise BvhError(f"{label}: a motion row has a value that is not a number; fix it") from None
    if not np.isfinite(motion).all():
        r = int(np.argmax(~np.isfinite(motion).all(axis=1)))
        raise BvhError(f"{label}: motion row {r} has NaN or infinite values; fix that frame")
    declared = header.get("frames")
    try:
        n_declared = int(declared) if declared is not None else None
    except ValueError:
        n_declared = None
    if n_declared != len(rows):
        warnings.warn(f"{label}: the header says Frames: {declared} but the file has "
                      f"{len(rows)} motion rows; using the {len(rows)} rows", BvhWarning,
                      stacklevel=3)
    motion.setflags(write=False)
    return BvhClip(skeleton=skeleton, motion=motion, frame_time=frame_time, path=label)


# ---------------------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Motion:
    """Posed joints over frames, metres, z up.

    Attributes
    ----------
    names : tuple of str
    parents : (n,) int
    positions : (f, n, 3) float, metres, z up
        World position of every joint.
    rotations : (f, n, 3, 3) float
        Maps a vector in the joint's local BVH axes (in metres) to the world: a point ``v`` of
        joint ``j``'s frame is at ``positions[:, j] + rotations[:, j] @ v``. Orthogonal;
        determinant -1 after `mirror_motion`.
    offsets : (n, 3) float, metres
        Bone vectors in the parent's local frame (BVH axes).
    fps : float
    mirrored : bool
    """

    names: tuple[str, ...]
    parents: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    offsets: np.ndarray
    fps: float
    mirrored: bool = False

    def __len__(self) -> int:
        return len(self.positions)

    def index(self, name: str, *, what: str = "") -> int:
        if self.mirrored:
            name = mirror_name(name)
        try:
            return self.names.index(name)
        except ValueError:
            joints = [n for n in self.names if not re.search(r"_End\d*$", n)]
            lead = f"{what}: " if what else ""
            raise BvhError(f"{lead}the skeleton has no joint {name!r}{suggest(name, joints)}; "
                           f"its joints are {', '.join(joints)}") from None

    def take(self, frames) -> "Motion":
        """The motion at integer frames `frames` (any order, repeats allowed)."""
        f = np.asarray(frames, dtype=np.int64)
        return Motion(self.names, self.parents, self.positions[f], self.rotations[f],
                      self.offsets, self.fps, self.mirrored)


def _euler(order: str, angles: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(order, angles, degrees=True).as_quat()


def _slerp(q: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Quaternions ``(f, 4)`` (x, y, z, w) slerped at fractional frames `at` ``(m,)``."""
    i0 = np.clip(np.floor(at).astype(np.int64), 0, len(q) - 1)
    i1 = np.minimum(i0 + 1, len(q) - 1)
    w = (at - i0)[:, None]
    a, b = q[i0], q[i1].copy()
    dot = np.einsum("ij,ij->i", a, b)
    b[dot < 0] *= -1.0
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))[:, None]
    s = np.sin(theta)
    near = s[:, 0] < 1e-6
    s[near] = 1.0
    out = np.where(near[:, None], (1 - w) * a + w * b,
                   (np.sin((1 - w) * theta) * a + np.sin(w * theta) * b) / s)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def forward_kinematics(clip: BvhClip, frames=None, *, scale: float = 1.0, up: str = "y",
                       fps: float | None = None) -> Motion:
    """Pose the skeleton at source frames `frames` (default: every row), metres, z up.

    Parameters
    ----------
    clip : BvhClip
    frames : (m,) float, optional
        Source frame numbers, fractional allowed (local rotations slerped, translations
        interpolated linearly between neighbouring rows); clipped to the clip.
    scale : float
        Metres per file unit.
    up : {"y", "z"}
        Up axis of the file (BVH convention: "y").
    fps : float, optional
        Frame rate recorded in the result (default: the clip's).
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number of metres per file unit, got {scale!r}")
    sk = clip.skeleton
    at = np.arange(clip.n_frames, dtype=float) if frames is None else \
        np.clip(np.asarray(frames, dtype=float).reshape(-1), 0, clip.n_frames - 1)
    m, n = len(at), len(sk)
    i0 = np.floor(at).astype(np.int64)
    i1 = np.minimum(i0 + 1, clip.n_frames - 1)
    w = (at - i0)[:, None]
    values = (1 - w) * clip.motion[i0] + w * clip.motion[i1]  # translations only

    axes = Y_UP if up == "y" else np.eye(3)
    pos = np.empty((m, n, 3))
    rot = np.empty((m, n, 3, 3))
    col = 0
    for j in range(n):
        chans = sk.channels[j]
        t = np.broadcast_to(sk.offsets[j], (m, 3)).copy()
        order, rcols = "", []
        for c_i, c in enumerate(chans):
            if c in _POS:
                t[:, _POS[c]] = values[:, col + c_i]
            else:
                order += _AXES[c]
                rcols.append(col + c_i)
        if order:
            q = _euler(order, clip.motion[:, rcols])
            local = _quat_matrix(_slerp(q, at))
        else:
            local = np.broadcast_to(np.eye(3), (m, 3, 3))
        col += len(chans)
        p = sk.parents[j]
        if p < 0:
            pos[:, j] = t @ axes.T * scale
            rot[:, j] = axes @ local
        else:
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], t) * scale
            rot[:, j] = rot[:, p] @ local
    return Motion(names=sk.names, parents=sk.parents, positions=pos, rotations=rot,
                  offsets=sk.offsets * scale, fps=float(fps or clip.fps))


def guess_units(clip: BvhClip, *, up: str = "y") -> tuple[str, float]:
    """The `BVH_UNITS` name (and the height in metres it gives) that makes the rest pose (the
    first row) closest to a person's height, 1.7 m."""
    motion = forward_kinematics(clip, [0.0], up=up)
    height = float(np.ptp(motion.positions[0, :, 2]))
    if height <= 0:
        return "m", 0.0
    best = min(("m", "cm", "mm", "inches", "cmu"),
               key=lambda u: abs(math.log(height * BVH_UNITS[u] / TYPICAL_HEIGHT_M)))
    return best, height * BVH_UNITS[best]


def resample_frames(n_source: int, source_fps: float, fps: float, *, start: int = 0,
                    stop: int | None = None) -> np.ndarray:
    """(m,) float: source frames sampled at `fps` over rows ``start .. stop - 1``.

    Output frame ``k`` is at time ``k / fps`` after row `start`; the last one is the last
    time not past row ``stop - 1``.
    """
    stop = n_source if stop is None else stop
    span = (stop - 1 - start) / source_fps
    m = int(math.floor(span * fps + 1e-9)) + 1
    return start + np.arange(m) * (source_fps / fps)


_SIDE = [("Left", "Right"), ("left", "right"), ("LEFT", "RIGHT")]


def mirror_name(name: str) -> str:
    """Swap the side of a joint name: Left <-> Right, and a leading L <-> R before a capital
    (CMU's ``LHipJoint``, ``RThumb``)."""
    for a, b in _SIDE:
        if a in name or b in name:
            return name.replace(a, "\0").replace(b, a).replace("\0", b)
    m = re.match(r"^([LR])([A-Z_].*)$", name)
    if m:
        return ("R" if m.group(1) == "L" else "L") + m.group(2)
    return name


def mirror_motion(motion: Motion, *, gaze_axis=(0.0, 0.0, 1.0), head: str = "Head") -> Motion:
    """Mirror left and right: reflect every frame in the vertical plane through the root of
    frame 0 along its facing (the head's `gaze_axis` projected on the ground), and swap the
    side of every joint name lookup (`Motion.index`), so ``"RightHand"`` of the result is the
    reflection of the file's ``LeftHand``."""
    j = motion.index(head, what="mirror")
    g = motion.rotations[0, j] @ np.asarray(gaze_axis, float)
    f = g[:2] / max(np.hypot(g[0], g[1]), 1e-12)
    normal = np.array([-f[1], f[0], 0.0])
    S = np.eye(3) - 2.0 * np.outer(normal, normal)
    c = motion.positions[0, 0]
    pos = (motion.positions - c) @ S.T + c
    rot = np.einsum("ij,fnjk->fnik", S, motion.rotations)
    return Motion(motion.names, motion.parents, pos, rot, motion.offsets, motion.fps,
                  not motion.mirrored)


# ---------------------------------------------------------------------------------------
# capsule bodies
# ---------------------------------------------------------------------------------------

# (pattern on the joint that carries the bone, multiple of the limb radius); first match wins
_RADIUS_RULES = (
    (r"finger|thumb|index|middle|ring|pinky", 0.3),
    (r"hand|wrist", 0.6),
    (r"forearm|lowarm|elbow", 0.8),
    (r"hipjoint|pelvis", 1.5),
    (r"hips|spine|back|chest|torso|abdomen|waist", 2.2),
    (r"neck", 1.0),
    (r"head", 1.9),
    (r"upleg|thigh|upperleg", 1.4),
    (r"toe|foot|ankle", 0.8),
    (r"leg|shin|knee|calf", 1.0),
    (r"arm|shoulder|collar|clavicle", 0.9),
)


def bone_radius(joint: str, radius: float) -> float:
    """Radius (metres) of the bones carried by `joint`: `radius` (the limb radius) times a
    factor read off the name (torso x2.2, head x1.9, thigh x1.4, hand x0.6, fingers x0.3)."""
    low = joint.lower()
    for pattern, factor in _RADIUS_RULES:
        if re.search(pattern, low):
            return radius * factor
    return radius


@dataclass(frozen=True)
class Prop:
    """A rigid prop held by a joint: a capsule from `offset` along `axis` for `length`.

    `offset` (3,) metres and `axis` (3,) are in the joint's local BVH axes; `axis` None = the
    direction of the joint's bone (towards its first child at a distance), e.g. along the hand.
    """

    joint: str
    length: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = None
    radius: float = 0.016


def _bone_direction(motion: Motion, j: int) -> np.ndarray:
    queue = [int(c) for c in np.flatnonzero(motion.parents == j)]
    while queue:
        c = queue.pop(0)
        o = motion.offsets[c]
        if np.linalg.norm(o) > 1e-9:
            return o / np.linalg.norm(o)
        queue.extend(int(k) for k in np.flatnonzero(motion.parents == c))
    o = motion.offsets[j]
    return o / np.linalg.norm(o) if np.linalg.norm(o) > 1e-9 else np.array([0.0, 1.0, 0.0])


def _z_to(d: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis to unit vector `d`."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, d)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return np.stack([x, y, d], axis=1)


def _capsule_local(a: np.ndarray, b: np.ndarray, r: float, edge: float):
    """Vertices and faces of a capsule from `a` to `b` (joint-local metres)."""
    import trimesh

    length = float(np.linalg.norm(b - a))
    n = int(np.clip(2 * math.ceil(math.pi * r / edge), 12, 64))
    cap = trimesh.creation.capsule(height=max(length, 1e-6), radius=r, count=[n, n])
    R = _z_to((b - a) / length) if length > 1e-9 else np.eye(3)
    return cap.vertices.view(np.ndarray) @ R.T + 0.5 * (a + b), cap.faces.view(np.ndarray)


class BvhBody:
    """Builds one part's mesh at any frame of a `Motion`: capsules rigid in their joints'
    frames, meshed once and moved per frame (or, with `remesh`, a smooth union re-meshed per
    frame by marching cubes on a shifted grid, so every frame is tessellated differently).

    Parameters
    ----------
    motion : Motion
    segments : list of (joint index, a (3,), b (3,), radius)
        Capsules in the joint's local frame, metres.
    remesh : bool
    edge : float
        Target edge length of the rigid capsule meshes (metres).
    spacing, blend : float
        Marching-cubes spacing and smooth-union blend radius for `remesh` (metres).
    colour : (4,) uint8
    """

    def __init__(self, motion: Motion, segments, *, remesh: bool = False, edge: float = 0.012,
                 spacing: float = 0.012, blend: float = 0.02, colour=(170, 150, 130, 255)):
        if not segments:
            raise BvhError("a BVH part has no bones with a length; check the skeleton")
        self.motion = motion
        self.remesh = bool(remesh)
        self.spacing = float(spacing)
        self.blend = float(blend)
        self.colour = np.asarray(colour, dtype=np.uint8)
        self.joints = np.array([s[0] for s in segments], dtype=np.int64)
        self.local = np.array([[*s[1], *s[2], s[3]] for s in segments], dtype=float)
        verts, faces, offset, self._slices = [], [], 0, []
        for j, a, b, r in segments:
            v, f = _capsule_local(np.asarray(a, float), np.asarray(b, float), float(r), edge)
            verts.append(v)
            faces.append(f + offset)
            self._slices.append((offset, offset + len(v)))
            offset += len(v)
        self._verts = np.concatenate(verts)
        faces = np.concatenate(faces).astype(np.int64)
        self._faces = faces[:, ::-1].copy() if motion.mirrored else faces

    def capsules(self, k: int) -> np.ndarray:
        """(c, 7) float: the world capsules ``(a, b, r)`` of frame `k`, metres."""
        R = self.motion.rotations[k, self.joints]
        p = self.motion.positions[k, self.joints]
        a = np.einsum("cij,cj->ci", R, self.local[:, 0:3]) + p
        b = np.einsum("cij,cj->ci", R, self.local[:, 3:6]) + p
        return np.concatenate([a, b, self.local[:, 6:7]], axis=1)

    def arrays(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (v, 3) float metres and faces (f, 3) int64 of frame `k`."""
        if self.remesh:
            from .capsules import surface_mesh

            shift = np.random.default_rng(int(k)).random(3)
            return surface_mesh(self.capsules(k), self.spacing, blend=self.blend, offset=shift)
        out = np.empty_like(self._verts)
        R = self.motion.rotations[k]
        P = self.motion.positions[k]
        for (lo, hi), j in zip(self._slices, self.joints):
            np.matmul(self._verts[lo:hi], R[j].T, out=out[lo:hi])
            out[lo:hi] += P[j]
        return out, self._faces

    def __call__(self, k: int):
        import trimesh

        v, f = self.arrays(k)
        colours = np.tile(self.colour, (len(v), 1))
        return trimesh.Trimesh(vertices=v, faces=f, vertex_colors=colours, process=False,
                               validate=False)


def body_segments(motion: Motion, *, radius: float) -> list:
    """Capsules ``(joint, a, b, r)`` of every bone with a length: from each joint to each of
    its children, in the joint's frame, radius by `bone_radius` of the joint."""
    out = []
    for c, p in enumerate(motion.parents):
        if p < 0:
            continue
        o = motion.offsets[c]
        if np.linalg.norm(o) < 1e-6:
            continue
        out.append((int(p), np.zeros(3), o.copy(), bone_radius(motion.names[p], radius)))
    return out


def prop_segments(motion: Motion, prop: Prop, *, what: str = "") -> list:
    j = motion.index(prop.joint, what=what)
    axis = _bone_direction(motion, j) if prop.axis is None else np.asarray(prop.axis, float)
    axis = axis / np.linalg.norm(axis)
    a = np.asarray(prop.offset, float)
    return [(j, a, a + prop.length * axis, float(prop.radius))]


def head_track(motion: Motion, *, joint: str = "Head", gaze_axis=(0.0, 0.0, 1.0),
               radius: float = 0.05, what: str = ""):
    """`HeadTrack` of a motion: the eye at the middle of the head bone, moved forward by 0.7
    of the head's capsule radius (`bone_radius`); the gaze is the head's local `gaze_axis`."""
    j = motion.index(joint, what=what)
    axis = np.asarray(gaze_axis, float)
    gaze = np.einsum("fij,j->fi", motion.rotations[:, j], axis / np.linalg.norm(axis))
    tip = 0.5 * _bone_direction(motion, j) * _bone_length(motion, j)
    eye = motion.positions[:, j] + np.einsum("fij,j->fi", motion.rotations[:, j], tip)
    eye = eye + 0.7 * bone_radius(motion.names[j], radius) * gaze
    return HeadTrack(eye=eye, gaze=gaze)


def _bone_length(motion: Motion, j: int) -> float:
    kids = np.flatnonzero(motion.parents == j)
    lengths = [float(np.linalg.norm(motion.offsets[c])) for c in kids]
    return max(lengths, default=0.0)


# ---------------------------------------------------------------------------------------
# actors
# ---------------------------------------------------------------------------------------


class _Frames:
    """``frames[k]`` = ``build(k)``, LRU cached; the first mesh built is validated."""

    def __init__(self, n: int, build, name: str, cache_size: int):
        self.n, self.build, self.name, self.cache_size = n, build, name, cache_size
        self._init()

    def _init(self):
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()
        self._validated = False
        self.builds = 0

    def __getstate__(self):
        return {k: self.__dict__[k] for k in ("n", "build", "name", "cache_size")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._init()

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int):
        with self._lock:
            mesh = self._cache.get(k)
            if mesh is not None:
                self._cache.move_to_end(k)
                return mesh
        mesh = self.build(k)
        if not self._validated:
            validate_mesh(mesh, f"frame {k} of the generated sequence {self.name}")
            self._validated = True
        with self._lock:
            self.builds += 1
            self._cache[k] = mesh
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return mesh


def part_capsules(sequence, k: int) -> np.ndarray:
    """(c, 7) float: the capsules ``(a, b, radius)`` (metres, capture coordinates) of frame `k`
    of a part built by `bvh_actor`, e.g. a sword's blade as a segment."""
    frames = getattr(sequence, "frames", None)
    if not isinstance(frames, _Frames) or not isinstance(frames.build, BvhBody):
        raise TypeError(f"{sequence!r} is not a part of a BVH actor (see bvh_actor)")
    return frames.build.capsules(sequence.frame_index(k))


def generated_sequence(n: int, build, *, name: str = "", cache_size: int = 16):
    """A `mhvcsp.inputs.sequence.MeshSequence` of `n` frames made on demand by ``build(k)`` (metres, z
    up, deterministic), LRU cached. It behaves as an in-memory sequence: ``path(k)`` is None,
    ``seq[k]`` is a fresh copy."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise BvhError(f"sequence {name or '(unnamed)'} needs at least one frame, got {n!r}")
    if isinstance(cache_size, bool) or not isinstance(cache_size, int) or cache_size < 1:
        raise ValueError(f"cache_size must be a positive integer, got {cache_size!r}")
    return MeshSequence.from_frames(_Frames(int(n), build, name, cache_size), name=name,
                                    cache_size=cache_size)


def bvh_motion(path: str | os.PathLike, *, fps: float, scale: float | None = None,
               units: str | None = None, up: str = "y", start: int = 0,
               stop: int | None = None, mirror: bool = False, delay: int = 0,
               gaze_axis=(0.0, 0.0, 1.0), head_joint: str = "Head", what: str = "") -> Motion:
    """The `Motion` of a BVH clip as an actor plays it at `fps`.

    Rows ``start .. stop - 1`` of the file are resampled to `fps`, mirrored when asked, and
    the first pose is held for `delay` frames before the motion starts. `scale` (metres per
    file unit) or `units` (a `BVH_UNITS` name); neither = `guess_units`, with a `BvhWarning`.
    """
    clip = read_bvh(path)
    lead = f"{what}: " if what else f"{path}: "
    if scale is None:
        if units is None:
            units, height = guess_units(clip, up=up)
            warnings.warn(f"{lead}no bvh_units or bvh_scale given; the skeleton is "
                          f"{height:.2f} m tall in {units!r} units, which is used; set "
                          f"bvh_units to be sure", BvhWarning, stacklevel=2)
        if units not in BVH_UNITS:
            raise BvhError(f"{lead}unknown BVH units {units!r}{suggest(units, BVH_UNITS)}; use "
                           f"one of {', '.join(BVH_UNITS)}")
        scale = BVH_UNITS[units]
    stop = clip.n_frames if stop is None else int(stop)
    if not 0 <= start < stop <= clip.n_frames:
        raise BvhError(f"{lead}clip rows [{start}, {stop}) are outside the file's "
                       f"{clip.n_frames} motion rows; use 0 <= start < stop <= {clip.n_frames}")
    at = resample_frames(clip.n_frames, clip.fps, fps, start=start, stop=stop)
    motion = forward_kinematics(clip, at, scale=scale, up=up, fps=fps)
    if mirror:
        motion = mirror_motion(motion, gaze_axis=gaze_axis, head=head_joint)
    if delay:
        motion = motion.take(np.concatenate([np.zeros(int(delay), np.int64),
                                             np.arange(len(motion))]))
    return motion


def bvh_actor(name: str, path: str | os.PathLike, *, fps: float, scale: float | None = None,
              units: str | None = None, up: str = "y", start: int = 0, stop: int | None = None,
              mirror: bool = False, delay: int = 0, radius: float = 0.05, remesh: bool = False,
              props: Mapping[str, Prop] | None = None, gaze_axis=(0.0, 0.0, 1.0),
              head_joint: str = "Head", cache_size: int = 16, what: str = ""):
    """An `mhvcsp.inputs.sequence.Actor` played by a BVH clip (see `bvh_motion` for the timing).

    Parts: ``"body"`` (capsules around every bone, limb radius `radius` metres) and one part
    per entry of `props`. The head track comes from `head_joint` and `gaze_axis` (`head_track`).
    Frames are built on demand, a few milliseconds each, and LRU cached.
    """
    motion = bvh_motion(path, fps=fps, scale=scale, units=units, up=up, start=start,
                        stop=stop, mirror=mirror, delay=delay, gaze_axis=gaze_axis,
                        head_joint=head_joint, what=what)
    n = len(motion)
    parts = {"body": generated_sequence(
        n, BvhBody(motion, body_segments(motion, radius=radius), remesh=remesh),
        name=f"{name}.body", cache_size=cache_size)}
    for part, prop in (props or {}).items():
        segs = prop_segments(motion, prop, what=f"{what}.props.{part}" if what else "")
        parts[part] = generated_sequence(
            n, BvhBody(motion, segs, colour=(190, 195, 205, 255)), name=f"{name}.{part}",
            cache_size=cache_size)
    head = head_track(motion, joint=head_joint, gaze_axis=gaze_axis, radius=radius, what=what)
    return Actor(name, parts, head)
