"""A posable humanoid made of capsules (`mhvcsp.inputs.capsules`).

The synthetic captures of `mhvcsp.synth` are built from this model: a simple skeleton posed by
forward kinematics (two-bone inverse kinematics for arms and legs), dressed with capsules whose
smooth union is the body. Every primitive is a capsule ``(a, b, r)``: the points within ``r``
of the segment ``ab`` (a sphere when ``a == b``), so a posed actor is just an array of
capsules, easy to move rigidly and cheap to evaluate.

Conventions: metres, right-handed, z up. A pose is given in the actor's *local* frame: origin on
the ground below the pelvis, x forward, y to the actor's left, z up; `BodyPose.root` and
`BodyPose.yaw` place that frame in the world.

Parts (each its own mesh in a capture):

``body``
    torso, head, neck, arms, hands, legs and feet, smoothly united (blend radius
    `Build.blend`).
``sword``
    a capsule blade of radius 0.016 m from 0.12 m behind the right hand to 0.90 m in front
    of it, along `BodyPose.sword`.
``glove``
    a padded glove on the left hand: a sphere 0.025 m larger than the hand. It overlaps the
    body's left hand, which lies inside it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..inputs.capsules import transform_capsules

__all__ = [
    "Build",
    "BodyPose",
    "PARTS",
    "SWORD_RADIUS",
    "SWORD_REACH",
    "SWORD_GRIP",
    "GLOVE_PADDING",
    "SKIN",
    "SHIRT",
    "TROUSERS",
    "SHOES",
    "posed_parts",
    "eye_and_gaze",
    "sword_direction",
]

PARTS = ("body", "sword", "glove")
"""The parts of an actor, in the order they are written."""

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
class BodyPose:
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

    def with_feet(self, feet: np.ndarray) -> "BodyPose":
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


def posed_parts(build: Build, pose: BodyPose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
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


def eye_and_gaze(build: Build, pose: BodyPose) -> tuple[np.ndarray, np.ndarray]:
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
