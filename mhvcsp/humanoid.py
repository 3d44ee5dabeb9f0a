"""A posable humanoid made of capsules, and its signed distance field.

The synthetic captures of `mhvcsp.synth` are built from this model: a simple skeleton posed by
forward kinematics (two-bone inverse kinematics for arms and legs), dressed with capsules whose
smooth union is the body. Every primitive is a capsule ``(a, b, r)``: the points within ``r``
of the segment ``ab`` (a sphere when ``a == b``), so a posed actor is just an array of
capsules, easy to move rigidly and cheap to evaluate.

Conventions: metres, right-handed, z up. A pose is given in the actor's *local* frame: origin on
the ground below the pelvis, x forward, y to the actor's left, z up; `Pose.root` and `Pose.yaw`
place that frame in the world.

Parts (each its own mesh in a capture):

``body``
    torso, head, neck, arms, hands, legs and feet, smoothly united (blend radius
    `Build.blend`).
``sword``
    a capsule blade of radius 0.016 m from 0.12 m behind the right hand to 0.90 m in front
    of it, along `Pose.sword`.
``glove``
    a padded glove on the left hand: a sphere 0.025 m larger than the hand. It overlaps the
    body's left hand, which lies inside it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "Build",
    "Pose",
    "SWORD_RADIUS",
    "SWORD_REACH",
    "SWORD_GRIP",
    "GLOVE_PADDING",
    "posed_parts",
    "eye_and_gaze",
    "sword_direction",
    "transform_capsules",
    "capsule_sdf",
    "sdf_volume",
    "surface_mesh",
    "occupied_voxels",
]

SWORD_RADIUS = 0.016
SWORD_REACH = 0.90
SWORD_GRIP = 0.12
GLOVE_PADDING = 0.025

# colour groups of the body capsules
SKIN, SHIRT, TROUSERS, SHOES = 0, 1, 2, 3


@dataclass(frozen=True)
class Build:
    """Proportions and colours of one actor.

    Lengths are fractions of `height` (metres); `girth` scales every radius.
    Colours are RGB ``uint8`` triples for skin, shirt, trousers and shoes.
    """

    height: float = 1.8
    girth: float = 1.0
    blend: float = 0.02
    skin: tuple = (224, 182, 150)
    shirt: tuple = (170, 40, 40)
    trousers: tuple = (40, 50, 90)
    shoes: tuple = (30, 30, 30)
    metal: tuple = (190, 195, 205)
    leather: tuple = (110, 70, 40)

    @property
    def s(self) -> float:
        """Length scale relative to a 1.8 m actor."""
        return self.height / 1.8

    @property
    def r(self) -> float:
        """Radius scale."""
        return self.s * self.girth

    @property
    def thigh(self) -> float:
        return 0.245 * self.height

    @property
    def shin(self) -> float:
        return 0.235 * self.height

    @property
    def ankle_height(self) -> float:
        return 0.045 * self.height

    @property
    def hip_height(self) -> float:
        return self.thigh + self.shin + self.ankle_height - 0.005 * self.height

    @property
    def hip_half(self) -> float:
        return 0.05 * self.height

    @property
    def shoulder_height(self) -> float:
        return 0.82 * self.height

    @property
    def shoulder_half(self) -> float:
        return 0.11 * self.height

    @property
    def upper_arm(self) -> float:
        return 0.17 * self.height

    @property
    def forearm(self) -> float:
        """Elbow to the centre of the hand, metres."""
        return 0.18 * self.height

    @property
    def reach(self) -> float:
        return self.upper_arm + self.forearm

    @property
    def head_centre(self) -> float:
        return 0.925 * self.height

    @property
    def hand_radius(self) -> float:
        return 0.045 * self.r

    @property
    def glove_radius(self) -> float:
        return self.hand_radius + GLOVE_PADDING

    def shoulder(self, side: int) -> np.ndarray:
        """(3,) local position of the right (``side=-1``) or left (``+1``) shoulder joint."""
        return np.array([0.0, side * self.shoulder_half, self.shoulder_height])

    def stance(self) -> np.ndarray:
        """(2, 3) local ankle positions (right, left) when standing."""
        return np.array([[0.0, -0.055 * self.height, self.ankle_height],
                         [0.0, 0.055 * self.height, self.ankle_height]])


@dataclass(frozen=True)
class Pose:
    """One frame of one actor.

    root : (2,) float, metres, world ground-plane position of the local frame.
    yaw : float, radians, heading (local x axis) counter-clockwise from world x.
    rhand, lhand : (3,) float, metres, local positions of the centres of the hands.
    sword : (2,) float, radians, azimuth (from local x towards local y) and elevation of the
        blade direction.
    feet : (2, 3) float, metres, local ankle positions (right, left); None for the stance.
    """

    root: np.ndarray
    yaw: float
    rhand: np.ndarray
    lhand: np.ndarray
    sword: np.ndarray
    feet: np.ndarray | None = field(default=None)

    def with_feet(self, feet: np.ndarray) -> "Pose":
        return replace(self, feet=np.asarray(feet, dtype=float))


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def sword_direction(angles) -> np.ndarray:
    """(3,) unit local direction of the blade from ``(azimuth, elevation)`` in radians."""
    az, el = float(angles[0]), float(angles[1])
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _two_bone(root: np.ndarray, target: np.ndarray, a: float, b: float,
              pole: np.ndarray) -> np.ndarray:
    """Middle joint (elbow, knee) of a two-bone chain reaching from `root` towards `target`."""
    d = target - root
    dist = float(np.linalg.norm(d))
    u = d / dist if dist > 1e-9 else np.array([0.0, 0.0, -1.0])
    dist = float(np.clip(dist, abs(a - b) + 1e-6, a + b - 1e-6))
    cos_a = (a * a + dist * dist - b * b) / (2 * a * dist)
    v = pole - np.dot(pole, u) * u
    nv = float(np.linalg.norm(v))
    if nv < 1e-9:
        v = np.cross(u, [0.0, 1.0, 0.0])
        nv = float(np.linalg.norm(v))
    v /= nv
    return root + a * (cos_a * u + np.sqrt(max(0.0, 1 - cos_a * cos_a)) * v)


def _cap(a, b, r) -> list:
    return [*np.asarray(a, float), *np.asarray(b, float), float(r)]


def posed_parts(build: Build, pose: Pose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Capsules of every part in world coordinates.

    Returns ``{part: (caps (n, 7) float, groups (n,) int)}`` where a row of ``caps`` is
    ``(ax, ay, az, bx, by, bz, r)`` in metres and ``groups`` names the colour of each capsule
    (skin, shirt, trousers, shoes; for the sword and glove a single group 0).
    """
    b = build
    s, r = b.s, b.r
    fwd, left, up = np.eye(3)
    feet = b.stance() if pose.feet is None else np.asarray(pose.feet, float)
    caps, groups = [], []

    def add(p, q, rad, g):
        caps.append(_cap(p, q, rad))
        groups.append(g)

    hip_z = b.hip_height
    sh_z = b.shoulder_height
    # torso
    add([0, -0.085 * s, hip_z + 0.03 * s], [0, 0.085 * s, hip_z + 0.03 * s], 0.115 * r, TROUSERS)
    add([0, 0, hip_z + 0.08 * s], [0, 0, sh_z - 0.17 * s], 0.11 * r, SHIRT)
    add([0, -0.095 * s, sh_z - 0.09 * s], [0, 0.095 * s, sh_z - 0.09 * s], 0.115 * r, SHIRT)
    # neck and head
    head = np.array([0.01 * s, 0, b.head_centre])
    add([0, 0, sh_z - 0.05 * s], [0.005 * s, 0, b.head_centre - 0.08 * s], 0.05 * r, SKIN)
    add(head - [0, 0, 0.02 * s], head + [0, 0, 0.015 * s], 0.092 * r, SKIN)
    # arms
    for side, hand, pole in ((-1, pose.rhand, np.array([-0.3, -0.5, -1.0])),
                             (1, pose.lhand, np.array([-0.3, 0.5, -1.0]))):
        sh = b.shoulder(side)
        hand = np.asarray(hand, float)
        elbow = _two_bone(sh, hand, b.upper_arm, b.forearm, pole)
        add(sh, elbow, 0.045 * r, SHIRT)
        add(elbow, hand, 0.037 * r, SKIN)
        add(hand, hand, b.hand_radius, SKIN)
    # legs
    for side, ankle in ((-1, feet[0]), (1, feet[1])):
        hip = np.array([0.0, side * b.hip_half, hip_z])
        knee = _two_bone(hip, ankle, b.thigh, b.shin, fwd + 0.0 * up)
        add(hip, knee, 0.07 * r, TROUSERS)
        add(knee, ankle, 0.05 * r, TROUSERS)
        heel = ankle + np.array([-0.03 * s, 0, 0.045 * s - ankle[2] + max(0.0, ankle[2] - b.ankle_height)])
        toe = ankle + np.array([0.16 * s, 0, 0.04 * s - ankle[2] + max(0.0, ankle[2] - b.ankle_height)])
        add(heel, toe, 0.04 * r, SHOES)
    body = np.array(caps)

    hand = np.asarray(pose.rhand, float)
    d = sword_direction(pose.sword)
    sword = np.array([_cap(hand - SWORD_GRIP * d, hand + SWORD_REACH * d, SWORD_RADIUS)])
    lh = np.asarray(pose.lhand, float)
    glove = np.array([_cap(lh, lh, b.glove_radius)])

    world = {
        "body": (body, np.array(groups)),
        "sword": (sword, np.zeros(1, int)),
        "glove": (glove, np.zeros(1, int)),
    }
    R = _rot(pose.yaw)
    t = np.array([pose.root[0], pose.root[1], 0.0])
    return {k: (transform_capsules(c, R, t), g) for k, (c, g) in world.items()}


def eye_and_gaze(build: Build, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """World eye position (midpoint of the eyes, (3,) metres) and unit gaze (3,) of a pose.

    The gaze is the head's forward direction, the heading tilted 6 degrees down.
    """
    s = build.s
    R = _rot(pose.yaw)
    eye_local = np.array([0.085 * s, 0.0, build.head_centre + 0.01 * s])
    eye = R @ eye_local + np.array([pose.root[0], pose.root[1], 0.0])
    tilt = np.radians(6.0)
    gaze = R @ np.array([np.cos(tilt), 0.0, -np.sin(tilt)])
    return eye, gaze


def transform_capsules(caps: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Apply ``p -> R p + t`` to the end points of capsules ``(n, 7)``."""
    caps = np.asarray(caps, float)
    out = caps.copy()
    out[:, 0:3] = caps[:, 0:3] @ R.T + t
    out[:, 3:6] = caps[:, 3:6] @ R.T + t
    return out


def capsule_sdf(points: np.ndarray, caps: np.ndarray, *, blend: float = 0.0) -> np.ndarray:
    """Signed distance ``(m,)`` of points ``(m, 3)`` to the (smooth) union of capsules ``(n, 7)``.

    The slow obvious evaluation (every point against every capsule); `sdf_volume` is the fast
    one for grids.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    out = np.full(len(p), np.inf)
    for c in np.asarray(caps, float).reshape(-1, 7):
        d = _capsule_distance(p[:, 0], p[:, 1], p[:, 2], c)
        out = _smin(out, d, blend) if blend > 0 else np.minimum(out, d)
    return out


def _capsule_distance(px, py, pz, c) -> np.ndarray:
    ax, ay, az, bx, by, bz, rad = c
    bax, bay, baz = bx - ax, by - ay, bz - az
    pax, pay, paz = px - ax, py - ay, pz - az
    bb = bax * bax + bay * bay + baz * baz
    if bb < 1e-18:
        h = 0.0
    else:
        h = np.clip((pax * bax + pay * bay + paz * baz) / bb, 0.0, 1.0)
    dx, dy, dz = pax - h * bax, pay - h * bay, paz - h * baz
    return np.sqrt(dx * dx + dy * dy + dz * dz) - rad


def _smin(a, b, k):
    """Polynomial smooth minimum (blend radius `k`), exact min where ``|a - b| >= k``."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _bbox(caps: np.ndarray) -> np.ndarray:
    lo = np.minimum(caps[:, 0:3], caps[:, 3:6]) - caps[:, 6:7]
    hi = np.maximum(caps[:, 0:3], caps[:, 3:6]) + caps[:, 6:7]
    return np.stack([lo.min(axis=0), hi.max(axis=0)])


def sdf_volume(caps: np.ndarray, origin: np.ndarray, shape: tuple, spacing: float, *,
               blend: float = 0.0, band: float = 0.04) -> np.ndarray:
    """Signed distance sampled on a grid, exact within `band` of the surface.

    Sample ``(i, j, k)`` lies at ``origin + (i, j, k) * spacing`` (metres). Each capsule is
    evaluated only inside its own bounding box grown by `band`, so values are exact where
    they are below ``band - blend`` and clipped to `band` elsewhere, which is all marching
    cubes and inside tests need.

    Returns ``shape`` float32.
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    origin = np.asarray(origin, float)
    band = max(float(band), 2.0 * blend, 2.0 * spacing)
    vol = np.full(shape, np.inf, dtype=np.float32)
    shape_arr = np.asarray(shape)
    for c in caps:
        lo = np.minimum(c[0:3], c[3:6]) - c[6] - band
        hi = np.maximum(c[0:3], c[3:6]) + c[6] + band
        i0 = np.clip(np.floor((lo - origin) / spacing).astype(int), 0, shape_arr)
        i1 = np.clip(np.ceil((hi - origin) / spacing).astype(int) + 1, 0, shape_arr)
        if np.any(i1 <= i0):
            continue
        axes = [origin[d] + spacing * np.arange(i0[d], i1[d]) for d in range(3)]
        d = _capsule_distance(axes[0][:, None, None], axes[1][None, :, None],
                              axes[2][None, None, :], c)
        sub = vol[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
        if blend > 0:
            sub[...] = _smin(sub, d, blend)
        else:
            np.minimum(sub, d, out=sub)
    np.minimum(vol, band, out=vol)
    return vol


def surface_mesh(caps: np.ndarray, spacing: float, *, blend: float = 0.0,
                 offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the zero level set by marching cubes.

    `offset` (3,) in [0, 1) shifts the sampling grid by a fraction of `spacing`, which changes
    the vertex count and topology of the result without moving the surface. A single capsule
    is meshed on a grid aligned with its own axis (then moved rigidly), which is much faster
    for long thin ones.

    Returns ``vertices (v, 3) float64`` (metres) and ``faces (f, 3) int64``, outward wound.
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    off = np.zeros(3) if offset is None else np.asarray(offset, float)
    if len(caps) == 1:
        a, b, rad = caps[0, 0:3], caps[0, 3:6], caps[0, 6]
        length = float(np.linalg.norm(b - a))
        canon = np.array([[0.0, 0.0, 0.0, length, 0.0, 0.0, rad]])
        verts, faces = _march(canon, spacing, 0.0, off)
        R = _frame_from_x((b - a) / length) if length > 1e-12 else np.eye(3)
        return verts @ R.T + a, faces
    return _march(caps, spacing, blend, off)


def _frame_from_x(d: np.ndarray) -> np.ndarray:
    """A rotation taking the x axis to unit vector `d`."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, d)
    y /= np.linalg.norm(y)
    z = np.cross(d, y)
    return np.stack([d, y, z], axis=1)


def _march(caps, spacing, blend, off):
    from skimage.measure import marching_cubes

    lo, hi = _bbox(caps)
    margin = 2 * spacing
    origin = (np.floor((lo - margin) / spacing) - off) * spacing
    shape = tuple((np.ceil((hi + margin - origin) / spacing) + 1).astype(int))
    vol = sdf_volume(caps, origin, shape, spacing, blend=blend)
    verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(spacing,) * 3,
                                        gradient_direction="descent", allow_degenerate=False)
    return verts.astype(np.float64) + origin, faces.astype(np.int64)


def occupied_voxels(caps: np.ndarray, pitch: float, *, blend: float = 0.0) -> np.ndarray:
    """Indices ``(m, 3) int64`` of the voxels of the world-aligned grid whose centres lie inside.

    Voxel ``(i, j, k)`` has centre ``((i, j, k) + 0.5) * pitch`` (docs/internals.md).
    """
    caps = np.asarray(caps, float).reshape(-1, 7)
    if len(caps) == 1:
        return _capsule_voxels(caps[0], pitch)
    lo, hi = _bbox(caps)
    i_lo = np.floor(lo / pitch).astype(np.int64) - 1
    i_hi = np.ceil(hi / pitch).astype(np.int64) + 1
    shape = tuple((i_hi - i_lo + 1).tolist())
    vol = sdf_volume(caps, (i_lo + 0.5) * pitch, shape, pitch, blend=blend)
    return np.argwhere(vol < 0) + i_lo


def _capsule_voxels(c: np.ndarray, pitch: float) -> np.ndarray:
    """Voxels inside one capsule: candidates around samples of its axis, tested exactly."""
    a, b, rad = c[0:3], c[3:6], c[6]
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * pitch))) + 1)
    samples = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    k = int(np.ceil(rad / pitch)) + 1
    cube = np.stack(np.meshgrid(*[np.arange(-k, k + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    base = np.floor(samples / pitch).astype(np.int64)
    cand = (base[:, None, :] + cube[None]).reshape(-1, 3)
    lo = cand.min(axis=0)
    span = cand.max(axis=0) - lo + 1
    flat = np.unique(np.ravel_multi_index((cand - lo).T, span))
    cand = np.stack(np.unravel_index(flat, span), axis=1) + lo
    centres = (cand + 0.5) * pitch
    inside = _capsule_distance(centres[:, 0], centres[:, 1], centres[:, 2], c) < 0
    return cand[inside]
