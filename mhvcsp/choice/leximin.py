"""Leximin among the deepest equally good chains (the margin rule of METHOD.md 7, refined).

A chain's margin is the smallest margin of its poses, and on thin groups (contact keys, margin
1 everywhere) every equally good chain has the same one. Chains of the largest chain margin are
then compared by the sorted vector of their pose margins, smallest first (leximin: the smallest,
then the next smallest, ...), and only then by the smallest grid indices ``(i, j, k)`` key after
key.

Exact over every chain within the tie, not only the DP's one chain per end:

1. `equally_good_graph` builds the graph of every edge that lies on some chain within `bound`:
   an edge ``a -> b`` between keys ``i`` and ``i + 1`` does iff ``f(a) + w(a, b) + g(b) <=
   bound``, with ``f`` the DP's prefix cost (given) and ``g`` the best suffix cost, computed
   backwards here over the candidate edges only: for a pair of rotation classes the turn cost
   is constant, so the successors of a lie within ``sqrt(bound - f(a) - turn)`` of its predicted
   position (a k-d tree per rotation class of b).
2. `leximin_chain` walks that graph forwards with labels ``(cost, sorted margins, (i, j, k)
   path)`` per node, dropping a label only when another at the same node costs no more and is
   leximin-better (or equal and has the smaller path): appending the same poses keeps both
   orders, so no dropped label could have led to a better chain. A label whose cost plus the
   node's suffix exceeds the bound is dropped too. The best label at the last key is the chain.

The number of labels is bounded by the number of chains in the graph but is in practice small:
labels that differ only in cost or in equal margins collapse.
"""
from __future__ import annotations

import numpy as np

from ..geometry.rigid import rotate_2d

__all__ = ["equally_good_graph", "leximin_chain", "near_any"]


def _classes(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(angles (c,), class of each (n,))`` of rotations `phi` (degrees)."""
    phi = np.asarray(phi, dtype=np.float64)
    if len(phi):   # a search's group comes sorted by rotation: its runs of one value rounded
        starts = np.flatnonzero(np.concatenate([[True], phi[1:] != phi[:-1]]))
        key = np.round(phi[starts] % 360.0, 9)
        if np.all(key[1:] >= key[:-1]):
            change = np.concatenate([[False], key[1:] != key[:-1]])
            return (key[np.concatenate([[True], change[1:]])],
                    np.repeat(np.cumsum(change), np.diff(np.r_[starts, len(phi)])))
    return np.unique(np.round(phi % 360.0, 9), return_inverse=True)


def near_any(queries: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """``(n,) bool``, True for every query ``queries (n, 2)`` within `radius` of one of
    ``points (m, 2)`` (m >= 1), and for some a little farther: whether a point lies in the
    3 x 3 cells round the query's on a grid of cells a little wider than `radius` (a point
    within `radius` of a query lies there, whatever the rounding)."""
    h = 1.01 * float(radius) + 1e-12
    lo = points.min(axis=0)
    c = np.floor((points - lo) / h).astype(np.int64) + 1
    shape = tuple(int(v) + 2 for v in c.max(axis=0))
    occ = np.zeros(shape, dtype=bool)
    occ[c[:, 0], c[:, 1]] = True
    near = np.zeros((shape[0] + 2, shape[1] + 2), dtype=bool)
    for dx in range(3):
        for dy in range(3):
            near[dx:dx + shape[0], dy:dy + shape[1]] |= occ
    q = np.floor((queries - lo) / h) + 2          # cell (x, y) of the grid is near[x + 1, y + 1]
    inside = np.all((q >= 0) & (q < np.array(near.shape)), axis=1)
    out = np.zeros(len(queries), dtype=bool)
    qi = q[inside].astype(np.int64)
    out[inside] = near[qi[:, 0], qi[:, 1]]
    return out


def equally_good_graph(stages: list, roots: np.ndarray, prefix: list, bound: float, lam: float
                       ) -> tuple[list, list]:
    """Every edge of every chain within `bound` (see the module docstring).

    ``stages[i] = (pos (n_i, 2) metres, phi (n_i,) degrees)`` of the candidate poses of key i,
    ``roots (I, 2+)`` the moving actor's captured roots, ``prefix[i] (n_i,)`` the best cost of a
    chain of the keys up to i ending at each candidate. Returns ``(suffix, edges)``: per key the
    best cost of the rest of a chain from each candidate (``inf`` where no chain within `bound`
    passes), and per pair of keys ``(a (e,), b (e,), w (e,))`` int64, int64, float edges.
    """
    import itertools

    from scipy.spatial import cKDTree

    n_keys = len(stages)
    classes = [_classes(phi) for _, phi in stages]
    suffix = [None] * n_keys
    suffix[-1] = np.where(prefix[-1] <= bound, 0.0, np.inf)
    edges = [None] * (n_keys - 1)
    for i in range(n_keys - 2, -1, -1):
        pa, phia = stages[i]
        pb, phib = stages[i + 1]
        f, g = prefix[i], suffix[i + 1]
        ang_a, cls_a = classes[i]
        ang_b, cls_b = classes[i + 1]
        trees = {}
        ea, eb, ew = [], [], []
        live_b = np.flatnonzero(np.isfinite(g))
        live_cls = np.unique(cls_b[live_b])
        reach = np.flatnonzero(f <= bound)
        ca_reach = cls_a[reach]
        # a search's group is sorted by rotation, so its classes come in order already
        order = (reach if np.all(ca_reach[1:] >= ca_reach[:-1])
                 else reach[np.argsort(ca_reach, kind="stable")])
        starts = np.searchsorted(cls_a[order], np.arange(len(ang_a) + 1))
        dC = roots[i + 1, :2] - roots[i, :2]
        for ca in range(len(ang_a)):
            members = order[starts[ca]:starts[ca + 1]]
            if len(members) == 0 or len(live_cls) == 0:
                continue
            fm = f[members]
            turns = lam * (2.0 - 2.0 * np.cos(np.radians(ang_b[live_cls] - ang_a[ca])))
            fits = bound - fm.min() - turns >= 0
            if not fits.any():
                continue
            # where each member's successor would stand: dC turned by the member's rotation,
            # once for the class when its members share one value (a search's group)
            phim = phia[members]
            if np.all(phim == phim[0]):
                pred = pa[members] + rotate_2d(dC[None], phim[:1])
            else:
                pred = pa[members] + rotate_2d(np.broadcast_to(dC, (len(members), 2)), phim)
            for cb, turn in zip(live_cls[fits].tolist(), turns[fits].tolist()):
                room = bound - fm - turn
                if cb not in trees:
                    live = live_b[cls_b[live_b] == cb]
                    trees[cb] = (live, cKDTree(pb[live]))
                live, tree = trees[cb]
                ok = room >= 0
                if ok.any():   # only the members near a live successor can have one
                    ok[ok] = near_any(pred[ok], pb[live], float(np.sqrt(room[ok].max())))
                if not ok.any():
                    continue
                hits = tree.query_ball_point(pred[ok], np.sqrt(room[ok]))
                counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
                if counts.sum() == 0:
                    continue
                local = np.repeat(np.flatnonzero(ok), counts)
                a = members[local]
                b = live[np.fromiter(itertools.chain.from_iterable(hits), dtype=np.int64,
                                     count=int(counts.sum()))]
                w = np.sum((pb[b] - pred[local]) ** 2, axis=1) + turn
                keep = f[a] + w + g[b] <= bound
                ea.append(a[keep]), eb.append(b[keep]), ew.append(w[keep])
        a = np.concatenate(ea) if ea else np.zeros(0, np.int64)
        b = np.concatenate(eb) if eb else np.zeros(0, np.int64)
        w = np.concatenate(ew) if ew else np.zeros(0)
        edges[i] = (a, b, w)
        s = np.full(len(pa), np.inf)
        np.minimum.at(s, a, w + g[b])
        suffix[i] = s
    return suffix, edges


def _prune(labels: list) -> list:
    """The labels of one node that no other dominates (see the module docstring)."""
    labels.sort(key=lambda L: (L[0], tuple(-m for m in L[1]), L[2]))
    kept: list = []
    for cost, vec, path, rows in labels:
        if any(kv > vec or (kv == vec and kp <= path) for _, kv, kp, _ in kept):
            continue
        kept.append((cost, vec, path, rows))
    return kept


def leximin_chain(suffix: list, edges: list, margins: list, cells: list, bound: float
                  ) -> tuple[np.ndarray, tuple] | None:
    """The leximin-best chain within `bound`, then the smallest ``(i, j, k)`` key after key.

    `suffix`, `edges` from `equally_good_graph`; ``margins[i] (n_i,)`` the exact margins of key
    i's candidates (rounded by the caller so that equal margins compare equal), ``cells[i]
    (n_i, 3)`` int64 their grid indices. Returns ``(positions (I,) int64, sorted margins)``,
    None if rounding left no chain.
    """
    n_keys = len(suffix)
    labels = {int(a): [(0.0, (float(margins[0][a]),), (tuple(cells[0][a]),), (int(a),))]
              for a in np.flatnonzero(np.isfinite(suffix[0]))}
    for i in range(n_keys - 1):
        a_all, b_all, w_all = edges[i]
        nxt: dict = {}
        g = suffix[i + 1]
        for a, b, w in zip(a_all.tolist(), b_all.tolist(), w_all.tolist()):
            for cost, vec, path, rows in labels.get(a, ()):
                c = cost + w
                if c + g[b] > bound:
                    continue
                v = tuple(sorted(vec + (float(margins[i + 1][b]),)))
                nxt.setdefault(b, []).append((c, v, path + (tuple(cells[i + 1][b]),), rows + (b,)))
        labels = {b: _prune(ls) for b, ls in nxt.items()}
    final = [L for ls in labels.values() for L in ls]
    if not final:   # only rounding between the DP's sums and these can get here
        return None
    best = min(final, key=lambda L: (tuple(-m for m in L[1]), L[2]))
    return np.array(best[3], dtype=np.int64), best[1]
