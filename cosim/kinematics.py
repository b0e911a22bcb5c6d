"""Kinematic truth (the thesis's way): aircraft flying CV and coordinated-turn segments.

The horizontal velocity turns at the commanded rate (positive: right, NED yaw), integrated
exactly over each step as an arc with the rate held over the step; vertical speed is constant.
In this truth the UAV turns without banking, so its body frame is its heading frame.
"""

from __future__ import annotations

import numpy as np

from tracker.motion import turn_blocks


def fly(t, position0, velocity0, turn_rate=None):
    """Positions and velocities (K, 3) NED at times t (K,), turning at turn_rate(t) rad/s
    (a callable of the step's start time, or None for a straight line)."""
    t = np.asarray(t, float)
    p = np.empty((len(t), 3))
    v = np.empty((len(t), 3))
    p[0], v[0] = position0, velocity0
    for k in range(1, len(t)):
        w = 0.0 if turn_rate is None else float(turn_rate(t[k - 1]))
        F, G = turn_blocks(w, t[k] - t[k - 1])
        p[k] = p[k - 1] + F @ v[k - 1]
        v[k] = G @ v[k - 1]
    return p, v


def heading_of(velocity):
    return np.arctan2(velocity[..., 1], velocity[..., 0])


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


def s_turn(start_s, duration_s, rate_rad_s, direction="right"):
    """Turn-rate schedule of an S-turn: duration_s is the whole maneuver, first half to the
    ``direction`` side, second half back."""
    sign = 1.0 if direction == "right" else -1.0
    half = duration_s / 2.0

    def rate(t):
        if start_s <= t < start_s + half:
            return sign * rate_rad_s
        if start_s + half <= t < start_s + duration_s:
            return -sign * rate_rad_s
        return 0.0

    return rate
