"""Transitional path optimisation (METHOD.md section 8, paper eq. 19-25).

One actor, one transitional segment: frames ``0..m`` of that actor's capture, where frames ``0``
and ``m`` are the last frame of the key segment before and the first frame of the key segment
after, both already placed by the key edits (`mhvcsp.choice`). The edited roots ``C'_i`` (ground
plane; z kept) and unit facings ``F'_i`` of the interior frames ``i = 1..m-1`` minimise

``f = sum_i [delta f_a(C_i) + (1 - delta) w^C_i f_v(C_i)
+ lam (delta f_a(F_i) + (1 - delta) w^F_i f_v(F_i))]``,  subject to ``|F'_i| = 1``,

with ``f_a`` the squared difference of original and edited second differences
(``x_{i+1} - 2 x_i + x_{i-1}``) and ``f_v`` of central differences (``(x_{i+1} - x_{i-1}) / 2``),
the sums over the interior frames, whose neighbours include the fixed boundary.
``w^C_i = 1 / (1 + exp(alpha (v_i - v_k)))`` with ``v_i`` the mean of the original horizontal
speeds into and out of frame ``i`` (m/frame, eq. 24); ``w^F_i`` the same with ``r_i``, the mean
of the original facing turns into and out of frame ``i`` (radians/frame, eq. 25).

Frame of comparison. By default (``PathOptions.covariant=True``) the original differences of
frame ``i`` are compared *after rotating them with that frame's own edit*, ``R_i = R(phi_i)``,
``phi_i = angle(F'_i) - angle(F_i)``: ``f_a(C_i) = |R_i ddC_i - ddC'_i|^2`` and so on. Because
``R_i x = F'_i (F_i . x) + perp(F'_i) (perp(F_i) . x)`` for unit ``F_i``, this is still linear in
the unknowns inside every square. It makes ``f`` invariant to rigid edits: a path edited rigidly
costs exactly 0, so when both ends receive the same edit the segment carries it, and a segment
with one fixed end (before the first or after the last key segment) carrying its neighbour's edit
rigidly is *the* optimum (f = 0 is the least value of a sum of squares, and the free end leaves
nothing else to satisfy). The paper's literal world-frame comparison (``covariant=False``)
penalises any rotation of the motion, even a rigid one.

The NLP is built once per solver *capacity* (the next power of two >= m, `solver_capacity`) with
every datum a parameter (CasADi ``nlpsol``, one frame term mapped over the frames) and cached
(`path_solver`); a shorter segment pins the surplus unknowns to its end frame, which IPOPT removes,
so the solution is that of the exact-length problem. IPOPT starts from the baseline: the linear
interpolation of the two boundary edits' parameters ``(phi, tx, ty)`` applied to the original
frames (`linear_path`). A failed solve is reported in `PathResult`, never raised.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .geometry.rigid import (
    apply_edit,
    apply_edit_to_facings,
    edit_from_frames,
    perp,
    rotate_2d,
    signed_angle_deg,
    transform_4x4,
    wrap_deg,
)
from .inputs.script import PathOptions

__all__ = [
    "PathMetrics",
    "PathResult",
    "sigmoid_weight",
    "path_weights",
    "path_objective",
    "path_metrics",
    "segment_metrics",
    "frame_term",
    "build_path_solver",
    "path_solver",
    "optimise_path",
    "linear_path",
    "carry_path",
    "jump_path",
    "transitional_path",
]


@dataclass(frozen=True)
class PathMetrics:
    """RMS errors of the edited against the original path over the interior frames.

    ``acceleration_rms`` (m/frame^2) and ``velocity_rms`` (m/frame) of the roots;
    ``facing_acceleration_rms`` and ``facing_velocity_rms`` (1/frame^2, 1/frame) of the facings.
    """

    acceleration_rms: float
    velocity_rms: float
    facing_acceleration_rms: float = 0.0
    facing_velocity_rms: float = 0.0


@dataclass(frozen=True, eq=False)
class PathResult:
    """An edited transitional segment of one actor.

    Attributes
    ----------
    roots : (m+1, 3) float
        Edited roots, metres (z as captured).
    facings : (m+1, 2) float
        Edited unit facings.
    edits : (m+1, 3) float
        Per-frame rigid edit ``(phi_deg, tx, ty)``: ``phi = angle(F') - angle(F)``,
        ``t = C' - R(phi) C``.
    objective : float
        ``f`` at the result (evaluated by `path_objective`).
    status : str
        IPOPT's return status, or ``"carry"``, ``"jump"``, ``"linear"`` for the closed-form cases,
        or ``"error: ..."`` when the solver raised.
    success : bool
        Whether the solver reported success (always true for the closed-form cases).
    iterations : int
        IPOPT iterations (0 for the closed-form cases).
    method : str
        ``"ipopt"``, ``"carry"`` (one fixed end), ``"jump"`` (no interior frame) or ``"linear"``.
    metrics : PathMetrics
        Acceleration and velocity errors against the original path.
    jump_distance : float
        Metres between where frame ``m`` lands and where frame 0's edit would have put it,
        ``|(C'_m - C'_0) - R(phi_0) (C_m - C_0)|``; 0 unless ``method == "jump"``.
    jump_deg : float
        The facing jump ``wrap(phi_m - phi_0)``, degrees; 0 unless ``method == "jump"``.
    baseline_objective : float or None
        ``f`` of the linear-interpolation baseline (the warm start) for IPOPT results.
    constraint_violation : float
        ``max | |F'_i| - 1 |`` of the raw solver output before normalisation.
    solver_objective : float or None
        ``f`` as IPOPT reports it at its raw output (before the facings are normalised).
    """

    roots: np.ndarray
    facings: np.ndarray
    edits: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    method: str
    metrics: PathMetrics
    jump_distance: float = 0.0
    jump_deg: float = 0.0
    baseline_objective: float | None = None
    constraint_violation: float = 0.0
    solver_objective: float | None = None

    @property
    def m(self) -> int:
        return int(self.roots.shape[0] - 1)

    @property
    def transforms(self) -> np.ndarray:
        """(m+1, 4, 4) float: the per-frame rigid transforms as homogeneous matrices."""
        return transform_4x4(self.edits)

    def summary(self) -> dict:
        """JSON-ready summary (for ``result.json``'s ``"transitional"`` entries)."""
        out = {
            "method": self.method,
            "frames": self.m + 1,
            "objective": float(self.objective),
            "status": self.status,
            "success": bool(self.success),
            "iterations": int(self.iterations),
            "acceleration_rms": self.metrics.acceleration_rms,
            "velocity_rms": self.metrics.velocity_rms,
        }
        if self.baseline_objective is not None:
            out["baseline_objective"] = float(self.baseline_objective)
        if self.method == "jump":
            out["jump"] = {"distance": float(self.jump_distance), "degrees": float(self.jump_deg)}
        return out


def sigmoid_weight(values, *, alpha: float, threshold: float) -> np.ndarray:
    """``1 / (1 + exp(alpha (values - threshold)))``, overflow-safe (eq. 24-25)."""
    from scipy.special import expit

    return expit(-float(alpha) * (np.asarray(values, dtype=float) - float(threshold)))


def _check_frames(roots, facings, *, min_frames: int = 2):
    c = np.asarray(roots, dtype=float)
    f = np.asarray(facings, dtype=float)
    if c.ndim != 2 or c.shape[1] not in (2, 3) or c.shape[0] < min_frames:
        raise ValueError(
            f"roots must be (m+1, 2 or 3) metres with m+1 >= {min_frames} frames, got shape {c.shape}"
        )
    if f.shape != (c.shape[0], 2):
        raise ValueError(f"facings must be ({c.shape[0]}, 2) to match the roots, got shape {f.shape}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(f))):
        raise ValueError("roots or facings hold NaN or infinite values; fix the MHV roots and head track")
    norm = np.linalg.norm(f, axis=1)
    bad = np.flatnonzero(norm < 1e-12)
    if bad.size:
        raise ValueError(f"facing of frame {bad[0]} of the segment is a zero vector; give it a direction")
    if c.shape[1] == 2:
        c = np.concatenate([c, np.zeros((c.shape[0], 1))], 1)
    return c, f / norm[:, None]


def path_weights(roots, facings, *, options: PathOptions | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Velocity weights ``w^C``, ``w^F`` ``(m-1,)`` of the interior frames (eq. 24-25).

    ``v_i`` is the mean of ``|C_i - C_{i-1}|`` and ``|C_{i+1} - C_i|`` (horizontal, m/frame),
    ``r_i`` the mean of the unsigned facing turns into and out of frame ``i`` (rad/frame).
    """
    o = options or PathOptions()
    c, f = _check_frames(roots, facings)
    step = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)
    turn = np.abs(np.deg2rad(signed_angle_deg(f[:-1], f[1:])))
    v = 0.5 * (step[:-1] + step[1:])
    r = 0.5 * (turn[:-1] + turn[1:])
    return (
        sigmoid_weight(v, alpha=o.alpha, threshold=o.v_k),
        sigmoid_weight(r, alpha=o.alpha, threshold=o.r_k),
    )


def _rotate_by_frames(vectors, facings, edited_facings):
    """``R_i v_i`` with ``R_i`` taking unit ``F_i`` to ``F'_i`` (linear in ``F'_i``)."""
    along = np.sum(facings * vectors, axis=1, keepdims=True)
    across = np.sum(perp(facings) * vectors, axis=1, keepdims=True)
    return edited_facings * along + perp(edited_facings) * across


def _differences(x):
    return x[2:] - 2.0 * x[1:-1] + x[:-2], 0.5 * (x[2:] - x[:-2])


def path_objective(
    roots, facings, edited_roots, edited_facings, *, options: PathOptions | None = None
) -> float:
    """``f`` of eq. 19 for an edited segment, in plain NumPy (the reference of the NLP).

    All four arrays are ``(m+1, ...)`` over frames ``0..m``; roots ``(m+1, 2 or 3)`` metres,
    facings ``(m+1, 2)``. ``edited_facings`` are used as given (the NLP's iterate need not be unit).
    """
    o = options or PathOptions()
    c, f = _check_frames(roots, facings)
    c2 = np.asarray(edited_roots, dtype=float)[:, :2]
    f2 = np.asarray(edited_facings, dtype=float)
    if c2.shape != (c.shape[0], 2) or f2.shape != f.shape:
        raise ValueError(f"edited roots/facings must have {c.shape[0]} frames like the original ones")
    if c.shape[0] < 3:
        return 0.0
    wc, wf = path_weights(c, f, options=o)
    ac, vc = _differences(c[:, :2])
    af, vf = _differences(f)
    ac2, vc2 = _differences(c2)
    af2, vf2 = _differences(f2)
    if o.covariant:
        fi, fi2 = f[1:-1], f2[1:-1]
        ac, vc, af, vf = (_rotate_by_frames(x, fi, fi2) for x in (ac, vc, af, vf))
    sq = lambda d: np.sum(d**2, axis=1)  # noqa: E731
    total = (
        o.delta * sq(ac - ac2)
        + (1 - o.delta) * wc * sq(vc - vc2)
        + o.lam * (o.delta * sq(af - af2) + (1 - o.delta) * wf * sq(vf - vf2))
    )
    return float(np.sum(total))


def path_metrics(original, edited, *, edits=None) -> PathMetrics:
    """RMS acceleration and velocity errors of `edited` roots against `original` roots.

    `original`, `edited`: ``(m+1, 2 or 3)`` metres. With `edits` ``(m+1, 3)`` the original
    differences of frame ``i`` are first rotated by that frame's ``phi`` (the covariant
    comparison); without, they are compared as captured. Errors are over frames ``1..m-1``.
    """
    c = np.asarray(original, dtype=float)[:, :2]
    c2 = np.asarray(edited, dtype=float)[:, :2]
    if c.shape != c2.shape or c.ndim != 2:
        raise ValueError(f"original and edited roots must have the same (m+1, 2|3) shape, got {c.shape}, {c2.shape}")
    if c.shape[0] < 3:
        return PathMetrics(0.0, 0.0)
    a, v = _differences(c)
    a2, v2 = _differences(c2)
    if edits is not None:
        phi = np.asarray(edits, dtype=float)[1:-1, 0]
        a, v = rotate_2d(a, phi), rotate_2d(v, phi)
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d**2, axis=1))))  # noqa: E731
    return PathMetrics(rms(a - a2), rms(v - v2))


def segment_metrics(roots, facings, edited_roots, edited_facings, edits, options: PathOptions) -> PathMetrics:
    """Root and facing errors of an edited segment (`PathResult.metrics`)."""
    m = path_metrics(roots, edited_roots, edits=edits if options.covariant else None)
    f = np.asarray(facings, dtype=float)
    f2 = np.asarray(edited_facings, dtype=float)
    if f.shape[0] < 3:
        return m
    a, v = _differences(f)
    a2, v2 = _differences(f2)
    if options.covariant:
        phi = edits[1:-1, 0]
        a, v = rotate_2d(a, phi), rotate_2d(v, phi)
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d**2, axis=1))))  # noqa: E731
    return PathMetrics(m.acceleration_rms, m.velocity_rms, rms(a - a2), rms(v - v2))


NLPSOL_OPTIONS = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                  "no_nlp_grad": True, "calc_lam_p": False}
"""`casadi.nlpsol` options of every IPOPT solver here and in `mhvcsp.collisions`: quiet, and
without CasADi's ``nlp_grad`` (the gradient of the Lagrangian in ``x`` and ``p``, made at every
build: about half of a build's derivative generation) and the parameters' multipliers it gives
after a solve, which nothing reads; IPOPT's iterates do not use it (the same solutions to the
bit)."""


def _n_params(capacity: int) -> int:
    return 4 * (capacity + 1) + 8 + 5 * (capacity - 1)


def solver_capacity(m: int) -> int:
    """The cached solver size used for segments of length `m`: the next power of two, >= 8.

    Padding at most doubles the evaluated size (measured: +35 % solve time at m = 30 in a
    64-frame solver) and saves most builds (tens of ms each).
    """
    return max(8, 1 << (max(1, int(m)) - 1).bit_length())


def frame_term(covariant: bool) -> Any:
    """The SX function of one interior frame's term of ``f`` (eq. 19), to be mapped over frames.

    Inputs: edited ``(C'x, C'y, F'x, F'y)`` of frames ``i-1, i, i+1``, the original ones, and
    ``(w^C_i, w^F_i, mask_i, delta, lam)``.
    """
    import casadi as ca

    zp, z, zn = (ca.SX.sym(n, 4) for n in ("zp", "z", "zn"))
    op, o, on = (ca.SX.sym(n, 4) for n in ("op", "o", "on"))
    w = ca.SX.sym("w", 5)

    def turn(v):
        return ca.vertcat(-v[1], v[0])

    def rotate(v):  # R_i v with R_i taking F_i to F'_i; linear in F'_i
        if not covariant:
            return v
        return z[2:] * ca.dot(o[2:], v) + turn(z[2:]) * ca.dot(turn(o[2:]), v)

    def acc(a, b, c, part):
        return c[part] - 2 * b[part] + a[part]

    def vel(a, c, part):
        return 0.5 * (c[part] - a[part])

    root, face = slice(0, 2), slice(2, 4)
    wc, wf, mask, delta, lam = (w[k] for k in range(5))
    sq = ca.sumsqr
    term = mask * (
        delta * sq(rotate(acc(op, o, on, root)) - acc(zp, z, zn, root))
        + (1 - delta) * wc * sq(rotate(vel(op, on, root)) - vel(zp, zn, root))
        + lam * (
            delta * sq(rotate(acc(op, o, on, face)) - acc(zp, z, zn, face))
            + (1 - delta) * wf * sq(rotate(vel(op, on, face)) - vel(zp, zn, face))
        )
    )
    return ca.Function("mhvcsp_path_term", [zp, z, zn, op, o, on, w], [term])


def build_path_solver(capacity: int, *, covariant: bool = True, tol: float = 1e-10, max_iter: int = 200) -> Any:
    """A fresh CasADi IPOPT solver (``casadi.Function``) for segments of up to `capacity` frames + 1.

    Unknowns ``x`` = ``(C'x, C'y, F'x, F'y)`` of frames ``1..M-1`` (``M = capacity``), frame by
    frame; parameters ``p`` = the original ``(Cx, Cy, Fx, Fy)`` of frames ``0..M``, the edited
    ones of frames 0 and M, then ``(w^C, w^F, mask, delta, lam)`` of every interior frame;
    constraints ``|F'_i|^2 - 1 = 0``. The objective maps one SX frame term over the frames (MX),
    then expanded to SX (builds take ~40-90 ms, solves ~3-5 ms at m = 30).

    A shorter segment (``m < M``) is solved exactly by pinning the unknowns of frames ``m..M-1``
    to the end frame through equal bounds (IPOPT removes fixed variables), masking their terms
    and freeing their constraints (infinite bounds); see `optimise_path`.
    """
    import casadi as ca

    M = int(capacity)
    if M < 2:
        raise ValueError(f"a path NLP needs capacity >= 2 (at least one interior frame), got {capacity}")
    n = M - 1
    x = ca.MX.sym("x", 4 * n)
    p = ca.MX.sym("p", _n_params(M))
    original = ca.reshape(p[: 4 * (M + 1)], 4, M + 1)
    k = 4 * (M + 1)
    z0, zm = p[k : k + 4], p[k + 4 : k + 8]
    weights = ca.reshape(p[k + 8 :], 5, n)
    inner = ca.reshape(x, 4, n)
    edited = ca.horzcat(z0, inner, zm)
    term = frame_term(covariant).map(n)
    f = ca.sum2(term(
        edited[:, :-2], edited[:, 1:-1], edited[:, 2:],
        original[:, :-2], original[:, 1:-1], original[:, 2:], weights,
    ))
    g = ca.reshape(ca.sum1(inner[2:, :] ** 2) - 1, n, 1)
    opts = {
        **NLPSOL_OPTIONS,
        "ipopt.tol": float(tol),
        "ipopt.max_iter": int(max_iter),
        "expand": True,  # SX evaluation: 2-3x faster solves for ~2x the build time (measured)
        "hess_lag": _path_hessian(frame_term(covariant), n, M, _n_params(M)),
    }
    return ca.nlpsol(f"mhvcsp_path_{M}", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts)


def _path_hessian(term, n: int, M: int, n_params: int):
    """IPOPT's ``hess_lag`` of the path NLP of `build_path_solver` (`n` = M - 1 interior frames):
    the objective is quadratic in the unknowns, so its Hessian is each frame term's 12 x 12
    Hessian (constant in the unknowns, a function of the originals and weights in ``p``) mapped
    over the frames and added into the banded upper triangle; the unit rows add ``2 lam_g`` on
    the facings. Built in a fraction of the time of CasADi's symbolic Hessian of the whole
    Lagrangian (measured: 30 ms against ~90 ms at M = 64), the same values to round-off."""
    import casadi as ca

    x, p = ca.SX.sym("x", 4 * n), ca.SX.sym("p", n_params)
    zs = ca.SX.sym("zs", 12)
    os_ = ca.SX.sym("os", 12)
    w = ca.SX.sym("w", 5)
    t = term(zs[0:4], zs[4:8], zs[8:12], os_[0:4], os_[4:8], os_[8:12], w)
    hs = ca.hessian(t, zs)[0]
    pattern = np.zeros((12, 12), bool)
    pattern[tuple(np.asarray(v) for v in hs.sparsity().get_triplet())] = True
    ht = ca.Function("ht", [os_, w], [ca.densify(hs)])
    original = ca.reshape(p[: 4 * (M + 1)], 4, M + 1)
    weights = ca.reshape(p[4 * (M + 1) + 8:], 5, n)
    stacked = ca.vertcat(original[:, :-2], original[:, 1:-1], original[:, 2:])   # 12 x n
    blocks = ht.map(n)(stacked, weights)   # 12 x 12n, frame i's block in columns 12i..12i+11
    # entry (r, c) of frame i's block is d2/dv_r dv_c with v = edited columns i, i+1, i+2:
    # unknown index 4 (i - 1) + r when 0 <= i - 1 + r // 4 <= n - 1
    i = np.arange(n)[:, None, None]
    r = np.arange(12)[None, :, None]
    c = np.arange(12)[None, None, :]
    vr, vc = 4 * (i - 1) + r, 4 * (i - 1) + c
    ok = ((vr >= 0) & (vr < 4 * n) & (vc >= 0) & (vc < 4 * n) & (vr <= vc) & pattern[None])
    ok = np.broadcast_to(ok, (n, 12, 12))
    src = (12 * i + c) * 12 + r          # column-major position in blocks (12 x 12n)
    src = np.broadcast_to(src, ok.shape)[ok]
    dst_r, dst_c = np.broadcast_to(vr, ok.shape)[ok], np.broadcast_to(vc, ok.shape)[ok]
    # unit rows |F'_k|^2 - 1: 2 at (4k + 2, 4k + 2) and (4k + 3, 4k + 3)
    k = np.arange(n)
    ur = np.r_[4 * k + 2, 4 * k + 3]
    key_f, key_u = dst_c * (4 * n) + dst_r, ur * (4 * n) + ur
    at, where = np.unique(np.r_[key_f, key_u], return_inverse=True)
    nf = len(key_f)
    total = 144 * n + n                     # inputs: vec(blocks), lam_g (n)
    col = np.r_[src, 144 * n + np.r_[k, k]]
    val = np.r_[np.ones(nf), np.full(2 * n, 2.0)]
    cell, summed = np.unique(col * len(at) + where[:len(col)], return_inverse=True)
    value = np.bincount(summed, weights=val, minlength=len(cell))
    m = ca.DM(ca.Sparsity.triplet(len(at), total, (cell % len(at)).tolist(),
                                  (cell // len(at)).tolist()), value)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", n)
    nz = ca.mtimes(m, ca.vertcat(lam_f * ca.vec(blocks), lam_g))
    sp = ca.Sparsity.triplet(4 * n, 4 * n, (at % (4 * n)).tolist(), (at // (4 * n)).tolist())
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.SX(sp, nz)])


def path_solver(capacity: int, *, covariant: bool = True, tol: float = 1e-10, max_iter: int = 200) -> Any:
    """The cached `build_path_solver` for one capacity and option set (built once per process)."""
    return _cached_solver(int(capacity), bool(covariant), float(tol), int(max_iter))


@lru_cache(maxsize=64)
def _cached_solver(capacity: int, covariant: bool, tol: float, max_iter: int) -> Any:
    return build_path_solver(capacity, covariant=covariant, tol=tol, max_iter=max_iter)


def _blend(edit_0, edit_m, n_frames: int) -> np.ndarray:
    """Edits ``(n_frames, 3)`` linear in ``(phi, tx, ty)`` from `edit_0` to `edit_m` (short way)."""
    e0 = np.asarray(edit_0, dtype=float)
    em = np.asarray(edit_m, dtype=float)
    s = np.linspace(0.0, 1.0, n_frames)[:, None]
    dphi = float(wrap_deg(em[0] - e0[0]))
    end = np.array([e0[0] + dphi, em[1], em[2]])
    return (1 - s) * e0 + s * end


def _result_from_edits(c, f, edits, options, *, status, method, **extra) -> PathResult:
    roots = apply_edit(edits, c)
    facings = apply_edit_to_facings(edits, f)
    return PathResult(
        roots=roots,
        facings=facings,
        edits=edits,
        objective=path_objective(c, f, roots, facings, options=options),
        status=status,
        success=True,
        iterations=0,
        method=method,
        metrics=segment_metrics(c, f, roots, facings, edits, options),
        **extra,
    )


def _check_edit(edit, name):
    e = np.asarray(edit, dtype=float).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise ValueError(f"{name} must be a finite rigid edit (phi_deg, tx, ty), got {edit!r}")
    return e


def linear_path(roots, facings, *, edit_0, edit_m, options: PathOptions | None = None) -> PathResult:
    """The baseline: edit parameters ``(phi, tx, ty)`` interpolated linearly over frames 0..m.

    `edit_0`, `edit_m` are the rigid edits ``(phi_deg, tx, ty)`` of the key segments before and
    after; the per-frame edit is applied to the original roots and facings.
    """
    o = options or PathOptions()
    c, f = _check_frames(roots, facings)
    edits = _blend(_check_edit(edit_0, "edit_0"), _check_edit(edit_m, "edit_m"), c.shape[0])
    return _result_from_edits(c, f, edits, o, status="linear", method="linear")


def carry_path(roots, facings, *, edit, options: PathOptions | None = None) -> PathResult:
    """A segment with one fixed end: every frame gets the neighbouring key segment's `edit`.

    With the covariant objective this is the optimum, f = 0 (see the module docstring).
    """
    o = options or PathOptions()
    c, f = _check_frames(roots, facings, min_frames=1)
    edits = np.repeat(_check_edit(edit, "edit")[None], c.shape[0], axis=0)
    return _result_from_edits(c, f, edits, o, status="carry", method="carry")


def jump_path(roots, facings, *, edit_0, edit_m, options: PathOptions | None = None) -> PathResult:
    """An empty transitional segment (``m = 1``): both frames fixed, the jump between them reported."""
    o = options or PathOptions()
    c, f = _check_frames(roots, facings)
    if c.shape[0] != 2:
        raise ValueError(f"jump_path is for m = 1 (two frames), got {c.shape[0]} frames; use optimise_path")
    e0, em = _check_edit(edit_0, "edit_0"), _check_edit(edit_m, "edit_m")
    edits = np.stack([e0, em])
    moved = apply_edit(edits, c)
    expected = rotate_2d(c[1, :2] - c[0, :2], e0[0])
    distance = float(np.linalg.norm((moved[1, :2] - moved[0, :2]) - expected))
    return _result_from_edits(
        c, f, edits, o, status="jump", method="jump",
        jump_distance=distance, jump_deg=float(wrap_deg(em[0] - e0[0])),
    )


def optimise_path(
    roots,
    facings,
    *,
    root_0,
    facing_0,
    root_m,
    facing_m,
    options: PathOptions | None = None,
    solver: Any = None,
) -> PathResult:
    """Solve the path NLP of one transitional segment with both ends fixed.

    Parameters
    ----------
    roots : (m+1, 2 or 3) float
        Original roots of frames 0..m, metres, in the actor's capture coordinates.
    facings : (m+1, 2) float
        Original facings (normalised here).
    root_0, facing_0, root_m, facing_m : (2 or 3,), (2,) float
        Edited root and facing of frames 0 and m (the key edits applied to them); z is ignored.
    options : PathOptions
    solver : casadi.Function, optional
        A solver from `build_path_solver` for this ``m``; by default the cached `path_solver`.

    Returns
    -------
    PathResult
        Boundary frames equal the given ones exactly. A failed solve is reported through
        ``status``/``success`` (the last iterate is returned), never raised.
    """
    o = options or PathOptions()
    c, f = _check_frames(roots, facings)
    m = c.shape[0] - 1
    ends = []
    for name, value, size in (("root_0", root_0, 2), ("facing_0", facing_0, 2), ("root_m", root_m, 2), ("facing_m", facing_m, 2)):
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape[0] < size or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be a finite 2-D (or 3-D) vector, got {value!r}")
        ends.append(v[:2].copy())
    c0, f0, cm, fm = ends
    for name, v in (("facing_0", f0), ("facing_m", fm)):
        if np.linalg.norm(v) < 1e-12:
            raise ValueError(f"{name} is a zero vector; give the boundary frame a facing direction")
    f0, fm = f0 / np.linalg.norm(f0), fm / np.linalg.norm(fm)
    boundary = edit_from_frames(c[[0, m]], f[[0, m]], np.stack([c0, cm]), np.stack([f0, fm]))
    if m == 1:
        return jump_path(c, f, edit_0=boundary[0], edit_m=boundary[1], options=o)
    warm = _blend(boundary[0], boundary[1], m + 1)
    warm_roots = apply_edit(warm, c)[:, :2]
    warm_facings = apply_edit_to_facings(warm, f)
    baseline = path_objective(c, f, warm_roots, warm_facings, options=o)
    wc, wf = path_weights(c, f, options=o)
    if solver is None:
        capacity = solver_capacity(m)
        solver = path_solver(capacity, covariant=o.covariant, tol=o.tol, max_iter=o.max_iter)
    else:
        capacity = int(solver.size1_in("x0") // 4 + 1)
        if capacity < m:
            raise ValueError(f"the given solver holds segments up to m = {capacity}, this one has m = {m}")
    n, pad = m - 1, capacity - m
    inf = np.inf
    end = np.r_[cm, fm]
    original = np.concatenate([np.c_[c[:, :2], f], np.repeat(np.r_[c[m, :2], f[m]][None], pad, 0)])
    weights = np.zeros((capacity - 1, 5))
    weights[:n, 0], weights[:n, 1], weights[:n, 2] = wc, wf, 1.0
    weights[:, 3], weights[:, 4] = o.delta, o.lam
    p = np.concatenate([original.reshape(-1), c0, f0, end, weights.reshape(-1)])
    # frames m..M-1 of the capacity-M problem are pinned to the end frame
    pinned = np.repeat(end[None], pad, 0)
    x0 = np.concatenate([np.c_[warm_roots[1:-1], warm_facings[1:-1]], pinned]).reshape(-1)
    free = np.full((n, 4), inf)
    lbx = np.concatenate([-free, pinned]).reshape(-1)
    ubx = np.concatenate([free, pinned]).reshape(-1)
    lbg = np.concatenate([np.zeros(n), np.full(pad, -inf)])
    ubg = np.concatenate([np.zeros(n), np.full(pad, inf)])
    try:
        sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        xs = np.asarray(sol["x"], dtype=float).reshape(-1)
        solver_f = float(sol["f"])
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False))
        iterations = int(stats.get("iter_count", 0))
    except RuntimeError as exc:  # CasADi raises on evaluation errors; report, never hide
        xs, status, success, iterations = x0, f"error: {exc}".splitlines()[0], False, 0
        solver_f = None
    if not np.all(np.isfinite(xs)):
        xs, status, success = x0, f"{status} (non-finite iterate, warm start returned)", False
    frames = xs[: 4 * n].reshape(n, 4)
    ci, fi = frames[:, :2], frames[:, 2:]
    norms = np.linalg.norm(fi, axis=1)
    violation = float(np.max(np.abs(norms - 1.0)))
    fi = fi / np.where(norms > 1e-12, norms, 1.0)[:, None]
    roots_xy = np.concatenate([c0[None], ci, cm[None]])
    edited_facings = np.concatenate([f0[None], fi, fm[None]])
    edited_roots = np.concatenate([roots_xy, c[:, 2:]], 1)
    edits = edit_from_frames(c, f, edited_roots, edited_facings)
    return PathResult(
        roots=edited_roots,
        facings=edited_facings,
        edits=edits,
        objective=path_objective(c, f, edited_roots, edited_facings, options=o),
        status=status,
        success=success,
        iterations=iterations,
        method="ipopt",
        metrics=segment_metrics(c, f, edited_roots, edited_facings, edits, o),
        baseline_objective=baseline,
        constraint_violation=violation,
        solver_objective=solver_f,
    )


def transitional_path(
    roots,
    facings,
    *,
    edit_before=None,
    edit_after=None,
    options: PathOptions | None = None,
) -> PathResult:
    """Edit one transitional segment of one actor from the key edits around it.

    `roots` ``(m+1, 2|3)`` and `facings` ``(m+1, 2)`` are the original frames ``0..m``;
    `edit_before` / `edit_after` ``(phi_deg, tx, ty)`` are the rigid edits of the key segment
    that ends at frame 0 and of the one that starts at frame m. ``None`` marks a free end (before
    the first or after the last key segment): the other edit is carried rigidly. With both given,
    ``m = 1`` reports the jump and ``m >= 2`` solves the NLP.
    """
    o = options or PathOptions()
    if edit_before is None and edit_after is None:
        raise ValueError("a transitional segment needs the edit of at least one neighbouring key segment")
    if edit_before is None or edit_after is None:
        return carry_path(roots, facings, edit=edit_after if edit_before is None else edit_before, options=o)
    c, f = _check_frames(roots, facings)
    e0, em = _check_edit(edit_before, "edit_before"), _check_edit(edit_after, "edit_after")
    if c.shape[0] == 2:
        return jump_path(c, f, edit_0=e0, edit_m=em, options=o)
    m = c.shape[0] - 1
    return optimise_path(
        c, f,
        root_0=apply_edit(e0, c[0]), facing_0=apply_edit_to_facings(e0, f[0]),
        root_m=apply_edit(em, c[m]), facing_m=apply_edit_to_facings(em, f[m]),
        options=o,
    )
