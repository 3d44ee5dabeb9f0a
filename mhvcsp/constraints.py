"""Placement of B and the constraints of a key segment, with their slow reference evaluation.

A key segment's problem (`KeyProblem`) holds the two actors' volumes over the normalised
segment, the constraints (interaction type, mutual visibility, fidelity, bounds; METHOD.md
sections 4-5) and the pose grid steps. A pose (`Pose`) places B: rotation ``phi`` about the
vertical through B's root, then B's root lands at ``(x, y)``; z is kept (docs/internals.md
"Placing B"). `place_mhv` is the one implementation of that placement on the voxel grid.

Every constraint's ``holds(problem, pose)`` is the *reference*: plain Python sets and dicts of
voxel tuples, slow and obviously correct, against which the fast search (`mhvcsp.search`) is
tested. ``explain`` says in one sentence why a pose fails, ``advice`` what to relax when a
constraint removes the last poses.
"""
from __future__ import annotations

import functools
import math
import weakref
from dataclasses import dataclass, field
from typing import Iterable, Protocol, Sequence, runtime_checkable

import numpy as np

from .dictionary import InteractionType, interaction_type
from .errors import ScriptError
from .mhv import MHV, ActorVolumes
from .rays import DEFAULT_CLEARANCE
from .surface import voxel_keys
from .tolerances import Tolerances

__all__ = [
    "Pose", "place_mhv", "place_columns", "place_points", "place_vectors", "split_translation",
    "rotation_2d", "relative_placement", "signed_angle", "Constraint", "Interaction",
    "Visibility", "Fidelity", "Bounds", "KeyProblem", "build_constraints",
    "DEFAULT_CLEARANCE",
]


_FRAC_BITS = 20  # translations are quantised to 2**-20 voxel so that shifts by k*p are exact


# ---------------------------------------------------------------------------------------------
# poses and the placement of B
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose:
    """A placement of B: its root lands at ``(x, y)`` (metres), rotated by ``phi`` degrees.

    ``phi`` is counter-clockwise seen from above, about the vertical axis through B's root, and
    is normalised to ``[0, 360)``.
    """

    x: float
    y: float
    phi: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "phi"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"pose {name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        phi = self.phi % 360.0
        object.__setattr__(self, "phi", 0.0 if phi == 360.0 else phi)


def rotation_2d(phi: float | np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` for angles `phi` in degrees (counter-clockwise).

    Multiples of 90 degrees are exact (no ``6e-17`` residue), so quarter turns of the voxel
    grid are exact permutations.
    """
    phi = np.asarray(phi, dtype=np.float64) % 360.0
    rad = np.radians(phi)
    c, s = np.cos(rad), np.sin(rad)
    quarter = np.isclose(phi / 90.0, np.round(phi / 90.0), rtol=0.0, atol=1e-12)
    k = np.round(phi / 90.0).astype(np.int64) % 4
    c = np.where(quarter, np.array([1.0, 0.0, -1.0, 0.0])[k], c)
    s = np.where(quarter, np.array([0.0, 1.0, 0.0, -1.0])[k], s)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def split_translation(x: float, y: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Split a root position into whole voxels and a fraction: ``(x, y) / p = shift + frac``.

    Returns ``shift (2,) int64`` and ``frac (2,) float`` in ``[0, 1)``, the fraction quantised to
    ``2**-20`` voxel. Two positions that differ by ``k * p`` give the same fraction and shifts
    that differ by ``k``: `place_mhv` of the second is the first shifted by ``k`` voxels, exactly.
    """
    d = np.array([x, y], dtype=np.float64) / float(pitch)
    q = np.round(d * (1 << _FRAC_BITS)).astype(np.int64)
    shift = q >> _FRAC_BITS  # arithmetic shift: floor, also for negatives
    frac = (q - (shift << _FRAC_BITS)).astype(np.float64) / (1 << _FRAC_BITS)
    return shift, frac


_COLUMNS: "weakref.WeakKeyDictionary[MHV, tuple]" = weakref.WeakKeyDictionary()


def _columns(mhv: MHV) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertical columns of a sorted MHV: first row, row count, ``(i, j)`` (float) of each, and
    the k index of every voxel (contiguous).

    Cached per MHV object, since the search places the same MHV at every rotation.
    """
    hit = _COLUMNS.get(mhv)
    if hit is None:
        n = len(mhv)
        key = np.ascontiguousarray(mhv.ijk[:, :2], dtype=np.int32).view(np.int64).reshape(n)
        new = np.ones(n, dtype=bool)
        np.not_equal(key[1:], key[:-1], out=new[1:])
        starts = np.flatnonzero(new)
        counts = np.diff(np.append(starts, n))
        hit = (starts, counts, mhv.ijk[starts, :2].astype(np.float64),
               np.ascontiguousarray(mhv.ijk[:, 2]))
        _COLUMNS[mhv] = hit
    return hit


@functools.lru_cache(maxsize=8192)
def _rotation(phi: float) -> np.ndarray:
    """`rotation_2d` of one angle, cached (the search places at the same few angles again and
    again); read-only."""
    R = rotation_2d(phi)
    R.setflags(write=False)
    return R


def _checked_pivot(pivot) -> np.ndarray:
    pivot = np.asarray(pivot, dtype=np.float64).reshape(-1)
    if pivot.shape[0] < 2 or not np.all(np.isfinite(pivot[:2])):
        raise ValueError(f"pivot must be a finite (3,) point in metres, got {pivot!r}")
    return pivot


def place_columns(mhv: MHV, *, pivot: np.ndarray | Sequence[float],
                  pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """The column map of `place_mhv`: which source column every target column copies.

    Returns ``target (m, 2) int64`` voxel indices ``(i, j)`` of the placed columns, sorted, and
    ``column (m,) int64``: the source column of each, as its rank among the sorted distinct
    ``(i, j)`` of ``mhv.ijk``. `place_mhv` is this map followed by copying every source column's
    voxels to its targets (so there is one placement, docs/internals.md).
    """
    from .columnmap import column_targets

    if not isinstance(mhv, MHV):
        raise TypeError(f"place_columns needs an MHV, got {type(mhv).__name__}")
    if not isinstance(pose, Pose):
        raise TypeError(f"place_columns needs a Pose, got {type(pose).__name__}; use "
                        "Pose(x, y, phi)")
    pivot = _checked_pivot(pivot)
    if len(mhv) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    p = mhv.pitch
    R = _rotation(pose.phi)
    shift, frac = split_translation(pose.x, pose.y, p)
    c = pivot[:2] / p
    cols = _columns(mhv)[2]
    (r00, r01), (r10, r11) = R
    target, col = column_targets(cols, float(r00), float(r01), float(r10), float(r11),
                                 float(frac[0]), float(frac[1]), float(c[0]), float(c[1]))
    target += shift
    return target, col


def place_mhv(mhv: MHV, *, pivot: np.ndarray | Sequence[float], pose: Pose) -> MHV:
    """The MHV placed at `pose` on the same voxel grid (docs/internals.md "Placing B").

    Target voxel ``(i, j, k)`` takes the occupancy bits, ``t_start`` and ``t_end`` of source
    voxel ``(i_s, j_s, k)`` with ``(i_s, j_s) = floor(P^-1(centre_xy(i, j)) / p)``, where
    ``P(q) = R(phi) (q - pivot) + (x, y)`` in the ground plane (z kept). Each source column is
    mapped forward, the 3 x 3 target columns around its image are tested with the inverse map,
    and the matching ones copy the whole column (`place_columns`): every target column is
    produced once, by the column its centre falls in, so there are no holes and no duplicates.

    Parameters
    ----------
    mhv : MHV
        The volume to place (in its capture coordinates).
    pivot : (3,) float, metres
        The rotation centre, B's root ``C^B``; only x and y are used.
    pose : Pose
        Where the pivot lands and the rotation.

    Returns
    -------
    MHV
        Same pitch, ``tau`` and name; sorted voxels; facing rotated by ``phi``. The translation
        is quantised to ``2**-20`` voxel (see `split_translation`), so that poses differing by
        multiples of the pitch give exactly shifted results. Cost is linear in the voxels
        (a few times the cost of gathering its arrays once; columns are cached per MHV).
    """
    if not isinstance(mhv, MHV):
        raise TypeError(f"place_mhv needs an MHV, got {type(mhv).__name__}")
    if not isinstance(pose, Pose):
        raise TypeError(f"place_mhv needs a Pose, got {type(pose).__name__}; use Pose(x, y, phi)")
    pivot = _checked_pivot(pivot)
    p = mhv.pitch
    facing = _rotation(pose.phi) @ np.asarray(mhv.facing, dtype=np.float64)
    if len(mhv) == 0:
        return MHV(pitch=p, tau=mhv.tau, ijk=mhv.ijk.copy(), t_start=mhv.t_start.copy(),
                   t_end=mhv.t_end.copy(), frames=mhv.frames.copy(), facing=facing,
                   name=mhv.name)
    starts, counts, _, k_column = _columns(mhv)
    target, col_idx = place_columns(mhv, pivot=pivot, pose=pose)
    reps = counts[col_idx]
    total = int(reps.sum())
    src = np.repeat(starts[col_idx] - (np.cumsum(reps) - reps), reps)
    src += np.arange(total)
    out_ijk = np.empty((total, 3), dtype=np.int32)
    out_ijk[:, 0] = np.repeat(target[:, 0].astype(np.int32), reps)
    out_ijk[:, 1] = np.repeat(target[:, 1].astype(np.int32), reps)
    out_ijk[:, 2] = k_column.take(src)
    return MHV(pitch=p, tau=mhv.tau, ijk=out_ijk, t_start=mhv.t_start.take(src),
               t_end=mhv.t_end.take(src), frames=mhv.frames.take(src, axis=0), facing=facing,
               name=mhv.name)


def place_points(points: np.ndarray, *, pivot: np.ndarray | Sequence[float],
                 pose: Pose) -> np.ndarray:
    """Points ``(..., 3)`` metres placed like B: ``q' = R(phi)(q - pivot) + (x, y, pivot_z)``.

    z is unchanged. Use it for eyes, roots and mesh vertices.
    """
    q = np.asarray(points, dtype=np.float64)
    pivot = np.asarray(pivot, dtype=np.float64).reshape(-1)
    out = q.copy()
    R = rotation_2d(pose.phi)
    out[..., :2] = (q[..., :2] - pivot[:2]) @ R.T + np.array([pose.x, pose.y])
    return out


def place_vectors(vectors: np.ndarray, *, pose: Pose) -> np.ndarray:
    """Directions ``(..., 2)`` or ``(..., 3)`` rotated by ``phi`` about z (gaze, facing)."""
    v = np.asarray(vectors, dtype=np.float64)
    out = v.copy()
    out[..., :2] = v[..., :2] @ rotation_2d(pose.phi).T
    return out


def signed_angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Signed angle from 2-D vectors `u` to `v`, degrees in (-180, 180], counter-clockwise > 0."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    dot = u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]
    ang = np.degrees(np.arctan2(cross, dot))
    return np.where(ang <= -180.0, 180.0, ang)


def relative_placement(C_A, F_A, C_B_placed, F_B_placed):
    """The relative placement ``(L, theta_A, theta_B)`` of a pair (METHOD.md section 6).

    Parameters
    ----------
    C_A : (2,) or (3,) float, metres
        A's root.
    F_A : (2,) float
        A's facing (need not be unit).
    C_B_placed : (..., 2) or (..., 3) float, metres
        B's placed root(s).
    F_B_placed : (..., 2) float
        B's placed facing(s).

    Returns
    -------
    L : (...) float, metres
        Horizontal distance ``|C^A C'^B|``.
    theta_A : (...) float, degrees in (-180, 180]
        Signed angle from A's facing to ``C^A -> C'^B``.
    theta_B : (...) float, degrees in (-180, 180]
        Signed angle from B's placed facing to ``C'^B -> C^A``. Both angles are 0 when
        ``L = 0``.
    """
    ca = np.asarray(C_A, dtype=np.float64)[..., :2]
    cb = np.asarray(C_B_placed, dtype=np.float64)[..., :2]
    fa = np.asarray(F_A, dtype=np.float64)[..., :2]
    fb = np.asarray(F_B_placed, dtype=np.float64)[..., :2]
    d = cb - ca
    L = np.hypot(d[..., 0], d[..., 1])
    return L, signed_angle(fa, d), signed_angle(fb, -d)


# ---------------------------------------------------------------------------------------------
# reference helpers on plain Python values
# ---------------------------------------------------------------------------------------------
def _masks(mhv: MHV) -> list[int]:
    """Per voxel, the frame occupancy as one Python int (bit t = frame t)."""
    words = mhv.frames.astype(np.uint64)
    out = [0] * len(mhv)
    for w in range(words.shape[1]):
        for v, value in enumerate(words[:, w].tolist()):
            out[v] |= int(value) << (64 * w)
    return out


def _voxel_dict(mhv: MHV) -> dict[tuple[int, int, int], int]:
    return {tuple(v): i for i, v in enumerate(mhv.ijk.tolist())}


def _part_words(part: str | None) -> str:
    return "whole actor" if part in (None, "*") else f"part {part!r}"


@runtime_checkable
class Constraint(Protocol):
    """What every constraint value offers (frozen dataclasses below)."""

    name: str

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool: ...

    def explain(self, problem: "KeyProblem", pose: Pose) -> str: ...

    def describe(self) -> str: ...

    def advice(self) -> str: ...


# ---------------------------------------------------------------------------------------------
# interaction type
# ---------------------------------------------------------------------------------------------
def _pair_failure(t: InteractionType, ta: tuple[int, int], tb: tuple[int, int], tau: int,
                  e: int) -> str:
    """Which part of the type's condition one contacting pair breaks, with its numbers."""
    if t.mode == "never":
        return f"t_start^A = {ta[0]} is not > t_end^B - e_t = {tb[1] - e}"
    out = []
    for side, label, (ts, te) in (("A", t.a, ta), ("B", t.b, tb)):
        if label.value == "start" and ts > e:
            out.append(f"t_start^{side} = {ts} > T_start + e_t = {e}")
        if label.value == "end" and te < tau - 1 - e:
            out.append(f"t_end^{side} = {te} < T_end - e_t = {tau - 1 - e}")
    return " and ".join(out)


@dataclass(frozen=True)
class Interaction:
    """The key segment's interaction type on two interest volumes (eq. 3-11).

    Attributes
    ----------
    type : InteractionType
    parts : (str or None, str or None)
        Interest volumes of A and of B (part names); ``None`` is the whole actor.
    tol : Tolerances
        ``e_t`` and ``e_c``.
    """

    type: InteractionType
    parts: tuple = (None, None)
    tol: Tolerances = Tolerances()
    name: str = field(default="interaction", init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.type, InteractionType):
            raise TypeError("Interaction.type must be an InteractionType; use interaction_type()")
        parts = tuple(self.parts)
        if len(parts) != 2:
            raise ScriptError(f"parts must name two volumes [A part, B part], got {self.parts!r}")
        object.__setattr__(self, "parts", parts)

    def contact_pairs(self, problem: "KeyProblem", pose: Pose) -> list[tuple[int, int]]:
        """Reference contact set ``X``: pairs (A voxel row, placed B voxel row), sorted."""
        a = problem.A.part(self.parts[0])
        b = problem.placed(self.parts[1], pose)
        b_rows = _voxel_dict(b)
        offsets = [tuple(d) for d in self.tol.contact_offsets(problem.pitch).tolist()]
        pairs = []
        for ia, (i, j, k) in enumerate(a.ijk.tolist()):
            for di, dj, dk in offsets:
                ib = b_rows.get((i + di, j + dj, k + dk))
                if ib is not None:
                    pairs.append((ia, ib))
        return pairs

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, str]:
        a = problem.A.part(self.parts[0])
        b = problem.placed(self.parts[1], pose)
        pairs = self.contact_pairs(problem, pose)
        e_c = self.tol.contact_radius(problem.pitch)
        if not pairs:
            return False, (
                f"no contact (eq. 3): no voxel of A's {_part_words(self.parts[0])} lies within "
                f"e_c = {e_c:g} m of B's placed {_part_words(self.parts[1])}")
        t = self.type
        if t.per_frame:
            ma, mb = _masks(a), _masks(b)
            covered = 0
            for ia, ib in pairs:
                covered |= ma[ia] & mb[ib]
            tau = problem.tau
            if t.mode == "sometimes":
                if covered == 0:
                    return False, (f"{t.label}: the {len(pairs)} contacting pairs are never "
                                   "occupied in both actors at the same frame")
                return True, f"{t.label} holds"
            missing = [f for f in range(tau) if not (covered >> f) & 1]
            if missing:
                return False, (f"{t.label}: at frame {missing[0]} (and {len(missing) - 1} more) "
                               "no contacting pair is occupied in both actors")
            return True, f"{t.label} holds"
        ia = np.array([p[0] for p in pairs])
        ib = np.array([p[1] for p in pairs])
        ok = t.pairs_ok(a.t_start[ia], a.t_end[ia], b.t_start[ib], b.t_end[ib],
                        tau=problem.tau, frames_tol=self.tol.frames)
        if ok.all():
            return True, f"{t.label} holds on all {len(pairs)} contacting pairs"
        bad = int(np.flatnonzero(~ok)[0])
        va, vb = ia[bad], ib[bad]
        why = _pair_failure(t, (int(a.t_start[va]), int(a.t_end[va])),
                            (int(b.t_start[vb]), int(b.t_end[vb])), problem.tau, self.tol.frames)
        return False, (
            f"{t.label} needs {t.condition} (T_end = {problem.tau - 1}, e_t = "
            f"{self.tol.frames}), but {int((~ok).sum())} of {len(pairs)} pairs fail, e.g. A voxel "
            f"{tuple(a.ijk[va].tolist())} (t_start {a.t_start[va]}, t_end {a.t_end[va]}) with B "
            f"voxel {tuple(b.ijk[vb].tolist())} (t_start {b.t_start[vb]}, t_end {b.t_end[vb]}): "
            f"{why}")

    def contact_labels(self, problem: "KeyProblem", pose: Pose) -> dict:
        """Label pairs the two interest volumes' surfaces touch with at `pose`, for reports.

        ``{(Label of A, Label of B): voxel pairs}`` (`mhvcsp.rays.labelled_contact`), labels
        with this constraint's ``e_t``, contact with its ``e_c``.
        """
        from .rays import labelled_contact
        from .surface import labelled_surface

        a = labelled_surface(problem.A.part(self.parts[0]), frames_tol=self.tol.frames)
        b = labelled_surface(problem.placed(self.parts[1], pose), frames_tol=self.tol.frames)
        return labelled_contact(a, b, tol=self.tol)

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: contact exists and the type's condition holds (pairs or frames)."""
        return self._evaluate(problem, pose)[0]

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        return self._evaluate(problem, pose)[1]

    def describe(self) -> str:
        return (f"interaction {self.type.description}; on A's {_part_words(self.parts[0])} and "
                f"B's {_part_words(self.parts[1])}, e_t = {self.tol.frames} frames, e_c = "
                f"{'one voxel' if self.tol.contact is None else f'{self.tol.contact:g} m'}")

    def advice(self) -> str:
        return ("raise tolerance.frames or tolerance.contact, check the key segment frames, or "
                "choose another type or parts")


# ---------------------------------------------------------------------------------------------
# mutual visibility
# ---------------------------------------------------------------------------------------------
def cone_of(actor: ActorVolumes, frames: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray]:
    """Apex ``(3,)`` metres (mean eye) and unit axis ``(3,)`` (mean gaze) over ``[f0, f1)``."""
    eye = np.asarray(actor.eye, dtype=np.float64)
    gaze = np.asarray(actor.gaze, dtype=np.float64)
    lo, hi = (0, len(eye)) if frames is None else frames
    axis = gaze[lo:hi].mean(axis=0)
    norm = np.linalg.norm(axis)
    if not norm > 1e-12:
        raise ValueError(
            f"actor {actor.name}: the mean gaze over frames {lo}..{hi - 1} is zero; choose "
            "visibility.frames where the gaze is consistent")
    return eye[lo:hi].mean(axis=0), axis / norm


def _in_cone(points: np.ndarray, apex: np.ndarray, axis: np.ndarray, half_angle: float,
             max_range: float | None) -> np.ndarray:
    v = points - apex
    d = np.linalg.norm(v, axis=1)
    cos = np.cos(np.radians(half_angle))
    inside = (v @ axis) >= cos * d - 1e-12
    if max_range is not None:
        inside &= d <= max_range
    return inside


def _segments_blocked(apex: np.ndarray, targets: np.ndarray, own_keys: np.ndarray,
                      lo: np.ndarray, ext: np.ndarray, pitch: float,
                      clearance: float) -> np.ndarray:
    """Reference occlusion for targets ``(m, 3)``: a sample every ``p / 4`` along the segment,
    from `clearance` metres up to (not including) the target, lies in an own voxel."""
    v = targets - apex
    d = np.linalg.norm(v, axis=1)
    u = v / np.where(d > 0, d, 1.0)[:, None]
    s = np.arange(clearance, max(float(d.max()), clearance), pitch / 4.0)
    blocked = np.zeros(len(targets), dtype=bool)
    for lo_s in range(0, len(s), 64):
        ss = s[lo_s:lo_s + 64]
        pts = apex + ss[None, :, None] * u[:, None, :]              # (m, S, 3)
        idx = np.floor(pts / pitch).astype(np.int64).reshape(-1, 3)
        inside = np.all((idx >= lo) & (idx < lo + ext), axis=1)
        keys = voxel_keys(np.where(inside[:, None], idx, lo), lo, ext)
        pos = np.minimum(np.searchsorted(own_keys, keys), len(own_keys) - 1)
        hit = (inside & (own_keys[pos] == keys)).reshape(len(targets), -1)
        blocked |= np.any(hit & (ss[None, :] < d[:, None]), axis=1)
    return blocked


def sees_reference(apex: np.ndarray, axis: np.ndarray, *, half_angle: float,
                   max_range: float | None, target: MHV, own: MHV | None,
                   clearance: float = DEFAULT_CLEARANCE) -> bool:
    """Reference cone test: some voxel centre of `target` is inside the cone (and in range);
    with `own` given, the segment from the apex to that centre also avoids `own`'s voxels
    beyond `clearance` metres (sampled every ``p / 4``).

    Parameters
    ----------
    apex : (3,) float, metres
    axis : (3,) float, unit
    half_angle : float, degrees
    max_range : float or None, metres
    target, own : MHV
        On the same grid (B placed with `place_mhv`).
    """
    inside = _in_cone(target.centers, apex, axis, half_angle, max_range)
    if own is None or not inside.any() or len(own) == 0:
        return bool(inside.any())
    lo = own.ijk.min(axis=0).astype(np.int64)
    ext = own.ijk.max(axis=0).astype(np.int64) - lo + 1
    own_keys = voxel_keys(own.ijk, lo, ext)             # sorted, since ijk is
    cand = target.centers[inside]
    cand = cand[np.argsort(np.linalg.norm(cand - apex, axis=1), kind="stable")]
    for first in range(0, len(cand), 256):
        chunk = cand[first:first + 256]
        if not _segments_blocked(apex, chunk, own_keys, lo, ext, target.pitch,
                                 clearance).all():
            return True
    return False


@dataclass(frozen=True)
class Visibility:
    """Mutual visibility (eq. 14): A's cone meets B's placed MHV and B's cone meets A's.

    Attributes
    ----------
    half_angle : float
        Cone half-angle, degrees in (0, 90].
    max_range : float or None
        Metres; ``None`` is unlimited.
    occlusion : bool
        Also require the seen voxel not to be hidden behind the viewer's own MHV (beyond
        `clearance` metres of the eye, since the eye sits inside the head volume).
    frames : (int, int) or None
        Normalised frames ``[f0, f1)`` over which eye and gaze are averaged; ``None`` is all.
    clearance : float
        Metres around the eye where the own MHV does not occlude.
    """

    half_angle: float = 30.0
    max_range: float | None = None
    occlusion: bool = False
    frames: tuple[int, int] | None = None
    clearance: float = DEFAULT_CLEARANCE
    name: str = field(default="visibility", init=False)

    def __post_init__(self) -> None:
        h = float(self.half_angle)
        if not 0.0 < h <= 90.0:
            raise ScriptError(
                f"visibility.half_angle must be in (0, 90] degrees, got {self.half_angle!r}")
        object.__setattr__(self, "half_angle", h)
        if self.max_range is not None:
            r = float(self.max_range)
            if not r > 0:
                raise ScriptError(f"visibility.max_range must be > 0 metres, got {r!r}")
            object.__setattr__(self, "max_range", r)
        if self.frames is not None:
            f = tuple(int(v) for v in self.frames)
            if len(f) != 2 or f[0] < 0 or f[1] <= f[0]:
                raise ScriptError(
                    f"visibility.frames must be [first, end) with end > first >= 0, got "
                    f"{self.frames!r}")
            object.__setattr__(self, "frames", f)
        if not float(self.clearance) >= 0:
            raise ScriptError(f"visibility clearance must be >= 0 metres, got {self.clearance!r}")

    def _check_frames(self, problem: "KeyProblem") -> None:
        if self.frames is not None and self.frames[1] > problem.tau:
            raise ScriptError(
                f"key {problem.name!r}: visibility.frames {list(self.frames)} reach beyond the "
                f"{problem.tau} normalised frames of the segment; use frames within 0..{problem.tau}")

    def cones(self, problem: "KeyProblem", pose: Pose):
        """``((apex_A, axis_A), (apex_B, axis_B))``, B's cone placed at `pose`."""
        self._check_frames(problem)
        apex_a, axis_a = cone_of(problem.A, self.frames)
        apex_b, axis_b = cone_of(problem.B, self.frames)
        apex_b = place_points(apex_b, pivot=problem.pivot, pose=pose)
        axis_b = place_vectors(axis_b, pose=pose)
        return (apex_a, axis_a), (apex_b, axis_b)

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, bool]:
        (apex_a, axis_a), (apex_b, axis_b) = self.cones(problem, pose)
        a = problem.A.whole
        b = problem.placed(None, pose)
        a_sees = sees_reference(apex_a, axis_a, half_angle=self.half_angle,
                                max_range=self.max_range, target=b,
                                own=a if self.occlusion else None, clearance=self.clearance)
        b_sees = sees_reference(apex_b, axis_b, half_angle=self.half_angle,
                                max_range=self.max_range, target=a,
                                own=b if self.occlusion else None, clearance=self.clearance)
        return a_sees, b_sees

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: voxel centres inside each cone, occlusion by sampling segments."""
        a_sees, b_sees = self._evaluate(problem, pose)
        return a_sees and b_sees

    def holds_rays(self, problem: "KeyProblem", pose: Pose) -> bool:
        """The same question answered with Embree rays (`mhvcsp.rays.cone_meets`)."""
        from .rays import cone_meets
        from .surface import labelled_surface

        (apex_a, axis_a), (apex_b, axis_b) = self.cones(problem, pose)
        a_mesh = labelled_surface(problem.A.whole)
        b_mesh = labelled_surface(problem.placed(None, pose))
        p = problem.pitch
        kw = dict(half_angle=self.half_angle, max_range=self.max_range, pitch=p,
                  clearance=self.clearance)
        return (cone_meets(apex_a, axis_a, b_mesh, own=a_mesh if self.occlusion else None, **kw)
                and cone_meets(apex_b, axis_b, a_mesh,
                               own=b_mesh if self.occlusion else None, **kw))

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        a_sees, b_sees = self._evaluate(problem, pose)
        if a_sees and b_sees:
            return "visibility holds: each actor's cone meets the other"
        what = "hidden or outside" if self.occlusion else "outside"
        who = [f"B is {what} A's cone" if not a_sees else "",
               f"A is {what} B's cone" if not b_sees else ""]
        return (f"visibility (half-angle {self.half_angle:g} deg"
                f"{'' if self.max_range is None else f', range {self.max_range:g} m'}): "
                + " and ".join(w for w in who if w))

    def describe(self) -> str:
        rng = "unlimited range" if self.max_range is None else f"range {self.max_range:g} m"
        occ = ", not hidden behind the viewer's own volume" if self.occlusion else ""
        frames = "all frames" if self.frames is None else f"frames {self.frames[0]}..{self.frames[1] - 1}"
        return (f"mutual visibility: each actor's visual cone (half-angle {self.half_angle:g} "
                f"deg, {rng}, eye and gaze averaged over {frames}) meets the other's MHV{occ}")

    def advice(self) -> str:
        return ("widen visibility.half_angle, raise visibility.max_range, turn occlusion off or "
                "drop visibility")


# ---------------------------------------------------------------------------------------------
# fidelity
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Fidelity:
    """Forbidden pairs of volumes never share a voxel at the same frame (eq. 15).

    Attributes
    ----------
    pairs : tuple of (A part, B part)
        Part names (``None`` or ``"*"`` for the whole actor).
    """

    pairs: tuple = (("body", "body"),)
    name: str = field(default="fidelity", init=False)

    def __post_init__(self) -> None:
        pairs = tuple(tuple(p) for p in self.pairs)
        if not pairs or any(len(p) != 2 for p in pairs):
            raise ScriptError(
                f"forbid must be a non-empty list of [A part, B part] pairs, got {self.pairs!r}")
        object.__setattr__(self, "pairs", pairs)

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, str]:
        for pa, pb in self.pairs:
            a = problem.A.part(pa)
            b = problem.placed(pb, pose)
            a_rows = _voxel_dict(a)
            ma, mb = _masks(a), _masks(b)
            for ib, v in enumerate(b.ijk.tolist()):
                ia = a_rows.get(tuple(v))
                if ia is not None and ma[ia] & mb[ib]:
                    both = ma[ia] & mb[ib]
                    frame = (both & -both).bit_length() - 1
                    return False, (
                        f"fidelity: A's {_part_words(pa)} and B's {_part_words(pb)} both occupy "
                        f"voxel {tuple(v)} at frame {frame}")
        return True, "fidelity holds: no forbidden pair ever overlaps at the same frame"

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: for every pair and frame, ``V'^A_t`` and placed ``V'^B_t`` are disjoint."""
        return self._evaluate(problem, pose)[0]

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        return self._evaluate(problem, pose)[1]

    def describe(self) -> str:
        pairs = ", ".join(f"A {pa or '*'} / B {pb or '*'}" for pa, pb in self.pairs)
        return f"fidelity: these volumes never overlap at the same frame: {pairs}"

    def advice(self) -> str:
        return "remove pairs from forbid (e.g. allow sword against sword) or drop fidelity"


# ---------------------------------------------------------------------------------------------
# bounds
# ---------------------------------------------------------------------------------------------
def _interval(name: str, value, *, angle: bool) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ScriptError(f"bounds.{name} must be [low, high], got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ScriptError(f"bounds.{name} must be [low, high] with low <= high, got {value!r}")
    if angle and (lo < -180.0 or hi > 180.0):
        raise ScriptError(
            f"bounds.{name} = {list(value)} must lie within [-180, 180] degrees (no wrap-around); "
            "split a range across 180 degrees into a wider one or use two keys")
    if not angle and lo < 0:
        raise ScriptError(f"bounds.{name} = {list(value)}: a distance cannot be negative")
    return lo, hi


@dataclass(frozen=True)
class Bounds:
    """Limits on the relative placement ``(L, theta_A, theta_B)`` (beyond the paper).

    Attributes
    ----------
    L : (lo, hi) metres or None
    theta_A, theta_B : (lo, hi) degrees or None
        Plain closed intervals within [-180, 180]; they do not wrap around +-180 degrees.
    """

    L: tuple | None = None
    theta_A: tuple | None = None
    theta_B: tuple | None = None
    name: str = field(default="bounds", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "L", _interval("L", self.L, angle=False))
        object.__setattr__(self, "theta_A", _interval("theta_A", self.theta_A, angle=True))
        object.__setattr__(self, "theta_B", _interval("theta_B", self.theta_B, angle=True))

    def mask(self, L: np.ndarray, theta_A: np.ndarray, theta_B: np.ndarray) -> np.ndarray:
        """Vectorised test over arrays of relative placements."""
        ok = np.ones(np.shape(L), dtype=bool)
        for rng, val in ((self.L, L), (self.theta_A, theta_A), (self.theta_B, theta_B)):
            if rng is not None:
                ok &= (np.asarray(val) >= rng[0]) & (np.asarray(val) <= rng[1])
        return ok

    def _evaluate(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, str]:
        values = dict(zip(("L", "theta_A", "theta_B"), problem.relative(pose)))
        for key in ("L", "theta_A", "theta_B"):
            rng = getattr(self, key)
            v = float(values[key])
            if rng is not None and not rng[0] <= v <= rng[1]:
                return False, f"bounds: {key} = {v:.4g} lies outside [{rng[0]:g}, {rng[1]:g}]"
        return True, "bounds hold"

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        return self._evaluate(problem, pose)[0]

    def explain(self, problem: "KeyProblem", pose: Pose) -> str:
        return self._evaluate(problem, pose)[1]

    def describe(self) -> str:
        parts = [f"{k} in [{getattr(self, k)[0]:g}, {getattr(self, k)[1]:g}]"
                 for k in ("L", "theta_A", "theta_B") if getattr(self, k) is not None]
        return "bounds: " + (", ".join(parts) if parts else "none")

    def advice(self) -> str:
        return "widen or drop bounds.L, bounds.theta_A and bounds.theta_B"


# ---------------------------------------------------------------------------------------------
# the key problem
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class KeyProblem:
    """Everything the search needs for one key segment.

    Attributes
    ----------
    name : str
        The key's name.
    A, B : ActorVolumes
        A in A's capture coordinates, B in B's; B is placed by poses with pivot ``B.root``.
    constraints : tuple of constraint values
        Checked in this order by `check`.
    step_xy : float
        Translation grid pitch, metres: roots land on ``C^A_xy + (i, j) * step_xy``.
    step_deg : float
        Rotation step, degrees; must divide 360: ``phi = k * step_deg``.
    """

    name: str
    A: ActorVolumes
    B: ActorVolumes
    constraints: tuple
    step_xy: float
    step_deg: float
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "constraints", tuple(self.constraints))
        if not float(self.step_xy) > 0:
            raise ScriptError(f"key {self.name!r}: grid.step_xy must be > 0 metres, got "
                              f"{self.step_xy!r}")
        step = float(self.step_deg)
        n = round(360.0 / step) if step > 0 else 0
        if not step > 0 or n < 1 or abs(n * step - 360.0) > 1e-9:
            raise ScriptError(
                f"key {self.name!r}: grid.step_deg = {self.step_deg!r} must divide 360 degrees; "
                "use e.g. 1, 2, 3, 5 or 10")
        a, b = self.A.whole, self.B.whole
        if a.pitch != b.pitch or a.tau != b.tau:
            raise ValueError(
                f"key {self.name!r}: A and B volumes differ in voxel pitch ({a.pitch}, {b.pitch}) "
                f"or normalised frames ({a.tau}, {b.tau}); build both on one grid and timeline")
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise TypeError(f"key {self.name!r}: {c!r} is not a constraint value")

    @property
    def pitch(self) -> float:
        """Voxel pitch, metres."""
        return self.A.whole.pitch

    @property
    def tau(self) -> int:
        """Normalised frames of the segment."""
        return self.A.whole.tau

    @property
    def pivot(self) -> np.ndarray:
        """(3,) metres: B's root, the rotation centre of every pose."""
        return self.B.root

    @property
    def n_rotations(self) -> int:
        """Number of rotations on the grid, ``round(360 / step_deg)``."""
        return int(round(360.0 / float(self.step_deg)))

    def phi(self, k: int | np.ndarray) -> np.ndarray:
        """Rotation angle(s) of grid index `k`, degrees."""
        return np.asarray(k) * float(self.step_deg)

    def grid_pose(self, i: int, j: int, k: int) -> Pose:
        """The grid pose ``(C^A_xy + (i, j) step_xy, k step_deg)``."""
        c = self.A.root
        return Pose(c[0] + i * self.step_xy, c[1] + j * self.step_xy, k * self.step_deg)

    def placed(self, part: str | None, pose: Pose) -> MHV:
        """B's `part` (``None``: whole) placed at `pose`; the last pose's results are cached."""
        if self._cache.get("pose") != pose:
            self._cache.clear()
            self._cache["pose"] = pose
        key = ("part", part if part != "*" else None)
        if key not in self._cache:
            self._cache[key] = place_mhv(self.B.part(part), pivot=self.pivot, pose=pose)
        return self._cache[key]

    def relative(self, pose: Pose) -> tuple[float, float, float]:
        """``(L, theta_A, theta_B)`` of `pose` (metres, degrees)."""
        L, ta, tb = self.relative_arrays(np.array([pose.x]), np.array([pose.y]),
                                         np.array([pose.phi]))
        return float(L[0]), float(ta[0]), float(tb[0])

    def relative_arrays(self, x: np.ndarray, y: np.ndarray, phi: np.ndarray):
        """Vectorised `relative` over pose arrays ``(n,)``; returns three ``(n,)`` arrays."""
        x, y, phi = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float),
                                        np.asarray(phi, float))
        fb = rotation_2d(phi) @ np.asarray(self.B.facing, dtype=np.float64)
        return relative_placement(self.A.root, self.A.facing, np.stack([x, y], -1), fb)

    def check(self, pose: Pose) -> tuple[bool, str | None]:
        """Reference check of every constraint in order: ``(ok, first failing name or None)``."""
        for c in self.constraints:
            if not c.holds(self, pose):
                return False, c.name
        return True, None

    def explain(self, pose: Pose) -> str:
        """One sentence on the first failing constraint at `pose` (or that all hold)."""
        for c in self.constraints:
            if not c.holds(self, pose):
                return c.explain(self, pose)
        return "every constraint holds"


def build_constraints(
    *,
    type: str | InteractionType,
    mode: str | None = None,
    parts: Sequence[str | None] | None = None,
    forbid: Iterable[Sequence[str]] | None = None,
    visibility: dict | None = None,
    tolerance: dict | Tolerances | None = None,
    bounds: dict | None = None,
) -> tuple:
    """The constraint values of one script key (FORMATS.md ``[[key]]``), in evaluation order.

    Parameters mirror the script keys: ``type``/``mode`` (dictionary names; a mode beside a
    type other than ``lateral&lateral`` is ignored, as `mhvcsp.inputs.script` warns), ``parts``
    (``[A part, B part]``, default whole actors), ``forbid`` (fidelity pairs; ``None`` gives
    the default ``[["body", "body"]]``, an empty list no fidelity), ``visibility``
    (``{half_angle, max_range, occlusion, frames}`` or ``None`` for none), ``tolerance``
    (``{frames, contact}``), ``bounds`` (``{L, theta_A, theta_B}``).

    Returns ``(Interaction, [Fidelity], [Visibility], [Bounds])``, the optional ones only when
    asked for.
    """
    if isinstance(type, InteractionType):
        itype = type
    else:
        lateral = str(type).strip().lower().replace(" ", "") == "lateral&lateral"
        itype = interaction_type(type, mode if lateral else None)
    if isinstance(tolerance, Tolerances):
        tol = tolerance
    else:
        tol_kw = dict(tolerance or {})
        unknown = set(tol_kw) - {"frames", "contact"}
        if unknown:
            raise ScriptError(f"tolerance has unknown keys {sorted(unknown)}; use frames, contact")
        tol = Tolerances(**tol_kw)
    out: list = [Interaction(itype, tuple(parts) if parts is not None else (None, None), tol)]
    pairs = (("body", "body"),) if forbid is None else tuple(tuple(p) for p in forbid)
    if pairs:
        out.append(Fidelity(pairs))
    if visibility is not None:
        vis_kw = dict(visibility)
        unknown = set(vis_kw) - {"half_angle", "max_range", "occlusion", "frames", "clearance"}
        if unknown:
            raise ScriptError(
                f"visibility has unknown keys {sorted(unknown)}; use half_angle, max_range, "
                "occlusion, frames")
        out.append(Visibility(**vis_kw))
    if bounds:
        b_kw = dict(bounds)
        unknown = set(b_kw) - {"L", "theta_A", "theta_B"}
        if unknown:
            raise ScriptError(f"bounds has unknown keys {sorted(unknown)}; use L, theta_A, theta_B")
        out.append(Bounds(**b_kw))
    return tuple(out)
