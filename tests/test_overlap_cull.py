"""`mhvcsp.overlap.frames_apart` (every frame of a pair at once) decides as the per-frame
culling of `overlap_runs` (`_boxes_near`, then `_extents_apart`) does."""
import numpy as np

from mhvcsp.geometry.interpenetration import mapping
from mhvcsp.geometry.rigid import transform_4x4
from mhvcsp.overlap import _boxes_near, _extents_apart, frames_apart
from mhvcsp.volumes.frames import N_DIRECTIONS, directions, ground_extents

PITCH = 0.01


class _Source:
    """Boxes and ground extents of random point clouds per actor and frame (frame 3 unknown)."""

    def __init__(self, rng, n):
        self.pitch = PITCH
        self.shapes = {}
        for a in ("A", "B"):
            for t in range(n):
                pts = rng.normal(size=(40, 3)) * [0.3, 0.2, 0.5] + [0.0, 0.0, 1.0]
                self.shapes[(a, t)] = (np.stack([pts.min(0), pts.max(0)]),
                                       ground_extents(pts, units=directions(N_DIRECTIONS)))

    def box(self, actor, t, part):
        return None if t == 3 else self.shapes[(actor, t)][0]

    def extents(self, actor, t, part):
        return self.shapes[(actor, t)][1]


def test_frames_apart_matches_the_per_frame_culling():
    rng = np.random.default_rng(5)
    n = 200
    source = _Source(rng, n)
    edits = {"A": np.c_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, (n, 2))],
             "B": np.c_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, (n, 2))]}
    transforms = {a: transform_4x4(e) for a, e in edits.items()}
    got = frames_apart(source, transforms, range(n), ("body", "body"))
    want = np.zeros(n, bool)
    for t in range(n):
        if t == 3:
            continue
        to_b = mapping(transforms["A"][t], transforms["B"][t])
        box_a, box_b = source.box("A", t, None), source.box("B", t, None)
        want[t] = not _boxes_near(box_a, box_b, to_b, PITCH) or _extents_apart(
            source.extents("A", t, None), source.extents("B", t, None), to_b, PITCH)
    assert not got[3]
    np.testing.assert_array_equal(got, want)
    assert 20 < want.sum() < n - 20   # both outcomes occur
    culled_by_polygons = sum(
        1 for t in range(n) if t != 3 and want[t] and _boxes_near(
            source.box("A", t, None), source.box("B", t, None),
            mapping(transforms["A"][t], transforms["B"][t]), PITCH))
    assert culled_by_polygons > 0
