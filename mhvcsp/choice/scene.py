"""The choice of a multi-party scene: key segments form a graph over the actors (issue 18).

Each key segment's solution group holds poses of its second actor in its first actor's capture
coordinates (FORMATS.md, "Pose convention"). The anchor stays where it was captured; every other
actor is placed through a chain of keys that connects it to the anchor:

- **The placement tree.** From the anchor, actors are reached breadth first, each actor's keys
  taken in time order: the first key that meets an actor not yet reached makes the actor it
  meets that actor's *parent*. An actor's *placing keys* are all its keys with its parent.
- **One chain per placed actor, exact.** Actor by actor in that order, the actor's keys with
  every actor placed before it (its parent's and those that close a cycle) form a chain in
  time, solved exactly by the DP of the two-actor choice (`choose_solutions`, frame-invariant
  objective, the margin rule on the grid) with the other actors' edits fixed: the anchor's are
  the identity, and a placed actor has its own (chosen) edits at its placing keys and, at its
  other keys, the edit *interpolated* in time between the placing keys around (linearly in the
  edited root and the turn; before the first or after the last the nearest one, carried
  rigidly). So every key is in the chain of the later placed of its two actors, and a key that
  closes a cycle pulls that actor's chain towards agreeing with it. When every key of the chain
  is with the parent, names it first, and the parent's edit is the same at all of them (always
  so for a child of the anchor that meets only the anchor), the chain is the two-actor problem
  itself, on the pose grid; otherwise its poses are taken into scene coordinates (off the grid:
  ties go to the most central chain). With two actors this is exactly `choose_solutions`.
- **Cycles.** A key between two actors neither of which is the other's parent closes a cycle of
  the graph (C meets A and B, and B meets A). The placement tree composes, for its time, the
  pose of the key's second actor relative to its first (each actor's edit from its placing keys,
  interpolated); the cycle is *consistent* when that pose lies within `cycle_steps` grid steps
  (x, y in `step_xy`, rotation in `step_deg`, Euclidean, rotation circular) of a pose of the
  key's group. A consistent cycle is accepted: the key takes its nearest solution, the first
  actor keeps its tree edit and the second is placed by that solution, so the pair stands
  exactly as a solution. An inconsistent one is an error (`CycleError`) naming the cycle and
  how far apart the composition and the group are, or with ``cycles="warn"`` a `CycleWarning`
  and the same snapping (the key's constraints hold, the second actor's edit jumps there).

- **Cycles in the choice.** Checked only afterwards, a cycle would fail whenever one key per pair
  leaves the earlier actor free (attack-guard's group spans metres): the cycle keys take part
  in the choice. An actor carries to a key closing a cycle the edit of one placing key when the
  key lies before all its placing keys or after all (the first or the last one; with one placing
  key always). The keys closing cycles between an actor ``u`` and an actor ``w`` with the same
  carried key of each are closed *jointly* (one row of each closing all of them). When ``w`` is
  not placed yet but its parent is, ``u``'s chain passes, at its carried key, only through the
  rows for which one row of ``w``'s carried key closes every one of those keys within
  `cycle_steps` (`mhvcsp.choice.cycle.closable_jointly`, a superset computed without forming
  the product; the chosen row verified exactly, `closes_any`, and when it fails dropped with
  the failing equally good rows nearest it and the chain solved again, within a budget,
  `_cycle_rows_fail`); ``w``'s candidates are
  the rows on an equally good chain of ``w``'s placing keys alone (`_placing_family`). When
  ``w`` is placed, ``u``'s carried key's rows are those that close every one of them with
  ``w``'s edit there (exact). The margins still see the whole groups
  (`choose_solutions(allowed=)`). Where no row closes a set of cycle keys nothing is narrowed
  and the check above raises `CycleError`. A key closing a cycle in the time between two
  placing keys of an actor (its edit there interpolated from two rows, so no row of one key
  decides it) does not narrow that actor's chain; it is only checked afterwards.

The joint choice over the tree is made actor by actor (each chain exact given its parent), not
over all chains at once: a placed parent's edits at its children's keys come from its own chain.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import MhvcspError
from ..geometry.rigid import (
    apply_edit,
    compose_edits,
    edit_from_pose,
    invert_edit,
    rotate_2d,
    wrap_deg,
    wrap_deg360,
)
from .objective import EmptyGroupError, as_poses

__all__ = ["SceneKey", "SceneChoice", "CycleError", "CycleWarning", "choose_scene"]


class CycleError(MhvcspError, ValueError):
    """Key segments that form a cycle disagree about where an actor stands."""

    exit_code = 3


class CycleWarning(UserWarning):
    """An inconsistent cycle of key segments was accepted (``cycles="warn"``)."""


@dataclass(frozen=True, eq=False)
class SceneKey:
    """One key segment of a scene, as the choice sees it.

    Attributes
    ----------
    name : str
    between : (str, str)
        Its two actors; the group holds poses of the second in the first's capture coordinates.
    group : (n, 3) float, or an object with ``.x``, ``.y``, ``.phi``
        The solution group ``(x, y, phi)``, metres and degrees.
    roots : ((3,), (3,)) float
        The MHV roots of the first and the second actor over the key, each in its own capture
        coordinates, metres.
    facings : ((2,), (2,)) float
        Their MHV facings.
    time : float
        Where the key lies in time (e.g. its first timeline frame); orders the keys and weighs
        the interpolation of a parent's edit.
    """

    name: str
    between: tuple
    group: Any
    roots: tuple
    facings: tuple
    time: float


@dataclass(frozen=True, eq=False)
class SceneChoice:
    """One solution per key segment of a scene and every actor's edit at its keys.

    Attributes
    ----------
    anchor : str
    actors : tuple of str
    indices : (I,) int64
        The chosen row of every key's group.
    poses : (I, 3) float
        The chosen poses ``(x, y, phi)`` of each key's second actor in its first's capture
        coordinates.
    edits : dict[str, dict[int, (3,) float]]
        Per actor, its rigid edit ``(phi_deg, tx, ty)`` at every key it takes part in.
    parent : dict[str, str or None]
        The placement tree (None for the anchor).
    placing : dict[str, tuple of int]
        Per placed actor, its keys with its parent (its placing keys).
    chains : dict[str, Choice]
        Per placed actor, the `Choice` of its chain (its keys with the actors placed before it:
        costs, equally good family, margins).
    on_grid : dict[str, bool]
        Per placed actor, whether its chain was solved on the pose grid.
    cycles : list of dict
        Per key closing a cycle: ``{"key", "name", "between", "cycle", "distance_steps",
        "distance_m", "distance_deg", "consistent", "row"}``.
    cost : float
        The sum of the chains' costs.
    excluded : dict[int, int]
        Per key, how many of its solutions `exclude` removed before the choice.
    family : list of (m_i,) int64
        Per key, the rows of its group on an equally good chain of the chain that chose it
        (`Choice.family`, the chosen row included; a key closing a cycle adds the row it takes),
        sorted: what a finer grid has to search around (`mhvcsp.scene.refine_scene`).
    """

    anchor: str
    actors: tuple
    indices: np.ndarray
    poses: np.ndarray
    edits: dict
    parent: dict
    placing: dict
    chains: dict
    on_grid: dict
    cycles: list = field(default_factory=list)
    cost: float = 0.0
    excluded: dict = field(default_factory=dict)
    family: list = field(default_factory=list)

    def edit(self, actor: str, key: int) -> np.ndarray:
        """(3,) float: `actor`'s edit at key `key` (an actor of that key)."""
        return self.edits[actor][key]

    def summary(self) -> dict:
        """JSON-ready: the tree, each actor's chain cost and the cycles."""
        return {
            "anchor": self.anchor,
            "cost": float(self.cost),
            "tree": {a: {"parent": self.parent[a], "keys": [int(i) for i in self.placing[a]],
                         "cost": float(self.chains[a].cost), "grid": bool(self.on_grid[a])}
                     for a in self.actors if a != self.anchor},
            "cycles": self.cycles,
            "excluded": {str(k): int(n) for k, n in self.excluded.items()},
        }


def _tree(keys: Sequence[SceneKey], actors: tuple, anchor: str) -> dict:
    """parent of every actor reached from `anchor`, breadth first, keys in time order."""
    order = sorted(range(len(keys)), key=lambda i: (keys[i].time, i))
    parent: dict = {anchor: None}
    queue = [anchor]
    while queue:
        u = queue.pop(0)
        for i in order:
            a, b = keys[i].between
            if u in (a, b):
                v = b if a == u else a
                if v not in parent:
                    parent[v] = u
                    queue.append(v)
    missing = [a for a in actors if a not in parent]
    if missing:
        raise ValueError(f"actor {missing[0]} is not connected to the anchor {anchor} by key "
                         f"segments; add a key between it and an actor that is")
    return parent


def _interpolated(placed: dict, keys: Sequence[SceneKey], actor: str, i: int) -> np.ndarray:
    """`actor`'s edit at key `i` from its chosen edits `placed` {key: edit} around it in time."""
    root = np.asarray(keys[i].roots[keys[i].between.index(actor)], dtype=float)[:2]
    t = keys[i].time
    times = sorted(placed, key=lambda j: (keys[j].time, j))
    before = [j for j in times if keys[j].time <= t]
    after = [j for j in times if keys[j].time > t]
    if not before or not after:
        return np.asarray(placed[(before or after)[-1 if before else 0]], dtype=float)
    e0, e1 = np.asarray(placed[before[-1]], float), np.asarray(placed[after[0]], float)
    w = (t - keys[before[-1]].time) / (keys[after[0]].time - keys[before[-1]].time)
    pos = (1 - w) * apply_edit(e0, root) + w * apply_edit(e1, root)
    phi = e0[0] + w * wrap_deg(e1[0] - e0[0])
    return np.r_[phi, pos - rotate_2d(root, phi)]


def _scene_poses(poses: np.ndarray, key: SceneKey, actor: str, parent_edit: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """`actor`'s edits ``(n, 3)`` and poses ``(n, 3)`` in scene coordinates for every row of
    `key`'s group, its other actor (the parent) standing by `parent_edit`."""
    first, second = key.between
    placed_root = np.asarray(key.roots[1], float)
    placement = edit_from_pose(poses[:, 0], poses[:, 1], poses[:, 2], placed_root)
    if second == actor:
        edits = compose_edits(np.broadcast_to(parent_edit, placement.shape), placement)
    else:
        edits = compose_edits(np.broadcast_to(parent_edit, placement.shape),
                              invert_edit(placement))
    root = np.asarray(key.roots[key.between.index(actor)], float)[:2]
    xy = apply_edit(edits, root)
    return edits, np.column_stack([xy, wrap_deg360(edits[:, 0])])


def choose_scene(keys: Sequence[SceneKey], actors: Sequence[str], *, anchor: str | None = None,
                 lam: float = 1.0, step_xy: float | None = None, step_deg: float | None = None,
                 tie: float | None = None, cycles: str = "error", cycle_steps: float = 1.0,
                 exclude=None, lazy: bool = True) -> SceneChoice:
    """Choose one solution per key segment of a scene (module docstring).

    Parameters
    ----------
    keys : sequence of SceneKey
        Every key segment, in script order.
    actors : sequence of str
        Every actor's name; `anchor` (default the first) stays where it was captured.
    lam, step_xy, step_deg, tie :
        As for `mhvcsp.choice.choose_solutions` (relative objective); `step_xy` and `step_deg`
        are needed when keys form a cycle.
    cycles : {"error", "warn"}
        What an inconsistent cycle does.
    cycle_steps : float
        How near (grid steps) the composed pose must come to a solution for a consistent cycle.
    exclude : callable, optional
        ``exclude(i, actor, edits, edit_of, placed) -> (n,) bool``: which solutions of key `i`
        to keep when they give `actor` (the one being placed) the scene edits `edits` ``(n,
        3)``; `edit_of(name, key)` gives an actor's edit so far and `placed` the actors placed
        before (the caller's fidelity against them, `mhvcsp.scene`). A key left without a
        solution is an `EmptyGroupError`.
    lazy : bool
        With `exclude`, test only the rows the choice reaches: solve the chain, test its chosen
        rows and its equally good family (`Choice.family`), drop the failing ones, solve again
        until every tested row passes. The optimum (cost) and the family are those of testing
        every row first (``lazy=False``); the chosen chain within the family can differ only
        by the margin rule, whose margins see the untested failing rows as solutions.
        `SceneChoice.excluded` then counts the rows tested and dropped. It saves only when the
        family is small: in a one-key chain whose poses are all exact the family is the whole
        group and every row is tested.

    Raises
    ------
    EmptyGroupError
        A key's group is empty.
    CycleError
        Keys forming a cycle disagree (with ``cycles="error"``).
    ValueError
        Unknown actors, an unconnected actor, bad options.
    """
    actors = tuple(actors)
    anchor = actors[0] if anchor is None else anchor
    if len(set(actors)) != len(actors) or len(actors) < 2:
        raise ValueError(f"a scene needs two or more actors with distinct names, got {actors}")
    if anchor not in actors:
        raise ValueError(f"the anchor {anchor!r} is not one of the actors {list(actors)}")
    if cycles not in ("error", "warn"):
        raise ValueError(f"cycles must be 'error' or 'warn', got {cycles!r}")
    keys = list(keys)
    poses = []
    for i, k in enumerate(keys):
        if len(k.between) != 2 or k.between[0] == k.between[1] or \
                any(a not in actors for a in k.between):
            raise ValueError(f"key[{i}] ({k.name}) must be between two different actors of "
                             f"{list(actors)}, got {list(k.between)}")
        try:
            poses.append(as_poses(k.group, key=i))
        except EmptyGroupError as exc:
            raise EmptyGroupError(f"key segment {k.name!r} ({k.between[0]}-{k.between[1]}): "
                                  f"{exc}") from None
    parent = _tree(keys, actors, anchor)
    order = [anchor] + [a for a in _bfs(parent, anchor) if a != anchor]
    edits: dict = {a: {} for a in actors}
    for i, k in enumerate(keys):
        if anchor in k.between:
            edits[anchor][i] = np.zeros(3)
    indices = np.full(len(keys), -1, dtype=np.int64)
    family: list = [np.zeros(0, np.int64) for _ in keys]
    placing, chains, on_grid = {}, {}, {}
    found: list = []
    excluded: dict = {}
    placed_by: dict = {anchor: {i: e for i, e in edits[anchor].items()}}
    closing = [i for i, k in enumerate(keys)
               if parent[k.between[0]] != k.between[1] and parent[k.between[1]] != k.between[0]]
    narrowed: dict = {}
    indexes: dict = {}

    def edit_of(actor: str, i: int) -> np.ndarray:
        if actor == anchor:
            return np.zeros(3)
        return _interpolated(placed_by[actor], keys, actor, i)

    families: dict = {}
    opts = {"lam": lam, "step_xy": step_xy, "step_deg": step_deg, "tie": tie}
    for v in order[1:]:
        p = parent[v]
        chain = [i for i, k in enumerate(keys) if v in k.between
                 and _other(k, v) in placed_by]
        chain.sort(key=lambda i: (keys[i].time, i))
        prob = _chain_problem(v, chain, keys, poses, parent, edit_of)
        parent_edits, grid, scene = prob["parent_edits"], prob["grid"], prob["scene"]
        alive = [np.ones(len(poses[i]), bool) for i in chain]
        tested = [np.zeros(len(poses[i]), bool) for i in chain]
        allow = [np.ones(len(poses[i]), bool) for i in chain]
        checks = []
        if step_xy and step_deg:
            checks = _narrow_to_cycles(
                v, chain, allow, scene, keys, poses, parent, placed_by, edit_of, closing,
                narrowed, indexes, families, step_xy=step_xy, step_deg=step_deg,
                cycle_steps=cycle_steps, chain_opts=opts)

        def test(n: int, cand: np.ndarray) -> bool:
            """Test rows `cand` of chain key `n` not tested yet; whether one failed."""
            i = chain[n]
            cand = cand[~tested[n][cand]]
            if len(cand) == 0:
                return False
            keep = np.asarray(exclude(i, v, scene[n][0][cand], edit_of, tuple(placed_by)),
                              bool)
            tested[n][cand] = True
            alive[n][cand[~keep]] = False
            if not keep.all():
                excluded[i] = excluded.get(i, 0) + int((~keep).sum())
            if not alive[n].any():
                raise EmptyGroupError(
                    f"key segment {keys[i].name!r} ({keys[i].between[0]}-"
                    f"{keys[i].between[1]}): every one of its {len(alive[n])} solutions puts "
                    f"{v} into an actor placed before it (fidelity against the other "
                    f"actors); relax that key or move the keys apart in time")
            return not keep.all()

        if exclude is not None and not lazy:
            for n in range(len(chain)):
                test(n, np.arange(len(alive[n])))
        while True:
            rows = [np.flatnonzero(a) for a in alive]
            c = _solve_chain(prob, chain, poses, rows, _allowed(allow, rows), **opts)
            if _cycle_rows_fail(checks, allow, rows, c, scene):
                continue
            if exclude is None or not lazy:
                break
            failed = False
            for n, r in enumerate(rows):
                reach = [int(c.indices[n])] if c.family is None else \
                    np.union1d(c.family[n], [int(c.indices[n])])
                failed |= test(n, r[np.asarray(reach, dtype=np.int64)])
            if not failed:
                break
        tree = [n for n, i in enumerate(chain) if _other(keys[i], v) == p]
        placed_by[v] = {}
        for n, i in enumerate(chain):
            j = int(c.indices[n])
            indices[i] = int(rows[n][j])
            family[i] = rows[n][np.union1d([] if c.family is None else c.family[n], [j])
                                .astype(np.int64)]
            e = scene[n][0][rows[n][j]]
            if grid and not np.any(parent_edits[n]):
                e = c.edits_B[n]   # the two-actor edit itself, bit for bit
            edits[v][i] = e
            if n in tree:
                placed_by[v][i] = e
            edits[_other(keys[i], v)][i] = parent_edits[n]
        placing[v] = tuple(chain[n] for n in tree)
        chains[v], on_grid[v] = c, bool(grid)
        for n, i in enumerate(chain):
            if n in tree:
                continue
            found.append(_close_cycle(i, keys, poses, parent, edit_of, step_xy=step_xy,
                                      step_deg=step_deg, cycles=cycles,
                                      cycle_steps=cycle_steps))
            found[-1]["narrowed"] = narrowed.get(i, {})
            k, j = keys[i], found[-1]["row"]
            indices[i] = j
            family[i] = np.union1d(family[i], [j]).astype(np.int64)
            first = k.between[0]
            edits[first][i] = edit_of(first, i)
            edits[k.between[1]][i] = compose_edits(edits[first][i], edit_from_pose(
                poses[i][j:j + 1, 0], poses[i][j:j + 1, 1], poses[i][j:j + 1, 2],
                np.asarray(k.roots[1], float))[0])
    return SceneChoice(anchor=anchor, actors=actors, indices=indices,
                       poses=np.stack([poses[i][j] for i, j in enumerate(indices)]),
                       edits=edits, parent=parent, placing=placing, chains=chains,
                       on_grid=on_grid, cycles=found, excluded=excluded, family=family,
                       cost=float(sum(c.cost for c in chains.values())))


def _chain_problem(v: str, chain: list, keys: Sequence[SceneKey], poses: list, parent: dict,
                   edit_of) -> dict:
    """What `_solve_chain` needs of `v`'s chain `chain` (its keys in time order): the other
    actors' edits there (``parent_edits``), whether it is the two-actor problem on the pose grid
    (``grid``), the roots and facings of both sides and every row's scene edit and pose
    (``scene``: per key ``(edits (n, 3), poses (n, 3))``)."""
    p = parent[v]
    parent_edits = [edit_of(_other(keys[i], v), i) for i in chain]
    grid = all(keys[i].between == (p, v) for i in chain) and \
        all(np.allclose(e, parent_edits[0], rtol=0, atol=1e-12) for e in parent_edits)

    def side(what: str, mine: bool) -> np.ndarray:
        n = 3 if what == "roots" else 2
        return np.stack([np.asarray(getattr(keys[i], what)[
            keys[i].between.index(v) if mine else 1 - keys[i].between.index(v)], float)[:n]
            for i in chain])

    return {"parent_edits": parent_edits, "grid": bool(grid),
            "roots_v": side("roots", True), "facings_v": side("facings", True),
            "roots_p": side("roots", False), "facings_p": side("facings", False),
            "scene": [_scene_poses(poses[i], keys[i], v, e)
                      for i, e in zip(chain, parent_edits)]}


def _solve_chain(prob: dict, chain: list, poses: list, rows: list, allowed, *, lam, step_xy,
                 step_deg, tie):
    """The two-actor DP over the chain's rows `rows` (relative objective, margin rule on the
    grid; off it the poses in scene coordinates, ties to the most central chain)."""
    from . import choose_solutions

    args = (prob["roots_p"], prob["roots_v"], prob["facings_p"], prob["facings_v"])
    if prob["grid"]:
        return choose_solutions([poses[i][r] for i, r in zip(chain, rows)], *args, lam=lam,
                                anchor="A", objective="relative", step_xy=step_xy,
                                step_deg=step_deg, tie=tie, allowed=allowed)
    return choose_solutions([prob["scene"][n][1][r] for n, r in enumerate(rows)], *args,
                            lam=lam, anchor="A", objective="relative",
                            tie=tie if tie is not None else
                            (float(step_xy) ** 2 if step_xy else 0.0), allowed=allowed)


def _allowed(allow: list, rows: list) -> list | None:
    """The cycle masks `allow` on the chain's live `rows` (all allowed where none is left)."""
    out = [a[r] if a[r].any() else np.ones(len(r), bool) for a, r in zip(allow, rows)]
    return None if all(o.all() for o in out) else out


CYCLE_SOLVES = 24
"""How many times a chain is solved again because its chosen row failed the exact joint cycle
check (`_cycle_rows_fail`), per set of cycle keys, before that check gives up (a
`CycleWarning`; the cycle is then only checked afterwards, `_close_cycle`)."""
CYCLE_ROWS = 1 << 14
"""How many rows of a chain's equally good family the exact joint cycle check verifies, per set
of cycle keys, before it gives up (as `CYCLE_SOLVES`)."""


def _cycle_rows_fail(checks: list, allow: list, rows: list, choice, scene: list) -> bool:
    """Verify the chosen rows of the joint cycles (`_narrow_to_cycles`'s `checks`) exactly
    (`closes_any`); drop from `allow` those that cannot close their cycles. Whether a chosen one
    was dropped (then the chain is solved again).

    Only the chosen row is verified while it closes. When it fails, the allowed rows of the
    chain's equally good family at that key (`Choice.family`) nearest it (grid steps, in scene
    coordinates) are verified with it, 64 the first time and four times as many each time
    after, so that one solve drops a whole failing neighbourhood. A check that has verified
    `CYCLE_ROWS` rows or failed `CYCLE_SOLVES` times gives up: a `CycleWarning` names its keys,
    the rows it dropped stay dropped, and the chain's choice stands unverified (the cycles are
    checked afterwards as every cycle is, `_close_cycle`)."""
    failed = False
    for check in list(checks):
        n = check["n"]
        chosen = int(rows[n][int(choice.indices[n])])
        if check["verified"][chosen] or not allow[n][chosen]:
            continue        # verified and closing, or no allowed row left (`_allowed`)
        todo = np.array([chosen], np.int64)
        if check["fails"]:
            fam = np.array([], np.int64) if choice.family is None else \
                rows[n][np.asarray(choice.family[n], np.int64)]
            fam = fam[allow[n][fam] & ~check["verified"][fam] & (fam != chosen)]
            pose = scene[n][1]
            d = np.hypot(*((pose[fam, :2] - pose[chosen, :2]) / check["step_xy"]).T) ** 2 + \
                (wrap_deg(pose[fam, 2] - pose[chosen, 2]) / check["step_deg"]) ** 2
            more = 64 * 4 ** (check["fails"] - 1)
            todo = np.r_[todo, fam[np.lexsort((fam, d))][:more]]
        ok = check["closes"](scene[n][0][todo])
        check["verified"][todo] = True
        check["rows"] += len(todo)
        allow[n][todo[~ok]] = False
        for rec in check.get("records", []):
            rec["verified"] = int(check["rows"])
        if ok[0]:
            continue
        failed = True
        check["fails"] += 1
        if not allow[n].any():    # nothing closes: `_close_cycle` says how far apart
            allow[n][:] = True
            checks.remove(check)
        elif check["fails"] >= CYCLE_SOLVES or check["rows"] >= CYCLE_ROWS:
            checks.remove(check)
            for rec in check.get("records", []):
                rec["gave_up"] = True
            warnings.warn(
                f"the joint check of the cycle keys {', '.join(check['names'])} gave up after "
                f"{check['rows']} rows verified and {check['fails']} solves (CYCLE_ROWS, "
                f"CYCLE_SOLVES of mhvcsp.choice.scene): the chain's choice is not verified to "
                f"close them jointly; they are checked afterwards", CycleWarning, stacklevel=4)
    return failed


def _placing_family(w: str, ko: int, keys: Sequence[SceneKey], poses: list, parent: dict,
                    edit_of, families: dict, opts: dict) -> np.ndarray:
    """Rows of key `ko` (a placing key of `w`, whose parent is placed) on some equally good
    chain of `w`'s placing keys alone (the chain `w` would have with its parent only: `Choice.
    family`), and `w`'s scene edits ``(m, 3)`` by them. Cached in `families`."""
    if (w, ko) not in families:
        chain = sorted((j for j, k in enumerate(keys) if set(k.between) == {w, parent[w]}),
                       key=lambda j: (keys[j].time, j))
        prob = _chain_problem(w, chain, keys, poses, parent, edit_of)
        c = _solve_chain(prob, chain, poses, [np.arange(len(poses[i])) for i in chain], None,
                         **opts)
        for n, j in enumerate(chain):
            fam = np.asarray([c.indices[n]] if c.family is None else
                             np.union1d(c.family[n], [c.indices[n]]), np.int64)
            families[(w, j)] = (fam, prob["scene"][n][0][fam])
    return families[(w, ko)]


def _narrow_to_cycles(v: str, chain: list, alive: list, scene: list, keys, poses, parent,
                      placed_by: dict, edit_of, closing: list, narrowed: dict, indexes: dict,
                      families: dict, *, step_xy, step_deg, cycle_steps, chain_opts: dict
                      ) -> list:
    """Keep, of `v`'s placing keys, only the rows that can close the cycles through `v`, all
    the keys that one row must close together at once.

    A key ``i`` closing a cycle between `v` and ``w``, where `v` carries one placing key's edit
    rigidly to ``i`` (`_carried`: ``i`` not between two of them), narrows that key's rows. The
    keys closed with the same carried key of `v` and the same edit of ``w`` (``w`` carrying one
    key's edit to all of them, or ``w`` placed and its edit the same) are closed *jointly*: one
    row of `v` and one edit of ``w`` must close every one of them. When ``w`` is placed, the
    rows kept are those whose composition with ``w``'s edit lies within `cycle_steps` grid steps
    of a solution of every key (`mhvcsp.choice.cycle.closing_rows`, exact). When not, but
    ``w``'s parent is and ``w`` carries one placing key ``ko``'s edit to them, the rows for which
    one row of ``ko`` closes them all (`mhvcsp.choice.cycle.closable_jointly`, a superset), of
    the rows of ``ko`` that lie on an equally good chain of ``w``'s placing keys alone
    (`_placing_family`; all of ``ko``'s rows when none of them can close): ``w`` is then placed
    by its own keys as it will be, and `v` where ``w`` can meet it. Where no row can close a set
    nothing is dropped (`_close_cycle` then says how far apart the keys are). `alive` (the rows
    a chain may pass through; they stay in the group for the margins) is narrowed in place;
    `narrowed[i][v]` counts it. The returned checks verify a chosen row of the joint case
    exactly (`_cycle_rows_fail`: ``closes(edits (n, 3)) -> (n,) bool``, `closes_any`).
    """
    from .cycle import GroupIndex, Link, closable_jointly, closes_any, closing_rows

    opts = {"step_xy": float(step_xy), "step_deg": float(step_deg),
            "steps": float(cycle_steps)}
    own = [j for j in chain if _other(keys[j], v) == parent[v]]
    sets: dict = {}
    for i in closing:
        k = keys[i]
        if v not in k.between:
            continue
        carried = _carried(keys, own, i)
        if carried is None:
            continue
        w = _other(k, v)
        if w in placed_by:
            ko = _carried(keys, list(placed_by[w]), i)
        else:
            ko = _carried(keys, [j for j, kk in enumerate(keys)
                                 if set(kk.between) == {w, parent[w]}], i)
            if parent[w] not in placed_by or ko is None:
                continue
        sets.setdefault((chain.index(carried), w, ("key", i) if ko is None else ko),
                        []).append(i)
    checks: list = []
    for (n_v, w, ko), members in sets.items():
        for i in members:
            if i not in indexes:
                indexes[i] = GroupIndex(poses[i])
        links = [Link(np.asarray(keys[i].roots[1], float)[:2], indexes[i],
                      keys[i].between[0] == v) for i in members]
        mine = scene[n_v][0]
        joint = w not in placed_by
        if not joint:
            ok = closing_rows(edit_of(w, members[0]), mine, links, **opts)
            other = None
        else:
            p_w = parent[w]
            _, other = _placing_family(w, ko, keys, poses, parent, edit_of, families,
                                       chain_opts)
            ok = closable_jointly(mine, other, links, cell=0.5 * float(step_xy), **opts)
            if not ok.any():
                other = _scene_poses(poses[ko], keys[ko], w, edit_of(p_w, ko))[0]
                ok = closable_jointly(mine, other, links, cell=0.5 * float(step_xy), **opts)
        if not ok.any():
            continue
        before = alive[n_v].copy()
        alive[n_v] &= ok
        if not alive[n_v].any():   # no row closes these and the ones before: not these
            alive[n_v] = before
        for i in members:
            narrowed.setdefault(i, {})[v] = {
                "key": int(chain[n_v]), "rows": int(before.sum()),
                "closing": int(alive[n_v].sum()), "joint": joint,
                "together": [keys[j].name for j in members]}
            if joint:
                narrowed[i][v].update(candidates=int(len(other)), verified=0, gave_up=False)
        if joint:
            checks.append({"n": n_v, "verified": np.zeros(len(mine), bool), "fails": 0,
                           "rows": 0, "names": [keys[j].name for j in members],
                           "step_xy": float(step_xy), "step_deg": float(step_deg),
                           "records": [narrowed[i][v] for i in members],
                           "closes": lambda e, other=other, links=links:
                           closes_any(e, other, links, **opts)})
    return checks


def _carried(keys: Sequence[SceneKey], placing: list, i: int) -> int | None:
    """The placing key (of `placing`) whose edit an actor carries rigidly to key `i`
    (`_interpolated`: the last one at or before it, or the first one after it when none is
    before), or None when `i` lies between two of them (its edit is interpolated from two rows,
    so no row of one key alone decides it) or `placing` is empty."""
    t = keys[i].time
    times = sorted(placing, key=lambda j: (keys[j].time, j))
    before = [j for j in times if keys[j].time <= t]
    after = [j for j in times if keys[j].time > t]
    if before and after or not times:
        return None
    return before[-1] if before else after[0]


def _other(key: SceneKey, actor: str) -> str:
    return key.between[1] if key.between[0] == actor else key.between[0]


def _bfs(parent: dict, anchor: str) -> list:
    """The actors of the tree in the order they were reached (parents before children)."""
    return list(parent)   # `_tree` inserts them breadth first


def _path(parent: dict, a: str, b: str) -> list:
    """The actors on the tree path from `a` to `b`."""
    up_a, x = [a], a
    while parent[x] is not None:
        x = parent[x]
        up_a.append(x)
    up_b, x = [b], b
    while x not in up_a:
        x = parent[x]
        up_b.append(x)
    return up_a[:up_a.index(x) + 1] + up_b[-2::-1]


def _close_cycle(i: int, keys: Sequence[SceneKey], poses: list, parent: dict, edit_of, *,
                 step_xy, step_deg, cycles: str, cycle_steps: float) -> dict:
    """Check key `i`, which closes a cycle, against the composition of the tree's edits."""
    k = keys[i]
    if not step_xy or not step_deg:
        raise ValueError(f"key {k.name!r} closes a cycle of key segments; checking it needs the "
                         f"grid: pass step_xy and step_deg")
    first, second = k.between
    rel = compose_edits(invert_edit(edit_of(first, i)), edit_of(second, i))
    root = np.asarray(k.roots[1], float)
    xy = apply_edit(rel, root[:2])
    phi = float(wrap_deg360(rel[0]))
    g = poses[i]
    d = np.sqrt(((g[:, 0] - xy[0]) / step_xy) ** 2 + ((g[:, 1] - xy[1]) / step_xy) ** 2
                + (wrap_deg(g[:, 2] - phi) / step_deg) ** 2)
    j = int(np.argmin(d))
    cycle = _path(parent, first, second) + [first]
    rec = {"key": i, "name": k.name, "between": list(k.between), "cycle": cycle,
           "composed": {"x": float(xy[0]), "y": float(xy[1]), "phi": phi},
           "distance_steps": float(d[j]),
           "distance_m": float(np.hypot(g[j, 0] - xy[0], g[j, 1] - xy[1])),
           "distance_deg": float(abs(wrap_deg(g[j, 2] - phi))),
           "consistent": bool(d[j] <= cycle_steps), "row": j}
    if not rec["consistent"]:
        what = (f"key segment {k.name!r} closes the cycle {'-'.join(cycle)}, and the keys "
                f"disagree: composed through {'-'.join(cycle[:-1])}, {second} stands "
                f"{rec['distance_m']:.3f} m and {rec['distance_deg']:.1f} degrees "
                f"({d[j]:.1f} grid steps) from the nearest of the {len(g)} solutions of "
                f"{k.name!r}")
        if cycles == "error":
            raise CycleError(f"{what}; check that key's ranges and constraints, or remove one "
                             f"key of the cycle")
        warnings.warn(f"{what}; {k.name!r} takes its nearest solution and {second} jumps there",
                      CycleWarning, stacklevel=3)
    return rec
