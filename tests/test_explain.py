"""`mhvcsp explain`: each constraint's figure on analytic scenes, the fast verdicts against the
reference, the nearest solution against brute force, and the command line end to end."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analytic_shapes import CUBE, a_frames, actor, b_frames, ball, box, identity, moving, problem
from mhvcsp.cli import main
from mhvcsp.constraints import Bounds, Fidelity, Interaction, Visibility
from mhvcsp.constraints.dictionary import TYPES, interaction_type
from mhvcsp.explain import Evaluator, PoseError, explain, parse_pose
from mhvcsp.geometry.placement import Pose
from mhvcsp.tolerances import Tolerances


def _verdict(pr, pose, name):
    return next(v for v in Evaluator(pr).evaluate(pose) if v.name == name)


# ---------------------------------------------------------------------------------------------
# each constraint's reason names its figure
# ---------------------------------------------------------------------------------------------
def test_sphere_15_mm_short_of_contact_says_5_mm_beyond_e_c():
    p = 0.005
    # ball voxels reach x = +-3; B's nearest voxel centres are 3 voxels = 15 mm from A's
    A = actor("A", {"body": [ball((0, 0, 0), 3)] * 4}, pitch=p)
    B = actor("B", {"body": [ball((9, 0, 0), 3)] * 4}, pitch=p)
    c = Interaction(TYPES["end&end"], tol=Tolerances(contact=0.010))
    pr = problem(A, B, [c])
    v = _verdict(pr, identity(pr), "interaction")
    assert not v.holds and not c.holds(pr, identity(pr))
    assert "15 mm" in v.reason and "5 mm beyond e_c = 10 mm" in v.reason
    assert v.figures["gap_mm"] == pytest.approx(15.0) and v.figures["beyond_mm"] == pytest.approx(5.0)
    assert "15 mm apart, 5 mm beyond e_c" in c.explain(pr, identity(pr))
    # 5 mm closer it touches within e_c = 10 mm
    near = Pose(identity(pr).x - 0.005, identity(pr).y, 0.0)
    assert c.holds(pr, near) and _verdict(pr, near, "interaction").holds


def test_interaction_type_failure_counts_the_frames_missed():
    pr = problem(actor("A", {"body": a_frames("end")}, pitch=0.01),
                 actor("B", {"body": b_frames("start")}, pitch=0.01),
                 [Interaction(TYPES["end&end"])])
    v = _verdict(pr, identity(pr), "interaction")
    # B's contacting voxels leave from t = 0: t_end^B = 0..2 where T_end - e_t = 9 is needed
    assert not v.holds and (v.figures["frames_missed_min"], v.figures["frames_missed_max"]) == (7, 9)
    assert "miss it by 7 to 9 frames" in v.reason
    always = Interaction(interaction_type("lateral&lateral", "always"))
    pr = problem(actor("A", {"body": a_frames("static")}, pitch=0.01),
                 actor("B", {"body": b_frames("end")}, pitch=0.01), [always])
    v = _verdict(pr, identity(pr), "interaction")
    assert not v.holds and v.figures["missing_frames"] == list(range(7))
    assert "out of contact at 7 of 10 frames (frames 0-6)" in v.reason
    assert "at frame 0 the nearest voxels are" in v.reason


def test_fidelity_names_the_overlap_volume_and_frame():
    tau = 10
    a = moving(CUBE, (2, 0, 0), tau, start=(-10, 0, 0))         # x = 0..2 at t = 5
    b = [CUBE + [0, 40, 0]] * 4 + moving(CUBE, (0, 0, 0), 6)    # at the origin from t = 4
    f = Fidelity()
    pr = problem(actor("A", {"body": a}, pitch=0.01), actor("B", {"body": b}, pitch=0.01), [f])
    v = _verdict(pr, identity(pr), "fidelity")
    # overlaps 9, 27 and 9 voxels at frames 4, 5, 6: 27 voxels of 1 cm^3 at frame 5
    assert not v.holds
    assert "overlap at 3 of 10 frames (frames 4-6), most at frame 5: 27 voxels = 27 cm^3" in v.reason
    assert v.figures["overlaps"][0]["voxels"] == 27
    assert "at frame 4, where they share 9 voxels = 9 cm^3" in f.explain(pr, identity(pr))


def _single_voxel_viewers(angle_deg: float):
    """A's eye at the origin looking +x; B one voxel about 2 m away at `angle_deg` off A's
    gaze, looking back at A's eye."""
    p = 0.01
    th = math.radians(angle_deg)
    ijk = np.floor(np.array([2 * math.cos(th), 2 * math.sin(th), 1.6]) / p).astype(int)
    centre = (ijk + 0.5) * p
    A = actor("A", {"body": [box((-5, -5, 155), (5, 5, 165))]}, pitch=p, eye=(0, 0, 1.605),
              gaze=(1, 0, 0))
    gaze_b = np.array([0, 0, 1.605]) - centre
    B = actor("B", {"body": [ijk[None, :]]}, pitch=p, eye=tuple(centre),
              gaze=tuple(gaze_b / np.linalg.norm(gaze_b)))
    v = centre - np.array([0, 0, 1.605])
    expected = math.degrees(math.acos(v[0] / np.linalg.norm(v)))
    return A, B, expected


def test_visibility_names_the_angle_outside_the_cone():
    A, B, angle = _single_voxel_viewers(50.0)
    c = Visibility(half_angle=40.0)
    pr = problem(A, B, [c])
    v = _verdict(pr, identity(pr), "visibility")
    assert not v.holds and not c.holds(pr, identity(pr))
    assert f"{angle:.1f} deg off A's gaze, {angle - 40:.1f} deg outside the half-angle 40" \
        in v.reason
    assert v.figures["A"]["outside_deg"] == pytest.approx(angle - 40, abs=1e-3)
    assert "A is outside" not in v.reason          # B looks straight at A
    assert f"{angle:.1f} deg off the gaze, {angle - 40:.1f} deg outside" in c.explain(pr, identity(pr))
    wide = Visibility(half_angle=60.0)
    assert _verdict(problem(A, B, [wide]), identity(pr), "visibility").holds


def test_bounds_say_how_far_outside():
    A = actor("A", {"body": [CUBE]}, pitch=0.01, gaze=(1, 0, 0))
    B = actor("B", {"body": [CUBE + [100, 0, 0]]}, pitch=0.01, gaze=(-1, 0, 0))
    b = Bounds(L=(0.5, 2.0))
    pr = problem(A, B, [b])
    far = Pose(A.root[0] + 3.0, A.root[1], 0.0)
    v = _verdict(pr, far, "bounds")
    assert not v.holds and "L = 3 m is 1 m above [0.5, 2]" in v.reason
    assert "1 above" in b.explain(pr, far)


# ---------------------------------------------------------------------------------------------
# the fast verdicts decide as the reference does
# ---------------------------------------------------------------------------------------------
def test_fast_verdicts_agree_with_the_reference_on_and_off_the_grid():
    rng = np.random.default_rng(1)
    constraints = [Interaction(TYPES["end&start"], tol=Tolerances(frames=1, contact=0.02)),
                   Interaction(interaction_type("lateral&lateral", "always")),
                   Interaction(interaction_type("lateral&lateral", "sometimes")),
                   Interaction(interaction_type("lateral&lateral", "never")),
                   Fidelity(), Visibility(half_angle=20.0), Bounds(L=(0.05, 0.2))]
    seen = {True: 0, False: 0}
    for ca, cb in (("end", "start"), ("lateral", "static"), ("static", "end")):
        A = actor("A", {"body": a_frames(ca)}, pitch=0.01, eye=(0.05, 0, 0.0))
        B = actor("B", {"body": b_frames(cb)}, pitch=0.01, eye=(0.15, 0, 0.0), gaze=(-1, 0, 0))
        pr = problem(A, B, constraints)
        ev = Evaluator(pr)
        base = identity(pr)
        for n in range(12):
            d = rng.normal(size=3) * [0.015, 0.015, 8.0] if n else np.zeros(3)
            pose = Pose(base.x + d[0], base.y + d[1], d[2])
            for c, v in zip(pr.constraints, ev.evaluate(pose, figures=n % 2 == 0)):
                assert v.holds == c.holds(pr, pose), (ca, cb, pose, c, v)
                seen[v.holds] += 1
                json.dumps(v.to_dict())          # the figures are plain JSON
    assert seen[True] > 20 and seen[False] > 20


# ---------------------------------------------------------------------------------------------
# on a capture on disk: the group, the nearest solution, the command line
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reach_group(reach_run):
    from mhvcsp.edit import search_keys
    from mhvcsp.cache import Cache
    from mhvcsp.plan import plan_edit

    script, out = reach_run
    plan = plan_edit(script)
    searches, problems = search_keys(plan, keys=[0], cache=Cache(out / "cache"))
    return plan, problems[0], searches[0].group


def test_a_pose_inside_the_group_explains_as_holding(reach_run, reach_group):
    plan, pr, group = reach_group
    r = len(group) // 2
    pose = Pose(group.x[r], group.y[r], group.phi[r])
    e = explain(plan, "reach0", pose, cache=reach_run[1] / "cache")
    assert e.holds and all(v.holds for v in e.verdicts) and e.in_group is True
    assert e.nearest.steps == 0 and e.nearest.grid == (group.k[r], group.i[r], group.j[r])
    assert "-> a solution: every constraint holds" in str(e)
    assert all(c.holds(pr, pose) for c in pr.constraints)       # the reference agrees
    # without a cache the script is planned, the key built and searched: the same answer
    fresh = explain(str(reach_run[0]), "reach0", (pose.x, pose.y, pose.phi), workers=1)
    assert fresh.verdicts == e.verdicts and fresh.group_size == e.group_size == len(group)


def _brute_nearest(pr, group, pose):
    best = None
    for r in range(len(group)):
        dphi = abs(group.phi[r] - pose.phi) % 360.0
        dphi = min(dphi, 360.0 - dphi)
        d = math.sqrt(((group.x[r] - pose.x) / pr.step_xy) ** 2
                      + ((group.y[r] - pose.y) / pr.step_xy) ** 2 + (dphi / pr.step_deg) ** 2)
        if best is None or d < best[0] - 1e-12:
            best = (d, r)
    return best


def test_nearest_solution_is_the_brute_force_nearest(reach_run, reach_group):
    plan, pr, group = reach_group
    rng = np.random.default_rng(0)
    c = pr.A.root
    poses = [Pose(c[0] + 0.7, c[1] - 0.2, 359.0), Pose(c[0] - 0.5, c[1] + 0.4, 3.0)]
    poses += [Pose(group.x[r] + dx, group.y[r] + dy, group.phi[r] + dp)
              for r, dx, dy, dp in zip(rng.integers(0, len(group), 3), rng.normal(0, .05, 3),
                                       rng.normal(0, .05, 3), rng.normal(0, 20, 3))]
    for pose in poses:
        e = explain(plan, "reach0", pose, problem=pr, search=_Search(group))
        d, r = _brute_nearest(pr, group, pose)
        assert e.nearest.steps == pytest.approx(d)
        assert e.nearest.pose == Pose(group.x[r], group.y[r], group.phi[r])
        if not e.holds:   # the last to fail fails at its sample, and the solution holds
            assert e.nearest.last_to_fail and 0 < e.nearest.last_fail_steps <= d + 1e-9


class _Search:
    def __init__(self, group):
        self.group = group


def _run(capsys, *argv):
    code = main(["explain", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_json_truth_and_chosen(reach_run, reach_group, capsys):
    script, out = reach_run
    plan, pr, group = reach_group
    c = pr.A.root
    code, text, _ = _run(capsys, script, "--key", "reach0", "--pose",
                         f"{c[0] + 0.8},{c[1]},0", "--run", out, "--json")
    assert code == 0
    d = json.loads(text)
    assert d["key"] == "reach0" and d["holds"] is False and "interaction" in d["failing"]
    assert [v["constraint"] for v in d["constraints"]] == ["interaction", "fidelity"]
    assert d["constraints"][0]["figures"]["beyond_mm"] > 0
    assert d["nearest"]["steps"] > 0 and d["nearest"]["last_to_fail"]
    assert d["solutions"] == len(group)
    # --chosen reads result.json; the chosen pose is a solution
    code, text, _ = _run(capsys, script, "--key", "reach1", "--chosen", "--run", out)
    assert code == 0 and "(chosen; grid pose" in text and "in the group" in text
    assert "-> a solution" in text
    # --truth reads ground_truth.json beside the script
    (script.parent / "ground_truth.json").write_text(json.dumps(
        {"key": [{"name": "reach0", "x": float(group.x[0]), "y": float(group.y[0]),
                  "phi": float(group.phi[0])}]}))
    try:
        code, text, err = _run(capsys, script, "--key", "reach0", "--truth", "--run", out,
                               "--verbose")
        assert code == 0 and "(ground truth;" in text and "timing:" in err
    finally:
        (script.parent / "ground_truth.json").unlink()


@pytest.mark.parametrize("args, words", [
    (["--key", "reach9", "--pose", "0,0,0"], "no key segment named 'reach9' (did you mean"),
    (["--key", "reach0", "--pose", "1,2"], "is not X,Y,PHI"),
    (["--key", "reach0", "--pose", "1,x,2"], "is not X,Y,PHI"),
    (["--key", "reach0", "--truth"], "ground_truth.json does not exist"),
    (["--key", "reach0", "--chosen"], "give --run DIR"),
    (["--key", "reach0"], "exactly one of"),
])
def test_cli_bad_input_is_one_line_and_exit_2(reach_run, capsys, args, words):
    script, out = reach_run
    code, text, err = _run(capsys, script, *args)
    assert code == 2 and text == ""
    assert words in err and len(err.strip().splitlines()) == 1, err


def test_parse_pose():
    assert parse_pose(" 1.5, -2 ,370") == Pose(1.5, -2.0, 10.0)
    with pytest.raises(PoseError):
        parse_pose("1,2,nan")


def test_report_shows_the_explanation_of_the_chosen_pose(reach_run, tmp_path):
    import html

    from mhvcsp.report import write_report

    script, out = reach_run
    text = html.unescape(write_report(out, tmp_path / "report.html").read_text())
    for key in ("reach0", "reach1"):
        assert f"mhvcsp explain {script} --key {key} --chosen --run {out}" in text
        assert f"key {key}: B at" in text and "(chosen; grid pose" in text
    assert "--truth" not in text          # no ground truth beside this script
    bare = html.unescape(write_report(out, tmp_path / "bare.html", explanations=False)
                         .read_text())
    assert "mhvcsp explain" not in bare
    # computed once and handed over (mhvcsp demo gives the same to the viewer): the same page
    from mhvcsp.explain import explain_run

    given = write_report(out, tmp_path / "given.html", explanations=explain_run(out)).read_text()
    assert given == (tmp_path / "report.html").read_text()


def test_reference_sentences_and_an_empty_group(reach_run, reach_group, capsys):
    from mhvcsp.search import SolutionGroup

    script, out = reach_run
    plan, pr, group = reach_group
    c = pr.A.root
    code, text, _ = _run(capsys, script, "--key", "reach0", "--pose", f"{c[0] + 0.8},{c[1]},0",
                         "--run", out, "--json", "--reference")
    d = json.loads(text)
    assert code == 0
    for v in d["constraints"]:
        assert v["reference"].startswith("holds: " if v["holds"] else "fails: ")
    e = explain(plan, "reach0", Pose(c[0] + 0.8, c[1], 0.0), problem=pr,
                search=_Search(SolutionGroup.empty()))
    assert e.nearest is None and e.group_size == 0 and "no solution in the group" in str(e)
    assert e.to_dict()["nearest"] is None
