import numpy as np

from cosim.truth.kinematic import target_start
from tests.tracker.conftest import random_cartesian
from tests.tracker.encounters import encounter
from tracker.crlb import bearing_jacobian, pcrlb_range, prior_covariance
from tracker.msc import bearing_of, msc_to_cartesian


def test_bearing_jacobian_against_finite_differences(rng):
    for x in random_cartesian(rng, 20):
        num = np.zeros((2, 6))
        for i in range(3):
            d = np.zeros(3)
            d[i] = 1e-4 * np.linalg.norm(x[:3])
            num[:, i] = (np.array(bearing_of(x[:3] + d)) - np.array(bearing_of(x[:3] - d))) / (
                2 * d[i])
        num[0] = (num[0] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(bearing_jacobian(x), num, atol=1e-9 / np.linalg.norm(x[:3]))


def scenario_a_bound(uav_turn=True):
    t, pu, vu, att, zt = encounter(uav_turn=uav_turn)
    x = msc_to_cartesian(zt)
    _, v_target = target_start(3000.0, 0.0, 0.0, np.deg2rad(2.0), np.deg2rad(-2.0), 100.0)
    P0 = prior_covariance(x[0], v_target, 300.0, 10.0, 0.04, 300.0)
    return t, pcrlb_range(t, x, P0, 1e-4, 1e-4)


def test_design_check_values_for_scenario_a():
    t, bound = scenario_a_bound()
    k = np.searchsorted(t, [2.0, 5.0, 8.0, 10.0, 12.0])
    np.testing.assert_allclose(bound[k], [0.109, 0.072, 0.0136, 0.0099, 0.0074], rtol=0.03)


def test_without_the_s_turn_the_bound_levels_near_0_056():
    t, bound = scenario_a_bound(uav_turn=False)
    late = bound[np.searchsorted(t, 8.0):np.searchsorted(t, 16.0)]
    np.testing.assert_allclose(late, 0.056, rtol=0.03)
    assert np.ptp(late) < 0.003


def test_prior_covariance_shape():
    x0 = np.array([3000.0, 0, 0, -150.0, 0, 0])
    P = prior_covariance(x0, np.array([-100.0, 0, 0]), 300.0, 10.0, 0.04, 1.0)
    np.testing.assert_allclose(np.diag(P), [300.0**2, 1, 1, 100.0, 16.0, 16.0])
