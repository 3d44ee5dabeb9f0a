"""Bounds on the relative placement ``(L, theta_A, theta_B)`` (METHOD.md section 6)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ScriptError
from ..geometry.placement import Pose

if TYPE_CHECKING:
    from .problem import KeyProblem

__all__ = ['Bounds']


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
                off = f"{rng[0] - v:.3g} below" if v < rng[0] else f"{v - rng[1]:.3g} above"
                return False, (f"bounds: {key} = {v:.4g} lies outside [{rng[0]:g}, {rng[1]:g}], "
                               f"{off} ({'metres' if key == 'L' else 'degrees'})")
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


