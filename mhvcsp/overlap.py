"""The whole-timeline interpenetration check (METHOD.md sections 8-9): for every timeline frame
(head, key segments, transitional segments, tail), the volume in which the forbidden pairs of
parts overlap on the edited meshes, at the MHV pitch.

Forbidden pairs: inside a key segment its own ``forbid`` (script order), elsewhere
`DEFAULT_PAIRS` (the two bodies). Each actor's frame is sampled by its voxels at the script's
pitch, in its capture coordinates: inside key segments those of the key problem's MHVs (already
built), elsewhere those voxelised once for the frame roots (`mhvcsp.volumes.frames`). The
voxels are placed by the timeline's rigid transforms and tested against the other actor
(`mhvcsp.geometry.interpenetration`): by its voxels (``method="voxels"``, the default) or by
Embree ray parity against its mesh (``method="rays"``). Volumes are in cubic metres. Where the
frames come from a `mhvcsp.volumes.frames.FrameStore`, a frame whose two placed bounding boxes,
or ground-plane polygons (each part's vertices' extents along
`mhvcsp.volumes.frames.N_DIRECTIONS` directions), stay
more than a voxel apart overlaps by nothing and is never voxelised (``method="voxels"``).

Contact is not overlap: a frame counts as overlapping when its volume exceeds `TOLERANCE_M3`
(5 cm^3, five 10 mm voxels).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .geometry.interpenetration import mhv_overlap, ray_overlap, voxel_overlap
from .volumes.frames import runs_of

__all__ = ["DEFAULT_PAIRS", "TOLERANCE_M3", "TimelineCheck", "FrameSource", "check_frames",
           "check_timeline", "frames_apart", "overlap_runs"]

DEFAULT_PAIRS = (("body", "body"),)
"""Forbidden pairs ``(A part, B part)`` outside key segments."""

TOLERANCE_M3 = 5e-6
"""Cubic metres: more overlap than this at a frame is interpenetration, less is contact."""


class FrameSource:
    """Voxels of each actor's part at each timeline frame, in capture coordinates.

    Parameters
    ----------
    timeline : mhvcsp.timeline.Timeline
    problems : list of KeyProblem
        Key problems in script order (their MHVs give the key segments' frames).
    frames : dict[str, dict[int, FrameVoxels]] or FrameStore
        Per actor, the voxels of the source frames outside key segments (a `FrameStore` also
        gives their bounding boxes, so that frames far apart need no voxels).
    pitch : float
    """

    def __init__(self, timeline, problems: Sequence, frames: dict, pitch: float):
        self.timeline = timeline
        self.problems = list(problems)
        self.frames = frames
        self.pitch = float(pitch)
        self._key_of = np.full(timeline.n_frames, -1, np.int64)
        for i, seg in enumerate(timeline.keys):
            self._key_of[seg.start:seg.stop] = i
        self._memo: dict = {}

    def key_index(self, t: int) -> int:
        """The key segment holding timeline frame `t`, or -1."""
        return int(self._key_of[t])

    def mhv(self, actor: str, key: int, part):
        """The key problem's MHV of `part` (None: the whole actor)."""
        vol = getattr(self.problems[key], actor)
        return vol.whole if part is None else vol.part(part)

    def runs(self, actor: str, t: int, part) -> np.ndarray:
        """(r, 4) int32 voxel runs of `part` (None: the whole actor) at timeline frame `t`."""
        key = (actor, t, part)
        if key in self._memo:
            return self._memo[key]
        i = self.key_index(t)
        if i >= 0:
            out = runs_of(self.mhv(actor, i, part).at_frame(t - self.timeline.keys[i].start),
                          is_sorted=True)
        else:
            fv = self.frames[actor][int(self.timeline.source[actor][t])]
            out = runs_of(fv.voxels(None)) if part is None else fv.runs[part]
        if part is None or i >= 0:
            self._memo[key] = out
        return out

    def box(self, actor: str, t: int, part) -> np.ndarray | None:
        """(2, 3) float ``[min, max]`` metres of `part` at timeline frame `t` outside key
        segments when the frames know it (a `FrameStore`), else None."""
        if self.key_index(t) >= 0 or not hasattr(self.frames, "box"):
            return None
        return self.frames.box(actor, int(self.timeline.source[actor][t]), part)

    def extents(self, actor: str, t: int, part) -> np.ndarray | None:
        """(N_DIRECTIONS,) float metres, the ground-plane extents of `part` at timeline frame `t`
        outside key segments when the frames know them (`FrameStore.extents`), else None."""
        if self.key_index(t) >= 0 or not hasattr(self.frames, "extents"):
            return None
        return self.frames.extents(actor, int(self.timeline.source[actor][t]), part)

    def has_part(self, actor: str, part) -> bool:
        if part is None:
            return True
        if self.problems:
            return part in getattr(self.problems[0], actor).parts
        some = next(iter(self.frames[actor].values()), None)
        return some is not None and part in some.runs

    def pairs(self, t: int, script_keys, default=DEFAULT_PAIRS) -> tuple:
        """The forbidden pairs at timeline frame `t`."""
        i = self.key_index(t)
        return tuple(script_keys[i].forbid) if i >= 0 else tuple(default)


def frames_apart(source: FrameSource, transforms: dict, frames: Sequence[int], pair) -> np.ndarray:
    """(n,) bool: per timeline frame, whether `pair`'s parts are proven apart there by their
    placed bounding boxes or ground polygons, all frames at once: such a frame overlaps by
    nothing (``method="voxels"``). False where the frames do not know their boxes (key
    segments, or frames not in a `FrameStore`).

    Boxes: A's voxel centres lie in its box, and a centre counts inside B only in a cell of B
    whose centre lies in B's box, within half a voxel diagonal (so a voxel of slack). Ground
    polygons (`_extents_apart_many`): where A's polygon mapped into B stays more than a voxel
    from B's along one of the directions."""
    frames = np.asarray(frames, np.int64).reshape(-1)
    out = np.zeros(len(frames), bool)
    pa, pb = pair
    rows, boxes_a, boxes_b = [], [], []
    for n, t in enumerate(frames.tolist()):
        box_a, box_b = source.box("A", t, pa), source.box("B", t, pb)
        if box_a is not None and box_b is not None:
            rows.append(n)
            boxes_a.append(box_a)
            boxes_b.append(box_b)
    if not rows:
        return out
    rows = np.asarray(rows)
    t_sel = frames[rows]
    to_b = np.linalg.solve(np.asarray(transforms["B"], float)[t_sel],
                           np.asarray(transforms["A"], float)[t_sel])
    box_a, box_b = np.asarray(boxes_a, float), np.asarray(boxes_b, float)
    pitch = source.pitch
    pick = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    corners = np.stack([box_a[:, pick[:, d], d] for d in range(3)], axis=2)   # (k, 8, 3)
    moved = np.einsum("kij,kcj->kci", to_b[:, :3, :3], corners) + to_b[:, None, :3, 3]
    near = np.all(moved.max(1) >= box_b[:, 0] - pitch, axis=1) & np.all(
        moved.min(1) <= box_b[:, 1] + pitch, axis=1)
    apart = ~near
    ext = [(k, source.extents("A", int(t), pa), source.extents("B", int(t), pb))
           for k, t in enumerate(t_sel.tolist()) if near[k]]
    ext = [e for e in ext if e[1] is not None and e[2] is not None]
    if ext:
        k = np.array([e[0] for e in ext])
        apart[k] = _extents_apart_many(np.array([e[1] for e in ext], float),
                                       np.array([e[2] for e in ext], float), to_b[k], pitch)
    out[rows] = apart
    return out


def _extents_apart_many(ext_a, ext_b, to_b, pitch: float) -> np.ndarray:
    """Per frame, whether A's ground polygon (`ground_extents` ``(k, n)``, n even) mapped by
    `to_b` ``(k, 4, 4)`` (a turn about z and a shift; other mappings: False, the boxes decide)
    stays more than a voxel from B's ``(k, n)`` along one of the directions. A voxel centre
    lies in the plan hull of its mesh's vertices (outside it, its z line misses the mesh and
    its x and y lines each have an empty half-line: at least 4 of the voxeliser's 6 votes say
    outside); B's cells count within half a voxel diagonal of their centres. ``R^T u_k`` lies
    between two directions ``d_j``, ``d_j+1``: ``R^T u_k = a d_j + b d_j+1`` (a, b >= 0)
    bounds A's support by ``a h_j + b h_j+1``."""
    r = np.asarray(to_b, float)
    flat = (np.abs(r[:, 2, 2] - 1.0) <= 1e-9) & (np.abs(r[:, 0, 2]) <= 1e-9) & (
        np.abs(r[:, 1, 2]) <= 1e-9)
    n = ext_a.shape[1]
    step = 2.0 * np.pi / n
    q = (-np.arctan2(r[:, 1, 0], r[:, 0, 0]) / step) % n
    j0 = np.floor(q).astype(np.int64)
    rest = (q - j0) * step
    a, b = np.sin(step - rest) / np.sin(step), np.sin(rest) / np.sin(step)
    k = np.arange(n)
    rows = np.arange(len(ext_a))[:, None]
    support = a[:, None] * ext_a[rows, (k + j0[:, None]) % n] \
        + b[:, None] * ext_a[rows, (k + j0[:, None] + 1) % n]   # of A along R^T u_k
    u = np.c_[np.cos(k * step), np.sin(k * step)]
    lowest = r[:, :2, 3] @ u.T - support[:, (k + n // 2) % n]   # min of u_k . (R x + t) over A
    return flat & np.any(lowest > ext_b + pitch, axis=1)


def _count(source: FrameSource, t: int, pair, transforms: dict, method: str,
           meshes: Callable | None) -> int:
    """`overlap_runs` without the culling by boxes and polygons."""
    pa, pb = pair
    ta, tb = transforms["A"][t], transforms["B"][t]
    runs_a = source.runs("A", t, pa)
    if method == "voxels":
        return voxel_overlap(runs_a, ta, source.runs("B", t, pb), tb, source.pitch)
    if method == "rays":
        return ray_overlap(runs_a, ta, meshes(int(source.timeline.source["B"][t]), pb), tb,
                           source.pitch)
    raise ValueError(f"unknown overlap method {method!r}; use 'voxels' or 'rays'")


def overlap_runs(source: FrameSource, t: int, pair, transforms: dict, *, method: str = "voxels",
                 meshes: Callable | None = None) -> int:
    """Voxels of A's part inside B's part at timeline frame `t` (see the module docstring)."""
    if method == "voxels" and frames_apart(source, transforms, [t], pair)[0]:
        return 0
    return _count(source, t, pair, transforms, method, meshes)


@dataclass(frozen=True, eq=False)
class TimelineCheck:
    """The per-frame check of a whole timeline.

    Attributes
    ----------
    volume_m3 : (n_frames,) float
        Per timeline frame, the largest overlap volume over the forbidden pairs, m^3.
    pair : list of (str, str) or None
        The pair of that volume (None where nothing is forbidden or nothing overlaps).
    segment : list of str
        The segment of each frame.
    method : str
    pitch : float
    seconds : float
    tolerance_m3 : float
    """

    volume_m3: np.ndarray
    pair: list
    segment: list
    method: str
    pitch: float
    seconds: float
    tolerance_m3: float = TOLERANCE_M3

    @property
    def overlapping(self) -> np.ndarray:
        """Timeline frames whose overlap exceeds the tolerance."""
        return np.flatnonzero(self.volume_m3 > self.tolerance_m3)

    def summary(self) -> dict:
        bad = self.overlapping
        worst = int(np.argmax(self.volume_m3)) if len(self.volume_m3) else 0
        runs = []
        for chunk in np.split(bad, np.flatnonzero(np.diff(bad) > 1) + 1) if len(bad) else []:
            t0, t1 = int(chunk[0]), int(chunk[-1])
            runs.append({"frames": [t0, t1], "segment": self.segment[t0],
                         "worst_m3": float(self.volume_m3[t0:t1 + 1].max())})
        out = {"frames": int(len(self.volume_m3)), "frames_overlapping": int(len(bad)),
               "collision_free": bool(len(bad) == 0),
               "worst_m3": float(self.volume_m3[worst]) if len(self.volume_m3) else 0.0,
               "worst_frame": worst, "worst_segment": self.segment[worst] if self.segment else "",
               "worst_pair": list(self.pair[worst]) if self.pair and self.pair[worst] else None,
               "runs": runs}
        return out

    def to_json(self) -> dict:
        """``metrics.frames`` of result.json (volumes in m^3; the seconds go to ``timing``)."""
        return {"unit": "m3", "method": self.method, "pitch_m": self.pitch,
                "tolerance_m3": self.tolerance_m3,
                "summary": self.summary(),
                "volume_m3": [float(v) for v in self.volume_m3],
                "pair": [list(p) if p else None for p in self.pair],
                "segment": list(self.segment)}

    def line(self) -> str:
        """One sentence for the command line."""
        s = self.summary()
        if s["collision_free"]:
            return (f"no timeline frame overlaps (all {s['frames']} checked; largest "
                    f"{s['worst_m3'] * 1e6:.1f} cm^3 at frame {s['worst_frame']})")
        where = ", ".join(f"{r['segment']} {r['frames'][0]}-{r['frames'][1]}" for r in s["runs"])
        return (f"{s['frames_overlapping']} of {s['frames']} timeline frames overlap by more than "
                f"{self.tolerance_m3 * 1e6:g} cm^3 (worst {s['worst_m3'] * 1e3:.2f} litres at frame "
                f"{s['worst_frame']}, {s['worst_segment']}, {s['worst_pair']}): {where}")


def check_frames(source: FrameSource, transforms: dict, frames: Sequence[int], script_keys, *,
                 method: str = "voxels", meshes: Callable | None = None,
                 default=DEFAULT_PAIRS) -> tuple[np.ndarray, list]:
    """``(volumes (n,) m^3, worst pairs)`` of the given timeline frames. With
    ``method="voxels"`` the frames of a key segment are checked all at once on its MHVs
    (`mhv_overlap`: its rigid edits are constant)."""
    if method not in ("voxels", "rays"):
        raise ValueError(f"unknown overlap method {method!r}; use 'voxels' or 'rays'")
    frames = [int(t) for t in frames]
    vol = np.zeros(len(frames))
    worst: list = [None] * len(frames)
    p3 = source.pitch ** 3
    tl = source.timeline
    at = {t: n for n, t in enumerate(frames)}

    def record(n, pair, v):
        if worst[n] is None or v > vol[n]:
            vol[n], worst[n] = v, pair

    done = set()
    if method == "voxels":
        for i, seg in enumerate(tl.keys):
            rows = [(at[t], t) for t in range(seg.start, seg.stop) if t in at]
            if not rows:
                continue
            for pair in source.pairs(seg.start, script_keys, default):
                pair = tuple(pair)
                if not (source.has_part("A", pair[0]) and source.has_part("B", pair[1])):
                    continue
                counts = mhv_overlap(source.mhv("A", i, pair[0]), transforms["A"][seg.start],
                                     source.mhv("B", i, pair[1]), transforms["B"][seg.start])
                for n, t in rows:
                    record(n, pair, counts[t - seg.start] * p3)
            done.update(t for _, t in rows)
    rest = [(n, t) for n, t in enumerate(frames) if t not in done]
    apart: dict = {}
    if method == "voxels":   # the culling of `overlap_runs`, all frames of a pair at once
        by_pair: dict = {}
        for n, t in rest:
            for pair in source.pairs(t, script_keys, default):
                by_pair.setdefault(tuple(pair), []).append(t)
        for pair, ts in by_pair.items():
            apart[pair] = dict(zip(ts, frames_apart(source, transforms, ts, pair).tolist()))
    for n, t in rest:
        for pair in source.pairs(t, script_keys, default):
            pair = tuple(pair)
            if not (source.has_part("A", pair[0]) and source.has_part("B", pair[1])):
                continue
            count = 0 if apart.get(pair, {}).get(t, False) else _count(
                source, t, pair, transforms, method, meshes)
            record(n, pair, count * p3)
    return vol, worst


def check_timeline(source: FrameSource, transforms: dict, script_keys, *, method: str = "voxels",
                   meshes: Callable | None = None, default=DEFAULT_PAIRS,
                   tolerance_m3: float = TOLERANCE_M3) -> TimelineCheck:
    """`TimelineCheck` of every timeline frame. `transforms` ``{actor: (n, 4, 4)}`` map each
    actor's capture coordinates into the scene; `meshes(source_frame, part)` gives B's
    ``(vertices, faces)`` for ``method="rays"``."""
    t0 = time.perf_counter()
    tl = source.timeline
    vol, worst = check_frames(source, transforms, range(tl.n_frames), script_keys, method=method,
                              meshes=meshes, default=default)
    names = [""] * tl.n_frames
    for seg in tl.segments:
        for t in range(seg.start, seg.stop):
            names[t] = seg.name
    worst = [w if v > 0 else None for v, w in zip(vol, worst)]
    return TimelineCheck(volume_m3=vol, pair=worst, segment=names, method=method,
                         pitch=source.pitch, seconds=time.perf_counter() - t0,
                         tolerance_m3=tolerance_m3)
