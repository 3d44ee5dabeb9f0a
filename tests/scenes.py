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
    script.write_text(f"""fps = 25
units = "m"
up = "z"

[grid]
voxel = 0.02
step_xy = 0.02
step_deg = 10.0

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
