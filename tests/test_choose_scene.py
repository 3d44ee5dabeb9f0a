"""The choice over a graph of key segments between actors (mhvcsp.choice.scene, issue 18).

Every scene here has a known answer: each actor X stands in the scene by one true rigid edit
T_X of its capture coordinates, so the true pose of a key's second actor q in its first p's
capture is T_p^-1 T_q. Each key's group is the box of grid poses around that truth (5 x 5
translations, 3 rotations), so the margin rule takes the grid pose nearest the truth and every
actor's edit must come out as T_anchor^-1 T_X to within a grid step.
"""
from __future__ import annotations

import numpy as np
import pytest

from mhvcsp.choice import choose_solutions
from mhvcsp.choice.scene import CycleError, CycleWarning, SceneKey, choose_scene
from mhvcsp.geometry.rigid import (
    apply_edit, compose_edits, edit_from_pose, invert_edit, wrap_deg, wrap_deg360,
)

STEP, STEP_DEG = 0.02, 5.0
TRUTH = {"A": np.array([0.0, 0.0, 0.0]), "B": np.array([40.0, 1.3, -0.4]),
         "C": np.array([-95.0, 0.2, 1.1]), "D": np.array([170.0, -0.7, 0.9])}


def _roots(rng, actors, n_keys):
    return {(a, i): np.r_[rng.uniform(-2, 2, 2), 0.9] for a in actors for i in range(n_keys)}


def _truth_pose(p, q, root_q, truth):
    rel = compose_edits(invert_edit(truth[p]), truth[q])
    xy = apply_edit(rel, root_q[:2])
    return np.r_[xy, wrap_deg360(rel[0])]


def _box_group(pose, root_p, *, half=2, shift=(0.0, 0.0)):
    """Grid poses around `pose` (+ `shift` metres): the grid is C^p + (i, j) STEP."""
    i0 = np.round((pose[0] + shift[0] - root_p[0]) / STEP)
    j0 = np.round((pose[1] + shift[1] - root_p[1]) / STEP)
    k0 = np.round(pose[2] / STEP_DEG)
    d = np.arange(-half, half + 1)
    ii, jj, kk = np.meshgrid(i0 + d, j0 + d, k0 + np.arange(-1, 2), indexing="ij")
    return np.column_stack([root_p[0] + ii.ravel() * STEP, root_p[1] + jj.ravel() * STEP,
                            wrap_deg360(kk.ravel() * STEP_DEG)])


def _scene(pairs, *, seed=0, truth=TRUTH, wrong=None):
    """SceneKeys for `pairs` [(p, q), ...] in time order; `wrong`: key index whose group is
    built around the truth shifted by 0.3 m (an inconsistent capture)."""
    rng = np.random.default_rng(seed)
    actors = sorted({a for pq in pairs for a in pq})
    roots = _roots(rng, actors, len(pairs))
    keys = []
    for i, (p, q) in enumerate(pairs):
        rp, rq = roots[(p, i)], roots[(q, i)]
        pose = _truth_pose(p, q, rq, truth)
        group = _box_group(pose, rp, shift=(0.3, 0.0) if i == wrong else (0.0, 0.0))
        f = rng.normal(size=(2, 2))
        keys.append(SceneKey(name=f"{p}{q}{i}", between=(p, q), group=group, roots=(rp, rq),
                             facings=(f[0], f[1]), time=10.0 * i))
    return keys, actors


def _expect_truth(choice, keys, anchor="A", truth=TRUTH):
    for i, k in enumerate(keys):
        for a in k.between:
            want = compose_edits(invert_edit(truth[anchor]), truth[a])
            got = choice.edit(a, i)
            root = np.asarray(k.roots[k.between.index(a)])[:2]
            # the edited root within ~one grid step (rotation step at 2 m included)
            assert np.hypot(*(apply_edit(got, root) - apply_edit(want, root))) < 2.5 * STEP, (a, i)
            assert abs(wrap_deg(got[0] - want[0])) <= STEP_DEG / 2 + 1e-9, (a, i)


def test_two_actors_is_the_two_actor_choice_bit_for_bit():
    keys, actors = _scene([("A", "B")] * 4, seed=3)
    # make the truth drift a little per key: a real chain, not a constant edit
    sc = choose_scene(keys, actors, step_xy=STEP, step_deg=STEP_DEG)
    c = choose_solutions([k.group for k in keys], np.stack([k.roots[0] for k in keys]),
                         np.stack([k.roots[1] for k in keys]),
                         np.stack([k.facings[0] for k in keys]),
                         np.stack([k.facings[1] for k in keys]), objective="relative",
                         step_xy=STEP, step_deg=STEP_DEG)
    assert np.array_equal(sc.indices, c.indices)
    assert all(np.array_equal(sc.edit("B", i), c.edits_B[i]) for i in range(4))
    assert all(np.array_equal(sc.edit("A", i), np.zeros(3)) for i in range(4))
    assert sc.cost == c.cost and sc.parent == {"A": None, "B": "A"} and sc.on_grid["B"]
    assert sc.cycles == []
    _expect_truth(sc, keys)


def test_a_tree_places_every_actor_by_its_own_chain():
    # A meets B, C meets A twice, D meets C (placed through C, a placed parent)
    pairs = [("A", "B"), ("A", "C"), ("C", "D"), ("A", "C"), ("D", "C")]
    keys, actors = _scene(pairs, seed=1)
    sc = choose_scene(keys, actors, step_xy=STEP, step_deg=STEP_DEG)
    assert sc.parent == {"A": None, "B": "A", "C": "A", "D": "C"}
    assert sc.placing == {"B": (0,), "C": (1, 3), "D": (2, 4)}
    assert sc.on_grid == {"B": True, "C": True, "D": False}   # D: mixed order, moving parent
    assert sc.cycles == [] and np.all(sc.indices >= 0)
    _expect_truth(sc, keys)
    # every key's pair stands exactly as the chosen solution of its group
    for i, k in enumerate(keys):
        p, q = k.between
        rel = compose_edits(invert_edit(sc.edit(p, i)), sc.edit(q, i))
        pose = sc.poses[i]
        assert np.allclose(apply_edit(rel, np.asarray(k.roots[1])[:2]), pose[:2], atol=1e-9)
        assert abs(wrap_deg(rel[0] - pose[2])) < 1e-9


def test_the_anchor_may_be_any_actor():
    keys, actors = _scene([("A", "B"), ("B", "C"), ("A", "C")], seed=2)
    sc = choose_scene(keys, actors, anchor="C", step_xy=STEP, step_deg=STEP_DEG)
    assert sc.anchor == "C" and sc.parent["C"] is None
    assert np.array_equal(sc.edit("C", 1), np.zeros(3))
    _expect_truth(sc, keys, anchor="C")


def test_a_consistent_cycle_is_accepted():
    # C meets A and B, and B meets A: the pose of C relative to B agrees with the composition
    keys, actors = _scene([("A", "B"), ("A", "C"), ("B", "C")], seed=4)
    sc = choose_scene(keys, actors, step_xy=STEP, step_deg=STEP_DEG)
    assert sc.parent == {"A": None, "B": "A", "C": "A"}
    (cyc,) = sc.cycles
    assert cyc["name"] == "BC2" and cyc["cycle"] == ["B", "A", "C", "B"] and cyc["consistent"]
    assert cyc["distance_steps"] <= 1.0 and sc.indices[2] == cyc["row"]
    _expect_truth(sc, keys)


def test_an_inconsistent_cycle_is_an_error_naming_it():
    keys, actors = _scene([("A", "B"), ("A", "C"), ("B", "C")], seed=4, wrong=2)
    with pytest.raises(CycleError, match=r"key segment 'BC2' closes the cycle B-A-C-B, and the "
                                         r"keys disagree: composed through B-A-C, C stands "
                                         r"0\.\d+ m and [\d.]+ degrees \([\d.]+ grid steps\) "
                                         r"from the nearest of the 75 solutions of 'BC2'"):
        choose_scene(keys, actors, step_xy=STEP, step_deg=STEP_DEG)
    with pytest.warns(CycleWarning, match="'BC2' takes its nearest solution"):
        sc = choose_scene(keys, actors, step_xy=STEP, step_deg=STEP_DEG, cycles="warn")
    (cyc,) = sc.cycles
    # C's chain holds BC too, so its A-C pose leans towards B-C's group: the gap that is left
    # is well over a grid step but under the 0.3 m slip
    assert not cyc["consistent"] and 3 * STEP < cyc["distance_m"] < 0.3
    # the key's pair stands as its (nearest) solution: C jumps, B keeps its edit
    i = 2
    rel = compose_edits(invert_edit(sc.edit("B", i)), sc.edit("C", i))
    assert np.allclose(apply_edit(rel, keys[i].roots[1][:2]), sc.poses[i][:2], atol=1e-9)


def test_bad_scenes():
    keys, actors = _scene([("A", "B"), ("A", "C")])
    with pytest.raises(ValueError, match="actor D is not connected to the anchor A"):
        choose_scene(keys, actors + ["D"])
    with pytest.raises(ValueError, match="anchor 'E' is not one of"):
        choose_scene(keys, actors, anchor="E")
    empty = SceneKey("e", ("A", "C"), np.zeros((0, 3)), keys[1].roots, keys[1].facings, 20.0)
    with pytest.raises(ValueError, match="key segment 'e' \\(A-C\\): key\\[2\\] has an empty"):
        choose_scene(keys + [empty], actors)
    with pytest.raises(ValueError, match="must be between two different actors"):
        choose_scene([SceneKey("x", ("A", "A"), keys[0].group, keys[0].roots, keys[0].facings,
                               0.0)], ["A", "B"])


def _wide_scene(pairs, *, seed, wide, shift, half):
    """`_scene` with the groups of keys `wide` the box of `half` around the truth shifted by
    `shift` metres in x (the truth inside, off its centre: the margin rule leaves it)."""
    rng = np.random.default_rng(seed)
    roots = _roots(rng, sorted({a for pq in pairs for a in pq}), len(pairs))
    keys = []
    for i, (p, q) in enumerate(pairs):
        rp, rq = roots[(p, i)], roots[(q, i)]
        group = _box_group(_truth_pose(p, q, rq, TRUTH), rp, half=half if i in wide else 2,
                           shift=(shift, 0.0) if i in wide else (0.0, 0.0))
        f = rng.normal(size=(2, 2))
        keys.append(SceneKey(name=f"{p}{q}{i}", between=(p, q), group=group, roots=(rp, rq),
                             facings=(f[0], f[1]), time=10.0 * i))
    return keys


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_cycle_narrows_the_placing_key_an_actor_of_several_carries_to_it(seed):
    # B is placed by two keys whose groups lean 8 steps off the truth; the cycle key B-C comes
    # after both, so B carries its edit at AB1 to it: AB1's rows are narrowed to those that can
    # close the cycle (before, B took the lean and the cycle failed by ~3 grid steps)
    keys = _wide_scene([("A", "B"), ("A", "B"), ("A", "C"), ("A", "C"), ("B", "C")],
                       seed=seed, wide=(0, 1), shift=0.16, half=9)
    sc = choose_scene(keys, ("A", "B", "C"), step_xy=STEP, step_deg=STEP_DEG)
    assert sc.placing == {"B": (0, 1), "C": (2, 3)}
    (cyc,) = sc.cycles
    assert cyc["consistent"] and cyc["distance_steps"] <= 1.0
    nb, nc = cyc["narrowed"]["B"], cyc["narrowed"]["C"]
    assert nb["key"] == 1 and nb["joint"] and 0 < nb["closing"] < nb["rows"]
    assert nc["key"] == 3 and not nc["joint"] and nc["closing"] >= 1


def test_a_cycle_key_between_two_placing_keys_does_not_narrow_them():
    # B-C lies between B's placing keys AB0 and AB3: B's edit there is interpolated from two
    # rows, so no row of one key decides it; only C (placed by AC1 alone, B placed) is narrowed
    keys = _wide_scene([("A", "B"), ("A", "C"), ("B", "C"), ("A", "B")], seed=5, wide=(),
                       shift=0.0, half=2)
    sc = choose_scene(keys, ("A", "B", "C"), step_xy=STEP, step_deg=STEP_DEG)
    assert sc.placing == {"B": (0, 3), "C": (1,)}
    (cyc,) = sc.cycles
    assert cyc["consistent"] and set(cyc["narrowed"]) == {"C"}
    assert cyc["narrowed"]["C"]["key"] == 1
    _expect_truth(sc, keys)


JOINT_DEG = 1.0   # a fine rotation step: the rotation classes around a cluster stay near it


def _cluster_group(poses, root_p, halves):
    """The union of grid boxes (half sizes ``(xy, rotation)`` in steps, rotation in
    `JOINT_DEG`) around `poses`."""
    out = []
    for pose, (half, half_rot) in zip(poses, halves):
        i0 = np.round((pose[0] - root_p[0]) / STEP)
        j0 = np.round((pose[1] - root_p[1]) / STEP)
        k0 = np.round(pose[2] / JOINT_DEG)
        d, dk = np.arange(-half, half + 1), np.arange(-half_rot, half_rot + 1)
        ii, jj, kk = np.meshgrid(i0 + d, j0 + d, k0 + dk, indexing="ij")
        out.append(np.column_stack([root_p[0] + ii.ravel() * STEP, root_p[1] + jj.ravel() * STEP,
                                    wrap_deg360(kk.ravel() * JOINT_DEG)]))
    return np.unique(np.concatenate(out), axis=0)


def _moved(truth, actor, shift):
    """`truth` with `actor`'s edit translated by `shift` metres in the scene."""
    out = dict(truth)
    out[actor] = truth[actor] + np.r_[0.0, shift]
    return out


def _joint_scene(seed):
    """B placed by two A-B keys, C by one A-C key, and two B-C keys closing cycles between
    them (B carries its second key's edit to both, C its A-C key's). Every group also holds a
    second, "decoy" placement: B moved by -s (deeper in the A-B groups, so the margin rule
    prefers it), C moved by e (in the A-C group); the first B-C key agrees with (B - s, C + e),
    the second with (B - s, C). Key by key some row of C closes each cycle with B - s, but no
    one row closes both: only the truth closes them jointly. The roots lie near their capture
    origins, so that a rotation step moves no root by more than a fraction of a grid step."""
    rng = np.random.default_rng(seed)
    s, e = np.array([0.30, -0.05]), np.array([0.05, 0.30])   # |s|, |e|, |s + e| >= 0.3 m
    pairs = [("A", "B"), ("A", "B"), ("B", "C"), ("B", "C"), ("A", "C")]
    roots = {(a, i): np.r_[rng.uniform(-0.3, 0.3, 2), 0.9] for a in "ABC" for i in range(5)}
    decoy_b = _moved(TRUTH, "B", -s)
    variants = [[(TRUTH, (2, 1)), (decoy_b, (4, 2))], [(TRUTH, (2, 1)), (decoy_b, (4, 2))],
                [(TRUTH, (2, 1)), (_moved(decoy_b, "C", e), (2, 1))],
                [(TRUTH, (2, 1)), (decoy_b, (2, 1))],
                [(TRUTH, (2, 1)), (_moved(TRUTH, "C", e), (2, 1))]]
    keys = []
    for i, ((p, q), var) in enumerate(zip(pairs, variants)):
        rp, rq = roots[(p, i)], roots[(q, i)]
        group = _cluster_group([_truth_pose(p, q, rq, t) for t, _ in var], rp,
                               [h for _, h in var])
        f = rng.normal(size=(2, 2))
        keys.append(SceneKey(name=f"{p}{q}{i}", between=(p, q), group=group, roots=(rp, rq),
                             facings=(f[0], f[1]), time=10.0 * i))
    return keys, s


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_row_closes_every_cycle_key_it_carries_to(seed):
    from mhvcsp.choice.cycle import GroupIndex, Link, closable, closable_jointly

    keys, s = _joint_scene(seed)
    sc = choose_scene(keys, ("A", "B", "C"), step_xy=STEP, step_deg=JOINT_DEG)
    assert sc.placing == {"B": (0, 1), "C": (4,)}
    assert [c["name"] for c in sc.cycles] == ["BC2", "BC3"]
    assert all(c["consistent"] and c["distance_steps"] <= 1.0 for c in sc.cycles), sc.cycles
    nb = sc.cycles[0]["narrowed"]["B"]
    assert nb["key"] == 1 and nb["joint"] and nb["together"] == ["BC2", "BC3"]
    assert nb["verified"] >= 1 and not nb["gave_up"]   # the chosen row, checked exactly
    _expect_truth(sc, keys)
    # the decoy is what a choice closing each key on its own would take: B - s closes BC2 and
    # BC3 each with some row of C's A-C key, but no one row closes both
    b_rows = edit_from_pose(*keys[1].group.T, np.asarray(keys[1].roots[1]))
    c_rows = invert_edit(edit_from_pose(*keys[4].group.T, np.asarray(keys[4].roots[1])))
    decoy = np.hypot(*(apply_edit(b_rows, keys[1].roots[1][:2])
                       - apply_edit(TRUTH["B"] + np.r_[0.0, -s], keys[1].roots[1][:2])).T) < 1e-6
    decoy &= np.abs(wrap_deg(b_rows[:, 0] - TRUTH["B"][0])) < 1e-6
    opts = {"step_xy": STEP, "step_deg": JOINT_DEG}
    for i in (2, 3):
        assert closable(b_rows[decoy], c_rows, keys[i].roots[1], keys[i].group, **opts).all()
    links = [Link(keys[i].roots[1][:2], GroupIndex(keys[i].group), True) for i in (2, 3)]
    assert not closable_jointly(b_rows[decoy], c_rows, links, cell=STEP / 2, **opts).any()


def _fake_check(closing, n_rows):
    """A joint cycle check (`_narrow_to_cycles`' form) whose exact test is `closing` (n_rows,)
    bool, counting the rows it is asked about."""
    asked = []

    def closes(edits):
        rows = np.rint(edits[:, 1]).astype(int)
        asked.append(rows)
        return closing[rows]

    return {"n": 0, "verified": np.zeros(n_rows, bool), "fails": 0, "rows": 0,
            "names": ["BC"], "step_xy": 1.0, "step_deg": 1.0, "closes": closes}, asked


def test_the_joint_check_verifies_the_chosen_row_then_its_nearest_family():
    from types import SimpleNamespace

    from mhvcsp.choice import scene as sc

    n = 1000
    edits = np.column_stack([np.zeros(n), np.arange(n, dtype=float), np.zeros(n)])
    poses = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    rows = [np.arange(n)]
    closing = np.arange(n) >= 600          # rows 600.. close
    check, asked = _fake_check(closing, n)
    allow = [np.ones(n, bool)]
    fam = [np.arange(0, n, 2)]             # the equally good family: the even rows
    # the chosen row closes: only it is verified
    choice = SimpleNamespace(indices=np.array([700]), family=fam)
    assert not sc._cycle_rows_fail([check], allow, rows, choice, [(edits, poses)])
    assert [a.tolist() for a in asked] == [[700]] and allow[0].all()
    # it fails: dropped; the next failure verifies it and the 64 family rows nearest it
    choice = SimpleNamespace(indices=np.array([300]), family=fam)
    checks = [check]
    assert sc._cycle_rows_fail(checks, allow, rows, choice, [(edits, poses)])
    assert asked[-1].tolist() == [300] and not allow[0][300] and allow[0].sum() == n - 1
    choice = SimpleNamespace(indices=np.array([100]), family=fam)
    assert sc._cycle_rows_fail(checks, allow, rows, choice, [(edits, poses)])
    near = sorted(range(0, n, 2), key=lambda r: (abs(r - 100), r))
    near = [r for r in near if r not in (100, 300)][:64]
    assert asked[-1].tolist() == [100] + near
    assert np.array_equal(np.flatnonzero(~allow[0]), np.sort([300, 100] + near))
    # the budget: after CYCLE_SOLVES failures the check gives up, with a warning
    for k in range(sc.CYCLE_SOLVES - 3):
        choice = SimpleNamespace(indices=np.array([np.flatnonzero(allow[0])[0]]), family=fam)
        assert sc._cycle_rows_fail(checks, allow, rows, choice, [(edits, poses)])
    assert checks == [check]
    choice = SimpleNamespace(indices=np.array([np.flatnonzero(allow[0])[0]]), family=fam)
    with pytest.warns(CycleWarning, match="gave up after .* rows verified and "
                      f"{sc.CYCLE_SOLVES} solves"):
        assert sc._cycle_rows_fail(checks, allow, rows, choice, [(edits, poses)])
    assert checks == [] and check["rows"] <= sc.CYCLE_ROWS + 64 * 4 ** sc.CYCLE_SOLVES
    assert not np.any(allow[0] & ~closing & check["verified"])   # no failing row left allowed
    assert allow[0][closing].all()
