"""Kinematic truth: docs/design.md's scenario table, maneuver shapes, process noise statistics."""

import numpy as np
import pytest

from cosim.run import engine
from cosim.scenario import resolve
from cosim.truth.kinematic import fly
from cosim.truth.maneuvers import schedule


def facts(name, *overrides):
    sc = resolve(name, ["uav.maneuvers=[]", *overrides])
    enc = engine.simulate(sc, np.random.SeedSequence(0, spawn_key=(0,)))
    return engine.geometry_facts(enc)


def test_scenario_a_passes_99_m_off_right_and_below():
    f = facts("thesis-A")
    assert f["closest_approach_s"] == pytest.approx(20.0, abs=0.05)
    assert f["miss_distance_m"] == pytest.approx(98.7, abs=1.0)
    assert f["miss_right_m"] == pytest.approx(70.0, abs=1.0)
    assert f["miss_down_m"] == pytest.approx(70.0, abs=1.0)
    assert f["leaves_view_s"] == pytest.approx(18.5, abs=0.15)


def test_scenario_b_closest_approach_at_17_9_s():
    f = facts("thesis-B")
    assert f["closest_approach_s"] == pytest.approx(17.9, abs=0.05)
    # It drifts right only 5 deg: at closest approach it is still 1.3 km off the left wing.
    assert f["miss_right_m"] == pytest.approx(-1344.0, abs=5.0)


def test_scenario_c_is_a_collision_course():
    f = facts("thesis-C")
    assert f["closest_approach_s"] == pytest.approx(20.0, abs=0.05)
    assert f["miss_distance_m"] < 1.0


def test_scenario_d_leaves_the_view_at_7_4_s():
    f = facts("thesis-D")
    assert f["leaves_view_s"] == pytest.approx(7.4, abs=0.1)


def heading(v):
    return np.degrees(np.arctan2(v[:, 1], v[:, 0]))


@pytest.mark.parametrize("direction, sign", [("right", 1.0), ("left", -1.0)])
def test_s_turn_returns_to_its_heading_offset_to_its_side(direction, sign):
    t = np.arange(0.0, 12.0 + 1e-9, 0.1)
    seg = {"kind": "s-turn", "start_s": 2.0, "duration_s": 4.0, "direction": direction,
           "rate_dps": 4.0}
    p, v = fly(t, [0, 0, 0], [50.0, 0, 0], schedule([seg]))
    h = heading(v)
    assert h[np.searchsorted(t, 4.0)] == pytest.approx(sign * 8.0, abs=1e-9)  # 2 s at 4 deg/s
    assert h[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.sign(p[-1, 1]) == sign  # offset to the side of the first turn


def test_ss_turn_ends_on_its_track_line():
    t = np.arange(0.0, 12.0 + 1e-9, 0.1)
    seg = {"kind": "ss-turn", "start_s": 1.0, "duration_s": 8.0, "direction": "right",
           "rate_dps": 4.0}
    p, v = fly(t, [0, 0, 0], [50.0, 0, 0], schedule([seg]))
    assert heading(v)[-1] == pytest.approx(0.0, abs=1e-9)
    assert abs(p[-1, 1]) < 1e-6 and np.abs(p[:, 1]).max() > 10.0


def test_rate_table_and_breakpoints_off_the_grid():
    """The thesis's time-varying turn, and a turn starting between samples, integrate
    exactly: the heading change is the integral of the rate."""
    t = np.arange(0.0, 16.0 + 1e-9, 0.1)
    seg = {"kind": "rate-table", "times_s": [8, 9, 10, 11, 12, 13, 14],
           "rates_dps": [5, 10, 5, -5, -10, -5]}
    _, v = fly(t, [0, 0, 0], [100.0, 0, 0], schedule([seg]))
    assert heading(v)[np.searchsorted(t, 11.0)] == pytest.approx(20.0, abs=1e-9)
    assert heading(v)[-1] == pytest.approx(0.0, abs=1e-9)
    ct = {"kind": "ct", "start_s": 1.03, "duration_s": 0.5, "direction": "right",
          "rate_dps": 10.0}
    _, v = fly(t, [0, 0, 0], [100.0, 0, 0], schedule([ct]))
    assert heading(v)[-1] == pytest.approx(5.0, abs=1e-9)


def test_process_noise_has_the_white_acceleration_statistics():
    """Velocity variance grows as s^2 t and position variance as s^2 t^3 / 3."""
    t = np.arange(0.0, 10.0 + 1e-9, 0.1)
    rng = np.random.default_rng(5)
    ends = np.array([np.concatenate(fly(t, [0, 0, 0], [0, 0, 0], None, 1.0, rng), axis=1)[-1]
                     for _ in range(800)])  # rows of (p(3), v(3)) at t = 10 s
    pos_var, vel_var = ends[:, :3].var(axis=0), ends[:, 3:].var(axis=0)
    np.testing.assert_allclose(vel_var, 10.0, rtol=0.2)
    np.testing.assert_allclose(pos_var, 1000.0 / 3.0, rtol=0.2)
