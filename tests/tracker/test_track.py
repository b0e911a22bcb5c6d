import numpy as np
import pytest

from tests.tracker.encounters import CALM, encounter, level_bearings
from tracker import metrics
from tracker.initialisation import prior_at_guess
from tracker.msc import cartesian_to_msc, msc_to_cartesian
from tracker.records import BearingRecord, load_record, save_record
from tracker.track import (
    END_COAST,
    END_DIVERGED,
    END_ELEVATION,
    HeadOnStart,
    TrackerConfig,
    track_batch,
    track_record,
)


def run(cfg, t, pu, vu, y, R):
    n = y.shape[0]
    P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)
    return track_batch(t, y, R, np.repeat(pu[None], n, 0), np.repeat(vu[None], n, 0), cfg,
                       3300.0, 160.0, P0)


def rrel_of(res, zt):
    return metrics.relative_range_error(res.z, zt[None])[0]


def test_closed_loop_noise_free_s_turn_range_error_shrinks_to_a_few_per_cent():
    """Straight-line target, platform right S-turn 5-9 s, exact bearings, dr = +300 m."""
    t, pu, vu, att, zt = encounter()
    y, R = level_bearings(zt)
    res = run(TrackerConfig(**CALM), t, pu, vu, y, R)
    rrel = rrel_of(res, zt)
    k = np.searchsorted(t, [4.9, 10.0, 12.0, 18.0])
    assert abs(rrel[k[0]]) > 0.05  # before the maneuver the 10 % initial error stands
    assert np.all(np.abs(rrel[k[1]:k[3]]) < 0.03)
    assert abs(rrel[k[2]]) < 0.02


def test_without_a_platform_maneuver_range_does_not_converge():
    t, pu, vu, att, zt = encounter(uav_turn=False)
    y, R = level_bearings(zt)
    rrel = rrel_of(run(TrackerConfig(**CALM), t, pu, vu, y, R), zt)
    assert np.all(np.abs(rrel[np.searchsorted(t, 5.0):np.searchsorted(t, 15.0)]) > 0.05)


def test_out_of_view_steps_only_predict_and_a_2s_gap_ends_the_track():
    t, pu, vu, att, zt = encounter(duration=16.0)
    y, R = level_bearings(zt)
    gap = (t > 5.95) & (t < 7.05)  # 1 s out of view: coasts
    lost = t > 10.0  # gone from 10 s: ends after 2 s
    y[0, gap | lost] = np.nan
    res = run(TrackerConfig(**CALM), t, pu, vu, y, R)
    assert res.live[0, gap].all() and not res.updated[0, gap].any()
    assert np.isnan(res.nis[0, gap]).all()
    assert res.end_reason == [END_COAST]
    assert 12.0 < res.end_time[0] <= 12.1 + 1e-9
    assert res.live[0, t <= 12.0].all() and not res.live[0, t > 12.1].any()


def test_track_ends_when_estimated_elevation_passes_80_deg():
    t = np.arange(0.0, 20.0, 0.1)
    rel_p = np.column_stack([np.full_like(t, 300.0), np.zeros_like(t), -100.0 - 100.0 * t])
    rel = np.column_stack([rel_p, np.tile([0.0, 0.0, -100.0], (len(t), 1))])
    zt = cartesian_to_msc(rel)
    pu = np.column_stack([50 * t, np.zeros_like(t), np.zeros_like(t)])
    vu = np.tile([50.0, 0, 0], (len(t), 1))
    y, R = level_bearings(zt)
    # the zero-LOS-rate start is far off: NIS would flag it
    cfg = TrackerConfig(health=False, **CALM)
    res = track_batch(t, y, R, pu[None], vu[None], cfg, 320.0, 100.0,
                      cfg.initial_covariance(320.0, 100.0, 100.0))
    assert res.end_reason == [END_ELEVATION]
    t_80 = t[np.argmax(np.abs(zt[:, 2]) > np.deg2rad(80.0))]
    assert abs(res.end_time[0] - t_80) < 0.3


def test_track_starts_at_the_first_bearing():
    t, pu, vu, att, zt = encounter(duration=5.0)
    y, R = level_bearings(zt, n_runs=2)
    y[1, :12] = np.nan
    res = run(TrackerConfig(**CALM), t, pu, vu, y, R)
    assert res.live[0].all()
    assert not res.live[1, :12].any() and res.live[1, 12:].all()
    np.testing.assert_allclose(res.z[1, 12, 1:3], y[1, 12], atol=1e-6)


def test_a_recorded_csv_tracks_as_the_arrays_do(tmp_path, rng):
    """The user's path: camera-frame bearings and navigation in a file, tracked by
    track_record, give the same estimates as the batch API fed level-frame arrays."""
    t, pu, vu, att, zt = encounter(duration=15.0)
    y, R = level_bearings(zt, rng)
    rec = BearingRecord(t=t, az=y[0, :, 0] - att[:, 2], el=y[0, :, 1], valid=True,
                        position=pu, velocity=vu, attitude=att, mounting=[0, 0, 0])
    save_record(rec, tmp_path / "flight.csv")
    cfg = TrackerConfig(filter="imm")
    res_file = track_record(load_record(tmp_path / "flight.csv"), cfg, 3300.0, 160.0,
                            start="thesis")
    P0 = cfg.initial_covariance(3300.0, 160.0, 160.0)
    res = track_batch(t, y, R, pu[None], vu[None], cfg, 3300.0, 160.0, P0)
    np.testing.assert_allclose(res_file.z, res.z, rtol=1e-9, atol=1e-12)


def test_same_inputs_same_bits(rng):
    t, pu, vu, att, zt = encounter(duration=10.0)
    y, R = level_bearings(zt, rng, n_runs=4)
    a = run(TrackerConfig(filter="imm"), t, pu, vu, y, R)
    b = run(TrackerConfig(filter="imm"), t, pu, vu, y, R)
    assert np.array_equal(a.z, b.z, equal_nan=True) and np.array_equal(a.P, b.P, equal_nan=True)
    # A run's result does not depend on which other runs share its batch...
    c = run(TrackerConfig(filter="imm"), t, pu, vu, y[2:4], R)
    assert np.array_equal(a.z[2:4], c.z, equal_nan=True)
    # ...and a batch of one (tracker.single, compiled) agrees with it to rounding.
    d = run(TrackerConfig(filter="imm"), t, pu, vu, y[2:3], R)
    np.testing.assert_allclose(d.z[0], a.z[2], rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------- track health


def test_a_cv_filter_on_a_turning_target_is_ended_as_diverged_and_restarts(rng):
    """The MSC-EKF's CV model cannot follow a 10 deg/s target S-turn from the left (thesis
    scenario B): without the health rule its range error runs away; with it the track ends
    as diverged and a new one starts on the next bearing."""
    from tests.tracker.encounters import target_s_turn

    t, pu, vu, att, zt = encounter(az0_deg=-30.0, alpha_deg=5.0, beta_deg=0.0, duration=18.0,
                                   target_turn=target_s_turn(10.0, direction="left"))
    y, R = level_bearings(zt, rng, n_runs=4)
    x_true = msc_to_cartesian(zt)

    def from_truth(sel, k, y_k, R_k, own_v, previous):  # a consistent start: the truth
        return zt[k][None].repeat(len(sel), 0), prior_at_guess(
            x_true[k][None].repeat(len(sel), 0), own_v, R_k, 300.0, 10.0, 0.04)
    from_truth.update_first_bearing = False

    def track(cfg):
        return track_batch(t, y, R, np.repeat(pu[None], 4, 0), np.repeat(vu[None], 4, 0), cfg,
                           start=from_truth)
    off = track(TrackerConfig(health=False, **CALM))
    assert np.nanmax(np.abs(rrel_of(off, zt)[np.searchsorted(t, 14.0):])) > 0.5
    assert all(len(tr) == 1 for tr in off.tracks)
    on = track(TrackerConfig(**CALM))
    for i in range(4):
        first = on.tracks[i][0]
        assert first["end_reason"] == END_DIVERGED and 8.0 < first["end_s"] < 16.0
        second = on.tracks[i][1]
        assert second["track_id"] == 1 and abs(second["start_s"] - first["end_s"] - 0.1) < 1e-9
        k = np.searchsorted(t, second["start_s"] + 1e-9) - 1
        assert on.track_id[i, k] == 1 and on.track_id[i, k - 1] == -1  # gap: the end step
    started, diverged = on.track_counts()
    assert (started >= 2).all() and (diverged >= 1).all()


def test_a_diverged_track_restarts_from_the_bearings_it_had():
    """A start 1000 m short with a confident P1 survives until the S-turn shows it wrong and
    the track ends as diverged at about 6 s. The next track starts from the bearings so far
    (the bearings prior at the first of the last 10 s, re-run over them, S-turn included):
    1 s later its range is within 2 %, where a restart from the prior at the next bearing
    alone is 15 % off. The start that failed (an oracle's, a guess) is never called again."""
    from tracker.initialisation import p1_covariance
    from tracker.track import ThesisStart

    t, pu, vu, att, zt = encounter(duration=12.0)
    y, R = level_bearings(zt, np.random.default_rng(1))
    calls = []

    class Counted(ThesisStart):
        def __call__(self, sel, *rest):
            calls.append(sel.tolist())
            return super().__call__(sel, *rest)

    errors = {}
    for buffer_s in (10.0, 0.0):
        calls.clear()
        start = Counted([2000.0], [150.0], p1_covariance(2000.0, 150.0, 100.0, 50.0, 2.0,
                                                         0.01, 1e-4, 1e-4))
        res = track_batch(t, y, R[None], pu[None], vu[None],
                          TrackerConfig(restart_buffer_s=buffer_s, **CALM), start=start)
        first, second = res.tracks[0]
        assert first["end_reason"] == END_DIVERGED and 5.0 < first["end_s"] < 8.0
        assert calls == [[0]]  # the restart took nothing from the start
        k = int(np.searchsorted(t, second["start_s"] + 1.0 - 1e-9))
        errors[buffer_s] = abs(rrel_of(res, zt)[k])
    assert errors[10.0] < 0.02 and errors[0.0] > 0.1


def test_a_consistent_track_is_not_flagged(rng):
    """50 runs of a consistent tracker (exact prior, CV target): no track ends diverged."""
    t, pu, vu, att, zt = encounter()
    y, R = level_bearings(zt, rng, n_runs=50)
    res = run(TrackerConfig(**CALM), t, pu, vu, y, R)
    assert all(len(tr) == 1 and tr[0]["end_reason"] != END_DIVERGED for tr in res.tracks)


def test_a_hole_in_the_record_ends_the_track_like_rows_without_bearings(rng):
    """The coast rule is by time: 3 s with no rows at all ends the track as 3 s of rows without
    bearings does; the next bearing starts track 1."""
    t, pu, vu, att, zt = encounter(duration=16.0)
    y, R = level_bearings(zt, rng)
    hole = (t > 6.0) & (t < 9.0)
    keep = ~hole
    rows = run(TrackerConfig(**CALM), t[keep], pu[keep], vu[keep], y[:, keep], R[keep])
    y_nan = y.copy()
    y_nan[:, hole] = np.nan
    nans = run(TrackerConfig(**CALM), t, pu, vu, y_nan, R)
    for res in (rows, nans):
        tr = res.tracks[0]
        assert [x["end_reason"] for x in tr] == [END_COAST, ""] and tr[1]["track_id"] == 1
        assert tr[1]["start_s"] == pytest.approx(9.0, abs=0.01)
    assert rows.tracks[0][0]["end_s"] == pytest.approx(9.0, abs=0.01)  # the first row after


def test_a_track_ends_where_its_nis_window_first_exceeds_the_chi_square_quantile():
    """Bearings 1.8 times noisier than the filter assumes (mean NIS about 6.5, where 2 is
    right): the track ends as diverged at exactly the first step where the sum of its last 30
    NIS exceeds chi-square(60)'s quantile at 1e-9 (150.5, from scipy.stats), found on the same
    run tracked without the health rule (the estimate is the same up to that step)."""
    from scipy.stats import chi2

    t, pu, vu, att, zt = encounter(duration=20.0)
    y, R = level_bearings(zt, np.random.default_rng(3), sigma=1.8e-4, n_runs=3)
    R = R / 1.8**2  # what the filter is told: 1e-4
    limit = chi2.isf(1e-9, 60)
    off = run(TrackerConfig(health=False, **CALM), t, pu, vu, y, R)
    on = run(TrackerConfig(**CALM), t, pu, vu, y, R)
    for i in range(3):
        nis = off.nis[i]
        steps = np.flatnonzero(np.isfinite(nis))
        sums = np.convolve(nis[steps], np.ones(30), "valid")  # sums[j]: updates j .. j + 29
        crossing = steps[29 + int(np.flatnonzero(sums > limit)[0])]
        first = on.tracks[i][0]
        assert first["end_reason"] == END_DIVERGED
        assert first["end_s"] == t[crossing]
        assert 2 * limit > sums[int(np.flatnonzero(sums > limit)[0])]  # a doubled limit misses


def test_a_relative_speed_over_1500_mps_ends_the_track():
    """The speed rule: a start guessed at 1600 m/s of closing speed ends at once as diverged,
    one at 1400 m/s does not (the speed read from the estimate itself)."""
    t, pu, vu, att, zt = encounter(duration=4.0)
    y, R = level_bearings(zt)
    level = np.zeros((len(t), 3))  # the camera along north, level: its bearings are the level's
    rec = BearingRecord(t, y[0, :, 0], y[0, :, 1], True, pu, vu, level, [0.0, 0.0, 0.0])
    for closing, ends in ((1400.0, False), (1600.0, True)):
        off = track_record(rec, TrackerConfig(health=False, **CALM), init_range_m=3000.0,
                           init_closing_speed_mps=closing)
        z0 = off.z[0, 0]
        speed = np.linalg.norm(z0[3:]) / z0[0]
        assert (speed > 1500.0) == ends, speed
        on = track_record(rec, TrackerConfig(**CALM), init_range_m=3000.0,
                          init_closing_speed_mps=closing)
        first = on.tracks[0][0]
        assert (first["end_reason"] == END_DIVERGED and first["end_s"] == t[0]) == ends


def test_the_nis_window_threshold_has_its_false_alarm_rate():
    from tracker.track import nis_window_threshold

    rng = np.random.default_rng(5)
    sums = rng.chisquare(2.0, (400_000, 30)).sum(axis=1)
    for p in (0.01, 0.001):
        assert np.mean(sums > nis_window_threshold(30, p)) == pytest.approx(p, rel=0.15)


# ---------------------------------------------------------------------------- the loop over a batch


def mixed_batch():
    """Four runs on one grid with different fates (with a 6 deg elevation limit): a plain
    track; a target rising through the limit (ends "elevation", no restart); a late start and
    a 3 s gap (coast end, restart); the MSC-EKF against a target turning from the left (ends
    diverged, restarts)."""
    from tests.tracker.encounters import target_s_turn

    runs = [encounter(duration=16.0),
            encounter(duration=16.0, el0_deg=2.0, alpha_deg=0.0, beta_deg=0.0),
            encounter(duration=16.0),
            encounter(az0_deg=-30.0, alpha_deg=5.0, beta_deg=0.0, duration=16.0,
                      target_turn=target_s_turn(10.0, direction="left"))]
    t = runs[0][0]
    rng = np.random.default_rng(21)
    y = np.concatenate([level_bearings(r[4], rng)[0] for r in runs])
    R = level_bearings(runs[0][4])[1]
    y[2, :7] = np.nan
    y[2, (t > 5.05) & (t < 8.05)] = np.nan
    pu = np.stack([r[1] for r in runs])
    vu = np.stack([r[2] for r in runs])
    return t, y, R, pu, vu


def test_a_run_does_not_depend_on_what_happens_to_its_batch_mates():
    """Each run of the mixed batch, tracked alone, gives the same bits as in the batch: one
    run's start, end or restart does not touch another's state, NIS or track list."""
    t, y, R, pu, vu = mixed_batch()
    for name in ("msc-ekf", "imm"):
        cfg = TrackerConfig(filter=name, max_abs_el_rad=np.deg2rad(6.0))
        start = HeadOnStart([3300.0, 3300.0, 3300.0, 3300.0], [160.0] * 4, cfg)
        batch = track_batch(t, y, R, pu, vu, cfg, start=start, single_run=False)
        reasons = [[x["end_reason"] for x in tr] for tr in batch.tracks]
        assert reasons[:3] == [[""], [END_ELEVATION], [END_COAST, ""]], reasons
        if name == "msc-ekf":
            assert reasons[3][0] == END_DIVERGED and len(reasons[3]) > 1
        for i in range(4):
            alone = track_batch(t, y[i:i + 1], R, pu[i:i + 1], vu[i:i + 1], cfg,
                                start=HeadOnStart([3300.0], [160.0], cfg), single_run=False)
            assert alone.tracks == batch.tracks[i:i + 1], (name, i)
            for f in ("z", "P", "live", "updated", "innovation", "nis", "model_probabilities",
                      "track_id", "model_z", "range_clips", "end_time"):
                assert np.array_equal(getattr(alone, f)[0], getattr(batch, f)[i],
                                      equal_nan=True), (name, i, f)
        # Where no track is live, every per-step output says so.
        dead = ~batch.live
        assert dead.any()
        for f in ("z", "P", "model_probabilities", "model_z", "innovation", "nis"):
            assert np.isnan(getattr(batch, f)[dead]).all(), f
        assert (batch.track_id[dead] == -1).all() and not batch.updated[dead].any()


def test_a_head_on_start_is_the_start_step_s_estimate():
    """A start that does not use its bearing twice: at the start step the estimate is the
    start's own (not updated by the bearing it was built from), the step counts as updated
    and has no NIS; the next step is a real update."""
    from tracker.initialisation import head_on_guess
    from tracker.track import start_state

    t, y, R, pu, vu = mixed_batch()
    for name in ("msc-ekf", "imm"):
        cfg = TrackerConfig(filter=name)
        for single_run in (False, None):
            res = track_batch(t, y[2:3], R, pu[2:3], vu[2:3], cfg, single_run=single_run,
                              start=HeadOnStart([3300.0], [160.0], cfg))
            k = 7  # the first bearing
            guess = head_on_guess(y[2:3, k, 0], y[2:3, k, 1], np.array([3300.0]),
                                  np.array([160.0]), vu[2:3, k])
            # (The IMM's combination of equal models is the start's up to rounding.)
            np.testing.assert_allclose(res.z[0, k], start_state(guess, y[2:3, k])[0],
                                       rtol=1e-12, atol=0)
            np.testing.assert_allclose(res.P[0, k], cfg.prior(guess, vu[2:3, k], R[None, k])[0],
                                       rtol=1e-12, atol=1e-30)
            assert res.updated[0, k] and np.isnan(res.nis[0, k]) and np.isfinite(res.nis[0, k + 1])


def test_the_range_rule_streak_ends_a_track_only_when_unbroken():
    """The IMM guessed at 20 km with P2: its models hit the range rule in updates 12-14 and
    17 (found here by counting clips over growing prefixes of the run). A streak limit of 3
    ends the track at step 14; a limit of 4 does not end it (the break at 15 resets it)."""
    t, pu, vu, att, zt = encounter(duration=4.0)
    y, R = level_bearings(zt, np.random.default_rng(7))
    quiet = dict(filter="imm", p_init="P2", health_nis_probability=1e-300,
                 max_relative_speed_mps=1e12)
    cfg = TrackerConfig(health=False, **quiet)
    P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)
    cum = [track_batch(t[:k], y[:, :k], R[:k], pu[None, :k], vu[None, :k], cfg, 20000.0, 160.0,
                       P0).range_clips[0] for k in range(1, len(t) + 1)]
    fired = np.diff(np.concatenate([[0], cum])) > 0
    streak, first_at = 0, {}
    for k, f in enumerate(fired):
        streak = streak + 1 if f else 0
        first_at.setdefault(streak, k)
    assert 3 in first_at and 4 not in first_at and fired.sum() > 3, fired.nonzero()
    for single_run in (False, None):
        for limit in (3, 4):
            res = track_batch(t, y, R, pu[None], vu[None],
                              TrackerConfig(health_range_clips=limit, **quiet), 20000.0, 160.0,
                              P0, single_run=single_run)
            first = res.tracks[0][0]
            if limit == 3:
                assert first["end_reason"] == END_DIVERGED
                assert first["end_s"] == t[first_at[3]]
            else:
                assert first["end_reason"] != END_DIVERGED


def test_a_bearing_bias_is_carried_in_the_tracks_covariance():
    """40 runs whose bearings each carry a constant bias drawn with 0.5 mrad per angle (a
    boresight misalignment) over 1 mrad of white noise: the estimated angles follow the biased
    bearings, so without the bias in the covariance their NEES (2 dof) averages far above 2;
    with ``bearing_bias_sigma_rad`` it is about 2, in the result and in the loop's own P alike,
    and the estimates are the same."""
    from tracker.track import BearingsStart, TrackLoop

    t, pu, vu, att, zt = encounter(duration=12.0)
    n, sigma, bias = 40, 1e-3, 5e-4
    rng = np.random.default_rng(8)
    y, R = level_bearings(zt, rng, sigma=sigma, n_runs=n)
    y += rng.normal(0.0, bias, (n, 1, 2))
    pos, vel = np.repeat(pu[None], n, 0), np.repeat(vu[None], n, 0)
    R = np.broadcast_to(R, (n,) + R.shape)

    def angle_nees(cfg):
        start = BearingsStart(cfg.bearings_prior(), cfg.mixture_cells())
        loop = TrackLoop(t, cfg, n, start)
        loop_P = []
        for k in range(len(t)):
            loop.step(y[:, k], R[:, k], pos[:, k], vel[:, k])
            loop_P.append(loop.P.copy())
        res = loop.result()
        assert np.array_equal(np.stack(loop_P, axis=1), res.P)
        e = metrics.state_error(res.z, zt[None])[..., 1:3]
        nees = np.einsum("nki,nkij,nkj->nk", e, np.linalg.inv(res.P[..., 1:3, 1:3]), e)
        return res, np.mean(nees[:, len(t) // 2:])

    plain, without = angle_nees(TrackerConfig(**CALM))
    carried, with_bias = angle_nees(TrackerConfig(bearing_bias_sigma_rad=bias, **CALM))
    assert np.array_equal(plain.z, carried.z)
    assert without > 4.0 and 1.6 < with_bias < 2.6, (without, with_bias)
