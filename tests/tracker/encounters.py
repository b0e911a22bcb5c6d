"""Small encounters for the tracker's closed-loop tests, built with the kinematic truth."""

import numpy as np

from cosim.truth.kinematic import fly, heading_of, target_start
from cosim.truth.maneuvers import schedule
from tracker.msc import bearing_of, cartesian_to_msc

UAV_S_TURN = [{"kind": "s-turn", "start_s": 5.0, "duration_s": 4.0, "direction": "right",
               "rate_dps": 4.0}]


# The tracker settings the thesis's world states (cosim/scenario/builtin/thesis-*.toml: its
# target in view from 3 km, calm kinematic aircraft), for tests on these encounters; the
# product's defaults are for aircraft in turbulence, first seen at any range.
CALM = dict(sigma_q=3e-3, prior_range_m=(500.0, 5000.0))


def target_s_turn(rate_dps, start_s=8.0, duration_s=6.0, direction="right"):
    return [{"kind": "s-turn", "start_s": start_s, "duration_s": duration_s,
             "direction": direction, "rate_dps": rate_dps}]


def encounter(duration=25.0, dt=0.1, alpha_deg=2.0, beta_deg=-2.0, az0_deg=0.0, el0_deg=0.0,
              uav_turn=True, target_turn=()):
    """Thesis scenario A-like encounter: UAV 50 m/s north, target 3 km ahead at 100 m/s;
    the UAV flies a right 4 s S-turn at 5 s (uav_turn), the target the segments target_turn.

    Returns t, own position, own velocity, own attitude (unbanked), true MSC states (K, 6).
    """
    t = np.arange(0.0, duration + dt / 2, dt)
    p0, v0 = target_start(3000.0, np.deg2rad(az0_deg), np.deg2rad(el0_deg),
                          np.deg2rad(alpha_deg), np.deg2rad(beta_deg), 100.0)
    pu, vu = fly(t, [0, 0, 0], [50.0, 0, 0], schedule(UAV_S_TURN) if uav_turn else None)
    pt, vt = fly(t, p0, v0, schedule(list(target_turn)))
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


__all__ = ["CALM", "bearing_of", "encounter", "level_bearings"]
