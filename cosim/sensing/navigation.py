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
