"""Commands from outside the plan, as a closed loop's guidance gives them: the autopilot's
vertical-speed mode (JSBSim, both aircraft), the closed-loop flight flying a vertical command,
the plan resuming after a command without flying its suspended maneuver late, and the
kinematic UAV's vertical command."""

import math

import numpy as np
import pytest

from cosim.scenario import resolve
from cosim.truth import jsbsim as jsbsim_truth
from cosim.truth.aircraft import AIRCRAFT_TYPES, FT, RATE_HZ, Aircraft, Geodetic
from cosim.truth.kinematic import CommandedTurnFlight

ORIGIN = Geodetic(math.radians(58.4), math.radians(15.6), 0.0)


@pytest.mark.parametrize("model, speed, vs", [("c172x", 50.0, 2.54), ("c172x", 50.0, -2.54),
                                              ("t6texan2", 100.0, 4.0)])
def test_the_vertical_speed_mode_climbs_at_the_command_and_holds_the_target(model, speed, vs):
    """Engaged, the aircraft climbs (descends) at the commanded vertical speed, the altitude
    measured against the command over the steady part; the altitude hold takes over at the
    target and holds it; the airspeed hold keeps the speed. Released, it holds where it is."""
    a = Aircraft(model, origin=ORIGIN, airspeed_mps=speed, start_ned_m=(0.0, 0.0, -1000.0))
    h0 = a.get("position/h-sl-ft") * FT
    target = h0 + math.copysign(150.0, vs)
    a.set_vertical_speed(vs, target)
    assert a.vertical_speed_engaged
    heights = []
    for _ in range(90):  # 90 s, one reading a second
        a.run_for(1.0)
        heights.append(a.get("position/h-sl-ft") * FT)
    heights = np.array(heights)
    # The climb between 8 and 24 s (after the flight path's response, before the capture)
    rate = (heights[23] - heights[7]) / 16.0
    assert rate == pytest.approx(vs, rel=0.03)
    assert 0.4 < (heights[0] - h0) / vs < 1.0  # under way within a second (about 0.5 s lag)
    assert heights[-1] == pytest.approx(target, abs=1.0)
    assert np.all(np.sign(vs) * (heights - target) < 1.0)  # no overshoot beyond 1 m
    assert a.get("velocities/vtrue-fps") * FT == pytest.approx(speed, abs=0.5)
    a.release_vertical_speed()
    assert not a.vertical_speed_engaged
    held = a.get("position/h-sl-ft") * FT
    a.run_for(10.0)
    assert a.get("position/h-sl-ft") * FT == pytest.approx(held, abs=1.0)


def test_the_vertical_speed_mode_without_a_target_flies_the_speed():
    a = Aircraft("t6texan2", origin=ORIGIN, airspeed_mps=100.0, start_ned_m=(0.0, 0.0, -1500.0))
    a.set_vertical_speed(-3.0)
    a.run_for(5.0)
    h1 = a.get("position/h-sl-ft") * FT
    a.run_for(20.0)
    assert (a.get("position/h-sl-ft") * FT - h1) / 20.0 == pytest.approx(-3.0, rel=0.03)


def _track(flight, k):
    v = flight.uav_at(k)[1]
    return math.atan2(v[1], v[0])


def test_a_closed_loop_flight_flies_the_vertical_command():
    """The closed loop's vertical command (a vertical speed to a height above the plan's
    altitude) flown by the c172x: the altitude change over 8-20 s measured against the
    commanded speed, captured at the height; without it again, back at the plan's altitude."""
    sc = resolve("jsbsim-A", ["duration_s=80", "uav.maneuvers=[]"])
    flight = jsbsim_truth.ClosedLoopFlight(sc)
    try:
        every = flight.every
        n = flight.setup.n_samples
        h = np.empty(n)
        h[0] = -flight.uav_at(0)[0][2]
        vs, height = 2.0, 60.0
        for k in range(1, n):
            vertical = (vs, height) if k <= 500 else None  # from 0 to 50 s
            flight.advance(k, None, vertical)
            h[k] = -flight.uav_at(k)[0][2]
        t = np.arange(n) / sc["sensor"]["rate_hz"]
        climb = (h[200] - h[80]) / (t[200] - t[80])
        assert climb == pytest.approx(vs, rel=0.03)
        assert h[50] - h[0] == pytest.approx(5.0 * vs, rel=0.15)  # under way from the start
        assert h[500] - h[0] == pytest.approx(height, abs=1.5)
        assert abs(h[-1] - h[0]) < 3.0  # the plan's altitude hold again
        assert flight.uav.vertical is None
        assert every == RATE_HZ // 10
    finally:
        flight.close()


def test_a_suspended_plan_maneuver_is_not_flown_late():
    """The plan's S-turn (5-9 s) falls inside a commanded avoidance (1-30 s: a turn 30 deg
    right and back to the planned heading). When the plan resumes it does not fly the S-turn
    then: it holds the heading the plan has by then (the initial one), wings level; the
    maneuver itself was not lost from the plan of an undisturbed flight."""
    sc = resolve("jsbsim-A", ["duration_s=60"])
    assert sc["uav"]["maneuvers"][0]["kind"] == "s-turn"
    flight = jsbsim_truth.ClosedLoopFlight(sc)
    try:
        psi0 = _track(flight, 0)
        rate = math.radians(3.0)
        n = flight.setup.n_samples
        resumed = None
        track, roll = np.empty(n), np.empty(n)
        track[0], roll[0] = psi0, 0.0
        for k in range(1, n):
            psi = _track(flight, k - 1)
            cmd = None
            if 10 <= k < 150:  # 1-15 s: 30 deg right
                target = psi0 + math.radians(30.0)
                cmd = float(np.clip((target - psi) / 1.0, -rate, rate))
            elif k >= 150 and resumed is None:  # back to the planned heading, then the plan
                if abs(psi - psi0) < math.radians(2.0):
                    resumed = k
                else:
                    cmd = float(np.clip((psi0 - psi) / 1.0, -rate, rate))
            flight.advance(k, cmd)
            track[k], roll[k] = _track(flight, k), flight.uav_at(k)[2][0]
        assert resumed is not None and resumed < 400
        after = slice(resumed + 30, n)  # from 3 s after the resume (its roll-out done)
        assert np.degrees(np.max(np.abs(track[after] - psi0))) < 2.5
        assert np.degrees(np.max(np.abs(roll[after]))) < 3.0
    finally:
        flight.close()
    # The same plan undisturbed flies its S-turn (the check above is not vacuous)
    plain = jsbsim_truth.fly(sc)
    v = plain.uav_velocity
    excursion = np.degrees(np.max(np.abs(np.arctan2(v[:, 1], v[:, 0]) - psi0)))
    assert excursion > 6.0


def test_the_resumed_legs_fly_the_rest_of_the_planned_headings():
    """Resumed inside an S-turn's span, the maneuver's planned heading changes since then are
    flown from the resume's track (the kinematic headings), and its end holds."""
    legs = jsbsim_truth.HeadingLegs.s_turn(5.0, 4.0, math.radians(4.0))
    assert jsbsim_truth.planned_offset(legs, 7.0) == pytest.approx(math.radians(8.0))
    assert jsbsim_truth.planned_offset(legs, 8.0) == pytest.approx(math.radians(4.0))
    assert jsbsim_truth.planned_offset(legs, 20.0) == pytest.approx(0.0)
    resumed = jsbsim_truth.ResumedLegs(legs, 7.0)
    # At the resume the target is the track; half a second later the plan's -2 deg from it
    assert resumed.turn_rate(7.0, 0.3) == pytest.approx(0.0)
    assert resumed.turn_rate(7.5, 0.3) == pytest.approx(-math.radians(2.0), rel=1e-9)
    late = jsbsim_truth.ResumedLegs(legs, 30.0)
    assert late.turn_rate(30.0, 1.0) == 0.0 and late.turn_rate(40.0, 1.0) == 0.0


def test_the_kinematic_uav_flies_the_vertical_command():
    """The kinematic UAV's vertical speed follows the autopilot's law (the c172x's altitude
    gain) through its lag: the commanded speed far from the height, the height captured; on
    the plan again, the plan's altitude held. Its turn is unchanged by it."""
    t = np.arange(0.0, 80.0 + 1e-9, 0.1)
    gain = AIRCRAFT_TYPES["c172x"].gains.altitude_k
    fl = CommandedTurnFlight(t, np.array([0.0, 0.0, -1000.0]), np.array([50.0, 0.0, 0.0]),
                             None, gain)
    for k in range(len(t) - 1):
        fl.advance(k, math.radians(2.0) if k < 100 else np.nan,
                   (2.54, 150.0) if k < 500 else None)
    h = np.array([-fl.sample(k)[0][2] for k in range(len(t))]) - 1000.0
    climb = (h[250] - h[50]) / 20.0
    assert climb == pytest.approx(2.54, rel=1e-3)
    assert h[499] == pytest.approx(2.54 * (49.9 - 1.0), abs=0.5)  # at the limit, 1 s of lag
    # On the plan again: back down to the plan's altitude at the last command's speed
    assert (h[750] - h[550]) / 20.0 == pytest.approx(-2.54, rel=1e-3)
    p, v = fl.at(np.array([30.05]))
    assert -v[0, 2] == pytest.approx(2.54, rel=1e-3)
    v10 = fl.sample(100)[1]
    assert math.degrees(math.atan2(v10[1], v10[0])) == pytest.approx(
        2.0 * (10.0 - 0.5 * (1 - math.exp(-20.0))), abs=0.05)  # the roll-in lag
