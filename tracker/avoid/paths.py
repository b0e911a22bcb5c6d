"""The own-ship's predicted paths: how far a maneuver takes it off the straight line it flies
now, horizontally (a turn at a rate to a new heading, then straight on) and vertically (a climb
or descent at a vertical speed to a target altitude, captured as our autopilot captures it).

Both are offsets D(t) from the straight line at the current velocity: the relative position of
a sample of the track is then p(t) = r u(t) - D(t) (``tracker.avoid.bands``).
"""

from __future__ import annotations

import math

import numpy as np

G = 9.80665  # m/s^2


def wrap_pi(a):
    return (np.asarray(a, float) + np.pi) % (2.0 * np.pi) - np.pi


def airframe_turn_rate(speed_mps, bank_limit_rad):
    """The turn rate (rad/s) of a level coordinated turn at the bank limit: g tan(phi) / V."""
    return G * math.tan(bank_limit_rad) / np.maximum(np.asarray(speed_mps, float), 1.0)


def own_offsets(speed, heading, changes_rad, turn_rate_rad_s, t):
    """D(t): the own-ship's horizontal displacement (N, J, G, 2), NED north-east, from where
    its straight line at ``speed`` (N,) and ``heading`` (N,) would put it, when it turns
    through each change (J,) or each run's own (N, J) at ``turn_rate_rad_s`` (a number, or
    per run and change, broadcast to (N, J)) and then flies straight; t (G,) >= 0."""
    speed = np.asarray(speed, float)[:, None, None]
    dpsi = np.asarray(changes_rad, float)
    dpsi = (dpsi[None, :] if dpsi.ndim == 1 else dpsi)[:, :, None]
    t = np.asarray(t, float)[None, None, :]
    w = np.asarray(turn_rate_rad_s, float)
    w = (w if w.ndim == 0 else np.broadcast_to(w, dpsi.shape[:2])[:, :, None])
    t_end = np.abs(dpsi) / w
    tau = np.minimum(t, t_end)  # time spent turning
    side = np.sign(dpsi)
    # In the heading frame: the arc, then the straight leg on the new heading.
    x = speed * (np.sin(w * tau) / w + np.cos(dpsi) * (t - tau)) - speed * t
    y = side * speed * ((1.0 - np.cos(w * tau)) / w) + speed * np.sin(dpsi) * (t - tau)
    ch, sh = np.cos(heading)[:, None, None], np.sin(heading)[:, None, None]
    return np.stack([ch * x - sh * y, sh * x + ch * y], axis=-1)


def vertical_offsets(altitude, climb_rate, target, speed_limit, gain, t):
    """Dz(t) (N, J, G): the own-ship's height above its straight line (the current
    ``climb_rate`` (N,) m/s, up) when it flies to the altitude ``target`` (N, J) (m, the same
    datum as ``altitude`` (N,); NaN: no vertical maneuver, Dz = 0) under the altitude law of
    our autopilot's vertical-speed mode: climb rate = clip(gain (target - h), -limit, limit)
    (``speed_limit`` m/s, ``gain`` 1/s), taken as flown at once. At the law's limit the climb
    is linear; within ``limit / gain`` of the target the error decays as exp(-gain t)."""
    h0 = np.asarray(altitude, float)[:, None, None]
    vz0 = np.asarray(climb_rate, float)[:, None, None]
    target = np.asarray(target, float)
    target = (target[None, :] if target.ndim == 1 else target)[:, :, None]
    t = np.asarray(t, float)[None, None, :]
    k, vs = float(gain), float(speed_limit)
    moving = np.isfinite(target) & (vs > 0.0)
    vs = vs if vs > 0.0 else 1.0  # (no vertical maneuver flies then)
    e0 = np.where(moving, target - h0, 0.0)
    side = np.sign(e0)
    knee = vs / k  # the error below which the law is proportional
    t_a = np.maximum(np.abs(e0) - knee, 0.0) / vs  # time at the limit
    linear = h0 + side * vs * np.minimum(t, t_a)
    e_a = np.where(np.abs(e0) > knee, side * knee, e0)  # the error when the decay starts
    decay = np.where(t > t_a, e_a * (1.0 - np.exp(-k * np.maximum(t - t_a, 0.0))), 0.0)
    h = linear + decay
    return np.where(moving, h - h0 - vz0 * t, 0.0)


def capture_rate(heading, target, rate_rad_s, capture_time_s=1.0):
    """Turn-rate command (rad/s) flying ``heading`` to ``target`` at most at ``rate_rad_s``
    and capturing it with ``capture_time_s`` (``cosim.truth.guidance``'s law)."""
    err = wrap_pi(np.asarray(target, float) - np.asarray(heading, float))
    return np.clip(err / capture_time_s, -np.asarray(rate_rad_s), np.asarray(rate_rad_s))
