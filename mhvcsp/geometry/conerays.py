"""Which rays of a cone can reach a set of balls: the rays `mhvcsp.geometry.rays.free_depths`
casts (the others miss every triangle inside the balls, their free depth is infinite).

Kept apart from `mhvcsp.geometry.rays` so that importing it does not import numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..jit import ahead

__all__ = ["rays_reaching"]


@ahead("(float64[:, ::1], float64, float64, float64, int64[::1])", stage="occlusion")
@njit(cache=True, nogil=True)
def rays_reaching(centres, radius, near, delta, start):
    """``(n,) bool`` over the rays of `mhvcsp.geometry.rays.cone_directions` (ring ``k`` at
    polar angle ``k delta`` holds the rays ``start[k]:start[k + 1]``, ray ``j`` at azimuth
    ``(j + (k mod 2) / 2) 2 pi / m_k``): True for every ray that can meet a ball of `radius`
    (metres) about one of `centres` ``(b, 3)`` (metres from the apex, in the cone's frame
    ``(u, v, axis)``) farther than `near` metres from the apex, conservatively (a few rays
    more). A ball nearer than `near` throughout is passed over (the rays start there).

    A unit ray ``d`` meets the ball about ``c`` (``|c| > radius``) only if
    ``d . c >= q = sqrt(|c|^2 - radius^2)``; on ring ``k``, ``d . c = sin(theta_k) rho
    cos(psi - psi_c) + cos(theta_k) z`` with ``rho, psi_c`` the polar coordinates of ``c``
    across the axis, so the ring's rays within ``acos((q - z cos(theta_k)) / (sin(theta_k)
    rho))`` of ``psi_c`` (widened by 1e-6 radians and a ray each way). A ball holding the
    apex reaches every ray.
    """
    K = start.shape[0] - 2
    out = np.zeros(start[K + 1], dtype=np.bool_)
    r2 = radius * radius
    two_pi = 2.0 * np.pi
    for b in range(centres.shape[0]):
        x = centres[b, 0]
        y = centres[b, 1]
        z = centres[b, 2]
        d2 = x * x + y * y + z * z
        d = np.sqrt(d2)
        if d + radius < near:
            continue
        if d2 <= r2:
            out[:] = True
            return out
        q = np.sqrt(d2 - r2)
        sigma = np.arcsin(min(1.0, radius / d))
        rho = np.sqrt(x * x + y * y)
        theta_c = np.arctan2(rho, z)
        psi_c = np.arctan2(y, x)
        k0 = max(0, np.int64(np.floor((theta_c - sigma) / delta)) - 1)
        k1 = min(K, np.int64(np.ceil((theta_c + sigma) / delta)) + 1)
        for k in range(k0, k1 + 1):
            s = start[k]
            m = start[k + 1] - s
            th = k * delta
            den = np.sin(th) * rho
            if m == 1 or den <= 1e-12:
                for j in range(m):
                    out[s + j] = True
                continue
            c = (q - z * np.cos(th)) / den
            if c > 1.0 + 1e-9:
                continue
            w = np.pi if c <= -1.0 else np.arccos(min(1.0, c)) + 1e-6
            odd = 0.5 * (k % 2)
            j0 = np.int64(np.floor((psi_c - w) * m / two_pi - odd)) - 1
            j1 = np.int64(np.ceil((psi_c + w) * m / two_pi - odd)) + 1
            if j1 - j0 + 1 >= m:
                for j in range(m):
                    out[s + j] = True
                continue
            for j in range(j0, j1 + 1):
                out[s + j % m] = True
    return out
