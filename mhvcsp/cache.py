"""The disk cache of expensive intermediate results (MHVs, frame roots, solution groups).

`Cache` keeps arrays on disk keyed by everything they depend on; `fingerprint` identifies the
source frame files of a mesh sequence (paths, sizes, modification times), and `mhv_to_arrays` /
`mhv_from_arrays` turn an MHV into the arrays a cache entry holds and back.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .volumes.mhv import MHV

__all__ = ["Cache", "fingerprint", "mhv_to_arrays", "mhv_from_arrays"]


class Cache:
    """A folder of ``.npz`` files keyed by the SHA-256 of a JSON description of their inputs.

    ``Cache(None)`` caches nothing. Writes are atomic (temporary file, then rename), so a run
    that is interrupted leaves no corrupt entry. With `previous`, entries are also read from
    that folder (an earlier run's cache) but only ever written to `root`; `adopt_previous`
    then moves the entries of `previous` that `root` lacks into `root`.
    """

    def __init__(self, root: str | os.PathLike | None, *,
                 previous: str | os.PathLike | None = None):
        self.root = None if root is None else Path(root)
        self.previous = None if previous is None else Path(previous)

    def adopt_previous(self) -> None:
        """Move the earlier run's entries that this cache does not have into it."""
        if self.root is None or self.previous is None or not self.previous.is_dir():
            return
        for src in self.previous.glob("*/*.npz"):
            dst = self.root / src.parent.name / src.name
            if not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)

    @staticmethod
    def key(description: Any) -> str:
        text = json.dumps(description, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        if self.root is None:
            return None
        path = self.root / kind / f"{key}.npz"
        if not path.exists() and self.previous is not None:
            path = self.previous / kind / f"{key}.npz"
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except Exception:  # a damaged entry is recomputed, never trusted
            return None

    def save(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        if self.root is None:
            return
        folder = self.root / kind
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{key}.{os.getpid()}.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, folder / f"{key}.npz")


def fingerprint(seq, frames: np.ndarray) -> list | None:
    """Paths, sizes and mtimes of the distinct source frames `frames` of a mesh sequence.

    None for a sequence without files (in memory, or generated from a BVH clip): its results
    are not cached, since nothing on disk identifies them.
    """
    out = []
    for k in np.unique(frames).tolist():
        path = seq.path(k) if hasattr(seq, "path") else None
        if path is None:
            return None
        st = os.stat(path)
        out.append((str(path), st.st_size, st.st_mtime_ns))
    return out


def mhv_to_arrays(m: MHV) -> dict[str, np.ndarray]:
    """The arrays of a cache entry holding `m`."""
    return {"ijk": m.ijk, "t_start": m.t_start, "t_end": m.t_end, "frames": m.frames,
            "facing": m.facing, "meta": np.array([m.pitch, m.tau], dtype=np.float64)}


def mhv_from_arrays(d: dict[str, np.ndarray], name: str) -> MHV:
    """The MHV named `name` from the arrays of `mhv_to_arrays`."""
    pitch, tau = d["meta"]
    return MHV(pitch=float(pitch), tau=int(tau), ijk=d["ijk"], t_start=d["t_start"],
               t_end=d["t_end"], frames=d["frames"], facing=d["facing"], name=name)
