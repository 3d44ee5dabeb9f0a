"""Solution groups handed from a worker process to its parent through shared memory.

A key segment's group holds up to millions of solutions (nine ``(n,)`` arrays, tens of MB);
returned through the process pool's pipe it is pickled, copied through the pipe while the worker
waits for the parent to read it, and unpickled. Instead the worker writes the arrays into one
file in shared memory (``/dev/shm`` where there is one) and returns its name; the parent maps
the file copy-on-write and deletes it at once, so the arrays are read in place.
"""
from __future__ import annotations

import mmap
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from .result import SolutionGroup

__all__ = ["Handed", "hand_over", "take_over", "hand_back", "take_back", "handoff_folder",
           "remove_orphans", "PREFIX", "hand_over_object", "take_over_object"]

_FIELDS = ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j")


@dataclass(frozen=True)
class Handed:
    """A solution group written by `hand_over`: the file and the ``(field, dtype, rows)`` of
    each array, stored one after the other; or an object written by `hand_over_object` (its
    ``layout`` as said there)."""

    path: str
    layout: tuple


PREFIX = "mhvcsp-search-"


def handoff_folder() -> tempfile.TemporaryDirectory:
    """A new private folder ``mhvcsp-search-PID-xxxx`` for `hand_over`, in shared memory where
    there is some (else the temporary folder); the parent removes it with whatever a failed
    worker left in it. Folders that a process killed outright (SIGKILL, no chance to clean up)
    left behind are removed first: their PID no longer runs."""
    shm = "/dev/shm"
    where = shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else tempfile.gettempdir()
    remove_orphans(where)
    return tempfile.TemporaryDirectory(prefix=f"{PREFIX}{os.getpid()}-", dir=where)


def remove_orphans(where: str) -> list[str]:
    """Remove the hand-off folders in `where` whose owning process has exited; their paths."""
    import shutil

    removed = []
    try:
        names = os.listdir(where)
    except OSError:
        return removed
    for name in names:
        pid = name[len(PREFIX):].split("-", 1)[0]
        if not name.startswith(PREFIX) or not pid.isdigit() or _alive(int(pid)):
            continue
        path = os.path.join(where, name)
        try:
            if os.stat(path).st_uid != os.getuid():
                continue
        except OSError:
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def hand_over(group: SolutionGroup, folder: str) -> Handed:
    """Write `group` into a new file in `folder` (see `handoff_folder`)."""
    fd, path = tempfile.mkstemp(prefix="group-", dir=folder)
    layout = []
    try:
        with os.fdopen(fd, "wb") as fh:
            for name in _FIELDS:
                arr = np.ascontiguousarray(getattr(group, name))
                fh.write(memoryview(arr).cast("B"))
                layout.append((name, arr.dtype.str, len(arr)))
    except BaseException:
        os.unlink(path)
        raise
    return Handed(path, tuple(layout))


def take_over(handed: Handed) -> SolutionGroup:
    """The group of `handed`, its arrays mapped from the file (writable, copy-on-write); the
    file is deleted."""
    try:
        size = sum(np.dtype(dt).itemsize * n for _, dt, n in handed.layout)
        if size == 0:
            return SolutionGroup.empty()
        with open(handed.path, "rb") as fh:
            buf = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)
    finally:
        os.unlink(handed.path)
    arrays = {}
    offset = 0
    for name, dt, n in handed.layout:
        arrays[name] = np.frombuffer(buf, dtype=dt, count=n, offset=offset)
        offset += np.dtype(dt).itemsize * n
    return SolutionGroup(**arrays)


_ALIGN = 64
"""Bytes: every buffer `hand_over_object` writes starts at a multiple (numba types an unaligned
array apart, another specialisation of every kernel it reaches)."""


def hand_over_object(obj, folder: str) -> Handed:
    """Write `obj` (picklable; its arrays' data out of band, protocol 5) into a new file in
    `folder`: the pickle, then every buffer at a multiple of `_ALIGN` bytes. ``layout``:
    ``(pickle bytes, ((offset, bytes, readonly), ...))``."""
    import pickle

    buffers: list = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    fd, path = tempfile.mkstemp(prefix="prepared-", dir=folder)
    parts = []
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            at = len(data)
            for b in buffers:
                raw = b.raw()
                pad = -at % _ALIGN
                fh.write(b"\0" * pad)
                at += pad
                fh.write(raw)
                parts.append((at, raw.nbytes, bool(raw.readonly)))
                at += raw.nbytes
    except BaseException:
        os.unlink(path)
        raise
    return Handed(path, (len(data), tuple(parts)))


def take_over_object(handed: Handed):
    """The object of `handed` (`hand_over_object`), its arrays mapped from the file in place
    (copy-on-write; read-only where they were); the file is deleted."""
    import pickle

    n, parts = handed.layout
    size = max([n] + [at + nb for at, nb, _ in parts])
    try:
        with open(handed.path, "rb") as fh:
            buf = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)
    finally:
        os.unlink(handed.path)
    view = memoryview(buf)
    buffers = [view[at:at + nb].toreadonly() if ro else view[at:at + nb]
               for at, nb, ro in parts]
    return pickle.loads(view[:n], buffers=buffers)


def hand_back(result, folder: str) -> tuple:
    """What a worker returns for `result` (a `SearchResult`): ``(result without its group,
    Handed)``, the group handed over through `folder` (`hand_over`); ``(result, None)`` when
    shared memory has no room for it (a small /dev/shm: the group goes through the pipe)."""
    import dataclasses

    try:
        handed = hand_over(result.group, folder)
    except OSError:
        return result, None
    return dataclasses.replace(result, group=SolutionGroup.empty()), handed


def take_back(sent: tuple):
    """The `SearchResult` of what `hand_back` returned, its group taken over (`take_over`), and
    its ``prepared``, when handed over (`hand_over_object`), taken over into a
    `mhvcsp.search.cascade.Kept`."""
    import dataclasses

    result, handed = sent
    if handed is not None:
        result = dataclasses.replace(result, group=take_over(handed))
    if isinstance(result.prepared, Handed):
        from .cascade import Kept

        result = dataclasses.replace(result, prepared=Kept(take_over_object(result.prepared)))
    return result
