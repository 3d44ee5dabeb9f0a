"""Small analytic two-actor captures written to disk, for end-to-end tests of the pipeline.

Each actor is a box "body" standing on the ground and a sphere "hand" that reaches forward
along the actor's facing during each key segment; between key segments the actor walks
sideways. Each actor is written in its own capture coordinates (a yaw and an offset), in metres
with z up, so the edit has to find the placement.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh


HEADER = """fps = 25
units = "m"
up = "z"

[grid]
voxel = 0.02
step_xy = 0.02
step_deg = 10.0
refine = false
"""
"""The analytic scenes keep the coarse group's choice (their goldens and the viewer's checks are
made on it); the default, refinement on, is tested end to end in tests/test_refine.py."""


def _rot(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def write_reach_scene(folder: Path, *, n_frames: int = 30, keys=((6, 14), (20, 28)),
                      yaw_B: float = 35.0, offset_B=(2.0, -1.0)) -> Path:
    """Write A/ and B/ frames and ``edit.toml``; return the script path.

    In every key segment each actor's hand moves 0.3 m forward (+x of its own capture) at
    height 1.2 m and stops at the segment's last frame; outside, the body walks along y at
    1 cm per frame. Key type ``end&end`` on the hands, fidelity body/body.
    """
    folder = Path(folder)
    for name, yaw, off in (("A", 0.0, (0.0, 0.0)), ("B", yaw_B, offset_B)):
        (folder / name).mkdir(parents=True, exist_ok=True)
        to_capture = trimesh.transformations.translation_matrix([off[0], off[1], 0.0]) @ _rot(yaw)
        head = ["frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z"]
        for k in range(n_frames):
            walk = np.array([0.0, 0.01 * k, 0.0])
            reach = 0.0
            for a, b in keys:
                if a <= k < b:
                    reach = 0.3 * (k - a) / (b - a - 1)
            body = trimesh.creation.box(extents=(0.3, 0.4, 1.6))
            body.apply_translation(walk + [0.0, 0.0, 0.8])
            hand = trimesh.creation.icosphere(subdivisions=3, radius=0.06)
            hand.apply_translation(walk + [0.2 + reach, 0.0, 1.2])
            for part, mesh in (("body", body), ("hand", hand)):
                mesh = mesh.copy()
                mesh.apply_transform(to_capture)
                mesh.export(folder / name / f"{part}_{k:04d}.ply")
            eye = to_capture @ np.r_[walk + [0.1, 0.0, 1.5], 1.0]
            gaze = to_capture[:3, :3] @ np.array([1.0, 0.0, 0.0])
            head.append(f"{k},{eye[0]:.6f},{eye[1]:.6f},{eye[2]:.6f},"
                        f"{gaze[0]:.6f},{gaze[1]:.6f},{gaze[2]:.6f}")
        (folder / name / "head.csv").write_text("\n".join(head) + "\n")
    key_tables = []
    for i, (a, b) in enumerate(keys):
        key_tables.append(f"""
[[key]]
name = "reach{i}"
A = [{a}, {b}]
B = [{a}, {b}]
type = "end&end"
parts = ["hand", "hand"]
forbid = [["body", "body"]]
tolerance = {{ frames = 1, contact = 0.02 }}
""")
    script = folder / "edit.toml"
    script.write_text(HEADER + f"""
[actors.A]
frames = "A/body_{{frame:04d}}.ply"
parts = {{ hand = "A/hand_{{frame:04d}}.ply" }}
head = "A/head.csv"

[actors.B]
frames = "B/body_{{frame:04d}}.ply"
parts = {{ hand = "B/hand_{{frame:04d}}.ply" }}
head = "B/head.csv"
{''.join(key_tables)}
[path]
delta = 0.5
lambda = 1.0
""")
    return script


TRIANGLE = {"A": (0.0, 0.0, 0.0), "B": (1.0, 0.0, 180.0), "C": (0.5, 0.8660254037844386, -90.0)}
TRIANGLE_CAPTURES = {"A": (0.0, (0.0, 0.0)), "B": (30.0, (2.0, -1.0)), "C": (-70.0, (-1.5, 2.5))}


def write_group_scene(folder: Path, *, n_frames: int = 36,
                      keys=(("A", "B", 4, 12), ("B", "C", 14, 22), ("A", "C", 24, 32)),
                      world=TRIANGLE, captures=TRIANGLE_CAPTURES, hand: float = 0.06,
                      slack: float = 12.0, walks: dict | None = None) -> Path:
    """Write one folder per actor and ``edit.toml`` of a scene of standing actors; return the
    script path.

    Actor X stands still at ``world[X] = (x, y, facing_deg)`` of the scene and is written in its
    own capture coordinates, the scene turned by ``captures[X][0]`` degrees and moved by
    ``captures[X][1]`` (metres, z up). In each key ``(p, q, start, stop)`` (the same frames of
    both captures) the two actors shake hands: both hands (spheres of radius `hand`) are at the
    midpoint between them and rise together from 1.1 m to 1.3 m (``lateral&lateral``,
    ``always``: the placements where the hands meet in every frame lie symmetric about the
    truth); otherwise a hand rests 0.2 m ahead at 1.2 m.
    The truth: the edit of X is ``captures[X]`` undone (`group_truth`). Every key bounds
    ``theta_A`` and ``theta_B`` to the true angles +- `slack` degrees, which leaves a narrow
    group around the truth (the hands alone leave B free to turn about the contact).
    `walks` ``{X: (frame, (vx, vy))}``: from that frame on X walks (the whole actor) by
    ``(vx, vy)`` metres of the scene a frame.
    """
    folder = Path(folder)
    for name, (wx, wy, face) in world.items():
        (folder / name).mkdir(parents=True, exist_ok=True)
        yaw, off = captures[name]
        to_capture = trimesh.transformations.translation_matrix([off[0], off[1], 0.0]) @ _rot(yaw)
        here = np.array([wx, wy, 0.0])
        ahead = np.array([np.cos(np.radians(face)), np.sin(np.radians(face)), 0.0])
        head = ["frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z"]
        for k in range(n_frames):
            w0, v = (walks or {}).get(name, (n_frames, (0.0, 0.0)))
            at = here + max(0, k - w0) * np.array([v[0], v[1], 0.0])
            tip = at + 0.2 * ahead + [0.0, 0.0, 1.2]
            for p, q, a, b in keys:
                if name in (p, q) and a <= k < b:
                    other = np.array(world[q if name == p else p][:2] + (0.0,))
                    tip = (here + other) / 2 + [0.0, 0.0, 1.1 + 0.2 * (k - a) / (b - a - 1)]
            body = trimesh.creation.box(extents=(0.3, 0.4, 1.6))
            body.apply_transform(_rot(face))
            body.apply_translation(at + [0.0, 0.0, 0.8])
            ball = trimesh.creation.icosphere(subdivisions=3, radius=hand)
            ball.apply_translation(tip)
            for part, mesh in (("body", body), ("hand", ball)):
                mesh.apply_transform(to_capture)
                mesh.export(folder / name / f"{part}_{k:04d}.ply")
            eye = to_capture @ np.r_[at + 0.1 * ahead + [0.0, 0.0, 1.5], 1.0]
            gaze = to_capture[:3, :3] @ ahead
            head.append(f"{k},{eye[0]:.6f},{eye[1]:.6f},{eye[2]:.6f},"
                        f"{gaze[0]:.6f},{gaze[1]:.6f},{gaze[2]:.6f}")
        (folder / name / "head.csv").write_text("\n".join(head) + "\n")
    actors = "".join(f"""
[actors.{n}]
frames = "{n}/body_{{frame:04d}}.ply"
parts = {{ hand = "{n}/hand_{{frame:04d}}.ply" }}
head = "{n}/head.csv"
""" for n in world)
    tables = "".join(f"""
[[key]]
name = "{p}{q}"
between = ["{p}", "{q}"]
{p} = [{a}, {b}]
{q} = [{a}, {b}]
type = "lateral&lateral"
mode = "always"
parts = ["hand", "hand"]
forbid = [["body", "body"]]
tolerance = {{ frames = 0, contact = 0.02 }}
bounds = {{ theta_A = [{_theta(world, p, q) - slack:.1f}, {_theta(world, p, q) + slack:.1f}], theta_B = [{_theta(world, q, p) - slack:.1f}, {_theta(world, q, p) + slack:.1f}] }}
""" for p, q, a, b in keys)
    script = folder / "edit.toml"
    script.write_text(HEADER + actors + tables)
    return script


def _theta(world, p, q) -> float:
    """Signed angle (degrees) from p's facing to the direction p -> q in the scene."""
    (px, py, face), (qx, qy, _) = world[p], world[q]
    d = np.degrees(np.arctan2(qy - py, qx - px)) - face
    return float((d + 180.0) % 360.0 - 180.0)


def group_truth(captures=TRIANGLE_CAPTURES, anchor: str = "A") -> dict:
    """Per actor the true edit ``(phi_deg, tx, ty)`` of its capture coordinates into the
    anchor's (a rigid map of the ground plane, `mhvcsp.geometry.rigid`)."""
    from mhvcsp.geometry.rigid import compose_edits, invert_edit

    to_capture = {n: np.array([yaw, off[0], off[1]]) for n, (yaw, off) in captures.items()}
    return {n: compose_edits(to_capture[anchor], invert_edit(e)) for n, e in to_capture.items()}
