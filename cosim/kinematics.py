"""Kinematic truth, the thesis's way: CV and coordinated-turn flight with white-acceleration
process noise.

The horizontal velocity turns at the schedule's rate (positive: right, NED yaw), integrated
exactly as arcs between the schedule's breakpoints inside each step; vertical speed is
constant. Process noise is the exact discrete equivalent of continuous white acceleration of
spectral density sigma^2 on each axis, drawn once per step. In this truth the UAV turns without
banking, so its body frame is its heading frame.
"""

from __future__ import annotations

import numpy as np

from tracker.motion import process_noise, turn_blocks

from .maneuvers import TurnSchedule


def fly(t, position0, velocity0, schedule: TurnSchedule | None = None, noise_sigma=0.0,
        rng=None):
    """Positions and velocities (K, 3) NED at the times t (K,)."""
    t = np.asarray(t, float)
    p = np.empty((len(t), 3))
    v = np.empty((len(t), 3))
    p[0], v[0] = position0, velocity0
    chol = None
    if noise_sigma > 0.0:
        if rng is None:
            raise ValueError("process noise needs a random generator")
        # One 2x2 block per axis: [position, velocity] of that axis.
        q = process_noise(t[1] - t[0], noise_sigma)[[0, 3]][:, [0, 3]] if len(t) > 1 else None
        chol = None if q is None else np.linalg.cholesky(q)
        regular = len(t) < 3 or np.allclose(np.diff(t), t[1] - t[0], rtol=1e-9, atol=0)
        if not regular:
            raise ValueError("process noise needs a regular time grid")
    for k in range(1, len(t)):
        pk, vk = p[k - 1].copy(), v[k - 1].copy()
        edges = [t[k - 1]]
        if schedule is not None:
            edges.extend(schedule.breakpoints_between(t[k - 1], t[k]))
        edges.append(t[k])
        for a, b in zip(edges[:-1], edges[1:], strict=False):
            w = 0.0 if schedule is None else float(schedule.rate(0.5 * (a + b)))
            F, G = turn_blocks(w, b - a)
            pk, vk = pk + F @ vk, G @ vk
        if chol is not None:
            w = chol @ rng.standard_normal((2, 3))  # rows: position, velocity; columns: axes
            pk, vk = pk + w[0], vk + w[1]
        p[k], v[k] = pk, vk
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
    ``uav_heading``, from DESIGN.md's geometry: the target at (range, az0, el0) in the UAV's
    heading frame, its velocity V_t * (-cos b cos a, cos b sin a, -sin b) there."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    los = np.array([np.cos(el0) * np.cos(az0), np.cos(el0) * np.sin(az0), -np.sin(el0)])
    vel = target_speed * np.array([-cb * ca, cb * sa, -sb])
    ch, sh = np.cos(uav_heading), np.sin(uav_heading)
    rot = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    return rot @ (range_m * los), rot @ vel
