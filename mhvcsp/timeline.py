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

Multi-party scenes (`build_scene_timeline`, any number of actors, each key between two of them):
the timeline is still ``T0, K0, T1, ..., K(k-1), Tk`` in script order, one key after the other.
Key ``K_i`` is normalised over its two actors as above. Each actor's own transitional segment
(between two of its keys, or before its first / after its last) spans every timeline piece
from the end of its previous key to the start of its next one, whatever other actors do there,
and its frames are resampled to that span: ``floor(m * length / span)``, the same rule, which
drops frames when the span is shorter and shows frames twice (slower) when it is longer; an empty
one holds the previous key's last frame. The length of the piece ``T_i`` is fixed by the actors
whose own transitional segment ends there (the two actors of key ``i``, or everyone for the last
piece): the most that none of them needs stretching, ``min(length - frames already spanned)``
(0 at least). With two actors every span is one piece and this is the rule above.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .errors import SegmentError

if TYPE_CHECKING:  # pragma: no cover
    from .inputs.script import EditScript

__all__ = ["Segment", "Span", "Timeline", "build_timeline", "build_scene_timeline",
           "normalise", "resample", "ACTORS"]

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


def resample(length: int, span: int, hold: int = 0) -> np.ndarray:
    """(span,) int64: offsets of a segment of `length` frames shown over `span` timeline frames.

    ``floor(m * length / span)``, ``m = 0..span-1``: `normalise` when ``span <= length``, each
    frame shown once or twice or more when ``span > length``. An empty segment (``length ==
    0``) shows the offset `hold` (relative to the segment start, e.g. -1: the frame before it).
    """
    length, span = int(length), int(span)
    if length < 0 or span < 0:
        raise ValueError(f"cannot resample {length} frames to {span}; need both >= 0")
    if length == 0:
        return np.full(span, int(hold), dtype=np.int64)
    return (np.arange(span, dtype=np.int64) * length) // span if span else \
        np.zeros(0, dtype=np.int64)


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
    between : (str, str) or None
        A key's two actors (None for a transitional segment). In a multi-party timeline the
        other actors' `source` and `frames` here are the part of their own transitional
        segment that this piece shows (`Timeline.spans`).
    """

    kind: str
    index: int
    name: str
    source: dict
    start: int
    length: int
    frames: dict
    between: tuple | None = None

    @property
    def stop(self) -> int:
        """One past the last timeline frame."""
        return self.start + self.length

    def source_length(self, actor: str) -> int:
        a, b = self.source[actor]
        return b - a

    def __repr__(self) -> str:
        ranges = ", ".join(f"{a}={list(r)}" for a, r in self.source.items())
        return f"Segment({self.kind} {self.name!r}, {ranges}, timeline=[{self.start}, {self.stop}))"


@dataclass(frozen=True, eq=False)
class Span:
    """One actor's own segment on a multi-party timeline.

    Attributes
    ----------
    actor : str
    kind : str
        ``"key"`` or ``"transitional"``.
    key : int or None
        The key's index (script order) for a key span.
    before, after : int or None
        For a transitional span: the key indices of the actor's keys before and after it
        (None before its first / after its last key).
    source : (start, stop)
        The actor's capture frames, end exclusive (possibly empty).
    start, stop : int
        Timeline frames, end exclusive.
    """

    actor: str
    kind: str
    key: int | None
    before: int | None
    after: int | None
    source: tuple
    start: int
    stop: int

    @property
    def length(self) -> int:
        return self.stop - self.start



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
    spans_of: dict | None = None

    @property
    def actors(self) -> tuple:
        """Every actor's name."""
        return tuple(self.source)

    def spans(self, actor: str) -> tuple:
        """`actor`'s own segments in time order (`Span`): its keys and the transitional segments
        between them, each over the timeline frames it covers."""
        if self.spans_of is None:
            out = []
            for seg in self.segments:
                k = seg.index if seg.kind == "key" else None
                before = seg.index - 1 if seg.kind == "transitional" and seg.index > 0 else None
                after = seg.index if seg.kind == "transitional" and seg.index < len(self.keys) \
                    else None
                out.append(Span(actor, seg.kind, k, before, after, seg.source[actor], seg.start,
                                seg.stop))
            return tuple(out)
        return self.spans_of[actor]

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
        """Per timeline frame ``{actor: source, ...}`` (for timeline.json builders)."""
        cols = {a: f.tolist() for a, f in self.source.items()}
        return [{a: cols[a][t] for a in cols} for t in range(self.n_frames)]

    @classmethod
    def from_script(cls, script: "EditScript", n_frames_A: int | None = None,
                    n_frames_B: int | None = None, *, counts: dict | None = None) -> "Timeline":
        """The timeline of a validated script; capture lengths default to the checked ones
        (`counts`: every actor's, by name; `n_frames_A` / `_B` for a two-actor script)."""
        known = dict(script.capture_frames or {})
        known.update(counts or {})
        if n_frames_A is not None:
            known["A"] = n_frames_A
        if n_frames_B is not None:
            known["B"] = n_frames_B
        missing = [a for a in script.actors if known.get(a) is None]
        if missing:
            raise SegmentError(f"{script.source}: the capture lengths are unknown; load the "
                               f"script with check_inputs=True or pass n_frames_A and n_frames_B"
                               f" (or counts for actor {missing[0]})")
        if not script.is_pair:
            return build_scene_timeline([(k.between, k.A, k.B) for k in script.keys],
                                        {a: known[a] for a in script.actors},
                                        [k.name for k in script.keys])
        return build_timeline([k.A for k in script.keys], [k.B for k in script.keys],
                              known["A"], known["B"], [k.name for k in script.keys])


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
                                length=tau, frames=frames,
                                between=ACTORS if kind == "key" else None))
        start += tau
    source = {a: _readonly(np.concatenate(columns[a]).astype(np.int64)) for a in ACTORS}
    return Timeline(segments=tuple(segments), source=source, n_frames=start,
                    capture_frames=totals)


def build_scene_timeline(keys: Sequence, counts: dict, names: Sequence[str] | None = None
                         ) -> Timeline:
    """The timeline of a multi-party scene (module docstring).

    Parameters
    ----------
    keys : sequence of ((first, second), (start, stop), (start, stop))
        Every key segment in time order: its two actors' names and their frame ranges.
    counts : dict[str, int]
        Frames of every actor's capture, by name, in the scene's actor order.
    names : sequence of str, optional
        Key segment names (default ``key0``, ``key1``, ...).
    """
    actors = tuple(counts)
    for a, n in counts.items():
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise SegmentError(f"actor {a} must have a positive whole number of frames, got {n!r}")
    names = list(names) if names is not None else [f"key{i}" for i in range(len(keys))]
    if len(names) != len(keys):
        raise SegmentError(f"{len(names)} names for {len(keys)} key segments; give one name "
                           f"per key segment")
    ranges: dict = {a: [] for a in actors}   # actor -> [(key index, (start, stop))]
    between = []
    for i, (pair, ra, rb) in enumerate(keys):
        pair = tuple(pair)
        if len(pair) != 2 or pair[0] == pair[1] or any(a not in counts for a in pair):
            raise SegmentError(f"key[{i}] ({names[i]}) must be between two different actors of "
                               f"{list(actors)}, got {list(pair)}")
        between.append(pair)
        for a, r in zip(pair, (ra, rb)):
            mine = _check_ranges([r], int(counts[a]), a, [names[i]])[0]
            if ranges[a] and mine[0] < ranges[a][-1][1][1]:
                raise SegmentError(f"key[{i}] ({names[i]}).{a} = [{mine[0]}, {mine[1]}] overlaps "
                                   f"or precedes actor {a}'s previous key segment, which ends at "
                                   f"{ranges[a][-1][1][1]}; keys must be in time order without "
                                   f"overlap")
            ranges[a].append((i, mine))
    k = len(keys)
    # an actor's transitional segments: (before key, after key, (start, stop)) in time order
    trans: dict = {}
    for a in actors:
        cuts = [(None, 0)] + [(i, r[1]) for i, r in ranges[a]]
        nexts = [(i, r[0]) for i, r in ranges[a]] + [(None, int(counts[a]))]
        trans[a] = [(b, n, (s, e)) for (b, s), (n, e) in zip(cuts, nexts)]
    key_len = [min(r[1] - r[0] for r in (ra, rb)) for _, ra, rb in keys]
    piece_len: list = []   # T0, K0, T1, ... lengths as they are fixed

    def span_start(before):   # piece index where a transitional after key `before` starts
        return 0 if before is None else 2 * before + 2

    for i in range(k + 1):
        ending = [a for a in actors if i == k or a in between[i]]
        budget = None
        for a in ending:
            before, _, (s, e) = next(t for t in trans[a] if t[1] == (i if i < k else None))
            spanned = sum(piece_len[span_start(before):2 * i])
            room = max(0, (e - s) - spanned)
            budget = room if budget is None else min(budget, room)
        piece_len.append(int(budget))
        if i < k:
            piece_len.append(int(key_len[i]))
    starts = np.concatenate([[0], np.cumsum(piece_len)]).astype(np.int64)
    n_frames = int(starts[-1])
    source = {a: np.empty(n_frames, dtype=np.int64) for a in actors}
    piece_src: list = [dict() for _ in piece_len]
    spans: dict = {a: [] for a in actors}
    for a in actors:
        for i, r in ranges[a]:
            p = 2 * i + 1
            f = r[0] + normalise(r[1] - r[0], key_len[i])
            source[a][starts[p]:starts[p + 1]] = f
            piece_src[p][a] = (r, f)
            spans[a].append(Span(a, "key", i, None, None, r, int(starts[p]), int(starts[p + 1])))
        for before, after, (s, e) in trans[a]:
            p0 = span_start(before)
            p1 = 2 * (k if after is None else after)   # the span's last piece, a T
            t0, t1 = int(starts[p0]), int(starts[p1 + 1])
            f = s + resample(e - s, t1 - t0, hold=-1 if s > 0 else 0)
            source[a][t0:t1] = f
            spans[a].append(Span(a, "transitional", None, before, after, (s, e), t0, t1))
            cut = s
            for p in range(p0, p1 + 1):
                part = f[starts[p] - t0:starts[p + 1] - t0]
                stop = e if p == p1 else (max(cut, int(part[-1]) + 1) if len(part) else cut)
                piece_src[p][a] = ((cut, stop), part)
                cut = stop
    segments = []
    for p, length in enumerate(piece_len):
        i = p // 2
        kind = "key" if p % 2 else "transitional"
        segments.append(Segment(
            kind=kind, index=i, name=names[i] if p % 2 else f"T{i}",
            source={a: tuple(int(v) for v in piece_src[p][a][0]) for a in actors},
            start=int(starts[p]), length=int(length),
            frames={a: _readonly(np.array(piece_src[p][a][1], dtype=np.int64)) for a in actors},
            between=between[i] if p % 2 else None))
    return Timeline(segments=tuple(segments),
                    source={a: _readonly(source[a]) for a in actors}, n_frames=n_frames,
                    capture_frames={a: int(n) for a, n in counts.items()},
                    spans_of={a: tuple(sorted(v, key=lambda sp: (sp.start, sp.stop)))
                              for a, v in spans.items()})
