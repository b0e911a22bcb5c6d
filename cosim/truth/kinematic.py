"""Kinematic truth, the thesis's way: CV and coordinated-turn flight with white-acceleration
process noise.

The horizontal velocity turns at the schedule's rate (positive: right, NED yaw), integrated
exactly as arcs between the schedule's breakpoints; vertical speed is constant. Process noise
is the exact discrete equivalent of continuous white acceleration of spectral density sigma^2
on each axis, drawn once per step. In this truth the UAV turns without
banking, so its body frame is its heading frame.
"""

from __future__ import annotations

import numpy as np

from tracker.motion import process_noise, turn_blocks

from .maneuvers import TurnSchedule


def fly(t, position0, velocity0, schedule: TurnSchedule | None = None, noise_sigma=0.0,
        rng=None):
    """Positions and velocities (K, 3) NED at the times t (K,).

    The maneuvering flight is computed in closed form, vectorised over the trajectory: the
    grid's intervals are cut at the schedule's breakpoints, the heading at each piece's start
    is the running integral of the rate, and each piece is an exact arc. The process noise is
    added on top as an independent white-acceleration (CV) random walk in the NED frame.
    """
    t = np.asarray(t, float)
    p0 = np.asarray(position0, float)
    v0 = np.asarray(velocity0, float)
    edges = t if schedule is None else np.union1d(t, schedule.breakpoints_between(t[0], t[-1]))
    h = np.diff(edges)
    w = np.zeros_like(h) if schedule is None else schedule.rate(0.5 * (edges[:-1] + edges[1:]))
    psi = np.concatenate([[0.0], np.cumsum(w * h)])  # heading change at every edge
    c, s = np.cos(psi), np.sin(psi)
    v = np.empty((len(edges), 3))
    v[:, 0] = c * v0[0] - s * v0[1]
    v[:, 1] = s * v0[0] + c * v0[1]
    v[:, 2] = v0[2]
    F, _ = turn_blocks(w, h)  # (pieces, 3, 3)
    dp = np.einsum("kij,kj->ki", F, v[:-1])
    p = p0 + np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)])
    on_grid = np.searchsorted(edges, t)
    p, v = p[on_grid], v[on_grid]
    if noise_sigma > 0.0 and len(t) > 1:
        if rng is None:
            raise ValueError("process noise needs a random generator")
        dt = t[1] - t[0]
        if not np.allclose(np.diff(t), dt, rtol=1e-9, atol=0):
            raise ValueError("process noise needs a regular time grid")
        # Exact discrete white acceleration per axis: [position, velocity] block of Q.
        chol = np.linalg.cholesky(process_noise(dt, noise_sigma)[[0, 3]][:, [0, 3]])
        draws = np.einsum("ij,kjl->kil", chol, rng.standard_normal((len(t) - 1, 2, 3)))
        vn = np.concatenate([np.zeros((1, 3)), np.cumsum(draws[:, 1], axis=0)])
        pn = np.concatenate([np.zeros((1, 3)), np.cumsum(dt * vn[:-1] + draws[:, 0], axis=0)])
        p, v = p + pn, v + vn
    return p, v


def heading_of(velocity):
    return np.arctan2(velocity[..., 1], velocity[..., 0])


def unbanked_attitude(velocity):
    """Roll 0, pitch 0, yaw along the horizontal velocity: the thesis's UAV (K, 3)."""
    att = np.zeros(velocity.shape[:-1] + (3,))
    att[..., 2] = heading_of(velocity)
    return att


def target_start(range_m, az0, el0, alpha, beta, target_speed, uav_heading=0.0):
    """Target position and velocity (NED) relative to a UAV at the origin flying at
    ``uav_heading``, from docs/design.md's geometry: the target at (range, az0, el0) in the UAV's
    heading frame, its velocity V_t * (-cos b cos a, cos b sin a, -sin b) there."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    los = np.array([np.cos(el0) * np.cos(az0), np.cos(el0) * np.sin(az0), -np.sin(el0)])
    vel = target_speed * np.array([-cb * ca, cb * sa, -sb])
    ch, sh = np.cos(uav_heading), np.sin(uav_heading)
    rot = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    return rot @ (range_m * los), rot @ vel
