"""The path NLP's optimum checked without CasADi (METHOD.md section 8, `mhvcsp.paths`).

The objective of eq. 19 is written again here in NumPy, from METHOD.md section 8 and the frame of
comparison of `mhvcsp.paths` (each original difference rotated by its frame's own edit when
``covariant``), over the unknowns ``(C'_i, theta_i)`` of the interior frames with
``F'_i = (cos theta_i, sin theta_i)``: the unit-facing constraint is then built in, and the
problem is an unconstrained nonlinear least-squares problem. Two independent checks of what
IPOPT returns through `transitional_path`:

- KKT: at IPOPT's solution the central finite-difference gradient of this objective over
  ``(C'_i, theta_i)`` vanishes (on ``|F'_i| = 1`` that is the Lagrange condition
  ``grad f = sum mu_i grad |F'_i|^2``: no gradient along the constraint surface);
- the same problem solved by `scipy.optimize.least_squares` from the same start gives the same
  path and the same objective.

Nothing here calls `mhvcsp.paths`' objective, weights or solver; only `transitional_path`'s
result is read.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from mhvcsp.inputs.script import PathOptions
from mhvcsp.paths import transitional_path

# Stated tolerances. IPOPT runs with tol 1e-10; f is ~1e-2 and its gradient at the start ~1e-2.
# Measured on these cases: gradient at IPOPT's optimum <= 4e-12, paths within 3e-9, objectives
# within 3e-16 (relative); each bound leaves a margin of 40x or more.
GRAD_TOL = 1e-9          # |d f / d (C'x, C'y, theta)| at the optimum, per unknown
GRAD_STEP = 1e-6         # central-difference step, metres and radians
PATH_TOL = 1e-7          # metres (roots) and unit vectors (facings): IPOPT vs scipy
OBJECTIVE_RTOL = 1e-12   # relative agreement of the two optima's objective values


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _angle(v) -> float:
    return math.atan2(v[1], v[0])


def _segment(m: int, seed: int):
    """A walking actor over frames 0..m: roots (m+1, 3) metres, unit facings (m+1, 2)."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0.0, 0.08, m + 1))
    speed = np.abs(rng.normal(0.03, 0.015, m + 1))
    steps = np.c_[np.cos(heading), np.sin(heading)] * speed[:, None]
    roots = np.c_[np.cumsum(steps, 0), np.full(m + 1, 1.0)]
    facings = np.c_[np.cos(heading + 0.3), np.sin(heading + 0.3)]
    return roots, facings


def _edit(edit, root, facing):
    """A rigid edit ``(phi_deg, tx, ty)`` applied: ``C' = R(phi) C + t``, ``F' = R(phi) F``."""
    r = _rot(math.radians(edit[0]))
    return r @ root[:2] + np.asarray(edit[1:], float), r @ facing


class Problem:
    """eq. 19 over the interior unknowns ``z = (C'x_i, C'y_i, theta_i)``, i = 1..m-1."""

    def __init__(self, roots, facings, edit_0, edit_m, o: PathOptions):
        self.c = np.asarray(roots, float)[:, :2]
        self.f = np.asarray(facings, float)
        self.m = len(self.c) - 1
        self.o = o
        self.c0, self.f0 = _edit(edit_0, roots[0], facings[0])
        self.cm, self.fm = _edit(edit_m, roots[-1], facings[-1])
        self.wc, self.wf = [], []
        for i in range(1, self.m):
            v = 0.5 * (np.linalg.norm(self.c[i] - self.c[i - 1]) + np.linalg.norm(self.c[i + 1] - self.c[i]))
            r = 0.5 * (abs(_angle(_rot(-_angle(self.f[i - 1])) @ self.f[i]))
                       + abs(_angle(_rot(-_angle(self.f[i])) @ self.f[i + 1])))
            self.wc.append(1.0 / (1.0 + math.exp(o.alpha * (v - o.v_k))))
            self.wf.append(1.0 / (1.0 + math.exp(o.alpha * (r - o.r_k))))

    def path(self, z):
        """Edited roots (m+1, 2) and facings (m+1, 2), boundary frames included."""
        z = np.asarray(z, float).reshape(self.m - 1, 3)
        c2 = np.vstack([self.c0, z[:, :2], self.cm])
        f2 = np.vstack([self.f0, np.c_[np.cos(z[:, 2]), np.sin(z[:, 2])], self.fm])
        return c2, f2

    def residuals(self, z) -> np.ndarray:
        """r with ``f = sum r**2``: per interior frame the four weighted difference errors."""
        c2, f2 = self.path(z)
        o, out = self.o, []
        for i in range(1, self.m):
            rot = _rot(_angle(f2[i]) - _angle(self.f[i])) if o.covariant else np.eye(2)
            for x, x2, weight_v, weight in ((self.c, c2, self.wc[i - 1], 1.0),
                                            (self.f, f2, self.wf[i - 1], o.lam)):
                acc = x[i + 1] - 2 * x[i] + x[i - 1]
                acc2 = x2[i + 1] - 2 * x2[i] + x2[i - 1]
                vel = 0.5 * (x[i + 1] - x[i - 1])
                vel2 = 0.5 * (x2[i + 1] - x2[i - 1])
                out.append(math.sqrt(weight * o.delta) * (rot @ acc - acc2))
                out.append(math.sqrt(weight * (1 - o.delta) * weight_v) * (rot @ vel - vel2))
        return np.concatenate(out)

    def objective(self, z) -> float:
        return float(np.sum(self.residuals(z) ** 2))

    def unknowns(self, roots, facings) -> np.ndarray:
        """z of an edited path (interior frames)."""
        roots, facings = np.asarray(roots, float), np.asarray(facings, float)
        theta = [_angle(v) for v in facings[1:-1]]
        return np.c_[roots[1:-1, :2], theta].reshape(-1)

    def start(self) -> np.ndarray:
        """The edits of frames 0 and m interpolated linearly (phi the short way), applied."""
        phi0 = _angle(self.f0) - _angle(self.f[0])
        phim = _angle(self.fm) - _angle(self.f[-1])
        phim = phi0 + (phim - phi0 + math.pi) % (2 * math.pi) - math.pi
        t0 = self.c0 - _rot(phi0) @ self.c[0]
        tm = self.cm - _rot(phim) @ self.c[-1]
        z = []
        for i in range(1, self.m):
            s = i / self.m
            phi, t = (1 - s) * phi0 + s * phim, (1 - s) * t0 + s * tm
            z.append([*(_rot(phi) @ self.c[i] + t), _angle(self.f[i]) + phi])
        return np.asarray(z).reshape(-1)


def _gradient(fun, z, h=GRAD_STEP) -> np.ndarray:
    g = np.empty_like(z)
    for k in range(len(z)):
        e = np.zeros_like(z)
        e[k] = h
        g[k] = (fun(z + e) - fun(z - e)) / (2 * h)
    return g


CASES = [  # (m, seed, edit before, edit after, covariant, delta, lambda)
    (7, 3, (10.0, 0.10, -0.20), (-25.0, 0.40, 0.30), True, 0.5, 1.0),
    (5, 8, (0.0, 0.0, 0.0), (40.0, -0.30, 0.25), True, 0.3, 2.0),
    (9, 1, (-15.0, 0.2, 0.1), (20.0, 0.6, -0.4), False, 0.7, 0.5),
]


@pytest.mark.parametrize("m, seed, e0, em, covariant, delta, lam", CASES)
def test_ipopt_optimum_is_a_kkt_point_and_scipy_finds_the_same(m, seed, e0, em, covariant,
                                                                delta, lam):
    o = PathOptions(delta=delta, lam=lam, covariant=covariant)
    roots, facings = _segment(m, seed)
    result = transitional_path(roots, facings, edit_before=e0, edit_after=em, options=o)
    assert result.method == "ipopt" and result.success, result.status
    problem = Problem(roots, facings, e0, em, o)

    # the boundary frames are the key edits, exactly as written above
    assert np.allclose(result.roots[[0, m], :2], [problem.c0, problem.cm], atol=1e-12)
    assert np.allclose(result.facings[[0, m]], [problem.f0, problem.fm], atol=1e-12)
    assert np.allclose(np.linalg.norm(result.facings, axis=1), 1.0, atol=1e-9)

    z_ipopt = problem.unknowns(result.roots, result.facings)
    f_ipopt = problem.objective(z_ipopt)
    assert result.objective == pytest.approx(f_ipopt, rel=1e-9)
    f_start = problem.objective(problem.start())
    assert f_ipopt < f_start

    # KKT: no descent direction along |F'| = 1 (and none in the roots)
    g = _gradient(problem.objective, z_ipopt)
    g_start = _gradient(problem.objective, problem.start())
    assert np.abs(g).max() < GRAD_TOL, np.abs(g).max()
    assert np.abs(g_start).max() > 1e3 * GRAD_TOL   # the check can fail: the start is not optimal

    # the same problem, solved by scipy from the same start
    sol = least_squares(problem.residuals, problem.start(), method="lm", xtol=1e-15,
                        ftol=1e-15, gtol=1e-15, max_nfev=20000)
    assert sol.success, sol.message
    c_scipy, f_scipy = problem.path(sol.x)
    assert np.abs(c_scipy - result.roots[:, :2]).max() < PATH_TOL
    assert np.abs(f_scipy - result.facings).max() < PATH_TOL
    assert problem.objective(sol.x) == pytest.approx(f_ipopt, rel=OBJECTIVE_RTOL)
