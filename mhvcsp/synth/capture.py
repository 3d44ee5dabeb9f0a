"""What each capture shows: the frame meshes and head tracks of the synthetic fight.

Everything here is in an actor's *file* axes, as written by `mhvcsp.synth.write`: millimetres
and y up (file ``(x, y, z) = 1000 * (x, z, -y)`` of the capture coordinates, z up).
"""
from __future__ import annotations

import math

import numpy as np

from ..inputs.capsules import capsule_distance, surface_mesh
from .choreography import Choreography
from .humanoid import PARTS, SHIRT, SHOES, SKIN, TROUSERS, Build

__all__ = ["SPACING", "frame_meshes", "hole_frames", "head_track", "to_file_axes"]

SPACING = {"body": 0.013, "sword": 0.008, "glove": 0.008}
"""Marching-cubes grid spacing per part, metres."""


def _colours(build: Build, part: str, verts: np.ndarray, caps: np.ndarray,
             groups: np.ndarray) -> np.ndarray:
    if part == "sword":
        return np.tile(np.array(build.metal, np.uint8), (len(verts), 1))
    if part == "glove":
        return np.tile(np.array(build.leather, np.uint8), (len(verts), 1))
    d = np.stack([capsule_distance(verts[:, 0], verts[:, 1], verts[:, 2], c) for c in caps])
    table = np.zeros((4, 3), np.uint8)
    table[SKIN], table[SHIRT] = build.skin, build.shirt
    table[TROUSERS], table[SHOES] = build.trousers, build.shoes
    return table[groups[np.argmin(d, axis=0)]]


def frame_meshes(choreo: Choreography, actor: str, frame: int) -> dict:
    """``{part: (vertices (v, 3) float, mm, y up), faces (f, 3), colours (v, 3) uint8)}`` of
    one capture frame, exactly as written."""
    rng = np.random.default_rng([choreo.seed, ord(actor), frame, 31337])
    u = choreo.source_time(actor, frame)
    parts = choreo.parts_at(actor, u)
    build = choreo.builds[actor]
    holes = hole_frames(choreo, actor)
    out = {}
    for p in PARTS:
        caps, groups = parts[p]
        verts, faces = surface_mesh(caps, SPACING[p], blend=build.blend if p == "body" else 0.0,
                                    offset=rng.random(3))
        if p == "body" and frame in holes:
            faces = _punch_holes(choreo, actor, u, verts, faces, rng)
        cols = _colours(build, p, verts, caps, groups)
        out[p] = (to_file_axes(verts) * 1000.0, faces, cols)
    return out


def hole_frames(choreo: Choreography, actor: str) -> set:
    """The capture frames of `actor` whose body mesh has holes: the middle frame of every walk
    of 8 frames or more."""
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


def head_track(choreo: Choreography, actor: str) -> tuple[np.ndarray, np.ndarray]:
    """Eye ``(n, 3)`` (mm) and gaze ``(n, 3)`` (unit) per capture frame in the *file* axes
    (y up), rounded as written to ``head.csv``."""
    eyes, gazes = [], []
    for f in range(choreo.n_frames(actor)):
        e, g = choreo.head(actor, choreo.source_time(actor, f))
        eyes.append(to_file_axes(e) * 1000.0)
        gazes.append(to_file_axes(g))
    return np.round(np.array(eyes), 3), np.round(np.array(gazes), 6)


def to_file_axes(p: np.ndarray) -> np.ndarray:
    """Capture coordinates (z up) -> file axes (y up): (x, y, z) -> (x, z, -y)."""
    p = np.asarray(p, float)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)
