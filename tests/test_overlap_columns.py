"""`mhvcsp.geometry.interpenetration.voxel_overlap` counts a flat mapping (a turn about z and a
shift, every edit of the pipeline) column by column; the count is the voxel-by-voxel one of
`candidate_points` and `inside_runs`, and the closed form on cubes."""
import numpy as np
import pytest

from mhvcsp.geometry.interpenetration import (
    candidate_points,
    inside_runs,
    is_flat,
    mapping,
    voxel_overlap,
)
from mhvcsp.geometry.rigid import transform_4x4
from mhvcsp.volumes.frames import runs_of

PITCH = 0.01


def _reference(runs_a, ta, runs_b, tb, pitch) -> int:
    """The voxel-by-voxel count (what `voxel_overlap` did for every mapping)."""
    r = np.asarray(runs_b, np.int64)
    lo = np.array([r[:, 0].min(), r[:, 1].min(), r[:, 2].min()])
    hi = np.array([r[:, 0].max(), r[:, 1].max(), r[:, 3].max()])
    pts = candidate_points(runs_a, pitch, mapping(ta, tb), lo * pitch, (hi + 1) * pitch)
    return int(np.count_nonzero(inside_runs(pts, runs_b, pitch))) if len(pts) else 0


def _cube(n: int, at=(0, 0, 0)) -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return runs_of(g + np.asarray(at))


def _blob(rng) -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.arange(-25, 26)] * 3, indexing="ij"), -1).reshape(-1, 3)
    c, r = rng.normal(0, 2, 3), rng.uniform(5, 20, 3)
    d = np.linalg.norm((g - c) / r, axis=1)
    return runs_of(g[d < 1 + 0.25 * np.sin(0.4 * g[:, 0] + g[:, 2])])   # holes in columns


def test_cube_shifted_closed_form():
    n = 12
    cube = _cube(n)
    for s in range(0, n + 2):
        tb = transform_4x4(np.array([[0.0, (s + 0.3) * PITCH, 0.0]]))[0]
        assert voxel_overlap(cube, np.eye(4), cube, tb, PITCH) == n * n * max(0, n - s)


def test_cube_turned_about_its_axis_maps_onto_itself():
    n = 10
    cube = _cube(n, at=(-5, -5, 0))   # centred on the z axis
    for quarter in range(4):
        ta = transform_4x4(np.array([[quarter * np.pi / 2, 0.0, 0.0]]))[0]
        assert is_flat(mapping(ta, np.eye(4)))
        assert voxel_overlap(cube, ta, cube, np.eye(4), PITCH) == n ** 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_column_count_is_the_voxel_count(seed):
    rng = np.random.default_rng(seed)
    for trial in range(40):
        a, b = _blob(rng), _blob(rng)
        ea = np.r_[rng.uniform(-np.pi, np.pi), rng.normal(0, 0.05, 2)]
        eb = np.r_[rng.uniform(-np.pi, np.pi), rng.normal(0, 0.05, 2)]
        ta, tb = transform_4x4(ea[None])[0], transform_4x4(eb[None])[0]
        if trial % 4 == 0:
            ta[2, 3] = rng.normal(0, 0.03)   # a height offset: still flat
        assert is_flat(mapping(ta, tb))
        want = _reference(a, ta, b, tb, PITCH)
        assert voxel_overlap(a, ta, b, tb, PITCH) == want
        if trial == 0:
            assert want > 0


def test_tilted_mapping_takes_the_voxel_path():
    rng = np.random.default_rng(5)
    a, b = _blob(rng), _blob(rng)
    c, s = np.cos(0.2), np.sin(0.2)
    tilt = np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])
    assert not is_flat(tilt)
    assert voxel_overlap(a, tilt, b, np.eye(4), PITCH) == _reference(a, tilt, b, np.eye(4), PITCH)
