"""`mhvcsp.overlap.frames_apart` (every frame of a pair at once) decides as the obvious per-frame
culling (`_boxes_near`, then `_extents_apart`, below: the code `overlap_runs` had for one frame)
does."""
import numpy as np

from mhvcsp.geometry.interpenetration import mapping
from mhvcsp.geometry.rigid import transform_4x4
from mhvcsp.overlap import frames_apart
from mhvcsp.volumes.frames import N_DIRECTIONS, directions, ground_extents

PITCH = 0.01


def _boxes_near(box_a, box_b, to_b, pitch: float) -> bool:
    """Whether box `box_a` ``(2, 3)`` mapped by `to_b` can come within a voxel of `box_b`: A's
    voxel centres lie in its box, and a centre counts inside B only in a cell of B whose centre
    lies in B's box, within half a voxel diagonal."""
    corners = np.array([[x, y, z] for x in box_a[:, 0] for y in box_a[:, 1] for z in box_a[:, 2]])
    moved = corners @ to_b[:3, :3].T + to_b[:3, 3]
    return bool(np.all(moved.max(0) >= box_b[0] - pitch) and np.all(moved.min(0) <= box_b[1] + pitch))


def _extents_apart(ext_a, ext_b, to_b, pitch: float) -> bool:
    """Whether A's ground polygon (`ground_extents` ``(n,)``, n even) mapped by `to_b` (a turn
    about z and a shift) stays more than a voxel from B's along one of the directions. A voxel
    centre lies in the plan hull of its mesh's vertices (outside it, its z line misses the mesh
    and its x and y lines each have an empty half-line: at least 4 of the voxeliser's 6 votes
    say outside); B's cells count within half a voxel diagonal of their centres. ``R^T u_k`` lies between two directions ``d_j``,
    ``d_j+1``: ``R^T u_k = a d_j + b d_j+1`` (a, b >= 0) bounds A's support by
    ``a h_j + b h_j+1``."""
    r = np.asarray(to_b, float)
    if abs(r[2, 2] - 1.0) > 1e-9 or abs(r[0, 2]) > 1e-9 or abs(r[1, 2]) > 1e-9:
        return False   # not a turn about z: the boxes decide
    n = len(ext_a)
    step = 2.0 * np.pi / n
    q = (-np.arctan2(r[1, 0], r[0, 0]) / step) % n
    j0 = int(np.floor(q))
    rest = (q - j0) * step
    a, b = np.sin(step - rest) / np.sin(step), np.sin(rest) / np.sin(step)
    support = a * np.roll(ext_a, -j0) + b * np.roll(ext_a, -j0 - 1)   # of A along R^T u_k
    u = np.c_[np.cos(np.arange(n) * step), np.sin(np.arange(n) * step)]
    lowest = u @ r[:2, 3] - np.roll(support, -(n // 2))   # min of u_k . (R x + t) over A
    return bool(np.any(lowest > ext_b + pitch))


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
