import numpy as np
from filterpy.kalman import KalmanFilter

from tests.tracker.conftest import random_cartesian
from tracker import ekf
from tracker.motion import own_ship_input, process_noise, transition
from tracker.msc import cartesian_to_msc, jacobian_msc_to_cartesian, msc_to_cartesian

C = np.zeros((2, 6))
C[0, 1] = C[1, 2] = 1.0


def random_spd(rng, scale):
    A = rng.normal(size=(6, 6)) * scale
    return A @ A.T + np.diag(scale**2)


def test_measurement_update_equals_plain_kalman_filter(rng):
    """The MSC update is linear (C picks az, el): it must equal a plain KF's, both forms."""
    scale = np.array([1e-5, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3])
    for _ in range(20):
        z = np.array([3e-4, 0.3, -0.1, -0.05, 0.001, 0.002])
        P = random_spd(rng, scale)
        R = np.diag(rng.uniform(1e-8, 1e-6, 2))
        y = z[1:3] + rng.normal(0, 1e-3, 2)
        kf = KalmanFilter(dim_x=6, dim_z=2)
        kf.x, kf.P, kf.R, kf.H = z.copy(), P.copy(), R.copy(), C
        kf.update(y)  # filterpy uses the Joseph form
        for joseph in (True, False):
            res = ekf.update(z, P, y, R, joseph=joseph, r_min=None, r_max=None)
            np.testing.assert_allclose(res.z, kf.x, rtol=1e-10, atol=1e-16)
            np.testing.assert_allclose(res.P, kf.P, rtol=1e-7, atol=1e-12 * np.abs(P).max())
            assert np.array_equal(res.P, res.P.T)
        np.testing.assert_allclose(res.S, kf.S, rtol=1e-12)
        np.testing.assert_allclose(-0.5 * (res.nis + res.log_det_2pi_S), kf.log_likelihood,
                                   rtol=1e-10)


def test_time_update_is_the_cartesian_kalman_prediction(rng):
    """Mapped back to Cartesian, the MSC-EKF's prediction is exactly A x + u and A P A^T + Q:
    the MSC time update adds no approximation of its own to first order."""
    x = random_cartesian(rng, 20)
    z = cartesian_to_msc(x)
    P = np.stack([random_spd(rng, np.abs(z[i]) * 0.01 + 1e-6) for i in range(20)])
    omega, dt = np.deg2rad(20.0), 0.1
    A = transition(omega, dt)
    u = own_ship_input(omega, dt, rng.normal(0, 50, (20, 3)), rng.normal(0, 5, (20, 3)),
                       rng.normal(0, 1, (20, 3)))
    Q = process_noise(dt, 1e-4)
    zp, Pp = ekf.predict(z, P, A, u, Q)
    xp = (A @ x[..., None])[..., 0] + u
    np.testing.assert_allclose(msc_to_cartesian(zp), xp, rtol=1e-10, atol=1e-8)
    Jx0, Jx1 = jacobian_msc_to_cartesian(z), jacobian_msc_to_cartesian(zp)
    P_car = Jx0 @ P @ np.swapaxes(Jx0, 1, 2)
    P_ref = A @ P_car @ A.T + Q
    np.testing.assert_allclose(Jx1 @ Pp @ np.swapaxes(Jx1, 1, 2), P_ref, rtol=1e-7,
                               atol=1e-9 * np.abs(P_ref).max())


def test_azimuth_innovation_is_wrapped():
    z = np.array([1e-3, np.pi - 0.001, 0.0, 0.0, 0.0, 0.0])
    P = np.eye(6) * 1e-6
    res = ekf.update(z, P, np.array([-np.pi + 0.001, 0.0]), np.eye(2) * 1e-8)
    np.testing.assert_allclose(res.innovation[0], 0.002, atol=1e-12)
    assert -np.pi <= res.z[1] < np.pi
    assert abs(res.z[1]) > 3.1  # moved across the wrap, not through zero


def test_range_rule_keeps_range_positive():
    """A large 1/r variance correlated with azimuth can push 1/r below zero: it is clipped."""
    z = np.array([3e-4, 0.0, 0.0, -0.05, 0.0, 0.0])
    P = np.diag([2.5e-7, 0.12, 0.12, 3.6e-3, 4.9, 4.9])
    P[0, 1] = P[1, 0] = 0.9 * np.sqrt(2.5e-7 * 0.12)
    res = ekf.update(z, P, np.array([-0.3, 0.0]), np.eye(2) * 1e-8)
    assert res.range_clipped
    assert res.z[0] == 1.0 / ekf.R_MAX_M
    raw = ekf.update(z, P, np.array([-0.3, 0.0]), np.eye(2) * 1e-8, r_min=None).z[0]
    assert raw < 0
    mirrored = ekf.update(z, P, np.array([-0.3, 0.0]), np.eye(2) * 1e-8, range_rule="reflect")
    assert mirrored.range_clipped and mirrored.z[0] == min(-raw, 1.0 / ekf.R_MIN_M)


def test_mask_leaves_states_without_a_measurement_unchanged(rng):
    z = np.tile([3e-4, 0.1, 0.0, -0.05, 0.0, 0.0], (3, 1))
    P = np.tile(np.eye(6) * 1e-6, (3, 1, 1))
    y = np.tile([0.11, 0.001], (3, 1))
    res = ekf.update(z, P, y, np.tile(np.eye(2) * 1e-8, (3, 1, 1)), np.array([True, False, True]))
    assert np.array_equal(res.z[1], z[1]) and np.array_equal(res.P[1], P[1])
    assert not np.allclose(res.z[0], z[0])
