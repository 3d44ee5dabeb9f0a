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


def _capsules(xa, xb, radius=0.12):
    """Timeline = path frames 0..m (key 'k0' at 0, key 'k1' at m, T1 between): upright
    capsules (`radius` m, 1 m tall) at x = xa[j] (A) and xb[j] (B) on the ground line y = 0."""
    m = len(xa) - 1
    n = m + 1

    def at(x):
        return trimesh.creation.capsule(height=1.0, radius=radius, count=[16, 16]) \
            .apply_translation([x, 0.0, 1.0])

    actors = {a: SimpleNamespace(name=a, parts={"body": [at(x) for x in xs]}, head=None)
              for a, xs in (("A", xa), ("B", xb))}
    store = FrameStore(actors, {a: frame_shapes(actors[a], range(n), workers=1) for a in "AB"},
                       PITCH)
    keys = [SimpleNamespace(name="k0", start=0, stop=1),
            SimpleNamespace(name="k1", start=m, stop=m + 1)]
    timeline = SimpleNamespace(n_frames=n, keys=keys, source={a: np.arange(n) for a in "AB"})
    plan = SimpleNamespace(timeline=timeline, pitch=PITCH, script=SimpleNamespace(keys=[]))
    seg = SimpleNamespace(name="T1", index=1, start=1, stop=m, length=m - 1)
    per = {}
    for a in "AB":
        roots = np.array([store.root(a, f) for f in range(n)])
        facings = np.repeat(np.array([[1.0, 0.0]]), n, axis=0)
        per[a] = {"frames": np.arange(n), "roots": roots, "facings": facings, "first": 1,
                  "before": True, "after": True,
                  "path": carry_path(roots, facings, edit=[0.0, 0.0, 0.0])}
    edits = {a: np.zeros((n, 3)) for a in "AB"}
    return plan, store, seg, per, edits


# A waits at x = 0 and leaves after frame 4; B walks in and reaches x = 0 at frame 4: on frames
# 3..5 the capsules (0.24 m apart at contact) stand 0.15 m and less apart. Only B waiting
# (slowing down first, then catching up) lets them pass without moving either root.
XA = [0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.3, 0.45, 0.6]
XB = [-0.6, -0.45, -0.3, -0.15, 0.0, 0.0, 0.0, 0.0, 0.0]


def _roots_stay(monkeypatch):
    """The joint re-solve cannot move the roots (returns its warm start), as when IPOPT fails."""
    def stuck(segments, proxies, constrained, **_):
        paths = {a: carry_path(segments[a]["roots"], segments[a]["facings"], edit=[0.0, 0.0, 0.0])
                 for a in segments}
        return JointResult(paths=paths, gaps={}, status="Maximum_Iterations_Exceeded",
                           success=False, iterations=0, constraints=0)

    monkeypatch.setattr(mhvcsp.collisions, "joint_paths", stuck)


def test_capsules_that_cannot_pass_in_time_are_reported_with_the_stretch_suggestion(monkeypatch):
    _roots_stay(monkeypatch)
    plan, store, seg, per, edits = _capsules(XA, XB)
    (r,), _ = avoid_collisions(plan, [], store, [(seg, per)], edits, PathOptions(), workers=1)
    assert [x["frame"] for x in r.remaining] == [3, 4, 5]    # |xa - xb| = 0.15, 0, 0.15 m
    assert all("[path] stretch = 2" in x["suggestion"] for x in r.remaining)
    assert r.retimed is None and "retimed" not in r.to_json()


def test_stretch_retimes_one_actor_and_frees_every_frame(monkeypatch):
    from mhvcsp.avoid import FrameSource, check_frames, retimed_timeline

    _roots_stay(monkeypatch)
    plan, store, seg, per, edits = _capsules(XA, XB)
    (r,), replaced = avoid_collisions(plan, [], store, [(seg, per)], edits,
                                      PathOptions(stretch=4.0), workers=1)
    assert not r.remaining and r.to_json()["collision_free"]
    rt = r.to_json()["retimed"]
    assert 1.0 < rt["factor"] <= 4.0
    assert {a for _, a, _ in replaced} == {"A", "B"}
    shown = rt["source_frames"]
    assert len(shown) == 7 and shown == sorted(shown) and 0 <= shown[0] and shown[-1] <= 8
    # the closed form: either B waits or A hurries; at every frame they stay >= 0.24 m apart
    xa = [XA[f] for f in shown] if rt["actor"] == "A" else XA[1:8]
    xb = [XB[f] for f in shown] if rt["actor"] == "B" else XB[1:8]
    assert rt["slow_first"] == (rt["actor"] == "B")
    assert all(a - b >= 0.24 - 1e-9 for a, b in zip(xa, xb))
    assert np.allclose(edits["A"], 0) and np.allclose(edits["B"], 0)   # no root moved
    # the re-timed timeline passes the per-frame check with the actual voxels
    tl = retimed_timeline(plan.timeline, rt["actor"], seg, np.array(shown))
    from mhvcsp.geometry.rigid import transform_4x4

    vol, _ = check_frames(FrameSource(tl, [], store, PITCH),
                          {a: transform_4x4(edits[a]) for a in "AB"}, range(1, 8), [])
    assert np.all(vol <= 5e-6)
    vol0, _ = check_frames(FrameSource(plan.timeline, [], store, PITCH),
                           {a: transform_4x4(edits[a]) for a in "AB"}, range(1, 8), [])
    assert np.sum(vol0 > 5e-6) == 3


def test_stretch_is_not_used_where_the_roots_suffice():
    plan, store, seg, per, edits = _setup()
    (r,), _ = avoid_collisions(plan, [], store, [(seg, per)], edits, PathOptions(stretch=8.0),
                               workers=1)
    plan2, store2, seg2, per2, edits2 = _setup()
    (r2,), _ = avoid_collisions(plan2, [], store2, [(seg2, per2)], edits2, PathOptions(),
                                workers=1)
    assert r.retimed is None and not r.remaining and r.to_json() == r2.to_json()
    assert np.array_equal(edits["A"], edits2["A"]) and np.array_equal(edits["B"], edits2["B"])


@pytest.mark.parametrize("m", [2, 5, 8, 30])
@pytest.mark.parametrize("factor", [1.25, 2.0, 4.0, 8.0])
def test_warp_is_monotone_keeps_its_ends_and_its_factor(m, factor):
    from mhvcsp.avoid import BENDS, warp

    for bend in BENDS:
        for slow_first in (True, False):
            w = warp(m, factor, bend, slow_first)
            if w is None:
                continue
            assert w[0] == 0 and w[-1] == m and np.all(np.diff(w) >= 0)
            assert not np.array_equal(w, np.arange(m + 1))
            # a step of the piecewise-linear map is at most `factor` frames, rounded
            assert np.diff(w).max() <= int(np.ceil(factor)) + 1
    assert warp(8, 1.0, 0.5, True) is None
    # slow first: the first half shows half as many frames at factor 2
    assert list(warp(8, 2.0, 0.5, True)) == [0, 1, 1, 2, 2, 4, 5, 7, 8]


def test_retimed_timeline_changes_only_that_actor_on_that_segment():
    from mhvcsp.avoid import retimed_timeline
    from mhvcsp.timeline import build_timeline

    tl = build_timeline([(5, 10), (20, 25)], [(3, 8), (18, 23)], 30, 30)
    seg = next(s for s in tl.transitionals if s.index == 1)   # A 10..20, B 8..18: 10 frames
    shown = np.array([10, 10, 11, 12, 14, 16, 17, 18, 19, 19])
    out = retimed_timeline(tl, "A", seg, shown)
    assert np.array_equal(out.source["A"][seg.start:seg.stop], shown)
    assert np.array_equal(np.delete(out.source["A"], range(seg.start, seg.stop)),
                          np.delete(tl.source["A"], range(seg.start, seg.stop)))
    assert np.array_equal(out.source["B"], tl.source["B"]) and out.n_frames == tl.n_frames
    new = next(s for s in out.transitionals if s.index == 1)
    assert np.array_equal(new.frames["A"], shown) and np.array_equal(new.frames["B"], seg.frames["B"])
    assert [k.name for k in out.keys] == [k.name for k in tl.keys]
    assert not out.source["A"].flags.writeable


def test_segments_shared_with_a_process_beside_give_what_one_process_gives():
    """Two overlapping segments re-solved here and beside (`workers=2`) give the reports and
    edits of one process."""
    import dataclasses

    plan, store, seg, per, edits = _setup()
    seg2 = SimpleNamespace(name="T2", index=1, start=1, stop=5, length=4)
    work = [(seg, per), (seg2, per)]
    one = avoid_collisions(plan, [], store, work, {a: e.copy() for a, e in edits.items()},
                           PathOptions(), workers=1)
    plan2, store2, _, per2, edits2 = _setup()
    two = avoid_collisions(plan2, [], store2, [(seg, per2), (seg2, per2)], edits2,
                           PathOptions(), workers=2)
    for r1, r2 in zip(one[0], two[0], strict=True):
        assert {**dataclasses.asdict(r1), "seconds": 0} == {**dataclasses.asdict(r2), "seconds": 0}
    for (i1, a1, p1), (i2, a2, p2) in zip(one[1], two[1], strict=True):
        assert (i1, a1) == (i2, a2) and np.array_equal(p1.edits, p2.edits)
    assert len(one[0]) == 2


def test_shared_map_keeps_item_order_and_raises_the_first_failing_item():
    from mhvcsp.avoid import _shared_map

    def fn(x):
        if x in (3, 5):
            raise ValueError(f"item {x}")
        return x * x

    import os

    values, made = _shared_map(fn, list(range(3)), 2, os.getpid)
    assert values == [0, 1, 4]
    assert isinstance(made, int) and made != os.getpid()   # the memo of the process beside
    assert _shared_map(fn, list(range(3)), 1, os.getpid) == ([0, 1, 4], None)
    with pytest.raises(ValueError, match="item 3"):
        _shared_map(fn, list(range(7)), 2, None)
