"""Mutual visibility: each actor's gaze cone must meet the other (METHOD.md section 5)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from dataclasses import dataclass, field

import numpy as np

from ..errors import ScriptError
from ..geometry.placement import Pose, place_points, place_vectors
from ..geometry.rays import DEFAULT_CLEARANCE
from ..volumes.mhv import MHV, ActorVolumes
from ..volumes.voxel import voxel_keys

if TYPE_CHECKING:
    from .problem import KeyProblem

__all__ = ['Visibility', 'cone_of', 'sees_reference', 'own_free_depths']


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


def _off_axis(target: MHV, apex: np.ndarray, axis: np.ndarray, max_range: float | None,
              half_angle: float) -> str:
    """In words: how far off the cone's axis the nearest voxel centre of `target` (in range) is."""
    v = target.centers - apex
    d = np.linalg.norm(v, axis=1)
    ok = np.ones(len(d), dtype=bool) if max_range is None else d <= max_range
    if not ok.any():
        return "no voxel within range" if len(d) == 0 else \
            f"its nearest voxel is {float(d.min()):.2f} m away, out of range"
    cos = np.clip((v[ok] @ axis) / np.where(d[ok] > 0, d[ok], 1.0), -1.0, 1.0)
    ang = float(np.degrees(np.arccos(cos.max())))
    out = f" {ang - half_angle:.1f} deg outside the cone" if ang > half_angle else " inside it"
    return f"its nearest voxel is {ang:.1f} deg off the gaze,{out}"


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


def own_free_depths(problem: "KeyProblem", vis: "Visibility", viewer: str):
    """The `FreeDepths` of `viewer`'s ("A" or "B") cone against its own whole labelled surface,
    in its capture coordinates (B unplaced): the eye and the own MHV move together, so one
    table serves every pose. Made once per problem and cone."""
    from ..geometry.rays import free_depths

    key = ("free_depths", viewer, vis.half_angle, vis.max_range, vis.clearance, vis.frames)
    memo = problem.memo
    if key not in memo:
        actor = problem.A if viewer == "A" else problem.B
        apex, axis = cone_of(actor, vis.frames)
        memo[key] = free_depths(apex, axis, actor.whole,
                                half_angle=vis.half_angle, pitch=problem.pitch,
                                max_range=vis.max_range, clearance=vis.clearance)
    return memo[key]


def sees_reference(apex: np.ndarray, axis: np.ndarray, *, half_angle: float,
                   max_range: float | None, target: MHV, own: MHV | None,
                   clearance: float = DEFAULT_CLEARANCE) -> bool:
    """Cone test by voxel centres: some voxel centre of `target` is inside the cone (and in
    range); with `own` given, the segment from the apex to that centre also avoids `own`'s
    voxels beyond `clearance` metres (sampled every ``p / 4``).

    Without `own` this is the reference of `Visibility`. With `own` it is the sampled-segment
    check the ray definition of occlusion (`Visibility.holds`) is tested against: the two agree
    except where a line of sight passes within about a voxel of the own volume's silhouette.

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
        out = []
        for viewer, apex, axis, target in (("A", apex_a, axis_a, b), ("B", apex_b, axis_b, a)):
            c = target.centers
            inside = _in_cone(c, apex, axis, self.half_angle, self.max_range)
            if self.occlusion and inside.any():
                free = own_free_depths(problem, self, viewer)
                basis = free.basis if viewer == "A" else place_vectors(free.basis, pose=pose)
                inside[inside] = free.seen(c[inside], apex=apex, basis=basis)
            out.append(bool(inside.any()))
        return out[0], out[1]

    def holds(self, problem: "KeyProblem", pose: Pose) -> bool:
        """Reference: some voxel centre of the other's MHV inside each cone; with `occlusion`,
        also nearer than the free depth of its ray (`own_free_depths`, `FreeDepths.seen`)."""
        a_sees, b_sees = self._evaluate(problem, pose)
        return a_sees and b_sees

    def sees(self, problem: "KeyProblem", pose: Pose) -> tuple[bool, bool]:
        """``(A sees B, B sees A)`` as `holds` decides them."""
        return self._evaluate(problem, pose)

    def holds_rays(self, problem: "KeyProblem", pose: Pose) -> bool:
        """The same question answered with Embree rays (`mhvcsp.geometry.rays.cone_meets`)."""
        from ..geometry.rays import cone_meets
        from ..volumes.surface import labelled_surface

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
        (apex_a, axis_a), (apex_b, axis_b) = self.cones(problem, pose)
        off_a = _off_axis(problem.placed(None, pose), apex_a, axis_a, self.max_range,
                          self.half_angle)
        off_b = _off_axis(problem.A.whole, apex_b, axis_b, self.max_range, self.half_angle)
        who = [f"B is {what} A's cone ({off_a})" if not a_sees else "",
               f"A is {what} B's cone ({off_b})" if not b_sees else ""]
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


