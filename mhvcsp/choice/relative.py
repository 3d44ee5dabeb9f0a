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
For anchor B (whose edits are inverse placements, not on a grid) the transitions are evaluated
densely in bounded blocks.

Since a constant rigid edit costs 0, key segments that leave the moving actor free to turn about
a contact or slide along it give a whole family of optimal chains. `choose_relative` treats the
chains within ``tie`` of the optimum as equally good and, on the pose grid, takes the one whose
poses lie deepest inside their groups (the margin rule, METHOD.md 7, `_max_margin`: the largest
chain margin, then leximin over the sorted pose margins, `mhvcsp.choice.leximin`), off the
grid the one nearest their centre (`_central`); it says how many there were and how far they
spread.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..geometry.rigid import rotate_2d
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


@numba.njit(cache=True)
def transition(a_ix, a_iy, a_order, a_start, values, shifts, n_cls, nx_a, ny_a,
               b_ix, b_iy, b_order, b_start, b_angles, a_cls_angle, c_order, nx_b, ny_b,
               scale, lam):
    """Best predecessor of every b: ``min_a values[a] + scale |p_a - x_b|^2 + lam c(dphi)``.

    Rotation classes of a are visited coarse to fine (`c_order`); a class of b is skipped
    for a class of a whose turn cost alone, ``lam (2 - 2 cos dphi)``, is at least the worst
    best cost found so far among its members, since the distance term is never negative:
    exact, and most (class, class) pairs are skipped once every b has a near candidate.
    """
    nb_ = b_ix.shape[0]
    n_bcls = b_angles.shape[0]
    bound = np.full(n_bcls, np.inf)
    best = np.full(nb_, np.inf)
    best_a = np.full(nb_, -1, np.int64)
    grid = np.empty((nx_a, ny_a))
    owner = np.empty((nx_a, ny_a), np.int64)
    tmp = np.empty((nx_a, ny_b))
    tmp_arg = np.empty((nx_a, ny_b), np.int64)
    col = np.empty(nx_a)
    dcol = np.empty(nx_b)
    acol = np.empty(nx_b, np.int64)
    size = max(nx_a, ny_a) + 2
    v = np.empty(size, np.int64)
    z = np.empty(size + 1)
    qy = np.empty(ny_b)
    qx = np.empty(nx_b)
    dist = np.empty((nx_b, ny_b))
    darg = np.empty((nx_b, ny_b), np.int64)
    fy = np.empty(ny_a)
    oy = np.empty(ny_b)
    ay = np.empty(ny_b, np.int64)
    row_used = np.zeros(nx_a, np.bool_)
    col_used = np.zeros(ny_b, np.bool_)
    for b in range(nb_):
        col_used[b_iy[b]] = True
    for cc in range(n_cls):
        c = c_order[cc]
        needed = False
        for beta in range(n_bcls):
            if lam * (2.0 - 2.0 * np.cos(b_angles[beta] - a_cls_angle[c])) < bound[beta]:
                needed = True
                break
        if not needed:
            continue
        grid[:, :] = np.inf
        owner[:, :] = -1
        row_used[:] = False
        for r in range(a_start[c], a_start[c + 1]):
            a = a_order[r]
            grid[a_ix[a], a_iy[a]] = values[a] / scale
            owner[a_ix[a], a_iy[a]] = a
            row_used[a_ix[a]] = True
        for j in range(ny_b):
            qy[j] = j + shifts[c, 1]
        for j in range(nx_b):
            qx[j] = j + shifts[c, 0]
        for i in range(nx_a):
            if not row_used[i]:  # no a in this row: its envelope is empty
                for j in range(ny_b):
                    tmp[i, j] = np.inf
                continue
            for j in range(ny_a):
                fy[j] = grid[i, j]
            envelope_1d(fy, qy, oy, ay, v, z)
            for j in range(ny_b):
                tmp[i, j] = oy[j]
                tmp_arg[i, j] = ay[j]
        for j in range(ny_b):
            if not col_used[j]:  # no b in this column needs the distance
                continue
            for i in range(nx_a):
                col[i] = tmp[i, j]
            envelope_1d(col, qx, dcol, acol, v, z)
            for i in range(nx_b):
                dist[i, j] = dcol[i]
                darg[i, j] = acol[i]
        for beta in range(n_bcls):
            turn = lam * (2.0 - 2.0 * np.cos(b_angles[beta] - a_cls_angle[c]))
            if turn >= bound[beta]:
                continue
            worst = 0.0
            for r in range(b_start[beta], b_start[beta + 1]):
                b = b_order[r]
                d = dist[b_ix[b], b_iy[b]]
                if np.isfinite(d):
                    cost = d * scale + turn
                    if cost < best[b]:
                        ix = darg[b_ix[b], b_iy[b]]
                        iy = tmp_arg[ix, b_iy[b]]
                        best[b] = cost
                        best_a[b] = owner[ix, iy]
                if best[b] > worst:
                    worst = best[b]
            bound[beta] = worst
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


@numba.njit(cache=True)
def _grid_cells(values, lo, step, out):
    """``out[n] = round((values[n] - lo) / step)``; False if some value is off the grid by
    more than 1e-4 step (one pass, no temporaries)."""
    for n in range(values.shape[0]):
        u = (values[n] - lo) / step
        r = np.round(u)
        if abs(u - r) > 1e-4:
            return False
        out[n] = np.int64(r)
    return True


def _grid_index(values: np.ndarray, step: float) -> tuple[np.ndarray, float] | None:
    """``(cells (n,) int64, lo)`` with ``values = lo + cells * step``, or None off the grid."""
    values = np.asarray(values, dtype=np.float64)
    lo = float(values.min()) if len(values) else 0.0
    out = np.empty(len(values), dtype=np.int64)
    return (out, lo) if _grid_cells(values, lo, float(step), out) else None


def _dense_transition(values, pa, phia, pb, phib, lam, chunk=2048):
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
    def of(cls, pos: np.ndarray, phi: np.ndarray, step: float) -> "_GridStage | None":
        gx, gy = _grid_index(pos[:, 0], step), _grid_index(pos[:, 1], step)
        if gx is None or gy is None:
            return None
        key = np.round(phi, 9)
        if np.all(key[1:] >= key[:-1]):     # a search's group comes sorted by rotation
            cut = np.flatnonzero(key[1:] != key[:-1]) + 1
            start = np.concatenate([[0], cut, [len(key)]]).astype(np.int64)
            angles, order = key[start[:-1]], np.arange(len(key), dtype=np.int64)
        else:
            angles, classes = np.unique(key, return_inverse=True)
            order = np.argsort(classes, kind="stable").astype(np.int64)
            start = np.searchsorted(classes[order], np.arange(len(angles) + 1)).astype(np.int64)
        return cls(gx[0], gy[0], (gx[1], gy[1]), angles, order, start)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.ix.max()) + 1, int(self.iy.max()) + 1


def _dp(prob: ChoiceProblem, stages: list, rows: list, step_xy: float | None
        ) -> tuple[np.ndarray, list]:
    """The relative DP over the solutions `rows[i]` (int64 arrays) of every key.

    Returns ``(values, back, prefix)``: the best chain cost ending at each of ``rows[-1]``,
    the predecessor tables in positions of ``rows`` (see `_chains`), and per key the best cost
    of a chain of the keys up to it ending at each of its rows (``prefix[-1] is values``).
    """
    n_keys = len(prob.poses)
    roots = prob.roots_B if prob.anchor == "A" else prob.roots_A
    sub = [(pos[r], phi[r]) for (pos, phi), r in zip(stages, rows)]
    grids: list = [None] * n_keys
    if prob.anchor == "A" and step_xy is not None and step_xy > 0:
        grids = [_GridStage.of(pos, phi, float(step_xy)) for pos, phi in sub]
    values = np.zeros(len(rows[0]))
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
                float(prob.lam))
        else:
            pa, phia = sub[i]
            pb, phib = sub[i + 1]
            pred = pa + rotate_2d(np.broadcast_to(dC, pa.shape), phia)
            best, arg = _dense_transition(values, pred, phia, pb, phib, float(prob.lam))
        back.append(arg)
        values = best
        prefix.append(values)
    return values, back, prefix


def _max_margin(prob: ChoiceProblem, stages: list, prefix: list, chains: np.ndarray,
                margins: list, grid: list, *, tie: float, step_xy: float | None):
    """The margin rule (METHOD.md 7): among the chains within `tie` of the optimum, one of the
    largest margin, then the leximin-best sorted pose margins, then the smallest grid indices
    ``(i, j, k)`` key after key.

    The largest margin ``M`` of an equally good chain is found exactly by bisection over the
    distinct pose margins: a threshold ``T`` is reachable when the DP over the poses of margin
    ``>= T`` alone still has a chain within `tie` of the unrestricted optimum (reachability
    only shrinks as ``T`` grows). The bisection starts at the best margin of the DP's own
    equally good `chains` ``(m, I)`` (reachable by them), so every DP it runs holds only the
    poses at least that deep, and only those a chain of the keys before can reach within the
    tie (`prefix`: a chain costs at least its prefix, exact pruning). At ``M`` every such chain
    has margin exactly ``M``; of all of them the one whose sorted pose margins are largest
    lexicographically (leximin, `_leximin`), then the smallest ``(i, j, k)``, is taken.
    Returns ``(indices (I,), chain margin)``.
    """
    bound = float(prefix[-1].min()) + tie
    bound += 1e-12 * max(1.0, abs(bound))  # the restricted DP rounds its sums differently
    keys = range(len(margins))
    rounded = [np.round(m, 9) for m in margins]
    lower = float(np.max(np.min([rounded[i][chains[:, i]] for i in keys], axis=0)))
    ceiling = min(float(m.max()) for m in rounded)
    cands = np.unique(np.concatenate([m[(m >= lower) & (m <= ceiling)] for m in rounded]))

    reach = [f <= bound for f in prefix]

    def run(threshold):
        rows = [np.flatnonzero((m >= threshold) & r) for m, r in zip(rounded, reach)]
        if any(len(r) == 0 for r in rows):
            return None
        v, b, pre = _dp(prob, stages, rows, step_xy)
        return (rows, v, b, pre) if v.min() <= bound else None

    lo, hi, best = 0, len(cands) - 1, None
    while lo < hi:
        mid = (lo + hi + 1) // 2
        found = run(cands[mid])
        if found is not None:
            lo, best = mid, found
        else:
            hi = mid - 1
    if best is None:
        best = run(cands[lo])
    if best is not None:
        rows, v, b, pre = best
        chosen = _leximin(prob, stages, grid, margins, rows, pre, bound)
        if chosen is not None:
            return chosen, float(min(margins[i][j] for i, j in enumerate(chosen)))
        local = _chains(np.flatnonzero(v <= bound), b)
        chains = np.stack([rows[i][local[:, i]] for i in keys], axis=1)
    else:  # only rounding can get here: keep the DP's own chains of that margin
        deep = np.min([rounded[i][chains[:, i]] for i in keys], axis=0) >= lower
        chains = chains[deep]
    cols = [g[c][chains[:, i]] for i, g in enumerate(grid) for c in range(3)]  # (i, j, k) per key
    order = np.lexsort(cols[::-1])
    chosen = chains[order[0]]
    return chosen, float(min(margins[i][j] for i, j in enumerate(chosen)))


def _leximin(prob: ChoiceProblem, stages: list, grid: list, margins: list, rows: list,
             prefix: list, bound: float) -> np.ndarray | None:
    """Of every chain within `bound` through the poses `rows` (those of the largest chain
    margin and their restricted DP's `prefix`), the leximin-best by exact pose margins, then
    the smallest ``(i, j, k)`` (`mhvcsp.choice.leximin`). None if rounding left no chain.

    `margins` (`_margins`) are exact below their key's cap and equal to it above, so only the
    poses at a key's largest value, on some equally good chain, are measured again exactly."""
    from .leximin import equally_good_graph, leximin_chain
    from .margin import margins_of

    roots = prob.roots_B if prob.anchor == "A" else prob.roots_A
    sub = [(pos[r], phi[r]) for (pos, phi), r in zip(stages, rows)]
    suffix, edges = equally_good_graph(sub, roots, prefix, bound, float(prob.lam))
    exact, cells = [], []
    for g, mg, r, s in zip(grid, margins, rows, suffix):
        m = mg[r].copy()
        again = np.flatnonzero(np.isfinite(s) & (m >= mg.max()))
        m[again] = margins_of(*g, r[again])
        exact.append(np.round(m, 9))
        cells.append(np.stack([g[0][r], g[1][r], g[2][r]], axis=1))
    found = leximin_chain(suffix, edges, exact, cells, bound)
    if found is None:
        return None
    return np.array([r[p] for r, p in zip(rows, found[0])], dtype=np.int64)


_CAPPED_WORK = 3e7   # pose x offset look-ups above which a whole distance transform is cheaper


def _margins(grid: list) -> list:
    """Per key the margins of its poses, capped where that cannot change the choice.

    A chain's margin is at most the smallest, over the keys, of each group's deepest margin, so
    margins are only ever compared below that cap: the groups are taken smallest first, each
    by a whole distance transform (`group_margins`) while the cap is unknown or large, then by
    `capped_margins` (exact below the cap, the cap above it), which for the thin groups of
    contact keys (margin 1-2 steps) is a few look-ups per pose.
    """
    from .margin import capped_margins, group_margins, offsets_within

    out: list = [None] * len(grid)
    cap = np.inf
    for i in np.argsort([len(g[0]) for g in grid], kind="stable"):
        g = grid[i]
        if np.isfinite(cap) and len(offsets_within(cap)) * len(g[0]) <= _CAPPED_WORK:
            out[i] = capped_margins(*g, cap)
        else:
            out[i] = group_margins(*g)
            cap = min(cap, float(out[i].max()))
    return out


def choose_relative(prob: ChoiceProblem, *, step_xy: float | None = None,
                    step_deg: float | None = None, tie: float = 0.0
                    ) -> tuple[np.ndarray, dict, list]:
    """Indices minimising the relative objective exactly (see the module docstring).

    `tie` (m^2, >= 0): chains whose cost is within `tie` of the optimum count as equally good.
    With the grid (`step_xy` and `step_deg`, poses on it) the margin rule picks among them
    (`_max_margin`, `mhvcsp.choice.margin`); otherwise the one nearest their centre
    (`_central`). ``0`` keeps the lowest-index optimum. Returns ``(indices, equally_good,
    family)``: ``{"tie", "optimum", "solutions", "spread_m", "spread_deg"}`` (with the grid also
    ``"margin"``, the chosen chain's margin in grid steps, and ``"margins"``, each key's pose
    margin), and per key the rows (sorted) that some equally good chain passes through.
    """
    from .margin import grid_indices, margins_of

    stages = _moving_stages(prob)
    full = [np.arange(len(p), dtype=np.int64) for p in prob.poses]
    values, back, prefix = _dp(prob, stages, full, step_xy)
    indices, info, chains = _central(values, stages, back, tie=tie, lam=float(prob.lam))
    grid = None
    if step_xy and step_deg and step_xy > 0 and step_deg > 0:
        grid = [grid_indices(p, float(step_xy), float(step_deg)) for p in prob.poses]
    if grid is not None and all(g is not None for g in grid):
        margins = _margins(grid)
        if tie > 0:
            indices, _ = _max_margin(prob, stages, prefix, chains, margins, grid, tie=tie,
                                     step_xy=step_xy)
        info["margins"] = [float(margins_of(*g, [j])[0]) for g, j in zip(grid, indices)]
        info["margin"] = min(info["margins"])
    indices = np.asarray(indices, dtype=np.int64)
    family = [np.unique(np.append(chains[:, i], j)) for i, j in enumerate(indices)]
    return indices, info, family
