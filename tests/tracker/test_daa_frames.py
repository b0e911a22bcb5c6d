"""The DAA of a closed loop's frames: the compiled kernel against the numpy one, a frame's
p_lowc against the whole track's (bit for bit), and the lazily evaluated alert rule against
the rule on every frame's p_lowc."""

import numpy as np
import pytest

from tests.tracker.encounters import CALM, encounter, level_bearings
from tracker import daa
from tracker.prior import BearingsPrior, MixtureCells
from tracker.track import BearingsStart, TrackerConfig, track_batch

pytest.importorskip("numba")


@pytest.fixture(scope="module")
def mixture_tracks():
    """Three runs tracked from the bearings alone (a mixture of 4 x 4 components): a
    collision course, a near miss and a clear pass, 16 s, in the thesis's calm world."""
    tracks = []
    for alpha, seed in ((0.0, 1), (2.0, 2), (6.0, 3)):
        t, pu, vu, _, zt = encounter(duration=16.0, alpha_deg=alpha, beta_deg=-alpha)
        y, R = level_bearings(zt, np.random.default_rng(seed))
        start = BearingsStart(BearingsPrior(speed_mps=(20.0, 120.0)), MixtureCells(4, 4, 1))
        tracks.append((t, y, R, pu, vu, start))
    t = tracks[0][0]
    y = np.concatenate([x[1] for x in tracks])
    R = tracks[0][2]
    pu = np.stack([x[3] for x in tracks])
    vu = np.stack([x[4] for x in tracks])
    res = track_batch(t, y, R, pu, vu, TrackerConfig(**CALM), start=tracks[0][5])
    return res


def _frame_rows(res, k):
    """Frame k's mixture rows as the closed loop gives them (run, logw, z, P)."""
    c = res.components
    n, n_k = res.live.shape
    sel = (c.index % n_k) == k
    return (c.index[sel] // n_k, c.logw[sel], c.z[sel], c.P[sel])


def test_the_compiled_kernel_is_the_numpy_kernel_to_rounding(mixture_tracks):
    """Every output of the compiled kernel equals the numpy kernel's within the numpy
    kernel's single-precision trigonometry (the probabilities to 2e-6), on the components of
    real mixture tracks for every volume, and on a covariance that is not positive definite
    (the eigenvalue floor)."""
    c = mixture_tracks.components
    z, P = c.z[::7], c.P[::7].copy()
    P[0, 5, 5] = -P[0, 5, 5]  # a negative direction: not positive definite
    assert np.linalg.eigvalsh(P[0])[0] < 0
    xi = daa.standard_normal_points(32)
    for name in ("do365-noncoop", "do365", "nmac"):
        cfg = daa.DaaConfig(well_clear=name)
        a = daa._kernel_numpy(z, P, cfg, xi)
        b = daa._kernel(z, P, cfg, xi)
        assert 0.05 < a[1].mean() < 0.95  # both sides of the threshold
        np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-6)  # p_nmac
        np.testing.assert_allclose(b[1], a[1], rtol=0, atol=2e-6)  # p_lowc
        np.testing.assert_allclose(b[2], a[2], rtol=0, atol=1e-3)  # CPA time, s
        np.testing.assert_allclose(b[3], a[3], rtol=1e-5, atol=1e-6)  # misses, m
        np.testing.assert_allclose(b[4], a[4], rtol=1e-3, atol=1e-3)


def test_a_frames_p_lowc_is_the_whole_tracks_bit_for_bit(mixture_tracks):
    """lowc_probability of one frame's rows (a closed loop's frame) gives assess's p_lowc of
    that step exactly, for every step of every run (NaN where assess has none)."""
    res = mixture_tracks
    cfg = daa.DaaConfig()
    full = daa.assess(res.t, res.z, res.P, res.live, cfg, res.components)
    for k in range(len(res.t)):
        p = daa.lowc_probability(res.z[:, k], res.P[:, k], res.live[:, k], cfg,
                                 _frame_rows(res, k))
        np.testing.assert_array_equal(p, full.p_lowc[:, k])
    assert np.nanmin(full.p_lowc) < 0.1 and np.nanmax(full.p_lowc) > 0.9


@pytest.mark.parametrize("threshold, confirm", [(0.3, 10), (0.5, 3), (0.05, 1), (0.9, 5)])
def test_frame_alerts_are_the_alert_rule(mixture_tracks, threshold, confirm):
    """FrameAlerts, fed frame by frame, gives the alerts of daa.alerts on every frame's
    p_lowc exactly, knows where p_lowc is defined without evaluating it, evaluates a frame
    only with the bits assess gives it, and skips frames (here at least 15 %) whose p_lowc no
    alert depends on."""
    res = mixture_tracks
    cfg = daa.DaaConfig(alert_probability=threshold, alert_confirm_steps=confirm)
    full = daa.assess(res.t, res.z, res.P, res.live, cfg, res.components)
    rule = daa.FrameAlerts(res.live.shape[0], cfg)
    for k in range(len(res.t)):
        alert, defined = rule.step(res.z[:, k], res.P[:, k], res.live[:, k],
                                   _frame_rows(res, k))
        np.testing.assert_array_equal(alert, full.alert[:, k], err_msg=f"frame {k}")
        np.testing.assert_array_equal(defined, np.isfinite(full.p_lowc[:, k]))
    acted = rule.values()
    done = np.isfinite(acted)
    np.testing.assert_array_equal(acted[done], full.p_lowc[done])
    assert full.alert.any() and not full.alert.all()
    if confirm > 1:  # (a frame's alert needs only that frame with a confirmation of 1)
        assert done.sum() <= 0.85 * np.isfinite(full.p_lowc).sum()
