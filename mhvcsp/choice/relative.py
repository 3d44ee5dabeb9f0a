"""The frame-invariant ("relative") form of eq. 16, solved exactly with distance transforms.

Separately captured actors arrive in unrelated capture coordinates: B's capture may be turned
by any yaw against A's. Eq. 16 taken literally (`mhvcsp.choice.paper`, ``objective="paper"``) compares
B's edited displacements and facings with those *of its own capture*, so it charges the edit
for that arbitrary yaw and prefers solutions that turn B least, whatever the true placement.
The relative form compares each key segment's edit with the next one's instead:

``sum_{i<I-1} |R(phi_i) dC_i - dC'_i|^2 + lam (2 - 2 cos(phi_{i+1} - phi_i))``

per moving actor, where ``phi_i`` is the moving actor's edit rotation at key ``i``, ``dC_i =
C_{i+1} - C_i`` its original root displacement and ``dC'_i`` the edited one. Equivalently the
first term is ``|T_i(C_{i+1}) - T_{i+1}(C_{i+1})|^2``: how far key i's edit and key i+1's edit
disagree about where the actor stands at key i+1; the second is ``|R(phi_i) F - R(phi_{i+1}) F|^2``
for a unit facing ``F``: how much the edit's turn changes. A constant rigid edit costs 0, so the
objective does not depend on the capture coordinates, and the chain still keeps every original
displacement and facing change as well as it can.

For anchor A the poses of one key segment lie on a regular grid per rotation, so a transition
``min_a V[a] + |p_a - x_b|^2 + lam c(phi_a - phi_b)`` is, for each rotation class of ``a``, a 2-D
squared-Euclidean distance transform (Felzenszwalb and Huttenlocher's lower envelope of
parabolas, separable, evaluated at shifted grid positions), followed by a minimum over the
rotation classes: ``O(n_phi (grid + n))`` per stage instead of ``O(n_a n_b)``, and exact.
For anchor B (whose edits are inverse placements, not on a grid) and off the grid the
transitions are evaluated densely in bounded blocks when small, else as exact nearest-neighbour
queries in an embedding where the cost is a squared distance (`_tree_transition`).

Since a constant rigid edit costs 0, key segments that leave the moving actor free to turn about
a contact or slide along it give a whole family of optimal chains. `choose_relative` treats the
chains within ``tie`` of the optimum as equally good and, on the pose grid, takes the one whose
poses lie deepest inside their groups (the margin rule, METHOD.md 7, `_max_margin`: the largest
chain margin, then leximin over the sorted pose margins, `mhvcsp.choice.leximin`), off the
grid the one nearest their centre (`_central`); it says how many there were and how far they
spread. The DP runs with a cost cutoff a few ties above the optimum (`_pruned_dp`: exact below
it), and the equally good graph (`equally_good`) gives the exact family, every pose some chain
within the tie passes through; the margins are measured on the family only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..geometry.rigid import rotate_2d
from ..jit import ahead
from .envelope import envelope_1d
from .objective import ChoiceProblem, Objective

__all__ = ["relative_objective", "choose_relative"]


def relative_objective(prob: ChoiceProblem, indices: np.ndarray) -> Objective:
    """The relative objective's terms for one solution per key segment (direct formula)."""
    ea, eb, ra, rb, _, _ = prob.edited(np.asarray(indices, dtype=np.int64))

    def disp(roots, edits, edited):
        d = np.diff(roots[:, :2], axis=0)
        rotated = rotate_2d(d, edits[:-1, 0])
        return float(np.sum((rotated - np.diff(edited[:, :2], axis=0)) ** 2))

    def turn(edits):
        return float(np.sum(2.0 - 2.0 * np.cos(np.radians(np.diff(edits[:, 0])))))

    return Objective(displacement_A=disp(prob.roots_A, ea, ra), displacement_B=disp(prob.roots_B, eb, rb),
                     facing_A=turn(ea), facing_B=turn(eb), lam=prob.lam)


@ahead("(int64[::1], int64[::1], int64[::1], int64[::1], float64[::1], float64[:, ::1], int64, "
       "int64, int64, int64[::1], int64[::1], int64[::1], int64[::1], float64[::1], "
       "float64[::1], int64[::1], int64, int64, float64, float64, float64)")
@numba.njit(cache=True)
def transition(a_ix, a_iy, a_order, a_start, values, shifts, n_cls, nx_a, ny_a,
               b_ix, b_iy, b_order, b_start, b_angles, a_cls_angle, c_order, nx_b, ny_b,
               scale, lam, cutoff):
    """Best predecessor of every b: ``min_a values[a] + scale |p_a - x_b|^2 + lam c(dphi)``,
    exact where it is below `cutoff` (``inf`` elsewhere is allowed).

    Rotation classes of a are visited coarse to fine (`c_order`); a class of b is skipped
    for a class of a whose turn cost plus its smallest value is at least the worst best cost
    found so far among b's members (or `cutoff`), since the distance term is never negative:
    exact, and most (class, class) pairs are skipped once every b has a near candidate.
    """
    nb_ = b_ix.shape[0]
    n_bcls = b_angles.shape[0]
    # every array filled by loops, not np.full or slice assignments (they compile numba's
    # fill and broadcast code); each envelope reads and writes rows of C arrays in place
    # (`envelope_1d` compiled once, no copies in and out)
    bound = np.empty(n_bcls)
    need = np.empty(n_bcls, np.bool_)
    for beta in range(n_bcls):
        bound[beta] = cutoff
    best = np.empty(nb_)
    best_a = np.empty(nb_, np.int64)
    for b in range(nb_):
        best[b] = np.inf
        best_a[b] = -1
    # a's grid is inf but at the cells of the class at hand (written, then put back)
    grid = np.empty((nx_a, ny_a))
    row_used = np.empty(nx_a, np.bool_)
    for i in range(nx_a):
        row_used[i] = False
        for j in range(ny_a):
            grid[i, j] = np.inf
    owner = np.empty((nx_a, ny_a), np.int64)
    tmp = np.empty((nx_a, ny_b))
    tmp_arg = np.empty((nx_a, ny_b), np.int64)
    col = np.empty(nx_a)
    size = max(nx_a, ny_a) + 2
    v = np.empty(size, np.int64)
    z = np.empty(size + 1)
    qy = np.empty(ny_b)
    qx = np.empty(nx_b)
    dist = np.empty((ny_b, nx_b))   # transposed: b's column j is dist[j]
    darg = np.empty((ny_b, nx_b), np.int64)
    col_used = np.empty(ny_b, np.bool_)
    for cc in range(n_cls):
        c = c_order[cc]
        low = np.inf
        for r in range(a_start[c], a_start[c + 1]):
            low = min(low, values[a_order[r]])
        needed = False
        for beta in range(n_bcls):
            need[beta] = low + lam * (2.0 - 2.0 * np.cos(b_angles[beta] - a_cls_angle[c])) < bound[beta]
            needed |= need[beta]
        if not needed:
            continue
        for j in range(ny_b):
            col_used[j] = False
        for beta in range(n_bcls):
            if need[beta]:
                for r in range(b_start[beta], b_start[beta + 1]):
                    col_used[b_iy[b_order[r]]] = True
        for r in range(a_start[c], a_start[c + 1]):
            a = a_order[r]
            if not np.isfinite(values[a]):
                continue
            grid[a_ix[a], a_iy[a]] = values[a] / scale
            owner[a_ix[a], a_iy[a]] = a
            row_used[a_ix[a]] = True
        for j in range(ny_b):
            qy[j] = j + shifts[c, 1]
        for j in range(nx_b):
            qx[j] = j + shifts[c, 0]
        for i in range(nx_a):
            if row_used[i]:
                envelope_1d(grid[i], qy, tmp[i], tmp_arg[i], v, z)
            else:  # no a in this row: its envelope is empty
                for j in range(ny_b):
                    tmp[i, j] = np.inf
        for j in range(ny_b):
            if not col_used[j]:  # no b in this column needs the distance
                continue
            for i in range(nx_a):
                col[i] = tmp[i, j]
            envelope_1d(col, qx, dist[j], darg[j], v, z)
        for beta in range(n_bcls):
            if not need[beta]:
                continue
            turn = lam * (2.0 - 2.0 * np.cos(b_angles[beta] - a_cls_angle[c]))
            worst = 0.0
            for r in range(b_start[beta], b_start[beta + 1]):
                b = b_order[r]
                d = dist[b_iy[b], b_ix[b]]
                if np.isfinite(d):
                    cost = d * scale + turn
                    if cost < best[b]:
                        ix = darg[b_iy[b], b_ix[b]]
                        iy = tmp_arg[ix, b_iy[b]]
                        best[b] = cost
                        best_a[b] = owner[ix, iy]
                if best[b] > worst:
                    worst = best[b]
            bound[beta] = min(worst, cutoff)
        for r in range(a_start[c], a_start[c + 1]):   # the grid back to inf
            a = a_order[r]
            grid[a_ix[a], a_iy[a]] = np.inf
            row_used[a_ix[a]] = False
    return best, best_a



def _coarse_to_fine(n: int) -> np.ndarray:
    """0..n-1 ordered so that every prefix is spread evenly (bit-reversal-like sampling)."""
    order, seen = [], np.zeros(n, dtype=bool)
    stride = 1
    while stride < n:
        stride *= 2
    while stride >= 1:
        for i in range(0, n, stride):
            if not seen[i]:
                seen[i] = True
                order.append(i)
        stride //= 2
    return np.array(order, dtype=np.int64)


def _grid_index(values: np.ndarray, step: float) -> tuple[np.ndarray, float] | None:
    """``(cells (n,) int64, lo)`` with ``values = lo + cells * step``, or None off the grid."""
    from .margin import grid_cells

    values = np.asarray(values, dtype=np.float64)
    lo = float(values.min()) if len(values) else 0.0
    out = np.empty(len(values), dtype=np.int64)
    return (out, lo) if grid_cells(values, lo, float(step), out) else None


DENSE_PAIRS = 4_000_000
"""Off the grid, transitions over at most this many (a, b) pairs are evaluated densely; larger
ones by an exact nearest-neighbour query (`_tree_transition`)."""


def _dense_transition(values, pa, phia, pb, phib, lam, chunk=2048):
    """Off-grid transition by every pair: ``(best (n_b,), arg (n_b,))`` of
    ``min_a values[a] + |pa[a] - pb[b]|^2 + lam (2 - 2 cos(phia[a] - phib[b]))`` (lowest ``a``
    on ties)."""
    best = np.full(len(pb), np.inf)
    arg = np.zeros(len(pb), np.int64)
    ga = np.stack([np.cos(np.radians(phia)), np.sin(np.radians(phia))], -1)
    gb = np.stack([np.cos(np.radians(phib)), np.sin(np.radians(phib))], -1)
    for lo in range(0, len(pb), chunk):
        hi = min(lo + chunk, len(pb))
        d = ((pb[lo:hi, None, :] - pa[None, :, :]) ** 2).sum(-1)
        turn = 2.0 - 2.0 * (gb[lo:hi] @ ga.T)
        m = values[None, :] + d + lam * turn
        j = np.argmin(m, axis=1)
        arg[lo:hi] = j
        best[lo:hi] = m[np.arange(hi - lo), j]
    return best, arg


def _tree_transition(values, pa, phia, pb, phib, lam, cutoff=np.inf):
    """`_dense_transition` without comparing every pair, exact: the cost is a squared
    Euclidean distance in 5-D, ``|(pa, sqrt(lam) g_a, sqrt(values - v0)) - (pb, sqrt(lam) g_b,
    0)|^2 + v0`` with the unit facings ``g = (cos phi, sin phi)`` (``|g_a - g_b|^2 = 2 - 2
    cos(phi_a - phi_b)``) and ``v0`` the smallest finite value, so each b's best predecessor is
    its nearest neighbour (`scipy.spatial.cKDTree`, exact). Costs of `cutoff` or more are
    ``inf``. The best costs are recomputed by the dense formula at the neighbours found; on
    exact ties the predecessor can differ from the dense one's (same cost)."""
    from scipy.spatial import cKDTree

    best = np.full(len(pb), np.inf)
    arg = np.zeros(len(pb), np.int64)
    live = np.flatnonzero(np.isfinite(values) & (values < cutoff))
    if len(live) == 0 or len(pb) == 0:
        return best, arg
    v0 = float(values[live].min())
    s = np.sqrt(lam)
    ra, rb = np.radians(phia[live]), np.radians(phib)
    tree = cKDTree(np.column_stack([pa[live], s * np.cos(ra), s * np.sin(ra),
                                    np.sqrt(values[live] - v0)]), balanced_tree=False)
    bound = np.sqrt(cutoff - v0) * (1.0 + 1e-9) if np.isfinite(cutoff) else np.inf
    _, j = tree.query(np.column_stack([pb, s * np.cos(rb), s * np.sin(rb), np.zeros(len(pb))]),
                      k=1, distance_upper_bound=bound)
    ok = j < len(live)
    a = live[j[ok]]
    ga = np.stack([np.cos(np.radians(phia[a])), np.sin(np.radians(phia[a]))], -1)
    gb = np.stack([np.cos(rb[ok]), np.sin(rb[ok])], -1)
    turn = 2.0 - 2.0 * np.sum(ga * gb, axis=1)
    best[ok] = values[a] + ((pb[ok] - pa[a]) ** 2).sum(-1) + lam * turn
    arg[ok] = a
    return best, arg


def _off_grid_transition(values, pa, phia, pb, phib, lam, cutoff=np.inf):
    """The off-grid transition: dense up to `DENSE_PAIRS` pairs, else `_tree_transition`."""
    if len(pa) * len(pb) <= DENSE_PAIRS:
        return _dense_transition(values, pa, phia, pb, phib, lam)
    return _tree_transition(values, pa, phia, pb, phib, lam, cutoff)


def _chains(ends: np.ndarray, back: list) -> np.ndarray:
    """``(len(ends), I)`` int64: the optimal chain ending at each of `ends` (backtracked)."""
    out = np.empty((len(ends), len(back) + 1), dtype=np.int64)
    out[:, -1] = ends
    for i in range(len(back) - 1, -1, -1):
        out[:, i] = back[i][out[:, i + 1]]
    return out


def _family(chains: np.ndarray, stages: list, lam: float) -> tuple[np.ndarray, float, float]:
    """How chains ``(m, I)`` spread: ``(score (m,), spread_m, spread_deg)``.

    ``score`` is each chain's distance from the chains' mean at every key in the objective's
    own metric, ``sum_i |p_i - mean_i|^2 + lam (2 - 2 cos(phi_i - mean_phi_i))`` (circular
    means); the spreads are the largest distance of a chain from the mean at any key.
    """
    score = np.zeros(len(chains))
    spread_m = spread_deg = 0.0
    for i, (pos, phi) in enumerate(stages):
        p = pos[chains[:, i]]
        rad = np.radians(phi[chains[:, i]])
        mean_phi = np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())
        d2 = np.sum((p - p.mean(axis=0)) ** 2, axis=1)
        score += d2 + lam * (2.0 - 2.0 * np.cos(rad - mean_phi))
        spread_m = max(spread_m, float(np.sqrt(d2.max())))
        spread_deg = max(spread_deg, float(np.degrees(np.abs(np.angle(np.exp(1j * (rad - mean_phi))))).max()))
    return score, spread_m, spread_deg


def _near(values: np.ndarray, tie: float) -> np.ndarray:
    """Chain ends within `tie` of the optimum (the lowest-index optimum alone for ``tie == 0``)."""
    best = int(np.argmin(values))
    return np.flatnonzero(values <= values[best] + tie) if tie > 0 else np.array([best])


def _central(values: np.ndarray, stages: list, back: list, *, tie: float,
             lam: float) -> tuple[np.ndarray, dict, np.ndarray]:
    """The most central near-optimal chain, and how many chains are that good.

    ``values (n,)`` are the best chain costs ending at each solution of the last key;
    ``stages[i] = (pos (n_i, 2), phi (n_i,))`` the moving actor's edited root (metres) and
    rotation (degrees) at key i; ``back`` the DP's predecessor tables. The chains ending within
    `tie` of the minimum are backtracked, and the one nearest their mean (`_family`) is taken;
    exact ties towards the lowest index. Returns ``(indices, {"tie", "optimum", "solutions",
    "spread_m", "spread_deg"}, chains)``.
    """
    near = _near(values, tie)
    chains = _chains(near, back)
    score, spread_m, spread_deg = _family(chains, stages, lam)
    info = {"tie": float(tie), "optimum": float(values.min()), "solutions": int(len(near)),
            "spread_m": spread_m, "spread_deg": spread_deg}
    return chains[int(np.argmin(score))], info, chains


def _moving_stages(prob) -> list:
    """Per key ``(pos (n, 2), phi (n,))``: the moving actor's edited root and edit rotation.

    With anchor A a pose ``(x, y, phi)`` *is* B's edited root and rotation (docs/internals.md);
    with anchor B they follow from the inverse edits.
    """
    if prob.anchor == "A":
        return [(p[:, :2], p[:, 2]) for p in prob.poses]
    stages = []
    for i in range(len(prob.poses)):
        e = prob.moving_edits(i)
        pos = rotate_2d(prob.roots_A[i, :2][None, :], e[:, 0]) + e[:, 1:]
        stages.append((pos, e[:, 0]))
    return stages


@dataclass(frozen=True, eq=False)
class _GridStage:
    """One key's solutions as grid cells and rotation classes (for `transition`)."""

    ix: np.ndarray          # (n,) int64 cell indices along x and y
    iy: np.ndarray
    lo: tuple               # (x, y) of cell 0, metres
    angles: np.ndarray      # (n_cls,) distinct rotations, degrees
    order: np.ndarray       # (n,) solutions sorted by class
    start: np.ndarray       # (n_cls + 1,) class boundaries in `order`

    @classmethod
    def of(cls, pos: np.ndarray, phi: np.ndarray, step: float,
           identity: np.ndarray | None = None) -> "_GridStage | None":
        """The stage of poses ``pos (n, 2)``, ``phi (n,)`` on the grid of `step` (None off it);
        `identity`, ``arange(>= n)`` int64, lends its first ``n`` as the order of a group
        sorted by rotation (one for every key, not a fresh one each)."""
        gx, gy = _grid_index(pos[:, 0], step), _grid_index(pos[:, 1], step)
        if gx is None or gy is None:
            return None
        n = len(phi)
        if np.all(phi[1:] >= phi[:-1]):     # a search's group comes sorted by rotation
            # then so are the classes (rounding keeps the order), and they change only where
            # phi does: only those poses are rounded
            at = np.flatnonzero(phi[1:] != phi[:-1]) + 1
            cut = at[np.round(phi[at], 9) != np.round(phi[at - 1], 9)]
            start = np.concatenate([[0], cut, [n]]).astype(np.int64)
            angles = np.round(phi[start[:-1]], 9)
            order = identity[:n] if identity is not None and len(identity) >= n else \
                np.arange(n, dtype=np.int64)
        else:
            key = np.round(phi, 9)
            angles, classes = np.unique(key, return_inverse=True)
            order = np.argsort(classes, kind="stable").astype(np.int64)
            start = np.searchsorted(classes[order], np.arange(len(angles) + 1)).astype(np.int64)
        return cls(gx[0], gy[0], (gx[1], gy[1]), angles, order, start)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.ix.max()) + 1, int(self.iy.max()) + 1


def _dp(prob: ChoiceProblem, sub: list, step_xy: float | None,
        cutoff: float = np.inf, grids: list | None = None,
        allowed: list | None = None) -> tuple[np.ndarray, list, list]:
    """The relative DP over the poses ``sub[i] = (pos, phi)`` of every key (`_moving_stages`).

    Returns ``(values, back, prefix)``: the best chain cost ending at each pose of the last
    key, the predecessor tables (see `_chains`), and per key the best cost of a chain of the
    keys up to it ending at each of its poses (``prefix[-1] is values``).
    Costs of `cutoff` or more are ``inf``: every cost below it is exact (a chain's prefix
    costs never exceed its cost), and the transitions skip what cannot get below it.
    `grids` (`_grid_stages` of the same poses) saves building them again; chains pass only
    through the poses `allowed` (per key (n_i,) bool, default all).
    """
    n_keys = len(prob.poses)
    roots = prob.roots_B if prob.anchor == "A" else prob.roots_A
    if grids is None:
        grids = _grid_stages(prob, sub, step_xy)
    cutoff = float(cutoff)
    values = np.zeros(len(sub[0][1]))
    if allowed is not None:
        values[~allowed[0]] = np.inf
    back, prefix = [], [values]
    for i in range(n_keys - 1):
        dC = roots[i + 1, :2] - roots[i, :2]
        ga, gb = grids[i], grids[i + 1]
        if ga is not None and gb is not None:
            # query position of b in a's grid units: (x_b - R(phi_a) dC - lo_a) / step
            off = rotate_2d(np.broadcast_to(dC, (len(ga.angles), 2)), ga.angles)
            shifts = np.empty((len(ga.angles), 2))
            shifts[:, 0] = (gb.lo[0] - off[:, 0] - ga.lo[0]) / step_xy
            shifts[:, 1] = (gb.lo[1] - off[:, 1] - ga.lo[1]) / step_xy
            best, arg = transition(
                ga.ix, ga.iy, ga.order, ga.start, values, shifts, len(ga.angles), *ga.shape,
                gb.ix, gb.iy, gb.order, gb.start, np.radians(gb.angles), np.radians(ga.angles),
                _coarse_to_fine(len(ga.angles)), *gb.shape, float(step_xy) ** 2,
                float(prob.lam), cutoff)
        else:
            pa, phia = sub[i]
            pb, phib = sub[i + 1]
            pred = pa + rotate_2d(np.broadcast_to(dC, pa.shape), phia)
            best, arg = _off_grid_transition(values, pred, phia, pb, phib, float(prob.lam),
                                             cutoff)
        best[best >= cutoff] = np.inf
        if allowed is not None:
            best[~allowed[i + 1]] = np.inf
        back.append(arg)
        values = best
        prefix.append(values)
    return values, back, prefix


def _grid_stages(prob: ChoiceProblem, sub: list, step_xy: float | None) -> list:
    """Per key the `_GridStage` of its poses ``sub[i] = (pos, phi)`` (None off the grid, or
    for anchor B, whose transitions are dense)."""
    if prob.anchor == "A" and step_xy is not None and step_xy > 0:
        identity = np.arange(max(len(phi) for _, phi in sub), dtype=np.int64)
        return [_GridStage.of(pos, phi, float(step_xy), identity) for pos, phi in sub]
    return [None] * len(sub)


def _pruned_dp(prob: ChoiceProblem, stages: list, step_xy: float | None, tie: float,
               allowed: list | None = None):
    """`_dp` over every solution, exact for every cost within `tie` of the optimum; also the
    `_grid_stages` of the groups.

    The cutoff starts at four ties (the optimum of a well-posed edit is a small fraction of
    a grid step squared); a DP whose optimum is finite found it exactly, and it is rerun only
    when the optimum plus the tie reaches the cutoff (then with that cutoff), and with a
    sixteen times larger cutoff when nothing was below it. The equally good chains, the
    prefixes within the tie and the predecessors on them are those of the full DP.
    """
    grids = _grid_stages(prob, stages, step_xy)
    cutoff = 4.0 * tie if tie > 0 else np.inf
    scale = 1.0 + 1e-9
    while True:
        values, back, prefix = _dp(prob, stages, step_xy, cutoff, grids, allowed)
        if not np.isfinite(cutoff):
            return values, back, prefix, grids
        best = float(values.min())
        if np.isfinite(best):
            need = (best + tie) * scale + 1e-300
            if need < cutoff:
                return values, back, prefix, grids
            cutoff = need * 2.0
        else:
            cutoff = cutoff * 16.0 if cutoff < 1e6 else np.inf


def _bound(prefix: list, tie: float) -> float:
    """The cost within which a chain is equally good: the optimum plus `tie`, widened by a
    relative 1e-12 since the graph's edge sums round differently from the DP's."""
    bound = float(prefix[-1].min()) + tie
    return bound + 1e-12 * max(1.0, abs(bound))


def _forward(edges: list, ok: list) -> list:
    """Per key the best cost of a chain over `edges` through the nodes `ok` ((n_i,) bool) of
    every key up to it (``inf`` where none)."""
    f = [np.where(ok[0], 0.0, np.inf)]
    for i, (a, b, w) in enumerate(edges):
        keep = ok[i][a] & ok[i + 1][b]
        nxt = np.full(len(ok[i + 1]), np.inf)
        np.minimum.at(nxt, b[keep], f[i][a[keep]] + w[keep])
        f.append(nxt)
    return f


def _backward(edges: list, ok: list) -> list:
    """Per key the best cost of the rest of a chain over `edges` through the nodes `ok`."""
    g = [None] * len(ok)
    g[-1] = np.where(ok[-1], 0.0, np.inf)
    for i in range(len(edges) - 1, -1, -1):
        a, b, w = edges[i]
        keep = ok[i][a] & ok[i + 1][b]
        s = np.full(len(ok[i]), np.inf)
        np.minimum.at(s, a[keep], w[keep] + g[i + 1][b[keep]])
        g[i] = s
    return g


def _subgraph(edges: list, ok: list, bound: float) -> tuple[list, list]:
    """``(suffix, edges)`` of the chains within `bound` through the nodes `ok` only."""
    f, g = _forward(edges, ok), _backward(edges, ok)
    out = []
    for i, (a, b, w) in enumerate(edges):
        keep = ok[i][a] & ok[i + 1][b]
        keep[keep] = f[i][a[keep]] + w[keep] + g[i + 1][b[keep]] <= bound
        out.append((a[keep], b[keep], w[keep]))
    suffix = [np.where(fi + gi <= bound, gi, np.inf) for fi, gi in zip(f, g)]
    return suffix, out


def _max_margin(family: list, suffix: list, edges: list, chains: np.ndarray, grid: list,
                bound: float) -> tuple[np.ndarray, list]:
    """The margin rule (METHOD.md 7): among the chains within `bound`, one of the largest
    margin, then the leximin-best sorted pose margins, then the smallest grid indices
    ``(i, j, k)`` key after key.

    `family`, `suffix`, `edges` are the equally good graph (`equally_good`): every chain within
    the bound runs along its edges through its nodes, so only their margins are measured
    (exactly, `margins_of`). The largest margin ``M`` of an equally good chain is found by
    bisection over the distinct pose margins: a threshold ``T`` is reachable when the graph
    restricted to the nodes of margin ``>= T`` still has a chain within the bound
    (reachability only shrinks as ``T`` grows); the bisection starts at the best margin of
    the DP's own equally good `chains` ``(m, I)`` (reachable by them). At ``M`` every such
    chain has margin exactly ``M``; of all of them the one whose sorted pose margins are
    largest lexicographically (leximin, `mhvcsp.choice.leximin`), then the smallest
    ``(i, j, k)``, is taken. Returns ``(indices (I,), margins)``: per key the exact margins of
    the family's nodes (``nan`` elsewhere).
    """
    from .leximin import leximin_chain
    from .margin import margins_of

    keys = range(len(grid))
    margins, rounded = [], []
    for g, rows in zip(grid, family):
        m = np.full(len(g[0]), np.nan)
        m[rows] = margins_of(*g, rows)
        r = np.full(len(g[0]), np.nan)
        r[rows] = np.round(m[rows], 9)
        margins.append(m)
        rounded.append(r)
    chain_m = np.min([rounded[i][chains[:, i]] for i in keys], axis=0)
    chain_m = chain_m[np.isfinite(chain_m)]   # nan: a DP chain the graph rounded away
    ceiling = min(float(m[r].max()) for m, r in zip(rounded, family))
    lower = float(chain_m.max()) if len(chain_m) else min(float(m[r].min())
                                                          for m, r in zip(rounded, family))
    cands = np.unique(np.concatenate([m[r][(m[r] >= lower) & (m[r] <= ceiling)]
                                      for m, r in zip(rounded, family)] + [[min(lower, ceiling)]]))
    # the graph on its own nodes only: every edge joins two of the family's (sorted) rows, so
    # they are renumbered in order (the same comparisons, arrays of thousands, not of the
    # whole groups)
    live = [np.isfinite(s[r]) for s, r in zip(suffix, family)]
    near = [m[r] for m, r in zip(rounded, family)]
    local = [(np.searchsorted(family[i], a), np.searchsorted(family[i + 1], b), w)
             for i, (a, b, w) in enumerate(edges)]

    def deep(threshold):
        return [lv & (m >= threshold) for lv, m in zip(live, near)]

    lo, hi = 0, len(cands) - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if _forward(local, deep(cands[mid]))[-1].min() <= bound:
            lo = mid
        else:
            hi = mid - 1
    sub_suffix, sub_edges = _subgraph(local, deep(cands[lo]), bound)
    cells = [np.stack([c[r] for c in g[:3]], axis=1) for g, r in zip(grid, family)]
    found = leximin_chain(sub_suffix, sub_edges, near, cells, bound)
    if found is not None:
        return np.array([r[n] for r, n in zip(family, found[0].tolist())], np.int64), margins
    # only rounding can get here: keep the DP's own chains of that margin
    deep = np.min([rounded[i][chains[:, i]] for i in keys], axis=0) >= lower
    chains = chains[deep] if deep.any() else chains
    cols = [g[c][chains[:, i]] for i, g in enumerate(grid) for c in range(3)]  # (i, j, k) per key
    return chains[np.lexsort(cols[::-1])[0]], margins


def equally_good(prob: ChoiceProblem, stages: list, prefix: list, bound: float
                 ) -> tuple[list, list, list]:
    """``(family, suffix, edges)``: per key the rows (sorted) some chain within `bound` passes
    through, and the graph of those chains (`mhvcsp.choice.leximin.equally_good_graph`)."""
    from .leximin import equally_good_graph

    suffix, edges = equally_good_graph(stages, prob.moving_roots, prefix, bound, float(prob.lam))
    return [np.flatnonzero(np.isfinite(s)) for s in suffix], suffix, edges


def _spread(stages: list, family: list) -> list:
    """Per key ``{"poses", "spread_mm", "spread_deg"}``: how many poses the family holds and
    the largest distance of one from their centre (mean position, circular mean rotation)."""
    out = []
    for (pos, phi), rows in zip(stages, family):
        p = pos[rows]
        rad = np.radians(phi[rows])
        mean = np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())
        d = np.sqrt(np.sum((p - p.mean(axis=0)) ** 2, axis=1))
        turn = np.degrees(np.abs(np.angle(np.exp(1j * (rad - mean)))))
        out.append({"poses": int(len(rows)), "spread_mm": round(float(d.max()) * 1e3, 3),
                    "spread_deg": round(float(turn.max()), 3)})
    return out


def choose_relative(prob: ChoiceProblem, *, step_xy: float | None = None,
                    step_deg: float | None = None, tie: float = 0.0,
                    allowed: list | None = None) -> tuple[np.ndarray, dict, list]:
    """Indices minimising the relative objective exactly (see the module docstring).

    `tie` (m^2, >= 0): chains whose cost is within `tie` of the optimum count as equally good.
    With the grid (`step_xy` and `step_deg`, poses on it) the margin rule picks among them
    (`_max_margin`, `mhvcsp.choice.margin`); otherwise the one nearest their centre
    (`_central`). ``0`` keeps the lowest-index optimum. `allowed` (per key (n_i,) bool): the
    poses chains may pass through; the margins still see every pose. Returns ``(indices, equally_good,
    family)``: per key the rows (sorted) that some chain within `tie` of the optimum passes
    through (the exact family, `equally_good`; with ``tie == 0`` the optimum), and
    ``{"tie", "optimum", "solutions", "poses", "spread_m", "spread_deg", "keys"}``: the chain
    ends within the tie, the family's poses over all keys, the largest distance of a family
    pose from its key's family centre (metres, degrees), and per key ``{"poses",
    "spread_mm", "spread_deg"}``; with the grid also ``"margin"``, the chosen chain's margin
    in grid steps, and ``"margins"``, each key's pose margin.
    """
    from .margin import grid_indices, margins_of

    stages = _moving_stages(prob)
    if allowed is not None:
        allowed = [np.asarray(a, bool) for a in allowed]
        if [len(a) for a in allowed] != [len(p) for p in prob.poses] or \
                not all(a.any() for a in allowed):
            raise ValueError("allowed must give every key's group a mask of its length with "
                             "at least one pose allowed")
    values, back, prefix, grids = _pruned_dp(prob, stages, step_xy, tie, allowed)
    indices, info, chains = _central(values, stages, back, tie=tie, lam=float(prob.lam))
    grid = None
    if step_xy and step_deg and step_xy > 0 and step_deg > 0:
        grid = [grid_indices(p, float(step_xy), float(step_deg), cells=None if gs is None
                             else (gs.ix, gs.iy)) for p, gs in zip(prob.poses, grids)]
    on_grid = grid is not None and all(g is not None for g in grid)
    family = margins = None
    if tie > 0:
        bound = _bound(prefix, tie)
        family, suffix, edges = equally_good(prob, stages, prefix, bound)
        if any(len(f) == 0 for f in family):   # only rounding can get here
            family = None
        elif on_grid:
            indices, margins = _max_margin(family, suffix, edges, chains, grid, bound)
    if on_grid:
        if margins is None:
            info["margins"] = [float(margins_of(*g, [j])[0]) for g, j in zip(grid, indices)]
        else:
            info["margins"] = [float(m[j]) for m, j in zip(margins, indices)]
        info["margin"] = min(info["margins"])
    indices = np.asarray(indices, dtype=np.int64)
    if family is None:
        family = [np.unique(np.append(chains[:, i], j)) for i, j in enumerate(indices)]
    family = [np.union1d(f, [j]) for f, j in zip(family, indices)]
    info["keys"] = _spread(stages, family)
    info["poses"] = int(sum(k["poses"] for k in info["keys"]))
    info["spread_m"] = max(k["spread_mm"] for k in info["keys"]) / 1e3
    info["spread_deg"] = max(k["spread_deg"] for k in info["keys"])
    return indices, info, family
