"""Tests of mhvcsp.choice (DP over key segments, eq. 16) and mhvcsp.geometry.rigid."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choice_oracles import choose_bruteforce
from mhvcsp.geometry import rigid
from mhvcsp.choice import (
    Choice,
    EmptyGroupError,
    choose_loop,
    choose_solutions,
    evaluate_choice,
)
from mhvcsp.errors import MhvcspError


def _instance(rng, n_keys, sizes, *, grid=False):
    ra = np.c_[rng.normal(size=(n_keys, 2)), rng.uniform(0.8, 1.2, n_keys)]
    rb = np.c_[rng.normal(size=(n_keys, 2)), rng.uniform(0.8, 1.2, n_keys)]
    fa = rng.normal(size=(n_keys, 2))
    fb = rng.normal(size=(n_keys, 2))
    groups = []
    for i, n in enumerate(sizes):
        if grid:  # grid points shared by several angles, as a real solution group
            g = np.c_[
                ra[i, 0] + 0.01 * rng.integers(-5, 5, n),
                ra[i, 1] + 0.01 * rng.integers(-5, 5, n),
                2.0 * rng.integers(0, 180, n),
            ]
        else:
            g = np.c_[rng.normal(size=(n, 2)), rng.uniform(0.0, 360.0, n)]
        groups.append(g)
    return groups, ra, rb, fa, fb


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    sizes=st.lists(st.integers(1, 6), min_size=2, max_size=4),
    anchor=st.sampled_from(["A", "B"]),
    lam=st.sampled_from([0.0, 0.3, 1.0, 5.0]),
    grid=st.booleans(),
)
def test_dp_matches_brute_force(seed, sizes, anchor, lam, grid):
    rng = np.random.default_rng(seed)
    args = _instance(rng, len(sizes), sizes, grid=grid)
    fast = choose_solutions(*args, lam=lam, anchor=anchor)
    brute = choose_bruteforce(*args, lam=lam, anchor=anchor)
    loop = choose_loop(*args, lam=lam, anchor=anchor)
    assert fast.cost == pytest.approx(brute.cost, abs=1e-9)
    assert loop.cost == pytest.approx(brute.cost, abs=1e-9)
    direct = evaluate_choice(fast.indices, *args, lam=lam, anchor=anchor)
    assert direct.total == pytest.approx(fast.cost, abs=1e-12)


def test_reduction_and_chunking_keep_the_optimum():
    rng = np.random.default_rng(7)
    args = _instance(rng, 5, [300, 250, 400, 50, 320], grid=True)
    full = choose_solutions(*args, reduce=False)
    reduced = choose_solutions(*args, reduce=True)
    chunked = choose_solutions(*args, reduce=True, chunk_bytes=64)
    assert np.all(reduced.reduced_sizes < reduced.group_sizes)
    assert reduced.cost == pytest.approx(full.cost, abs=1e-12)
    np.testing.assert_array_equal(reduced.indices, full.indices)
    np.testing.assert_array_equal(chunked.indices, reduced.indices)
    loop = choose_loop(*[a if i else [g[:40] for g in a] for i, a in enumerate(args)])
    fast = choose_solutions(*[a if i else [g[:40] for g in a] for i, a in enumerate(args)])
    assert fast.cost == pytest.approx(loop.cost, abs=1e-12)
    np.testing.assert_array_equal(fast.indices, loop.indices)


def test_exact_displacement_is_found_with_zero_cost():
    roots_a = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0], [3.0, 4.0, 1.0]])
    roots_b = np.array([[0.0, 0.0, 1.1], [1.0, 0.0, 1.1], [2.0, 0.5, 1.1]])
    facing = np.array([[1.0, 0.0]] * 3)
    # B's true poses keep its displacements (1, 0) and (1, 0.5), no rotation
    groups = [
        np.array([[9.0, 9.0, 10.0], [5.0, 5.0, 0.0], [5.0, 6.0, 0.0]]),
        np.array([[6.0, 5.0, 0.0], [6.0, 5.0, 40.0], [0.0, 0.0, 0.0]]),
        np.array([[7.0, 5.0, 90.0], [7.0, 5.5, 0.0]]),
    ]
    c = choose_solutions(groups, roots_a, roots_b, facing, facing)
    np.testing.assert_array_equal(c.indices, [1, 0, 1])
    assert c.cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(c.roots_B, [[5, 5, 1.1], [6, 5, 1.1], [7, 5.5, 1.1]])
    np.testing.assert_allclose(c.edits_A, 0.0)
    np.testing.assert_allclose(c.matrices_B[0] @ [0.0, 0.0, 1.1, 1.0], [5, 5, 1.1, 1])


def test_single_key_prefers_least_turn_and_facing_is_unary():
    roots = np.array([[0.0, 0.0, 1.0]])
    facing = np.array([[0.0, 2.0]])  # normalised inside
    group = np.array([[1.0, 0.0, 90.0], [1.0, 0.0, 350.0], [2.0, 0.0, 180.0], [2.0, 1.0, 20.0]])
    c = choose_solutions([group], roots, roots, facing, facing, lam=2.0)
    assert c.indices.tolist() == [1]
    expected = 2.0 * (2 - 2 * np.cos(np.deg2rad(10.0)))
    assert c.cost == pytest.approx(expected, rel=1e-12)
    assert c.objective.facing_B == pytest.approx(2 - 2 * np.cos(np.deg2rad(10.0)), rel=1e-12)
    assert c.objective.facing_A == 0.0 and c.objective.displacement_A == 0.0


def test_ties_break_to_lowest_index():
    roots = np.zeros((2, 3))
    facing = np.array([[1.0, 0.0]] * 2)
    g = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for reduce in (True, False):
        c = choose_solutions([g, g], roots, roots, facing, facing, reduce=reduce)
        assert c.indices.tolist() == [0, 0]
    assert choose_loop([g, g], roots, roots, facing, facing).indices.tolist() == [0, 0]


def test_anchor_b_keeps_the_relative_placement():
    rng = np.random.default_rng(3)
    groups, ra, rb, fa, fb = _instance(rng, 3, [1, 1, 1])
    ca = choose_solutions(groups, ra, rb, fa, fb, anchor="A")
    cb = choose_solutions(groups, ra, rb, fa, fb, anchor="B")
    np.testing.assert_allclose(cb.edits_B, 0.0)
    np.testing.assert_allclose(cb.roots_B, rb)
    rel_a = np.linalg.inv(ca.matrices_A) @ ca.matrices_B
    rel_b = np.linalg.inv(cb.matrices_A) @ cb.matrices_B
    np.testing.assert_allclose(rel_a, rel_b, atol=1e-12)
    dist_a = np.linalg.norm(ca.roots_A[:, :2] - ca.roots_B[:, :2], axis=1)
    dist_b = np.linalg.norm(cb.roots_A[:, :2] - cb.roots_B[:, :2], axis=1)
    np.testing.assert_allclose(dist_a, dist_b, atol=1e-12)
    turn_a = rigid.signed_angle_deg(ca.facings_A, ca.facings_B)
    turn_b = rigid.signed_angle_deg(cb.facings_A, cb.facings_B)
    np.testing.assert_allclose(rigid.wrap_deg(turn_a - turn_b), 0.0, atol=1e-9)


def test_objects_with_xyz_attributes_are_accepted():
    rng = np.random.default_rng(5)
    groups, ra, rb, fa, fb = _instance(rng, 3, [4, 5, 3])
    objs = [SimpleNamespace(x=g[:, 0], y=g[:, 1], phi=g[:, 2]) for g in groups]
    c1 = choose_solutions(objs, ra, rb, fa, fb)
    c2 = choose_solutions(groups, ra, rb, fa, fb)
    assert isinstance(c1, Choice) and len(c1) == 3
    np.testing.assert_array_equal(c1.indices, c2.indices)


def test_empty_group_names_the_key():
    rng = np.random.default_rng(1)
    groups, ra, rb, fa, fb = _instance(rng, 3, [2, 2, 2])
    groups[1] = np.zeros((0, 3))
    with pytest.raises(EmptyGroupError, match=r"key\[1\]") as info:
        choose_solutions(groups, ra, rb, fa, fb)
    assert isinstance(info.value, ValueError) and isinstance(info.value, MhvcspError)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"anchor": "C"}, "anchor"), ({"lam": -1.0}, "lam"), ({"lam": float("nan")}, "lam")],
)
def test_bad_options(kwargs, match):
    rng = np.random.default_rng(1)
    args = _instance(rng, 2, [2, 2])
    with pytest.raises(ValueError, match=match):
        choose_solutions(*args, **kwargs)


def test_bad_shapes():
    rng = np.random.default_rng(1)
    groups, ra, rb, fa, fb = _instance(rng, 2, [2, 2])
    with pytest.raises(ValueError, match="roots_B"):
        choose_solutions(groups, ra, rb[:1], fa, fb)
    with pytest.raises(ValueError, match=r"key\[0\]"):
        choose_solutions([groups[0][:, :2], groups[1]], ra, rb, fa, fb)
    with pytest.raises(ValueError, match="zero vector"):
        choose_solutions(groups, ra, rb, np.zeros((2, 2)), fb)


# --- rigid helpers ---------------------------------------------------------------------------

@settings(max_examples=50, deadline=None)
@given(
    st.floats(-720, 720), st.floats(-5, 5), st.floats(-5, 5),
    st.floats(-720, 720), st.floats(-5, 5), st.floats(-5, 5),
)
def test_edit_algebra_matches_matrices(p1, x1, y1, p2, x2, y2):
    e1, e2 = np.array([p1, x1, y1]), np.array([p2, x2, y2])
    m1, m2 = rigid.transform_4x4(e1), rigid.transform_4x4(e2)
    np.testing.assert_allclose(rigid.transform_4x4(rigid.compose_edits(e2, e1)), m2 @ m1, atol=1e-9)
    np.testing.assert_allclose(rigid.transform_4x4(rigid.invert_edit(e1)), np.linalg.inv(m1), atol=1e-9)
    q = np.array([0.3, -1.2, 1.7])
    np.testing.assert_allclose(rigid.apply_edit(e1, q), (m1 @ np.r_[q, 1.0])[:3], atol=1e-12)


def test_pose_edit_places_the_root():
    e = rigid.edit_from_pose(2.0, 3.0, 90.0, [1.0, 0.0, 1.5])
    np.testing.assert_allclose(rigid.apply_edit(e, [1.0, 0.0, 1.5]), [2.0, 3.0, 1.5])
    np.testing.assert_allclose(rigid.apply_edit(e, [2.0, 0.0, 0.0]), [2.0, 4.0, 0.0], atol=1e-12)


def test_angle_wrapping():
    np.testing.assert_allclose(rigid.wrap_deg([180.0, -180.0, 540.0, 190.0, -1e-17]), [180, 180, 180, -170, 0])
    np.testing.assert_allclose(rigid.wrap_deg360([-90.0, 360.0, 725.0, -1e-17]), [270, 0, 5, 0])
    assert rigid.signed_angle_deg([1.0, 0.0], [0.0, -3.0]) == pytest.approx(-90.0)
    assert rigid.heading_deg([-1.0, 0.0]) == pytest.approx(180.0)


def test_summary_is_json_ready():
    import json

    rng = np.random.default_rng(2)
    c = choose_solutions(*_instance(rng, 2, [3, 3]))
    s = json.loads(json.dumps(c.summary()))
    assert len(s["key"]) == 2 and s["cost"] == pytest.approx(c.cost)
    assert s["key"][1]["index"] == int(c.indices[1])
