"""A key segment's problem: the two actors' volumes over the normalised segment, its constraints
and the pose grid steps (`KeyProblem`), and `build_constraints` from a key's spec."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..errors import ScriptError
from ..geometry.placement import Pose, place_mhv, relative_placement
from ..geometry.rigid import rotation_2d
from ..tolerances import Tolerances
from ..volumes.mhv import MHV, ActorVolumes
from .constraint import Constraint
from .bounds import Bounds
from .fidelity import Fidelity
from .interaction import Interaction
from .visibility import Visibility
from .dictionary import InteractionType, interaction_type

__all__ = ['KeyProblem', 'build_constraints']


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
    grid_offset : (float, float)
        Metres: the translation grid is ``C^A_xy + grid_offset + (i, j) * step_xy`` (sub-grid
        refinement searches the grids offset by fractions of a step); default ``(0, 0)``.
    """

    name: str
    A: ActorVolumes
    B: ActorVolumes
    constraints: tuple
    step_xy: float
    step_deg: float
    grid_offset: tuple = (0.0, 0.0)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "constraints", tuple(self.constraints))
        off = tuple(float(v) for v in self.grid_offset)
        if len(off) != 2 or not all(np.isfinite(off)):
            raise ValueError(f"key {self.name!r}: grid_offset must be two finite metres, got "
                             f"{self.grid_offset!r}")
        object.__setattr__(self, "grid_offset", off)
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
    def memo(self) -> dict:
        """Pose-independent values derived once per problem (e.g. a viewer's free depths)."""
        return self._memo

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
    def grid_origin(self) -> np.ndarray:
        """(3,) metres: where translation ``(0, 0)`` puts B's root (``C^A`` plus `grid_offset`)."""
        c = self.A.root
        if self.grid_offset == (0.0, 0.0):
            return c
        return np.asarray(c, dtype=np.float64) + np.array([*self.grid_offset, 0.0])

    @property
    def n_rotations(self) -> int:
        """Number of rotations on the grid, ``round(360 / step_deg)``."""
        return int(round(360.0 / float(self.step_deg)))

    def phi(self, k: int | np.ndarray) -> np.ndarray:
        """Rotation angle(s) of grid index `k`, degrees."""
        return np.asarray(k) * float(self.step_deg)

    def grid_pose(self, i: int, j: int, k: int) -> Pose:
        """The grid pose ``(C^A_xy + grid_offset + (i, j) step_xy, k step_deg)``."""
        c = self.grid_origin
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
    type other than ``lateral&lateral`` is ignored, as `mhvcsp.script` warns), ``parts``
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

