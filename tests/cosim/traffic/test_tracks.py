"""The histories' kinematics: integrated per second as the module says, against an independent
ODE solver and against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.traffic.tracks import at, integrate


def test_positions_match_an_ode_solver_on_random_commands():
    rng = np.random.default_rng(4)
    T = 120
    a = rng.choice([0.0, 0.3, -0.4], T) * (rng.random(T) < 0.3)
    hdot = rng.choice([0.0, 4.0, -6.0], T)
    w = np.deg2rad(rng.choice([0.0, 3.0, -7.5], T))
    trk = integrate(60.0, 0.4, 10.0, -20.0, 900.0, a, hdot, w)

    def f(t, y, k):
        v, psi = y[3], y[4]
        vh = np.sqrt(v * v - hdot[k] ** 2)
        return [vh * np.cos(psi), vh * np.sin(psi), hdot[k], a[k], w[k]]

    y = np.array([10.0, -20.0, 900.0, 60.0, 0.4])
    for k in range(T):  # second by second: the commands are piecewise constant
        sol = solve_ivp(f, (k, k + 1), y, rtol=1e-12, atol=1e-10, method="DOP853", args=(k,))
        y = sol.y[:, -1]
        assert abs(trk.north_m[k + 1] - y[0]) < 1e-4 and abs(trk.east_m[k + 1] - y[1]) < 1e-4
        assert abs(trk.altitude_m[k + 1] - y[2]) < 1e-6
        assert abs(trk.airspeed_mps[k + 1] - y[3]) < 1e-8
    assert trk.t_s[-1] == T and len(trk.north_m) == T + 1
    assert trk.vertical_rate_mps[-1] == hdot[-1]  # the last row repeats the commands


def test_a_steady_turn_is_a_circle_and_a_climb_slows_the_ground_track():
    T, v, w = 90, 50.0, np.deg2rad(3.0)
    trk = integrate(v, 0.0, 0.0, 0.0, 0.0, np.zeros(T), np.zeros(T), np.full(T, w))
    radius = v / w
    centre = np.array([0.0, radius])  # a right turn from north: the centre is east
    r = np.hypot(trk.north_m - centre[0], trk.east_m - centre[1])
    assert np.abs(r - radius).max() < 1e-6 * radius
    assert np.allclose(trk.heading_rad, np.mod(w * trk.t_s, 2 * np.pi))
    climb = integrate(50.0, 0.0, 0.0, 0.0, 0.0, np.zeros(10), np.full(10, 30.0), np.zeros(10))
    assert np.isclose(climb.north_m[-1], 10 * 40.0) and np.isclose(climb.altitude_m[-1], 300.0)


def test_moved_turns_about_the_pivot_and_keeps_the_flight():
    rng = np.random.default_rng(2)
    T = 60
    trk = integrate(70.0, 1.0, 0.0, 0.0, 500.0, rng.normal(0, 0.1, T), rng.normal(0, 2, T),
                    rng.normal(0, 0.02, T))
    m = trk.moved(0.7, 30, (100.0, -50.0))
    assert (m.north_m[30], m.east_m[30]) == (100.0, -50.0)
    d0 = np.hypot(np.diff(trk.north_m), np.diff(trk.east_m))
    d1 = np.hypot(np.diff(m.north_m), np.diff(m.east_m))
    assert np.allclose(d0, d1)
    assert np.allclose(np.mod(m.heading_rad - trk.heading_rad, 2 * np.pi), 0.7)
    again = integrate(m.airspeed_mps[0], m.heading_rad[0], m.north_m[0], m.east_m[0],
                      m.altitude_m[0], m.acceleration_mps2[:-1], m.vertical_rate_mps[:-1],
                      m.turn_rate_rad_s[:-1])
    assert np.allclose(again.north_m, m.north_m, atol=1e-8)
    assert np.allclose(again.east_m, m.east_m, atol=1e-8)


def test_states_at_any_time_are_the_track_s_and_its_velocity_the_path_s_derivative():
    T = 12
    a = np.r_[np.zeros(4), np.full(4, 0.8), np.full(4, -0.5)]
    hdot = np.r_[np.zeros(3), np.full(6, 4.0), np.zeros(3)]
    w = np.r_[np.full(5, 0.05), np.full(7, -0.03)]
    tr = integrate(60.0, 1.0, 100.0, -50.0, 900.0, a, hdot, w)
    s = at(tr, tr.t_s)  # exact at the grid's seconds
    for name in ("north_m", "east_m", "altitude_m", "airspeed_mps"):
        assert np.allclose(getattr(s, name), getattr(tr, name), rtol=0, atol=1e-9), name
    t = np.array([0.3, 3.5, 5.7, 8.25, 11.6])
    h = 1e-4
    lo, hi = at(tr, t - h), at(tr, t + h)
    d = np.stack([(hi.north_m - lo.north_m), (hi.east_m - lo.east_m),
                  -(hi.altitude_m - lo.altitude_m)], axis=-1) / (2 * h)
    assert np.allclose(d, at(tr, t).velocity_ned(), atol=1e-4)
    with pytest.raises(ValueError, match="outside the track"):
        at(tr, [T + 0.5])
