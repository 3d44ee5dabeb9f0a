"""`mhvcsp.avoid` on a transitional segment of two balls standing in each other between two key
segments: the re-solve frees every frame (reported with the objective's increase), and when the
solver cannot, every frame left overlapping is reported with a suggestion, never hidden."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

import mhvcsp.collisions
from mhvcsp.avoid import avoid_collisions
from mhvcsp.collisions import JointResult
from mhvcsp.inputs.script import PathOptions
from mhvcsp.paths import carry_path
from mhvcsp.volumes.frames import FrameStore, frame_shapes

PITCH = 0.01


def _setup():
    """Timeline frames 0..5: frame 0 the last of key 'k0', 1..4 the segment T1, 5 the first
    of key 'k1'; both balls (radius 0.2 m) stand at the same place on every frame."""
    n, m = 6, 5
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.2).apply_translation([0, 0, 1.0])
    actors = {a: SimpleNamespace(name=a, parts={"body": [ball] * n}, head=None) for a in "AB"}
    store = FrameStore(actors, {a: frame_shapes(actors[a], range(n), workers=1) for a in "AB"},
                       PITCH)
    keys = [SimpleNamespace(name="k0", start=0, stop=1), SimpleNamespace(name="k1", start=5, stop=6)]
    timeline = SimpleNamespace(n_frames=n, keys=keys, source={a: np.arange(n) for a in "AB"})
    plan = SimpleNamespace(timeline=timeline, pitch=PITCH, script=SimpleNamespace(keys=[]))
    seg = SimpleNamespace(name="T1", index=1, start=1, stop=5, length=4)
    per = {}
    for a, facing in (("A", (1.0, 0.0)), ("B", (-1.0, 0.0))):
        roots = np.array([store.root(a, f) for f in range(m + 1)])
        facings = np.repeat(np.array([facing]), m + 1, axis=0)
        per[a] = {"frames": np.arange(m + 1), "roots": roots, "facings": facings, "first": 1,
                  "before": True, "after": True,
                  "path": carry_path(roots, facings, edit=[0.0, 0.0, 0.0])}
    edits = {a: np.zeros((n, 3)) for a in "AB"}
    return plan, store, seg, per, edits


def test_balls_in_each_other_are_moved_apart_and_reported():
    plan, store, seg, per, edits = _setup()
    reports, replaced = avoid_collisions(plan, [], store, [(seg, per)], edits, PathOptions(),
                                         workers=1)
    (r,) = reports
    assert r.frames == [1, 2, 3, 4] and r.worst_before_m3 > 0.01   # balls of 33.5 litres
    assert not r.remaining and r.to_json()["collision_free"]
    assert r.objective["increase"] > 0
    assert {a for _, a, _ in replaced} == {"A", "B"}
    assert np.any(edits["A"][1:5] != 0) or np.any(edits["B"][1:5] != 0)


def test_frames_the_solver_cannot_free_are_reported_with_a_suggestion(monkeypatch):
    plan, store, seg, per, edits = _setup()

    def failing(segments, proxies, constrained, **_):
        paths = {a: carry_path(segments[a]["roots"], segments[a]["facings"], edit=[0.0, 0.0, 0.0])
                 for a in ("A", "B")}
        return JointResult(paths=paths, gaps={}, status="Infeasible_Problem_Detected",
                           success=False, iterations=0, constraints=0)

    monkeypatch.setattr(mhvcsp.collisions, "joint_paths", failing)
    reports, replaced = avoid_collisions(plan, [], store, [(seg, per)], edits, PathOptions(),
                                         workers=1)
    (r,) = reports
    assert r.status == "Infeasible_Problem_Detected" and not replaced
    assert [x["frame"] for x in r.remaining] == [1, 2, 3, 4]
    assert all(x["volume_m3"] > 0.01 for x in r.remaining)
    for x in r.remaining:
        assert "move key segment 'k0' before it or key segment 'k1' after it" in x["suggestion"]
        assert "shorten T1" in x["suggestion"]
    assert not r.to_json()["collision_free"]
    assert np.all(edits["A"] == 0) and np.all(edits["B"] == 0)   # nothing half-applied
    assert "increase" not in r.objective
    assert r.objective["unconstrained"] == pytest.approx(0.0, abs=1e-20)
