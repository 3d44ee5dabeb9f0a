"""Quality metrics of a finished edit (the ``"metrics"`` table of result.json).

Per key segment: the contact found by rays at the chosen placement (contact points, label
pairs, penetration depth and gap, and whether the frame meshes at the key frame really touch), the interpenetration volume of every forbidden
pair per frame (zero when fidelity holds), and, when the script's folder has the
``ground_truth.json`` of `mhvcsp synth`, the error of the chosen placement against the truth
and whether the truth is in the solution group, and whether the chain of the truth is one of
the chains the DP found equally good (`truth_chain`). Per transitional segment: the jump left (empty
segments), and the acceleration and velocity errors against the original motion beside those of
plain linear interpolation between the key-segment edits.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .volumes.mhv import MHV, unpack_frames as _bits
from .volumes.voxel import voxel_keys as _keys

__all__ = ["quality_metrics", "dynamics_summary", "overlap_per_frame", "contact_summary", "truth_comparison",
           "truth_chain"]


def dynamics_summary(transitional: list) -> dict:
    """``metrics.dynamics``: the transitional paths between two key segments against linear
    interpolation of the key edits. The path NLP minimises eq. 19 (`objective`, acceleration
    and velocity terms weighted by ``delta``), so a path solved alone never exceeds linear
    interpolation's objective; linear interpolation keeps the accelerations almost exactly
    (its edit is affine in time), so its ``acceleration_rms`` is the floor, not a bar. A path
    re-solved to keep the bodies apart (``method`` ``ipopt-collisions``) is compared with a
    linear interpolation that walks through the other actor."""
    rows = [t for t in transitional if "linear" in t]
    alone = [t for t in rows if t["method"] != "ipopt-collisions"]
    apart = [t for t in rows if t["method"] == "ipopt-collisions"]
    tol = 1e-12

    def worst(items, key):
        return max((float(t[key]) for t in items), default=0.0)

    return {"paths": len(rows),
            "objective_at_most_linear": sum(t["objective"] <= t["linear"]["objective"] + tol
                                            for t in rows),
            "acceleration_at_most_linear": sum(
                t["acceleration_rms"] <= t["linear"]["acceleration_rms"] + tol for t in rows),
            "solved_alone": {"paths": len(alone), "objective_at_most_linear": sum(
                t["objective"] <= t["linear"]["objective"] + tol for t in alone),
                "worst_acceleration_rms": worst(alone, "acceleration_rms")},
            "kept_apart": {"paths": len(apart), "segments": sorted({t["name"] for t in apart}),
                           "worst_acceleration_rms": worst(apart, "acceleration_rms"),
                           "worst_velocity_rms": worst(apart, "velocity_rms")},
            "unit": "m/frame^2 (acceleration), m/frame (velocity)"}


def _match(a: MHV, b: MHV, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(ia, ib)`` of every pair with ``b.ijk - a.ijk`` in `offsets`."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lo = np.minimum(a.ijk.min(0), b.ijk.min(0)).astype(np.int64) - 2
    hi = np.maximum(a.ijk.max(0), b.ijk.max(0)).astype(np.int64) + 2
    ext = hi - lo + 1
    kb = _keys(b.ijk, lo, ext)
    order = np.argsort(kb, kind="stable")
    kb_sorted = kb[order]
    ia_all, ib_all = [], []
    for d in np.asarray(offsets, dtype=np.int64):
        ka = _keys(a.ijk.astype(np.int64) + d, lo, ext)
        pos = np.searchsorted(kb_sorted, ka)
        pos = np.minimum(pos, len(kb_sorted) - 1)
        hit = kb_sorted[pos] == ka
        ia_all.append(np.flatnonzero(hit))
        ib_all.append(order[pos[hit]])
    return np.concatenate(ia_all), np.concatenate(ib_all)


def overlap_per_frame(a: MHV, b: MHV) -> np.ndarray:
    """(tau,) int: voxels occupied by both `a` and `b` at each frame."""
    ia, ib = _match(a, b, np.zeros((1, 3), np.int64))
    if len(ia) == 0:
        return np.zeros(a.tau, dtype=np.int64)
    both = _bits(a.frames[ia] & b.frames[ib], a.tau)
    return both.sum(axis=0).astype(np.int64)


def _label_name(bits: int) -> str:
    """A boundary voxel's labels as one name: start, end, start+end or lateral."""
    return {1: "start", 2: "end", 3: "start+end"}.get(int(bits) & 3, "lateral")


def contact_summary(problem, interaction, pose, *, plan=None, positions: int = 8) -> dict:
    """Contact at `pose` by rays (`mhvcsp.geometry.rays.surface_contact`): from every exposed
    face of A's interest surface along its normal, both ways, onto B's placed interest surface,
    within ``e_c`` of the voxel centres (faces at most ``e_c - p`` apart: the pairs the
    interaction constraint judged). ``points``: faces in contact, ``positions``: a few of them (metres, A's
    capture coordinates, deepest first), ``labels``: faces per label pair, the largest
    penetration depth and the smallest gap (metres). With the `plan`, ``mesh_check`` asks the
    same of the frame meshes at the key frame of the contact (`mesh_contact`, within ``e_c``):
    ``real`` is False when the contact exists only at voxel resolution."""
    from .geometry.rays import surface_contact
    from .volumes.surface import labelled_surface

    e_t, e_c = interaction.tol.frames, interaction.tol.contact_radius(problem.pitch)
    a = problem.A.part(interaction.parts[0])
    b = problem.placed(interaction.parts[1], pose)
    # voxels in contact have centres within e_c: along a normal, faces within e_c - p
    reach = max(0.0, e_c - problem.pitch)
    c = surface_contact(labelled_surface(a, frames_tol=e_t), labelled_surface(b, frames_tol=e_t),
                        reach=reach)
    order = np.argsort(c.gap, kind="stable")[:positions]
    names = np.array([f"{_label_name(x)}&{_label_name(y)}" for x, y in zip(c.label_a, c.label_b)])
    kinds, counts = np.unique(names, return_counts=True) if len(c) else ([], [])
    labels = {str(k): int(n) for k, n in zip(kinds, counts)}
    out = {"method": "rays", "points": len(c),
           "positions": [[round(float(v), 5) for v in q] for q in c.points[order]],
           "labels": labels, "largest_penetration_m": round(c.largest_penetration, 6),
           "smallest_gap_m": None if c.smallest_gap is None else round(c.smallest_gap, 6),
           "e_c_m": e_c, "reach_m": reach}
    if len(c):
        both = _bits(a.frames[c.row_a] & b.frames[c.row_b], problem.tau)
        per = both.sum(axis=0)
        f = np.flatnonzero(per)
        out["frames"] = [int(f.min()), int(f.max())] if len(f) else []
        never = getattr(getattr(interaction, "type", None), "mode", None) == "never"
        if len(f) and not never:   # the frame where most contact faces are occupied by both
            fa = fb = int(np.flatnonzero(per == per.max())[-1])
        else:            # "never" (or no common frame): A's arrival, B's departure
            k = int(order[0])
            fa, fb = int(a.t_start[c.row_a[k]]), int(b.t_end[c.row_b[k]])
        if plan is not None:
            out["mesh_check"] = _mesh_check(plan, problem, interaction, pose, fa, fb, e_c)
    return out


def _mesh_check(plan, problem, interaction, pose, fa: int, fb: int, e_c: float) -> dict:
    """Rays between the interest parts' frame meshes (B placed at `pose`) at normalised frames
    `fa` of A and `fb` of B."""
    import trimesh

    from .geometry.placement import place_points
    from .geometry.rays import mesh_contact

    seg = plan.timeline.key(problem.name)
    ka, kb = int(seg.frames["A"][fa]), int(seg.frames["B"][fb])
    ma = plan.actors["A"].mesh(ka, interaction.parts[0])
    mb = plan.actors["B"].mesh(kb, interaction.parts[1])
    mb = trimesh.Trimesh(place_points(np.asarray(mb.vertices), pivot=problem.pivot, pose=pose),
                         np.asarray(mb.faces), process=False)
    hits, smallest = mesh_contact(ma, mb, reach=e_c)
    return {"frame_A": fa, "frame_B": fb, "source_frame_A": ka, "source_frame_B": kb,
            "rays_hit": hits, "smallest_distance_m": None if smallest is None
            else round(smallest, 6), "real": hits > 0}


def truth_comparison(result) -> list | None:
    """Chosen placement against ``ground_truth.json`` beside the script, or None."""
    found = _truth_rows(result)
    return None if found is None else found[0]


def _truth_rows(result, refined: bool = False) -> tuple[list, list] | None:
    """``(rows, nearest)``: the `truth_comparison` rows, and per compared key segment the row
    of its solution group nearest the truth when the truth is in the group (else None); with
    `refined`, of the refined groups and their grid (when the edit refined)."""
    path = Path(result.plan.script.base_dir) / "ground_truth.json"
    if not path.exists():
        return None
    try:
        truth = {k["name"]: k for k in json.loads(path.read_text())["key"]}
    except (ValueError, KeyError, TypeError):
        return None
    step = float(result.plan.script.grid.step_xy)
    step_deg = float(result.plan.script.grid.step_deg)
    searches = result.searches
    if refined and getattr(result, "refined", None) is not None:
        from .search.refine import FACTOR

        searches, step, step_deg = result.refined, step / FACTOR, step_deg / FACTOR
    rows, nearest = [], []
    for i, s in enumerate(searches):
        t = truth.get(s.name)
        if t is None:
            nearest.append(None)
            continue
        x, y, phi = (float(v) for v in result.choice.poses[i])
        dphi = (phi - float(t["phi"]) + 180.0) % 360.0 - 180.0
        g = s.group
        gd = np.hypot(g.x - t["x"], g.y - t["y"])
        gphi = np.abs((g.phi - float(t["phi"]) + 180.0) % 360.0 - 180.0)
        near = (gd <= step * np.sqrt(2) + 1e-9) & (gphi <= step_deg + 1e-9)
        score = np.where(near, (gd / step) ** 2 + (gphi / step_deg) ** 2, np.inf)
        nearest.append(int(np.argmin(score)) if near.any() else None)
        rows.append({
            "name": s.name,
            "error_mm": round(float(np.hypot(x - t["x"], y - t["y"]) * 1000.0), 3),
            "error_deg": round(abs(dphi), 4),
            "truth_in_group": bool(near.any()),
        })
    return rows, nearest


def truth_chain(result) -> dict | None:
    """The DP's objective at the truth: is the true placement one of the equally good chains?

    With every key segment's truth in its group, the chain of the group solutions nearest the
    truth is scored by the objective the edit used. ``{"cost", "optimum", "tie",
    "equally_good", "grid_bound", "within_grid_bound"}`` (m^2): `equally_good` is ``cost <=
    optimum + tie``, i.e. nothing in the objective prefers the chosen chain to the truth.
    `grid_bound` is what rounding an exact constant rigid edit to the grid can cost the relative
    objective, ``sum_i (sqrt(2) step_xy + radians(step_deg / 2) |dC_i|)^2`` over consecutive key
    segments (`dC_i` the moving actor's root displacement): each key's pose moves by at most
    ``step_xy / sqrt(2)`` and the rotation by ``step_deg / 2``. `within_grid_bound` says
    whether the truth's chain is within it of the optimum. None without a ground truth, or when
    a key's truth is not in its group (see ``truth_in_group``).
    """
    from .choice import evaluate_choice

    found = _truth_rows(result, refined=True)
    if found is None or len(found[1]) != len(result.searches) or None in found[1]:
        return None
    choice, problems = result.choice, result.problems
    searches = result.searches if getattr(result, "refined", None) is None else result.refined
    roots_A = np.stack([p.A.root for p in problems])
    roots_B = np.stack([p.B.root for p in problems])
    cost = evaluate_choice(np.asarray(found[1], dtype=np.int64), [s.group for s in searches],
                           roots_A, roots_B, np.stack([p.A.facing for p in problems]),
                           np.stack([p.B.facing for p in problems]), lam=choice.objective.lam,
                           anchor=choice.anchor, objective=result.objective).total
    eg = choice.equally_good or {}
    optimum, tie = float(eg.get("optimum", choice.cost)), float(eg.get("tie", 0.0))
    grid = result.plan.script.grid
    fine = 1 if getattr(result, "refined", None) is None else 4
    roots = roots_B if choice.anchor == "A" else roots_A
    dC = np.linalg.norm(np.diff(roots[:, :2], axis=0), axis=1)
    bound = float(np.sum((np.sqrt(2.0) * float(grid.step_xy) / fine
                          + np.radians(float(grid.step_deg) / fine / 2.0) * dC) ** 2))
    return {"cost": float(cost), "optimum": optimum, "tie": tie,
            "equally_good": bool(cost <= optimum + tie + 1e-12),
            "grid_bound": bound, "within_grid_bound": bool(cost <= optimum + bound + 1e-12)}


def quality_metrics(result) -> dict:
    """The metrics table of result.json for an `mhvcsp.edit.EditResult`."""
    from .constraints import Fidelity, Interaction
    from .geometry.placement import Pose

    keys = []
    for i, problem in enumerate(result.problems):
        x, y, phi = (float(v) for v in result.choice.poses[i])
        pose = Pose(x, y, phi)
        entry: dict = {"name": problem.name}
        inter = next((c for c in problem.constraints if isinstance(c, Interaction)), None)
        if inter is not None:
            entry["contact"] = contact_summary(problem, inter, pose, plan=result.plan)
        fid = next((c for c in problem.constraints if isinstance(c, Fidelity)), None)
        pairs = fid.pairs if fid is not None else (("body", "body"),)
        vol = np.zeros(problem.tau)
        for pa, pb in pairs:
            try:
                a, b = problem.A.part(pa), problem.placed(pb, pose)
            except KeyError:
                continue
            vol = vol + overlap_per_frame(a, b) * problem.pitch ** 3
        entry["interpenetration_m3"] = {"pairs": [list(p) for p in pairs],
                                        "max": float(vol.max(initial=0.0)),
                                        "per_frame": [float(v) for v in vol]}
        keys.append(entry)
    trans = []
    for tr in result.transitional:
        p, base = tr.path, tr.baseline
        item = {"name": tr.segment.name, "actor": tr.actor, "method": p.method,
                "jump_m": float(p.jump_distance), "jump_deg": float(p.jump_deg),
                "acceleration_rms": float(p.metrics.acceleration_rms),
                "velocity_rms": float(p.metrics.velocity_rms)}
        if base is not None:
            item["objective"] = float(p.objective)
            item["linear"] = {"objective": float(base.objective),
                              "acceleration_rms": float(base.metrics.acceleration_rms),
                              "velocity_rms": float(base.metrics.velocity_rms)}
        trans.append(item)
    out = {"key": keys, "transitional": trans, "dynamics": dynamics_summary(trans)}
    if getattr(result, "check", None) is not None:
        out["frames"] = result.check.to_json()  # every timeline frame (mhvcsp.overlap)
    truth = truth_comparison(result)
    if truth is not None:
        out["truth"] = truth
        chain = truth_chain(result)
        if chain is not None:
            out["truth_chain"] = chain
    return out
