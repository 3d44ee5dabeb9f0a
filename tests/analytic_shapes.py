"""Analytic voxel shapes and tiny key problems for the constraint, surface and ray tests."""
from __future__ import annotations

import numpy as np

from mhvcsp.constraints import KeyProblem
from mhvcsp.geometry.placement import Pose
from mhvcsp.volumes.mhv import MHV, ActorVolumes


def ball(center, r: float) -> np.ndarray:
    """(m, 3) int: voxels whose index offset from integer `center` has norm <= r."""
    n = int(np.ceil(r))
    ax = np.arange(-n, n + 1)
    d = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    return d[(d ** 2).sum(1) <= r * r] + np.asarray(center, dtype=np.int64)


def box(lo, hi) -> np.ndarray:
    """(m, 3) int: voxels ``lo <= ijk < hi`` (per axis)."""
    axes = [np.arange(a, b) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def moving(shape: np.ndarray, velocity, tau: int, start=(0, 0, 0)) -> list[np.ndarray]:
    """Frames of `shape` translated by ``start + t * velocity`` (voxels), t = 0..tau-1."""
    v = np.asarray(velocity)
    return [shape + np.asarray(start) + t * v for t in range(tau)]


def actor(name: str, parts: dict[str, list[np.ndarray]], *, pitch: float,
          eye=(0.0, 0.0, 1.6), gaze=(1.0, 0.0, 0.0)) -> ActorVolumes:
    """ActorVolumes from per-frame voxel sets of each part, constant eye and gaze."""
    mhvs = {k: MHV.from_frames(v, pitch=pitch, facing=np.asarray(gaze)[:2], name=f"{name}/{k}")
            for k, v in parts.items()}
    tau = next(iter(mhvs.values())).tau
    return ActorVolumes(name=name, parts=mhvs, eye=np.tile(np.asarray(eye, float), (tau, 1)),
                        gaze=np.tile(np.asarray(gaze, float), (tau, 1)))


def problem(A: ActorVolumes, B: ActorVolumes, constraints, *, name: str = "key",
            step_xy: float | None = None, step_deg: float = 2.0) -> KeyProblem:
    return KeyProblem(name=name, A=A, B=B, constraints=tuple(constraints),
                      step_xy=A.whole.pitch if step_xy is None else step_xy, step_deg=step_deg)


def identity(problem: KeyProblem) -> Pose:
    """The pose that leaves B where it was captured."""
    c = problem.B.root
    return Pose(c[0], c[1], 0.0)


# -- the label configurations of the dictionary tests -------------------------------------------
# A 3-voxel cube of A and one of B meet across the plane between x = 11 and x = 12 (A on the
# low side), y and z in -1..1. Each side reaches the contact at the end, leaves it from the
# start, passes through it mid-segment, or stays there (static: start and end at once).
TAU = 10
CUBE = box((0, 0, 0), (3, 3, 3))


def a_frames(config: str) -> list[np.ndarray]:
    if config == "end":       # arrives along +x: x_lo = t, reaching 9..11 at t = 9
        return moving(CUBE, (1, 0, 0), TAU, start=(0, -1, -1))
    if config == "start":     # leaves along -x from 9..11 at t = 0
        return moving(CUBE, (-1, 0, 0), TAU, start=(9, -1, -1))
    if config == "lateral":   # passes along +z through z = -1..1 at t = 4, 5
        return moving(CUBE, (0, 0, 2), TAU, start=(9, -1, -10))
    if config == "static":
        return moving(CUBE, (0, 0, 0), TAU, start=(9, -1, -1))
    raise ValueError(config)


def b_frames(config: str) -> list[np.ndarray]:
    if config == "end":       # arrives along +y: y_lo = t - 10, reaching -1..1 at t = 9
        return moving(CUBE, (0, 1, 0), TAU, start=(12, -10, -1))
    if config == "start":     # leaves along +y from -1..1 at t = 0
        return moving(CUBE, (0, 1, 0), TAU, start=(12, -1, -1))
    if config == "lateral":   # passes along +y through -1..1 at t = 4, 5
        return moving(CUBE, (0, 2, 0), TAU, start=(12, -10, -1))
    if config == "static":
        return moving(CUBE, (0, 0, 0), TAU, start=(12, -1, -1))
    raise ValueError(config)


CONFIGS = ("start", "end", "lateral", "static")
