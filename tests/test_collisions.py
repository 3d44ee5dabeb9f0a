"""Collision-free transitional paths and the whole-timeline overlap check (issue 15).

Analytic cases: two spheres (lens volume in closed form) for both overlap tests; two capsules
walking at each other head-on, whose detour must keep exactly the clearance at its closest
frame; a tail that collides when carried rigidly. Property tests: proxies cover their voxels,
every optimised frame keeps the clearance, the key-segment check equals the per-frame one.
End to end: an edit of the synthetic demo capture has no overlapping frame.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from mhvcsp.collisions import BodyProxy, fit_proxy, joint_paths, proxy_gaps
from mhvcsp.geometry.interpenetration import inside_runs, mhv_overlap, ray_overlap, voxel_overlap
from mhvcsp.geometry.rigid import transform_4x4
from mhvcsp.inputs.script import PathOptions
from mhvcsp.paths import carry_path
from mhvcsp.volumes.frames import runs_of, voxels_of_runs
from mhvcsp.volumes.mhv import mhv_from_voxels
from mhvcsp.volumes.voxel import voxelize

PITCH = 0.01


def _lens(r: float, d: float) -> float:
    """Volume of the intersection of two balls of radius r at distance d (closed form)."""
    return math.pi * (4 * r + d) * (2 * r - d) ** 2 / 12


def _ball(centre, r=0.2):
    return trimesh.creation.icosphere(subdivisions=5, radius=r).apply_translation(centre)


@pytest.mark.parametrize("d", [0.1, 0.25, 0.35])
def test_both_overlap_tests_measure_the_lens_of_two_balls(d):
    """Ball A at the origin of its capture, ball B at the origin of its own; the edits place B
    at distance d (rotated, to exercise the mapping). Both tests agree with the lens volume."""
    r = 0.2
    a = voxelize(_ball((0.3, 0.2, 1.0)), PITCH)
    b_mesh = _ball((-0.4, 0.5, 1.0))
    b = voxelize(b_mesh, PITCH)
    ta = transform_4x4([0.0, -0.3, -0.2])
    # B's centre (-0.4, 0.5) rotated by 30 degrees, then moved to (d, 0)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    centre = np.array([c * -0.4 - s * 0.5, s * -0.4 + c * 0.5])
    tb = transform_4x4([30.0, d - centre[0], -centre[1]])
    exact = _lens(r, d)
    vox = voxel_overlap(runs_of(a), ta, runs_of(b), tb, PITCH) * PITCH ** 3
    ray = ray_overlap(runs_of(a), ta, (b_mesh.vertices, b_mesh.faces), tb, PITCH) * PITCH ** 3
    assert vox == pytest.approx(exact, rel=0.05, abs=3e-6)
    assert ray == pytest.approx(exact, rel=0.05, abs=3e-6)


def test_apart_is_zero():
    a = voxelize(_ball((0, 0, 1)), PITCH)
    assert voxel_overlap(runs_of(a), np.eye(4), runs_of(a), transform_4x4([0, 0.41, 0]), PITCH) == 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([np.int32, np.int64]), st.booleans())
def test_runs_equal_the_voxel_by_voxel_runs(seed, dtype, shuffled):
    """`runs_of` (int32 kept as it is, int64 converted; sorted or not) against a loop over the
    voxels in lexicographic order, a run broken wherever ``k`` does not step by one."""
    rng = np.random.default_rng(seed)
    vox = np.unique(rng.integers(-5, 5, (int(rng.integers(1, 400)), 3)), axis=0)
    slow = []
    for i, j, k in vox.tolist():
        if slow and slow[-1][:2] == [i, j] and slow[-1][3] == k - 1:
            slow[-1][3] = k
        else:
            slow.append([i, j, k, k])
    given_ = vox[rng.permutation(len(vox))] if shuffled else vox
    r = runs_of(given_.astype(dtype), is_sorted=not shuffled)
    assert r.dtype == np.int32 and r.flags["C_CONTIGUOUS"] and r.tolist() == slow
    assert runs_of(np.zeros((0, 3), dtype)).shape == (0, 4)


def test_runs_round_trip():
    a = voxelize(_ball((0.1, -0.2, 0.5), 0.15), PITCH)
    r = runs_of(a[::-1])
    assert np.array_equal(voxels_of_runs(r), a)
    assert np.array_equal(runs_of(a, is_sorted=True), r)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_run_lookup_equals_set_membership(seed):
    rng = np.random.default_rng(seed)
    vox = np.unique(rng.integers(-6, 6, (300, 3)), axis=0)
    pts = rng.uniform(-8, 8, (500, 3)) * PITCH
    member = {tuple(v) for v in vox.tolist()}
    slow = [tuple(np.floor(p / PITCH).astype(int).tolist()) in member for p in pts]
    assert inside_runs(pts, runs_of(vox), PITCH).tolist() == slow


def test_key_segment_check_equals_the_per_frame_check():
    """`mhv_overlap` (all frames of a key at once, on bit masks) against `voxel_overlap` per
    frame: the same counts."""
    frames_a = [voxelize(_ball((0.05 * k, 0, 1)), PITCH) for k in range(4)]
    frames_b = [voxelize(_ball((0.3 - 0.04 * k, 0.05, 1)), PITCH) for k in range(4)]
    ma = mhv_from_voxels(frames_a, pitch=PITCH, non_interval_warn=None)
    mb = mhv_from_voxels(frames_b, pitch=PITCH, non_interval_warn=None)
    ta, tb = transform_4x4([10.0, 0.02, -0.01]), transform_4x4([-25.0, 0.03, 0.1])
    per_frame = [voxel_overlap(runs_of(fa), ta, runs_of(fb), tb, PITCH)
                 for fa, fb in zip(frames_a, frames_b)]
    assert mhv_overlap(ma, ta, mb, tb).tolist() == per_frame
    assert max(per_frame) > 0


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_proxy_covers_every_voxel_centre(seed):
    rng = np.random.default_rng(seed)
    boxes = [trimesh.creation.box(extents=rng.uniform(0.05, 0.4, 3)).apply_translation(
        rng.uniform([-0.3, -0.3, 0.1], [0.3, 0.3, 1.6])) for _ in range(3)]
    vox = voxelize(boxes, PITCH)
    proxy = fit_proxy(runs_of(vox), PITCH)
    centres = (vox + 0.5) * PITCH
    band = np.floor(centres[:, 2] / 0.3).astype(int)
    for b in np.unique(band):
        pts = centres[band == b, :2]
        sel = proxy.bands == b
        d = np.linalg.norm(pts[:, None] - proxy.centres[sel][None], axis=2) - proxy.radii[sel]
        assert np.all(d.min(axis=1) <= 1e-9)


# ---------------------------------------------------------------------------------------------
# the joint NLP
# ---------------------------------------------------------------------------------------------
def _walk(start, stop, m, z=0.9):
    s = np.linspace(0, 1, m + 1)[:, None]
    xy = (1 - s) * np.asarray(start, float) + s * np.asarray(stop, float)
    return np.c_[xy, np.full(m + 1, z)]


def _segment(roots, facing, fixed):
    f = np.repeat(np.asarray(facing, float)[None], len(roots), 0)
    return {"roots": roots, "facings": f, "fixed": np.asarray(fixed, bool),
            "start_roots": roots[:, :2].copy(), "start_facings": f.copy()}


def _capsule_proxies(seg, r, frames):
    """A vertical capsule's proxy: one circle of radius r at the root, in every band."""
    return {j: BodyProxy(seg["roots"][j][None, :2].copy(), np.array([r]), np.array([3]))
            for j in frames}


def _head_on(m, r):
    """A walks +x, B walks -x 1 cm beside A's line, both ends fixed: ``(a, b, free frames,
    A's capsule proxies, B's)``."""
    fixed = [True] + [False] * (m - 1) + [True]
    a = _segment(_walk((-1.0, 0.0), (1.0, 0.0), m), (1, 0), fixed)
    b = _segment(_walk((1.0, -0.01), (-1.0, -0.01), m), (-1, 0), fixed)
    free = range(1, m)
    return a, b, free, _capsule_proxies(a, r, free), _capsule_proxies(b, r, free)


def _gap_at(res, seg_a, seg_b, pa, pb, j):
    return proxy_gaps(pa[j], (seg_a["roots"][j], seg_a["facings"][j], res.paths["A"].roots[j],
                              res.paths["A"].facings[j]),
                      pb[j], (seg_b["roots"][j], seg_b["facings"][j], res.paths["B"].roots[j],
                              res.paths["B"].facings[j]))


def test_capsules_walking_head_on_pass_by_at_exactly_the_clearance():
    """A walks +x, B walks -x 1 cm beside A's line; unedited they pass through each other at
    frame 10. Constrained, the paths bend; every frame keeps the clearance and the closest frame
    has the proxies exactly `clearance` apart (the constraint is active there). The problem is
    symmetric under the half turn about (0, -0.005) that swaps A and B, so at frame 10 the two
    roots sit at x = 0, symmetric about y = -0.005, 2 r + clearance apart."""
    m, r, clear = 20, 0.2, 0.05
    a, b, free, pa, pb = _head_on(m, r)
    before = min(np.linalg.norm(a["roots"][j, :2] - b["roots"][j, :2]) for j in free)
    assert before < 0.02
    res = joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, {j: clear for j in free},
                      options=PathOptions())
    assert res.success, res.status
    gaps = [_gap_at(res, a, b, pa, pb, j) for j in free]
    assert min(gaps) >= clear - 1e-6
    assert min(gaps) == pytest.approx(clear, abs=1e-6)
    ca, cb = res.paths["A"].roots[10, :2], res.paths["B"].roots[10, :2]
    assert np.linalg.norm(ca - cb) == pytest.approx(2 * r + clear, abs=1e-5)
    assert ca[0] == pytest.approx(0.0, abs=1e-5) and cb[0] == pytest.approx(0.0, abs=1e-5)
    assert 0.5 * (ca[1] + cb[1]) == pytest.approx(-0.005, abs=1e-5)
    for p in res.paths.values():  # the fixed ends stay where the key segments put them
        assert np.allclose(p.roots[[0, m], :2], a["roots"][[0, m], :2]) or \
            np.allclose(p.roots[[0, m], :2], b["roots"][[0, m], :2])
    assert res.objective > 0


def test_joint_solver_without_the_lagrangian_gradient_solves_to_the_bit(monkeypatch):
    """The joint NLP built with `mhvcsp.paths.NLPSOL_OPTIONS` (no ``nlp_grad``) and with
    CasADi's defaults: the same paths bit for bit, obstacles (parameters) included."""
    import mhvcsp.collisions as collisions

    m, r, clear = 12, 0.2, 0.04
    a, b, free, pa, pb = _head_on(m, r)
    still = {j: BodyProxy(np.array([[0.0, 0.6]]), np.array([r]), np.array([3])) for j in free}
    pairs = {**{("A", "B", j): clear for j in free}, **{("A", "C@fixed", j): clear for j in free}}

    def run():
        return joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, pairs, options=PathOptions(),
                           obstacles={"C@fixed": still})

    lean = run()
    defaults = {k: v for k, v in collisions.NLPSOL_OPTIONS.items()
                if k not in ("no_nlp_grad", "calc_lam_p")}
    monkeypatch.setattr(collisions, "NLPSOL_OPTIONS", defaults)
    full = run()
    assert lean.success and lean.iterations == full.iterations
    for name in ("A", "B"):
        assert np.array_equal(lean.paths[name].roots, full.paths[name].roots)
        assert np.array_equal(lean.paths[name].facings, full.paths[name].facings)


def test_tail_that_collides_when_carried_bends():
    """After the last key segment A stands still and B walks through it: carried rigidly (the
    paper's optimum, f = 0) they overlap; with the constraints the tail bends, its first frame
    stays fixed and every frame keeps the clearance."""
    m, r, clear = 16, 0.2, 0.03
    fixed = [True] + [False] * m
    a = _segment(_walk((0.0, 0.0), (0.0, 0.0), m), (1, 0), fixed)
    b = _segment(_walk((1.2, 0.05), (-1.0, 0.05), m), (-1, 0), fixed)
    carried = carry_path(b["roots"], b["facings"], edit=[0.0, 0.0, 0.0])
    assert carried.objective == pytest.approx(0.0, abs=1e-20)
    free = range(1, m + 1)
    dist = [np.linalg.norm(carried.roots[j, :2] - a["roots"][j, :2]) for j in free]
    assert min(dist) < 2 * r  # carried rigidly, B walks through A
    pa, pb = _capsule_proxies(a, r, free), _capsule_proxies(b, r, free)
    res = joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, {j: clear for j in free},
                      options=PathOptions())
    assert res.success, res.status
    assert min(_gap_at(res, a, b, pa, pb, j) for j in free) >= clear - 1e-6
    assert np.allclose(res.paths["B"].roots[0, :2], b["roots"][0, :2])
    assert np.allclose(res.paths["A"].roots[0, :2], a["roots"][0, :2])
    assert res.objective > 0


def test_the_pair_form_of_the_constraints_is_the_two_actor_form():
    """Naming the pair ``(A, B, frame)`` builds the same NLP as the two-actor form by frame:
    bit-identical paths."""
    m, r, clear = 12, 0.2, 0.04
    a, b, free, pa, pb = _head_on(m, r)
    px = {"A": pa, "B": pb}
    old = joint_paths({"A": a, "B": b}, px, {j: clear for j in free}, options=PathOptions())
    new = joint_paths({"A": a, "B": b}, px, {("A", "B", j): clear for j in free},
                      options=PathOptions())
    for x in "AB":
        assert np.array_equal(old.paths[x].roots, new.paths[x].roots)
        assert np.array_equal(old.paths[x].facings, new.paths[x].facings)
    assert new.gaps == {("A", "B", j): old.gaps[j] for j in free}
    with pytest.raises(ValueError, match="name the pair"):
        joint_paths({"A": a, "B": b, "C": a}, px, {1: clear}, options=PathOptions())


def test_three_capsules_two_transitions_pass_a_standing_third():
    """A walks +x through the origin (frames 0..20); B walks +y through it over frames 4..16 of
    the same clock (its own 0..12, `offset` 4); C stands at the origin (an obstacle, already
    placed). Unedited, all three meet at frame 10. Solved together, every constrained frame keeps
    the clearance between every pair, checked in closed form on the capsules' circles
    (``|c_i - c_j| - 2 r``), and the fixed ends stay."""
    r, clear = 0.2, 0.05
    m_a, m_b, off_b = 20, 12, 4
    a = _segment(_walk((-1.0, 0.0), (1.0, 0.0), m_a), (1, 0), [True] + [False] * (m_a - 1) + [True])
    b = _segment(_walk((0.02, -0.7), (0.02, 0.7), m_b), (0, 1),
                 [True] + [False] * (m_b - 1) + [True])
    b["offset"] = off_b
    c_xy = np.array([0.0, 0.01])
    t_a, t_b = range(1, m_a), range(off_b + 1, off_b + m_b)
    pa = {t: BodyProxy(a["roots"][t][None, :2].copy(), np.array([r]), np.array([3])) for t in t_a}
    pb = {t: BodyProxy(b["roots"][t - off_b][None, :2].copy(), np.array([r]), np.array([3]))
          for t in t_b}
    pc = {t: BodyProxy(c_xy[None].copy(), np.array([r]), np.array([3])) for t in t_a}
    assert np.linalg.norm(a["roots"][10, :2] - c_xy) < 0.02
    assert np.linalg.norm(b["roots"][10 - off_b, :2] - c_xy) < 0.03
    cons = {**{("A", "C", t): clear for t in t_a}, **{("B", "C", t): clear for t in t_b},
            **{("A", "B", t): clear for t in t_b}}
    res = joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, cons, options=PathOptions(),
                      obstacles={"C": pc})
    assert res.success, res.status
    ra, rb = res.paths["A"].roots[:, :2], res.paths["B"].roots[:, :2]
    assert len(rb) == m_b + 1
    for t in t_a:
        assert np.linalg.norm(ra[t] - c_xy) - 2 * r >= clear - 1e-6, t
        assert res.gaps[("A", "C", t)] == pytest.approx(np.linalg.norm(ra[t] - c_xy) - 2 * r)
    for t in t_b:
        assert np.linalg.norm(rb[t - off_b] - c_xy) - 2 * r >= clear - 1e-6, t
        assert np.linalg.norm(ra[t] - rb[t - off_b]) - 2 * r >= clear - 1e-6, t
    # some constraint is active: the detours are no longer than they must be
    assert min(min(res.gaps.values()) - clear, 1.0) == pytest.approx(0.0, abs=1e-5)
    assert np.allclose(ra[[0, m_a]], a["roots"][[0, m_a], :2])
    assert np.allclose(rb[[0, m_b]], b["roots"][[0, m_b], :2])
    with pytest.raises(ValueError, match="outside the window"):
        joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, {("B", "C", 2): clear},
                    options=PathOptions(), obstacles={"C": pc})


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000))
def test_every_optimised_frame_keeps_the_clearance(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(4, 12))
    clear = float(rng.uniform(0.0, 0.05))
    head = rng.uniform(-1, 1, 2)
    fixed = [True] + [False] * (m - 1) + [bool(rng.integers(0, 2))]
    a = _segment(_walk(head, -head, m), head / np.linalg.norm(head), fixed)
    b = _segment(_walk(-head + rng.uniform(-0.05, 0.05, 2), head, m), -head / np.linalg.norm(head),
                 fixed)
    free = [j for j in range(m + 1) if not fixed[j]]

    def proxies(seg):
        k = int(rng.integers(1, 4))
        out = {}
        offsets = rng.uniform(-0.1, 0.1, (k, 2))
        radii = rng.uniform(0.05, 0.15, k)
        bands = rng.integers(0, 2, k)
        for j in free:
            out[j] = BodyProxy(seg["roots"][j, :2] + offsets, radii, bands)
        return out

    pa, pb = proxies(a), proxies(b)
    res = joint_paths({"A": a, "B": b}, {"A": pa, "B": pb}, {j: clear for j in free},
                      options=PathOptions())
    if not res.success:
        pytest.skip(f"IPOPT: {res.status}")  # infeasible draws are reported, not kept apart
    for j in free:
        assert _gap_at(res, a, b, pa, pb, j) >= clear - 1e-6
        assert res.gaps[j] >= clear - 1e-6
    for p in res.paths.values():
        assert np.allclose(np.linalg.norm(p.facings, axis=1), 1.0)


# ---------------------------------------------------------------------------------------------
# end to end
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_edit_of_the_demo_capture_has_no_overlapping_frame(tmp_path):
    """Seed 3 of the demo capture walks the bodies into each other in a transitional segment
    (measured before the prevention: 28 cm^3 at frame 124 of T3; seed 2 did so in the tail with
    the demo's earlier dodge and punch designs); the edit keeps every timeline frame within
    5 cm^3 and says so."""
    from mhvcsp.cli import main

    data, out = tmp_path / "data", tmp_path / "run"
    assert main(["-q", "synth", "--out", str(data), "--size", "demo", "--seed", "3"]) == 0
    assert main(["-q", "edit", str(data / "edit.toml"), "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    frames = result["metrics"]["frames"]
    assert frames["unit"] == "m3" and len(frames["volume_m3"]) == result["frames"]
    assert frames["summary"]["collision_free"]
    assert max(frames["volume_m3"]) <= 5e-6
    assert result["collisions"], "T3 overlapped before the prevention; it must be reported"
    for c in result["collisions"]:
        assert c["collision_free"] and c["objective"]["increase"] >= 0
