"""Own-ship navigation errors: what the tracker is told about the UAV's position and velocity."""

import numpy as np
import pytest

from cosim.run import batch, engine
from cosim.scenario import resolve

NAV = ["uav.nav_position_sigma_m=2.0", "uav.nav_velocity_sigma_mps=0.3",
       "uav.nav_position_bias_sigma_m=5.0"]


def encounter(*overrides, run=0):
    return engine.simulate(resolve("thesis-A", list(overrides)), batch.run_seed(1, run))


def test_navigation_errors_reach_the_tracker_and_not_the_truth():
    truth = encounter()
    e = encounter(*NAV)
    np.testing.assert_array_equal(e.uav_position, truth.uav_position)
    np.testing.assert_array_equal(e.az, truth.az)
    rec = e.record()
    err_p, err_v = rec.position - e.uav_position, rec.velocity - e.uav_velocity
    f = engine.geometry_facts(e)
    bias = np.array([f["nav_bias_n_m"], f["nav_bias_e_m"], f["nav_bias_d_m"]])
    np.testing.assert_allclose(err_p.mean(axis=0), bias, atol=4 * 2.0 / np.sqrt(251))
    np.testing.assert_allclose(err_p.std(axis=0), 2.0, rtol=0.15)
    np.testing.assert_allclose(err_v.std(axis=0), 0.3, rtol=0.15)
    assert abs(err_v.mean()) < 4 * 0.3 / np.sqrt(3 * 251)
    np.testing.assert_array_equal(truth.record().position, truth.uav_position)
    res = engine.track(e.scenario, [e])
    cols = engine.run_table_columns(e, res, 0, np.zeros(len(e.t)))
    np.testing.assert_array_equal(cols["east_m"], rec.position[:, 1])
    np.testing.assert_array_equal(cols["vd_mps"], rec.velocity[:, 2])
    assert "east_m" not in engine.run_table_columns(truth, res, 0, np.zeros(len(e.t)))


def test_the_bias_is_per_run_and_drawn_from_its_sigma():
    b = np.array([[engine.geometry_facts(encounter("uav.nav_position_bias_sigma_m=5.0",
                                                   run=r))[f"nav_bias_{a}_m"] for a in "ned"]
                  for r in range(40)])
    assert b.std() == pytest.approx(5.0, rel=0.2) and abs(b.mean()) < 4 * 5.0 / np.sqrt(120)


def test_the_tracker_integrates_the_navigation_it_is_given():
    """White position noise enters the filter through the own-ship displacement of each step:
    1 m of it ruins the range estimate that a constant 1.5 m bias leaves untouched (the
    relative-state filter only differences own-ship positions)."""
    sc = resolve("thesis-A", ["tracker.p_init=\"P1\""])
    ref = engine.track(sc, [encounter("tracker.p_init=\"P1\"")])
    biased = engine.track(sc, [encounter("tracker.p_init=\"P1\"",
                                         "uav.nav_position_bias_sigma_m=1.5")])
    noisy = engine.track(sc, [encounter("tracker.p_init=\"P1\"", "uav.nav_position_sigma_m=1.0")])
    np.testing.assert_allclose(biased.z, ref.z, rtol=1e-9, atol=1e-9)
    window = slice(50, 180)  # 5 to 18 s, while the track lives
    rel = np.abs(noisy.z[0, window, 0] / ref.z[0, window, 0] - 1.0)  # z1 = 1/range
    assert np.nanmax(rel) > 0.05
