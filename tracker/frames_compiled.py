"""Frame conversions of rows, compiled with numba: Euler angles to rotations and the
level-frame bearing and its noise (``tracker.records.level_bearings``). (The camera's own
bearings go through ``tracker.portable``: the simulated truth is the same bits on every
machine; the tracker's conversions are held to a stated tolerance across machines.)

Why compiled: a closed loop converts one frame's rows at a time (a run each), where numpy's
per-call overhead is nearly all the cost (some fifty calls a frame, 50-100 us); here a row
costs its arithmetic. A whole run's rows go through the same loops, so a row's result is the
same bits whichever way it is computed: what makes a closed loop with its guidance off fly,
see and track exactly what the open loop does. Each row alone, Z-Y-X Euler angles (roll,
pitch, yaw; body to frame, as scipy's ``Rotation.from_euler("ZYX", [yaw, pitch, roll])``).
Compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def _jit(fn):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _euler(r, p, y, M):
    """The Z-Y-X rotation of roll r, pitch p, yaw y into M (3, 3)."""
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    M[0, 0] = cy * cp
    M[0, 1] = cy * sp * sr - sy * cr
    M[0, 2] = cy * sp * cr + sy * sr
    M[1, 0] = sy * cp
    M[1, 1] = sy * sp * sr + cy * cr
    M[1, 2] = sy * sp * cr - cy * sr
    M[2, 0] = -sp
    M[2, 1] = cp * sr
    M[2, 2] = cp * cr


@_jit
def _product(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@_jit
def euler_rows(rpy):
    """Rotation matrices (R, 3, 3) of roll, pitch, yaw rows (R, 3)."""
    out = np.empty((rpy.shape[0], 3, 3))
    for i in range(rpy.shape[0]):
        _euler(rpy[i, 0], rpy[i, 1], rpy[i, 2], out[i])
    return out


@_jit
def level_rows(az, el, valid, att, to_body, sigma_az, sigma_el):
    """``tracker.records.level_through`` of rows: camera bearings az, el (R,) (used where
    ``valid``) through each row's camera-to-NED rotation (attitude att (R, 3), camera to body
    to_body (R, 3, 3)), the camera noise diag(sigma_az^2, sigma_el^2) carried by the exact
    first-order Jacobian. Returns y (R, 2) (NaN where not valid) and R (R, 2, 2)."""
    n = az.shape[0]
    y_out = np.empty((n, 2))
    r_out = np.empty((n, 2, 2))
    E = np.empty((3, 3))
    M = np.empty((3, 3))
    s_az, s_el = sigma_az * sigma_az, sigma_el * sigma_el
    for i in range(n):
        _euler(att[i, 0], att[i, 1], att[i, 2], E)
        _product(E, to_body[i], M)
        a = az[i] if valid[i] else 0.0
        e = el[i] if valid[i] else 0.0
        ca, sa, ce, se = math.cos(a), math.sin(a), math.cos(e), math.sin(e)
        u0, u1, u2 = ce * ca, ce * sa, -se
        n0 = M[0, 0] * u0 + M[0, 1] * u1 + M[0, 2] * u2
        n1 = M[1, 0] * u0 + M[1, 1] * u1 + M[1, 2] * u2
        n2 = M[2, 0] * u0 + M[2, 1] * u1 + M[2, 2] * u2
        az_n = math.atan2(n1, n0)
        el_n = math.atan2(-n2, math.hypot(n0, n1))
        can, san, cen, sen = math.cos(az_n), math.sin(az_n), math.cos(el_n), math.sin(el_n)
        # du_n per radian of camera azimuth (cos el e_az rotated) and of elevation (e_el)
        da0 = ce * (M[0, 0] * -sa + M[0, 1] * ca)
        da1 = ce * (M[1, 0] * -sa + M[1, 1] * ca)
        da2 = ce * (M[2, 0] * -sa + M[2, 1] * ca)
        ea0, ea1, ea2 = -se * ca, -se * sa, -ce
        de0 = M[0, 0] * ea0 + M[0, 1] * ea1 + M[0, 2] * ea2
        de1 = M[1, 0] * ea0 + M[1, 1] * ea1 + M[1, 2] * ea2
        de2 = M[2, 0] * ea0 + M[2, 1] * ea1 + M[2, 2] * ea2
        # the level frame's tangent vectors at the converted bearing
        f0, f1 = -san, can
        g0, g1, g2 = -sen * can, -sen * san, -cen
        j00 = (f0 * da0 + f1 * da1) / cen
        j01 = (f0 * de0 + f1 * de1) / cen
        j10 = g0 * da0 + g1 * da1 + g2 * da2
        j11 = g0 * de0 + g1 * de1 + g2 * de2
        r_out[i, 0, 0] = j00 * s_az * j00 + j01 * s_el * j01
        r_out[i, 0, 1] = j00 * s_az * j10 + j01 * s_el * j11
        r_out[i, 1, 0] = r_out[i, 0, 1]
        r_out[i, 1, 1] = j10 * s_az * j10 + j11 * s_el * j11
        if valid[i]:
            y_out[i, 0], y_out[i, 1] = az_n, el_n
        else:
            y_out[i, 0] = y_out[i, 1] = np.nan
    return y_out, r_out
