"""Which rows of a scene's keys can close a cycle of key segments (issue 18, `choice.scene`).

A key ``k`` between actors F (first) and S (second) closes a cycle when both are placed by other
keys: F's scene edits ``e_f = (phi_f, t_f)`` come from F's placing key, S's ``e_s`` from S's, and
the composition ``inv(e_f) e_s`` puts S's root at ``R(-phi_f) (q_s - t_f)`` in F's capture
coordinates with ``q_s = e_s(C_S)`` (``C_S`` S's root at ``k``), turned by ``phi_s - phi_f``.
The cycle is consistent when that pose lies within ``steps`` grid steps of a pose ``(p_x,
phi_x)`` of ``k``'s group (x, y in ``step_xy``, rotation in ``step_deg``, Euclidean), i.e. for
``delta = wrap(phi_s - phi_f - phi_x)``

``|q_s - t_f - R(phi_f) p_x| <= step_xy sqrt(steps^2 - (delta / step_deg)^2)``.

Several keys between the same two actors may close cycles with the same two edits (each actor
carries one placing key's edit to all of them): a *link* is one such key (`Link`), and a pair
of edits closes a set of links *jointly* when it closes every one of them.

- `closes_any`: which of many candidate edits of one actor close every link with some one of
  the other's candidates, exactly, over every pair: per relative turn the composed positions are
  looked up among the group's positions of each rotation class within the radius
  (nearest-neighbour queries, `scipy.spatial.cKDTree`, built once per class, `GroupIndex`);
  `closing_rows` with one edit of the other.
- `closable_jointly`: which candidate edits of one actor close every link with *some one*
  candidate of the other (the joint choice of a cycle), as a superset. Writing ``d = t_w - t_v``
  for the candidates' translations (``v`` the asked actor, ``w`` the other), a link with
  ``v`` first asks ``d`` within ``r`` of ``R(phi_v) p_x - R(phi_w) C_w`` for some group pose of
  an admissible rotation class, one with ``w`` first within ``r`` of ``R(phi_v) C_v - R(phi_w)
  p_x``: per rotation class pair ``(phi_v, phi_w)`` each link's set of ``d`` is rasterised on
  cells of ``h`` (its points dilated by the radius plus the rounding), the sets of all links
  intersected, and that one set summed with the other's translations by one FFT correlation,
  read at every candidate's cell. Every row of a jointly consistent pair is kept; rows kept may
  miss a radius by up to twice the rounding, ``2 (1/sqrt 2 + sqrt 2) h``. No product of the
  candidates is formed. The caller verifies the rows it chooses with `closes_any`.
- `closable`: the one-link form (the rows of one side of one key).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.rigid import apply_edit, rotate_2d, wrap_deg

__all__ = ["GroupIndex", "Link", "closable", "closable_jointly", "closes_any", "closing_rows"]

_SLACK = 1.0 / np.sqrt(2.0) + np.sqrt(2.0)


def _classes(phi: np.ndarray) -> tuple[np.ndarray, list]:
    """``(angles (c,), members)``: distinct rotations (degrees, to 1e-6) and their rows."""
    key = np.round(np.mod(np.asarray(phi, float), 360.0), 6) % 360.0
    angles, inv = np.unique(key, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    cut = np.searchsorted(inv[order], np.arange(len(angles) + 1))
    return angles, [order[cut[c]:cut[c + 1]] for c in range(len(angles))]


class GroupIndex:
    """A key's solution group ``(n, 3)`` (x, y metres, phi degrees) by rotation class, with a
    nearest-neighbour tree of each class's positions built when first asked (`tree`)."""

    def __init__(self, group):
        self.poses = np.asarray(group, float).reshape(-1, 3)
        self.angles, self.members = _classes(self.poses[:, 2])
        self._trees: dict = {}

    def tree(self, c: int):
        """The `cKDTree` of class `c`'s positions (rows `members[c]`)."""
        if c not in self._trees:
            from scipy.spatial import cKDTree

            self._trees[c] = cKDTree(self.poses[self.members[c], :2])
        return self._trees[c]


@dataclass(frozen=True, eq=False)
class Link:
    """One key that closes a cycle between two actors, seen from one of them.

    Attributes
    ----------
    root : (2,) float
        The key's second actor's root at the key, in its capture coordinates, metres.
    index : GroupIndex
        The key's solutions (poses of the second in the first's capture coordinates).
    first : bool
        Whether the actor whose rows are asked about is the key's first.
    """

    root: np.ndarray
    index: GroupIndex
    first: bool

    def seen_from_other(self) -> Link:
        """The same key with the other actor's rows asked about."""
        return Link(self.root, self.index, not self.first)


def _radius(delta, *, step_xy, step_deg, steps):
    return step_xy * np.sqrt(np.maximum(steps ** 2 - (np.asarray(delta) / step_deg) ** 2, 0.0))


def _pair_hits(t_f, phi_f, q, phi_s, link: Link, *, step_xy, step_deg, steps) -> np.ndarray:
    """(N,) bool: whether each pair of the key's first actor's edit ``(t_f (N, 2), phi_f
    (N,))`` and the second's placed root ``q (N, 2)`` and turn ``phi_s (N,)`` closes `link`
    (module docstring), exactly; the pairs grouped by their relative turn, each group looked up
    in the trees of the group's rotation classes within the step."""
    pos = rotate_2d(q - t_f, -phi_f)
    rel = wrap_deg(phi_s - phi_f)
    limit = float(steps) * float(step_deg) * (1.0 + 1e-12)
    hit = np.zeros(len(pos), bool)
    kinds, members = _classes(rel)
    for val, idx in zip(kinds, members):
        near = np.flatnonzero(np.abs(wrap_deg(val - link.index.angles)) <= limit + 1e-5)
        for c in near:
            sel = idx[~hit[idx]]
            if len(sel) == 0:
                break
            delta = wrap_deg(rel[sel] - link.index.angles[c])
            sel, delta = sel[np.abs(delta) <= limit], delta[np.abs(delta) <= limit]
            if len(sel) == 0:
                continue
            r = _radius(delta, step_xy=step_xy, step_deg=step_deg, steps=steps)
            d, _ = link.index.tree(c).query(pos[sel], k=1, distance_upper_bound=float(r.max())
                                            * (1 + 1e-12) + 1e-15)
            hit[sel] = d <= r * (1.0 + 1e-12) + 1e-15
    return hit


def closes_any(mine, other, links, *, step_xy: float, step_deg: float, steps: float = 1.0,
               pairs: int = 1 << 21, prefilter: int = 1 << 16) -> np.ndarray:
    """(n,) bool: which of the edits `mine` ``(n, 3)`` ``(phi_deg, tx, ty)`` close every link of
    `links` (sequence of `Link`, each asking about `mine`'s actor) together with some one edit
    of `other` ``(m, 3)`` (the other actor), within `steps` grid steps; exact, over every
    pair, at most `pairs` at once. When there are more than `prefilter` pairs, `other` is first
    cut to the rows that may close every link with some row of `mine` (`closable_jointly` the
    other way round, a superset: the answer is the same)."""
    mine = np.asarray(mine, float).reshape(-1, 3)
    other = np.asarray(other, float).reshape(-1, 3)
    out = np.zeros(len(mine), bool)
    if len(other) == 0 or len(mine) == 0:
        return out
    opts = {"step_xy": float(step_xy), "step_deg": float(step_deg), "steps": float(steps)}
    if links and len(mine) * len(other) > prefilter:
        other = other[closable_jointly(other, mine, [lk.seen_from_other() for lk in links],
                                       cell=0.5 * float(step_xy), **opts)]
        if len(other) == 0:
            return out
    rows_at_once = max(1, pairs // len(other))
    for start in range(0, len(mine), rows_at_once):
        m = mine[start:start + rows_at_once]
        pm, po = np.repeat(m, len(other), axis=0), np.tile(other, (len(m), 1))
        ok = np.ones(len(pm), bool)
        for link in links:
            sel = np.flatnonzero(ok)
            if len(sel) == 0:
                break
            f, s = (pm[sel], po[sel]) if link.first else (po[sel], pm[sel])
            ok[sel] = _pair_hits(f[:, 1:], f[:, 0], apply_edit(s, link.root), s[:, 0], link,
                                 **opts)
        out[start:start + len(m)] = ok.reshape(len(m), len(other)).any(axis=1)
    return out


def closing_rows(one, many, links, *, step_xy: float, step_deg: float, steps: float = 1.0
                 ) -> np.ndarray:
    """(n,) bool: which of the edits `many` ``(n, 3)`` close every link of `links` (each asking
    about `many`'s actor) together with the one edit `one` ``(3,)`` of the other actor
    (`closes_any` with one edit); exact."""
    return closes_any(many, np.asarray(one, float).reshape(1, 3), links, step_xy=step_xy,
                      step_deg=step_deg, steps=steps)


def _link_cells(link: Link, phi_v: float, phi_w: float, *, h, limit, step_xy, step_deg, steps):
    """The set of ``d = t_w - t_v`` for which `link` can close with rotations `phi_v` (the
    asked actor) and `phi_w`: ``[(cells (m, 2) int, rho)]`` per admissible group class, the
    points' cells (of `h`) and the radius in cells they must be dilated by; None if no class
    is admissible."""
    rel = phi_w - phi_v if link.first else phi_v - phi_w
    delta = wrap_deg(rel - link.index.angles)
    out = []
    for c in np.flatnonzero(np.abs(delta) <= limit):
        r = float(_radius(delta[c], step_xy=step_xy, step_deg=step_deg, steps=steps))
        p = link.index.poses[link.index.members[c], :2]
        if link.first:
            a = rotate_2d(p, phi_v) - rotate_2d(link.root, phi_w)
        else:
            a = rotate_2d(link.root, phi_v) - rotate_2d(p, phi_w)
        out.append((np.rint(a / h).astype(np.int64), (r + _SLACK * h) / h))
    return out or None


def _disk(rho: float) -> np.ndarray:
    k = int(np.floor(rho + 1e-9))
    di = np.arange(-k, k + 1)
    return di[:, None] ** 2 + di[None, :] ** 2 <= rho ** 2 + 1e-9


def _part_box(pts: list) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (2,) int: the box of one link's cells, each dilated by its radius."""
    lo = np.min([c.min(0) - int(np.floor(rho + 1e-9)) for c, rho in pts], axis=0)
    hi = np.max([c.max(0) + int(np.floor(rho + 1e-9)) for c, rho in pts], axis=0)
    return lo, hi


def _joint_cells(parts: list, boxes: list | None = None) -> tuple | None:
    """``(lo (2,), image)``: the cells of ``d`` every link's set holds (each dilated), or None
    when they share none. `boxes`: each part's `_part_box`, if already made."""
    from scipy.ndimage import binary_dilation

    if boxes is None:
        boxes = [_part_box(pts) for pts in parts]
    lo = np.max([b[0] for b in boxes], axis=0)
    hi = np.min([b[1] for b in boxes], axis=0)
    if np.any(lo > hi):
        return None
    shape = tuple(hi - lo + 1)
    joint = np.ones(shape, bool)
    for pts in parts:
        img = np.zeros(shape, bool)
        by_rho: dict[float, list] = {}     # one dilation per radius: it distributes over unions
        for cells, rho in pts:
            by_rho.setdefault(rho, []).append(cells)
        for rho, same in by_rho.items():
            cells = np.concatenate(same) if len(same) > 1 else same[0]
            k = int(np.floor(rho + 1e-9))
            inside = np.all((cells >= lo - k) & (cells <= hi + k), axis=1)
            if not inside.any():
                continue
            canvas = np.zeros(tuple(hi - lo + 1 + 2 * k), bool)
            canvas[tuple((cells[inside] - (lo - k)).T)] = True
            if k:
                canvas = binary_dilation(canvas, structure=_disk(rho))
            img |= canvas[k:k + shape[0], k:k + shape[1]]
        joint &= img
        if not joint.any():
            return None
    return lo, joint


def closable_jointly(mine, other, links, *, step_xy: float, step_deg: float,
                     steps: float = 1.0, cell: float | None = None) -> np.ndarray:
    """Which candidate edits of one actor close every link with some one candidate of the
    other (the joint choice of a cycle; module docstring), as a superset.

    Parameters
    ----------
    mine, other : (n, 3), (m, 3) float
        The candidate scene edits ``(phi_deg, tx, ty)`` of the asked actor and of the other.
    links : sequence of Link
        The keys to close, each asking about `mine`'s actor.
    step_xy, step_deg, steps :
        The tolerance: ``steps`` grid steps.
    cell : float, optional
        The raster cell (default ``step_xy``): rows up to ``2 (1/sqrt 2 + sqrt 2) cell`` beyond
        a radius may be kept.

    Returns
    -------
    (n,) bool: a superset of the rows of `mine` for which a row of `other` closes every link.
    """
    from scipy.signal import fftconvolve

    mine = np.asarray(mine, float).reshape(-1, 3)
    other = np.asarray(other, float).reshape(-1, 3)
    keep = np.zeros(len(mine), bool)
    if len(mine) == 0 or len(other) == 0:
        return keep
    if not links:
        return ~keep
    h = float(cell) if cell else float(step_xy)
    opts = {"h": h, "limit": float(steps) * float(step_deg) * (1.0 + 1e-12),
            "step_xy": float(step_xy), "step_deg": float(step_deg), "steps": float(steps)}
    cv = np.rint(mine[:, 1:] / h).astype(np.int64)
    cw = np.rint(other[:, 1:] / h).astype(np.int64)
    ang_v, mem_v = _classes(mine[:, 0])
    ang_w, mem_w = _classes(other[:, 0])
    boxes_w = [(cw[m].min(0), cw[m].max(0)) for m in mem_w]
    for b, av in enumerate(ang_v):
        for g, aw in enumerate(ang_w):
            todo = mem_v[b][~keep[mem_v[b]]]
            if len(todo) == 0:
                break
            parts = [_link_cells(link, float(av), float(aw), **opts) for link in links]
            if any(p is None for p in parts):
                continue
            # a cheap box test first: t_v's cell must lie in cells(t_w) - D
            boxes = [_part_box(p) for p in parts]
            lo = np.max([bx[0] for bx in boxes], axis=0)
            hi = np.min([bx[1] for bx in boxes], axis=0)
            wl, wh = boxes_w[g]
            todo = todo[np.all((cv[todo] >= wl - hi) & (cv[todo] <= wh - lo), axis=1)]
            if len(todo) == 0 or np.any(lo > hi):
                continue
            joint = _joint_cells(parts, boxes)
            if joint is None:
                continue
            lo, img = joint
            hi = lo + np.array(img.shape) - 1
            img_w = np.zeros(tuple(wh - wl + 1), np.float32)
            img_w[tuple((cw[mem_w[g]] - wl).T)] = 1.0
            occupied = fftconvolve(img_w, img[::-1, ::-1].astype(np.float32)) > 0.5
            at = cv[todo] - (wl - hi)
            inside = np.all((at >= 0) & (at < np.array(occupied.shape)), axis=1)
            hit = np.zeros(len(todo), bool)
            hit[inside] = occupied[at[inside, 0], at[inside, 1]]
            keep[todo[hit]] = True
    return keep


def closable(edits_f: np.ndarray, edits_s: np.ndarray, root_s, group: np.ndarray, *,
             step_xy: float, step_deg: float, steps: float = 1.0, side: str = "first",
             cell: float | None = None) -> np.ndarray:
    """Which candidates of one actor of a cycle-closing key take part in a consistent cycle.

    Parameters
    ----------
    edits_f, edits_s : (n_f, 3), (n_s, 3) float
        The candidate scene edits ``(phi_deg, tx, ty)`` of the key's first and second actor.
    root_s : (2+,) float
        The second actor's root at the key, in its capture coordinates, metres.
    group : (n_k, 3) float, or a GroupIndex
        The key's solutions ``(x, y, phi)``: the second's root in the first's coordinates.
    step_xy, step_deg, steps :
        The tolerance: ``steps`` grid steps (module docstring).
    side : {"first", "second"}
        Whose candidates to test.
    cell : float, optional
        The raster cell of the joint case (default ``step_xy``): the superset may keep rows
        up to ``2 (1/sqrt 2 + sqrt 2) cell`` beyond the radius.

    Returns
    -------
    (n_f,) or (n_s,) bool: whether some row of the other actor and of the group closes the cycle
    with it; exact when the other actor has one edit (`closing_rows`), else a superset
    (`closable_jointly`).
    """
    if side not in ("first", "second"):
        raise ValueError(f"side must be 'first' or 'second', got {side!r}")
    index = group if isinstance(group, GroupIndex) else GroupIndex(group)
    link = Link(np.asarray(root_s, float)[:2], index, side == "first")
    mine, other = (edits_f, edits_s) if side == "first" else (edits_s, edits_f)
    mine, other = np.asarray(mine, float), np.asarray(other, float)
    opts = {"step_xy": float(step_xy), "step_deg": float(step_deg), "steps": float(steps)}
    if len(other) == 1:
        return closing_rows(other[0], mine, [link], **opts)
    return closable_jointly(mine, other, [link], cell=cell, **opts)
