"""Rigid ground-plane edits: rotations about the vertical axis and translations in xy.

An *edit* is an array ``(..., 3)`` float ``(phi, tx, ty)``: ``phi`` in degrees, counter-clockwise
seen from above (z up), ``tx, ty`` in metres. It maps a point ``q`` (metres, z up) to
``q' = R(phi) q + (tx, ty, 0)``; z is never changed. The placement of B by a pose
``(x, y, phi)`` (internals.md, "Placing B") is the edit ``edit_from_pose(x, y, phi, root)``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "wrap_deg",
    "wrap_deg360",
    "rotation_2d",
    "rotate_2d",
    "perp",
    "heading_deg",
    "signed_angle_deg",
    "transform_4x4",
    "apply_edit",
    "apply_edit_to_facings",
    "compose_edits",
    "invert_edit",
    "edit_from_pose",
    "edit_from_frames",
    "IDENTITY",
]

IDENTITY = np.zeros(3)


def wrap_deg(angle) -> np.ndarray:
    """Angles in degrees wrapped to ``(-180, 180]``."""
    a = np.asarray(angle, dtype=float)
    w = np.mod(a, 360.0)
    return np.where(w > 180.0, w - 360.0, w)


def wrap_deg360(angle) -> np.ndarray:
    """Angles in degrees wrapped to ``[0, 360)``."""
    w = np.mod(np.asarray(angle, dtype=float), 360.0)
    return np.where(w >= 360.0, 0.0, w)  # np.mod(-1e-17, 360) rounds to 360.0


def rotation_2d(phi_deg) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` for angles ``(...)`` in degrees (counter-clockwise).

    Multiples of 90 degrees are exact (no ``6e-17`` residue), so quarter turns of the voxel
    grid are exact permutations.
    """
    phi = np.asarray(phi_deg, dtype=np.float64) % 360.0
    rad = np.radians(phi)
    c, s = np.cos(rad), np.sin(rad)
    quarter = np.isclose(phi / 90.0, np.round(phi / 90.0), rtol=0.0, atol=1e-12)
    k = np.round(phi / 90.0).astype(np.int64) % 4
    c = np.where(quarter, np.array([1.0, 0.0, -1.0, 0.0])[k], c)
    s = np.where(quarter, np.array([0.0, 1.0, 0.0, -1.0])[k], s)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def rotate_2d(vectors, phi_deg) -> np.ndarray:
    """Rotate 2-D vectors ``(..., 2)`` by ``phi_deg`` (broadcast against ``(...)``)."""
    v = np.asarray(vectors, dtype=float)
    phi = np.deg2rad(np.asarray(phi_deg, dtype=float))
    c, s = np.cos(phi), np.sin(phi)
    x, y = v[..., 0], v[..., 1]
    out = np.empty(np.broadcast_shapes(x.shape, c.shape) + (2,))
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out


def perp(vectors) -> np.ndarray:
    """The 2-D vectors ``(..., 2)`` turned by +90 degrees: ``(x, y) -> (-y, x)``."""
    v = np.asarray(vectors, dtype=float)
    return np.stack([-v[..., 1], v[..., 0]], -1)


def heading_deg(vectors) -> np.ndarray:
    """Direction angle of 2-D vectors ``(..., 2)`` in degrees, ``(-180, 180]``."""
    v = np.asarray(vectors, dtype=float)
    return wrap_deg(np.degrees(np.arctan2(v[..., 1], v[..., 0])))


def signed_angle_deg(u, v) -> np.ndarray:
    """Signed angle from 2-D vectors `u` to `v` ``(..., 2)``, degrees in ``(-180, 180]``,
    counter-clockwise positive."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    dot = u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]
    ang = np.degrees(np.arctan2(cross, dot))
    return np.where(ang <= -180.0, 180.0, ang)


def _as_edit(edit) -> np.ndarray:
    e = np.asarray(edit, dtype=float)
    if e.shape[-1:] != (3,):
        raise ValueError(
            f"a rigid edit is (..., 3) = (phi_deg, tx, ty), got shape {e.shape}; "
            "pass [phi, tx, ty] per edit"
        )
    return e


def transform_4x4(edit) -> np.ndarray:
    """Homogeneous matrices ``(..., 4, 4)`` of edits ``(..., 3)`` (acting on column vectors)."""
    e = _as_edit(edit)
    out = np.zeros(e.shape[:-1] + (4, 4))
    out[..., :2, :2] = rotation_2d(e[..., 0])
    out[..., 2, 2] = 1.0
    out[..., 3, 3] = 1.0
    out[..., 0, 3] = e[..., 1]
    out[..., 1, 3] = e[..., 2]
    return out


def apply_edit(edit, points) -> np.ndarray:
    """Points ``(..., 2)`` or ``(..., 3)`` (metres) mapped by edits ``(..., 3)``; z is kept."""
    e = _as_edit(edit)
    p = np.asarray(points, dtype=float)
    xy = rotate_2d(p[..., :2], e[..., 0]) + e[..., 1:]
    if p.shape[-1] == 2:
        return xy
    z = np.broadcast_to(p[..., 2:], xy.shape[:-1] + (p.shape[-1] - 2,))
    return np.concatenate([xy, z], -1)


def apply_edit_to_facings(edit, facings) -> np.ndarray:
    """Facing directions ``(..., 2)`` rotated by the edits' ``phi`` (translation ignored)."""
    return rotate_2d(facings, _as_edit(edit)[..., 0])


def compose_edits(outer, inner) -> np.ndarray:
    """The edit ``outer o inner`` (apply `inner` first), ``(..., 3)``."""
    o = _as_edit(outer)
    i = _as_edit(inner)
    t = rotate_2d(i[..., 1:], o[..., 0]) + o[..., 1:]
    return np.concatenate([wrap_deg(o[..., :1] + i[..., :1]), t], -1)


def invert_edit(edit) -> np.ndarray:
    """The inverse edit, ``(..., 3)``: ``q = R(-phi) (q' - t)``."""
    e = _as_edit(edit)
    t = -rotate_2d(e[..., 1:], -e[..., 0])
    return np.concatenate([wrap_deg(-e[..., :1]), t], -1)


def edit_from_pose(x, y, phi_deg, root) -> np.ndarray:
    """The edit placing a root at ``(x, y)`` after rotating by `phi_deg` about it.

    ``q' = R(phi) (q - C) + (x, y, C_z)`` is the edit ``(phi, (x, y) - R(phi) C_xy)``.
    `x`, `y`, `phi_deg` broadcast together, `root` is ``(..., 2 or 3)`` metres.
    """
    c = np.asarray(root, dtype=float)[..., :2]
    phi = np.asarray(phi_deg, dtype=float)
    xy = np.stack(np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float)), -1)
    t = xy - rotate_2d(c, phi)
    out = np.empty(t.shape[:-1] + (3,))
    out[..., 0] = phi
    out[..., 1:] = t
    return out


def edit_from_frames(roots, facings, edited_roots, edited_facings) -> np.ndarray:
    """Per-frame edits ``(n, 3)`` taking original root/facing to the edited ones.

    ``phi = angle(F') - angle(F)`` and ``t = C' - R(phi) C`` (METHOD.md section 8); roots are
    ``(n, 2 or 3)`` metres, facings ``(n, 2)`` (any non-zero length).
    """
    phi = signed_angle_deg(facings, edited_facings)
    c = np.asarray(roots, dtype=float)[..., :2]
    c2 = np.asarray(edited_roots, dtype=float)[..., :2]
    t = c2 - rotate_2d(c, phi)
    return np.concatenate([phi[..., None], t], -1)
