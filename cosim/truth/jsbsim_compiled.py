"""A JSBSim flight in the origin's NED frame, compiled with numba: the body attitude of its
samples, and the closed loop's interpolation between the 120 Hz frames flown so far
(``jsbsim.ClosedLoopFlight.relative_at``).

Row by row, so a closed loop's one sample gets the bits of the whole flight's arrays, and a
frame costs its arithmetic instead of numpy's per-call overhead (tens of calls a frame).
Compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tracker.frames_compiled import _euler, _product


def _jit(fn):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _attitude(c, phi, theta, psi, lat, lon, out):
    B = np.empty((3, 3))
    L = np.empty((3, 3))
    T = np.empty((3, 3))
    m = np.empty((3, 3))
    _euler(phi, theta, psi, B)  # body to the local NED frame
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    L[0, 0], L[1, 0], L[2, 0] = -sl * co, -sl * so, cl  # local NED to ECEF
    L[0, 1], L[1, 1], L[2, 1] = -so, co, 0.0
    L[0, 2], L[1, 2], L[2, 2] = -cl * co, -cl * so, -sl
    _product(L, B, T)
    _product(c, T, m)
    out[0] = math.atan2(m[2, 1], m[2, 2])
    out[1] = -math.asin(max(-1.0, min(1.0, m[2, 0])))
    out[2] = math.atan2(m[1, 0], m[0, 0])


@_jit
def origin_attitude_rows(c, samples):
    """Roll, pitch, yaw (R, 3) in the origin's NED frame (c: ECEF to it) of sample rows
    (R, n): JSBSim's Euler angles in columns 3..5 (relative to the local NED frame at the
    body), geodetic latitude and longitude in the last two; JSBSim's Tec2b transposed, to
    rounding, without reading it through the binding."""
    n = samples.shape[0]
    out = np.empty((n, 3))
    last = samples.shape[1]
    for r in range(n):
        _attitude(c, samples[r, 3], samples[r, 4], samples[r, 5], samples[r, last - 2],
                  samples[r, last - 1], out[r])
    return out


@_jit
def _quaternion(r, p, y, q):
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    q[0] = cy * cp * cr + sy * sp * sr
    q[1] = cy * cp * sr - sy * sp * cr
    q[2] = cy * sp * cr + sy * cp * sr
    q[3] = sy * cp * cr - cy * sp * sr


@_jit
def relative_at(tq, t_nodes, poses, target_ned, a, b, frac, c, ecef0, scale, att_k, euler_k):
    """The relative position (3,) and the UAV's attitude (3,) at time tq between frames: the
    positions by the polynomial through the frames t_nodes (m,) (the UAV's ECEF poses (m, 6),
    the target's NED positions (m, 3)), the attitude by slerp of the local-level Euler angles
    of poses[a] and poses[b] at the fraction frac, turned into the origin frame by the tilt of
    the nearest sample (its origin attitude att_k and local Euler angles euler_k)."""
    m = t_nodes.shape[0]
    rel = np.zeros(3)
    for i in range(m):
        w = 1.0
        for j in range(m):
            if i != j:
                w *= (tq - t_nodes[j]) / (t_nodes[i] - t_nodes[j])
        x0 = poses[i, 0] - ecef0[0]
        x1 = poses[i, 1] - ecef0[1]
        x2 = poses[i, 2] - ecef0[2]
        for k in range(3):
            uav = (c[k, 0] * x0 + c[k, 1] * x1 + c[k, 2] * x2) * scale
            rel[k] += w * (target_ned[i, k] - uav)
    qa = np.empty(4)
    qb = np.empty(4)
    _quaternion(poses[a, 3], poses[a, 4], poses[a, 5], qa)
    _quaternion(poses[b, 3], poses[b, 4], poses[b, 5], qb)
    d = qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3]
    if d < 0.0:
        for i in range(4):
            qb[i] = -qb[i]
        d = -d
    q = np.empty(4)
    if d > 1.0 - 1e-12:
        for i in range(4):
            q[i] = qa[i] + frac * (qb[i] - qa[i])
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        for i in range(4):
            q[i] /= norm
    else:
        th = math.acos(d)
        sa, sb, s = math.sin((1 - frac) * th), math.sin(frac * th), math.sin(th)
        for i in range(4):
            q[i] = (sa * qa[i] + sb * qb[i]) / s
    w, x, y, z = q[0], q[1], q[2], q[3]
    local = np.empty((3, 3))
    local[0, 0], local[0, 1], local[0, 2] = (1 - 2 * (y * y + z * z), 2 * (x * y - w * z),
                                             2 * (x * z + w * y))
    local[1, 0], local[1, 1], local[1, 2] = (2 * (x * y + w * z), 1 - 2 * (x * x + z * z),
                                             2 * (y * z - w * x))
    local[2, 0], local[2, 1], local[2, 2] = (2 * (x * z - w * y), 2 * (y * z + w * x),
                                             1 - 2 * (x * x + y * y))
    A = np.empty((3, 3))
    K = np.empty((3, 3))
    _euler(att_k[0], att_k[1], att_k[2], A)
    _euler(euler_k[0], euler_k[1], euler_k[2], K)
    tilt = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            tilt[i, j] = A[i, 0] * K[j, 0] + A[i, 1] * K[j, 1] + A[i, 2] * K[j, 2]
    M = np.empty((3, 3))
    _product(tilt, local, M)
    att = np.empty(3)
    att[0] = math.atan2(M[2, 1], M[2, 2])
    att[1] = -math.asin(max(-1.0, min(1.0, M[2, 0])))
    att[2] = math.atan2(M[1, 0], M[0, 0])
    return rel, att

