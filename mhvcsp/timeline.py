"""Key and transitional segments and their temporal normalisation (METHOD.md section 1).

With ``k`` key segment pairs each actor's capture splits into ``2k + 1`` segments: transitional
``T0`` (frame 0 up to the first key), key 0, transitional ``T1``, ..., key ``k-1`` and
transitional ``Tk`` (after the last key up to the end of the capture). Any transitional segment
may be empty. Each pair of corresponding segments is normalised to ``tau = min(tau_A, tau_B)``
frames: the shorter keeps all its frames, the longer keeps frames
``floor(m * tau_long / tau_short)``, ``m = 0..tau-1`` (relative to the segment start). The
normalised segments, concatenated in order, are the shared timeline.

When one actor's transitional segment is empty and the other's is not, ``tau = 0``: the pair
vanishes from the timeline and the other actor's frames there are dropped, so its source frame
jumps between the neighbouring key segments (the path stage reports that jump).
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .errors import SegmentError

if TYPE_CHECKING:  # pragma: no cover
    from .inputs.script import EditScript

__all__ = ["Segment", "Timeline", "build_timeline", "normalise", "ACTORS"]

ACTORS = ("A", "B")


def normalise(length: int, tau: int) -> np.ndarray:
    """(tau,) int64: offsets kept from a segment of `length` frames normalised to `tau`.

    ``floor(m * length / tau)`` for ``m = 0..tau-1``; with ``length == tau`` every frame.
    """
    length, tau = int(length), int(tau)
    if tau < 0 or length < tau:
        raise ValueError(f"cannot normalise {length} frames to {tau}; need 0 <= tau <= length")
    if tau == 0:
        return np.zeros(0, dtype=np.int64)
    return (np.arange(tau, dtype=np.int64) * length) // tau


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Segment:
    """One normalised pair of corresponding segments.

    Attributes
    ----------
    kind : str
        ``"key"`` or ``"transitional"``.
    index : int
        Key segment number, or transitional number (``T0`` before the first key, ``Ti`` after
        key ``i-1``).
    name : str
        The key's name, or ``"T<i>"``.
    source : dict[str, (start, stop)]
        Frame range of each actor's capture, end exclusive (possibly empty).
    start : int
        First timeline frame.
    length : int
        ``tau = min`` of the two source lengths (0 for a vanished segment).
    frames : dict[str, (length,) int64]
        Source frame of each actor per normalised frame.
    """

    kind: str
    index: int
    name: str
    source: dict
    start: int
    length: int
    frames: dict

    @property
    def stop(self) -> int:
        """One past the last timeline frame."""
        return self.start + self.length

    def source_length(self, actor: str) -> int:
        a, b = self.source[actor]
        return b - a

    def __repr__(self) -> str:
        return (f"Segment({self.kind} {self.name!r}, A={list(self.source['A'])}, "
                f"B={list(self.source['B'])}, timeline=[{self.start}, {self.stop}))")


@dataclass(frozen=True, eq=False)
class Timeline:
    """The shared timeline of the edited result.

    Attributes
    ----------
    segments : tuple of Segment
        ``T0, K0, T1, K1, ..., K(k-1), Tk`` in time order.
    source : dict[str, (n_frames,) int64]
        Source frame of actor ``"A"`` and ``"B"`` per timeline frame.
    n_frames : int
    capture_frames : dict[str, int]
        Length of each capture.
    """

    segments: tuple
    source: dict
    n_frames: int
    capture_frames: dict

    @property
    def keys(self) -> tuple:
        """The key segments, in order."""
        return tuple(s for s in self.segments if s.kind == "key")

    @property
    def transitionals(self) -> tuple:
        """The transitional segments ``T0..Tk``, in order (some may be empty)."""
        return tuple(s for s in self.segments if s.kind == "transitional")

    def segment_of(self, t: int) -> Segment:
        """The segment holding timeline frame `t` (empty segments hold none)."""
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
            raise TypeError(f"timeline frame must be an integer, got {type(t).__name__}")
        if not 0 <= t < self.n_frames:
            raise IndexError(f"timeline frame {t} is outside 0..{self.n_frames - 1}")
        full = [s for s in self.segments if s.length > 0]
        i = bisect.bisect_right([s.start for s in full], int(t)) - 1
        return full[i]

    def key(self, name_or_index: str | int) -> Segment:
        """A key segment by name or number."""
        keys = self.keys
        if isinstance(name_or_index, str):
            for s in keys:
                if s.name == name_or_index:
                    return s
            raise KeyError(f"no key segment named {name_or_index!r}; "
                           f"there are {[s.name for s in keys]}")
        return keys[name_or_index]

    def to_list(self) -> list[dict]:
        """Per timeline frame ``{"A": source, "B": source}`` (for timeline.json builders)."""
        a, b = self.source["A"].tolist(), self.source["B"].tolist()
        return [{"A": x, "B": y} for x, y in zip(a, b)]

    @classmethod
    def from_script(cls, script: "EditScript", n_frames_A: int | None = None,
                    n_frames_B: int | None = None) -> "Timeline":
        """The timeline of a validated script; capture lengths default to the checked ones."""
        counts = script.capture_frames or {}
        n_a = n_frames_A if n_frames_A is not None else counts.get("A")
        n_b = n_frames_B if n_frames_B is not None else counts.get("B")
        if n_a is None or n_b is None:
            raise SegmentError(f"{script.source}: the capture lengths are unknown; load the "
                               f"script with check_inputs=True or pass n_frames_A and n_frames_B")
        return build_timeline([k.A for k in script.keys], [k.B for k in script.keys], n_a, n_b,
                              [k.name for k in script.keys])


def _check_ranges(ranges: Sequence, n: int, actor: str, names: Sequence[str]) -> list:
    out = []
    prev_stop = 0
    for i, r in enumerate(ranges):
        try:
            start, stop = (int(v) for v in r)
        except (TypeError, ValueError):
            raise SegmentError(f"key[{i}] ({names[i]}).{actor} must be a (start, stop) pair of "
                               f"integers, got {r!r}") from None
        if not 0 <= start < stop:
            raise SegmentError(f"key[{i}] ({names[i]}).{actor} = [{start}, {stop}] is empty or "
                               f"reversed; give 0 <= start < stop (end exclusive)")
        if stop > n:
            raise SegmentError(f"key[{i}] ({names[i]}).{actor} = [{start}, {stop}] ends beyond "
                               f"the {n} frames of actor {actor}; use an end of at most {n}")
        if start < prev_stop:
            raise SegmentError(f"key[{i}] ({names[i]}).{actor} = [{start}, {stop}] overlaps or "
                               f"precedes the previous key segment, which ends at {prev_stop}; "
                               f"keys must be in time order without overlap")
        out.append((start, stop))
        prev_stop = stop
    return out


def build_timeline(key_ranges_A: Sequence, key_ranges_B: Sequence, n_A: int, n_B: int,
                   names: Sequence[str] | None = None) -> Timeline:
    """Segment both captures at their key ranges and normalise every pair.

    Parameters
    ----------
    key_ranges_A, key_ranges_B : sequence of (start, stop)
        Key segment frame ranges of each capture, end exclusive, in time order, same count.
    n_A, n_B : int
        Number of frames of each capture.
    names : sequence of str, optional
        Key segment names (default ``key0``, ``key1``, ...).
    """
    if len(key_ranges_A) != len(key_ranges_B):
        raise SegmentError(f"A has {len(key_ranges_A)} key segments and B has "
                           f"{len(key_ranges_B)}; key segments come in pairs")
    for actor, n in (("A", n_A), ("B", n_B)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise SegmentError(f"actor {actor} must have a positive whole number of frames, "
                               f"got {n!r}")
    names = list(names) if names is not None else [f"key{i}" for i in range(len(key_ranges_A))]
    if len(names) != len(key_ranges_A):
        raise SegmentError(f"{len(names)} names for {len(key_ranges_A)} key segments; give one "
                           f"name per key segment")
    ranges = {"A": _check_ranges(key_ranges_A, int(n_A), "A", names),
              "B": _check_ranges(key_ranges_B, int(n_B), "B", names)}
    totals = {"A": int(n_A), "B": int(n_B)}

    pieces = []  # (kind, index, name, {actor: (start, stop)})
    cursor = {"A": 0, "B": 0}
    for i, name in enumerate(names):
        pieces.append(("transitional", i, f"T{i}",
                       {a: (cursor[a], ranges[a][i][0]) for a in ACTORS}))
        pieces.append(("key", i, name, {a: ranges[a][i] for a in ACTORS}))
        cursor = {a: ranges[a][i][1] for a in ACTORS}
    pieces.append(("transitional", len(names), f"T{len(names)}",
                   {a: (cursor[a], totals[a]) for a in ACTORS}))

    segments = []
    columns = {"A": [], "B": []}
    start = 0
    for kind, index, name, source in pieces:
        lengths = {a: source[a][1] - source[a][0] for a in ACTORS}
        tau = min(lengths.values())
        frames = {}
        for a in ACTORS:
            f = source[a][0] + normalise(lengths[a], tau)
            frames[a] = _readonly(f)
            columns[a].append(f)
        segments.append(Segment(kind=kind, index=index, name=name, source=source, start=start,
                                length=tau, frames=frames))
        start += tau
    source = {a: _readonly(np.concatenate(columns[a]).astype(np.int64)) for a in ACTORS}
    return Timeline(segments=tuple(segments), source=source, n_frames=start,
                    capture_frames=totals)
