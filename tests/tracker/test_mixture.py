"""The mixture bank against independent computations: its components run as filters of their
own, the mixture's moments by sampling, its DAA probabilities by brute-force sampling of the
mixture, and its independence from batch-mates."""

import numpy as np
import pytest

from tests.tracker.daa_reference import brute_force_mixture
from tests.tracker.encounters import CALM, encounter, level_bearings, target_s_turn
from tracker import daa
from tracker.filters import MscEkf, StepInput
from tracker.mixture import MixtureBank
from tracker.prior import BearingsPrior, MixtureCells
from tracker.track import BearingsStart, TrackerConfig, TrackLoop, track_batch


def _inputs(n_runs=1, seed=3, duration=14.0, **kw):
    t, pu, vu, att, zt = encounter(duration=duration, **kw)
    y, R = level_bearings(zt, np.random.default_rng(seed), n_runs=n_runs)
    return t, y, np.broadcast_to(R, (n_runs,) + R.shape), np.repeat(pu[None], n_runs, 0), \
        np.repeat(vu[None], n_runs, 0), zt


def _start(cells=None):
    return BearingsStart(BearingsPrior(CALM["prior_range_m"], (20.0, 120.0)),
                         cells or MixtureCells(4, 4, 1))


def test_one_component_is_its_inner_filter_bit_for_bit():
    """A bank of one component (a truth-like start) steps exactly as the filter alone."""
    t, y, R, pos, vel, zt = _inputs(2)
    cfg = TrackerConfig(**CALM)
    from tracker.track import HeadOnStart

    start = HeadOnStart(np.full(2, 3300.0), np.full(2, 160.0), cfg)
    for flt in ("msc-ekf", "imm"):
        c = TrackerConfig(filter=flt, **CALM)
        plain = track_batch(t, y, R, pos, vel, c, start=start, single_run=False)
        banked = track_batch(t, y, R, pos, vel, c, start=start, filt=c.make_bank(),
                             single_run=False)
        for name in ("z", "P", "live", "nis", "model_probabilities", "model_z"):
            assert np.array_equal(getattr(plain, name), getattr(banked, name),
                                  equal_nan=True), (flt, name)


def _components_by_hand(t, y, R, pos, vel, cfg, prior, cells):
    """The bank's weights computed independently: each component as an MscEkf of its own,
    its log-likelihoods summed by hand, normalised at the end (no pruning); each component's
    white acceleration scaled by its range over the mixture's, 1/r of the weighted mean of
    1/r (the shared angular process noise)."""
    first = 0
    logw0, z0, P0 = prior.mixture(y[:, first], R[:, first], vel[:, first], cells)
    c = z0.shape[1]
    f = MscEkf(cfg.sigma_q)
    f.initialise(z0[0], P0[0])
    logw = logw0[0].copy()
    for k in range(1, len(t)):
        w = np.exp(logw - logw.max())
        z1_mix = np.sum(w * f.z[:, 0]) / np.sum(w)
        step = StepInput(t[k] - t[k - 1], np.repeat(vel[:, k - 1], c, 0),
                         np.repeat(pos[:, k] - pos[:, k - 1], c, 0),
                         np.repeat(vel[:, k] - vel[:, k - 1], c, 0), z1_mix / f.z[:, 0])
        f.predict(step)
        res = f.update(np.repeat(y[:, k], c, 0), np.repeat(R[:, k], c, 0), np.ones(c, bool))
        logw = logw - 0.5 * (res.nis + res.log_det_2pi_S)
    w = np.exp(logw - logw.max())
    return w / w.sum(), f.z, f.P


def test_weights_are_the_components_own_likelihoods():
    """Weights w_c proportional to the prior weight times the product of the component's own
    predictive bearing likelihoods, normalised (a bank that ignores a component's likelihood
    or does not normalise fails), each component predicting with the mixture's angular
    process noise (a bank whose components keep their own fails); the mixture's mean and
    covariance are the weighted moments with the spread of the means (a bank without the
    spread term fails)."""
    t, y, R, pos, vel, zt = _inputs(1, duration=4.0)  # before the S-turn: components disagree
    cfg = TrackerConfig(**CALM)
    prior, cells = BearingsPrior(CALM["prior_range_m"], (20.0, 120.0)), MixtureCells(3, 4, 1)
    w_ref, zc, Pc = _components_by_hand(t, y, R, pos, vel, cfg, prior, cells)
    bank = MixtureBank(MscEkf(cfg.sigma_q), prune_weight=0.0)
    loop = TrackLoop(t, cfg, 1, BearingsStart(prior, cells), filt=bank, single_run=False)
    loop.run(y, R, pos, vel)
    mix = bank.components()
    w = np.exp(mix.logw[0])
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(w, w_ref, atol=1e-9)
    np.testing.assert_allclose(mix.z[0], zc, rtol=1e-9, atol=1e-15)
    # the moments, by hand
    zm = w @ zc
    d = zc - zm
    Pm = np.einsum("c,cij->ij", w, Pc) + np.einsum("c,ci,cj->ij", w, d, d)
    np.testing.assert_allclose(bank.z[0], zm, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(bank.P[0], Pm, rtol=1e-7, atol=1e-20)
    # ... and the spread of the means matters here (components disagree in 1/r)
    within = np.einsum("c,cij->ij", w, Pc)
    assert Pm[0, 0] > 1.5 * within[0, 0]


def test_mixture_covariance_against_sampling():
    """Samples of the mixture (component by weight, then its Gaussian) have the bank's mean
    and covariance."""
    t, y, R, pos, vel, zt = _inputs(1, duration=3.0)
    cfg = TrackerConfig(**CALM)
    bank = cfg.make_bank()
    loop = TrackLoop(t, cfg, 1, _start(MixtureCells(5, 6, 1)), filt=bank, single_run=False)
    loop.run(y, R, pos, vel)
    mix = bank.components()
    w = np.exp(mix.logw[0])
    rng = np.random.default_rng(4)
    which = rng.choice(w.size, size=400_000, p=w / w.sum())
    xs = np.empty((which.size, 6))
    for c in range(w.size):
        sel = which == c
        if sel.any():
            xs[sel] = rng.multivariate_normal(mix.z[0, c], mix.P[0, c], size=sel.sum())
    sd = np.sqrt(np.diag(bank.P[0]))
    np.testing.assert_allclose(xs.mean(0), bank.z[0], atol=0.01 * sd.max())
    np.testing.assert_allclose(xs.std(0), sd, rtol=0.01)


def test_pruned_components_go_and_the_heaviest_stays():
    t, y, R, pos, vel, zt = _inputs(1, duration=14.0)
    cfg = TrackerConfig(**CALM)
    counts = []
    for prune in (0.0, 1e-3, 0.4):
        bank = MixtureBank(MscEkf(cfg.sigma_q), prune_weight=prune)
        loop = TrackLoop(t, cfg, 1, _start(), filt=bank, single_run=False)
        n = []
        for k in range(len(t)):
            loop.step(y[:, k], R[:, k], pos[:, k], vel[:, k])
            n.append(int(bank.live_components[0]))
            w = np.exp(bank.components().logw[0, :n[-1]])
            assert k == 0 or np.all(w >= prune) or n[-1] == 1  # pruned after each update
        counts.append(n)
    assert counts[0][-1] == 16  # nothing pruned
    assert counts[1][-1] < 16 and min(counts[2]) >= 1
    assert loop.result().live[0].all()


def test_a_run_does_not_depend_on_its_batch_mates():
    """A run tracked alone and in a batch whose other runs keep more components (a wider
    bank) gives the same bits."""
    t, y, R, pos, vel, zt = _inputs(3)
    y[1, 20:40] = np.nan  # a batch-mate with a gap and another start
    y[2] += 2e-4  # and one with other bearings
    cfg = TrackerConfig(**CALM)
    batch = track_batch(t, y, R, pos, vel, cfg, start=_start(), single_run=False)
    alone = track_batch(t, y[:1], R[:1], pos[:1], vel[:1], cfg, start=_start(),
                        single_run=False)
    for name in ("z", "P", "nis"):
        assert np.array_equal(getattr(batch, name)[:1], getattr(alone, name), equal_nan=True)
    k = len(t)
    a, b = batch.components.for_run(0, k), alone.components.for_run(0, k)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.z, b.z)


def test_a_run_starting_while_a_batch_mate_updates_keeps_its_whole_prior():
    """A run whose track starts at a frame where a batch-mate takes a bearing: its start's
    components under the prune weight (the prior's near range cells) are kept until its own
    first update, as when it is tracked alone (pruning only where a bearing was used)."""
    t, y, R, pos, vel, zt = _inputs(2)
    y[1, :15] = np.nan  # run 1 starts at 1.5 s, while run 0 is being updated
    cfg = TrackerConfig(**CALM)
    start = BearingsStart(BearingsPrior((50.0, 5000.0), (20.0, 120.0)), MixtureCells(16, 4, 1))
    assert np.exp(start(np.arange(1), 0, y[1, 15:16], R[1, 15:16], vel[1, 15:16],
                        None).logw).min() < cfg.mixture_prune_weight
    batch = track_batch(t, y, R, pos, vel, cfg, start=start, single_run=False)
    alone = track_batch(t, y[1:], R[1:], pos[1:], vel[1:], cfg, start=start, single_run=False)
    k = len(t)
    a, b = batch.components.for_run(1, k), alone.components.for_run(0, k)
    assert np.count_nonzero(a.index == 15) == 64  # every cell at the start
    assert np.array_equal(a.index, b.index) and np.array_equal(a.z, b.z)
    for name in ("z", "P", "nis"):
        assert np.array_equal(getattr(batch, name)[1:], getattr(alone, name), equal_nan=True)


def test_mixture_p_lowc_is_the_weighted_sum_against_brute_force():
    """p_lowc of a mixture step against brute-force sampling of the mixture (component by
    weight, then its Gaussian, DAIDALUS's predicate on a time grid), where the components
    disagree: the heaviest component's alone is far from it."""
    t, y, R, pos, vel, zt = _inputs(1, duration=3.0, alpha_deg=0.0, beta_deg=0.0)
    cfg = TrackerConfig(**CALM)
    res = track_batch(t, y, R, pos, vel, cfg, start=_start(MixtureCells(6, 8, 1)),
                      single_run=False)
    k = 20
    comp = res.components.for_run(0, len(t))
    rows = comp.index == k
    w = np.exp(comp.logw[rows])
    zc, Pc = comp.z[rows], comp.P[rows]
    cfg_daa = daa.DaaConfig(samples=512)
    out = daa.assess(t[k:k + 1], res.z[:, k:k + 1], res.P[:, k:k + 1], res.live[:, k:k + 1],
                     cfg_daa, type(comp)(np.zeros(rows.sum(), np.int64), comp.logw[rows], zc,
                                         Pc))
    p_ref, se = brute_force_mixture(w, zc, Pc, cfg_daa.volume, 60.0, 20000,
                                    np.random.default_rng(8))
    assert 0.05 < p_ref < 0.95  # an open case
    assert abs(out.p_lowc[0, 0] - p_ref) <= 4 * se + 0.02
    heaviest = daa.assess([0.0], zc[None, [np.argmax(w)]], Pc[None, [np.argmax(w)]],
                          np.ones((1, 1), bool), cfg_daa)
    assert abs(heaviest.p_lowc[0, 0] - p_ref) > 4 * se + 0.05


def test_mixture_cpa_spread_is_the_weighted_percentile_of_all_samples():
    """The 16th/84th percentiles of a two-component mixture against numpy's weighted
    percentile of the same pooled samples."""
    rng = np.random.default_rng(2)
    t, y, R, pos, vel, zt = _inputs(1, duration=3.0)
    res = track_batch(t, y, R, pos, vel, TrackerConfig(**CALM), start=_start(MixtureCells(3, 2, 1)),
                      single_run=False)
    comp = res.components.for_run(0, len(t))
    rows = np.flatnonzero(comp.index == 25)[:2]
    logw = np.log(np.array([0.3, 0.7]))
    cfg_daa = daa.DaaConfig(samples=64)
    steps = type(comp)(np.zeros(2, np.int64), logw, comp.z[rows], comp.P[rows])
    out = daa.assess([0.0], res.z[:, 25:26], res.P[:, 25:26], np.ones((1, 1), bool), cfg_daa,
                     steps)
    xi = daa.standard_normal_points(64)
    # Samples in proportion to the weights: 0.3 x 64 -> 16 points, 0.7 x 64 -> 32 (powers of 2,
    # at least 8)
    pooled_tc, pooled_hmd, wts = [], [], []
    for c, count in enumerate((16, 32)):
        _, _, tc, hmd, _ = daa._kernel(comp.z[rows[c:c + 1]], comp.P[rows[c:c + 1]], cfg_daa,
                                       xi[:count])
        pooled_tc.append(tc[0])
        pooled_hmd.append(hmd[0])
        wts.append(np.full(count, np.exp(logw[c]) / count))
    wts = np.concatenate(wts)
    for got_lo, got_hi, v in ((out.hmd_lo, out.hmd_hi, np.concatenate(pooled_hmd)),
                              (out.t_cpa_lo, out.t_cpa_hi, np.concatenate(pooled_tc))):
        for got, q in ((got_lo, 0.16), (got_hi, 0.84)):
            ref = np.quantile(v, q, weights=wts, method="inverted_cdf")
            assert got[0, 0] == ref
    del rng


@pytest.mark.parametrize("flt", ["msc-ekf", "imm"])
def test_one_run_compiled_bank_equals_the_batched_bank(flt):
    """One run's bank through tracker.single (compiled) against the batched MixtureBank: the
    same components kept, estimates equal to rounding."""
    pytest.importorskip("numba")
    t, y, R, pos, vel, zt = _inputs(1, duration=12.0)
    cfg = TrackerConfig(filter=flt, **CALM)
    start = _start(MixtureCells(8, 6, 1))
    a = track_batch(t, y, R, pos, vel, cfg, start=start, single_run=False)
    b = track_batch(t, y, R, pos, vel, cfg, start=start, single_run=True)
    sd = np.sqrt(np.diagonal(a.P, axis1=-2, axis2=-1))
    assert np.nanmax(np.abs(a.z - b.z) / sd) < 1e-8
    # the covariance too (the spread of the means in it), in units of its own sigmas
    assert np.nanmax(np.abs(a.P - b.P) / (sd[..., :, None] * sd[..., None, :])) < 1e-8
    assert np.array_equal(a.components.index, b.components.index)
    np.testing.assert_allclose(b.components.logw, a.components.logw, atol=1e-8)
    np.testing.assert_allclose(b.model_probabilities, a.model_probabilities, atol=1e-9)
    assert a.tracks == b.tracks


@pytest.mark.parametrize("compiled", [False, True])
def test_a_mixture_on_the_azimuth_seam(compiled):
    """Components either side of +-180 deg: the mixture's azimuth is their weighted mean
    unwrapped about the first (180 deg, not 0) and its covariance the weighted covariances
    plus the spread of the unwrapped means, in the batched and the compiled bank alike."""
    if compiled:
        pytest.importorskip("numba")
    rng = np.random.default_rng(4)
    c = 3
    z = np.zeros((1, c, 6))
    z[0, :, 0] = 1.0 / np.array([2000.0, 2600.0, 3300.0])
    z[0, :, 1] = [np.pi - 2e-3, -np.pi + 1e-3, np.pi - 1e-3]
    z[0, :, 2] = [0.01, 0.012, 0.008]
    z[0, :, 3:] = rng.normal(0.0, 0.02, (c, 3))
    A = rng.normal(0.0, 1.0, (c, 6, 6))
    P = (A @ np.swapaxes(A, -1, -2) + 6 * np.eye(6)) * np.array(
        [1e-5, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])[:, None] * 1e-5
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    w = np.array([0.5, 0.3, 0.2])
    zu = z[0].copy()
    zu[:, 1] = [np.pi - 2e-3, np.pi + 1e-3, np.pi - 1e-3]  # unwrapped by hand
    mean = w @ zu
    d = zu - mean
    cov = np.einsum("c,cij->ij", w, P) + np.einsum("c,ci,cj->ij", w, d, d)
    mean[1] = mean[1] - 2 * np.pi if mean[1] > np.pi else mean[1]
    bank = MixtureBank(MscEkf(1e-4))
    if compiled:
        from tracker.single import SingleRunBank

        bank = SingleRunBank(bank)
    bank.initialise(z, P[None], logw=np.log(w)[None])
    np.testing.assert_allclose(bank.z[0], mean, rtol=1e-12, atol=1e-15)
    assert abs(bank.z[0, 1]) > 3.1
    np.testing.assert_allclose(bank.P[0], cov, rtol=1e-10, atol=1e-22)
    assert cov[1, 1] > 1.5 * np.einsum("c,c->", w, P[:, 1, 1])  # the spread matters here


def test_a_coasted_track_restarts_from_its_own_widened_prediction():
    """After the S-turn the range is known; the target is lost 11-14 s (the track ends after
    2 s). The next track starts from the first track's prediction, widened, not from the
    prior: its range error is small at once, and its first bearing is an update."""
    t, y, R, pos, vel, zt = _inputs(1, duration=20.0)
    y[0, (t > 11.0) & (t < 14.0)] = np.nan
    res = track_batch(t, y, R, pos, vel, TrackerConfig(**CALM), start=_start(MixtureCells(8, 6, 1)))
    assert [tr["end_reason"] for tr in res.tracks[0]] == ["no-measurement", ""]
    k = int(np.flatnonzero(res.track_id[0] == 1)[0])
    rrel = np.abs(1.0 / res.z[0, k, 0] * zt[k, 0] - 1.0)
    assert rrel < 0.03  # the prior's own mean is tens of per cent off
    assert np.isfinite(res.nis[0, k])  # the restart's bearing was used as an update


def test_a_track_lost_for_longer_than_the_restart_gap_starts_from_the_prior():
    """Lost for 15 s (11-26 s), the target comes back: a prediction that old has lost what its
    bearings told, so the new track starts from the prior at its first bearing (every cell,
    that bearing not an update), not from the prediction."""
    from tracker.track import RESTART_PREDICTION_MAX_S

    t, y, R, pos, vel, zt = _inputs(1, duration=30.0)
    gap = (t > 11.0) & (t < 26.0)
    assert 15.0 - 2.0 > RESTART_PREDICTION_MAX_S  # the track ends 2 s into the gap
    y[0, gap] = np.nan
    cells = MixtureCells(8, 6, 1)
    res = track_batch(t, y, R, pos, vel, TrackerConfig(**CALM), start=_start(cells))
    assert [tr["end_reason"] for tr in res.tracks[0]] == ["no-measurement", ""]
    k = int(np.flatnonzero(res.track_id[0] == 1)[0])
    assert np.isnan(res.nis[0, k])  # the prior's angles, not an update
    assert res.components.counts(1, len(t))[0, k] == cells.components


def test_a_diverged_track_does_not_restart_the_same_way():
    """A 10 deg/s target S-turn (8-14 s) breaks the CV bank; the next track re-runs the
    bearings with a maneuvering target's process noise over the updates that broke it and
    follows the turn (no loop of restarts that diverge alike): after it the range is within
    10 % in every run."""
    t, y, R, pos, vel, zt = _inputs(6, duration=25.0, target_turn=target_s_turn(10.0, 8.0, 6.0))
    res = track_batch(t, y, R, pos, vel, TrackerConfig(**CALM), start=_start(MixtureCells(8, 6, 1)))
    started, diverged = res.track_counts()
    assert diverged.sum() >= 1  # the turn does break the CV model
    assert diverged.max() <= 2
    assert res.live[:, -1].all()
    k = np.searchsorted(t, 20.0)
    assert np.max(np.abs(zt[k:, 0] / res.z[:, k:, 0] - 1.0)) < 0.1


def test_the_bearings_start_is_calibrated_on_truths_drawn_from_its_prior():
    """Truths drawn from the prior itself (range, speed, heading, climb, and the first bearing's
    noise): the NEES of the start's mixture mean and covariance averages 6 (the mixture's
    moments are the prior's, so E[NEES] = tr(P^-1 P) whatever its shape)."""
    from tracker import metrics
    from tracker.msc import cartesian_to_msc

    rng = np.random.default_rng(6)
    prior = BearingsPrior(speed_mps=(20.0, 120.0))
    y_true = np.array([0.4, -0.05])
    R = np.diag([1e-6, 1e-6])
    v_own = np.array([50.0, 0.0, 0.0])
    n = 20000
    x = prior.sample(rng, n, y_true, np.zeros((2, 2)), v_own)  # truths at the true bearing
    y = y_true + rng.multivariate_normal(np.zeros(2), R, size=n)  # the first bearings
    start = BearingsStart(prior, MixtureCells(16, 8, 1))
    mix = start(np.arange(n), 0, y, np.broadcast_to(R, (n, 2, 2)), np.broadcast_to(v_own, (n, 3)),
                None)
    bank = MixtureBank(MscEkf())
    bank.initialise(mix.z, mix.P, logw=mix.logw)
    err = metrics.state_error(bank.z, cartesian_to_msc(x))
    nees = metrics.nees(err[:, None], bank.P[:, None])[:, 0]
    se = nees.std() / np.sqrt(n)
    assert abs(nees.mean() - 6.0) < 4 * se, (nees.mean(), se)


def test_a_coasting_run_does_not_depend_on_whether_a_batch_mate_took_a_bearing():
    """With the tracker's defaults: a run without bearings for 1.5 s while its bank still holds
    many components, tracked next to a batch-mate that has none then either (no update in those
    steps) and next to one that has them (an update of the others in every step), gives the
    same bits (its weights are not normalised again in a step it took no bearing)."""
    t, y, R, pos, vel, zt = _inputs(3, duration=10.0)
    y[0, 40:55] = np.nan  # the run: coasting from 4 s to 5.5 s
    y[1, 40:55] = np.nan  # a batch-mate coasting with it
    y[2, :2] = np.nan  # one that starts later and takes bearings throughout
    cfg = TrackerConfig()
    start = BearingsStart(cfg.bearings_prior(), cfg.mixture_cells())
    quiet = track_batch(t, y[:2], R[:2], pos[:2], vel[:2], cfg, start=start)
    busy = track_batch(t, y[[0, 2]], R[[0, 2]], pos[[0, 2]], vel[[0, 2]], cfg, start=start)
    assert quiet.live[0, 40:55].all() and not quiet.updated[:, 40:55].any()
    assert busy.updated[1, 40:55].all()
    for name in ("z", "P", "nis", "model_probabilities"):
        assert np.array_equal(getattr(quiet, name)[0], getattr(busy, name)[0],
                              equal_nan=True), name


@pytest.mark.parametrize("flt", ["msc-ekf", "imm"])
def test_a_run_of_one_component_has_its_bits_in_a_wider_bank(flt):
    """A run holding one component reports that component's estimate bit for bit, whether its
    bank is one slot wide (alone) or wider (a batch-mate holding more): no wrap of its azimuth
    nor symmetrisation that a bank of one does not do."""
    rng = np.random.default_rng(2)
    cfg = TrackerConfig(filter=flt)
    z0 = np.column_stack([1.0 / rng.uniform(500, 5000, (2, 5)).ravel(),
                          rng.uniform(-3, 3, 10), rng.normal(0, 0.1, 10),
                          rng.normal(0, 0.02, (10, 3))]).reshape(2, 5, 6)
    A = rng.normal(0, 1, (2, 5, 6, 6))
    P0 = A @ np.swapaxes(A, -1, -2) * 1e-6 + np.eye(6) * 1e-8
    logw = np.log(rng.uniform(0.1, 1.0, (2, 5)))
    logw[0, 1:] = -np.inf  # run 0: one component
    wide, alone = cfg.make_bank(), cfg.make_bank()
    wide.initialise(z0, P0, logw=logw)
    alone.initialise(z0[:1, :1], P0[:1, :1], logw=logw[:1, :1])
    assert wide.width == 5 and alone.width == 1
    step = StepInput(0.1, np.array([[50.0, 0.0, 0.0]] * 2), np.array([[5.0, 0.0, 0.0]] * 2),
                     np.zeros((2, 3)))
    for bank, rows in ((wide, slice(0, 2)), (alone, slice(0, 1))):
        bank.predict(StepInput(step.dt, step.own_velocity[rows], step.own_displacement[rows],
                               step.own_velocity_change[rows]))
    assert np.array_equal(wide.z[0], alone.z[0]) and np.array_equal(wide.P[0], alone.P[0])
    assert np.array_equal(wide.model_probabilities[0], alone.model_probabilities[0])
    assert np.array_equal(wide.model_states[0], alone.model_states[0])
