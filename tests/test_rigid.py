"""Rigid 2-D edits: the fast array forms equal the textbook formulas bit for bit."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from mhvcsp.geometry.rigid import edit_from_pose, rotate_2d


def _rotate(v, phi_deg):
    v = np.asarray(v, dtype=float)
    phi = np.deg2rad(np.asarray(phi_deg, dtype=float))
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 6),
       shapes=st.sampled_from(["scalar", "vector", "both", "one-vector"]))
def test_rotate_and_edit_match_formulas(seed, n, shapes):
    rng = np.random.default_rng(seed)
    v_shape, p_shape = {"scalar": ((n, 2), ()), "vector": ((n, 2), (n,)),
                        "both": ((1, 2), (n,)), "one-vector": ((2,), (n,))}[shapes]
    v, phi = rng.normal(size=v_shape), rng.normal(size=p_shape) * 400
    got, want = rotate_2d(v, phi), _rotate(v, phi)
    assert got.shape == want.shape and np.array_equal(got, want)
    x, y, root = rng.normal(size=(n,)), rng.normal(size=(n,)), rng.normal(size=3)
    phi_n = rng.normal(size=(n,)) * 400
    e = edit_from_pose(x, y, phi_n, root)
    t = np.stack([x, y], -1) - _rotate(root[:2], phi_n)
    assert np.array_equal(e, np.concatenate([phi_n[:, None], t], -1))


def test_edit_places_the_root():
    e = edit_from_pose(2.0, 3.0, 90.0, [1.0, 0.0, 1.5])
    np.testing.assert_allclose(rotate_2d([1.0, 0.0], e[0]) + e[1:], [2.0, 3.0], atol=1e-12)
