"""Small encounters for the tracker's closed-loop tests, built with the kinematic truth."""

import numpy as np

from cosim.kinematics import fly, heading_of, s_turn, target_start
from tracker.msc import bearing_of, cartesian_to_msc


def encounter(duration=25.0, dt=0.1, alpha_deg=2.0, beta_deg=-2.0, az0_deg=0.0, el0_deg=0.0,
              uav_turn=True, target_turn=None):
    """Thesis scenario A-like encounter: UAV 50 m/s north, target 3 km ahead at 100 m/s.

    Returns t, own position, own velocity, own attitude (unbanked), true MSC states (K, 6).
    """
    t = np.arange(0.0, duration + dt / 2, dt)
    p0, v0 = target_start(3000.0, np.deg2rad(az0_deg), np.deg2rad(el0_deg),
                          np.deg2rad(alpha_deg), np.deg2rad(beta_deg), 100.0)
    pu, vu = fly(t, [0, 0, 0], [50.0, 0, 0], s_turn(5.0, 4.0, np.deg2rad(4.0)) if uav_turn
                 else None)
    pt, vt = fly(t, p0, v0, target_turn)
    att = np.zeros((len(t), 3))
    att[:, 2] = heading_of(vu)
    rel = np.concatenate([pt - pu, vt - vu], axis=1)
    return t, pu, vu, att, cartesian_to_msc(rel)


def level_bearings(z_true, rng=None, sigma=1e-4, n_runs=1):
    """Noisy (or exact, rng=None) level-frame bearings (N, K, 2) and R (K, 2, 2)."""
    y = np.repeat(z_true[None, :, 1:3], n_runs, axis=0).copy()
    if rng is not None:
        y += rng.normal(0.0, sigma, y.shape)
    R = np.broadcast_to(np.eye(2) * sigma**2, (z_true.shape[0], 2, 2))
    return y, R


__all__ = ["bearing_of", "encounter", "level_bearings"]
