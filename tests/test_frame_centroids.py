"""`mhvcsp.edit.frame_centroids`: per-frame centroids of an MHV's occupied voxels, summed
exactly from the voxels' intervals, against the direct mean of the occupied voxel centres."""
import numpy as np
import pytest

from mhvcsp.edit import frame_centroids
from mhvcsp.volumes.mhv import MHV, pack_frames


def _mhv(occ: np.ndarray, ijk: np.ndarray, pitch: float) -> MHV:
    ijk = ijk.astype(np.int32)
    frames = np.array([np.flatnonzero(r) for r in occ], dtype=object)
    t_start = np.array([f[0] for f in frames], np.int32)
    t_end = np.array([f[-1] for f in frames], np.int32)
    return MHV(pitch=pitch, tau=occ.shape[1], ijk=ijk, t_start=t_start, t_end=t_end,
               frames=pack_frames(occ, occ.shape[1]))


@pytest.mark.parametrize("tau", [1, 19, 64, 65, 130])
def test_frame_centroids_match_direct_means(tau):
    rng = np.random.default_rng(tau)
    n = 400
    ijk = np.unique(rng.integers(-50, 300, size=(3 * n, 3)), axis=0)[:n]
    occ = np.zeros((len(ijk), tau), bool)
    for v in range(len(ijk)):   # an interval each, a third of them with holes
        a = int(rng.integers(0, tau))
        b = int(rng.integers(a, tau))
        occ[v, a:b + 1] = True
        if v % 3 == 0 and b - a >= 2:
            occ[v, rng.integers(a + 1, b, size=2)] = False
    if tau > 3:
        occ[:, 2] = False   # a frame with no voxel: centroid 0
    keep = occ.any(axis=1)
    occ, ijk = occ[keep], ijk[keep]
    pitch = 0.01
    got = frame_centroids(_mhv(occ, ijk, pitch))
    centres = (ijk + 0.5) * pitch
    for t in range(tau):
        want = centres[occ[:, t]].mean(axis=0) if occ[:, t].any() else np.zeros(3)
        np.testing.assert_allclose(got[t], want, rtol=0, atol=1e-12)
    assert got.shape == (tau, 3)
