"""The visibility stage: cone tests of voxel centres culled by two levels of bounding spheres.

B's spheres are its unplaced bricks moved rigidly (`mhvcsp.search.cones`); occlusion is
decided by the reference on the few candidates left.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable

import numpy as np

from ..constraints import Visibility, cone_of
from . import cones
from .stage import Candidates, Rotation, Setup

__all__ = ["VisibilityStage", "prepare"]


@dataclass(frozen=True, eq=False)
class VisibilityStage:
    constraint: Visibility
    apex_a: np.ndarray             # (3,) A's cone
    axis_a: np.ndarray
    apex_b: np.ndarray             # (3,) B's cone, unplaced
    axis_b: np.ndarray
    b_columns: Hashable            # key of the whole B's column table
    b_bricks: cones.SourceBricks   # B's unplaced bricks
    a_tree: cones.ConeTree         # A's voxels
    name: str = "visibility"
    nbytes: int = 0
    window_bytes_per_cell: int = 0

    def filter(self, rotation: Rotation, candidates: Candidates) -> Candidates:
        cand = candidates.as_list()
        if len(cand) == 0:
            return candidates.with_list(cand)
        vis = self.constraint
        problem = rotation.problem
        placer = rotation.placer
        p = problem.pitch
        s = rotation.s
        step = float(problem.step_xy)
        ca = problem.grid_origin
        R = placer.rotation()
        axis_b = np.asarray(self.axis_b, dtype=np.float64).copy()   # `place_vectors`, R once
        axis_b[:2] = axis_b[:2] @ R.T
        base = (np.asarray(self.apex_b, float)[:2] - np.asarray(problem.pivot, float)[:2]) @ R.T
        x = ca[0] + cand[:, 0] * step
        y = ca[1] + cand[:, 1] * step
        apex_b = np.empty((len(cand), 3))
        apex_b[:, 0] = base[0] + x
        apex_b[:, 1] = base[1] + y
        apex_b[:, 2] = self.apex_b[2]
        cos_half = float(np.cos(np.radians(vis.half_angle)))
        rmax = -1.0 if vis.max_range is None else float(vis.max_range)
        half = float(np.radians(vis.half_angle))
        # A's cone against B's placed whole MHV: centres of (ijk0 + shift) voxels, the bricks
        # of the unplaced B moved rigidly (`mhvcsp.search.cones`)
        ptxy, psrc, _ = placer.part(self.b_columns)
        b_tree = self.b_bricks.placed(ptxy, psrc, R, np.asarray(problem.pivot, float)[:2],
                                      np.asarray(ca, float)[:2])
        shifts = np.zeros((len(cand), 3), dtype=np.int64)
        shifts[:, :2] = cand * s
        apex_a_rep = np.repeat(np.asarray(self.apex_a, float)[None], len(cand), axis=0)
        a_sees = cones.any_in_cone_tree(*b_tree.arrays(), shifts, p, apex_a_rep, self.axis_a,
                                        cos_half, half, rmax)
        b_sees = np.zeros(len(cand), dtype=bool)
        sel = np.flatnonzero(a_sees)
        if len(sel):
            b_sees[sel] = cones.any_in_cone_tree(
                *self.a_tree.arrays(), np.zeros((len(sel), 3), np.int64), p,
                np.ascontiguousarray(apex_b[sel]), axis_b, cos_half, half, rmax)
        ok = a_sees & b_sees
        if vis.occlusion:
            for q in np.flatnonzero(ok):
                pose = problem.grid_pose(int(cand[q, 0]), int(cand[q, 1]), rotation.k)
                ok[q] = vis.holds(problem, pose)
        return candidates.with_list(cand[ok])


def prepare(setup: Setup, vis: Visibility) -> VisibilityStage:
    problem = setup.problem
    vis._check_frames(problem)
    apex_a, axis_a = cone_of(problem.A, vis.frames)
    apex_b, axis_b = cone_of(problem.B, vis.frames)
    key = setup.b.part(None)
    cols = setup.b[key]
    return VisibilityStage(vis, apex_a, axis_a, apex_b, axis_b, key,
                           cones.source_bricks(cols.ijk, cols.col_start, problem.pitch),
                           cones.tree_of_voxels(problem.A.whole.ijk, problem.pitch))
