"""Tests of the capsule geometry (mhvcsp.inputs.capsules): signed distance, voxels, meshes."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.inputs import capsules as cs


def test_capsule_sdf_closed_form():
    caps = np.array([[0, 0, 0, 1, 0, 0, 0.1], [3, 0, 0, 3, 0, 0, 0.5]], float)
    pts = np.array([[0.5, 0.3, 0], [-0.2, 0, 0], [3, 0, 0], [3, 2, 0], [0.5, 0, 0]])
    expect = [0.2, 0.1, -0.5, 1.5, -0.1]
    np.testing.assert_allclose(cs.capsule_sdf(pts, caps), expect, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-0.2, 0.2), min_size=6, max_size=6), st.floats(0.02, 0.1),
       st.floats(0.0, 0.03))
def test_sdf_volume_matches_pointwise_in_band(ends, radius, blend):
    caps = np.array([ends + [radius], [0, 0, 0, 0.1, 0.1, 0.0, 0.05]], float)
    origin, spacing, shape = np.array([-0.35, -0.35, -0.35]), 0.02, (36, 36, 36)
    vol = cs.sdf_volume(caps, origin, shape, spacing, blend=blend, band=0.05)
    grid = np.stack(np.meshgrid(*[origin[d] + spacing * np.arange(36) for d in range(3)],
                                indexing="ij"), -1).reshape(-1, 3)
    ref = cs.capsule_sdf(grid, caps, blend=blend).reshape(shape)
    near = np.abs(ref) < 0.05 - blend - 1e-6
    np.testing.assert_allclose(vol[near], ref[near], atol=1e-5)
    assert np.all((vol < 0) == (ref < 0))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6), st.floats(0.01, 0.06))
def test_occupied_voxels_match_brute_force(ends, radius):
    pitch = 0.01
    for caps in (np.array([ends + [radius]]),
                 np.array([ends + [radius], [0, 0, 0, 0, 0, 0.1, 0.04]])):
        got = cs.occupied_voxels(caps, pitch)
        lo = np.floor((np.minimum(caps[:, :3], caps[:, 3:6]) - caps[:, 6:]).min(0) / pitch) - 2
        hi = np.ceil((np.maximum(caps[:, :3], caps[:, 3:6]) + caps[:, 6:]).max(0) / pitch) + 2
        ijk = np.stack(np.meshgrid(*[np.arange(lo[d], hi[d]) for d in range(3)],
                                   indexing="ij"), -1).reshape(-1, 3)
        inside = cs.capsule_sdf((ijk + 0.5) * pitch, caps) < 0
        want = ijk[inside].astype(np.int64)
        assert {tuple(v) for v in got} == {tuple(v) for v in want}


def test_sphere_mesh_volume_orientation_and_offset():
    import trimesh

    caps = np.array([[0.1, 0.2, 0.3, 0.1, 0.2, 0.3, 0.1], [0.1, 0.2, 0.3, 0.1, 0.2, 0.3, 0.1]])
    v0, f0 = cs.surface_mesh(caps, 0.01, offset=np.array([0.0, 0.0, 0.0]))
    v1, f1 = cs.surface_mesh(caps, 0.01, offset=np.array([0.37, 0.61, 0.13]))
    m = trimesh.Trimesh(v0, f0, process=False)
    assert m.is_watertight
    assert m.volume == pytest.approx(4 / 3 * math.pi * 0.1 ** 3, rel=0.02)   # positive: outward
    assert len(v0) != len(v1)
    # a single capsule is meshed along its own axis: same surface
    cap = np.array([[0, 0, 0, 0.3, 0.4, 0.5, 0.02]])
    v, f = cs.surface_mesh(cap, 0.006, offset=np.array([0.5, 0.5, 0.5]))
    assert np.abs(cs.capsule_sdf(v, cap)).max() < 0.002
    assert trimesh.Trimesh(v, f, process=False).volume > 0
