"""The disk cache of expensive intermediate results (MHVs, frame roots, solution groups).

`Cache` keeps arrays on disk keyed by everything they depend on; `fingerprint` identifies the
source frame files of a mesh sequence (paths, sizes, modification times), and `mhv_to_arrays` /
`mhv_from_arrays` turn an MHV into the arrays a cache entry holds and back.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .volumes.mhv import MHV

__all__ = ["Cache", "CacheWarning", "FORMAT", "fingerprint", "mhv_to_arrays", "mhv_from_arrays"]


FORMAT = 1
"""The layout of a cache entry; an entry of another format (or of another mhvcsp version, whose
results may differ) is recomputed."""

_META = ("__cache_format__", "__cache_mhvcsp__")


class CacheWarning(UserWarning):
    """Cache entries could not be used (damaged, partial, or written by another version) and
    are recomputed; the result is not affected."""


class Cache:
    """A folder of ``.npz`` files keyed by the SHA-256 of a JSON description of their inputs.

    ``Cache(None)`` caches nothing. Writes are atomic (temporary file, then rename), so a run
    that is interrupted leaves no corrupt entry. With `previous`, entries are also read from
    that folder (an earlier run's cache) but only ever written to `root`; `adopt_previous`
    then moves the entries of `previous` that `root` lacks into `root`.

    An entry that cannot be trusted (unreadable or truncated, a CRC error, written by another
    format or mhvcsp version, or a partial file an interrupted run left) is treated as missing,
    so it is recomputed and overwritten; the first one says so in a `CacheWarning`, once per
    cache, and `stale` lists them all.
    """

    def __init__(self, root: str | os.PathLike | None, *,
                 previous: str | os.PathLike | None = None):
        self.root = None if root is None else Path(root)
        self.previous = None if previous is None else Path(previous)
        self.stale: list[tuple[Path, str]] = []
        self._behind: dict | None = None   # (kind, key) -> Future, inside `writing_behind`
        self._writer: Any = None
        self._owner = 0

    @contextlib.contextmanager
    def writing_behind(self) -> Iterator["Cache"]:
        """In the ``with`` body, `save` hands each entry to one thread of this process that
        writes them in order, and returns: the copy into the page cache and the checksums
        leave the interpreter free (the paper edit's 65 entries, 212 MB, cost about 0.3-0.45
        CPU-s, and their wall time stalled the main thread between the stages). `load` of an
        entry still being written waits for it; a forked process saves as without it. On exit
        every entry is written and the first failed write raises (on an exception in the
        body, the writes not started are dropped and the body's exception raised). Nested,
        the outermost waits."""
        if self.root is None or self._behind is not None:
            yield self
            return
        from concurrent.futures import ThreadPoolExecutor

        self._behind, self._owner = {}, os.getpid()
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mhvcsp-cache")
        try:
            yield self
        except BaseException:
            self._writer.shutdown(wait=True, cancel_futures=True)
            raise
        else:
            self._writer.shutdown(wait=True)
            for done in self._behind.values():
                done.result()
        finally:
            self._behind, self._writer = None, None

    def adopt_previous(self) -> None:
        """Move the earlier run's entries that this cache does not have into it."""
        if self.root is None or self.previous is None or not self.previous.is_dir():
            return
        for src in self.previous.glob("*/*.npz"):
            if src.name.startswith("."):
                continue
            dst = self.root / src.parent.name / src.name
            if not dst.exists() and src not in {p for p, _ in self.stale}:
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)

    @staticmethod
    def key(description: Any) -> str:
        text = json.dumps(description, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        if self.root is None:
            return None
        pending = (self._behind.get((kind, key))
                   if self._behind is not None and os.getpid() == self._owner else None)
        if pending is not None:
            pending.result()
        for folder in (self.root, self.previous):
            if folder is None:
                continue
            path = folder / kind / f"{key}.npz"
            if path.exists():
                return self._read(path)
            partial = sorted((folder / kind).glob(f".{key}.*.npz"))
            if partial and not _writer_alive(partial[0]):
                self._distrust(partial[0], "is a partial entry an interrupted run left")
                return None
        return None

    def _read(self, path: Path) -> dict[str, np.ndarray] | None:
        from . import __version__

        try:
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}   # reading checks every CRC
        except Exception as exc:  # noqa: BLE001  (any damage: recomputed, never trusted)
            self._distrust(path, f"is damaged ({type(exc).__name__}: {exc})")
            return None
        fmt = arrays.pop(_META[0], None)
        version = arrays.pop(_META[1], None)
        if fmt is None or version is None:
            self._distrust(path, "was written by an older mhvcsp (no format mark)")
            return None
        if int(fmt) != FORMAT or str(version) != __version__:
            self._distrust(path, f"was written by mhvcsp {version} (cache format {int(fmt)}), "
                           f"not {__version__} (format {FORMAT})")
            return None
        return arrays

    def _distrust(self, path: Path, reason: str) -> None:
        import warnings

        if not self.stale:
            warnings.warn(CacheWarning(
                f"cache entry {path} {reason}; it is recomputed (as is any other such entry "
                f"of this cache, without another warning)"), stacklevel=4)
        self.stale.append((path, reason))

    def save(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Write the entry `key` of `kind` (its `arrays` not changed until it is written:
        `writing_behind`)."""
        if self.root is None:
            return
        if self._behind is not None and os.getpid() == self._owner:
            self._behind[kind, key] = self._writer.submit(self._write, kind, key, arrays)
        else:
            self._write(kind, key, arrays)

    def _write(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        from . import __version__

        folder = self.root / kind
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{key}.{os.getpid()}.npz"
        np.savez(tmp, **arrays, **{_META[0]: np.array(FORMAT), _META[1]: np.array(__version__)})
        os.replace(tmp, folder / f"{key}.npz")
        for partial in folder.glob(f".{key}.*.npz"):   # what an interrupted writer left
            if not _writer_alive(partial):
                partial.unlink(missing_ok=True)


def _writer_alive(partial: Path) -> bool:
    """Whether the process that is writing the temporary entry `partial` still runs."""
    pid = partial.name.split(".")[-2]
    if not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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
