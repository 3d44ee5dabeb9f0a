"""The ground truth of the synthetic fight, and a slow, obvious check of it.

`ground_truth` is the content of ``ground_truth.json`` (see `mhvcsp.synth`): where the editor
should put B in every key segment. `check_key` evaluates a key segment's interaction and
fidelity conditions at a placement of B on the signed distance field, which the tests use to
prove the data right.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..inputs.capsules import occupied_voxels
from .capture import head_track
from .choreography import Choreography
from .design import FPS, STEP_DEG, STEP_XY, VOXEL
from .humanoid import PARTS

__all__ = ["segment_voxels", "grid_pose", "ground_truth", "KeyCheck", "check_key"]


def signed_deg(a: np.ndarray, b: np.ndarray) -> float:
    ang = math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))
    return 180.0 if ang <= -180.0 else ang


def rot2(deg: float) -> np.ndarray:
    r = math.radians(deg)
    return np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])


def segment_voxels(choreo: Choreography, actor: str, seg: int, *, pitch: float = VOXEL,
                   matrix: np.ndarray | None = None) -> dict:
    """Per part, the occupied voxels of every normalised frame of segment `seg`.

    Returns ``{part: [ (m_t, 3) int64 per frame ]}``, in the actor's capture coordinates
    (or those of `matrix`, a 4x4 map from the world).
    """
    out = {p: [] for p in PARTS}
    for f in choreo.normalised_frames(actor, seg):
        parts = choreo.parts_at(actor, choreo.source_time(actor, int(f)), matrix=matrix)
        for p in PARTS:
            blend = choreo.builds[actor].blend if p == "body" else 0.0
            out[p].append(occupied_voxels(parts[p][0], pitch, blend=blend))
    return out


_KEY_BITS = 21


def _encode(v: np.ndarray) -> np.ndarray:
    """(m,) int64 keys of voxel indices (m, 3), order-preserving (lexicographic)."""
    v = np.asarray(v, np.int64) + (1 << (_KEY_BITS - 1))
    return (v[:, 0] << (2 * _KEY_BITS)) | (v[:, 1] << _KEY_BITS) | v[:, 2]


def _decode(k: np.ndarray) -> np.ndarray:
    mask = (1 << _KEY_BITS) - 1
    v = np.stack([k >> (2 * _KEY_BITS), (k >> _KEY_BITS) & mask, k & mask], axis=1)
    return v - (1 << (_KEY_BITS - 1))


def voxel_root(frames: dict, pitch: float) -> np.ndarray:
    keys = np.unique(np.concatenate([_encode(v) for p in frames.values() for v in p]))
    return (_decode(keys).mean(axis=0) + 0.5) * pitch


def mean_facing(gaze_file: np.ndarray) -> np.ndarray:
    g = np.stack([gaze_file[:, 0], -gaze_file[:, 2]], axis=1)    # back to capture (x, y)
    g = g / np.linalg.norm(g, axis=1, keepdims=True)
    m = g.mean(axis=0)
    return m / np.hypot(*m)


def grid_pose(pose: dict, root_A: np.ndarray, *, step_xy: float = STEP_XY,
              step_deg: float = STEP_DEG) -> dict:
    """The search-grid pose nearest to a continuous pose ``{"x", "y", "phi"}``."""
    x = root_A[0] + round((pose["x"] - root_A[0]) / step_xy) * step_xy
    y = root_A[1] + round((pose["y"] - root_A[1]) / step_xy) * step_xy
    phi = (round(pose["phi"] / step_deg) * step_deg) % 360.0
    return {"x": float(x), "y": float(y), "phi": float(phi)}


def ground_truth(choreo: Choreography, *, pitch: float = VOXEL, voxels: dict | None = None) -> dict:
    """The ``ground_truth.json`` content (see the module docstring).

    `voxels` may hold ``{(actor, seg): segment_voxels(...)}`` already computed.
    """
    rel = choreo.relative_matrix()
    phi = math.degrees(math.atan2(rel[1, 0], rel[0, 0])) % 360.0
    gaze = {a: head_track(choreo, a)[1] for a in "AB"}
    keys = []
    for i, s in enumerate(choreo.segments):
        if s.kind != "key":
            continue
        roots, facings = {}, {}
        for a in "AB":
            vox = (voxels or {}).get((a, i)) or segment_voxels(choreo, a, i, pitch=pitch)
            roots[a] = voxel_root(vox, pitch)
            facings[a] = mean_facing(gaze[a][choreo.normalised_frames(a, i)])
        cb = rel[:3, :3] @ roots["B"] + rel[:3, 3]
        d = cb[:2] - roots["A"][:2]
        fb = rot2(phi) @ facings["B"]
        entry = {
            "name": s.name, "type": s.design.type,
            "x": float(cb[0]), "y": float(cb[1]), "phi": float(phi),
            "L": float(np.hypot(*d)),
            "theta_A": signed_deg(facings["A"], d), "theta_B": signed_deg(fb, -d),
        }
        entry["grid_pose"] = grid_pose(entry, roots["A"])
        entry.update({
            "root_A": roots["A"].tolist(), "root_B": roots["B"].tolist(),
            "facing_A": facings["A"].tolist(), "facing_B": facings["B"].tolist(),
            "A": list(choreo.capture_range("A", i)), "B": list(choreo.capture_range("B", i)),
            "tau": s.tau, "true": [s.start, s.start + s.length],
        })
        keys.append(entry)
    segs, t0 = [], 0
    for i, s in enumerate(choreo.segments):
        segs.append({"kind": s.kind, "name": s.name, "true": [s.start, s.start + s.length],
                     "A": list(choreo.capture_range("A", i)),
                     "B": list(choreo.capture_range("B", i)),
                     "tempo": {a: s.lengths[a] / s.length for a in "AB"},
                     "timeline": [t0, t0 + s.tau]})
        t0 += s.tau
    from .. import __version__ as version
    return {
        "generator": {"size": choreo.size, "seed": choreo.seed, "version": version},
        "fps": FPS, "voxel": pitch,
        "key": keys,
        "segments": segs,
        "frames": {"true": choreo.n_true, "timeline": choreo.n_timeline,
                   "A": choreo.n_frames("A"), "B": choreo.n_frames("B")},
        "correspondence": {a: choreo.correspondence(a).tolist() for a in "AB"},
        "source_time": {a: [round(choreo.source_time(a, f), 6)
                            for f in range(choreo.n_frames(a))] for a in "AB"},
        "capture": {a: {"yaw_deg": math.degrees(choreo.capture[a][0]) % 360.0,
                        "offset": [float(v) for v in choreo.capture[a][1]],
                        "matrix": choreo.capture_matrix(a).tolist(),
                        "height": choreo.builds[a].height} for a in "AB"},
        "relative": {"matrix": rel.tolist(), "phi": phi},
    }


@dataclass(frozen=True)
class KeyCheck:
    """What `check_key` found for one key segment at one placement of B.

    contacts : number of contacting voxel pairs ``X``.
    violations : pairs of ``X`` that break the interaction condition (for ``always`` /
        ``sometimes``: frames without a contact, resp. 1 when no frame has one).
    overlaps : ``{(A part, B part): frames in which the two volumes share a voxel}``.
    """

    name: str
    type: str
    contacts: int
    violations: int
    overlaps: dict

    @property
    def ok(self) -> bool:
        return self.contacts > 0 and self.violations == 0 and not any(self.overlaps.values())


def _mhv(frames, pitch, name):
    from ..volumes.mhv import MHV

    keys = [_encode(v) for v in frames]
    uniq = np.unique(np.concatenate(keys))
    occ = np.zeros((len(uniq), len(frames)), bool)
    for t, k in enumerate(keys):
        occ[np.searchsorted(uniq, k), t] = True
    return MHV.from_occupancy(_decode(uniq), occ, pitch=pitch, name=name)


def _contact_pairs(a, b, e_c: float, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ia, ib)`` of voxels of MHVs `a`, `b` with ``b - a`` in the neighbourhood."""
    r = int(math.floor(e_c / pitch + 1e-9))
    rng = np.arange(-r, r + 1)
    offs = np.array([(i, j, k) for i in rng for j in rng for k in rng
                     if i * i + j * j + k * k <= (e_c / pitch) ** 2 + 1e-9])
    enc = _encode
    kb = enc(b.ijk)
    order = np.argsort(kb)
    kb_sorted = kb[order]
    ia, ib = [], []
    for d in offs:
        q = enc(a.ijk + d)
        pos = np.clip(np.searchsorted(kb_sorted, q), 0, len(kb_sorted) - 1)
        hit = kb_sorted[pos] == q if len(kb_sorted) else np.zeros(len(q), bool)
        ia.append(np.nonzero(hit)[0])
        ib.append(order[pos[hit]])
    return np.concatenate(ia), np.concatenate(ib)


def check_key(choreo: Choreography, key: int | str, *, pose: dict | None = None,
              pitch: float = VOXEL, voxels: dict | None = None) -> KeyCheck:
    """Evaluate a key segment's interaction and fidelity conditions at a placement of B.

    The slow, obvious reference: both actors are voxelised from their signed distance fields
    at voxel centres (`pitch`) on their normalised frames, in A's capture coordinates; B is
    placed by `pose` ``{"x", "y", "phi"}`` (default: the true placement) applied to its
    capture coordinates with the convention of docs/internals.md. Contact neighbourhood,
    tolerances and conditions are those of METHOD.md section 4 and docs/internals.md.
    """
    seg_idx = [i for i, s in enumerate(choreo.segments) if s.kind == "key"]
    if isinstance(key, str):
        names = [choreo.segments[i].name for i in seg_idx]
        key = names.index(key)
    i = seg_idx[key]
    seg = choreo.segments[i]
    des = seg.design
    vox_a = (voxels or {}).get(("A", i)) or segment_voxels(choreo, "A", i, pitch=pitch)
    vox_b_own = (voxels or {}).get(("B", i)) or segment_voxels(choreo, "B", i, pitch=pitch)
    root_b = voxel_root(vox_b_own, pitch)
    if pose is None:
        rel = choreo.relative_matrix()
    else:
        rel = np.eye(4)
        R = rot2(pose["phi"])
        rel[:2, :2] = R
        rel[:2, 3] = np.array([pose["x"], pose["y"]]) - R @ root_b[:2]
    placed = rel @ choreo.capture_matrix("B")
    vox_b = segment_voxels(choreo, "B", i, pitch=pitch, matrix=placed)
    T, e = seg.tau - 1, des.frames
    ma = {p: _mhv(vox_a[p], pitch, f"A/{p}") for p in PARTS}
    mb = {p: _mhv(vox_b[p], pitch, f"B/{p}") for p in PARTS}
    a, b = ma[des.parts[0]], mb[des.parts[1]]
    ia, ib = _contact_pairs(a, b, des.contact, pitch)
    tsa, tea, tsb, teb = a.t_start[ia], a.t_end[ia], b.t_start[ib], b.t_end[ib]
    cond = {
        "end&start": (tea >= T - e) & (tsb <= e),
        "start&end": (tsa <= e) & (teb >= T - e),
        "end&end": (tea >= T - e) & (teb >= T - e),
        "start&start": (tsa <= e) & (tsb <= e),
        "end&lateral": tea >= T - e,
        "lateral&end": teb >= T - e,
        "start&lateral": tsa <= e,
        "lateral&start": tsb <= e,
    }
    if des.type in cond:
        violations = int(np.count_nonzero(~cond[des.type]))
    elif des.mode == "never":
        violations = int(np.count_nonzero(~(tsa > teb - e)))
    else:
        both = a.occupancy[ia] & b.occupancy[ib]
        per_frame = both.any(axis=0) if len(ia) else np.zeros(seg.tau, bool)
        if des.mode == "always":
            violations = int(np.count_nonzero(~per_frame))
        else:
            violations = int(not per_frame.any())
    overlaps = {}
    for pa, pb in des.forbid:
        ja, jb = _contact_pairs(ma[pa], mb[pb], 0.0, pitch)
        shared = ma[pa].occupancy[ja] & mb[pb].occupancy[jb]
        overlaps[(pa, pb)] = int(np.count_nonzero(shared.any(axis=0))) if len(ja) else 0
    return KeyCheck(name=seg.name, type=des.type, contacts=int(len(ia)),
                    violations=violations, overlaps=overlaps)
