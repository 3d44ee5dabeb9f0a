"""Collision-free transitional paths (METHOD.md section 8, beyond the paper).

The path NLP of `mhvcsp.paths` keeps each actor's dynamics but lets the actors walk through
each other. Here the actors of one transitional segment (two in the two-actor edit; in a scene,
every transition in progress at the same time, each with its own frames on a common clock) are
optimised together, with the paper's objective (the sum of their eq. 19) and, on the frames
given, non-penetration constraints between differentiable *body proxies* of every constrained
pair, or against actors fixed there (*obstacles*, already placed):

- A frame's proxy (`fit_proxy`) covers the part's voxels by circles in the ground plane, a few
  per horizontal band of `band` metres: every voxel centre of a band lies in one of its circles,
  half a voxel diagonal included. Two parts whose same-band circles keep apart cannot share a
  voxel (a voxel lies in one band, and z is never edited), so the constraint is conservative.
- A circle centre ``p`` (capture coordinates) of a frame with original root ``C`` and facing
  ``F`` lands at ``C' + F' (F . (p - C)) + perp(F') (perp(F) . (p - C))``, linear in the
  unknowns ``(C', F')``; for every constrained frame and every pair of same-band circles
  ``|q_A - q_B|^2 >= (r_A + r_B + clearance)^2``.

Frames are fixed or free per actor (a segment between two key segments fixes its first and last
frame; one before the first or after the last key segment fixes only its key end, so that a
head or tail bends instead of carrying the edit rigidly). `joint_paths` returns one
`mhvcsp.paths.PathResult` per actor, the smallest proxy clearance per constrained frame (and
pair), and the solver's status; it never raises for an infeasible problem.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry.rigid import apply_edit, apply_edit_to_facings, edit_from_frames
from .inputs.script import PathOptions
from .paths import (
    NLPSOL_OPTIONS,
    PathResult,
    frame_term,
    path_objective,
    path_weights,
    segment_metrics,
)

__all__ = ["BodyProxy", "fit_proxy", "proxy_gaps", "JointResult", "joint_paths", "BAND_M"]

BAND_M = 0.3
"""Metres: height of the horizontal bands of a body proxy."""


@dataclass(frozen=True)
class BodyProxy:
    """Circles covering one part at one frame, in capture coordinates.

    Attributes
    ----------
    centres : (k, 2) float, metres
    radii : (k,) float, metres
    bands : (k,) int
        Band of each circle (``floor(z / band)``); only circles of the same band are kept apart.
    """

    centres: np.ndarray
    radii: np.ndarray
    bands: np.ndarray

    def __len__(self) -> int:
        return len(self.radii)


def _cover(cells: np.ndarray, k: int, half_diagonal: float) -> tuple[np.ndarray, np.ndarray]:
    """``k`` circles covering points ``(n, 2)``: split along the principal axis, each point to
    its nearest centre, radius the farthest point assigned plus `half_diagonal`."""
    if len(cells) <= 2 or k <= 1:
        c = 0.5 * (cells.min(0) + cells.max(0))
        return c[None], np.array([np.linalg.norm(cells - c, axis=1).max() + half_diagonal])
    mean = cells.mean(0)
    d = cells - mean
    w, v = np.linalg.eigh(d.T @ d)
    s = d @ v[:, -1]
    order = np.argsort(s, kind="stable")
    size, extra = divmod(len(cells), k)     # the groups of np.array_split(order, k)
    starts = np.arange(k) * size + np.minimum(np.arange(k), extra)
    starts = starts[starts < len(cells)]
    by = cells[order]
    centres = 0.5 * (np.minimum.reduceat(by, starts, axis=0) + np.maximum.reduceat(by, starts, axis=0))
    dist = np.linalg.norm(cells[:, None, :] - centres[None], axis=2)
    near = np.argmin(dist, axis=1)
    radii = np.full(len(centres), -np.inf)
    np.maximum.at(radii, near, dist[np.arange(len(cells)), near])
    keep = radii > -np.inf
    return centres[keep], radii[keep] + half_diagonal


def fit_proxy(runs: np.ndarray, pitch: float, *, band: float = BAND_M, per_band: int = 2
              ) -> BodyProxy:
    """The `BodyProxy` of voxel runs ``(r, 4)`` (`mhvcsp.volumes.frames`) at `pitch` metres."""
    r = np.asarray(runs, dtype=np.int64).reshape(-1, 4)
    if len(r) == 0:
        return BodyProxy(np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64))
    b0 = np.floor((r[:, 2] + 0.5) * pitch / band).astype(np.int64)
    b1 = np.floor((r[:, 3] + 0.5) * pitch / band).astype(np.int64)
    n = b1 - b0 + 1
    row = np.repeat(np.arange(len(r)), n)
    bands = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + b0[row]
    ij = r[row, :2]
    lo = ij.min(0)
    span = ij.max(0) - lo + 1
    flat = ((bands - bands.min()) * (span[0] * span[1])
            + (ij[:, 0] - lo[0]) * span[1] + (ij[:, 1] - lo[1]))
    size = int(flat.max()) + 1
    if size <= 64 * len(flat) + 4096:   # a mark per cell: np.unique's sorted values, cheaper
        seen = np.zeros(size, bool)
        seen[flat] = True
        flat = np.flatnonzero(seen)
    else:
        flat = np.unique(flat)
    kb, rest = np.divmod(flat, span[0] * span[1])
    keys = np.c_[kb + bands.min(), rest // span[1] + lo[0], rest % span[1] + lo[1]]
    centres, radii, out_bands = [], [], []
    cells_all = (keys[:, 1:] + 0.5) * pitch
    cut = np.flatnonzero(np.diff(keys[:, 0])) + 1    # keys are sorted by band
    for lo_, hi_ in zip(np.r_[0, cut], np.r_[cut, len(keys)]):
        b = keys[lo_, 0]
        c, rad = _cover(cells_all[lo_:hi_], per_band, pitch * np.sqrt(0.5))
        centres.append(c)
        radii.append(rad)
        out_bands.append(np.full(len(rad), b))
    return BodyProxy(np.concatenate(centres), np.concatenate(radii), np.concatenate(out_bands))


def _place(proxy: BodyProxy, root, facing, edited_root, edited_facing):
    """World centres of a proxy's circles under the frame edit (NumPy or CasADi arrays)."""
    f = np.asarray(facing, float) / np.linalg.norm(facing)
    d = proxy.centres - np.asarray(root, float)[:2]
    along = d @ f
    across = d @ np.array([-f[1], f[0]])
    cx, cy = edited_root[0], edited_root[1]
    fx, fy = edited_facing[0], edited_facing[1]
    return [(cx + fx * a - fy * c, cy + fy * a + fx * c)
            for a, c in zip(along.tolist(), across.tolist())]


def _turn(z, facing, v):
    """``R v`` with ``R`` turning unit `facing` to the edited facing ``z[2:]`` (CasADi)."""
    import casadi as ca

    return z[2:] * float(facing @ v) + ca.vertcat(-z[3], z[2]) * float(
        np.array([-facing[1], facing[0]]) @ v)


def _pairs(pa: BodyProxy, pb: BodyProxy):
    return [(i, j) for i in range(len(pa)) for j in range(len(pb)) if pa.bands[i] == pb.bands[j]]


def proxy_gaps(proxy_a: BodyProxy, frame_a, proxy_b: BodyProxy, frame_b) -> float:
    """Metres: the smallest ``|q_A - q_B| - r_A - r_B`` over same-band circle pairs of two
    placed proxies (``inf`` when no band is shared). `frame_x` = ``(root, facing, edited root,
    edited facing)``."""
    qa = np.array(_place(proxy_a, *frame_a), float).reshape(-1, 2)
    qb = np.array(_place(proxy_b, *frame_b), float).reshape(-1, 2)
    i, j = np.nonzero(np.asarray(proxy_a.bands)[:, None] == np.asarray(proxy_b.bands)[None, :])
    if len(i) == 0:
        return np.inf
    d = qa[i] - qb[j]
    return float(np.min(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
                        - proxy_a.radii[i] - proxy_b.radii[j]))


@dataclass(frozen=True, eq=False)
class JointResult:
    """Both actors' paths over one transitional segment, kept apart.

    Attributes
    ----------
    paths : dict[str, PathResult]
        Per actor, frames ``0..m``.
    gaps : dict[int, float]
        Per constrained frame, the smallest proxy gap reached (metres; negative = the proxies
        still overlap).
    status : str
        IPOPT's return status.
    success : bool
    iterations : int
    constraints : int
        Non-penetration constraints in the NLP.
    """

    paths: dict
    gaps: dict
    status: str
    success: bool
    iterations: int
    constraints: int

    @property
    def objective(self) -> float:
        return float(sum(p.objective for p in self.paths.values()))


def _objective_hessian(x, term, pieces: list) -> tuple:
    """The upper triangle ``(rows, cols, values)`` of the joint objective's Hessian in ``x``
    (constant: the objective is quadratic). Each piece is one actor's ``(z, n, originals,
    weights)``: ``z`` (4, n + 2) its edited frames, affine in ``x``, and the inputs of `term`
    mapped over its ``n`` interior frames; the Hessian is the sum over frames of
    ``A^T H_term A``, ``A`` the frame's three columns' constant Jacobian in ``x``."""
    import casadi as ca

    n_x = int(x.shape[0])
    zs, os_, w = ca.SX.sym("zs", 12), ca.SX.sym("os", 12), ca.SX.sym("w", 5)
    one = term(zs[0:4], zs[4:8], zs[8:12], os_[0:4], os_[4:8], os_[8:12], w)
    ht = ca.Function("ht", [os_, w], [ca.densify(ca.hessian(one, zs)[0])])
    h = np.zeros((n_x, n_x))
    for z, n, orig, weights in pieces:
        # z is affine in x: its Jacobian's nonzeros, constants, written into a dense array
        jz = ca.Function("jz", [x], [ca.jacobian(ca.vec(z), x)])(np.zeros(n_x))
        jac = np.zeros((int(jz.size1()), n_x))
        at_r, at_c = jz.sparsity().get_triplet()
        jac[np.asarray(at_r, np.int64), np.asarray(at_c, np.int64)] = np.asarray(
            jz.nonzeros(), float)
        blocks = ht.map(n)(orig, weights).full()
        for i in range(n):
            a = jac[4 * i:4 * i + 12]
            cols = np.flatnonzero(np.any(a != 0.0, axis=0))
            sub = a[:, cols]
            h[np.ix_(cols, cols)] += sub.T @ blocks[:, 12 * i:12 * i + 12] @ sub
    rows, cols = np.nonzero(np.triu(h))
    return rows, cols, h[rows, cols]


def _hessian_of_lagrangian(x, hf: tuple, p, unit_at: list, circle_rows: list):
    """IPOPT's ``hess_lag`` Function ``(x, p, lam_f, lam_g) -> triu(lam_f H_f + sum lam_g H_g)``
    of the joint NLP, whose objective and constraints are all quadratic in ``x``: every Hessian
    is constant, so the Lagrangian's is one sparse matrix times ``(lam_f, lam_g)`` (built in
    milliseconds, where CasADi's symbolic Hessian of the whole Lagrangian takes a tenth of a
    second on the paper workload).

    `unit_at`: per unit-facing row (``|F'|^2 - 1``, the first rows of ``g``), the offset of its
    frame's unknowns; `circle_rows`: per block of circle-pair rows (``|w_a - w_b|^2``, in ``g``'s
    order), ``(offsets of a, along_a, across_a, offsets of b, along_b, across_b)``, offset -1
    for a frame that is not an unknown (fixed, or an obstacle's).
    """
    import casadi as ca

    n = int(x.shape[0])
    fi, fj, fv = hf
    ii, jj, cc, vv = [np.asarray(fi, np.int64)], [np.asarray(fj, np.int64)], \
        [np.zeros(len(fi), np.int64)], [np.asarray(fv, float)]
    u = np.asarray(unit_at, np.int64)
    for d in (2, 3):   # d^2/dF'^2 of |F'|^2 - 1 = 2 I
        ii.append(u + d)
        jj.append(u + d)
        cc.append(1 + np.arange(len(u)))
        vv.append(np.full(len(u), 2.0))
    row = 1 + len(u)
    for ka, al_a, ac_a, kb, al_b, ac_b in circle_rows:
        # w = (Cx + Fx al - Fy ac, Cy + Fy al + Fx ac) is linear in a frame's unknowns: the row
        # |w_a - w_b|^2 has Hessian 2 (c0 c0^T + c1 c1^T), c_k the coefficients of w_a - w_b
        r = len(ka)
        one, zero = np.ones(r), np.zeros(r)
        al_a, ac_a, al_b, ac_b = (np.asarray(v, float) for v in (al_a, ac_a, al_b, ac_b))
        c0 = np.c_[one, zero, al_a, -ac_a, -one, zero, -al_b, ac_b]
        c1 = np.c_[zero, one, ac_a, al_a, zero, -one, -ac_b, -al_b]
        ka, kb = np.asarray(ka, np.int64)[:, None], np.asarray(kb, np.int64)[:, None]
        idx = np.c_[np.where(ka >= 0, ka + np.arange(4), -1), np.where(kb >= 0, kb + np.arange(4), -1)]
        h = 2.0 * (c0[:, :, None] * c0[:, None, :] + c1[:, :, None] * c1[:, None, :])
        pi, qi = idx[:, :, None], idx[:, None, :]
        keep = (pi >= 0) & (qi >= 0) & (pi <= qi) & (h != 0.0)
        ii.append(np.broadcast_to(pi, h.shape)[keep])
        jj.append(np.broadcast_to(qi, h.shape)[keep])
        cc.append(np.broadcast_to((row + np.arange(r))[:, None, None], h.shape)[keep])
        vv.append(h[keep])
        row += r
    i, j, c, v = (np.concatenate(a) for a in (ii, jj, cc, vv))
    at, where = np.unique(j * n + i, return_inverse=True)   # CasADi's column-major order
    cell, summed = np.unique(c * len(at) + where, return_inverse=True)   # column-major too
    value = np.bincount(summed, weights=v, minlength=len(cell))
    m = ca.DM(ca.Sparsity.triplet(len(at), row, (cell % len(at)).tolist(),
                                  (cell // len(at)).tolist()), value)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", row - 1)
    h = ca.SX(ca.Sparsity.triplet(n, n, (at % n).tolist(), (at // n).tolist()),
              ca.mtimes(m, ca.vertcat(lam_f, lam_g)))
    p = p if p is not None else ca.SX.sym("p", 0)
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [h])


def _pair_key(item):
    """Sort key of a `constrained` entry: by pair, then frame (a legacy frame sorts alone)."""
    k = item[0]
    return (k[0], k[1], k[2]) if isinstance(k, tuple) else ("", "", k)


def _build_joint(segments: dict, names: tuple, ms: dict, span: dict, unknown: dict, unit: dict,
                 blocks: dict, params: list, unit_at: list, *, options: PathOptions):
    """The IPOPT solver of `joint_paths`' NLP: unknowns the free frames of `unknown` in order
    (4 each), objective the sum of eq. 19 over the segments, constraints the unit facings, then
    the circle-pair rows of `blocks` (parameters: the obstacles' circle centres, `params`)."""
    import casadi as ca

    o = options
    x = ca.SX.sym("x", 4 * sum(len(u) for u in unknown.values()))
    Z, k = {}, 0
    xoff = {}
    for a in names:
        s = segments[a]
        la, ha = span[a]
        cols: list = [None] * (ms[a] + 1)
        for i in range(la, ha + 1):
            if s["fixed"][i]:
                value = np.r_[np.asarray(s["start_roots"][i], float)[:2], s["start_facings"][i]]
                cols[i] = ca.SX(ca.DM(value))
            else:
                cols[i] = x[k:k + 4]
                xoff[(a, i)] = k
                k += 4
        c = np.asarray(s["roots"], float)
        for j, end in ((la - 1, la), (ha + 1, ha)):
            if 0 <= j <= ms[a]:  # the first carried frame, for the terms at the window's ends
                ze, fe = cols[end], unit[a][end]
                cols[j] = ca.vertcat(ze[:2] + _turn(ze, fe, c[j, :2] - c[end, :2]),
                                     _turn(ze, fe, unit[a][j]))
        Z[a] = cols  # per frame (C'x, C'y, F'x, F'y), None where not needed
    f = 0
    term = frame_term(o.covariant)
    pieces: list = []   # per actor, its objective's (z, n, originals, weights) for the Hessian
    for a in names:
        s = segments[a]
        c = np.asarray(s["roots"], float)
        fa = unit[a]
        i0, i1 = max(1, span[a][0]), min(ms[a] - 1, span[a][1])
        if ms[a] >= 2 and i1 >= i0:
            wc, wf = path_weights(c, fa, options=o)
            n = i1 - i0 + 1
            orig = ca.DM(np.c_[c[:, :2], fa].T)
            w = ca.DM(np.c_[wc[i0 - 1:i1], wf[i0 - 1:i1], np.ones(n), np.full(n, o.delta),
                            np.full(n, o.lam)].T)
            z = ca.horzcat(*Z[a][i0 - 1:i1 + 2])
            f = f + ca.sum2(term.map(n)(z[:, :-2], z[:, 1:-1], z[:, 2:], orig[:, i0 - 1:i1],
                                        orig[:, i0:i1 + 1], orig[:, i0 + 1:i1 + 2], w))
            pieces.append((z, n, ca.vertcat(orig[:, i0 - 1:i1], orig[:, i0:i1 + 1],
                                            orig[:, i0 + 1:i1 + 2]), w))
    # the unit facings |F'|^2 - 1 of the unknown frames, in x's order (4 unknowns a frame)
    frames_x = ca.reshape(x, 4, k // 4)
    g = [ca.transpose(frames_x[2, :] ** 2 + frames_x[3, :] ** 2 - 1)] if k else []
    p_sym = ca.SX.sym("p", 2 * len(params)) if params else None

    def world(a, fr, al, ac):
        zi = ca.horzcat(*[Z[a][j] for j in fr])
        al, ac = ca.DM(al).T, ca.DM(ac).T
        return (zi[0, :] + zi[2, :] * al - zi[3, :] * ac,
                zi[1, :] + zi[3, :] * al + zi[2, :] * ac)

    circle_rows = []   # per block, the x offsets and coefficients of its rows (for the Hessian)
    for (a, b), rows in blocks.items():
        if not rows[0]:
            continue
        circle_rows.append(([xoff.get((a, j), -1) for j in rows[0]], rows[1], rows[2],
                            [xoff.get((b, j), -1) for j in rows[3]] if b in segments
                            else [-1] * len(rows[0]), rows[4] or [0.0] * len(rows[0]),
                            rows[5] or [0.0] * len(rows[0])))
        wa = world(a, *rows[:3])
        if b in segments:
            wb = world(b, *rows[3:])
        else:
            idx = rows[3]
            wb = (ca.horzcat(*[p_sym[2 * q] for q in idx]),
                  ca.horzcat(*[p_sym[2 * q + 1] for q in idx]))
        d2 = (wa[0] - wb[0]) ** 2 + (wa[1] - wb[1]) ** 2
        g.append(ca.transpose(d2))
    nlp = {"x": x, "f": f, "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
    if p_sym is not None:
        nlp["p"] = p_sym
    opts = {**NLPSOL_OPTIONS, "ipopt.tol": 1e-9, "ipopt.max_iter": max(200, 3 * int(o.max_iter)),
            "hess_lag": _hessian_of_lagrangian(
                x, _objective_hessian(x, term, pieces), p_sym, unit_at, circle_rows)}
    return ca.nlpsol("mhvcsp_joint_path", "ipopt", nlp, opts)


def joint_paths(segments: dict, proxies: dict, constrained: dict, *,
                options: PathOptions | None = None, cache: dict | None = None,
                window: tuple | None = None, obstacles: dict | None = None) -> JointResult:
    """Solve the path NLP of several actors' transitional segments together with
    non-penetration constraints between every constrained pair.

    Parameters
    ----------
    segments : {name: seg}
        Per actor (any names, any number) a dict with ``roots`` (m+1, 3) and ``facings``
        (m+1, 2) as captured, ``fixed`` (m+1,) bool, and the edited ``start_roots`` (m+1, 2)
        and ``start_facings`` (m+1, 2) (the values of the fixed frames, and the warm start of
        the free ones); optionally ``offset`` (int, default 0): the common frame of its path
        frame 0, so that segments of different lengths and starts share one frame count
        (a multi-party scene's timeline frames).
    proxies : {name: {frame: BodyProxy}}
        The proxies of the constrained frames (capture coordinates), by common frame.
    constrained : {(name, other, frame): clearance (metres)} or {frame: clearance}
        The pairs to keep apart at a common frame, each with its clearance (the gap to keep
        between the proxies; may be negative, to only stop them coming closer). `other` is
        another segment's name or an `obstacles` name. The second form (two segments, the same
        m, no offsets) keeps the two segments apart at each frame, as the two-actor edit does.
    obstacles : {name: {frame: BodyProxy}}, optional
        Actors fixed at those frames (in a key segment, or the anchor): their proxies already
        placed in the scene (world coordinates); they enter as constants (CasADi parameters).
    window : (lo, hi), optional
        Only frames ``lo..hi`` are unknowns; a head's frames before ``lo`` and a tail's after
        ``hi`` (free frames) carry the edit of frame ``lo`` / ``hi`` rigidly. With the
        covariant objective their terms are then exactly 0, so the objective is the whole
        segment's, at a fraction of the size (a long tail bends where it must, then carries).
        Only for segments of the same m without offsets.
    cache : dict, optional
        Solvers of earlier calls for the same segments and proxies, by constrained set: the
        clearances (and the obstacles' places) only change bounds and parameters, so a solver
        is built once.

    Returns
    -------
    JointResult
        ``paths`` per segment name; ``gaps`` keyed as `constrained`.
    """
    o = options or PathOptions()
    names = tuple(segments)
    obstacles = obstacles or {}
    ms = {a: len(segments[a]["roots"]) - 1 for a in names}
    offset = {a: int(segments[a].get("offset", 0)) for a in names}
    legacy = not any(isinstance(k, tuple) for k in constrained)
    if legacy:
        if len(names) != 2:
            raise ValueError("constraints by frame alone need exactly two segments; name the "
                             "pair: {(name, other, frame): clearance}")
        if ms[names[1]] != ms[names[0]]:
            raise ValueError("both actors of a transitional segment need the same number of "
                             "frames")
        pairs_of = {(names[0], names[1], i): c for i, c in constrained.items()}
    else:
        pairs_of = dict(constrained)
        for a, b, i in pairs_of:
            if a not in segments or (b not in segments and b not in obstacles) or a == b:
                raise ValueError(f"constrained pair ({a!r}, {b!r}) at frame {i}: the first must "
                                 f"name a segment, the second another segment or an obstacle")
    m = max(ms.values())
    if window is not None and (len(set(ms.values())) > 1 or any(offset.values())):
        raise ValueError("a window needs segments of the same length without offsets")
    lo, hi = (0, m) if window is None else (max(0, int(window[0])), min(m, int(window[1])))
    if window is None:
        span = {a: (0, ms[a]) for a in names}
    else:
        span = {a: (lo, hi) for a in names}
    unknown = {a: [j for j in range(span[a][0], span[a][1] + 1) if not segments[a]["fixed"][j]]
               for a in names}
    for a in names:  # outside the window only free frames, which carry the window end's edit
        if any(segments[a]["fixed"][j] for j in range(ms[a] + 1) if j < lo or j > hi):
            raise ValueError("frames outside the window must be free (a head's or a tail's)")
    x0, k = [], 0
    unit, xoff = {}, {}   # xoff[(name, path frame)]: where that frame's 4 unknowns start in x
    for a in names:
        s = segments[a]
        fa = np.asarray(s["facings"], float)
        unit[a] = fa / np.linalg.norm(fa, axis=1, keepdims=True)
        for i in range(span[a][0], span[a][1] + 1):
            if not s["fixed"][i]:
                xoff[(a, i)] = k
                x0.append(np.r_[np.asarray(s["start_roots"][i], float)[:2],
                                s["start_facings"][i]])
                k += 4
    lbg = [0.0] * sum(len(u) for u in unknown.values())   # the unit facings, |F'|^2 - 1 = 0
    unit_at = [xoff[(a, j)] for a in names for j in unknown[a]]
    ubg = list(lbg)

    def path_frame(a, i):
        j = i - offset[a]
        if not span[a][0] <= j <= span[a][1]:
            raise ValueError(f"constrained frame {i} lies outside the window "
                             f"{span[a][0] + offset[a]}..{span[a][1] + offset[a]} of {a!r}")
        return j

    def coefficients(a, i, p):
        j = path_frame(a, i)
        d = p.centres - np.asarray(segments[a]["roots"][j], float)[:2]
        fu = unit[a][j]
        return j, d @ fu, d @ np.array([-fu[1], fu[0]])

    # every same-band circle pair of every constrained pair and frame, as index and coefficient
    # rows, one block per pair of names (a block's second side is a segment or an obstacle)
    blocks: dict = {}
    bound_of: dict = {}
    placed = {}
    params: list = []
    for (a, b, i), clear in sorted(pairs_of.items(), key=_pair_key):
        path_frame(a, i)
        if b in segments:
            path_frame(b, i)
        pa = proxies[a][i]
        pb = proxies[b][i] if b in segments else obstacles[b][i]
        placed[(a, b, i)] = (pa, pb)
        rows = blocks.setdefault((a, b), ([], [], [], [], [], []))  # frame, along, across x2
        bounds = bound_of.setdefault((a, b), [])
        ja, al_a, ac_a = coefficients(a, i, pa)
        if b in segments:
            jb, al_b, ac_b = coefficients(b, i, pb)
        for u, v in _pairs(pa, pb):
            rows[0].append(ja)
            rows[1].append(al_a[u])
            rows[2].append(ac_a[u])
            if b in segments:
                rows[3].append(jb)
                rows[4].append(al_b[v])
                rows[5].append(ac_b[v])
            else:
                rows[3].append(len(params))
                params.append(pb.centres[v])
            bounds.append(max(0.0, pa.radii[u] + pb.radii[v] + float(clear)) ** 2)
    n_pairs = sum(len(v) for v in bound_of.values())
    for (a, b), rows in blocks.items():
        if rows[0]:
            lbg += bound_of[(a, b)]
            ubg += [np.inf] * len(bound_of[(a, b)])
    key = (lo, hi) + tuple(k for k, _ in sorted(pairs_of.items(), key=_pair_key)) \
        if not legacy else (lo, hi) + tuple(sorted(constrained))
    solver = None if cache is None else cache.get(key)
    if solver is None:  # the symbolic NLP, only for a constrained set not solved before
        solver = _build_joint(segments, names, ms, span, unknown, unit, blocks, params,
                              unit_at, options=o)
        if cache is not None:
            cache[key] = solver
    start = np.concatenate(x0) if x0 else np.zeros(0)
    call = {"x0": start, "lbg": lbg, "ubg": ubg}
    if params:
        call["p"] = np.concatenate(params)
    try:
        sol = solver(**call)
        stats = solver.stats()
        out = np.asarray(sol["x"], float).reshape(-1)
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False))
        iterations = int(stats.get("iter_count", 0))
    except RuntimeError as exc:  # CasADi raises on evaluation errors; report, never hide
        out, status, success, iterations = start, f"error: {exc}".splitlines()[0], False, 0
    if not np.all(np.isfinite(out)):
        out, status, success = start, f"{status} (non-finite iterate, warm start returned)", False
    paths, k = {}, 0
    for a in names:
        s = segments[a]
        la, ha = span[a]
        c = np.asarray(s["roots"], float)
        fa = np.asarray(s["facings"], float)
        fa = fa / np.linalg.norm(fa, axis=1, keepdims=True)
        roots_xy = np.array(s["start_roots"], float)[:, :2].copy()
        facings = np.array(s["start_facings"], float).copy()
        for i in unknown[a]:
            roots_xy[i], facings[i] = out[k:k + 2], out[k + 2:k + 4]
            k += 4
        facings = facings / np.linalg.norm(facings, axis=1, keepdims=True)
        for carried, end in ((range(0, la), la), (range(ha + 1, ms[a] + 1), ha)):
            if len(carried):  # carried frames: the window end's edit, rigidly
                e = edit_from_frames(c[[end]], fa[[end]], roots_xy[[end]], facings[[end]])[0]
                roots_xy[list(carried)] = apply_edit(e, c[list(carried), :2])
                facings[list(carried)] = apply_edit_to_facings(e, fa[list(carried)])
        edited_roots = np.concatenate([roots_xy, c[:, 2:]], 1)
        edits = edit_from_frames(c, fa, edited_roots, facings)
        paths[a] = PathResult(
            roots=edited_roots, facings=facings, edits=edits,
            objective=path_objective(c, fa, edited_roots, facings, options=o),
            status=status, success=success, iterations=iterations, method="ipopt-collisions",
            metrics=segment_metrics(c, fa, edited_roots, facings, edits, o))
    gaps = {}
    for (a, b, i), (pa, pb) in placed.items():
        ja = i - offset[a]
        fa_ = (segments[a]["roots"][ja], segments[a]["facings"][ja], paths[a].roots[ja],
               paths[a].facings[ja])
        if b in segments:
            jb = i - offset[b]
            fb_ = (segments[b]["roots"][jb], segments[b]["facings"][jb], paths[b].roots[jb],
                   paths[b].facings[jb])
        else:  # an obstacle, already placed: the identity frame
            fb_ = ((0.0, 0.0), (1.0, 0.0), (0.0, 0.0), (1.0, 0.0))
        gaps[i if legacy else (a, b, i)] = proxy_gaps(pa, fa_, pb, fb_)
    return JointResult(paths=paths, gaps=gaps, status=status, success=success,
                       iterations=iterations, constraints=n_pairs)
