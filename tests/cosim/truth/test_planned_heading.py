"""The own-ship's planned heading (``maneuvers.planned_heading``): the heading a unit velocity
flown through the plan's schedule takes, bit for bit as ``kinematic.fly`` turns it, and the
integral of the plan's turn rate."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.scenario import builtin_names, resolve
from cosim.truth.kinematic import fly
from cosim.truth.maneuvers import planned_heading, planned_heading_offset, schedule


def flown_offset(scenario, t):
    """The closed loop's planned heading before it moved here: the direction of a unit
    velocity that ``kinematic.fly`` turns through the plan."""
    _, v = fly(t, np.zeros(3), np.array([1.0, 0.0, 0.0]), schedule(scenario["uav"]["maneuvers"]))
    return np.unwrap(np.arctan2(v[:, 1], v[:, 0]))


@pytest.mark.parametrize("name", builtin_names())
def test_the_planned_heading_is_the_flown_one_bit_for_bit(name):
    sc = resolve(name)
    t = np.arange(int(round(sc["duration_s"] * sc["sensor"]["rate_hz"])) + 1) / sc["sensor"][
        "rate_hz"]
    np.testing.assert_array_equal(planned_heading_offset(sc, t), flown_offset(sc, t))


def test_a_plan_that_turns_between_samples_is_integrated_through_its_breakpoints():
    """Breakpoints off the 10 Hz grid (an SS-turn at 5.03 s for 4.07 s, a rate table at
    0.25 s steps): the pieces between samples count, bit for bit as flown."""
    sc = resolve("thesis-C", ['uav.maneuvers=[{kind = "ss-turn", start_s = 5.03, duration_s = '
                              '4.07, rate_dps = 5.0, direction = "left"}, {kind = "rate-table", '
                              'times_s = [12.0, 12.25, 12.5, 13.75], rates_dps = [3.0, -2.0, '
                              '4.0]}]'])
    t = np.arange(0, 201) / 10
    np.testing.assert_array_equal(planned_heading_offset(sc, t), flown_offset(sc, t))
    # after the rate table: 3 * 0.25 - 2 * 0.25 + 4 * 1.25 deg (the SS-turn ends at 0)
    assert np.degrees(planned_heading_offset(sc, t))[-1] == pytest.approx(5.25, abs=1e-9)


def test_an_s_turn_turns_to_its_integral_and_back():
    """An S-turn right at 4 deg/s over 5-9 s: +8 deg at its middle, back to 0 at its end; the
    planned heading adds the track at t = 0."""
    sc = resolve("thesis-C", ['uav.maneuvers=[{kind = "s-turn", start_s = 5.0, duration_s = 4.0,'
                              ' rate_dps = 4.0, direction = "right"}]'])
    t = np.arange(0, 121) / 10
    off = np.degrees(planned_heading_offset(sc, t))
    at = {s: off[int(round(s * 10))] for s in (4.0, 6.0, 7.0, 8.0, 9.0, 12.0)}
    assert at[4.0] == pytest.approx(0.0, abs=1e-12)
    assert at[6.0] == pytest.approx(4.0, abs=1e-9) and at[7.0] == pytest.approx(8.0, abs=1e-9)
    assert at[8.0] == pytest.approx(4.0, abs=1e-9)
    assert at[9.0] == pytest.approx(0.0, abs=1e-9) and at[12.0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(planned_heading(sc, t, 0.3), 0.3 + np.radians(off), atol=1e-15)
