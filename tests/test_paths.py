"""Tests of mhvcsp.paths (transitional path NLP, eq. 19-25)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.geometry import rigid
from mhvcsp.inputs.script import PathOptions
from mhvcsp.paths import (
    build_path_solver,
    carry_path,
    jump_path,
    linear_path,
    optimise_path,
    path_metrics,
    path_objective,
    path_solver,
    path_weights,
    sigmoid_weight,
    solver_capacity,
    transitional_path,
)


def _walk(m, seed):
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0.0, 0.06, m + 1))
    speed = np.abs(rng.normal(0.03, 0.015, m + 1))
    steps = np.c_[np.cos(heading), np.sin(heading)] * speed[:, None]
    roots = np.c_[np.cumsum(steps, 0), rng.uniform(0.9, 1.1, m + 1)]
    facings = np.c_[np.cos(heading + 0.4), np.sin(heading + 0.4)]
    return roots, facings


def _objective_loop(c, f, c2, f2, o: PathOptions) -> float:
    """eq. 19 frame by frame with explicit rotation matrices: the slow obvious formula."""
    total = 0.0
    for i in range(1, len(c) - 1):
        v = 0.5 * (np.linalg.norm(c[i, :2] - c[i - 1, :2]) + np.linalg.norm(c[i + 1, :2] - c[i, :2]))
        turn = lambda a, b: abs(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b))  # noqa: E731
        r = 0.5 * (turn(f[i - 1], f[i]) + turn(f[i], f[i + 1]))
        wc = 1.0 / (1.0 + math.exp(o.alpha * (v - o.v_k)))
        wf = 1.0 / (1.0 + math.exp(o.alpha * (r - o.r_k)))
        phi = math.atan2(f[i, 0] * f2[i, 1] - f[i, 1] * f2[i, 0], f[i] @ f2[i])
        rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
        if not o.covariant:
            rot = np.eye(2)
        acc = lambda x: x[i + 1, :2] - 2 * x[i, :2] + x[i - 1, :2]  # noqa: E731
        vel = lambda x: 0.5 * (x[i + 1, :2] - x[i - 1, :2])  # noqa: E731
        total += (
            o.delta * np.sum((rot @ acc(c) - acc(c2)) ** 2)
            + (1 - o.delta) * wc * np.sum((rot @ vel(c) - vel(c2)) ** 2)
            + o.lam * (
                o.delta * np.sum((rot @ acc(f) - acc(f2)) ** 2)
                + (1 - o.delta) * wf * np.sum((rot @ vel(f) - vel(f2)) ** 2)
            )
        )
    return total


def test_sigmoid_weights_hand_values():
    assert sigmoid_weight(0.02, alpha=20.0, threshold=0.02) == pytest.approx(0.5)
    assert sigmoid_weight(0.07, alpha=20.0, threshold=0.02) == pytest.approx(1 / (1 + math.e))
    assert sigmoid_weight(0.0, alpha=100.0, threshold=0.02) == pytest.approx(1 / (1 + math.exp(-2.0)))
    assert sigmoid_weight(1e6, alpha=20.0, threshold=0.0) == 0.0  # no overflow
    roots = np.array([[0.0, 0.0], [0.02, 0.0], [0.02, 0.04]])
    facings = np.array([[1.0, 0.0], [math.cos(0.1), math.sin(0.1)], [math.cos(0.4), math.sin(0.4)]])
    wc, wf = path_weights(roots, facings)
    assert wc.tolist() == pytest.approx([1 / (1 + math.exp(20 * (0.03 - 0.02)))])
    assert wf.tolist() == pytest.approx([1 / (1 + math.exp(20 * (0.2 - 0.02)))])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(2, 12), covariant=st.booleans())
def test_objective_matches_frame_loop(seed, m, covariant):
    rng = np.random.default_rng(seed)
    c, f = _walk(m, seed)
    c2 = c + rng.normal(0, 0.05, c.shape)
    ang = rng.uniform(-np.pi, np.pi, m + 1)
    f2 = np.c_[np.cos(ang), np.sin(ang)]
    o = PathOptions(delta=float(rng.uniform()), lam=float(rng.uniform(0, 3)), covariant=covariant)
    assert path_objective(c, f, c2, f2, options=o) == pytest.approx(_objective_loop(c, f, c2, f2, o), rel=1e-10)


def test_identity_edits_give_back_the_original_path():
    c, f = _walk(27, 1)
    r = transitional_path(c, f, edit_before=[0.0, 0.0, 0.0], edit_after=[0.0, 0.0, 0.0])
    assert r.method == "ipopt" and r.success
    assert r.objective == pytest.approx(0.0, abs=1e-20)
    np.testing.assert_allclose(r.roots, c, atol=1e-12)
    np.testing.assert_allclose(r.facings, f, atol=1e-12)
    np.testing.assert_allclose(r.edits, 0.0, atol=1e-9)


def test_equal_edits_carry_rigidly_and_literal_mode_does_not():
    c, f = _walk(20, 2)
    e = np.array([50.0, 0.4, -0.3])
    r = transitional_path(c, f, edit_before=e, edit_after=e)
    assert r.objective == pytest.approx(0.0, abs=1e-18)
    np.testing.assert_allclose(r.roots, rigid.apply_edit(e, c), atol=1e-9)
    np.testing.assert_allclose(r.edits, np.tile(e, (21, 1)), atol=1e-7)
    literal = PathOptions(covariant=False)
    rigid_literal = carry_path(c, f, edit=e, options=literal)
    assert rigid_literal.objective > 1e-4  # the world-frame comparison penalises a rigid turn


def test_boundaries_exact_and_optimum_beats_linear():
    c, f = _walk(33, 3)
    e0, e1 = np.array([10.0, 0.2, 0.1]), np.array([75.0, -0.3, 0.6])
    r = transitional_path(c, f, edit_before=e0, edit_after=e1)
    assert r.success and r.status == "Solve_Succeeded" and r.iterations > 0
    root_0, root_m = rigid.apply_edit(e0, c[0]), rigid.apply_edit(e1, c[-1])
    np.testing.assert_array_equal(r.roots[0], root_0)
    np.testing.assert_array_equal(r.roots[-1], root_m)
    np.testing.assert_allclose(r.facings[-1], rigid.apply_edit_to_facings(e1, f[-1]), atol=1e-15)
    np.testing.assert_array_equal(r.roots[:, 2], c[:, 2])
    base = linear_path(c, f, edit_0=e0, edit_m=e1)
    np.testing.assert_allclose(base.roots[[0, -1]], r.roots[[0, -1]], atol=1e-12)
    assert base.objective == pytest.approx(r.baseline_objective, rel=1e-12)
    assert r.objective < 0.95 * base.objective
    assert r.solver_objective == pytest.approx(r.objective, rel=1e-8)
    assert r.constraint_violation < 1e-8
    np.testing.assert_allclose(np.linalg.norm(r.facings, axis=1), 1.0, atol=1e-15)
    back = rigid.apply_edit(r.edits, c)
    np.testing.assert_allclose(back, r.roots, atol=1e-12)
    np.testing.assert_allclose(r.transforms[5] @ np.r_[c[5], 1.0], np.r_[r.roots[5], 1.0], atol=1e-12)


def test_still_actor_stays_still():
    m = 30
    x = np.r_[np.zeros(11), 0.05 * np.arange(1, 21)]  # stands for 10 frames, then walks
    c = np.c_[x, np.zeros(m + 1), np.ones(m + 1)]
    f = np.tile([1.0, 0.0], (m + 1, 1))
    o = PathOptions(alpha=500.0)
    wc, _ = path_weights(c, f, options=o)
    assert wc[:9].min() > 0.99 and wc[10:].max() < 1e-3
    r = transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[0, 0.5, 0], options=o)
    base = linear_path(c, f, edit_0=[0, 0, 0], edit_m=[0, 0.5, 0], options=o)
    still = lambda roots: np.abs(np.diff(roots[:11, 0])).mean()  # noqa: E731
    assert still(base.roots) == pytest.approx(0.5 / 30)
    assert still(r.roots) < 0.05 * still(base.roots)
    assert r.objective < 0.1 * base.objective


def test_failed_solve_is_reported_not_raised():
    c, f = _walk(25, 4)
    o = PathOptions(max_iter=1)
    r = transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[120.0, 1.0, 0.0], options=o)
    assert not r.success
    assert r.status == "Maximum_Iterations_Exceeded"
    assert r.iterations == 1
    assert np.all(np.isfinite(r.roots))


def test_reused_solver_matches_a_fresh_one():
    m = 22
    c1, f1 = _walk(m, 5)
    c2, f2 = _walk(m, 6)
    e0, e1 = [0.0, 0.1, 0.0], [30.0, 0.3, 0.2]

    def run(c, f, solver):
        return optimise_path(
            c, f,
            root_0=rigid.apply_edit(e0, c[0]), facing_0=rigid.apply_edit_to_facings(e0, f[0]),
            root_m=rigid.apply_edit(e1, c[-1]), facing_m=rigid.apply_edit_to_facings(e1, f[-1]),
            solver=solver,
        )

    cached = path_solver(solver_capacity(m))
    assert cached is path_solver(solver_capacity(m))
    a1, a2 = run(c1, f1, None), run(c2, f2, None)  # the cached, padded solver, twice
    fresh_exact = build_path_solver(m)  # no padding at all
    b1, b2 = run(c1, f1, fresh_exact), run(c2, f2, build_path_solver(m))
    for a, b in ((a1, b1), (a2, b2)):
        np.testing.assert_allclose(a.roots, b.roots, atol=1e-9)
        np.testing.assert_allclose(a.facings, b.facings, atol=1e-9)
        assert a.objective == pytest.approx(b.objective, rel=1e-7)
    assert abs(a1.objective - a2.objective) > 1e-6  # two different problems really were solved


def test_solver_without_the_lagrangian_gradient_solves_to_the_bit(monkeypatch):
    """`NLPSOL_OPTIONS` leaves out CasADi's ``nlp_grad`` (the parameters' multipliers): a
    solver built with it gives the solution of one built with CasADi's defaults bit for bit."""
    import mhvcsp.paths as paths

    m = 13
    c, f = _walk(m, 7)
    e0, e1 = [5.0, 0.1, -0.2], [-40.0, 0.4, 0.3]

    def run(solver):
        return optimise_path(
            c, f,
            root_0=rigid.apply_edit(e0, c[0]), facing_0=rigid.apply_edit_to_facings(e0, f[0]),
            root_m=rigid.apply_edit(e1, c[-1]), facing_m=rigid.apply_edit_to_facings(e1, f[-1]),
            solver=solver)

    lean = run(build_path_solver(16))
    defaults = {k: v for k, v in paths.NLPSOL_OPTIONS.items()
                if k not in ("no_nlp_grad", "calc_lam_p")}
    monkeypatch.setattr(paths, "NLPSOL_OPTIONS", defaults)
    full = run(build_path_solver(16))
    assert lean.success and lean.iterations == full.iterations
    assert np.array_equal(lean.roots, full.roots) and np.array_equal(lean.facings, full.facings)


def test_single_interior_frame():
    c, f = _walk(2, 7)
    r = transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[20.0, 0.1, 0.0])
    assert r.success and r.roots.shape == (3, 3)
    assert r.objective <= linear_path(c, f, edit_0=[0, 0, 0], edit_m=[20.0, 0.1, 0.0]).objective


def test_one_fixed_end_carries_the_key_edit():
    c, f = _walk(15, 8)
    e = np.array([-35.0, 1.0, 2.0])
    before_first = transitional_path(c, f, edit_after=e)
    after_last = transitional_path(c, f, edit_before=e)
    for r in (before_first, after_last):
        assert r.method == "carry" and r.success
        assert r.objective == pytest.approx(0.0, abs=1e-18)
        np.testing.assert_allclose(r.roots, rigid.apply_edit(e, c), atol=1e-12)
        np.testing.assert_allclose(r.edits, np.tile(e, (16, 1)))
    with pytest.raises(ValueError, match="at least one"):
        transitional_path(c, f)


def test_empty_transitional_reports_the_jump():
    c = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    f = np.array([[1.0, 0.0], [1.0, 0.0]])
    r = transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[0.0, 0.3, 0.4])
    assert r.method == "jump" and r.jump_distance == pytest.approx(0.5) and r.jump_deg == 0.0
    r = jump_path(c, f, edit_0=[0, 0, 0], edit_m=[90.0, 0.0, 0.0])
    assert r.jump_distance == pytest.approx(math.sqrt(2.0)) and r.jump_deg == pytest.approx(90.0)
    r = transitional_path(c, f, edit_before=[30.0, 1, 1], edit_after=[30.0, 1, 1])
    assert r.jump_distance == pytest.approx(0.0, abs=1e-12) and r.jump_deg == 0.0


def test_path_metrics_closed_form():
    c, _ = _walk(10, 9)
    drift = c.copy()
    drift[:, 0] += 0.01 * np.arange(11)  # constant velocity change, no acceleration change
    m = path_metrics(c, drift)
    assert m.velocity_rms == pytest.approx(0.01)
    assert m.acceleration_rms == pytest.approx(0.0, abs=1e-15)
    assert path_metrics(c, c).velocity_rms == 0.0


@pytest.mark.parametrize("name, value", [("delta", 1.5), ("lam", -1.0), ("alpha", float("nan")), ("v_k", -0.1), ("max_iter", -1)])
def test_bad_options(name, value):
    with pytest.raises(ValueError, match=name):
        PathOptions(**{name: value})


def test_bad_inputs():
    c, f = _walk(5, 0)
    with pytest.raises(ValueError, match="facings"):
        transitional_path(c, f[:-1], edit_before=[0, 0, 0], edit_after=[0, 0, 0])
    f2 = f.copy()
    f2[3] = 0.0
    with pytest.raises(ValueError, match="frame 3"):
        transitional_path(c, f2, edit_before=[0, 0, 0], edit_after=[0, 0, 0])
    with pytest.raises(ValueError, match="edit_after"):
        transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[0, 0])
    with pytest.raises(ValueError, match="holds segments up to"):
        optimise_path(c, f, root_0=c[0], facing_0=f[0], root_m=c[-1], facing_m=f[-1], solver=build_path_solver(3))


def test_options_from_script_table_and_summary():
    o = PathOptions.from_mapping({"delta": 0.3, "lambda": 2.0, "alpha": 10.0, "v_k": 0.01, "r_k": 0.05})
    assert (o.delta, o.lam, o.alpha, o.v_k, o.r_k) == (0.3, 2.0, 10.0, 0.01, 0.05)
    with pytest.raises(ValueError, match="unknown path option 'detla' \\(did you mean 'delta'\\?\\)"):
        PathOptions.from_mapping({"detla": 0.3})
    c = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    f = np.array([[1.0, 0.0], [1.0, 0.0]])
    s = transitional_path(c, f, edit_before=[0, 0, 0], edit_after=[0.0, 0.3, 0.4]).summary()
    assert s["method"] == "jump" and s["jump"]["distance"] == pytest.approx(0.5) and s["frames"] == 2
