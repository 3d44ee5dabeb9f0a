"""The two tolerances of the interaction dictionary (METHOD.md section 4, docs/internals.md).

``e_t`` (frames) relaxes every equality with ``T_start``/``T_end`` and the "never" ordering;
``e_c`` (metres, default one voxel) says how close two voxels must be to be in contact. The
contact neighbourhood is ``N = {d in Z^3 : |d|_2 <= e_c / p + 1e-9}``: for ``e_c = p`` the voxel
itself and its 6 face neighbours, for ``e_c = 0`` the voxel itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Tolerances"]


@dataclass(frozen=True)
class Tolerances:
    """Time and contact tolerances of one key segment.

    Attributes
    ----------
    frames : int
        ``e_t >= 0``, frames: ``t_start <= e_t`` counts as the start, ``t_end >= T_end - e_t``
        as the end.
    contact : float or None
        ``e_c >= 0``, metres; ``None`` means one voxel pitch.
    """

    frames: int = 0
    contact: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.frames, bool) or not isinstance(self.frames, (int, np.integer)):
            raise ValueError(
                f"tolerance.frames must be a whole number of frames, got {self.frames!r}; "
                "write e.g. frames = 1"
            )
        if self.frames < 0:
            raise ValueError(f"tolerance.frames must be >= 0, got {self.frames}; use 0 or more")
        object.__setattr__(self, "frames", int(self.frames))
        if self.contact is not None:
            c = float(self.contact)
            if not math.isfinite(c) or c < 0:
                raise ValueError(
                    f"tolerance.contact must be a distance >= 0 in metres, got {self.contact!r}; "
                    "omit it for one voxel"
                )
            object.__setattr__(self, "contact", c)

    def contact_radius(self, pitch: float) -> float:
        """``e_c`` in metres for voxel pitch `pitch` (metres)."""
        return float(pitch) if self.contact is None else float(self.contact)

    def contact_offsets(self, pitch: float) -> np.ndarray:
        """The contact neighbourhood ``N``, (m, 3) int32, lexicographically sorted.

        Always contains ``(0, 0, 0)``; ``pitch`` is the voxel edge length in metres.
        """
        if not pitch > 0:
            raise ValueError(f"voxel pitch must be > 0 metres, got {pitch!r}")
        r = self.contact_radius(pitch) / float(pitch) + 1e-9
        n = int(math.floor(r))
        ax = np.arange(-n, n + 1)
        d = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
        d = d[(d.astype(np.float64) ** 2).sum(axis=1) <= r * r]
        order = np.lexsort((d[:, 2], d[:, 1], d[:, 0]))
        return np.ascontiguousarray(d[order], dtype=np.int32)
