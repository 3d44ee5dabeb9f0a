"""The whole pipeline on `mhvcsp synth --size demo`: the truth satisfies the written script's
constraints (reference evaluation), and `mhvcsp edit` finds it in every solution group."""
from __future__ import annotations

import json

import pytest

from mhvcsp.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    assert main(["-q", "synth", "--out", str(root / "data"), "--size", "demo"]) == 0
    return root / "data"


def test_truth_satisfies_every_constraint(demo):
    """At the grid pose nearest the true placement (or one grid step or rotation step from it),
    the reference evaluation of every constraint of the written edit script holds."""
    from mhvcsp.plan import key_problem, plan_edit

    plan = plan_edit(demo / "edit.toml")
    truth = {k["name"]: k for k in json.loads((demo / "ground_truth.json").read_text())["key"]}
    for index, spec in enumerate(plan.script.keys):
        problem = key_problem(plan, index)
        t = truth[spec.name]
        c = problem.A.root
        i0 = round((t["x"] - c[0]) / problem.step_xy)
        j0 = round((t["y"] - c[1]) / problem.step_xy)
        k0 = round(t["phi"] / problem.step_deg) % problem.n_rotations
        tried = []
        ok = False
        for dk in (0, -1, 1):
            for di, dj in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]:
                pose = problem.grid_pose(i0 + di, j0 + dj, (k0 + dk) % problem.n_rotations)
                holds, failing = problem.check(pose)
                tried.append(failing)
                if holds:
                    ok = True
                    break
            if ok:
                break
        assert ok, f"{spec.name}: no pose near the truth satisfies the script; failing: {tried}"


def test_edit_finds_the_truth_in_every_group(demo, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["-q", "edit", str(demo / "edit.toml"), "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err   # the demo's keys are one-directional
    result = json.loads((out / "result.json").read_text())
    truth = result["metrics"]["truth"]
    assert [t["name"] for t in truth] == [k["name"] for k in result["key"]]
    assert all(t["truth_in_group"] for t in truth)
    for k in result["key"]:
        window = k["survivors"][0]["poses"]
        assert 0 < k["solutions"] < window  # the constraints select, the group is not the window
    for k in result["metrics"]["key"]:
        assert k["interpenetration_m3"]["max"] == 0.0  # fidelity at the chosen placements
        assert k["contact"]["points"] > 0 and k["contact"]["mesh_check"]["real"]
    # the demo's four keys leave a family of exact solutions about 0.5 m long (B turns about the
    # contacts); no choice can be held to one member of it (issue 17), so the margin rule of
    # METHOD.md 7 takes the chain deepest inside its groups, which on this seed lies towards one
    # end of the family (0.16-0.23 m and 6 degrees from the truth): the test holds the rule,
    # not the distance
    eg = result["choice"]["equally_good"]
    assert eg["solutions"] > 1 and eg["spread_m"] > 0.1
    assert eg["margin"] >= 1.0 and eg["margin"] == min(eg["margins"])
    family = result["choice"]["family"]
    assert [f["name"] for f in family] == [k["name"] for k in result["key"]]
    for f, k in zip(family, result["key"]):
        assert k["chosen"]["index"] in f["rows"] and f["poses"] == len(f["rows"])
    # the DP's optimum is no worse than the truth's own chain under the same objective
    chain = result["metrics"]["truth_chain"]
    assert chain["optimum"] <= chain["cost"] + 1e-12
    assert chain["optimum"] <= result["choice"]["cost"] <= chain["optimum"] + chain["tie"] + 1e-12
    assert chain["equally_good"] == (chain["cost"] <= chain["optimum"] + chain["tie"] + 1e-12)
    # what keeps it off: rounding the truth to the 2-degree grid costs more than the tie, but
    # no more than the grid's own bound
    assert chain["within_grid_bound"] and chain["grid_bound"] > chain["tie"]
    timeline = json.loads((out / "timeline.json").read_text())
    assert len(timeline["frames"]) == result["frames"]
    for t in result["transitional"]:
        assert t["success"], t
