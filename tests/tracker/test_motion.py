import numpy as np
from filterpy.common import Q_continuous_white_noise

from tracker.motion import own_ship_input, process_noise, transition, turn_blocks


def target_step(p, v, omega, dt, substeps=20000):
    """Independent reference: a coordinated turn integrated by many tiny exact rotations."""
    h = dt / substeps
    p, v = p.astype(float).copy(), v.astype(float).copy()
    c, s = np.cos(omega * h), np.sin(omega * h)
    for _ in range(substeps):
        v_new = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        p += 0.5 * (v + v_new) * h
        v = v_new
    return p, v


def test_turn_blocks_match_integrated_turn():
    p0, v0 = np.array([100.0, -50.0, 20.0]), np.array([90.0, 30.0, -5.0])
    for omega in (np.deg2rad(20.0), -np.deg2rad(7.0), 0.0):
        F, G = turn_blocks(omega, 0.5)
        p_ref, v_ref = target_step(p0, v0, omega, 0.5)
        np.testing.assert_allclose(p0 + F @ v0, p_ref, atol=1e-6)
        np.testing.assert_allclose(G @ v0, v_ref, atol=1e-9)


def test_positive_turn_rate_is_a_right_turn():
    _, G = turn_blocks(np.deg2rad(10.0), 1.0)
    v = G @ np.array([100.0, 0.0, 0.0])  # flying north
    assert v[1] > 0  # gains an east component: turned right (NED yaw)


def test_relative_prediction_equals_difference_of_independent_motions(rng):
    """Any own-ship motion (here: turning, climbing, accelerating) enters as the known input."""
    dt = 0.1
    for omega_t in (0.0, np.deg2rad(20.0), -np.deg2rad(20.0)):
        p_t, v_t = rng.normal(0, 1000, 3), rng.normal(0, 100, 3)
        p_o, v_o = rng.normal(0, 1000, 3), rng.normal(0, 50, 3)
        # Own-ship: arbitrary (non-CV, non-CT) step from its navigation data.
        p_o1 = p_o + v_o * dt + np.array([0.3, -0.7, 0.2])
        v_o1 = v_o + np.array([1.5, 2.0, -0.4])
        F, G = turn_blocks(omega_t, dt)
        p_t1, v_t1 = p_t + F @ v_t, G @ v_t
        x = np.concatenate([p_t - p_o, v_t - v_o])
        x1_ref = np.concatenate([p_t1 - p_o1, v_t1 - v_o1])
        u = own_ship_input(omega_t, dt, v_o, p_o1 - p_o, v_o1 - v_o)
        np.testing.assert_allclose(transition(omega_t, dt) @ x + u, x1_ref, atol=1e-9)


def test_thesis_appendix_b_frame_rotation_needs_the_transpose():
    """Thesis appendix B: platform turning (thesis frame: xi forward, eta left, positive omega
    a left turn), target CV, x_n = R_ct (A_cv x + u_ct). As printed R_ct rotates vectors by
    +omega T; the change of frame into the turned body axes needs R_ct^T."""
    T, w, v = 0.1, np.deg2rad(4.0), 50.0
    c, s = np.cos(w * T), np.sin(w * T)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    R_ct = np.kron(np.eye(2), rot)  # as printed
    SW, CW = np.sin(w * T) / (w * T), (1 - np.cos(w * T)) / (w * T)
    u_ct = np.array([T * v - T * SW * v, -T * CW * v, 0, v - c * v, -s * v, 0])
    A_cv = transition(0.0, T)
    # Truth: own-ship at the origin flying along xi; target CV; both propagated exactly.
    p_t, v_t = np.array([3000.0, 100.0, -50.0]), np.array([-100.0, 3.0, 3.0])
    F_u, G_u = turn_blocks(w, T)  # CCW in (xi, eta): toward +eta, the left wing
    p_u1, v_u1 = F_u @ np.array([v, 0, 0]), G_u @ np.array([v, 0, 0])
    x_world = np.concatenate([p_t + T * v_t - p_u1, v_t - v_u1])
    x_body = np.kron(np.eye(2), rot.T) @ x_world  # world vectors in the turned body axes
    x = np.concatenate([p_t, v_t - np.array([v, 0, 0])])
    np.testing.assert_allclose(A_cv @ x + u_ct, x_world, atol=1e-9)
    np.testing.assert_allclose(R_ct.T @ (A_cv @ x + u_ct), x_body, atol=1e-9)
    assert np.abs(R_ct @ (A_cv @ x + u_ct) - x_body).max() > 1.0  # as printed: metres off


def test_process_noise_ordering_and_values():
    T, sq = 0.1, 1e-4
    thesis = sq**2 * np.block([[T**3 / 3 * np.eye(3), T**2 / 2 * np.eye(3)],
                               [T**2 / 2 * np.eye(3), T * np.eye(3)]])
    np.testing.assert_allclose(process_noise(T, sq), thesis, rtol=1e-12)
    # Equal to filterpy's helper with order_by_dim=False; its default ordering is per axis
    # [x, vx, y, vy, z, vz]: not ours.
    ours = Q_continuous_white_noise(dim=2, dt=T, spectral_density=sq**2, block_size=3,
                                    order_by_dim=False)
    np.testing.assert_allclose(process_noise(T, sq), ours, rtol=1e-12, atol=0)
    default = Q_continuous_white_noise(dim=2, dt=T, spectral_density=sq**2, block_size=3)
    assert not np.allclose(default, thesis, rtol=1e-6, atol=0)
    # The vectorised path gives the same matrices.
    np.testing.assert_allclose(process_noise(np.array([T, 2 * T]), sq)[0], thesis, rtol=1e-12)
    np.testing.assert_allclose(process_noise(np.array([T, 2 * T]), sq)[1],
                               process_noise(2 * T, sq), rtol=1e-12)
