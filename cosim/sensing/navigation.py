"""Own-ship navigation errors: what the tracker is told about the UAV's attitude."""

from __future__ import annotations

import numpy as np


def navigation_attitude(uav, attitude, rng):
    """The attitude the tracker receives: the true one plus a constant bias and white noise
    (mrad, per axis); a real attitude error goes straight into the level-frame bearings."""
    bias = 1e-3 * np.array([uav["nav_roll_bias_mrad"], uav["nav_pitch_bias_mrad"],
                            uav["nav_yaw_bias_mrad"]])
    sigma = 1e-3 * uav["nav_attitude_noise_mrad"]
    noise = rng.normal(0.0, sigma, attitude.shape) if sigma > 0 else 0.0
    return attitude + bias + noise


def navigation_position_velocity(uav, position, velocity, rng_position, rng_velocity):
    """The position and velocity (K, 3) the tracker receives, and this run's position bias (3,)
    (None when off): the truth plus a per-run bias (``nav_position_bias_sigma_m`` per axis)
    and white noise (``nav_position_sigma_m``, ``nav_velocity_sigma_mps`` per axis and sample).

    The tracker takes the own-ship's displacement over a step as a known input, so white
    position noise of sigma puts sigma * sqrt(2) of displacement error into every step (14 m/s
    of apparent velocity at 10 Hz for 1 m); the errors telescope, so the relative position the
    filter carries is off by the noise of the current sample only, but its bearings are not
    explained by it (a 1 m error is 1 mrad at 1 km). A GNSS/INS's position error is smooth
    (a bias that drifts over minutes): model it with the bias, and keep the white part small.
    """
    pos, vel = np.asarray(position, float), np.asarray(velocity, float)
    # Standard draws made whatever the sigmas, so each draw's place in its stream is fixed
    unit_bias = rng_position.standard_normal(3)
    unit_position = rng_position.standard_normal(pos.shape)
    unit_velocity = rng_velocity.standard_normal(vel.shape)
    bias = None
    if uav["nav_position_bias_sigma_m"] > 0:
        bias = uav["nav_position_bias_sigma_m"] * unit_bias
        pos = pos + bias
    if uav["nav_position_sigma_m"] > 0:
        pos = pos + uav["nav_position_sigma_m"] * unit_position
    if uav["nav_velocity_sigma_mps"] > 0:
        vel = vel + uav["nav_velocity_sigma_mps"] * unit_velocity
    return pos, vel, bias
