"""Kinematic truth, the thesis's way: CV and coordinated-turn flight with white-acceleration
process noise.

The horizontal velocity turns at the schedule's rate (positive: right, NED yaw), integrated
exactly as arcs between the schedule's breakpoints; vertical speed is constant. Process noise
is the exact discrete equivalent of continuous white acceleration of spectral density sigma^2
on each axis, drawn once per step. In this truth the UAV turns without
banking, so its body frame is its heading frame.

In a closed loop (``CommandedTurnFlight``) the UAV flies its plan until a command comes from
outside; from then its turn rate follows the command (or, without one, the plan's rate)
through a first-order lag, the roll-in of a real aircraft, and its vertical speed the
autopilot's vertical-speed law (a climb or descent to a target altitude) through another.
"""

from __future__ import annotations

import math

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


ROLL_IN_TIME_S = 0.5  # the turn rate's first-order lag: a light aircraft rolls into a 3-5 deg/s
# turn's 10-20 deg of bank in about a second (the JSBSim c172x under our autopilot: 20 deg/s)
VERTICAL_LAG_S = 1.0  # the vertical speed's first-order lag (the c172x's flight-path loop)
DEFAULT_ALTITUDE_GAIN = 0.13  # 1/s: the altitude law's gain (the c172x's, cosim.truth.aircraft)
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)


class CommandedTurnFlight:
    """The kinematic UAV of a closed loop, through the air (the caller adds the wind and the
    process noise's walk): its plan in closed form (``fly``) until the first command from
    outside, then a turn rate that follows the command with the lag ``ROLL_IN_TIME_S``, and a
    vertical speed that follows the autopilot's vertical-speed law with the lag
    ``VERTICAL_LAG_S``.

    ``advance(k, command, vertical)`` flies the grid interval [t_k, t_k+1] at ``command``
    (rad/s; NaN: the plan's rate at t_k, through the same lag once commanded) and
    ``vertical = (speed_mps, height_m)``: the vertical speed demand
    clip(gain (target - h), -speed, speed) at t_k toward ``height_m`` above the plan's altitude
    (None: the plan's vertical speed, or, once a vertical command has flown, the plan's
    altitude held by the same law at the last speed). ``sample(k)`` is the state at grid time
    k (on the plan: ``fly``'s values on the grid, bit for bit) and ``at(times)`` at any times
    flown so far. Between grid times the heading is exact (psi = psi_k + c s + (w_k - c) tau
    (1 - exp(-s / tau))), the vertical speed likewise, and the horizontal position the heading's
    8-point Gauss-Legendre integral (exact to far below a millimetre over a tenth of a second).
    """

    def __init__(self, t, position0, velocity0, schedule: TurnSchedule | None = None,
                 altitude_gain=DEFAULT_ALTITUDE_GAIN):
        self.t = np.asarray(t, float)
        self.p0, self.v0 = np.asarray(position0, float), np.asarray(velocity0, float)
        self.schedule = schedule
        self.altitude_gain = float(altitude_gain)
        self.plan_p, self.plan_v = fly(self.t, self.p0, self.v0, schedule)
        self.speed = float(np.hypot(self.v0[0], self.v0[1]))
        self.switch = None  # the grid index of the first command
        # k -> (position (3,), heading, rate, vertical speed (down)[, command, its vertical])
        self.knots = {}
        self.vertical_speed = None  # the last vertical command's speed limit (m/s)
        self.flown = 0  # the last grid index flown to

    def _plan_rate(self, tk):
        return 0.0 if self.schedule is None else float(self.schedule.rate(tk))

    def _plan_down(self, tk):
        return self.p0[2] + self.v0[2] * (tk - self.t[0])

    def advance(self, k, command, vertical=None):
        if self.switch is None and np.isnan(command) and vertical is None:
            self.flown = k + 1  # still the plan
            return
        if self.switch is None:
            self.switch = k
            v = self.plan_v[k]
            self.knots[k] = (self.plan_p[k], math.atan2(v[1], v[0]), self._plan_rate(self.t[k]),
                             float(v[2]))
        p, psi, w, vz = self.knots[k][:4]
        c = self._plan_rate(self.t[k]) if np.isnan(command) else float(command)
        cv = self._vertical_demand(self.t[k], p[2], vertical)
        dt = self.t[k + 1] - self.t[k]
        self.knots[k] = (p, psi, w, vz, c, cv)
        psi1, w1 = self._heading(psi, w, c, dt)
        vz1 = float(self._vertical(vz, cv, dt)[1])
        self.knots[k + 1] = (self._position(p, psi, w, c, vz, cv, dt), psi1, w1, vz1)
        self.flown = k + 1

    def _vertical_demand(self, tk, down, vertical):
        """The vertical speed (down) the law demands at tk."""
        if vertical is None and self.vertical_speed is None:
            return float(self.v0[2])
        if vertical is not None:
            self.vertical_speed, height = float(abs(vertical[0])), float(vertical[1])
        else:
            height = 0.0
        target = self._plan_down(tk) - height
        up = self.altitude_gain * (down - target)  # climb rate toward the target
        lim = self.vertical_speed
        return -min(max(up, -lim), lim) + (self.v0[2] if vertical is None else 0.0)

    @staticmethod
    def _vertical(vz, cv, s):
        """Down displacement and vertical speed after s of the lag from vz toward cv."""
        tau = VERTICAL_LAG_S
        decay = np.exp(-np.asarray(s, float) / tau)
        return cv * s + (vz - cv) * tau * (1.0 - decay), cv + (vz - cv) * decay

    @staticmethod
    def _heading(psi, w, c, s):
        tau = ROLL_IN_TIME_S
        decay = np.exp(-np.asarray(s, float) / tau)
        return psi + c * s + (w - c) * tau * (1.0 - decay), c + (w - c) * decay

    def _position(self, p, psi, w, c, vz, cv, s):
        nodes = 0.5 * s * (_GAUSS_NODES + 1.0)
        h, _ = self._heading(psi, w, c, nodes)
        half = 0.5 * s * self.speed
        dz = float(self._vertical(vz, cv, s)[0])
        return p + np.array([half * np.dot(_GAUSS_WEIGHTS, np.cos(h)),
                             half * np.dot(_GAUSS_WEIGHTS, np.sin(h)), dz])

    def _velocity(self, psi, vz):
        return np.array([self.speed * math.cos(psi), self.speed * math.sin(psi), vz])

    def sample(self, k):
        """Position and velocity (3,) at grid time k."""
        if self.switch is None or k <= self.switch:
            return self.plan_p[k], self.plan_v[k]
        p, psi, _, vz = self.knots[k][:4]
        return p, self._velocity(psi, vz)

    def at(self, times):
        """Positions and velocities (len(times), 3) at times within the flight so far (on the
        plan: ``fly`` at those times)."""
        times = np.asarray(times, float)
        p_out, v_out = np.empty((times.size, 3)), np.empty((times.size, 3))
        planned = np.ones(times.size, bool) if self.switch is None else \
            times <= self.t[self.switch]
        if planned.any():
            p, v = fly(np.concatenate([[self.t[0]], times[planned]]), self.p0, self.v0,
                       self.schedule)
            p_out[planned], v_out[planned] = p[1:], v[1:]
        for i in np.flatnonzero(~planned):
            k = int(np.clip(np.searchsorted(self.t, times[i], side="right") - 1, self.switch,
                            self.flown))
            knot = self.knots[k]
            s = times[i] - self.t[k]
            if s <= 0.0 or len(knot) == 4:
                p, psi, vz = knot[0], knot[1], knot[3]
            else:
                p = self._position(knot[0], knot[1], knot[2], knot[4], knot[3], knot[5], s)
                psi = float(self._heading(knot[1], knot[2], knot[4], s)[0])
                vz = float(self._vertical(knot[3], knot[5], s)[1])
            p_out[i], v_out[i] = p, self._velocity(psi, vz)
        return p_out, v_out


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
