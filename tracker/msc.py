"""Modified spherical coordinates (MSC): transforms to and from the Cartesian relative state.

Conventions (docs/design.md): the Cartesian relative state is ``x = [n, e, d, vn, ve, vd]``
(target minus own-ship) in a local-level North-East-Down frame; azimuth is positive to the
right (clockwise from the frame's x-axis seen from above), elevation positive *above* the
horizontal plane. The MSC state is

    z = [1/r, az, el, rdot/r, az_rate * cos(el), el_rate]

With the line-of-sight basis

    u     = [cos el cos az, cos el sin az, -sin el]    (unit line of sight)
    e_az  = [-sin az, cos az, 0]                        (du/daz / cos el)
    e_el  = [-sin el cos az, -sin el sin az, -cos el]   (du/del)

which is orthonormal, ``p = u / z1`` and ``v = (z4 u + z5 e_az + z6 e_el) / z1``. The
Jacobians (thesis appendix A, re-derived for our signs) follow from this form; every one is
checked against finite differences in the tests. All functions are vectorised over leading
axes: ``z`` of shape (..., 6) gives (..., 6) or (..., 6, 6).
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def los_basis(az, el, fn=np):
    """Unit line of sight u and the orthonormal tangent vectors e_az, e_el, each (..., 3).
    ``fn``: where sin, cos (and arctan2, hypot below) come from: numpy, or
    ``tracker.portable`` for the same bits on every machine (the simulated truth)."""
    if fn is np:  # on every filter step's hot path
        ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(el), np.sin(el)
    else:
        (sa, se), (ca, ce) = fn.sincos(np.stack(np.broadcast_arrays(az, el)))
    # Filled in place rather than np.stack-ed: this is on every filter step's hot path.
    u = np.empty(np.shape(ca) + (3,))
    e_az = np.empty_like(u)
    e_el = np.empty_like(u)
    u[..., 0], u[..., 1], u[..., 2] = ce * ca, ce * sa, -se
    e_az[..., 0], e_az[..., 1], e_az[..., 2] = -sa, ca, 0.0
    e_el[..., 0], e_el[..., 1], e_el[..., 2] = -se * ca, -se * sa, -ce
    return u, e_az, e_el


def bearing_of(vec, fn=np):
    """Azimuth and elevation of NED vectors (..., 3)."""
    vec = np.asarray(vec, dtype=float)
    az = fn.arctan2(vec[..., 1], vec[..., 0])
    el = fn.arctan2(-vec[..., 2], fn.hypot(vec[..., 0], vec[..., 1]))
    return az, el


def _d_eaz_daz(az):
    d = np.empty(np.shape(az) + (3,))
    d[..., 0], d[..., 1], d[..., 2] = -np.cos(az), -np.sin(az), 0.0
    return d


def msc_to_cartesian(z):
    """f_X: MSC state (..., 6) to the Cartesian relative state (..., 6)."""
    z = np.asarray(z, dtype=float)
    u, e_az, e_el = los_basis(z[..., 1], z[..., 2])
    r = 1.0 / z[..., 0, None]
    p = r * u
    v = r * (z[..., 3, None] * u + z[..., 4, None] * e_az + z[..., 5, None] * e_el)
    return np.concatenate([p, v], axis=-1)


def cartesian_to_msc(x, fn=np):
    """f_Z: Cartesian relative state (..., 6) to the MSC state (..., 6)."""
    x = np.asarray(x, dtype=float)
    p, v = x[..., :3], x[..., 3:]
    r = np.linalg.norm(p, axis=-1)
    az, el = bearing_of(p, fn)
    u, e_az, e_el = los_basis(az, el, fn)
    z = np.empty(x.shape)
    z[..., 0] = 1.0 / r
    z[..., 1] = az
    z[..., 2] = el
    z[..., 3] = np.sum(u * v, axis=-1) / r
    z[..., 4] = np.sum(e_az * v, axis=-1) / r
    z[..., 5] = np.sum(e_el * v, axis=-1) / r
    return z


def jacobian_msc_to_cartesian(z):
    """J_X(z) = d f_X / d z, shape (..., 6, 6)."""
    z = np.asarray(z, dtype=float)
    z1, az, el, z4, z5, z6 = (z[..., i] for i in range(6))
    u, e_az, e_el = los_basis(az, el)
    ce, se = np.cos(el)[..., None], np.sin(el)[..., None]
    r = 1.0 / z1[..., None]
    w = z4[..., None] * u + z5[..., None] * e_az + z6[..., None] * e_el
    d_eaz_daz = _d_eaz_daz(az)
    # d e_el / d az = -sin(el) e_az ; d e_el / d el = -u ; d u / d az = cos(el) e_az.
    dw_daz = z4[..., None] * ce * e_az + z5[..., None] * d_eaz_daz - z6[..., None] * se * e_az
    dw_del = z4[..., None] * e_el - z6[..., None] * u
    J = np.zeros(z.shape[:-1] + (6, 6))
    J[..., :3, 0] = -u * r**2
    J[..., :3, 1] = ce * e_az * r
    J[..., :3, 2] = e_el * r
    J[..., 3:, 0] = -w * r**2
    J[..., 3:, 1] = dw_daz * r
    J[..., 3:, 2] = dw_del * r
    J[..., 3:, 3] = u * r
    J[..., 3:, 4] = e_az * r
    J[..., 3:, 5] = e_el * r
    return J


def jacobian_cartesian_to_msc(x):
    """J_Z(x) = d f_Z / d x, shape (..., 6, 6)."""
    x = np.asarray(x, dtype=float)
    p, v = x[..., :3], x[..., 3:]
    r = np.linalg.norm(p, axis=-1)[..., None]
    az, el = bearing_of(p)
    u, e_az, e_el = los_basis(az, el)
    ce = np.cos(el)[..., None]
    te = np.tan(el)[..., None]
    vu = np.sum(v * u, axis=-1)[..., None]
    vaz = np.sum(v * e_az, axis=-1)[..., None]
    vel = np.sum(v * e_el, axis=-1)[..., None]
    d_eaz_daz = _d_eaz_daz(az)
    vd = np.sum(v * d_eaz_daz, axis=-1)[..., None]
    J = np.zeros(x.shape[:-1] + (6, 6))
    J[..., 0, :3] = -u / r**2
    J[..., 1, :3] = e_az / (r * ce)
    J[..., 2, :3] = e_el / r
    J[..., 3, :3] = (v - 2.0 * vu * u) / r**2
    J[..., 4, :3] = (vd * e_az / ce - vaz * u) / r**2
    J[..., 5, :3] = (-te * vaz * e_az - vu * e_el - vel * u) / r**2
    J[..., 3, 3:] = u / r
    J[..., 4, 3:] = e_az / r
    J[..., 5, 3:] = e_el / r
    return J
