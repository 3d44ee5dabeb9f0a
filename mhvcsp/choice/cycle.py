"""Which rows of a scene's keys can close a cycle of key segments (issue 18, `choice.scene`).

A key ``k`` between actors F (first) and S (second) closes a cycle when both are placed by other
keys: F's scene edits ``e_f = (phi_f, t_f)`` come from F's placing key, S's ``e_s`` from S's, and
the composition ``inv(e_f) e_s`` puts S's root at ``R(-phi_f) (q_s - t_f)`` in F's capture
coordinates with ``q_s = e_s(C_S)`` (``C_S`` S's root at ``k``), turned by ``phi_s - phi_f``.
The cycle is consistent when that pose lies within ``steps`` grid steps of a pose ``(p_x,
phi_x)`` of ``k``'s group (x, y in ``step_xy``, rotation in ``step_deg``, Euclidean), i.e. for
``delta = wrap(phi_s - phi_f - phi_x)``

``|q_s - t_f - R(phi_f) p_x| <= step_xy sqrt(steps^2 - (delta / step_deg)^2)``.

`closable` finds which candidate rows of one actor take part in some consistent triple
``(f, s, x)``:

- when the other actor is placed already (one edit), exactly: per rotation class pair the
  composed positions are looked up among the group's positions of that class within the
  radius (nearest-neighbour queries, `scipy.spatial.cKDTree`);
- when both are candidates (the joint choice of a cycle), as a superset: per rotation class
  triple ``(phi_f, phi_s, phi_x)`` with ``|delta| <= steps step_deg`` the question is how near a
  point ``z`` comes to a Minkowski sum ``X + Y`` of two point sets (for F's rows ``z = t_f``,
  ``X = q_s``, ``Y = -R(phi_f) p_x``); the sum is rasterised on cells of ``h`` by one FFT
  convolution, dilated by the radius plus the rounding, and read at every ``z`` (`_near_sum`). Every row of a
  consistent triple is kept; rows kept may miss the radius by up to twice the rounding,
  ``2 (1/sqrt 2 + sqrt 2) h``. No product of the groups is formed. The caller verifies the row
  it chooses exactly (the placed-actor case above).
"""
from __future__ import annotations

import numpy as np

from ..geometry.rigid import apply_edit, rotate_2d, wrap_deg

__all__ = ["closable"]

_SLACK = 1.0 / np.sqrt(2.0) + np.sqrt(2.0)


def _classes(phi: np.ndarray) -> tuple[np.ndarray, list]:
    """``(angles (c,), members)``: distinct rotations (degrees, to 1e-6) and their rows."""
    key = np.round(np.mod(np.asarray(phi, float), 360.0), 6) % 360.0
    angles, inv = np.unique(key, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    cut = np.searchsorted(inv[order], np.arange(len(angles) + 1))
    return angles, [order[cut[c]:cut[c + 1]] for c in range(len(angles))]


def _near_sum(z: np.ndarray, X: np.ndarray, Y: np.ndarray, r: float, h: float) -> np.ndarray:
    """(m,) bool: True wherever ``min_{x in X, y in Y} |z - x - y| <= r`` for points ``z (m,
    2)``, and possibly where it is up to ``2 _SLACK h`` more (a superset, by rasterising).

    The cells of ``X`` and of ``Y`` (rounded to ``h``) are summed by one FFT convolution, ``Y``'s
    first dilated by the disk of radius ``r + _SLACK h``: a point is kept when its own cell is
    then occupied (an occupied sum cell within that radius of it).
    """
    from scipy.ndimage import binary_dilation
    from scipy.signal import fftconvolve

    out = np.zeros(len(z), bool)
    if len(z) == 0 or len(X) == 0 or len(Y) == 0 or r < 0:
        return out
    lo, hi = X.min(0) + Y.min(0) - r, X.max(0) + Y.max(0) + r    # the sum's box, widened
    box = np.flatnonzero(np.all((z >= lo - _SLACK * h) & (z <= hi + _SLACK * h), axis=1))
    if len(box) == 0:
        return out
    rho = (r + _SLACK * h) / h
    k = int(np.floor(rho + 1e-9))
    di = np.arange(-k, k + 1)
    disk = di[:, None] ** 2 + di[None, :] ** 2 <= rho ** 2 + 1e-9
    ix, iy = np.rint(X / h).astype(np.int64), np.rint(Y / h).astype(np.int64)
    lx, ly = ix.min(0), iy.min(0) - k
    img_x = np.zeros(tuple(ix.max(0) - lx + 1), np.float32)
    img_x[tuple((ix - lx).T)] = 1.0
    img_y = np.zeros(tuple(iy.max(0) - ly + 1 + k), bool)
    img_y[tuple((iy - ly).T)] = True
    img_y = binary_dilation(img_y, structure=disk).astype(np.float32)
    occupied = fftconvolve(img_x, img_y) > 0.5
    cell = np.rint(z[box] / h).astype(np.int64) - (lx + ly)
    inside = np.all((cell >= 0) & (cell < np.array(occupied.shape)), axis=1)
    near = np.zeros(len(box), bool)
    near[inside] = occupied[cell[inside, 0], cell[inside, 1]]
    out[box] = near
    return out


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
    group : (n_k, 3) float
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
    with it; exact when the other actor has one edit, else a superset (module docstring).
    """
    if side not in ("first", "second"):
        raise ValueError(f"side must be 'first' or 'second', got {side!r}")
    edits_f, edits_s = np.asarray(edits_f, float), np.asarray(edits_s, float)
    group = np.asarray(group, float)
    h = float(cell) if cell else float(step_xy)
    q = apply_edit(edits_s, np.asarray(root_s, float)[:2])
    t_f = edits_f[:, 1:]
    ang_f, mem_f = _classes(edits_f[:, 0])
    ang_s, mem_s = _classes(edits_s[:, 0])
    ang_k, mem_k = _classes(group[:, 2])
    keep = np.zeros(len(edits_f) if side == "first" else len(edits_s), bool)
    limit = float(steps) * float(step_deg) * (1.0 + 1e-12)
    if len(edits_s if side == "first" else edits_f) == 1:
        return _given(keep, t_f, edits_f[:, 0], q, edits_s[:, 0], group, ang_k, mem_k,
                      step_xy=float(step_xy), step_deg=float(step_deg), steps=float(steps),
                      limit=limit)
    for b, fa in enumerate(ang_f):
        for c, ka in enumerate(ang_k):
            delta = wrap_deg(ang_s - fa - ka)
            rp = rotate_2d(group[mem_k[c], :2], fa)
            for g in np.flatnonzero(np.abs(delta) <= limit):
                r = float(step_xy) * np.sqrt(max(float(steps) ** 2 - (delta[g] / step_deg) ** 2, 0))
                if side == "first":
                    rows = mem_f[b]
                    todo = rows[~keep[rows]]
                    if len(todo):
                        keep[todo] = _near_sum(t_f[todo], q[mem_s[g]], -rp, r, h)
                else:
                    rows = mem_s[g]
                    todo = rows[~keep[rows]]
                    if len(todo):
                        keep[todo] = _near_sum(q[todo], t_f[mem_f[b]], rp, r, h)
    return keep


def _given(keep, t_f, phi_f, q, phi_s, group, ang_k, mem_k, *, step_xy, step_deg, steps, limit):
    """`closable` when one side has a single edit: exactly, by looking up every candidate's
    composed position ``R(-phi_f) (q_s - t_f)`` among the group's positions of each rotation
    class within the radius its rotation residual leaves."""
    from scipy.spatial import cKDTree

    trees = {}
    rel_phi = wrap_deg(phi_s - phi_f)
    n = len(keep)
    tf = np.broadcast_to(t_f, (n, 2)) if len(t_f) == 1 else t_f
    qs = np.broadcast_to(q, (n, 2)) if len(q) == 1 else q
    pf = np.broadcast_to(phi_f, (n,)) if len(phi_f) == 1 else phi_f
    rel_phi = np.broadcast_to(rel_phi, (n,)) if rel_phi.shape != (n,) else rel_phi
    pos = rotate_2d(qs - tf, -pf)
    for c, ka in enumerate(ang_k):
        delta = wrap_deg(rel_phi - ka)
        rows = np.flatnonzero((np.abs(delta) <= limit) & ~keep)
        if len(rows) == 0:
            continue
        if c not in trees:
            trees[c] = cKDTree(group[mem_k[c], :2])
        r = step_xy * np.sqrt(np.maximum(steps ** 2 - (delta[rows] / step_deg) ** 2, 0.0))
        d, _ = trees[c].query(pos[rows], k=1, distance_upper_bound=float(r.max()) * (1 + 1e-12)
                              + 1e-15)
        keep[rows] = d <= r * (1.0 + 1e-12) + 1e-15
    return keep
