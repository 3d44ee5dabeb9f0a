"""Placement of B, relative placement, and every constraint's reference on analytic shapes."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic_shapes import (
    CONFIGS, CUBE, TAU, a_frames, actor, b_frames, ball, box, identity, moving, problem,
)
from mhvcsp.constraints import (
    Bounds,
    Fidelity,
    Interaction,
    Visibility,
    build_constraints,
)
from mhvcsp.geometry.placement import (
    Pose,
    place_mhv,
    place_points,
    place_vectors,
    relative_placement,
)
from mhvcsp.geometry.rigid import rotation_2d
from mhvcsp.constraints.dictionary import ALL_TYPES, TYPES, interaction_type
from mhvcsp.errors import ScriptError
from mhvcsp.volumes.mhv import MHV
from mhvcsp.tolerances import Tolerances

P = 0.01


# ---------------------------------------------------------------------------------------------
# place_mhv
# ---------------------------------------------------------------------------------------------
def _mhv(frames, pitch=P):
    return MHV.from_frames(frames, pitch=pitch)


def _slow_place(mhv: MHV, pivot, pose: Pose) -> dict:
    """Obvious placement: every target column near the image asks the inverse map."""
    p = mhv.pitch
    cols = {}
    for v, (i, j, k) in enumerate(mhv.ijk.tolist()):
        cols.setdefault((i, j), []).append((k, v))
    th = math.radians(pose.phi)
    c, s = math.cos(th), math.sin(th)
    img = [(c * ((i + 0.5) * p - pivot[0]) - s * ((j + 0.5) * p - pivot[1]) + pose.x,
            s * ((i + 0.5) * p - pivot[0]) + c * ((j + 0.5) * p - pivot[1]) + pose.y)
           for i, j in cols]
    xs, ys = [q[0] for q in img], [q[1] for q in img]
    out = {}
    for ti in range(math.floor(min(xs) / p) - 2, math.floor(max(xs) / p) + 3):
        for tj in range(math.floor(min(ys) / p) - 2, math.floor(max(ys) / p) + 3):
            dx, dy = (ti + 0.5) * p - pose.x, (tj + 0.5) * p - pose.y
            sx = c * dx + s * dy + pivot[0]
            sy = -s * dx + c * dy + pivot[1]
            src = (math.floor(sx / p), math.floor(sy / p))
            for k, v in cols.get(src, []):
                out[(ti, tj, k)] = (int(mhv.t_start[v]), int(mhv.t_end[v]))
    return out


def _as_dict(m: MHV) -> dict:
    return {tuple(v): (int(a), int(b)) for v, a, b in zip(m.ijk.tolist(), m.t_start, m.t_end)}


def test_identity_pose_returns_the_same_voxels():
    m = _mhv(moving(ball((5, -3, 2), 4), (1, 0, 0), 6))
    out = place_mhv(m, pivot=m.root, pose=Pose(m.root[0], m.root[1], 0.0))
    assert np.array_equal(out.ijk, m.ijk)
    assert np.array_equal(out.t_start, m.t_start) and np.array_equal(out.frames, m.frames)
    assert np.allclose(out.facing, m.facing)


@pytest.mark.parametrize("phi, turns", [(90.0, 1), (180.0, 2), (270.0, 3)])
def test_quarter_turns_are_exact_permutations(phi, turns):
    rng = np.random.default_rng(3)
    cols = rng.integers(-6, 7, size=(40, 2))
    frames = [np.array([(i, j, k) for (i, j) in cols for k in range(h)])
              for h in (2, 3)]
    m = _mhv(frames)
    pivot = np.array([(0 + 0.5) * P, (0 + 0.5) * P, 0.3])     # a voxel centre
    out = place_mhv(m, pivot=pivot, pose=Pose(pivot[0] + 4 * P, pivot[1] - 7 * P, phi))
    rot = np.rint(rotation_2d(phi)).astype(int)
    expect = {}
    for (i, j, k), (ts, te) in _as_dict(m).items():
        ti, tj = rot @ np.array([i, j])
        expect[(int(ti) + 4, int(tj) - 7, k)] = (ts, te)
    assert _as_dict(out) == expect
    assert len(out) == len(m)


@settings(max_examples=15, deadline=None)
@given(phi=st.floats(0, 359.9), k=st.integers(-5, 5), l=st.integers(-5, 5),
       x=st.floats(-0.3, 0.3), y=st.floats(-0.3, 0.3))
def test_translation_by_whole_voxels_is_an_integer_shift(phi, k, l, x, y):
    m = _mhv(moving(ball((3, 1, 0), 3), (1, 1, 0), 3))
    a = place_mhv(m, pivot=m.root, pose=Pose(x, y, phi))
    b = place_mhv(m, pivot=m.root, pose=Pose(x + k * P, y + l * P, phi))
    assert np.array_equal(b.ijk, a.ijk + np.array([k, l, 0], dtype=np.int32))
    assert np.array_equal(b.frames, a.frames)


@settings(max_examples=20, deadline=None)
@given(phi=st.floats(0, 360, exclude_max=True), x=st.floats(-0.2, 0.2), y=st.floats(-0.2, 0.2),
       seed=st.integers(0, 2 ** 16))
def test_place_mhv_matches_slow_inverse_sampling(phi, x, y, seed):
    rng = np.random.default_rng(seed)
    frames = [rng.integers(-5, 6, size=(30, 3)) for _ in range(3)]
    m = _mhv(frames)
    pivot = m.root + np.array([math.sqrt(2), math.sqrt(3), 0.0]) * 1e-7   # no exact ties
    assert _as_dict(place_mhv(m, pivot=pivot, pose=Pose(x, y, phi))) == \
        _slow_place(m, pivot, Pose(x, y, phi))


def test_rotated_solid_has_no_holes():
    m = _mhv([box((0, 0, 0), (30, 20, 5))])
    out = place_mhv(m, pivot=m.root, pose=Pose(0.1, 0.2, 37.0))
    assert abs(len(out) - len(m)) / len(m) < 0.03
    # every column of the placed solid is full height, and the footprint has no gaps
    ij, counts = np.unique(out.ijk[:, :2], axis=0, return_counts=True)
    assert np.all(counts == 5)
    inner = place_mhv(_mhv([box((2, 2, 0), (28, 18, 1))]), pivot=m.root,
                      pose=Pose(0.1, 0.2, 37.0))
    have = {tuple(v) for v in ij.tolist()}
    assert all(tuple(v) in have for v in inner.ijk[:, :2].tolist())
    lo, hi = inner.ijk[:, :2].min(0), inner.ijk[:, :2].max(0)
    centre = (lo + hi) // 2
    assert tuple(centre) in have


def test_place_points_and_vectors():
    pose = Pose(1.0, 2.0, 90.0)
    q = place_points(np.array([[1.5, 0.0, 0.7]]), pivot=np.array([1.0, 0.0, 0.2]), pose=pose)
    assert np.allclose(q, [[1.0, 2.5, 0.7]])
    assert np.allclose(place_vectors(np.array([1.0, 0.0, 0.3]), pose=pose), [0.0, 1.0, 0.3])
    assert Pose(0, 0, -90).phi == 270.0 and Pose(0, 0, 360).phi == 0.0


# ---------------------------------------------------------------------------------------------
# relative placement
# ---------------------------------------------------------------------------------------------
def test_relative_placement_hand_computed():
    L, ta, tb = relative_placement([0, 0, 1], [1, 0], [1.0, 1.0, 1], [0, -1])
    assert np.isclose(L, math.sqrt(2)) and np.isclose(ta, 45.0) and np.isclose(tb, -45.0)
    L, ta, tb = relative_placement([0, 0], [0, 1], [2.0, 0.0], [0, 1])
    assert np.isclose(L, 2) and np.isclose(ta, -90.0) and np.isclose(tb, 90.0)
    L, ta, tb = relative_placement([0, 0], [1, 0], [-3.0, 0.0], [-1, 0])
    assert ta == 180.0 and tb == 180.0           # (-180, 180]
    L, ta, tb = relative_placement([0, 0], [1, 0], np.array([[1, 0], [0, 2]]),
                                   np.array([[-1, 0], [1, 0]]))
    assert np.allclose(L, [1, 2]) and np.allclose(ta, [0, 90]) and np.allclose(tb, [0, -90])


def test_keyproblem_relative_rotates_b_facing():
    A = actor("A", {"body": [box((0, 0, 0), (3, 3, 3))]}, pitch=P, gaze=(1, 0, 0))
    B = actor("B", {"body": [box((50, 50, 0), (53, 53, 3))]}, pitch=P, gaze=(1, 0, 0))
    pr = problem(A, B, [])
    ca = A.root
    L, ta, tb = pr.relative(Pose(ca[0] + 1.0, ca[1], 180.0))
    assert np.isclose(L, 1.0) and np.isclose(ta, 0.0) and np.isclose(tb, 0.0)
    L, ta, tb = pr.relative(Pose(ca[0], ca[1] - 0.5, 0.0))
    assert np.isclose(L, 0.5) and np.isclose(ta, -90.0) and np.isclose(tb, 90.0)


def test_keyproblem_validates_steps_and_grid():
    A = actor("A", {"body": [CUBE]}, pitch=P)
    with pytest.raises(ScriptError, match="divide 360"):
        problem(A, A, [], step_deg=7.0)
    with pytest.raises(ScriptError, match="step_xy"):
        problem(A, A, [], step_xy=0.0)
    pr = problem(A, A, [], step_deg=3.0)
    assert pr.n_rotations == 120
    g = pr.grid_pose(2, -1, 5)
    assert np.isclose(g.x, A.root[0] + 2 * P) and np.isclose(g.phi, 15.0)


# ---------------------------------------------------------------------------------------------
# interaction types on the label configurations of analytic_shapes
# ---------------------------------------------------------------------------------------------
def _side_ok(label: str, config: str) -> bool:
    return {"start": config in ("start", "static"), "end": config in ("end", "static"),
            "lateral": True}[label]


def _expected(t, ca: str, cb: str) -> bool:
    if t.mode is None:
        return _side_ok(t.a.value, ca) and _side_ok(t.b.value, cb)
    # contact voxels of each configuration: frames at which they are occupied
    occ = {"start": {0, 1, 2}, "end": {7, 8, 9}, "lateral": {4, 5}, "static": set(range(TAU))}
    occ_a = {"start": {0}, "end": {9}, "lateral": {4, 5}, "static": set(range(TAU))}[ca]
    if t.mode == "always":
        return occ_a == occ[cb] == set(range(TAU))
    if t.mode == "sometimes":
        return bool(occ_a & occ[cb])
    # never: A's earliest contact frame after B's latest
    first_a = {"start": 0, "end": 9, "lateral": 4, "static": 0}[ca]
    last_b = {"start": 2, "end": 9, "lateral": 5, "static": TAU - 1}[cb]
    return first_a > last_b


CASES = [(t, ca, cb) for t in ALL_TYPES for ca in CONFIGS for cb in CONFIGS]


@pytest.fixture(scope="module")
def config_problems():
    out = {}
    for ca, cb in itertools.product(CONFIGS, CONFIGS):
        A = actor("A", {"body": a_frames(ca)}, pitch=P)
        B = actor("B", {"body": b_frames(cb)}, pitch=P)
        out[ca, cb] = problem(A, B, [])
    return out


def test_every_type_holds_exactly_on_its_label_configurations(config_problems):
    seen = {t.label: [0, 0] for t in ALL_TYPES}
    for t, ca, cb in CASES:
        pr = config_problems[ca, cb]
        c = Interaction(t)
        got = c.holds(pr, identity(pr))
        assert got == _expected(t, ca, cb), (t.label, ca, cb, c.explain(pr, identity(pr)))
        seen[t.label][got] += 1
    # every type has configurations that satisfy it and that violate it
    assert all(fails and holds for fails, holds in seen.values()), seen


def test_explain_names_the_failing_condition(config_problems):
    pr = config_problems["end", "start"]
    pose = identity(pr)
    assert Interaction(TYPES["end&start"]).holds(pr, pose)
    msg = Interaction(TYPES["end&end"]).explain(pr, pose)
    assert "end&end" in msg and "t_end^B = 0 < T_end - e_t = 9" in msg
    assert "t_end^A" not in msg.split(":")[-1]
    msg = Interaction(interaction_type("lateral&lateral", "sometimes")).explain(pr, pose)
    assert "never occupied in both" in msg
    pr = config_problems["static", "end"]
    msg = Interaction(interaction_type("lateral&lateral", "always")).explain(pr, identity(pr))
    assert "at frame 0 (and 6 more)" in msg
    pr = config_problems["end", "end"]
    msg = Interaction(interaction_type("lateral&lateral", "never")).explain(pr, identity(pr))
    assert "t_start^A > t_end^B - e_t" in msg and "is not > t_end^B - e_t = 9" in msg


def test_contact_labels_for_the_report(config_problems):
    from mhvcsp.volumes.surface import Label
    pr = config_problems["end", "start"]
    assert Interaction(TYPES["end&start"]).contact_labels(pr, identity(pr)) == \
        {(Label.END, Label.START): 9}
    pr = config_problems["lateral", "static"]
    got = Interaction(TYPES["lateral&end"]).contact_labels(pr, identity(pr))
    assert set(got) == {(Label.LATERAL, Label.START), (Label.LATERAL, Label.END)}


def test_no_contact_fails_every_type(config_problems):
    pr = config_problems["static", "static"]
    c = pr.B.root
    far = Pose(c[0] + 0.05, c[1], 0.0)                        # 5 voxels away
    for t in ALL_TYPES:
        assert not Interaction(t).holds(pr, far)
        assert "no contact" in Interaction(t).explain(pr, far)
    # a larger contact tolerance reaches it
    near = Pose(c[0] + 0.02, c[1], 0.0)
    assert not Interaction(TYPES["end&end"]).holds(pr, near)
    assert Interaction(TYPES["end&end"], tol=Tolerances(contact=0.03)).holds(pr, near)


def test_time_tolerance_relaxes_the_end():
    # B's contact voxels are occupied at frames 6..8 (not the last frame 9)
    A = actor("A", {"body": a_frames("end")}, pitch=P)
    B = actor("B", {"body": moving(CUBE, (0, 1, 0), TAU, start=(12, -9, -1))[:9]
                    + [CUBE + [12, 1, -1]]}, pitch=P)
    pr = problem(A, B, [])
    pose = identity(pr)
    assert not Interaction(TYPES["end&end"]).holds(pr, pose)
    assert not Interaction(TYPES["end&end"], tol=Tolerances(frames=0)).holds(pr, pose)
    assert Interaction(TYPES["end&end"], tol=Tolerances(frames=1)).holds(pr, pose)


def test_parts_select_interest_volumes():
    # A's sword meets B's body at the end; A's body is far from everything
    sword = a_frames("end")
    body_a = moving(CUBE, (0, 0, 0), TAU, start=(-40, -1, -1))
    A = actor("A", {"body": body_a, "sword": sword}, pitch=P)
    B = actor("B", {"body": b_frames("start")}, pitch=P)
    pr = problem(A, B, [])
    pose = identity(pr)
    assert Interaction(TYPES["end&start"], parts=("sword", "body")).holds(pr, pose)
    assert not Interaction(TYPES["end&start"], parts=("body", "body")).holds(pr, pose)
    assert Interaction(TYPES["end&start"]).holds(pr, pose)          # whole actors
    with pytest.raises(KeyError, match="no part 'shield'"):
        Interaction(TYPES["end&start"], parts=("shield", None)).holds(pr, pose)


# ---------------------------------------------------------------------------------------------
# fidelity
# ---------------------------------------------------------------------------------------------
def test_fidelity_crossing_at_different_frames_passes_same_frame_fails():
    tau = 10
    a = moving(CUBE, (2, 0, 0), tau, start=(-10, 0, 0))        # crosses x = 0..2 at t = 4, 5
    b_late = [CUBE + [0, 40, 0]] * 7 + moving(CUBE, (0, 0, 0), 3)   # arrives at t = 7
    b_same = [CUBE + [0, 40, 0]] * 4 + moving(CUBE, (0, 0, 0), 6)   # there from t = 4
    A = actor("A", {"body": a}, pitch=P)
    for frames, ok in ((b_late, True), (b_same, False)):
        B = actor("B", {"body": frames}, pitch=P)
        pr = problem(A, B, [])
        f = Fidelity()
        assert f.holds(pr, identity(pr)) is ok
        if not ok:
            assert "at frame 4" in f.explain(pr, identity(pr))
    # the union of voxels overlaps in both cases, so a plain MHV test would fail both
    assert set(map(tuple, A.whole.ijk.tolist())) & set(map(tuple, (CUBE).tolist()))


def test_fidelity_pairs_of_parts():
    A = actor("A", {"body": [CUBE] * 3, "sword": [CUBE + [3, 0, 0]] * 3}, pitch=P)
    B = actor("B", {"body": [CUBE + [20, 0, 0]] * 3, "sword": [CUBE + [3, 0, 0]] * 3}, pitch=P)
    pr = problem(A, B, [])
    pose = identity(pr)
    assert Fidelity((("body", "body"), ("sword", "body"), ("body", "sword"))).holds(pr, pose)
    assert not Fidelity((("sword", "sword"),)).holds(pr, pose)


# ---------------------------------------------------------------------------------------------
# visibility
# ---------------------------------------------------------------------------------------------
PV = 0.02


def _viewers(shield: bool):
    """A at the origin looking +x, B's head 2 m away looking -x (identity pose)."""
    head_a = box((-5, -5, 75), (5, 5, 85))                      # eye at (0, 0, 1.6) inside
    parts_a = {"body": [head_a]}
    if shield:   # one voxel thick wall 0.5 m in front of A's eye, part of A
        parts_a["shield"] = [box((25, -15, 65), (26, 15, 95))]
    A = actor("A", parts_a, pitch=PV, eye=(0.0, 0.0, 1.6), gaze=(1, 0, 0))
    B = actor("B", {"body": [box((95, -5, 75), (105, 5, 85))]}, pitch=PV,
              eye=(2.0, 0.0, 1.6), gaze=(-1, 0, 0))
    return A, B


def test_visibility_in_front_passes_behind_fails():
    A, B = _viewers(shield=False)
    v = Visibility(half_angle=20.0)
    pr = problem(A, B, [v])
    assert v.holds(pr, identity(pr)) and v.holds_rays(pr, identity(pr))
    behind = Pose(-2.0, 0.0, 180.0)          # B behind A, still looking at A's back
    assert not v.holds(pr, behind) and not v.holds_rays(pr, behind)
    assert "B is outside A's cone" in v.explain(pr, behind)
    turned = Pose(B.root[0], B.root[1], 180.0)    # B in front but looking away
    assert not v.holds(pr, turned) and not v.holds_rays(pr, turned)
    assert "A is outside B's cone" in v.explain(pr, turned)
    short = Visibility(half_angle=20.0, max_range=1.5)
    assert not short.holds(pr, identity(pr)) and not short.holds_rays(pr, identity(pr))


def test_visibility_occlusion_by_own_volume():
    A, B = _viewers(shield=True)
    plain, occl = Visibility(half_angle=10.0), Visibility(half_angle=10.0, occlusion=True)
    pr = problem(A, B, [plain])
    pose = identity(pr)
    assert plain.holds(pr, pose) and plain.holds_rays(pr, pose)
    assert not occl.holds(pr, pose) and not occl.holds_rays(pr, pose)
    assert "hidden" in occl.explain(pr, pose)
    # the own head around the eye never occludes (clearance); without the shield B is seen
    A2, _ = _viewers(shield=False)
    pr2 = problem(A2, B, [occl])
    assert occl.holds(pr2, identity(pr2)) and occl.holds_rays(pr2, identity(pr2))
    # with no clearance the own head hides everything
    blind = Visibility(half_angle=10.0, occlusion=True, clearance=0.0)
    assert not blind.holds(pr2, identity(pr2)) and not blind.holds_rays(pr2, identity(pr2))


def test_visibility_frames_average_the_gaze():
    A, B = _viewers(shield=False)
    gaze = np.tile([0.0, 1.0, 0.0], (4, 1))
    gaze[2:] = [1.0, 0.0, 0.0]
    A = type(A)(name="A", parts={"body": MHV.from_frames([A.parts["body"].ijk] * 4, pitch=PV)},
                eye=np.tile([0.0, 0.0, 1.6], (4, 1)), gaze=gaze)
    B = type(B)(name="B", parts={"body": MHV.from_frames([B.parts["body"].ijk] * 4, pitch=PV)},
                eye=np.tile([2.0, 0.0, 1.6], (4, 1)), gaze=np.tile([-1.0, 0, 0], (4, 1)))
    pr = problem(A, B, [])
    assert Visibility(half_angle=10.0, frames=(2, 4)).holds(pr, identity(pr))
    assert not Visibility(half_angle=10.0, frames=(0, 2)).holds(pr, identity(pr))
    assert not Visibility(half_angle=10.0).holds(pr, identity(pr))      # mean gaze at 45 deg
    assert Visibility(half_angle=50.0).holds(pr, identity(pr))
    with pytest.raises(ScriptError, match="beyond"):
        Visibility(frames=(0, 9)).holds(pr, identity(pr))


# ---------------------------------------------------------------------------------------------
# bounds, build_constraints, check
# ---------------------------------------------------------------------------------------------
def test_bounds_and_check_order():
    A = actor("A", {"body": [CUBE]}, pitch=P, gaze=(1, 0, 0))
    B = actor("B", {"body": [CUBE + [100, 0, 0]]}, pitch=P, gaze=(-1, 0, 0))
    b = Bounds(L=(0.5, 2.0), theta_A=(-30.0, 30.0))
    pr = problem(A, B, [b, Fidelity()])
    ca = A.root
    assert pr.check(Pose(ca[0] + 1.0, ca[1], 0.0)) == (True, None)
    assert pr.check(Pose(ca[0] + 3.0, ca[1], 0.0)) == (False, "bounds")
    assert "L = 3" in b.explain(pr, Pose(ca[0] + 3.0, ca[1], 0.0))
    assert pr.check(Pose(ca[0], ca[1] + 1.0, 0.0)) == (False, "bounds")   # theta_A = 90
    assert pr.check(Pose(ca[0] + 0.5, ca[1], 0.0)) == (True, None)
    pr2 = problem(A, B, [Fidelity(), b])
    assert pr2.check(Pose(ca[0], ca[1], 0.0)) == (False, "fidelity")
    assert b.mask(np.array([0.4, 1.0]), np.array([0.0, 0.0]), np.array([0, 0])).tolist() == \
        [False, True]
    with pytest.raises(ScriptError, match="no wrap-around"):
        Bounds(theta_A=(170.0, 190.0))
    with pytest.raises(ScriptError, match="low <= high"):
        Bounds(L=(2.0, 1.0))


def test_build_constraints_maps_script_keys():
    cs = build_constraints(type="lateral&lateral", mode="never", parts=["sword", "sword"],
                           forbid=[["body", "body"], ["sword", "body"]],
                           visibility={"half_angle": 25.0}, tolerance={"frames": 1, "contact": 0.02},
                           bounds={"L": [0.3, 2.0]})
    assert [c.name for c in cs] == ["interaction", "fidelity", "visibility", "bounds"]
    assert cs[0].type == interaction_type("lateral&lateral", "never")
    assert cs[0].parts == ("sword", "sword") and cs[0].tol == Tolerances(1, 0.02)
    assert cs[1].pairs == (("body", "body"), ("sword", "body"))
    assert cs[2].half_angle == 25.0 and cs[3].L == (0.3, 2.0)
    assert [c.name for c in build_constraints(type="end&end")] == ["interaction", "fidelity"]
    assert build_constraints(type="end&end", mode="never")[0].type.mode is None   # FORMATS.md
    with pytest.raises(ScriptError, match="needs mode"):
        build_constraints(type="lateral&lateral")
    assert [c.name for c in build_constraints(type="end&end", forbid=[])] == ["interaction"]
    for c in cs:
        assert c.describe() and c.advice()
    with pytest.raises(ScriptError, match="unknown keys"):
        build_constraints(type="end&end", visibility={"halfangle": 3})
    with pytest.raises(ScriptError, match="did you mean"):
        build_constraints(type="end&ned")
