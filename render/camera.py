"""Virtual cameras: look-at, orbit, camera paths from files, and the first-person camera.

All positions are metres in the edited scene, z up. A `Camera` holds where it is and where it
looks; `Camera.pose` is the 4x4 camera-to-world matrix in OpenGL's convention (the camera looks
along its local -z, local +y is image up), which is what pyrender expects.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from mhvcsp.errors import InputNotFoundError, ScriptError

__all__ = ["Camera", "look_at", "orbit", "load_camera_path", "first_person"]

_Z = np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what} has zero length or is not finite; give a proper direction")
    return v / n


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)) -> np.ndarray:
    """(4, 4) float: camera-to-world pose of a camera at `eye` looking at `target`.

    `up` (default +z) fixes the roll; when the view is parallel to it, +y (then +x) is used.
    """
    eye = np.asarray(eye, dtype=float).reshape(3)
    target = np.asarray(target, dtype=float).reshape(3)
    back = _unit(eye - target, "the view direction (eye - target)")
    for candidate in (np.asarray(up, dtype=float).reshape(3), np.array([0.0, 1, 0]), np.array([1.0, 0, 0])):
        side = np.cross(candidate, back)
        if np.linalg.norm(side) > 1e-6 * max(1.0, np.linalg.norm(candidate)):
            break
    side = side / np.linalg.norm(side)
    upv = np.cross(back, side)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = side, upv, back, eye
    return pose


@dataclass(frozen=True)
class Camera:
    """A perspective camera.

    Attributes
    ----------
    eye, target : (3,) float, metres
        Position and the point it looks at.
    up : (3,) float
        Roll reference (default +z).
    yfov : float
        Vertical field of view, degrees.
    znear, zfar : float
        Clipping distances, metres.
    name : str
        What it is (``"orbit"``, ``"first-person A"``), recorded in image metadata.
    """

    eye: tuple
    target: tuple
    up: tuple = (0.0, 0.0, 1.0)
    yfov: float = 45.0
    znear: float = 0.05
    zfar: float = 100.0
    name: str = ""

    def __post_init__(self):
        for field in ("eye", "target", "up"):
            v = np.asarray(getattr(self, field), dtype=float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"camera {field} must be 3 finite numbers, got {getattr(self, field)!r}")
            object.__setattr__(self, field, tuple(float(x) for x in v))
        if not 0 < self.yfov < 180:
            raise ValueError(f"camera field of view {self.yfov} must be in (0, 180) degrees")
        if not 0 < self.znear < self.zfar:
            raise ValueError(f"camera clipping planes need 0 < znear < zfar, got {self.znear}, {self.zfar}")

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float: camera-to-world matrix (OpenGL convention)."""
        return look_at(self.eye, self.target, self.up)

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """(3, 3) float: pinhole matrix of this camera for an image of `width` x `height` pixels."""
        f = 0.5 * height / math.tan(math.radians(self.yfov) / 2)
        return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])

    def project(self, points: np.ndarray, width: int, height: int) -> np.ndarray:
        """(n, 2) float pixel coordinates (x right, y down) of world points `(n, 3)` metres."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        world_to_cam = np.linalg.inv(self.pose)
        pc = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        depth = -pc[:, 2]
        k = self.intrinsics(width, height)
        x = k[0, 0] * pc[:, 0] / depth + k[0, 2]
        y = -k[1, 1] * pc[:, 1] / depth + k[1, 2]
        return np.stack([x, y], axis=1)


def orbit(
    center: Sequence[float],
    *,
    radius: float,
    height: float,
    n: int,
    start_deg: float = 0.0,
    turns: float = 1.0,
    yfov: float = 45.0,
) -> list[Camera]:
    """`n` cameras on a horizontal circle around `center`, all looking at it.

    Camera `i` stands at azimuth ``start_deg + 360 * turns * i / n`` (counter-clockwise from +x,
    seen from above), `radius` metres away horizontally and `height` metres above `center`.
    `center` is one point (3,) or one per camera (n, 3) (an orbit that follows the action).
    """
    if n < 1:
        raise ValueError(f"an orbit needs at least one camera, got n={n}")
    if radius <= 0:
        raise ValueError(f"orbit radius must be positive, got {radius}")
    centers = np.asarray(center, dtype=float)
    centers = np.broadcast_to(centers.reshape(3), (int(n), 3)) if centers.size == 3 else centers
    if centers.shape != (int(n), 3):
        raise ValueError(f"orbit center must be (3,) or ({n}, 3), got shape {centers.shape}")
    cams = []
    for i in range(int(n)):
        c = centers[i]
        a = math.radians(start_deg + 360.0 * turns * i / n)
        eye = c + np.array([radius * math.cos(a), radius * math.sin(a), height])
        cams.append(Camera(eye, c, yfov=yfov, zfar=max(100.0, 4 * (radius + abs(height))), name="orbit"))
    return cams


def load_camera_path(path: str | Path) -> list[Camera]:
    """Cameras from a file, one per frame.

    CSV: header ``eye_x,eye_y,eye_z,target_x,target_y,target_z`` with optional ``frame``
    (ignored, rows are taken in order), ``yfov`` (degrees) and ``up_x,up_y,up_z`` columns.
    JSON: ``{"cameras": [{"eye": [x, y, z], "target": [x, y, z], "up": [...], "yfov": 45}, ...]}``
    or the bare list. Metres, z up, in the edited scene.
    """
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"camera path {path} does not exist; give a CSV or JSON file")
    cams: list[Camera] = []
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(path.read_text())
            rows = data["cameras"] if isinstance(data, dict) else data
            for i, row in enumerate(rows):
                cams.append(Camera(row["eye"], row["target"], up=row.get("up", (0, 0, 1)),
                                   yfov=float(row.get("yfov", 45.0)), name="path"))
        else:
            with open(path, newline="") as fh:
                reader = csv.DictReader(fh)
                for i, row in enumerate(reader):
                    eye = [float(row[f"eye_{a}"]) for a in "xyz"]
                    target = [float(row[f"target_{a}"]) for a in "xyz"]
                    up = [float(row[f"up_{a}"]) for a in "xyz"] if "up_x" in row else (0, 0, 1)
                    cams.append(Camera(eye, target, up=up, yfov=float(row.get("yfov") or 45.0), name="path"))
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise ScriptError(
            f"camera path {path}, camera {len(cams)}: {type(exc).__name__} {exc}; each camera needs "
            "eye and target (CSV columns eye_x..target_z, or JSON {\"cameras\": [{\"eye\", \"target\"}]})"
        ) from None
    if not cams:
        raise ScriptError(f"camera path {path} holds no cameras; add one row per frame")
    return cams


def first_person(
    eye: Sequence[float],
    gaze: Sequence[float],
    transform: np.ndarray | None = None,
    *,
    yfov: float = 70.0,
    znear: float = 0.12,
    name: str = "first-person",
) -> Camera:
    """The camera at an actor's eye looking along its gaze (paper Fig. 8).

    `eye` (metres) and `gaze` are in the actor's capture coordinates; `transform` (4, 4) is the
    actor's edit transform for this frame (capture -> edited scene). The near plane `znear`
    (default 0.12 m) clips the viewer's own head so it does not block the view.
    """
    t = np.eye(4) if transform is None else np.asarray(transform, dtype=float).reshape(4, 4)
    e = t[:3, :3] @ np.asarray(eye, dtype=float).reshape(3) + t[:3, 3]
    g = _unit(t[:3, :3] @ np.asarray(gaze, dtype=float).reshape(3), "the gaze direction")
    return Camera(e, e + g, yfov=yfov, znear=znear, name=name)
