"""`mhvcsp explain`: why a placement of B is (not) a solution, and the nearest one that is.

`explain(plan, key, pose)` evaluates every constraint of one key segment at one pose of B (on or
off the grid) and says, per constraint, whether it holds and why, with the figure that matters:
the contact gap beyond ``e_c`` (mm), the overlap of a forbidden pair (voxels, cm^3, frames), the
angle outside a visual cone (degrees), the distance outside a bound. It then finds the nearest
solution of the key's solution group (from the disk cache when present, else by searching) in
grid steps, counting one step of x, of y and of rotation alike with the rotation axis circular
(the margin metric of METHOD.md section 7), and walks the straight line in pose space from that
solution back to the pose to find the constraint that is the last to fail.

The verdicts are computed here with vectorised voxel keys (fast enough for one pose in well
under a second on the paper workload); they decide exactly as the reference ``holds`` of each
constraint (`mhvcsp.constraints`), which ``tests/test_explain.py`` checks. ``reference=True``
also asks the slow reference evaluation for its verdicts and sentences.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputNotFoundError, MhvcspError, ScriptError, suggest
from .geometry.placement import Pose

__all__ = ["explain", "Explanation", "Verdict", "Nearest", "truth_pose", "chosen_pose", "parse_pose", "key_index",
           "PoseError", "Evaluator", "explain_command", "explain_run", "RunPose", "POSE_PLACEHOLDER"]


class PoseError(MhvcspError, ValueError):
    """A pose given on the command line or to `explain` is malformed."""


# ---------------------------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Verdict:
    """One constraint at one pose.

    Attributes
    ----------
    name : str
        The constraint (``interaction``, ``fidelity``, ``visibility``, ``bounds``).
    holds : bool
    reason : str
        One sentence, naming the figure (frames, parts, how far from holding).
    figures : dict
        The numbers of the sentence (JSON-ready), e.g. ``{"gap_mm": 15.0, "beyond_mm": 5.0}``.
    reference : str or None
        The reference evaluation's sentence, when it was asked for.
    """

    name: str
    holds: bool
    reason: str
    figures: dict = field(default_factory=dict, compare=False)
    reference: str | None = None

    def to_dict(self) -> dict:
        out = {"constraint": self.name, "holds": self.holds, "reason": self.reason,
               "figures": self.figures}
        if self.reference is not None:
            out["reference"] = self.reference
        return out


@dataclass(frozen=True)
class Nearest:
    """The solution of the group nearest a pose, and the way to it.

    Attributes
    ----------
    pose : Pose
    grid : (k, i, j)
        Its grid indices.
    steps : float
        Distance in grid steps (x, y in ``step_xy``, rotation in ``step_deg``, circular).
    metres : float
        Horizontal distance of B's root, metres.
    degrees : float
        Rotation difference, degrees in [0, 180].
    last_to_fail : tuple of str
        The constraints failing at the sample of the straight line nearest the solution where
        anything fails (walking from the solution back to the pose); empty if none fails.
    last_fail_steps : float or None
        How far from the solution that sample is, grid steps.
    samples : int
        Line samples evaluated.
    """

    pose: Pose
    grid: tuple
    steps: float
    metres: float
    degrees: float
    last_to_fail: tuple = ()
    last_fail_steps: float | None = None
    samples: int = 0

    def to_dict(self) -> dict:
        return {"x": self.pose.x, "y": self.pose.y, "phi": self.pose.phi,
                "grid": dict(zip("kij", (int(v) for v in self.grid))),
                "steps": round(self.steps, 6), "metres": round(self.metres, 6),
                "degrees": round(self.degrees, 6), "last_to_fail": list(self.last_to_fail),
                "last_fail_steps": None if self.last_fail_steps is None
                else round(self.last_fail_steps, 6),
                "samples": self.samples}


@dataclass(frozen=True)
class Explanation:
    """Every constraint of a key segment at one pose, and the nearest solution.

    ``str()`` is what ``mhvcsp explain`` prints, `to_dict` what ``--json`` writes.

    Attributes
    ----------
    key : str
    pose : Pose
    source : str
        Where the pose came from (``"given"``, ``"ground truth"``, ``"chosen"``).
    relative : (L, theta_A, theta_B)
        Metres, degrees.
    grid : (k, i, j) float
        The pose in grid units (whole numbers when on the grid).
    verdicts : tuple of Verdict
        In the key's constraint order.
    group_size : int
        Solutions in the key's group.
    in_group : bool or None
        For a pose on the grid, whether the group holds it; None off the grid.
    nearest : Nearest or None
        None for an empty group.
    seconds : dict
        Wall-clock seconds per stage (``load``, ``evaluate``, ``nearest``, ``line``).
    between : (str, str)
        The key's two actors; the pose places the second in the first's coordinates.
    """

    key: str
    pose: Pose
    source: str
    relative: tuple
    grid: tuple
    verdicts: tuple
    group_size: int
    in_group: bool | None
    nearest: Nearest | None
    seconds: dict = field(default_factory=dict, compare=False)
    between: tuple = ("A", "B")

    @property
    def holds(self) -> bool:
        """Every constraint holds: the pose is a solution."""
        return all(v.holds for v in self.verdicts)

    @property
    def failing(self) -> tuple:
        return tuple(v.name for v in self.verdicts if not v.holds)

    def to_dict(self) -> dict:
        L, ta, tb = self.relative
        return {
            "key": self.key, "source": self.source,
            "pose": {"x": self.pose.x, "y": self.pose.y, "phi": self.pose.phi},
            "relative": {"L": L, "theta_A": ta, "theta_B": tb},
            "grid": dict(zip("kij", (round(float(v), 6) for v in self.grid))),
            "holds": self.holds, "failing": list(self.failing),
            "constraints": [v.to_dict() for v in self.verdicts],
            "solutions": self.group_size, "in_group": self.in_group,
            "nearest": None if self.nearest is None else self.nearest.to_dict(),
            "seconds": {k: round(v, 6) for k, v in self.seconds.items()},
        }

    def __str__(self) -> str:
        p = self.pose
        L, ta, tb = self.relative
        k, i, j = self.grid
        on = all(abs(v - round(v)) < 1e-6 for v in self.grid)
        where = (f"grid pose k={round(k)} i={round(i)} j={round(j)}, "
                 + ("in the group" if self.in_group else "not in the group")) if on else \
            f"off the grid, at k={k:.2f} i={i:.2f} j={j:.2f}"
        lines = [f"key {self.key}: {self.between[1]} at x={p.x:.4f} m y={p.y:.4f} m phi={p.phi:.2f} deg "
                 f"({self.source}; {where}); L={L:.3f} m, theta_A={ta:.1f} deg, "
                 f"theta_B={tb:.1f} deg"]
        width = max([len(v.name) for v in self.verdicts] + [5])
        for v in self.verdicts:
            lines.append(f"  {v.name:<{width}}  {'holds' if v.holds else 'FAILS'}  {v.reason}")
            if v.reference is not None:
                lines.append(f"  {'':<{width}}  (reference: {v.reference})")
        lines.append("  -> a solution: every constraint holds" if self.holds else
                     f"  -> not a solution: {', '.join(self.failing)} "
                     f"{'fails' if len(self.failing) == 1 else 'fail'}")
        n = self.nearest
        if n is None:
            lines.append("no solution in the group: the key segment has none to compare with")
        else:
            q = n.pose
            if n.steps < 1e-6:
                lines.append(f"the pose is one of the {self.group_size:,} solutions of the group "
                             f"(k={n.grid[0]} i={n.grid[1]} j={n.grid[2]})")
                return "\n".join(lines)
            lines.append(
                f"nearest of the {self.group_size:,} solutions: x={q.x:.4f} m y={q.y:.4f} m "
                f"phi={q.phi:.2f} deg (k={n.grid[0]} i={n.grid[1]} j={n.grid[2]}), "
                f"{n.steps:.2f} grid steps away ({n.metres * 1000:.1f} mm, {n.degrees:.2f} deg)")
            if n.last_to_fail:
                lines.append(
                    f"  on the straight line to it, the last to fail is "
                    f"{' and '.join(n.last_to_fail)}, {n.last_fail_steps:.2f} grid steps before "
                    f"the solution ({n.samples} line sample{'s' if n.samples != 1 else ''})")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the fast evaluation of one pose
# ---------------------------------------------------------------------------------------------
_OFF = 1 << 20


def _keys(ijk: np.ndarray) -> np.ndarray:
    """int64 keys of voxel indices ``(n, 3)``, ordered like the lexicographic ``(i, j, k)``."""
    v = np.asarray(ijk, dtype=np.int64) + _OFF
    return (v[:, 0] << 42) | (v[:, 1] << 21) | v[:, 2]


def _lookup(sorted_keys: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Row of every query key in `sorted_keys`, -1 where absent."""
    if len(sorted_keys) == 0:
        return np.full(len(query), -1, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, query), len(sorted_keys) - 1)
    return np.where(sorted_keys[pos] == query, pos, -1)


def _frame_bits(words: np.ndarray, tau: int) -> np.ndarray:
    from .volumes.mhv import unpack_frames

    return unpack_frames(np.asarray(words, dtype=np.uint64).reshape(-1, words.shape[-1]), tau)


def _span(frames) -> str:
    """Frames in words: ``"frame 4"``, ``"frames 4-9"``, ``"frames 2, 5-7"``."""
    frames = sorted(int(f) for f in frames)
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:4])
    if len(runs) > 4:
        text += ", ..."
    return ("frame " if len(frames) == 1 else "frames ") + text


def _mm(metres: float) -> str:
    """Metres as millimetres in words, ``"15 mm"``, ``"14.1 mm"``."""
    return f"{metres * 1000:.1f}".removesuffix(".0") + " mm"


def _inclusive(first_last) -> tuple[int, int]:
    return int(first_last[0]), int(first_last[1]) + 1


def _part(side: str, part, placed: bool = False) -> str:
    what = "whole actor" if part in (None, "*") else repr(part)
    return f"{side}'s {'placed ' if placed else ''}{what}"


def _nearest_pair(a_centres: np.ndarray, b_centres: np.ndarray) -> tuple[float, int, int]:
    """``(distance, row in a, row in b)`` of the closest pair of points (metres)."""
    from scipy.spatial import cKDTree

    if len(a_centres) == 0 or len(b_centres) == 0:
        return math.inf, -1, -1
    # an upper bound from every 37th point of each, then only the points within that bound of
    # the other set's box can be in the closest pair
    sa, sb = a_centres[::37], b_centres[::37]
    bound = float(cKDTree(sb).query(sa, k=1)[0].min()) + 1e-9
    keep_a = np.flatnonzero(np.all((a_centres >= b_centres.min(0) - bound)
                                   & (a_centres <= b_centres.max(0) + bound), axis=1))
    keep_b = np.flatnonzero(np.all((b_centres >= a_centres.min(0) - bound)
                                   & (b_centres <= a_centres.max(0) + bound), axis=1))
    d, ia, ib = _closest(a_centres[keep_a], b_centres[keep_b])
    return d, int(keep_a[ia]), int(keep_b[ib])


def _closest(a_centres: np.ndarray, b_centres: np.ndarray) -> tuple[float, int, int]:
    from scipy.spatial import cKDTree

    small, large, swap = ((a_centres, b_centres, False) if len(a_centres) <= len(b_centres)
                          else (b_centres, a_centres, True))
    d, idx = cKDTree(large).query(small, k=1)
    r = int(np.argmin(d))
    ia, ib = (int(idx[r]), r) if swap else (r, int(idx[r]))
    return float(d[r]), ia, ib


class Evaluator:
    """Vectorised verdicts of a `KeyProblem`'s constraints at any pose.

    Precomputes A's voxel keys once; every pose places B's parts with `KeyProblem.placed`
    (`mhvcsp.geometry.placement.place_mhv`, the placement the reference uses). ``figures=True``
    adds the figures and the sentence; without them only the verdict is computed (for the many
    poses of a line).
    """

    def __init__(self, problem) -> None:
        self.problem = problem
        self._a: dict = {}

    def _a_part(self, part):
        part = None if part == "*" else part
        if part not in self._a:
            m = self.problem.A.part(part)
            self._a[part] = (m, _keys(m.ijk))
        return self._a[part]

    def evaluate(self, pose: Pose, *, figures: bool = True, stop: bool = False) -> list[Verdict]:
        """One `Verdict` per constraint, in order; with `stop`, up to the first failure."""
        out = []
        from .constraints import Bounds, Fidelity, Interaction, Visibility

        methods = {Interaction: self._interaction, Fidelity: self._fidelity,
                   Visibility: self._visibility, Bounds: self._bounds}
        for c in self.problem.constraints:
            fn = methods.get(type(c))
            if fn is None:  # a constraint this module does not know: ask its reference
                ok = bool(c.holds(self.problem, pose))
                v = Verdict(c.name, ok, c.explain(self.problem, pose) if figures else "")
            else:
                v = fn(c, pose, figures)
            out.append(v)
            if stop and not v.holds:
                break
        return out

    # -- interaction ---------------------------------------------------------------------
    def _interaction(self, c, pose: Pose, figures: bool) -> Verdict:
        from .constraints.interaction import pair_failure

        pr = self.problem
        a, ka = self._a_part(c.parts[0])
        b = pr.placed(c.parts[1], pose)
        p = pr.pitch
        e_c = c.tol.contact_radius(p)
        offsets = c.tol.contact_offsets(p).astype(np.int64)
        n = int(np.abs(offsets).max()) if len(offsets) else 0
        kb = _keys(b.ijk)
        ia = np.zeros(0, np.int64)
        ib = np.zeros(0, np.int64)
        if len(a) and len(b):
            lo, hi = b.bounds[0] - n, b.bounds[1] + n
            cand = np.flatnonzero(np.all((a.ijk >= lo) & (a.ijk <= hi), axis=1))
            if len(cand):
                rows, cols, which = [], [], []
                ijk = a.ijk[cand].astype(np.int64)
                for o, d in enumerate(offsets):
                    hit = _lookup(kb, _keys(ijk + d))
                    sel = hit >= 0
                    rows.append(cand[sel])
                    cols.append(hit[sel])
                    which.append(np.full(int(sel.sum()), o))
                ia, ib, wo = (np.concatenate(x) for x in (rows, cols, which))
                order = np.lexsort((wo, ia))   # the reference's order: A row, then offset
                ia, ib = ia[order], ib[order]
        t = c.type
        pa, pb = _part("A", c.parts[0]), _part("B", c.parts[1], placed=True)
        if len(ia) == 0:
            if not figures:
                return Verdict(c.name, False, "")
            gap, ra, rb = _nearest_pair(a.centers, b.centers)
            if not math.isfinite(gap):
                return Verdict(c.name, False, f"no contact (eq. 3): {pa} or {pb} is empty",
                               {"gap_mm": None})
            fig = {"gap_mm": round(gap * 1000, 3), "e_c_mm": round(e_c * 1000, 3),
                   "beyond_mm": round((gap - e_c) * 1000, 3),
                   "A_voxel": a.ijk[ra].tolist(), "B_voxel": b.ijk[rb].tolist(),
                   "A_frames": [int(a.t_start[ra]), int(a.t_end[ra])],
                   "B_frames": [int(b.t_start[rb]), int(b.t_end[rb])]}
            return Verdict(c.name, False, (
                f"no contact (eq. 3): {pa} and {pb} come no closer than {_mm(gap)} "
                f"(voxel centres; A's occupied at {_span(range(*_inclusive(fig['A_frames'])))}"
                f", B's at {_span(range(*_inclusive(fig['B_frames'])))}), "
                f"{_mm(gap - e_c)} beyond e_c = {_mm(e_c)}"), fig)
        tau = pr.tau
        if t.per_frame:
            both = a.frames[ia] & b.frames[ib]
            covered = np.bitwise_or.reduce(both, axis=0)
            occ = _frame_bits(covered[None, :], tau)[0]
            if t.mode == "sometimes":
                ok = bool(occ.any())
                if not figures:
                    return Verdict(c.name, ok, "")
                if ok:
                    return Verdict(c.name, True, (
                        f"{t.label} holds: {len(ia)} contacting pairs, in contact at "
                        f"{_span(np.flatnonzero(occ))}"), {"pairs": len(ia),
                                                           "frames": np.flatnonzero(occ).tolist()})
                return Verdict(c.name, False, (
                    f"{t.label}: the {len(ia)} contacting pairs of {pa} and {pb} are never "
                    "occupied in both actors at the same frame"), {"pairs": len(ia)})
            missing = np.flatnonzero(~occ)
            ok = len(missing) == 0
            if not figures:
                return Verdict(c.name, ok, "")
            if ok:
                return Verdict(c.name, True, f"{t.label} holds: in contact at all {tau} frames "
                               f"({len(ia)} contacting pairs)", {"pairs": len(ia)})
            f0 = int(missing[0])
            gap, _, _ = _nearest_pair(a.centers[_frame_bits(a.frames, tau)[:, f0]],
                                      b.centers[_frame_bits(b.frames, tau)[:, f0]])
            fig = {"pairs": len(ia), "missing_frames": missing.tolist(),
                   "gap_mm_at_first": None if not math.isfinite(gap) else round(gap * 1000, 3),
                   "e_c_mm": round(e_c * 1000, 3)}
            at = ("one of them is absent" if not math.isfinite(gap) else
                  f"the nearest voxels are {_mm(gap)} apart, {_mm(gap - e_c)} beyond e_c = "
                  f"{_mm(e_c)}")
            return Verdict(c.name, False, (
                f"{t.label}: {pa} and {pb} are out of contact at {len(missing)} of {tau} frames "
                f"({_span(missing)}); at frame {f0} {at}"), fig)
        ts_a, te_a = a.t_start[ia].astype(np.int64), a.t_end[ia].astype(np.int64)
        ts_b, te_b = b.t_start[ib].astype(np.int64), b.t_end[ib].astype(np.int64)
        e = c.tol.frames
        good = t.pairs_ok(ts_a, te_a, ts_b, te_b, tau=tau, frames_tol=e)
        ok = bool(good.all())
        if not figures:
            return Verdict(c.name, ok, "")
        if ok:
            return Verdict(c.name, True, f"{t.label} holds on all {len(ia)} contacting pairs "
                           f"of {pa} and {pb}", {"pairs": len(ia)})
        miss = _frames_missed(t, ts_a, te_a, ts_b, te_b, tau, e)
        bad = np.flatnonzero(~good)
        worst = int(miss[bad].max())
        best = int(bad[np.argmin(miss[bad])])
        va, vb = ia[best], ib[best]
        why = pair_failure(t, (int(ts_a[best]), int(te_a[best])), (int(ts_b[best]), int(te_b[best])),
                          tau, e)
        fig = {"pairs": len(ia), "failing_pairs": len(bad), "frames_missed_min": int(miss[best]),
               "frames_missed_max": worst, "T_end": tau - 1, "e_t": e,
               "A_voxel": a.ijk[va].tolist(), "B_voxel": b.ijk[vb].tolist()}
        return Verdict(c.name, False, (
            f"{t.label} needs {t.condition} (T_end = {tau - 1}, e_t = {e}), but {len(bad)} of "
            f"{len(ia)} contacting pairs of {pa} and {pb} miss it by {int(miss[best])}"
            + (f" to {worst}" if worst != int(miss[best]) else "")
            + f" frame{'s' if worst != 1 else ''} (closest: {why}; A voxel occupied at "
              f"{_span(range(int(a.t_start[va]), int(a.t_end[va]) + 1))} with B voxel at "
              f"{_span(range(int(b.t_start[vb]), int(b.t_end[vb]) + 1))})"), fig)

    # -- fidelity ------------------------------------------------------------------------
    def _fidelity(self, c, pose: Pose, figures: bool) -> Verdict:
        pr = self.problem
        tau = pr.tau
        found = []
        for pa, pb in c.pairs:
            a, ka = self._a_part(pa)
            b = pr.placed(pb, pose)
            rows = _lookup(ka, _keys(b.ijk))
            sel = rows >= 0
            both = a.frames[rows[sel]] & b.frames[sel]
            hit = np.any(both != 0, axis=1)
            if not hit.any():
                continue
            if not figures:
                return Verdict(c.name, False, "")
            per_frame = _frame_bits(both[hit], tau).sum(axis=0)
            frames = np.flatnonzero(per_frame)
            worst = int(np.argmax(per_frame))
            n = int(per_frame[worst])
            found.append({"A": pa, "B": pb, "frames": frames.tolist(), "worst_frame": worst,
                          "voxels": n, "cm3": round(n * pr.pitch ** 3 * 1e6, 3)})
        if not found:
            return Verdict(c.name, True, "fidelity holds: no forbidden pair ever overlaps at "
                           "the same frame", {"pairs": len(c.pairs)})
        text = "; ".join(
            f"{_part('A', f['A'])} and {_part('B', f['B'])} overlap at {len(f['frames'])} of "
            f"{tau} frames ({_span(f['frames'])}), most at frame {f['worst_frame']}: "
            f"{f['voxels']} voxel{'s' if f['voxels'] != 1 else ''} = {f['cm3']:g} cm^3"
            for f in found)
        return Verdict(c.name, False, f"fidelity: {text}", {"overlaps": found})

    # -- visibility ----------------------------------------------------------------------
    def _visibility(self, c, pose: Pose, figures: bool) -> Verdict:
        pr = self.problem
        (apex_a, axis_a), (apex_b, axis_b) = c.cones(pr, pose)
        a = pr.A.whole
        b = pr.placed(None, pose)
        seen = c.sees(pr, pose) if c.occlusion else (None, None)
        res = []
        for n, (viewer, apex, axis, target) in enumerate((("A", apex_a, axis_a, b),
                                                          ("B", apex_b, axis_b, a))):
            sees = seen[n] if c.occlusion else (_quick_sees(apex, axis, c, target)
                                                or c.sees(pr, pose)[n])
            res.append((viewer, sees, apex, axis, target))
        ok = all(r[1] for r in res)
        if not figures:
            return Verdict(c.name, ok, "")
        figs, words = {}, []
        for viewer, sees, apex, axis, target in res:
            other = "B" if viewer == "A" else "A"
            v = target.centers - apex
            d = np.linalg.norm(v, axis=1)
            ang = np.degrees(np.arccos(np.clip((v @ axis) / np.where(d > 0, d, 1.0), -1, 1)))
            if c.max_range is not None:
                ang = np.where(d <= c.max_range, ang, np.inf)
            near = float(ang.min()) if len(ang) else math.inf
            f = {"sees": bool(sees), "nearest_deg": None if not math.isfinite(near)
                 else round(near, 3), "half_angle": c.half_angle}
            if sees:
                pass
            elif not math.isfinite(near):
                dmin = float(d.min()) if len(d) else math.inf
                f["nearest_m"] = round(dmin, 4)
                words.append(f"{other} is out of {viewer}'s range: its nearest voxel is "
                             f"{dmin:.2f} m from {viewer}'s eye, beyond {c.max_range:g} m")
            elif near <= c.half_angle + 1e-9:
                words.append(f"{other} is hidden behind {viewer}'s own volume (its nearest voxel "
                             f"is {near:.1f} deg off {viewer}'s gaze, inside the cone)")
            else:
                f["outside_deg"] = round(near - c.half_angle, 3)
                words.append(f"{other} is outside {viewer}'s cone: its nearest voxel is "
                             f"{near:.1f} deg off {viewer}'s gaze, {near - c.half_angle:.1f} deg "
                             f"outside the half-angle {c.half_angle:g} deg")
            figs[viewer] = f
        if ok:
            return Verdict(c.name, True, (
                f"visibility holds: B is {figs['A']['nearest_deg']:.1f} deg off A's gaze and A "
                f"{figs['B']['nearest_deg']:.1f} deg off B's (half-angle {c.half_angle:g} deg)"),
                figs)
        return Verdict(c.name, False, "visibility: " + " and ".join(words), figs)

    # -- bounds --------------------------------------------------------------------------
    def _bounds(self, c, pose: Pose, figures: bool) -> Verdict:
        values = dict(zip(("L", "theta_A", "theta_B"), self.problem.relative(pose)))
        out, figs = [], {}
        for name in ("L", "theta_A", "theta_B"):
            rng = getattr(c, name)
            if rng is None:
                continue
            v = float(values[name])
            figs[name] = round(v, 6)
            unit = " m" if name == "L" else " deg"
            if v < rng[0]:
                out.append(f"{name} = {v:.4g}{unit} is {rng[0] - v:.3g}{unit} below "
                           f"[{rng[0]:g}, {rng[1]:g}]")
                figs[f"{name}_outside"] = round(rng[0] - v, 6)
            elif v > rng[1]:
                out.append(f"{name} = {v:.4g}{unit} is {v - rng[1]:.3g}{unit} above "
                           f"[{rng[0]:g}, {rng[1]:g}]")
                figs[f"{name}_outside"] = round(v - rng[1], 6)
        if not out:
            return Verdict(c.name, True, "bounds hold: " + ", ".join(
                f"{k} = {v:.4g}" for k, v in figs.items()), figs)
        return Verdict(c.name, False, "bounds: " + " and ".join(out), figs)


def _quick_sees(apex, axis, c, target) -> bool:
    """True when a sample of `target`'s voxel centres lies in the cone (the reference's test,
    `_in_cone` of `mhvcsp.constraints.visibility`, on every 61st voxel): a sure yes, cheaply."""
    pts = target.centers[::61]
    v = pts - apex
    d = np.linalg.norm(v, axis=1)
    inside = (v @ axis) >= np.cos(np.radians(c.half_angle)) * d - 1e-12
    if c.max_range is not None:
        inside &= d <= c.max_range
    return bool(inside.any())


def _frames_missed(t, ts_a, te_a, ts_b, te_b, tau: int, e: int) -> np.ndarray:
    """Per contacting pair, by how many frames it misses the type's condition (0: holds)."""
    if t.mode == "never":
        return np.maximum(0, (te_b - e) - ts_a + 1)
    miss = np.zeros(len(ts_a), dtype=np.int64)
    for label, ts, te in ((t.a, ts_a, te_a), (t.b, ts_b, te_b)):
        if label.value == "start":
            miss = np.maximum(miss, ts - e)
        elif label.value == "end":
            miss = np.maximum(miss, (tau - 1 - e) - te)
    return miss


# ---------------------------------------------------------------------------------------------
# the nearest solution and the line to it
# ---------------------------------------------------------------------------------------------
def _grid_coords(problem, pose: Pose) -> tuple[float, float, float]:
    """``(k, i, j)`` of `pose` in grid units (floats)."""
    c = problem.A.root
    return (pose.phi / float(problem.step_deg), (pose.x - c[0]) / float(problem.step_xy),
            (pose.y - c[1]) / float(problem.step_xy))


def _nearest_row(problem, group, pose: Pose) -> tuple[int, float]:
    """Row of `group` nearest `pose` in grid steps (rotation circular); ties: the first row."""
    s, sd = float(problem.step_xy), float(problem.step_deg)
    dphi = (group.phi - pose.phi + 180.0) % 360.0 - 180.0
    d2 = ((group.x - pose.x) / s) ** 2 + ((group.y - pose.y) / s) ** 2 + (dphi / sd) ** 2
    r = int(np.argmin(d2))
    return r, float(math.sqrt(d2[r]))


def _line(evaluator: Evaluator, start: Pose, goal: Pose, steps: float, per_step: int,
          max_samples: int) -> tuple[tuple, float | None, int]:
    """Walk from `goal` back to `start` in pose space; the constraints failing at the first
    failing sample, its distance from `goal` in grid steps, and the samples evaluated."""
    n = int(min(max_samples, max(1, math.ceil(steps * per_step))))
    dphi = (start.phi - goal.phi + 180.0) % 360.0 - 180.0
    for m in range(1, n + 1):
        s = m / n
        q = Pose(goal.x + s * (start.x - goal.x), goal.y + s * (start.y - goal.y),
                 goal.phi + s * dphi)
        if not all(v.holds for v in evaluator.evaluate(q, figures=False, stop=True)):
            failing = tuple(v.name for v in evaluator.evaluate(q, figures=False) if not v.holds)
            return failing, s * steps, m
    return (), None, n


# ---------------------------------------------------------------------------------------------
# poses from the command line and the ground truth
# ---------------------------------------------------------------------------------------------
def parse_pose(text: str) -> Pose:
    """``"X,Y,PHI"`` (metres, metres, degrees) as a `Pose`; `PoseError` otherwise."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise PoseError(f"pose {text!r} is not X,Y,PHI (metres, metres, degrees), e.g. "
                        "--pose 2.33,1.77,262")
    return Pose(*values)


def _pose_in(path: Path, key: str, what: str, missing: str, field: str | None = None) -> Pose:
    """``x, y, phi`` of key `key` in the ``"key"`` list of the JSON file `path` (of `field`
    of that entry when given)."""
    if not path.exists():
        raise InputNotFoundError(f"{path} does not exist; {missing}")
    try:
        rows = {k["name"]: k for k in json.loads(path.read_text())["key"]}
    except (ValueError, KeyError, TypeError):
        raise ScriptError(f"{path} is not {what}; {missing}") from None
    if key not in rows:
        raise ScriptError(f"{path} has no key segment named {key!r}{suggest(key, rows)}")
    entry = rows[key] if field is None else (rows[key].get(field) or {})
    try:
        return Pose(float(entry["x"]), float(entry["y"]), float(entry["phi"]))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ScriptError(f"{path}: key {key!r} has no numeric x, y, phi") from None


def truth_pose(plan, key: str) -> Pose:
    """The true pose of `key` from ``ground_truth.json`` beside the script (`mhvcsp synth`)."""
    key_index(plan, key)
    return _pose_in(Path(plan.script.base_dir) / "ground_truth.json", key,
                    "a ground_truth.json of mhvcsp synth",
                    "there is no ground truth to read the pose from: give it with --pose X,Y,PHI")


def chosen_pose(run, key: str) -> Pose:
    """The pose an ``mhvcsp edit`` run (its output folder) chose for `key` (``result.json``)."""
    return _pose_in(Path(run) / "result.json", key, "the result.json of 'mhvcsp edit'",
                    "give the folder an 'mhvcsp edit' wrote with --run DIR", field="chosen")


def _between(plan, key) -> tuple:
    """The two actors of key segment `key` (``("A", "B")`` when the plan does not say)."""
    keys = getattr(getattr(plan, "script", None), "keys", None)
    if not keys:
        return ("A", "B")
    return tuple(keys[key_index(plan, key)].between)


def key_index(plan, key) -> int:
    """Index of key segment `key` (name or index) in the script; `ScriptError` naming the
    closest name otherwise."""
    names = [k.name for k in plan.script.keys]
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if not 0 <= int(key) < len(names):
            raise ScriptError(f"key index {key} is outside 0..{len(names) - 1}")
        return int(key)
    if key not in names:
        raise ScriptError(f"{plan.script.source}: no key segment named {key!r}"
                          f"{suggest(str(key), names)}; the script has {', '.join(names)}")
    return names.index(key)


def _as_pose(pose) -> Pose:
    if isinstance(pose, Pose):
        return pose
    if isinstance(pose, str):
        return parse_pose(pose)
    try:
        x, y, phi = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise PoseError(f"pose {pose!r} is not a Pose or (x, y, phi)") from None
    return Pose(x, y, phi)


# ---------------------------------------------------------------------------------------------
# the API
# ---------------------------------------------------------------------------------------------
def explain(plan, key, pose, *, cache=None, workers: int | None = None,
            source: str = "given", reference: bool = False, per_step: int = 8,
            max_samples: int = 4000, problem=None, search=None) -> Explanation:
    """Every constraint of key segment `key` at `pose`, and the nearest solution of its group.

    Parameters
    ----------
    plan : mhvcsp.plan.EditPlan or path of an edit script
    key : str or int
        The key segment's name (or index in script order).
    pose : Pose, (x, y, phi) or "X,Y,PHI"
        Metres, metres, degrees (on or off the grid).
    cache : mhvcsp.plan.Cache or path, optional
        The disk cache of an earlier ``mhvcsp edit`` (``OUT/cache``): MHVs and solution groups
        are read from it, and written to it when missing.
    workers : int, optional
        Processes for the search when the group is not cached.
    source : str
        Where the pose came from, for the text (``"given"``, ``"ground truth"``, ``"chosen"``).
    reference : bool
        Also run the slow reference evaluation of every constraint (its sentences are shown).
    per_step : int
        Line samples per grid step between the pose and the nearest solution.
    max_samples : int
        At most this many line samples.
    problem, search : KeyProblem and SearchResult, optional
        Already built (the report passes them); then `plan` and `cache` are not used for them.
    """
    from .cache import Cache
    from .plan import plan_edit

    if isinstance(per_step, bool) or int(per_step) < 1:
        raise ValueError(f"per_step must be a positive number of samples, got {per_step!r}")
    t0 = time.perf_counter()
    pose = _as_pose(pose)
    if problem is None or search is None:
        from .edit import search_keys

        if not hasattr(plan, "script"):
            plan = plan_edit(plan)
        index = key_index(plan, key)
        if cache is not None and not isinstance(cache, Cache):
            cache = Cache(cache)
        searches, problems = search_keys(plan, keys=[index], cache=cache, workers=workers)
        problem, search = problems[0], searches[0]
    seconds = {"load": time.perf_counter() - t0}
    t = time.perf_counter()
    ev = Evaluator(problem)
    verdicts = ev.evaluate(pose)
    if reference:
        verdicts = [Verdict(v.name, v.holds, v.reason, v.figures,
                            _reference_sentence(c, problem, pose))
                    for v, c in zip(verdicts, problem.constraints)]
    seconds["evaluate"] = time.perf_counter() - t
    t = time.perf_counter()
    group = search.group
    grid = _grid_coords(problem, pose)
    on_grid = all(abs(g - round(g)) < 1e-6 for g in grid)
    in_group = False if on_grid else None
    nearest = None
    if len(group):
        r, steps = _nearest_row(problem, group, pose)
        if on_grid:
            in_group = steps < 1e-6
        q = Pose(float(group.x[r]), float(group.y[r]), float(group.phi[r]))
        gk = tuple(int(v) for v in (group.k[r], group.i[r], group.j[r])) if len(group.k) else \
            tuple(int(round(v)) for v in _grid_coords(problem, q))
        dphi = abs((q.phi - pose.phi + 180.0) % 360.0 - 180.0)
        seconds["nearest"] = time.perf_counter() - t
        t = time.perf_counter()
        failing, at, samples = (), None, 0
        if steps > 0 and not all(v.holds for v in verdicts):
            failing, at, samples = _line(ev, pose, q, steps, int(per_step), int(max_samples))
        seconds["line"] = time.perf_counter() - t
        nearest = Nearest(pose=q, grid=gk, steps=steps,
                          metres=float(math.hypot(q.x - pose.x, q.y - pose.y)), degrees=dphi,
                          last_to_fail=failing, last_fail_steps=at, samples=samples)
    return Explanation(key=problem.name, pose=pose, source=source,
                       relative=tuple(float(v) for v in problem.relative(pose)),
                       grid=tuple(float(g) for g in grid), verdicts=tuple(verdicts),
                       group_size=len(group), in_group=in_group, nearest=nearest,
                       seconds=seconds, between=_between(plan, key))


def _reference_sentence(constraint, problem, pose: Pose) -> str:
    ok = constraint.holds(problem, pose)
    return f"{'holds' if ok else 'fails'}: {constraint.explain(problem, pose)}"


# ---------------------------------------------------------------------------------------------
# the truth and the chosen pose of a finished run (the report and the viewer show them)
# ---------------------------------------------------------------------------------------------
POSE_PLACEHOLDER = "X,Y,PHI"


def explain_command(script, key: str, *, pose=None, flag: str | None = None, run=None) -> str:
    """The ``mhvcsp explain`` command line (shell-quoted) for key segment `key` of `script`:
    with ``--pose=X,Y,PHI`` (`pose` a `Pose`, (x, y, phi) or the text `POSE_PLACEHOLDER`, the
    numbers written exactly, so it explains that very pose) or with `flag` (``"--truth"``,
    ``"--chosen"``), and ``--run RUN`` to read MHVs and groups from that run's cache."""
    import shlex

    args = ["mhvcsp", "explain", str(script), "--key", str(key)]
    if pose is not None:
        if pose != POSE_PLACEHOLDER:
            p = _as_pose(pose)
            pose = f"{p.x!r},{p.y!r},{p.phi!r}"
        args.append(f"--pose={pose}")
    if flag is not None:
        args.append(flag)
    if run is not None:
        args += ["--run", str(run)]
    return " ".join(shlex.quote(a) for a in args)


@dataclass(frozen=True)
class RunPose:
    """The ground truth or the chosen pose of one key segment of a finished run.

    Attributes
    ----------
    key : str
    what : str
        ``"ground truth"`` or ``"chosen"``.
    pose : Pose
    command : str
        ``mhvcsp explain ... --truth`` or ``--chosen --run RUN``.
    pose_command : str
        The same with the pose written out (``--pose=X,Y,PHI --run RUN``).
    explanation : Explanation or None
        None when it was not computed (no cache, bad input, ``compute=False``).
    """

    key: str
    what: str
    pose: Pose
    command: str
    pose_command: str
    explanation: Explanation | None = None


def _xyz(entry) -> Pose | None:
    """The pose of a result.json or ground_truth.json key entry, None without numeric x, y, phi."""
    try:
        return Pose(float(entry["x"]), float(entry["y"]), float(entry["phi"]))
    except (KeyError, TypeError, ValueError, AttributeError):
        return None


def explain_run(run, *, compute: bool = True) -> dict[str, list[RunPose]]:
    """Per key segment of the ``mhvcsp edit`` output folder `run`, `explain` of the ground
    truth (when ``ground_truth.json`` lies beside the script) and of the chosen pose.

    The explanations are computed from the run's cache (MHVs and solution groups: a few
    seconds for the demo's four key segments, most of it reading the cache); without a cache,
    on bad input or with ``compute=False`` only the commands are given. Returns ``{name:
    [RunPose, ...]}`` in result.json's key order, the truth first.
    """
    import warnings

    run = Path(run).absolute()
    result = json.loads((run / "result.json").read_text())
    script = result["script"]
    truth: dict = {}
    gt = Path(script).parent / "ground_truth.json"
    if gt.is_file():
        try:
            truth = {k["name"]: k for k in json.loads(gt.read_text()).get("key", [])}
        except (ValueError, KeyError, TypeError, AttributeError):
            truth = {}
    out: dict[str, list[RunPose]] = {}
    for k in result.get("key", []):
        name = k["name"]
        rows = []
        for what, flag, entry in (("ground truth", "--truth", truth.get(name)),
                                  ("chosen", "--chosen", k.get("chosen"))):
            pose = _xyz(entry)
            if pose is not None:
                rows.append(RunPose(name, what, pose, explain_command(script, name, flag=flag, run=run),
                                    explain_command(script, name, pose=pose, run=run)))
        out[name] = rows
    if not compute or not (run / "cache").is_dir():
        return out
    try:
        from .cache import Cache
        from .edit import search_keys
        from .plan import plan_edit
        from .volumes.mhv import NonIntervalWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NonIntervalWarning)
            plan = plan_edit(script)
            names = [k.name for k in plan.script.keys]
            for name, rows in out.items():
                if name not in names or not rows:
                    continue
                searches, problems = search_keys(plan, keys=[names.index(name)], cache=Cache(run / "cache"))
                out[name] = [RunPose(r.key, r.what, r.pose, r.command, r.pose_command,
                                     explain(plan, name, r.pose, source=r.what, problem=problems[0],
                                             search=searches[0]))
                             for r in rows]
    except (MhvcspError, OSError):
        pass    # the commands stay
    return out
