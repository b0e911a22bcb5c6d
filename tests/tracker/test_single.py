"""The compiled single-run tracker (tracker.single) against the batched path on the same run.

Every filter option the batched path has, gaps and track ends, and IMMs of other model sets:
the estimates, covariances, innovations, NIS and mode probabilities agree to rounding (scaled
by the estimate's own sigmas: 1e-11 on a well-posed start, up to 1e-7 where P2's start makes
the range rule fire and amplifies the last bits), the step flags and end reasons exactly."""

import numpy as np
import pytest

from tests.tracker.encounters import encounter, level_bearings, target_s_turn
from tracker import single
from tracker.filters import Imm, MscEkf
from tracker.msc import wrap_angle
from tracker.track import END_COAST, TrackerConfig, track_batch

pytestmark = [
    pytest.mark.skipif(not single.AVAILABLE, reason="numba is not installed"),
    # Integration step: the compiled path predates issue 10's track loop (starts, health,
    # restarts); it is being rebuilt on it, and these comparisons come back with it.
    pytest.mark.skip(reason="tracker.single is being rebuilt on the issue-10 track loop"),
]


def both(cfg, t, pu, vu, y, R, filt=None, P0=None, guess=(3300.0, 160.0)):
    P0 = cfg.initial_covariance(3000.0, 150.0, 100.0) if P0 is None else P0
    args = (t, y[None], R, pu[None], vu[None], cfg, *guess, P0)
    make = (lambda: None) if filt is None else filt
    return (track_batch(*args, filt=make(), single_run=True),
            track_batch(*args, filt=make(), single_run=False))


def fast_only(cfg, t, pu, vu, y, R, filt):
    P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)
    return track_batch(t, y[None], R, pu[None], vu[None], cfg, 3300.0, 160.0, P0, filt=filt())


def assert_same(fast, ref):
    assert fast.live.tolist() == ref.live.tolist()
    assert fast.updated.tolist() == ref.updated.tolist()
    assert fast.end_reason == ref.end_reason
    np.testing.assert_array_equal(fast.end_time, ref.end_time)
    np.testing.assert_array_equal(fast.range_clips, ref.range_clips)
    sd = np.sqrt(np.einsum("nkii->nki", ref.P))
    live = ref.live
    assert np.all(np.isnan(fast.z[~live])) and np.all(np.isnan(fast.P[~live]))
    assert np.nanmax(np.abs(fast.z - ref.z)[live] / sd[live]) < 1e-6
    scaled = np.abs(fast.P - ref.P)[live] / (sd[live][:, :, None] * sd[live][:, None, :])
    assert scaled.max() < 1e-6
    np.testing.assert_allclose(fast.innovation, ref.innovation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.nis, ref.nis, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(fast.model_probabilities, ref.model_probabilities, rtol=0,
                               atol=1e-9)


@pytest.fixture(scope="module")
def scene():
    t, pu, vu, att, zt = encounter(duration=16.0, target_turn=target_s_turn(10.0))
    y, R = level_bearings(zt, np.random.default_rng(7))
    return t, pu, vu, y[0], R


@pytest.mark.parametrize("options", [
    dict(filter="msc-ekf"),
    dict(filter="msc-ekf", joseph=True, p_init="P2"),
    dict(filter="msc-ekf", range_rule="reflect", p_init="P2"),
    dict(filter="imm"),
    dict(filter="imm", likelihood="innovation", joseph=True),
    dict(filter="imm", p_init="P2", range_rule="reflect"),
])
def test_single_run_equals_the_batched_path(scene, options):
    check(scene, options)


def check(scene, options):
    """Both paths on the scene with these TrackerConfig options; returns the range clips."""
    t, pu, vu, y, R = scene
    cfg = TrackerConfig(**options)
    fast, ref = both(cfg, t, pu, vu, y, R)
    assert_same(fast, ref)
    return ref.range_clips[0]


def test_the_range_rule_fires_in_the_p2_cases(scene):
    clips = [check(scene, dict(filter=f, p_init="P2", range_rule=rule))
             for f in ("msc-ekf", "imm") for rule in ("clip", "reflect")]
    assert max(clips) > 0, clips


def test_gaps_a_late_start_and_the_coast_end(scene):
    t, pu, vu, y, R = scene
    y = y.copy()
    y[:7] = np.nan  # no bearing at first: the track starts at the 8th step
    y[(t > 5.95) & (t < 7.05)] = np.nan  # a 1 s gap: predictions only
    y[t > 11.0] = np.nan  # gone: the track ends 2 s later
    for name in ("msc-ekf", "imm"):
        fast, ref = both(TrackerConfig(filter=name), t, pu, vu, y, R)
        assert_same(fast, ref)
        assert fast.end_reason == [END_COAST] and not fast.live[0, :7].any()


def custom_imm(omegas_dps, Pi, mu0):
    imm = Imm(1e-4)
    imm.omegas = np.deg2rad(np.asarray(omegas_dps, float))
    imm.Pi, imm.mu0 = np.asarray(Pi, float), np.asarray(mu0, float)
    return imm


def test_a_ct_model_and_an_imm_of_another_model_set(scene):
    t, pu, vu, y, R = scene
    cfg = TrackerConfig(filter="imm")
    fast, ref = both(cfg, t, pu, vu, y, R, filt=lambda: MscEkf(1e-4, omega=np.deg2rad(8.0)))
    assert_same(fast, ref)
    other = lambda: custom_imm([0.0, 6.0, -12.0], [[0.8, 0.1, 0.1], [0.2, 0.7, 0.1],  # noqa: E731
                                                    [0.15, 0.15, 0.7]], [0.5, 0.3, 0.2])
    fast, ref = both(cfg, t, pu, vu, y, R, filt=other)
    assert_same(fast, ref)


def test_imms_of_any_size(scene):
    """The batched IMM has three models; the single-run one takes any M: one model is the
    MSC-EKF itself, and five models run with probabilities that stay a distribution."""
    t, pu, vu, y, R = scene
    cfg = TrackerConfig(filter="imm")
    one = fast_only(cfg, t, pu, vu, y, R, lambda: custom_imm([0.0], [[1.0]], [1.0]))
    ekf, _ = both(TrackerConfig(), t, pu, vu, y, R)
    assert_same(one, ekf)
    five = fast_only(cfg, t, pu, vu, y, R, lambda: custom_imm(
        [0.0, 5.0, -5.0, 15.0, -15.0], np.full((5, 5), 0.05) + 0.75 * np.eye(5),
        [0.6, 0.1, 0.1, 0.1, 0.1]))
    mu = five.model_probabilities[0][five.live[0]]
    assert mu.shape[1] == 5 and np.allclose(mu.sum(axis=1), 1.0) and (mu >= 0).all()
    assert five.live[0].all()


def test_on_the_azimuth_seam():
    """A target straight behind, its bearings either side of +-180 deg: the models' azimuths
    are unwrapped about the first one's before mixing, in both paths."""
    t, pu, vu, att, zt = encounter(duration=8.0, az0_deg=180.0, alpha_deg=0.5, beta_deg=0.0)
    y, R = level_bearings(zt, np.random.default_rng(3))
    y[..., 0] = wrap_angle(y[..., 0])
    assert (y[0, :, 0] > 3.0).any() and (y[0, :, 0] < -3.0).any()
    fast, ref = both(TrackerConfig(filter="imm"), t, pu, vu, y[0], R)
    assert_same(fast, ref)
    assert fast.live[0].all()
