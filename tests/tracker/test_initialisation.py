import numpy as np

from tests.tracker.conftest import finite_difference
from tracker.initialisation import P2_THESIS, initial_state, p1_covariance
from tracker.msc import cartesian_to_msc


def test_p1_reproduces_the_thesis_with_its_inputs():
    """Appendix C with the thesis's numbers (it used the target speed for the range rate)."""
    P = p1_covariance(3000.0, closing_speed_mps=100.0, target_speed_mps=100.0)
    thesis = [1.1e-9, 1e-8, 1e-8, 2.2e-5, 1.8e-6, 1.8e-6]
    np.testing.assert_allclose(np.diag(P), thesis, rtol=0.02)  # printed to two digits
    assert np.count_nonzero(P - np.diag(np.diag(P))) == 0


def test_p1_with_the_closing_speed():
    P = p1_covariance(3000.0, closing_speed_mps=150.0, target_speed_mps=100.0)
    np.testing.assert_allclose(P[3, 3], 3.6e-5, rtol=0.01)
    np.testing.assert_allclose(P[4, 4], 1.78e-6, rtol=0.01)


def geometry_to_msc(params, own_speed=50.0):
    """Generative model of the initial guess: range, target speed, velocity direction
    (alpha, beta, about flying straight at the UAV), bearing angles; UAV flies north."""
    r, vt, alpha, beta, az, el = np.moveaxis(params, -1, 0)
    los = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], -1)
    e_az = np.stack([-np.sin(az), np.cos(az), np.zeros_like(az)], -1)
    e_el = np.stack([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), -np.cos(el)], -1)
    d = (-np.cos(alpha) * np.cos(beta))[..., None] * los + (np.sin(alpha) * np.cos(beta))[
        ..., None] * e_az - np.sin(beta)[..., None] * e_el
    v_rel = vt[..., None] * d - own_speed * los  # own-ship flies along the line of sight
    x = np.concatenate([r[..., None] * los, v_rel], -1)
    return cartesian_to_msc(x)


def test_p1_closed_form_equals_numerical_propagation():
    nominal = np.array([3000.0, 100.0, 0.0, 0.0, 0.0, 0.0])
    J = finite_difference(geometry_to_msc, nominal, np.array([1e-2, 1e-3, 1e-7, 1e-7, 1e-8,
                                                              1e-8]))
    sig = np.diag([300.0, 10.0, 0.04, 0.04, 1e-4, 1e-4]) ** 2
    P_num = J @ sig @ J.T
    P = p1_covariance(3000.0, closing_speed_mps=150.0, target_speed_mps=100.0, full=True)
    np.testing.assert_allclose(P, P_num, rtol=1e-5, atol=1e-20)


def test_initial_state_and_p2():
    z0 = initial_state(0.01, -0.02, 3300.0, 160.0)
    np.testing.assert_allclose(z0, [1 / 3300, 0.01, -0.02, -160 / 3300, 0, 0])
    assert np.allclose(np.diag(P2_THESIS), [2.5e-7, 0.12, 0.12, 3.6e-3, 4.9, 4.9])
    # P2 lets 1/r go negative at one sigma: the reason for the range rule in the EKF.
    assert np.sqrt(P2_THESIS[0, 0]) > 1 / 3300
