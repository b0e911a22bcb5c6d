import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

from tests.tracker.encounters import encounter, level_bearings, target_s_turn
from tracker import metrics
from tracker.filters import (
    THESIS_INITIAL_PROBABILITIES,
    THESIS_TRANSITION,
    Imm,
    MscEkf,
    StepInput,
    mix_msc,
    mode_probability_update,
)
from tracker.track import TrackerConfig, track_batch


def scalar_kf(x, P=1e-6, R=1e-6):
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.x, kf.P, kf.R, kf.H, kf.F, kf.Q = np.array([x]), np.array([[P]]), np.array([[R]]), \
        np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]])
    return kf


def test_filterpy_imm_likelihood_underflow_is_why_we_use_log_likelihoods():
    """Both models far from the measurement, one far less so: filterpy floors both linear
    likelihoods at the smallest double, so the mode probabilities learn nothing."""
    kfs = [scalar_kf(0.0), scalar_kf(10.0)]
    imm = IMMEstimator(kfs, [0.5, 0.5], np.array([[0.97, 0.03], [0.03, 0.97]]))
    imm.update(np.array([20.0]))
    np.testing.assert_allclose(imm.mu, [0.5, 0.5])  # the defect: no discrimination
    loglik = np.array([kf.log_likelihood for kf in kfs])
    ours = mode_probability_update(np.array([0.5, 0.5]), loglik)
    np.testing.assert_allclose(ours, [0.0, 1.0], atol=1e-300)  # the exact posterior


def test_filterpy_imm_missed_update_is_not_a_predict_only_step():
    """filterpy 2.0.0's update(None) sets a zero innovation and keeps the last S, so the IMM
    weighs the models by N(0; 0, S_last): with no measurement the model with the smaller S
    gains probability. With no measurement the mode probabilities must be the predicted ones,
    c = mu @ Pi."""
    kfs = [scalar_kf(0.0, P=1.0, R=1.0), scalar_kf(1.0, P=1.0, R=4.0)]
    M = np.array([[0.9, 0.1], [0.1, 0.9]])
    imm = IMMEstimator(kfs, [0.5, 0.5], M)
    imm.predict()
    imm.update(np.array([1.2]))
    mu_before = imm.mu.copy()
    imm.predict()
    imm.update(None)
    predicted = mu_before @ M
    assert not np.allclose(imm.mu, predicted, rtol=1e-3)  # the defect
    # Ours: a step with no measurement leaves mu at the prediction.
    t, pu, vu, att, zt = encounter(duration=1.0)
    imm_ours = Imm()
    imm_ours.initialise(zt[:1], np.eye(6) * 1e-6)
    mu0 = imm_ours.mu.copy()
    imm_ours.predict(StepInput(0.1, vu[:1], pu[1:2] - pu[:1], vu[1:2] - vu[:1]))
    imm_ours.update(zt[1:2, 1:3], np.eye(2)[None] * 1e-8, np.array([False]))
    np.testing.assert_allclose(imm_ours.mu, mu0 @ THESIS_TRANSITION, rtol=1e-14)


def test_transition_matrix_convention_rows_are_from():
    mu = THESIS_INITIAL_PROBABILITIES
    # filterpy computes cbar = mu @ M: rows "from", as ours (its docstring says the opposite).
    kfs = [scalar_kf(0.0), scalar_kf(0.0), scalar_kf(0.0)]
    imm = IMMEstimator(kfs, mu, THESIS_TRANSITION)
    np.testing.assert_allclose(imm.cbar, mu @ THESIS_TRANSITION)
    np.testing.assert_allclose(mu @ THESIS_TRANSITION,
                               [0.9 * 0.9 + 0.1 * 0.1, 0.9 * 0.05 + 0.05 * 0.8 + 0.005,
                                0.9 * 0.05 + 0.005 + 0.05 * 0.8])


def test_mixing_handles_the_azimuth_wrap():
    z = np.zeros((2, 6))
    z[:, 0] = 1e-3
    z[0, 1], z[1, 1] = np.deg2rad(179.0), np.deg2rad(-179.0)
    P = np.broadcast_to(np.eye(6) * 1e-8, (2, 6, 6))
    zm, Pm = mix_msc(np.array([[0.5], [0.5]]), z, P)
    np.testing.assert_allclose(abs(zm[0, 1]), np.pi, atol=1e-12)
    np.testing.assert_allclose(Pm[0, 1, 1], 1e-8 + np.deg2rad(1.0) ** 2, rtol=1e-9)


def run(cfg, t, pu, vu, y, R, filt=None):
    n = y.shape[0]
    P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)
    return track_batch(t, y, R, np.repeat(pu[None], n, 0), np.repeat(vu[None], n, 0), cfg,
                       3300.0, 160.0, P0, filt=filt)


def test_imm_of_identical_models_equals_the_ekf(rng):
    t, pu, vu, att, zt = encounter(duration=12.0)
    y, R = level_bearings(zt, rng, n_runs=3)
    ekf_res = run(TrackerConfig(filter="msc-ekf"), t, pu, vu, y, R)
    imm_res = run(TrackerConfig(filter="imm", imm_models=(0.0, 0.0, 0.0)), t, pu, vu, y, R)
    np.testing.assert_allclose(imm_res.z, ekf_res.z, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(imm_res.P, ekf_res.P, rtol=1e-7, atol=1e-18)


def test_imm_tells_which_way_the_target_turns(rng):
    """Target right turn 8-11 s, left 11-14 s at 20 deg/s (thesis chapter 7)."""
    t, pu, vu, att, zt = encounter(target_turn=target_s_turn(20.0))
    y, R = level_bearings(zt, rng, n_runs=10)
    res = run(TrackerConfig(filter="imm", imm_models="thesis"), t, pu, vu, y, R)
    mu = metrics.average_over_runs(res.model_probabilities, res.live)[0]
    k = np.searchsorted(t, [7.0, 10.0, 13.0, 15.0])
    assert mu[k[0]].argmax() == 0 and mu[k[1]].argmax() == 1
    assert mu[k[2]].argmax() == 2 and mu[k[3]].argmax() == 0
    assert mu[k[1], 1] > 0.6 and mu[k[2], 2] > 0.6


def test_likelihood_options():
    for lik in ("gaussian", "innovation"):
        Imm(likelihood=lik)
    try:
        Imm(likelihood="linear")
    except ValueError as exc:
        assert "likelihood" in str(exc)
    else:
        raise AssertionError("bad likelihood accepted")


def test_msc_ekf_with_ct_model_tracks_a_turning_target_better_than_cv(rng):
    w = np.deg2rad(10.0)
    t, pu, vu, att, zt = encounter(duration=16.0, target_turn=[
        {"kind": "ct", "start_s": 0.0, "duration_s": 16.0, "direction": "right",
         "rate_dps": 10.0}])
    y, R = level_bearings(zt, rng, n_runs=5)
    errs = {}
    for omega in (0.0, w):
        res = run(TrackerConfig(), t, pu, vu, y, R, filt=MscEkf(omega=omega))
        errs[omega] = np.nanmean(metrics.rmse(metrics.relative_range_error(res.z, zt[None]),
                                              res.live)[-30:])
    assert errs[w] < 0.5 * errs[0.0]


def test_transition_from_sojourn_times():
    """p_ii = exp(-dt/tau): a model's mean sojourn is tau (simulated chain), rows sum to 1."""
    from tracker.filters import transition_from_sojourn

    tau = np.array([30.0, 5.0, 5.0])
    Pi = transition_from_sojourn(tau, 0.1)
    np.testing.assert_allclose(Pi.sum(axis=1), 1.0)
    np.testing.assert_allclose(np.diag(Pi), np.exp(-0.1 / tau))
    np.testing.assert_allclose(Pi[1, 0], Pi[1, 2])  # the rest shared equally
    rng = np.random.default_rng(3)
    stays = rng.random(200_000) < Pi[1, 1]
    runs = np.diff(np.flatnonzero(~stays))  # steps between leaving: geometric
    assert abs(np.mean(runs) * 0.1 - 1.0 / (1.0 - np.exp(-0.1 / 5.0)) * 0.1) < 0.15
    np.testing.assert_allclose(1.0 / (1.0 - Pi[1, 1]) * 0.1, 5.0, rtol=0.02)
    # Irregular steps: the matrix follows dt.
    np.testing.assert_allclose(np.diag(transition_from_sojourn(tau, 0.3)), np.exp(-0.3 / tau))


def test_imm_process_noise_per_model():
    """The turn models carry their own process noise: their predicted covariance is larger
    than the CV model's by exactly the difference of the Q's."""
    from tracker.filters import SojournTransition
    from tracker.motion import process_noise
    from tracker.msc import jacobian_cartesian_to_msc, msc_to_cartesian

    t, pu, vu, att, zt = encounter(duration=1.0)
    imm = Imm(np.array([1e-4, 3.0]), (0.0, 0.0), SojournTransition([1e9, 1e9]))
    imm.initialise(zt[:1], np.eye(6) * 1e-10)
    imm.predict(StepInput(0.1, vu[:1], pu[1:2] - pu[:1], vu[1:2] - vu[:1]))
    J = jacobian_cartesian_to_msc(msc_to_cartesian(imm.zm[0, 1]))
    dQ = J @ (process_noise(0.1, 3.0) - process_noise(0.1, 1e-4)) @ J.T
    np.testing.assert_allclose(imm.Pm[0, 1] - imm.Pm[0, 0], dQ, rtol=1e-6, atol=1e-20)


def test_model_labels():
    from tracker.filters import model_label

    assert [model_label(np.deg2rad(w)) for w in (0, 5, -5, 12.5)] == ["cv", "ct+5", "ct-5",
                                                                       "ct+12.5"]
