"""Sub-grid refinement against the reference on the fine grid (METHOD.md section 7)."""
from __future__ import annotations

import dataclasses

import os

import numpy as np
import pytest

from mhvcsp.constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility
from mhvcsp.constraints.dictionary import interaction_type
from mhvcsp.search import Window, search
from mhvcsp.search.refine import fine_problem, fine_region, refine
from test_search import P, sword_pair


def _reference(problem, region):
    """``{(K, I, J)}``: every fine pose of `region` where the reference check holds."""
    f = region.factor
    out = set()
    for I in range(region.i[0], region.i[1] + 1):
        for J in range(region.j[0], region.j[1] + 1):
            sub = fine_problem(problem, I % f, J % f, f)
            for K in region.rotations:
                if sub.check(sub.grid_pose(I // f, J // f, K))[0]:
                    out.add((K, I, J))
    return out


def _problem(extra=()):
    A, B = sword_pair()
    return KeyProblem("r", A, B, (
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword")),
        Fidelity((("body", "body"), ("sword", "body")))) + tuple(extra),
        step_xy=P, step_deg=30.0)


@pytest.mark.parametrize("extra", [(), (Visibility(half_angle=60.0), Bounds(L=(0.0, 0.2)))],
                         ids=["interaction-fidelity", "with-visibility-bounds"])
def test_refine_is_exact_on_the_fine_grid(extra):
    problem = _problem(extra)
    coarse = search(problem, workers=1)
    assert len(coarse.group) > 2
    rows = np.arange(0, len(coarse.group), max(1, len(coarse.group) // 3))[:3]
    g = coarse.group
    region = fine_region(g.k[rows], g.i[rows], g.j[rows], problem.n_rotations)
    res = refine(problem, region)
    ref = _reference(problem, region)
    assert res.group.keys() == ref and len(ref) > len(rows)
    # the coarse solutions of the region are fine solutions (every 4th index)
    for k, i, j in zip(g.k.tolist(), g.i.tolist(), g.j.tolist()):
        if 4 * k in region.rotations and region.i[0] <= 4 * i <= region.i[1] \
                and region.j[0] <= 4 * j <= region.j[1]:
            assert (4 * k, 4 * i, 4 * j) in ref
    # poses, angles and relative placement agree with the fine grid's reference values
    for n in range(0, len(res.group), max(1, len(res.group) // 7)):
        K, I, J = (int(v[n]) for v in (res.group.k, res.group.i, res.group.j))
        sub = fine_problem(problem, I % 4, J % 4)
        pose = sub.grid_pose(I // 4, J // 4, K)
        assert (res.group.x[n], res.group.y[n]) == (pose.x, pose.y)
        assert res.group.phi[n] == pytest.approx(K * 7.5)
        assert np.allclose([res.group.L[n], res.group.theta_A[n], res.group.theta_B[n]],
                           sub.relative(pose), atol=1e-9)


def test_fine_rotation_step_and_restricted_rotations_exact():
    """The search on a 0.5 degree grid restricted to a few rotations, offset grid, against the
    reference pose by pose over the window."""
    A, B = sword_pair()
    problem = KeyProblem("h", A, B, (
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword")),
        Fidelity()), step_xy=P, step_deg=0.5, grid_offset=(0.0025, 0.0075))
    win = Window(i=(-14, -4), j=(-6, 2), rotations=(0, 1, 2, 359, 360, 719))
    res = search(problem, workers=1, window=win)
    ref = {(k, i, j) for k in win.rotations for i in range(-14, -3) for j in range(-6, 3)
           if problem.check(problem.grid_pose(i, j, k))[0]}
    assert res.group.keys() == ref and len(ref) > 0


def test_fine_region():
    r = fine_region([0, 0], [2, 3], [-1, -1], 12)
    assert r.i == (4, 16) and r.j == (-8, 0)
    assert r.rotations == tuple(sorted({*range(0, 5), *range(44, 48)}))
    with pytest.raises(ValueError):
        fine_region([], [], [], 12)


def test_edit_refines_by_default(tmp_path, monkeypatch):
    """Without ``[grid] refine`` a pair edit whose regions are within the default's size
    refines: ``NAME.refined.csv`` holds the chosen pose on the fine grid and result.json says
    so; ``refine = false`` writes no refined group. (This small scene's families are broad,
    about a million fine poses, so the size limit is raised here.)"""
    import csv
    import json

    import mhvcsp.edit as edit_mod
    from mhvcsp.cli import main
    from scenes import write_reach_scene

    monkeypatch.setattr(edit_mod, "AUTO_REFINE_MAX_POSES", 10**12)

    script = write_reach_scene(tmp_path / "scene")
    script.write_text(script.read_text().replace("refine = false\n", ""))
    out = tmp_path / "on"
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 0
    result = json.loads((out / "result.json").read_text())
    for k in result["key"]:
        with open(out / "solutions" / f"{k['name']}.refined.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == k["refined"]["solutions"] > 0
        row = rows[k["chosen"]["index"]]
        assert [float(row[c]) for c in ("x", "y", "phi")] == pytest.approx(
            [k["chosen"][c] for c in ("x", "y", "phi")], abs=1e-9)
        # the fine rotation step is a quarter of the coarse one
        assert {round(float(r["phi"]) / 2.5, 6) % 1 for r in rows} <= {0.0}
    script.write_text(script.read_text().replace("step_deg = 10.0\n",
                                                 "step_deg = 10.0\nrefine = false\n"))
    off = tmp_path / "off"
    assert main(["-q", "edit", str(script), "--out", str(off), "--workers", "1"]) == 0
    assert not list((off / "solutions").glob("*.refined.csv"))
    assert all("refined" not in k for k in json.loads((off / "result.json").read_text())["key"])


def test_default_refinement_skips_a_family_too_broad_to_pin(tmp_path, monkeypatch):
    """The default refines only when every key's fine region is at most
    ``AUTO_REFINE_MAX_POSES`` poses; above it the choice stays the coarse one and result.json
    says why, with each key's region size; ``refine = true`` refines whatever the size."""
    import json

    import mhvcsp.edit as edit_mod
    from mhvcsp.cli import main
    from scenes import write_reach_scene

    script = write_reach_scene(tmp_path / "scene")
    script.write_text(script.read_text().replace("refine = false\n", ""))
    monkeypatch.setattr(edit_mod, "AUTO_REFINE_MAX_POSES", 0)
    out = tmp_path / "auto"
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 0
    result = json.loads((out / "result.json").read_text())
    ref = result["choice"]["refinement"]
    assert ref["done"] is False and "refine = true" in ref["reason"]
    assert len(ref["fine_poses"]) == len(result["key"]) and min(ref["fine_poses"]) > 0
    assert not list((out / "solutions").glob("*.refined.csv"))
    assert all("refined" not in k for k in result["key"])
    script.write_text(script.read_text().replace("step_deg = 10.0\n",
                                                 "step_deg = 10.0\nrefine = true\n"))
    forced = tmp_path / "forced"
    assert main(["-q", "edit", str(script), "--out", str(forced), "--workers", "1"]) == 0
    result = json.loads((forced / "result.json").read_text())
    assert result["choice"]["refinement"]["done"] is True
    assert all(k["refined"]["solutions"] > 0 for k in result["key"])


def test_frozen_heap_freezes_and_always_unfreezes():
    """The refinement's heap is frozen only within the block, also when the block raises."""
    import gc

    from mhvcsp.edit import _frozen_heap

    before = gc.get_freeze_count()
    keep = [object() for _ in range(100)]
    with _frozen_heap():
        assert gc.get_freeze_count() >= before + len(keep)
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError), _frozen_heap():
        assert gc.get_freeze_count() > 0
        raise RuntimeError("stop")
    assert gc.get_freeze_count() == 0


def test_offset_placements_are_place_columns_at_every_offset():
    """`finegrid.OffsetPlacements`: B's column map at all 16 offset grids of a rotation in one
    pass, the same arrays as `place_columns` at each grid origin (and the box of its targets),
    at rotations about 0, 90 degrees and the last before 360 (wrapping round)."""
    from mhvcsp.geometry.placement import Pose, place_columns
    from mhvcsp.search.columns import ColumnsBuilder
    from mhvcsp.search.finegrid import OffsetPlacements

    problem = dataclasses.replace(_problem(), step_deg=7.5)
    subs = [fine_problem(problem, a, b) for a in range(4) for b in range(4)]
    fp = ColumnsBuilder(subs[0]).freeze().tables[None].footprint
    placements = OffsetPlacements(subs, fp)
    n_fine = 4 * problem.n_rotations
    for k in (0, 1, 5, n_fine // 4 + 1, n_fine - 1, n_fine):
        for sub, (target, col, box) in zip(subs, placements.at(k)):
            c = sub.grid_origin
            want_t, want_c = place_columns(fp, pivot=sub.pivot,
                                           pose=Pose(c[0], c[1], k * float(sub.step_deg)))
            assert np.array_equal(target, want_t) and np.array_equal(col, want_c)
            assert box == (int(want_t[:, 0].min()), int(want_t[:, 0].max()),
                           int(want_t[:, 1].min()), int(want_t[:, 1].max()))
    # the 16 maps are not all the same: the offsets move B by fractions of a voxel
    assert len({placed[0].tobytes() for placed in placements.at(3)}) > 1


def test_refine_wrapping_round_rotation_zero_is_exact():
    """A region about coarse rotation 0 holds fine rotations on both sides of 0 (``K`` near
    ``4 n_rot``): the refinement against the reference pose by pose over the region."""
    problem = _problem((Visibility(half_angle=60.0),))
    coarse = search(problem, workers=1)
    g = coarse.group
    rows = np.flatnonzero(g.k == 0)[:2]
    assert len(rows)
    region = fine_region(g.k[rows], g.i[rows], g.j[rows], problem.n_rotations)
    assert max(region.rotations) == 4 * problem.n_rotations - 1 and 0 in region.rotations
    res = refine(problem, region)
    ref = _reference(problem, region)
    assert res.group.keys() == ref and len(ref) > len(rows)


def test_refine_far_from_every_solution_is_empty_and_explained():
    """A region where B cannot reach A: no fine pose, every offset grid's window counted, and
    the explanation of an empty group."""
    problem = _problem()
    region = fine_region([0], [60], [60], problem.n_rotations)
    res = refine(problem, region)
    assert len(res.group) == 0 and res.status == "empty" and res.explanation
    assert res.survivors[0] == ("window", region.poses)


def _per_offset(preps, placements, k):
    """`cascade.evaluate_rotation` of every offset grid's preparation at rotation `k`, B given
    by `placements` (what `finegrid.evaluate_offsets` does in one pass)."""
    from mhvcsp.search import cascade
    from mhvcsp.search.finegrid import GivenPlacer

    return [cascade.evaluate_rotation(p, k, placer=GivenPlacer(p.problem, p.b, k, placed))
            for p, placed in zip(preps, placements.at(k))]


@pytest.mark.parametrize("mode,part,extra", [
    ("sometimes", "sword", ()), ("always", "body", (Visibility(half_angle=60.0),)),
    (None, "body", ()), (None, "*", (Visibility(half_angle=60.0),)), ("never", "sword", ()),
    (None, "*", (Bounds(L=(0.0, 0.2)),)),
    ("sometimes", "sword", (Visibility(half_angle=40.0, max_range=0.5),)),
    (None, "body", (Visibility(half_angle=60.0, occlusion=True),))],
    ids=["sometimes", "always-visibility", "pairs", "pairs-visibility", "never", "bounds-first",
         "visibility-range", "visibility-occlusion"])
def test_offsets_evaluated_together_equal_each_offset_alone(mode, part, extra):
    """`finegrid.evaluate_offsets` (the interaction and fidelity stages of all 16 offset grids
    of a rotation batched, their arguments made once a key) against `cascade.evaluate_rotation`
    of each offset grid alone: the same counts per stage and the same survivors in the same
    order, at rotations wrapping round 0, for every per-frame mode and the pairs mode, and
    under every choice between the interaction's exact methods (votes or runs; bad pairs by
    runs or by verifying each candidate), forced through the cost estimates; the visibility
    stage batched too (`finegrid.PlainVisibility`), with occlusion and A's memo as well."""
    from mhvcsp.search.finegrid import OffsetPlacements, OffsetStages, evaluate_offsets
    from mhvcsp.search.refine import offset_preparations

    A, B = sword_pair()
    itype = (interaction_type("lateral&lateral", mode) if mode else
             interaction_type("end&end"))
    parts = ("*", "*") if part == "*" else ("sword", part)
    problem = KeyProblem("r", A, B, (Interaction(itype, parts=parts),
                                     Fidelity((("body", "body"), ("sword", "body"))))
                         + tuple(extra), step_xy=P, step_deg=30.0)
    g = search(problem, workers=1).group
    assert len(g) and 0 in g.k
    rows = np.array([np.flatnonzero(g.k == 0)[0], len(g) // 2, len(g) - 1])
    region = fine_region(g.k[rows], g.i[rows], g.j[rows], problem.n_rotations)
    assert 4 * problem.n_rotations - 1 in region.rotations
    _, subs, preps = offset_preparations(problem, region)
    placements = OffsetPlacements(subs, preps[0].b.tables[None].footprint)
    forced = [None, (-1.0, 3.5, 1.1, 0.1), (np.inf, 3.5, 0.0, 0.0), (np.inf, 3.5, np.inf, 1.0)]
    survivors = culled = 0
    names = preps[0].stage_names
    for costs in forced:
        stages = OffsetStages(preps, costs=costs)
        kinds = [plan and plan[0] for plan in stages.plans]
        assert "fidelity" in kinds and "interaction" in kinds   # bounds-first: not used
        assert ("visibility" in kinds) == any(isinstance(c, Visibility) for c in extra)
        assert [plan[1].stage is not None for plan in stages.plans if plan and plan[0] ==
                "visibility"] == [c.occlusion for c in extra if isinstance(c, Visibility)]
        for k in region.rotations:
            want = _per_offset(preps, placements, k)
            got = evaluate_offsets(stages, k, placements.maps(k))
            for w, g in zip(want, got):
                assert g.k == w.k and g.counts == w.counts
                assert np.array_equal(g.i, w.i) and np.array_equal(g.j, w.j)
                survivors += len(w.i)
                if "visibility" in names:   # the stage drops some: the test can fail
                    n = names.index("visibility")
                    culled += w.counts[n - 1] - w.counts[n]
    assert survivors > 0 and (culled > 0 or not any(isinstance(c, Visibility) for c in extra))


def test_placed_bricks_of_every_offset_equal_placed_lazy_of_each():
    """`finegrid.offsets_placed_bricks` (B's placed-brick tables of the 16 offset grids of a
    rotation in one call) against `cones.SourceBricks.placed_lazy` of each offset's column map:
    the same brick starts, target lists and (bit for bit) centres; offsets without candidates
    are left out."""
    from mhvcsp.geometry.placement import Pose, rotation_of
    from mhvcsp.search.finegrid import (OffsetPlacements, OffsetStages, PlainVisibility,
                                        offsets_placed_bricks)
    from mhvcsp.search.refine import offset_preparations

    problem = _problem((Visibility(half_angle=60.0),))
    g = search(problem, workers=1).group
    region = fine_region(g.k[:1], g.i[:1], g.j[:1], problem.n_rotations)
    _, subs, preps = offset_preparations(problem, region)
    vis = [p[1] for p in OffsetStages(preps).plans if p and p[0] == "visibility"][0]
    assert isinstance(vis, PlainVisibility)
    bricks = vis.bricks
    placements = OffsetPlacements(subs, preps[0].b.tables[None].footprint)
    origins = np.ascontiguousarray([p.problem.grid_origin[:2] for p in preps], dtype=float)
    k = region.rotations[1]
    target, col, start = placements.maps(k)
    R = rotation_of(Pose(0.0, 0.0, k * float(subs[0].step_deg)).phi)
    turned = []
    for c in (bricks.s_centre, bricks.centre):
        t = np.array(c, dtype=float)
        t[:, :2] = (c[:, :2] - vis.pivot) @ R.T
        turned.append(t)
    cstart = np.arange(len(start), dtype=np.int64)   # one candidate each but the last offset
    cstart[-1] = cstart[-2]
    out_start, t_start, targets, s_c, b_c = offsets_placed_bricks(
        target, col, start, cstart, bricks.ncols, bricks.b_start, bricks.e_col, *turned,
        origins)
    assert len(out_start) == len(t_start) == len(targets) == len(start) - 1
    for o in range(len(start) - 1):
        if o == len(start) - 2:
            assert len(out_start[o]) == len(t_start[o]) == len(targets[o]) == 0
            continue
        tree, lazy = bricks.placed_lazy(target[start[o]:start[o + 1]],
                                        col[start[o]:start[o + 1]], R, vis.pivot, origins[o])
        assert np.array_equal(out_start[o], tree.b_start) and tree.b_start[-1] > 0
        assert np.array_equal(t_start[o], lazy[5]) and np.array_equal(targets[o], lazy[6])
        assert np.array_equal(s_c[o], tree.s_centre) and np.array_equal(b_c[o], tree.b_centre)


def test_refined_groups_come_back_from_forked_workers_through_shared_memory():
    """`search.handoff.hand_back` / `take_back`, as `edit.refine_keys` returns the refined
    groups from its workers: they come back equal, column by column and dtype, with the rest
    of each result; an empty group too."""
    from mhvcsp.parallel import can_fork, forked_map
    from mhvcsp.search.handoff import hand_back, handoff_folder, take_back
    from mhvcsp.search.result import SearchResult, SolutionGroup

    rng = np.random.default_rng(0)

    def result(n, rows):
        g = SolutionGroup(*(rng.random(rows) for _ in range(6)),
                          *(rng.integers(-50, 50, rows) for _ in range(3)))
        return SearchResult(name=f"k{n}", status="ok", group=g, survivors=(("window", 9),),
                            seconds=0.5)

    made = [result(0, 5), result(1, 0), result(2, 211), result(3, 9)]
    with handoff_folder() as folder:
        sent = forked_map(lambda n: hand_back(made[n], folder), list(range(4)), 2,
                          one_by_one=True)
        if can_fork():
            assert all(handed is not None and len(r.group) == 0 for r, handed in sent)
        for n, s in enumerate(sent):
            got = take_back(s)
            assert (got.name, got.survivors, got.seconds) == (made[n].name, (("window", 9),),
                                                              0.5)
            for c in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
                a, b = getattr(got.group, c), getattr(made[n].group, c)
                assert a.dtype == b.dtype and np.array_equal(a, b)
        assert os.listdir(folder) == []    # every file taken over and removed


@pytest.mark.parametrize("extra", [(), (Visibility(half_angle=60.0), Bounds(L=(0.0, 0.2))),
                                   (Visibility(half_angle=60.0, occlusion=True),)],
                         ids=["interaction-fidelity", "with-visibility-bounds", "occlusion"])
def test_refine_with_the_coarse_preparation_shared_is_the_same(extra):
    """The coarse search's grid-independent preparation (`cascade.shared_part`) taken by the
    refinement gives the same group, survivors and stages' counts as preparing again; with
    occlusion the visibility stage's free depths, maps, bricks and tree are taken, where A's
    memo lies made again for the fine grid's windows (`visibility.for_setup`), as
    `visibility.prepare` makes it."""
    from mhvcsp.search import visibility
    from mhvcsp.search import cascade

    problem = _problem(extra)
    coarse = search(problem, workers=1)
    g = coarse.group
    rows = np.arange(0, len(g), max(1, len(g) // 3))[:3]
    region = fine_region(g.k[rows], g.i[rows], g.j[rows], problem.n_rotations)
    coarse_prep = cascade.prepare(problem)
    shared = cascade.shared_part(coarse_prep)
    assert [sh is None for sh in shared.stages] == [   # the bounds stage depends on the grid
        type(st).__name__ not in ("InteractionStage", "FidelityStage", "VisibilityStage")
        for st in coarse_prep.stages]
    assert not any(isinstance(c, Bounds) for c in extra) or shared.stages[0] is None
    alone, given = refine(problem, region), refine(problem, region, shared=shared)
    assert alone.survivors == given.survivors and len(given.group) > len(rows)
    for name in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
        np.testing.assert_array_equal(getattr(alone.group, name), getattr(given.group, name))
    # the grid-independent stages and the interaction's grouped table taken as they are, the
    # parts' plain tables made again: B's tables the same as the coarse preparation's
    window = Window(i=region.i, j=region.j, rotations=region.rotations)
    prep = cascade.prepare(fine_problem(problem, 0, 0), window=window, shared=shared)
    fresh = cascade.prepare(fine_problem(problem, 0, 0), window=window)
    occluded = [isinstance(sh, visibility.VisibilityStage) and sh.free_a is not None
                for sh in shared.stages]
    assert [st is sh for st, sh in zip(prep.stages, shared.stages)] == [
        sh is not None and not o for sh, o in zip(shared.stages, occluded)]
    assert any(occluded) == any(getattr(c, "occlusion", False) for c in extra)
    for st, sh, new, o in zip(prep.stages, shared.stages, fresh.stages, occluded):
        if not o:
            continue
        for f in ("free_a", "free_b", "coarse_a", "coarse_b", "b_bricks", "a_tree"):
            assert getattr(st, f) is getattr(sh, f)
        np.testing.assert_array_equal(st.free_b.free, new.free_b.free)
        assert st.seen_a is not None and st.nbytes == new.nbytes
        assert st.seen_a.shape == new.seen_a.shape != sh.seen_a.shape
        np.testing.assert_array_equal(st.seen_a.lo, new.seen_a.lo)
    assert list(prep.b.tables) == list(coarse_prep.b.tables) == [k for k, _ in shared.tables]
    assert any(c is not None for _, c in shared.tables) and any(c is None for _, c in
                                                                 shared.tables)
    for key, cols in shared.tables:
        mine, theirs = prep.b.tables[key], coarse_prep.b.tables[key]
        assert cols is None or mine is cols
        for f in ("col_start", "vz", "vg", "vf", "ijk"):
            np.testing.assert_array_equal(getattr(mine, f), getattr(theirs, f))
        np.testing.assert_array_equal(mine.footprint.ijk, theirs.footprint.ijk)
    for key in coarse_prep.b.maps:
        np.testing.assert_array_equal(prep.b.maps[key], coarse_prep.b.maps[key])


def test_shared_preparation_of_other_constraints_is_not_taken():
    from mhvcsp.search import cascade

    problem = _problem((Visibility(half_angle=60.0),))
    other = cascade.shared_part(cascade.prepare(_problem()))
    prep = cascade.prepare(problem, shared=other)        # other constraints: made again
    assert not any(st is sh for st in prep.stages for sh in other.stages if sh is not None)
    occluded = _problem((Visibility(half_angle=60.0, occlusion=True),))
    prep = cascade.prepare(occluded, shared=cascade.shared_part(cascade.prepare(problem)))
    assert prep.stages[-1].free_a is not None


def test_kept_is_taken_once():
    from mhvcsp.search.cascade import Kept

    marker = object()
    kept = Kept(marker)
    assert kept.take() is marker and kept.take() is None


def test_refine_keys_on_two_workers_is_the_same_as_one_by_one(tmp_path):
    """`edit.refine_keys` with two workers (forked, the groups handed back through shared
    memory) gives the refined groups (every column, in order), survivors and refined choice of
    one worker refining the keys one after the other in this process."""
    from mhvcsp.cache import Cache
    from mhvcsp.choice import choose_solutions
    from mhvcsp.edit import _noop, refine_keys, search_keys
    from mhvcsp.plan import plan_edit
    from scenes import write_reach_scene

    script = write_reach_scene(tmp_path / "scene")
    script.write_text(script.read_text().replace("refine = false\n", ""))
    plan = plan_edit(script)
    lam = float(plan.script.path.lam)
    runs = []
    for workers in (1, 2):
        searches, problems = search_keys(plan, cache=Cache(None), workers=workers)
        choice = choose_solutions(
            [s.group for s in searches], np.stack([p.A.root for p in problems]),
            np.stack([p.B.root for p in problems]), np.stack([p.A.facing for p in problems]),
            np.stack([p.B.facing for p in problems]), lam=lam, anchor="A",
            objective="relative", step_xy=float(plan.script.grid.step_xy),
            step_deg=float(plan.script.grid.step_deg))
        runs.append(refine_keys(plan, problems, searches, choice, lam=lam, anchor="A",
                                objective="relative", workers=workers, progress=_noop,
                                forced=True))
    (one, fine1, rec1), (two, fine2, rec2) = runs
    assert rec1 == rec2 and rec1["done"] is True
    assert [r.name for r in one] == [r.name for r in two] == [k.name for k in plan.script.keys]
    for a, b in zip(one, two):
        assert len(a.group) > 0 and a.survivors == b.survivors
        for c in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
            assert np.array_equal(getattr(a.group, c), getattr(b.group, c))
    assert np.array_equal(fine1.indices, fine2.indices)


def test_estimated_seconds_counts_columns_as_column_starts_does():
    """`refine.estimated_seconds` (the key order of `edit.refine_keys`): its column count read
    in place from an int32 voxel table is `search.columns.column_starts`' (and so is its copy
    of any other table); the estimate grows with the region's rotations and A's part."""
    from mhvcsp.search.columns import column_starts
    from mhvcsp.search.refine import REFINE_COSTS, _n_columns, estimated_seconds

    A, B = sword_pair()
    for mhv in (A.whole, B.whole, *A.parts.values()):
        assert _n_columns(mhv) == len(column_starts(mhv)) > 0
        wide = dataclasses.replace(mhv, ijk=mhv.ijk.astype(np.int64))
        assert _n_columns(wide) == len(column_starts(mhv))
    problem = _problem()
    small, large = fine_region([0], [0], [0], 12), fine_region([0, 3], [0, 0], [0, 0], 12)
    e = estimated_seconds(problem, small)
    assert e > 16 * len(small.rotations) * REFINE_COSTS[0]
    assert estimated_seconds(problem, large) > e
    body = dataclasses.replace(problem, constraints=(
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("body", "sword")),
        *problem.constraints[1:]))
    assert estimated_seconds(body, small) > e
