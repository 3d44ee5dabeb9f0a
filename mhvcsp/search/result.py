"""The pose grid, the search window and the result values of the placement search.

A grid pose is ``(k, i, j)``: rotation ``phi = k * step_deg`` and B's root at
``C^A_xy + (i, j) * step_xy`` (METHOD.md section 6, FORMATS.md "Pose convention").
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import ScriptError

__all__ = ["Window", "SolutionGroup", "SearchResult", "grid_steps", "SOLUTION_COLUMNS"]


def grid_steps(pitch: float, step_xy: float, step_deg: float, *, name: str = "") -> tuple[int, int]:
    """Validate the grid; return ``(s, n_rot)``: xy step in voxels and the number of rotations.

    The xy step must be a whole number of voxels (then a translation is an exact integer shift
    of the placed MHV) and ``step_deg`` must divide 360.
    """
    where = f"key {name!r}: " if name else ""
    if not (step_xy > 0 and math.isfinite(step_xy)):
        raise ScriptError(f"{where}grid.step_xy must be > 0 metres, got {step_xy!r}")
    ratio = step_xy / pitch
    s = int(round(ratio))
    if s < 1 or abs(ratio - s) > 1e-6:
        raise ScriptError(
            f"{where}grid.step_xy = {step_xy:g} m is not a whole number of voxels of "
            f"{pitch:g} m; set grid.step_xy to a multiple of grid.voxel"
        )
    if not (step_deg > 0 and math.isfinite(step_deg)):
        raise ScriptError(f"{where}grid.step_deg must be > 0 degrees, got {step_deg!r}")
    n = 360.0 / step_deg
    n_rot = int(round(n))
    if n_rot < 1 or abs(n - n_rot) > 1e-9 * max(1.0, n):
        raise ScriptError(
            f"{where}grid.step_deg = {step_deg:g} does not divide 360; use e.g. 1, 2, 3, 5 or 10"
        )
    return s, n_rot


@dataclass(frozen=True)
class Window:
    """An explicit search window in grid units (inclusive index ranges of the translation grid).

    ``i = (lo, hi)`` and ``j = (lo, hi)`` bound the translation indices of every rotation; B's
    root lands at ``C^A_xy + (i, j) * step_xy``. ``rotations`` optionally restricts the rotation
    indices ``k`` (``phi = k * step_deg``). Without a `Window` the search uses, per rotation,
    every translation where the bounding boxes of A and of the placed B (grown by the contact
    tolerance) touch.
    """

    i: tuple[int, int]
    j: tuple[int, int]
    rotations: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        for axis in ("i", "j"):
            lo, hi = (int(v) for v in getattr(self, axis))
            if lo > hi:
                raise ValueError(f"Window.{axis} = ({lo}, {hi}) is empty; give (lo, hi) with lo <= hi")
            object.__setattr__(self, axis, (lo, hi))
        if self.rotations is not None:
            object.__setattr__(self, "rotations", tuple(sorted({int(k) for k in self.rotations})))


SOLUTION_COLUMNS = ("x", "y", "phi", "L", "theta_A", "theta_B")


@dataclass(frozen=True, eq=False)
class SolutionGroup:
    """Every solution of one key segment (METHOD.md section 6).

    Attributes
    ----------
    x, y : (n,) float64, metres
        Where B's root lands (A's capture coordinates).
    phi : (n,) float64, degrees in [0, 360)
        Rotation of B about the vertical through its root.
    L : (n,) float64, metres
        Horizontal distance ``|C^A C'^B|``.
    theta_A, theta_B : (n,) float64, degrees in (-180, 180]
        Signed angles of the relative placement (FORMATS.md "Pose convention").
    k, i, j : (n,) int64
        Grid indices of each pose (rotation, translation); the rows are sorted by them.
    """

    x: np.ndarray
    y: np.ndarray
    phi: np.ndarray
    L: np.ndarray
    theta_A: np.ndarray
    theta_B: np.ndarray
    k: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    i: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    j: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        n = len(np.asarray(self.x))
        for name in SOLUTION_COLUMNS:
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if len(arr) != n:
                raise ValueError(f"SolutionGroup.{name} has {len(arr)} rows, x has {n}")
            object.__setattr__(self, name, arr)
        for name in ("k", "i", "j"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.int64).reshape(-1)
            if len(arr) not in (0, n):
                raise ValueError(f"SolutionGroup.{name} has {len(arr)} rows, x has {n}")
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(len(self.x))

    @classmethod
    def empty(cls) -> "SolutionGroup":
        z = np.zeros(0)
        return cls(z, z, z, z, z, z)

    def poses(self) -> list:
        """The solutions as `mhvcsp.geometry.placement.Pose` values, in row order."""
        from ..geometry.placement import Pose

        return [Pose(float(x), float(y), float(p)) for x, y, p in zip(self.x, self.y, self.phi)]

    def keys(self) -> set[tuple[int, int, int]]:
        """The grid indices ``{(k, i, j)}`` of the solutions (for comparisons)."""
        return set(zip(self.k.tolist(), self.i.tolist(), self.j.tolist()))

    def to_csv(self, path: str | os.PathLike, *, dt: np.ndarray | None = None) -> None:
        """Write ``x,y,phi,L,theta_A,theta_B`` (metres, degrees), one row per solution; with
        `dt` ``(n,) int`` (frames, a key with a time shift) a last column ``dt``."""
        with open(path, "w", newline="", encoding="utf-8") as fh:
            fh.write(",".join(SOLUTION_COLUMNS + (("dt",) if dt is not None else ())) + "\r\n")
            text = [_repr_column(np.asarray(getattr(self, c), dtype=np.float64))
                    for c in SOLUTION_COLUMNS]
            if dt is not None:
                dt = np.asarray(dt, dtype=np.int64).reshape(-1)
                if len(dt) != len(self):
                    raise ValueError(f"dt has {len(dt)} rows, the group {len(self)}")
                text.append([str(v) for v in dt.tolist()])
            k = len(text)
            for lo in range(0, len(self), 65536):
                # the fields of the rows interleaved with their separators: one join, no
                # string made per row
                rows = min(65536, len(self) - lo)
                fields = [","] * (2 * k * rows)
                for c, t in enumerate(text):
                    fields[2 * c::2 * k] = t[lo:lo + rows]
                fields[2 * k - 1::2 * k] = ["\r\n"] * rows
                fh.write("".join(fields))

    @classmethod
    def from_csv(cls, path: str | os.PathLike) -> "SolutionGroup":
        """Read a file written by `to_csv` (the grid indices are not stored and come back empty)."""
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or tuple(h.strip() for h in header) != SOLUTION_COLUMNS:
                raise ValueError(
                    f"{path}: header must be {','.join(SOLUTION_COLUMNS)}; is this a solutions CSV?"
                )
        data = read_solution_columns(path, SOLUTION_COLUMNS)
        return cls(*(data[:, c] for c in range(len(SOLUTION_COLUMNS))))


def read_solution_columns(path: str | os.PathLike, columns=SOLUTION_COLUMNS) -> np.ndarray:
    """The named `columns` of a solutions CSV (FORMATS.md), ``(n, len(columns))`` float64, exact
    (NumPy's C reader: half a million rows in about a second). Raises `ScriptError` naming the
    file when its header lacks a column or a row does not parse."""
    import warnings

    with open(path, newline="", encoding="utf-8") as fh:
        header = next(csv.reader(fh), None)
    if header is None:
        return np.zeros((0, len(columns)))
    names = [h.strip() for h in header]
    missing = [c for c in columns if c not in names]
    if missing:
        raise ScriptError(f"{path}: the header lacks {', '.join(missing)} (FORMATS.md: "
                          f"{','.join(SOLUTION_COLUMNS)}); rerun 'mhvcsp edit'")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)    # a header without rows
            return np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2,
                              usecols=[names.index(c) for c in columns]).reshape(-1, len(columns))
    except ValueError as exc:
        raise ScriptError(f"{path}: {exc}; rerun 'mhvcsp edit'") from None


def _repr_column(values: np.ndarray) -> list[str]:
    """``repr`` of every value (the shortest text that reads back exactly); grid columns repeat
    few values, so those are formatted once each."""
    bits, inverse = np.unique(values.view(np.int64), return_inverse=True)  # -0.0 stays -0.0
    if 2 * len(bits) > len(values):
        return list(map(repr, values.tolist()))
    text = np.array(list(map(repr, bits.view(np.float64).tolist())), dtype=object)
    return text[inverse].tolist()


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Outcome of the placement search of one key segment.

    Attributes
    ----------
    name : str
        The key segment.
    status : str
        ``"ok"`` or ``"empty"``.
    group : SolutionGroup
        The solution group.
    survivors : tuple of (str, int)
        ``("window", N0)`` then the poses left after each constraint, in the order applied.
    seconds : float
        Wall-clock time of the search.
    explanation : str or None
        For an empty group: which constraint removed the last poses, how many, and what to relax.
    prepared : mhvcsp.search.cascade.Kept or None
        What the sub-grid refinement may reuse of the search's preparation (`search_many`
        with ``prepared``); not part of the result's value (no file or cache holds it).
    """

    name: str
    status: str
    group: SolutionGroup
    survivors: tuple
    seconds: float
    explanation: str | None = None
    prepared: object = field(default=None, repr=False)

    def to_json(self) -> dict:
        """The result.json entry of FORMATS.md (name, solutions, survivors, seconds)."""
        out = {
            "name": self.name,
            "status": self.status,
            "solutions": len(self.group),
            "survivors": [{"stage": s, "poses": int(n)} for s, n in self.survivors],
            "seconds": round(float(self.seconds), 6),
        }
        if self.explanation:
            out["explanation"] = self.explanation
        return out
