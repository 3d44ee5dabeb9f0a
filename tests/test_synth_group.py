"""`mhvcsp synth --actors 3` (issue 18): a key per pair, the truth for every placed actor, each
actor written as captured alone; and the whole edit of it through the command line."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mhvcsp.cli import main
from mhvcsp.errors import ScriptError
from mhvcsp.geometry.rigid import apply_edit, compose_edits, invert_edit, wrap_deg


@pytest.fixture(scope="module")
def choreo():
    from mhvcsp.synth.group import make_group_choreography

    return make_group_choreography("demo", 0)


def test_every_pair_meets_and_the_third_watches(choreo):
    pairs = [frozenset(s.between) for s in choreo.segments if s.kind == "key"]
    assert set(pairs) == {frozenset("AB"), frozenset("BC"), frozenset("AC")}
    assert tuple(choreo.builds) == ("A", "B", "C")
    for s in choreo.segments:
        if s.kind == "key":
            (third,) = set("ABC") - set(s.between)
            poses = [choreo.pose(third, u) for u in (s.start, s.start + s.length - 1)]
            assert np.allclose(poses[0].root, poses[1].root)   # stands still while it watches
            for a in s.between:
                d = np.hypot(*(choreo.pose(a, s.start).root - poses[0].root))
                assert d > 1.5, (s.name, a, third, d)


def test_no_two_bodies_meet_outside_their_keys_in_the_edited_timeline(choreo):
    from mhvcsp.synth.group import CLEARANCE, NEAR_KEY, closest_bodies

    gaps = closest_bodies(choreo)
    assert gaps.pop("ok")
    assert set(gaps) == {"A-B", "A-C", "B-C"}
    for name, g in gaps.items():
        assert g["gap_m"] >= g["need_m"] and g["need_m"] in (CLEARANCE, NEAR_KEY), (name, g)


def test_truth_edits_compose_to_every_keys_pose(choreo):
    """The pose of a key's second actor in its first's capture (what its search looks for) is the
    composition of the two actors' true edits into the anchor's coordinates."""
    from mhvcsp.synth.group import group_truth

    truth = group_truth(choreo)
    assert truth["actors"] == ["A", "B", "C"] and truth["anchor"] == "A"
    assert np.allclose(truth["edits"]["A"]["edit"], 0.0, atol=1e-9)
    for k in truth["key"]:
        p, q = k["between"]
        rel = compose_edits(invert_edit(truth["edits"][p]["edit"]), truth["edits"][q]["edit"])
        xy = apply_edit(rel, np.asarray(k["roots"][q])[:2])
        assert np.allclose(xy, [k["x"], k["y"]], atol=1e-9), k["name"]
        assert abs(wrap_deg(rel[0] - k["phi"])) < 1e-9
        # the world is the same for both: the roots, mapped to the world, stand L apart
        m = {a: np.linalg.inv(np.asarray(truth["capture"][a]["matrix"])) for a in (p, q)}
        wp = m[p] @ np.r_[k["roots"][p], 1.0]
        wq = m[q] @ np.r_[k["roots"][q], 1.0]
        assert math.isclose(np.hypot(*(wp - wq)[:2]), k["L"], abs_tol=1e-9)


def test_script_parses_and_its_timeline_is_the_checked_one(choreo, tmp_path):
    from mhvcsp.inputs.script import load_script
    from mhvcsp.synth.group import group_edit_toml, group_timeline

    (tmp_path / "edit.toml").write_text(group_edit_toml(choreo))
    script = load_script(tmp_path / "edit.toml", check_inputs=False)
    assert not script.is_pair and script.anchor == "A"
    assert [k.between for k in script.keys] == [s.between for s in choreo.segments
                                                if s.kind == "key"]
    counts = {a: choreo.n_frames(a) for a in "ABC"}
    from mhvcsp.timeline import Timeline

    tl = Timeline.from_script(script, counts=counts)
    ref = group_timeline(choreo)
    assert tl.n_frames == ref.n_frames
    for a in "ABC":
        assert np.array_equal(tl.source[a], ref.source[a])


def test_unknown_actor_count_is_refused(tmp_path):
    from mhvcsp.synth import write_synthetic

    with pytest.raises(ScriptError, match="--actors 4"):
        write_synthetic(tmp_path / "x", actors=4)
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def three_actor_edit(tmp_path_factory):
    """`mhvcsp synth --actors 3 --size demo` edited by `mhvcsp edit`: (truth, result.json)."""
    tmp = tmp_path_factory.mktemp("three")
    data, out = tmp / "data", tmp / "run"
    assert main(["-q", "synth", "--actors", "3", "--size", "demo", "--out", str(data)]) == 0
    truth = json.loads((data / "ground_truth.json").read_text())
    assert truth["actors"] == ["A", "B", "C"] and len(truth["key"]) == 3
    for a in "ABC":
        assert (data / a / "head.csv").exists() and (data / a / "body_0000.ply").exists()
    assert main(["-q", "edit", str(data / "edit.toml"), "--out", str(out)]) == 0
    return truth, json.loads((out / "result.json").read_text())


@pytest.mark.slow
def test_three_actor_demo_edits_with_the_truth_in_every_group(three_actor_edit):
    truth, res = three_actor_edit
    assert res["actors"] == ["A", "B", "C"]
    rows = res["metrics"]["truth"]
    assert [r["name"] for r in rows] == [k["name"] for k in truth["key"]]
    assert all(r["truth_in_group"] for r in rows), rows
    # the cycle (dodge B-C closing B-A-C) was chosen jointly and closes within one grid step
    (cyc,) = res["choice"]["cycles"]
    assert cyc["consistent"] and cyc["distance_steps"] <= 1.0, cyc
    assert cyc["narrowed"]["B"]["joint"] and cyc["narrowed"]["C"]["closing"] >= 1, cyc
    # the exact joint check of B's chosen row, within its budget (was: the whole family)
    assert 1 <= cyc["narrowed"]["B"]["verified"] and not cyc["narrowed"]["B"]["gave_up"], cyc


@pytest.mark.slow
def test_three_actor_demo_has_no_pair_interpenetrating(three_actor_edit):
    _, res = three_actor_edit
    assert res["metrics"]["frames"]["summary"]["collision_free"], res["metrics"]["frames"]["summary"]
    # on this seed (0) A's transition after its last key first walks into B (timeline frames
    # 90-94, 4.5 litres at 92): avoid_scene re-solves it with B and keeps them apart
    (rec,) = res["collisions"]
    assert {o["pair"] for o in rec["overlapping_before"]} == {"A-B"}, rec["overlapping_before"]
    assert rec["collision_free"] and not rec["remaining"], rec


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "issue 18: with one key per pair (the demo) the three groups leave a large family of "
    "jointly consistent placements (on seed 5 the rows of attack-guard that may close the "
    "cycle are 194,189 of 519,367, spread over metres); the margin rule picks one of them, not "
    "the truth, which is not the deepest in its groups either (at 29ebd2f, over the "
    "placed actor's keys: seed 0, this test's, B 178-1581 mm / 40 deg, C 709-1038 mm / 32 deg; "
    "seed 5: B 632-678 mm / 29 deg, C 239-974 mm / 37 deg; the pairwise avoidance moves "
    "transitions, not placements). More keys per pair (--size paper) or bounds must pin it "
    "down."))
def test_three_actor_demo_places_every_actor_near_the_truth(three_actor_edit):
    _, res = three_actor_edit
    placed = res["metrics"]["placement_truth"]
    assert {r["actor"] for r in placed["rows"]} == {"B", "C"}
    assert placed["worst_mm"] < 50.0 and placed["worst_deg"] <= 4.0 + 1e-9, placed


def _places(plan):
    """The paper plan's keys as ``(place, name, script between)``: a walk starts a new place,
    a hold keeps it (the linked keys of the fight)."""
    from mhvcsp.synth.group import _script_between

    place, out = -1, []
    for name, _, roles in plan:
        if roles is None:
            place += name == "walk"
            continue
        out.append((place, name, _script_between(name, roles)))
    return out


def test_paper_plan_pins_every_placed_actor_with_keys_in_three_places():
    """Each placed actor meets the anchor in at least three places with a glove contact (as B
    in the two-actor fight, whose keys pin it); B and C also meet, once, between B's keys with
    A and after C's, so the choice closes that cycle with B's edit fixed."""
    from mhvcsp.synth.design import KEYS
    from mhvcsp.synth.group import GROUP_PLANS, _design

    keys = _places(GROUP_PLANS["paper"])
    assert len({n for _, n, _ in keys}) == len(keys)   # key names are unique in a script
    by_pair = {}
    for i, (place, name, between) in enumerate(keys):
        by_pair.setdefault(frozenset(between), []).append((i, place, KEYS[_design(name)]))
    assert set(by_pair) == {frozenset("AB"), frozenset("AC"), frozenset("BC")}
    for actor in "BC":
        mine = by_pair[frozenset("A" + actor)]
        assert len({p for _, p, _ in mine}) >= 3, (actor, mine)
        # three places with a glove contact (thin groups), of three types
        assert len({p for _, p, d in mine if "glove" in d.parts}) >= 3, (actor, mine)
        assert len({d.type for _, _, d in mine}) >= 3, (actor, mine)
    # B is reached first (the first key is A-B), so C is placed after it, through C-A
    assert keys[0][2] == ("A", "B")
    ((bc, place, _),) = by_pair[frozenset("BC")]
    b_times = [i for i, _, _ in by_pair[frozenset("AB")]]
    assert min(b_times) < bc < max(b_times)
    assert bc > max(i for i, _, _ in by_pair[frozenset("AC")])
    assert place not in {p for _, p, _ in by_pair[frozenset("AB")] + by_pair[frozenset("AC")]}
