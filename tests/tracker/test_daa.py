"""tracker.daa against independent, straightforward implementations: DAIDALUS's well-clear
predicate evaluated on a fine time grid, brute-force sampling from the track's Gaussian, scipy's
Sobol points, hand-made alert and score cases."""

import numpy as np
import pytest

from tests.tracker.daa_reference import grid_loss, msc_samples_to_cartesian, violates
from tests.tracker.encounters import encounter, level_bearings
from tracker import daa
from tracker.track import TrackerConfig, track_batch

FT = 0.3048


def brute_force(z, P, vol, horizon, n, rng, dt=0.1):
    """Probability of a violation within the horizon: n Gaussian samples, each on a time grid;
    samples with 1/r <= 0 are no conflict. Also the samples' CPA (t, hmd)."""
    zs = rng.multivariate_normal(z, P, size=n)
    ok = zs[:, 0] > 0
    x = msc_samples_to_cartesian(zs[ok])
    hit = np.isfinite(grid_loss(x, vol, horizon, dt))
    p = hit.sum() / n
    return p, np.sqrt(max(p * (1 - p), 1e-12) / n)


def random_states(rng, n, scale_m=700.0, height_m=140.0):
    """Straight-line relative states around a volume's scale, many of them grazing."""
    pos = rng.normal(0, 2 * scale_m, (n, 3))
    pos[:, 2] = rng.normal(0, 2 * height_m, n)
    vel = -pos / rng.uniform(5.0, 60.0, (n, 1)) + rng.normal(0, 0.03 * scale_m, (n, 3))
    vel[:, 2] = rng.normal(0, 0.04 * height_m, n)
    vel[: n // 10, :2] = 0.0  # no horizontal motion
    vel[n // 10: n // 5, 2] = 0.0  # level
    return np.concatenate([pos, vel], 1)


# ---------------------------------------------------------------- exact intervals


@pytest.mark.parametrize("name", list(daa.VOLUMES))
def test_loss_interval_matches_daidalus_predicate_on_a_fine_grid(name):
    vol = daa.VOLUMES[name]
    rng = np.random.default_rng(3)
    x = random_states(rng, 2000, vol.dthr_m, vol.zthr_m)
    dt = 0.02
    t_in, t_out = daa.loss_interval(x, vol, 60.0)
    grid = grid_loss(x, vol, 60.0, dt)
    found = np.isfinite(t_in)
    # Same verdict except where the violation is shorter than the grid step (grazing).
    differ = found != np.isfinite(grid)
    assert np.all((t_out - t_in)[differ & found] < dt)
    assert differ.sum() <= 3
    both = found & np.isfinite(grid)
    assert both.sum() > 300 and (~found).sum() > 300  # hits and misses both
    # The grid sees the first violation at most one step late.
    assert np.all(grid[both] - t_in[both] >= -1e-9)
    assert np.all(grid[both] - t_in[both] <= dt + 1e-9)
    # And the violation holds throughout (t_in, t_out): check the midpoints.
    mid = 0.5 * (t_in + t_out)
    p = x[:, :3] + x[:, 3:] * np.where(found, mid, 0.0)[:, None]
    inside = violates(p[:, :2], x[:, 3:5], -p[:, 2], -x[:, 5], vol.dthr_m, vol.zthr_m,
                      vol.tthr_s)
    assert np.all(inside[found])


def test_cooperative_volume_starts_before_the_disc_by_the_tau_threshold():
    """Head-on at 100 m/s closing, co-altitude: the disc (4000 ft) is entered 4000 ft before
    CPA; modified tau <= 35 s moves the entry to t* - (35 + sqrt(35^2 + 4 D^2)) / 2."""
    v = 100.0
    x = np.array([[10000.0, 0, 0, -v, 0, 0]])
    vol = daa.VOLUMES["do365"]
    t_in, t_out = daa.loss_interval(x, vol, 200.0)
    half = vol.dthr_m / v
    assert t_out[0] == pytest.approx(100.0 + half)
    assert t_in[0] == pytest.approx(100.0 - (35.0 + np.sqrt(35.0**2 + 4 * half**2)) / 2)
    # tau_mod at t_in is exactly 35 s
    s = 10000.0 - v * t_in[0]
    assert (vol.dthr_m**2 - s * s) / (-s * v) == pytest.approx(35.0)
    t_nc, _ = daa.loss_interval(x, daa.VOLUMES["do365-noncoop"], 200.0)
    assert t_nc[0] == pytest.approx(100.0 - 2200 * FT / v)


def test_closest_approach_of_a_straight_line():
    # 2 km north, closing at 100 m/s, drifting 10 m/s east, 50 m below, climbing 1 m/s
    x = np.array([[2000.0, 0.0, 50.0, -100.0, 10.0, -1.0]])
    tc, hmd, vmd = daa.closest_approach(x, 60.0)
    t_star = 2000 * 100 / (100**2 + 10**2)
    assert tc[0] == pytest.approx(t_star)
    assert hmd[0] == pytest.approx(np.hypot(2000 - 100 * t_star, 10 * t_star))
    assert vmd[0] == pytest.approx(-50.0 + t_star)  # positive = intruder above
    tc, _, _ = daa.closest_approach(x, 10.0)
    assert tc[0] == 10.0  # clamped to the look-ahead
    tc, hmd, _ = daa.closest_approach(-x * [1, 1, 1, -1, -1, -1], 60.0)
    assert tc[0] == 0.0 and hmd[0] == pytest.approx(2000.0)  # diverging: now


@pytest.mark.parametrize("name", ["do365-noncoop", "do365"])
def test_g_star_is_the_range_threshold_of_the_exact_interval(name):
    """A unit-range trajectory violates the volume within [0, T] at range r exactly when
    1/r >= G*: bisection on r with the interval test finds the same threshold."""
    vol = daa.VOLUMES[name]
    rng = np.random.default_rng(5)
    x = random_states(rng, 400, vol.dthr_m, vol.zthr_m)
    r = np.linalg.norm(x[:, :3], axis=1)
    unit = x / r[:, None]
    s, v, h, hz = unit[:, :2], unit[:, 3:5], -unit[:, 2], -unit[:, 5]
    ts, bb, m2 = daa._t_star(s, v)
    g = daa._g_star(ts, bb, m2, h, hz, vol, 60.0)
    lo, hi = np.full(len(x), 1e-3), np.full(len(x), 1e7)  # ranges: violating / not
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        hit = np.isfinite(daa.loss_interval(unit * mid[:, None], vol, 60.0)[0])
        lo, hi = np.where(hit, mid, lo), np.where(hit, hi, mid)
    np.testing.assert_allclose(1.0 / lo, g, rtol=1e-6, atol=1e-12)


# ---------------------------------------------------------------- probabilities vs sampling


@pytest.fixture(scope="module")
def track_states():
    """Estimates and covariances of real tracks (thesis-A-like, collision course, a 5 deg
    drift) before the S-turn, during it and after."""
    out = []
    for alpha, beta in ((2.0, -2.0), (0.0, 0.0), (5.0, 0.0)):
        t, pu, vu, _, zt = encounter(duration=12.0, alpha_deg=alpha, beta_deg=beta)
        y, R = level_bearings(zt, np.random.default_rng(11))
        cfg = TrackerConfig(p_init="P2")
        res = track_batch(t, y, R, pu[None], vu[None], cfg, [3300.0], [160.0],
                          cfg.initial_covariance(3000.0, 150.0, 100.0))
        for k in (30, 50, 70):
            out.append((f"alpha {alpha} beta {beta} t {t[k]:.0f}", res.z[0, k], res.P[0, k]))
    return out


@pytest.mark.parametrize("name", ["do365-noncoop", "do365", "nmac"])
def test_probability_against_brute_force_sampling(track_states, name):
    vol = daa.VOLUMES[name]
    rng = np.random.default_rng(17)
    z = np.stack([s[1] for s in track_states])[None]
    P = np.stack([s[2] for s in track_states])[None]
    live = np.ones(z.shape[:2], bool)
    fine = daa.assess(np.zeros(z.shape[1]), z, P, live, daa.DaaConfig(well_clear=name,
                                                                       samples=512))
    default = daa.assess(np.zeros(z.shape[1]), z, P, live, daa.DaaConfig(well_clear=name))
    open_states = 0
    for j, (label, zj, Pj) in enumerate(track_states):
        p_ref, se = brute_force(zj, Pj, vol, 60.0, 10000, rng)
        open_states += 0.02 < p_ref < 0.98
        assert abs(fine.p_lowc[0, j] - p_ref) <= 4 * se + 0.015, label
        assert abs(default.p_lowc[0, j] - p_ref) <= 4 * se + 0.09, label
        if name == "nmac":
            assert fine.p_nmac[0, j] == fine.p_lowc[0, j]
    assert open_states >= 3  # the check is not all zeros and ones


def test_p_nmac_against_brute_force_and_below_p_lowc(track_states):
    rng = np.random.default_rng(23)
    z = np.stack([s[1] for s in track_states])[None]
    P = np.stack([s[2] for s in track_states])[None]
    live = np.ones(z.shape[:2], bool)
    res = daa.assess(np.zeros(z.shape[1]), z, P, live, daa.DaaConfig(samples=512))
    assert np.all(res.p_nmac <= res.p_lowc + 1e-12)
    for j, (label, zj, Pj) in enumerate(track_states[:4]):
        p_ref, se = brute_force(zj, Pj, daa.NMAC, 60.0, 10000, rng)
        assert abs(res.p_nmac[0, j] - p_ref) <= 4 * se + 0.015, label


@pytest.mark.parametrize("j", [2, 8])  # after the S-turn: finite spreads
def test_cpa_spread_against_sampling(track_states, j):
    """The 16th/84th percentiles of the predicted CPA (time, horizontal and vertical miss)
    against brute-force samples' ones, within 5 % of the samples' 16-84 width (the 10th/90th
    are 13-15 % of it away)."""
    rng = np.random.default_rng(29)
    label, zj, Pj = track_states[j]
    res = daa.assess([0.0], zj[None, None], Pj[None, None], np.ones((1, 1), bool),
                     daa.DaaConfig(samples=512))
    zs = rng.multivariate_normal(zj, Pj, 40000)
    x = msc_samples_to_cartesian(zs[zs[:, 0] > 0])
    vv = np.sum(x[:, 3:5] ** 2, 1)
    tc = np.clip(-np.sum(x[:, :2] * x[:, 3:5], 1) / vv, 0, 60)
    hmd = np.linalg.norm(x[:, :2] + x[:, 3:5] * tc[:, None], axis=1)
    vmd = -(x[:, 2] + x[:, 5] * tc)  # positive: the intruder above
    for lo, hi, samples in ((res.t_cpa_lo, res.t_cpa_hi, tc), (res.hmd_lo, res.hmd_hi, hmd),
                            (res.vmd_lo, res.vmd_hi, vmd)):
        ref_lo, ref_hi = np.percentile(samples, [16, 84])
        width = ref_hi - ref_lo
        assert width > 0
        assert abs(lo[0, 0] - ref_lo) < 0.05 * width, label
        assert abs(hi[0, 0] - ref_hi) < 0.05 * width, label


@pytest.mark.parametrize("m", [2, 7, 32, 33, 512])
def test_percentiles_are_numpys_inverted_cdf(m):
    """The spread's order statistics are numpy's "inverted_cdf" percentiles, exactly (infinite
    misses included)."""
    from tracker.daa import SPREAD_PERCENTILES, _percentiles

    rng = np.random.default_rng(m)
    x = rng.normal(size=(3, 4, m))
    x[0, 0, : m // 3] = np.inf
    got = _percentiles(x, SPREAD_PERCENTILES)
    for q, g in zip(SPREAD_PERCENTILES, got, strict=True):
        np.testing.assert_array_equal(g, np.percentile(x, q, axis=-1, method="inverted_cdf"))


def test_results_do_not_depend_on_the_batch():
    """Same state, same bits: a run assessed alone or among others, in any order."""
    rng = np.random.default_rng(1)
    t, pu, vu, _, zt = encounter(duration=12.0)
    y, R = level_bearings(zt, rng, n_runs=3)
    cfg = TrackerConfig()
    res = track_batch(t, y, R, np.broadcast_to(pu, (3,) + pu.shape),
                      np.broadcast_to(vu, (3,) + vu.shape), cfg, 3300.0, 160.0,
                      cfg.initial_covariance(3000.0, 150.0, 100.0))
    together = daa.assess(t, res.z, res.P, res.live)
    for i in (2, 0):
        alone = daa.assess(t, res.z[i:i + 1], res.P[i:i + 1], res.live[i:i + 1])
        for f in ("p_lowc", "p_nmac", "hmd_lo", "t_cpa", "vmd_hi"):
            np.testing.assert_array_equal(getattr(alone, f)[0], getattr(together, f)[i])


def test_sobol_points_are_scipys():
    from scipy.stats import qmc

    mine = daa.sobol_integers(256) / 2.0**daa._SOBOL_BITS
    np.testing.assert_array_equal(mine, qmc.Sobol(6, scramble=False).random(256))
    xi = daa.standard_normal_points(64)
    assert np.all(np.isfinite(xi)) and abs(xi.mean()) < 0.05 and abs(xi.std() - 1) < 0.05


def test_not_live_steps_give_nothing():
    z = np.tile([1 / 3000.0, 0, 0, -0.05, 0, 0], (1, 3, 1))
    P = np.broadcast_to(np.diag([1e-10, 1e-8, 1e-8, 1e-6, 1e-8, 1e-8]), (1, 3, 6, 6))
    live = np.array([[True, False, True]])
    res = daa.assess([0.0, 0.1, 0.2], z, P, live)
    assert np.isnan(res.p_lowc[0, 1]) and np.isfinite(res.p_lowc[0, [0, 2]]).all()
    assert res.p_lowc[0, 0] == pytest.approx(1.0)  # a collision course, 3 km, 20 s


# ---------------------------------------------------------------- alerts, truth, scores


def test_alert_needs_confirmed_steps_and_a_gap_breaks_it():
    p = np.array([[0.6, 0.7, np.nan, 0.5, 0.9, 0.8, 0.1, 0.95],
                  [0.2, 0.49, 0.6, 0.6, 0.2, 0.3, 0.4, 0.45]])
    al = daa.alerts(p, 0.5, 3)
    assert al[0].tolist() == [False, False, False, False, False, True, False, False]
    assert not al[1].any()
    t = np.arange(8) * 0.1
    at = daa.first_time(al, t)
    assert at[0] == pytest.approx(0.5) and np.isnan(at[1])
    assert daa.alerts(p, 0.5, 1)[0].tolist() == [True, True, False, True, True, True, False,
                                                   True]


def test_truth_loss_found_between_samples():
    """A head-on truth at 150 m/s sampled at 1 Hz: the NMAC cylinder (500 ft) is entered at
    (3000 - 152.4) / 150 s, between two samples."""
    t = np.arange(0.0, 25.0, 1.0)
    x = np.zeros((1, len(t), 6))
    x[0, :, 0] = 3000.0 - 150.0 * t
    x[0, :, 3] = -150.0
    in_loss, start = daa.truth_losses(x, t, daa.NMAC)
    first = np.flatnonzero(in_loss[0])[0]
    assert start[0, first] == pytest.approx((3000.0 - 500 * FT) / 150.0)
    ahead = daa.loss_ahead(start, t, 10.0)
    assert ahead[0, 9] and not ahead[0, 8]  # 18.98 s is within 10 s of 9 s, not of 8 s
    # A miss 200 m to the side never enters it
    x[0, :, 1] = 200.0
    in_loss, _ = daa.truth_losses(x, t, daa.NMAC)
    assert not in_loss.any()


def test_alerting_figures():
    lowc = [True, True, True, False, False]
    start = [10.0, 12.0, 8.0, np.nan, np.nan]
    alert = [4.0, np.nan, 9.0, 3.0, np.nan]  # in time, missed, late (missed), false, quiet
    f = daa.alerting_figures(lowc, start, alert)
    assert f == {"runs": 5, "lowc_runs": 3, "alerted_runs": 3, "missed_alerts": 2,
                 "false_alerts": 1, "median_alert_lead_s": 6.0}


def _ramp_set():
    """Four runs on t = 0..9 s: two lose well clear at 8 s, two stay clear. p_lowc rises
    linearly to 0.9 in the losses and to 0.5 (run 3) and 0.2 (run 4) in the clear ones."""
    t = np.arange(10.0)
    p = np.stack([np.linspace(0, 0.9, 10), np.linspace(0, 0.9, 10),
                  np.linspace(0, 0.5, 10), np.linspace(0, 0.2, 10)])
    return t, p, np.array([True, True, False, False]), np.array([8.0, 8.0, np.nan, np.nan])


def test_the_operating_point_bounds_misses_then_ranks_false_alerts():
    sets = [_ramp_set(), _ramp_set()]
    # 0.1 alerts both clear runs falsely, 0.3 run 3 only, 0.6 neither; at 0.6 for 1 step the
    # losses alert at 6 s, 2 s ahead
    thr, m, f = daa.choose_operating_point(sets, [0.1, 0.3, 0.6, 0.95], [1, 4])
    assert (thr, m) == (0.6, 1)
    assert f["false_alerts"] == 0 and f["missed_alerts"] == 0 and f["runs"] == 8
    assert f["median_alert_lead_s"] == pytest.approx(2.0)
    # 0.6 for 4 steps confirms at 9 s, after the loss began: missed, so not chosen
    assert daa.pooled_alerting(sets, 0.6, 4)["missed_alerts"] == 4
    # with misses allowed, 0.95 (never alerts, no false alert) still loses to 0.6: the tie on
    # false alerts goes to the longer lead; a bound of 0 % keeps 0.95 out altogether
    assert daa.choose_operating_point(sets, [0.95, 0.6], [1], 1.0)[:2] == (0.6, 1)
    assert daa.choose_operating_point(sets, [0.95], [1]) is None


def test_weighted_reliability_weighs_runs():
    p = np.array([[0.15, 0.15, np.nan], [0.12, 0.18, 0.95]])
    o = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    rel = daa.weighted_reliability(p, o, [3.0, 1.0])
    # bin 0.1-0.2: run 0's two steps at weight 3, run 1's two at 1
    assert rel["count"][1] == 4
    assert rel["observed_frequency"][1] == pytest.approx(6.0 / 8.0)
    assert rel["mean_predicted"][1] == pytest.approx((3 * 0.3 + 0.30) / 8.0)
    assert rel["effective_steps"][1] == pytest.approx(8.0 ** 2 / 20.0)
    assert rel["count"][9] == 1 and rel["observed_frequency"][9] == 1.0
    assert np.isnan(rel["observed_frequency"][5]) and rel["count"][5] == 0
    # equal weights: DaaSums's bins
    plain = daa.DaaSums.from_arrays(p, o).finish()["reliability"]
    same = daa.weighted_reliability(p, o, [2.0, 2.0])
    np.testing.assert_allclose(same["observed_frequency"], plain["observed_frequency"])
    np.testing.assert_allclose(same["mean_predicted"], plain["mean_predicted"])


def test_daa_sums_add_up_and_score():
    rng = np.random.default_rng(2)
    p = rng.random((6, 20))
    p[0, 3] = np.nan
    o = rng.random((6, 20)) < p
    whole = daa.DaaSums.from_arrays(p, o).finish()
    parts = (daa.DaaSums.from_arrays(p[:2], o[:2]) + daa.DaaSums.from_arrays(p[2:], o[2:]))
    parts = parts.finish()
    np.testing.assert_allclose(parts["brier"], whole["brier"])
    ok = np.isfinite(p)
    assert whole["brier_all_steps"] == pytest.approx(np.mean((p[ok] - o[ok]) ** 2))
    rel = whole["reliability"]
    assert rel["count"].sum() == ok.sum()
    in_bin = ok & (p >= 0.3) & (p < 0.4)
    assert rel["observed_frequency"][3] == pytest.approx(o[in_bin].mean())
    assert rel["mean_predicted"][3] == pytest.approx(p[in_bin].mean())


def test_unit_trajectories_are_the_cartesian_state_over_range():
    rng = np.random.default_rng(8)
    z = np.column_stack([rng.uniform(1e-4, 1e-3, 200), rng.uniform(-3, 3, 200),
                         rng.uniform(-1.2, 1.2, 200), rng.normal(0, 0.05, 200),
                         rng.normal(0, 0.02, 200), rng.normal(0, 0.02, 200)])
    px, py, bx, by, q0, wq = daa._unit_trajectories(z[:, 1:].T)
    x = msc_samples_to_cartesian(z) * z[:, :1]
    np.testing.assert_allclose(np.column_stack([px, py, bx, by, q0, wq]),
                               x[:, [0, 1, 3, 4, 2, 5]] * [1, 1, 1, 1, -1, -1], atol=2e-7)


def test_second_half_of_the_samples_refines_open_states(track_states):
    """Where the first half leaves p open, the answer is the mean over the whole sample set,
    written out here from the kernel's pieces (no early exit)."""
    z = np.stack([s[1] for s in track_states])
    P = np.stack([s[2] for s in track_states])
    fast = daa.assess(np.zeros(len(z)), z[None], P[None], np.ones((1, len(z)), bool))
    xi = daa.standard_normal_points(daa.DEFAULT_SAMPLES)
    L = daa._conditional_factor(P)
    zs = z[:, daa._ORDER].T[:, :, None] + np.matmul(L, xi.T).transpose(1, 0, 2)
    mu = zs[5] - L[:, 5, 5, None] * xi[None, :, 5]
    px, py, bx, by, q0, wq = daa._unit_trajectories(zs[:5])
    ts, bb, m2 = daa._t_star(np.stack([px, py], -1), np.stack([bx, by], -1))
    g = daa._g_star(ts, bb, m2, q0, wq, daa.VOLUMES["do365-noncoop"], 60.0)
    from scipy.special import ndtr

    full = ndtr((mu - g) / L[:, 5, 5, None]).mean(axis=1)
    open_ = (full > 1e-3) & (full < 1 - 1e-3)
    assert open_.sum() >= 3
    # the compiled kernel's trigonometry is double precision, these pieces' single: 1e-6
    np.testing.assert_allclose(fast.p_lowc[0, open_], full[open_], rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.p_lowc[0], full, atol=1e-5)
