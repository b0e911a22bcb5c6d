"""One aircraft's sampled behaviour over an encounter, and the kinematics that turn it into a
path: what ``truth/`` flies (the interface of this stage, docs/traffic.md).

A ``Track`` is on the encounter's 1 s grid t_k = k s, k = 0..T, in SI units in the encounter's
frame (north, east, altitude up; the own-ship starts at north = east = 0). Row k holds the
state at t_k (position, airspeed, heading) and the commands held over [t_k, t_k+1)
(acceleration, vertical rate, turn rate), which are the model's; the last row repeats the
commands of the one before it. Row 0 is the initial state.

Kinematics (``integrate``): over each second the commands are constant; the airspeed changes
linearly, the heading at the turn rate, the altitude at the vertical rate; the airspeed is the
speed along the flight path (as the encounter tools take it: pitch = asin(vertical rate /
airspeed)), so the horizontal speed is sqrt(airspeed^2 - vertical rate^2). Positions are the
integral of the horizontal velocity (3-point Gauss-Legendre per second: exact to far below a
millimetre at these rates). There is no wind: the histories are the aircraft's motion through
the air mass, which the flight carries with its wind.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

# 3-point Gauss-Legendre on [0, 1]
_NODES = 0.5 + 0.5 * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 18.0


@dataclass(frozen=True)
class Track:
    """One aircraft on the grid t_s = 0, 1, .., T (SI; angles in rad, clockwise from north)."""

    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    altitude_m: np.ndarray
    airspeed_mps: np.ndarray
    heading_rad: np.ndarray
    acceleration_mps2: np.ndarray  # held over [t_k, t_k+1)
    vertical_rate_mps: np.ndarray  # held over [t_k, t_k+1)
    turn_rate_rad_s: np.ndarray  # held over [t_k, t_k+1)

    def columns(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def position(self, k):
        """(north, east, altitude) at row k."""
        return np.array([self.north_m[k], self.east_m[k], self.altitude_m[k]])

    def horizontal_velocity(self, k):
        """(north, east) velocity just after t_k (m/s)."""
        vh = horizontal_speed(self.airspeed_mps[k], self.vertical_rate_mps[k])
        return vh * np.array([np.cos(self.heading_rad[k]), np.sin(self.heading_rad[k])])

    def moved(self, rotation_rad, pivot_row, to_north_east):
        """The same flight turned by ``rotation_rad`` about its position at ``pivot_row`` and
        moved so that the pivot lies at ``to_north_east``."""
        c, s = np.cos(rotation_rad), np.sin(rotation_rad)
        dn = self.north_m - self.north_m[pivot_row]
        de = self.east_m - self.east_m[pivot_row]
        return Track(self.t_s, to_north_east[0] + c * dn - s * de,
                     to_north_east[1] + s * dn + c * de, self.altitude_m, self.airspeed_mps,
                     wrap(self.heading_rad + rotation_rad), self.acceleration_mps2,
                     self.vertical_rate_mps, self.turn_rate_rad_s)


@dataclass(frozen=True)
class States:
    """A track's kinematic states at given times (arrays of their shape): the position
    (north, east, altitude up), the airspeed along the flight path, the heading of the
    horizontal air velocity, and the commands held then (acceleration, vertical rate, turn
    rate)."""

    north_m: np.ndarray
    east_m: np.ndarray
    altitude_m: np.ndarray
    airspeed_mps: np.ndarray
    heading_rad: np.ndarray
    acceleration_mps2: np.ndarray
    vertical_rate_mps: np.ndarray
    turn_rate_rad_s: np.ndarray

    @property
    def horizontal_speed_mps(self):
        return horizontal_speed(self.airspeed_mps, self.vertical_rate_mps)

    def velocity_ned(self):
        """The air velocity (..., 3), north, east, down."""
        vh = self.horizontal_speed_mps
        return np.stack([vh * np.cos(self.heading_rad), vh * np.sin(self.heading_rad),
                         -self.vertical_rate_mps], axis=-1)


def at(track: Track, times) -> States:
    """The track's states at any ``times`` within [0, T] (s), by the kinematics of
    ``integrate`` (within a second: the commands of its row, the horizontal position
    integrated from the second's start by 3-point Gauss-Legendre on the part flown; exact at
    the grid's seconds)."""
    t = np.asarray(times, float)
    last = len(track.t_s) - 1
    if np.any(t < 0.0) or np.any(t > last + 1e-9):
        raise ValueError(f"times outside the track's [0, {last}] s")
    k = np.clip(np.floor(t).astype(int), 0, max(last - 1, 0))
    tau = t - k
    a, hdot, w = (track.acceleration_mps2[k], track.vertical_rate_mps[k],
                  track.turn_rate_rad_s[k])
    v0, psi0 = track.airspeed_mps[k], track.heading_rad[k]
    s = tau[..., None] * _NODES
    vh = horizontal_speed(v0[..., None] + a[..., None] * s, hdot[..., None])
    ang = psi0[..., None] + w[..., None] * s
    dn = tau * ((vh * np.cos(ang)) @ _WEIGHTS)
    de = tau * ((vh * np.sin(ang)) @ _WEIGHTS)
    return States(track.north_m[k] + dn, track.east_m[k] + de,
                  track.altitude_m[k] + hdot * tau, v0 + a * tau, wrap(psi0 + w * tau), a,
                  hdot, w)


def wrap(angle):
    """Angles in [0, 2 pi)."""
    return np.mod(angle, 2.0 * np.pi)


def horizontal_speed(airspeed, vertical_rate):
    return np.sqrt(np.maximum(np.square(airspeed) - np.square(vertical_rate), 0.0))


def integrate(airspeed0_mps, heading0_rad, north0_m, east0_m, altitude0_m, acceleration_mps2,
              vertical_rate_mps, turn_rate_rad_s) -> Track:
    """The Track of per-second commands (T,) from an initial state (see the module)."""
    a = np.asarray(acceleration_mps2, float)
    hdot = np.asarray(vertical_rate_mps, float)
    w = np.asarray(turn_rate_rad_s, float)
    T = len(a)
    v = airspeed0_mps + np.concatenate([[0.0], np.cumsum(a)])
    psi = heading0_rad + np.concatenate([[0.0], np.cumsum(w)])
    h = altitude0_m + np.concatenate([[0.0], np.cumsum(hdot)])
    tau = _NODES[None, :]
    vh = horizontal_speed(v[:-1, None] + a[:, None] * tau, hdot[:, None])
    ang = psi[:-1, None] + w[:, None] * tau
    dn = (vh * np.cos(ang)) @ _WEIGHTS
    de = (vh * np.sin(ang)) @ _WEIGHTS
    n = north0_m + np.concatenate([[0.0], np.cumsum(dn)])
    e = east0_m + np.concatenate([[0.0], np.cumsum(de)])

    def held(x):
        return np.concatenate([x, x[-1:]]) if T else np.zeros(1)

    return Track(np.arange(T + 1, dtype=float), n, e, h, v, wrap(psi), held(a), held(hdot),
                 held(w))
