"""tracker.avoid against independent references: the own-ship's paths integrated numerically,
the exact straight-line kernel of tracker.daa, brute-force sampling of the track's mixture with
the well-clear cylinder tested on a 50 ms grid, hand-made choices, and a small closed loop
(an own-ship flying the commands against a straight-flying intruder, its track the true state
with a small covariance): the review, the escalation, the vertical maneuvers, the recovery when
no band is clear and the lost track's return."""

import math

import numpy as np
import pytest

from tests.tracker.test_daa import msc_samples_to_cartesian
from tracker import avoid, daa
from tracker.avoid import bands
from tracker.msc import cartesian_to_msc

CHANGES = np.radians(avoid.HEADING_CHANGES_DEG)


def numeric_offsets(speed, heading, dpsi, rate, t, dt=1e-3):
    """D(t) (G, 2) by integrating the turning velocity minus the straight one (trapezoid)."""
    fine = np.arange(0.0, t[-1] + dt / 2, dt)
    turn = np.sign(dpsi) * np.minimum(fine * rate, abs(dpsi))
    dv = speed * np.stack([np.cos(heading + turn) - np.cos(heading),
                           np.sin(heading + turn) - np.sin(heading)], 1)
    d = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (dv[1:] + dv[:-1]) * dt, axis=0)])
    return np.stack([np.interp(t, fine, d[:, j]) for j in range(2)], 1)


def test_own_offsets_are_the_integrated_turn():
    t = np.linspace(0.0, 60.0, 121)
    speed, heading = np.array([50.0, 90.0]), np.array([0.3, -2.0])
    D = avoid.own_offsets(speed, heading, CHANGES, math.radians(3.0), t)
    assert D.shape == (2, CHANGES.size, t.size, 2)
    for i in range(2):
        for j, dpsi in enumerate(CHANGES):
            ref = numeric_offsets(speed[i], heading[i], dpsi, math.radians(3.0), t)
            np.testing.assert_allclose(D[i, j], ref, atol=2e-3)
    assert np.all(D[:, 0] == 0.0)  # no change, no offset
    # A right turn from north moves the own-ship east (positive y in NED).
    right = int(np.flatnonzero(np.isclose(CHANGES, math.radians(90)))[0])
    d = avoid.own_offsets(np.array([50.0]), np.array([0.0]), CHANGES, math.radians(3), t)
    assert d[0, right, -1, 1] > 1000.0


def synthetic_states():
    """MSC Gaussians of intruders ahead with 20-60 s to go, some where a turn matters."""
    out = []
    for rng_m, miss, vc, zsig in ((5000.0, 100.0, 150.0, 0.15), (4000.0, -650.0, 120.0, 0.3),
                                  (7000.0, 700.0, 150.0, 0.2), (3000.0, 400.0, 60.0, 0.3)):
        x = np.array([rng_m, miss, -20.0, -vc, 0.0, 0.0])
        z = cartesian_to_msc(x[None])[0]
        sig = np.array([zsig * z[0], 1e-3, 1e-3, zsig * abs(z[3]), 1e-3 * abs(z[3]), 2e-4])
        corr = np.eye(6)
        corr[0, 3] = corr[3, 0] = 0.6  # range and range rate move together
        out.append((z, corr * np.outer(sig, sig)))
    return out


def numeric_heights(h0, target, vs, gain, t, dt=1e-3):
    """Height (G,) under the vertical-speed law clip(gain (target - h), -vs, vs), by Euler."""
    fine = np.arange(0.0, t[-1] + dt / 2, dt)
    h = np.empty(fine.size)
    h[0] = h0
    for i in range(1, fine.size):
        h[i] = h[i - 1] + dt * np.clip(gain * (target - h[i - 1]), -vs, vs)
    return np.interp(t, fine, h)


def brute_force_band(log_w, comps, own_v, dpsi, rate, vol, horizon, n, rng, dt=0.05,
                     climb=None):
    """P(loss of well clear within the horizon) by sampling the mixture: each sample's
    relative path p(t) = p0 + v_rel t - D(t) tested against the cylinder on a grid (``climb``:
    (target height, speed, gain) of a vertical maneuver from height 0)."""
    w = np.exp(log_w - np.max(log_w))
    w /= w.sum()
    which = rng.choice(len(comps), size=n, p=w)
    zs = np.concatenate([rng.multivariate_normal(*comps[c], size=int((which == c).sum()))
                         for c in range(len(comps))])
    x = msc_samples_to_cartesian(zs[zs[:, 0] > 0])
    t = np.arange(0.0, horizon + dt / 2, dt)
    speed, heading = np.hypot(*own_v[:2]), math.atan2(own_v[1], own_v[0])
    D = numeric_offsets(speed, heading, dpsi, rate, t)
    up = np.zeros(t.size) if climb is None else numeric_heights(0.0, *climb, t)
    hit = np.zeros(len(x), bool)
    for k in range(t.size):
        ph = x[:, :2] + x[:, 3:5] * t[k] - D[k]
        h = x[:, 2] + x[:, 5] * t[k] + up[k]  # NED down: the own-ship's climb adds
        hit |= (np.hypot(ph[:, 0], ph[:, 1]) <= vol.dthr_m) & (np.abs(h) <= vol.zthr_m)
    p = hit.sum() / n
    return p, math.sqrt(max(p * (1 - p), 1e-12) / n)


def test_change_zero_is_the_exact_straight_line_probability():
    states = synthetic_states()
    z = np.stack([s[0] for s in states])
    P = np.stack([s[1] for s in states])
    v = np.tile([50.0, 0.0, 0.0], (len(states), 1))
    exact = daa.assess(np.zeros(len(z)), z[None], P[None], np.ones((1, len(z)), bool),
                       daa.DaaConfig(samples=512)).p_lowc[0]
    for step, tol in ((0.1, 3e-3), (0.02, 6e-4)):
        cfg = avoid.AvoidConfig(samples=512, time_step_s=step)
        got = avoid.band_probabilities(np.zeros((len(z), 1)), z[:, None], P[:, None], v,
                                       [0.0], cfg)[:, 0]
        np.testing.assert_allclose(got, exact, atol=tol)
    assert np.ptp(exact) > 0.3  # not all the same answer


@pytest.mark.parametrize("name", ["do365-noncoop", "nmac"])
def test_bands_against_brute_force_sampling_of_a_mixture(name):
    vol = daa.VOLUMES[name]
    states = synthetic_states()
    rng = np.random.default_rng(41)
    cfg = avoid.AvoidConfig(samples=512, well_clear=name)
    own_v = np.array([50.0, 0.0, 0.0])
    # Two-component mixtures: each state with a copy at 30 % more range, weights 0.7 / 0.3
    varied = 0
    for j, (z, P) in enumerate(states):
        z2 = z.copy()
        z2[0] /= 1.3
        z2[3] /= 1.0  # the same time to go: the farther copy closes faster
        comps = [(z, P), (z2, P * np.outer([1 / 1.3] + [1] * 5, [1 / 1.3] + [1] * 5))]
        log_w = np.log([0.7, 0.3])
        zz = np.stack([c[0] for c in comps])[None]
        PP = np.stack([c[1] for c in comps])[None]
        picks = np.radians([0.0, 30.0, -45.0, 90.0])
        got = avoid.band_probabilities(log_w[None], zz, PP, own_v[None], picks, cfg)[0]
        varied += np.ptp(got) > 0.1
        for k, dpsi in enumerate(picks):
            ref, se = brute_force_band(log_w, comps, own_v, dpsi, cfg.turn_rate_rad_s, vol,
                                       cfg.lookahead_s, 6000, rng)
            assert abs(got[k] - ref) <= 4 * se + 0.015, (j, math.degrees(dpsi))
    assert varied >= 2  # the turns change the answer in several states


def paths_of(v, changes, heights, rate, t, vs=avoid.guidance.DEFAULT_VERTICAL_SPEED_MPS,
             gain=avoid.guidance.DEFAULT_ALTITUDE_GAIN):
    """Offsets (N, J, G, 3) of level or climbing maneuvers from height 0, level flight."""
    n = v.shape[0]
    h = avoid.own_offsets(np.hypot(v[:, 0], v[:, 1]), np.arctan2(v[:, 1], v[:, 0]),
                          np.broadcast_to(changes, (n, len(changes))), rate, t)
    z = avoid.vertical_offsets(np.zeros(n), np.zeros(n), np.broadcast_to(heights,
                                                                          (n, len(heights))),
                               vs, gain, t)
    return np.concatenate([h, z[..., None]], axis=-1)


def test_vertical_offsets_are_the_integrated_law():
    t = np.linspace(0.0, 60.0, 121)
    vs, gain = 2.54, 0.13
    targets = np.array([[150.0, -150.0, 10.0, -5.0, np.nan]])
    got = avoid.vertical_offsets(np.array([20.0]), np.array([0.0]), targets + 20.0, vs, gain, t)
    for j, target in enumerate(targets[0]):
        ref = np.zeros(t.size) if np.isnan(target) else \
            numeric_heights(0.0, target, vs, gain, t)
        np.testing.assert_allclose(got[0, j], ref, atol=5e-3)
    assert got[0, 0, 40] == pytest.approx(vs * 20.0)  # at the law's limit: the commanded speed
    # From a climb already flown (1 m/s), the offset is from that straight line
    moving = avoid.vertical_offsets(np.array([0.0]), np.array([1.0]), np.array([[150.0]]), vs,
                                    gain, t)
    np.testing.assert_allclose(moving[0, 0], numeric_heights(0.0, 150.0, vs, gain, t) - t,
                               atol=5e-3)


def test_vertical_bands_against_brute_force_sampling():
    """Climbs and descents (and a climbing turn) against brute-force sampling with the
    own-ship's height integrated from the law: the kernel's vertical intervals."""
    states = synthetic_states()
    rng = np.random.default_rng(43)
    cfg = avoid.AvoidConfig(samples=512)
    vol = cfg.volume
    own_v = np.array([50.0, 0.0, 0.0])
    t = avoid.time_grid(cfg.lookahead_s, cfg.time_step_s)
    cases = ((0.0, 150.0), (0.0, -150.0), (45.0, 150.0), (0.0, 40.0))
    changes = np.radians([c for c, _ in cases])
    heights = np.array([h for _, h in cases])
    varied = 0
    for j, (z, P) in enumerate(states):
        paths = paths_of(own_v[None], changes, heights, cfg.turn_rate_rad_s, t)
        got = avoid.path_probabilities(np.zeros((1, 1)), z[None, None], P[None, None], paths, t,
                                       vol, samples=512)[0]
        varied += np.ptp(got) > 0.1
        for k, (dpsi, height) in enumerate(zip(changes, heights, strict=True)):
            ref, se = brute_force_band(np.zeros(1), [(z, P)], own_v, dpsi, cfg.turn_rate_rad_s,
                                       vol, cfg.lookahead_s, 6000, rng,
                                       climb=(height, avoid.guidance.DEFAULT_VERTICAL_SPEED_MPS,
                                              avoid.guidance.DEFAULT_ALTITUDE_GAIN))
            assert abs(got[k] - ref) <= 4 * se + 0.015, (j, k)
    assert varied >= 2


def test_compiled_kernel_is_the_numpy_kernel():
    """The compiled bands equal the numpy arrays' to rounding: rays and finite intervals both
    (the big turns take the own-ship more than DTHR off its straight line), level and
    climbing or descending (finite vertical intervals)."""
    states = synthetic_states()
    z = np.stack([s[0] for s in states])
    P = np.stack([s[1] for s in states])
    v = np.tile([50.0, 0.0, 0.0], (len(states), 1))
    cfg = avoid.AvoidConfig(samples=64)
    args = (np.zeros((len(z), 1)), z[:, None], P[:, None], v, CHANGES, cfg)
    fast = avoid.band_probabilities(*args, compiled=True)
    slow = avoid.band_probabilities(*args, compiled=False)
    np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-14)
    assert bands._compiled() is not None
    t = avoid.time_grid(cfg.lookahead_s, cfg.time_step_s)
    d = avoid.own_offsets(v[:, 0], np.zeros(len(z)), CHANGES, cfg.turn_rate_rad_s, t)
    assert np.hypot(d[..., 0], d[..., 1]).max() > 2 * cfg.volume.dthr_m  # finite intervals
    man = avoid.maneuver_set(cfg, True)
    heights = np.where(man.vertical == 0, np.nan, man.vertical * cfg.altitude_change_m)
    paths = paths_of(v, man.change, heights, cfg.turn_rate_rad_s, t)
    assert np.abs(paths[..., 2]).max() > cfg.volume.zthr_m  # finite vertical intervals
    vargs = (np.zeros((len(z), 1)), z[:, None], P[:, None], paths, t, cfg.volume, 64)
    fast = avoid.path_probabilities(*vargs, compiled=True)
    slow = avoid.path_probabilities(*vargs, compiled=False)
    np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-14)
    assert np.ptp(fast[:, 13:]) > 0.1  # the vertical maneuvers change the answer


def test_mixture_is_the_weighted_sum_of_its_components():
    states = synthetic_states()
    cfg = avoid.AvoidConfig()
    z = np.stack([s[0] for s in states[:2]])[None]
    P = np.stack([s[1] for s in states[:2]])[None]
    v = np.array([[50.0, 0.0, 0.0]])
    each = [avoid.band_probabilities(np.zeros((1, 1)), z[:, c:c + 1], P[:, c:c + 1], v,
                                     CHANGES, cfg)[0] for c in range(2)]
    mixed = avoid.band_probabilities(np.log([[0.25, 0.75]]), z, P, v, CHANGES, cfg)[0]
    np.testing.assert_allclose(mixed, 0.25 * each[0] + 0.75 * each[1], rtol=1e-12)
    # A component below the mixture's last 0.1 % of weight is left out, and moves nothing more
    tiny = avoid.band_probabilities(np.log([[0.9995, 0.0005]]), z, P, v, CHANGES, cfg)[0]
    np.testing.assert_allclose(tiny, each[0], rtol=1e-12)
    assert np.max(np.abs(tiny - (0.9995 * each[0] + 0.0005 * each[1]))) <= 0.0005 + 1e-12
    # A run without a live or finite track has no bands
    dead = avoid.band_probabilities(np.zeros((2, 1)), np.concatenate([z[:, :1]] * 2),
                                    np.concatenate([P[:, :1]] * 2), np.concatenate([v] * 2),
                                    CHANGES, cfg, live=[True, False])
    assert np.isfinite(dead[0]).all() and np.isnan(dead[1]).all()


def test_choice_rule():
    ch = np.radians([0.0, 15.0, -15.0, 30.0, -30.0])
    p = np.array([[0.9, 0.5, 0.2, 0.21, 0.5],   # -15 is lowest: taken
                  [0.9, 0.3, 0.3, 0.1, 0.1],    # +-30 tie: the right one
                  [0.5, 0.5, 0.5, 0.5, 0.5],    # all equal: no change
                  [0.9, 0.115, 0.6, 0.1, 0.2],  # +15 within the tolerance of +30's 0.1
                  [np.nan] * 5])
    got = avoid.choose(p, ch, tie_tolerance=0.02)
    assert [round(math.degrees(ch[i])) if i >= 0 else None for i in got] == [-15, 30, 0, 15,
                                                                              None]
    assert round(math.degrees(ch[avoid.choose(p[3:4], ch, tie_tolerance=0.0)[0]])) == 30


def test_refuses_the_modified_tau_volume():
    with pytest.raises(ValueError, match="TTHR"):
        avoid.AvoidConfig(well_clear="do365")


# ---------------------------------------------------------------- the state machine, in a loop

AIRFRAME = dict(bank_limit_deg=45.0)  # the c172x's: about 11 deg/s at 50 m/s


def fly_loop(intruder_p0, intruder_v, seconds=90.0, dt=0.1, alert_at=0.5, cfg=None,
             drop_return=False, live_until=None, track_error=None):
    """An own-ship at 50 m/s north (plan: straight north, level) under ``Avoidance``; the
    intruder flies straight; the track is the true relative state with a small covariance
    (``track_error(t, x)`` may move it), live until ``live_until``, the alert the DAA's on
    it. The own-ship turns at the commanded rate and climbs under the vertical-speed law, both
    at once (no lag). Returns the loop's record."""
    cfg = cfg or avoid.AvoidConfig(**AIRFRAME)
    av = avoid.Avoidance(1, cfg)
    dcfg = daa.DaaConfig(alert_probability=alert_at)
    p_own, psi = np.zeros(3), 0.0
    p_int = np.asarray(intruder_p0, float)
    v_int = np.asarray(intruder_v, float)
    hist = {k: [] for k in ("t", "psi", "cmd", "mode", "p_lowc", "sep", "vsep", "height",
                            "live")}
    run = 0
    sig = np.array([0.02, 1e-3, 1e-3, 0.02, 2e-4, 2e-4])
    climb = 0.0
    for k in range(int(seconds / dt) + 1):
        t = k * dt
        v_own = np.array([50.0 * math.cos(psi), 50.0 * math.sin(psi), -climb])
        x = np.concatenate([p_int - p_own, v_int - v_own])
        if track_error is not None:
            x = track_error(t, x)
        z = cartesian_to_msc(x[None])[0]
        s = sig * np.abs(np.where(np.arange(6) == 0, z[0], np.where(np.arange(6) == 3, z[3],
                                                                     1.0)))
        s = np.where(s > 0, s, 1e-6)
        P = np.diag(s * s)
        live = live_until is None or t < live_until
        p = daa.assess([t], z[None, None], P[None, None], np.ones((1, 1), bool), dcfg).p_lowc
        run = run + 1 if (live and p[0, 0] >= alert_at) else 0
        alert = np.array([run >= dcfg.alert_confirm_steps])
        planned = 0.0 if not drop_return else psi
        cmd = av.step(t, np.array([live]), np.zeros((1, 1)), z[None, None], P[None, None],
                      alert, v_own[None], np.array([planned]), p_own[None], np.zeros(1))[0]
        rel = p_int - p_own
        for key, val in (("t", t), ("psi", psi), ("cmd", cmd), ("mode", av.mode[0]),
                         ("p_lowc", p[0, 0]), ("sep", np.hypot(*rel[:2])), ("vsep", rel[2]),
                         ("height", -p_own[2]), ("live", live)):
            hist[key].append(val)
        rate = 0.0 if np.isnan(cmd) else cmd
        vs, target = av.vertical_speed_cmd[0], av.altitude_cmd[0]
        climb = 0.0 if np.isnan(vs) else float(np.clip(cfg.altitude_gain * (target + p_own[2]),
                                                       -vs, vs))
        psi += rate * dt
        p_own = p_own + v_own * dt
        p_int = p_int + v_int * dt
    return av, {k: np.array(v) for k, v in hist.items()}


def lost_well_clear(h, vol=daa.VOLUMES["do365-noncoop"]):
    return bool(np.any((h["sep"] <= vol.dthr_m) & (np.abs(h["vsep"]) <= vol.zthr_m)))


def test_head_on_conflict_turns_right_clears_and_returns():
    # Head-on, 6 km, passing 50 m to the right: closing 150 m/s
    av, h = fly_loop([6000.0, 50.0, 0.0], np.array([-100.0, 0.0, 0.0]))
    assert np.isfinite(av.start_time[0]) and np.isfinite(av.end_time[0])
    first = av.decisions[0][0]
    bands, pick = np.array(first["bands"]), first["chosen"]
    change = first["change_deg"]
    assert change != 0.0 and first["stage"] == "base" and first["altitude_m"] is None
    # The chosen change is the lowest band (up to the tie tolerance) and the turn flies it:
    # the commanded rates have the change's sign until the clear.
    assert bands[pick] <= np.nanmin(bands) + av.cfg.tie_tolerance
    during = (h["t"] > first["t_s"]) & (h["t"] < av.end_time[0])
    turning = h["cmd"][during]
    assert np.all(np.sign(turning[np.abs(turning) > 1e-9]) == np.sign(change))
    assert abs(math.degrees(np.max(np.abs(h["psi"])))) == pytest.approx(abs(change), abs=2.5)
    # Well clear kept; without avoidance it would be lost (miss 50 m)
    assert not lost_well_clear(h)
    # After the clear the own-ship turns back and ends on the planned heading, plan resumed
    assert h["mode"][-1] == avoid.NOMINAL
    assert abs(math.degrees(h["psi"][-1])) < 2.5
    # The clear came only after the return's band stayed below the clear probability
    ret = np.array(av.return_band)[:, 0]
    k_end = int(np.flatnonzero(h["t"] >= av.end_time[0] - 1e-9)[0])
    window = (h["t"] > av.end_time[0] - av.cfg.clear_confirm_s - 1e-9) & (h["t"] <= h["t"][k_end])
    assert np.all(ret[window] < av.cfg.clear_probability)


def test_without_the_return_the_heading_is_never_recovered():
    """The planned heading handed in as the current one ("return" to where it is): the
    own-ship ends off its course. The full loop above comes back; this one does not."""
    av, h = fly_loop([6000.0, 50.0, 0.0], np.array([-100.0, 0.0, 0.0]), drop_return=True)
    assert abs(math.degrees(h["psi"][-1])) > 10.0


def test_no_conflict_no_avoidance():
    av, h = fly_loop([6000.0, 3000.0, 0.0], np.array([-100.0, 0.0, 0.0]))
    assert np.isnan(av.start_time[0]) and not av.decisions[0]
    assert np.all(np.isnan(h["cmd"])) and np.all(h["psi"] == 0.0)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_turns_away_from_the_side_the_intruder_passes_on(side):
    """Head-on traffic passing 300 m to one side: the bands favour turning away from it, the
    choice takes that side and the loop flies it (mirror cases, so a sign error fails one)."""
    av, h = fly_loop([6000.0, side * 300.0, 0.0], np.array([-100.0, 0.0, 0.0]))
    first = av.decisions[0][0]
    bands, pick = np.array(first["bands"]), first["chosen"]
    changes = np.array(first["maneuvers"]["change_deg"])
    assert np.sign(changes[pick]) == -side
    level = np.array([a is None for a in first["maneuvers"]["altitude_m"]])
    mirror = int(np.flatnonzero(np.isclose(changes, -changes[pick]) & level)[0])
    assert bands[mirror] > bands[pick] + av.cfg.tie_tolerance  # the other side, same size
    assert np.sign(h["psi"][np.argmax(np.abs(h["psi"]))]) == -side
    assert not lost_well_clear(h)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_climbs_or_descends_away_from_an_intruder_below_or_above(side):
    """Head-on 3.5 km (23 s to go) on the UAV's line, 110 m below (above): no turn at 3 deg/s
    clears it, climbing (descending) away at 500 fpm does; the straight climb is the smaller
    maneuver, and is flown by the vertical command; well clear kept, then back to the plan's
    altitude (the mirror case catches a sign error in the vertical intervals)."""
    av, h = fly_loop([3500.0, 0.0, side * 110.0], np.array([-100.0, 0.0, 0.0]), seconds=80.0)
    first = av.decisions[0][0]
    assert first["change_deg"] == 0.0 and first["stage"] == "base"
    assert first["altitude_m"] == pytest.approx(side * av.cfg.altitude_change_m)
    bands = np.array(first["bands"])
    heights = first["maneuvers"]["altitude_m"]
    other = heights.index(-side * av.cfg.altitude_change_m)
    # Toward the intruder: far worse (or, after the chosen one in preference, not evaluated:
    # the choice was settled without it)
    assert not bands[other] <= bands[first["chosen"]] + 0.5
    climbed = side * h["height"]
    assert climbed.max() > 40.0 and climbed.min() > -1.0  # away, never toward it
    assert not lost_well_clear(h)
    assert h["mode"][-1] == avoid.NOMINAL and abs(h["height"][-1]) < avoid.guidance.CAPTURED_M


def test_a_decision_is_reviewed_as_the_range_resolves():
    """The track first puts the intruder at three times its range (the range an angle-only
    track has not resolved: it would pass 600 m right instead of 200 m), then converges to the
    truth by 12 s. The first decision, on the far track, is a small left turn; a review every
    0.5 s against the current track changes it as the range resolves (a larger change, with
    no new alert) and keeps well clear, where the first decision alone would not."""

    def far_at_first(t, x):
        return x * (1.0 + 2.0 * max(0.0, 1.0 - t / 12.0))

    kw = dict(intruder_p0=[5000.0, 200.0, 0.0], intruder_v=np.array([-100.0, 0.0, 0.0]),
              track_error=far_at_first, seconds=60.0)
    av, h = fly_loop(**kw)
    first, later = av.decisions[0][0], av.decisions[0][1]
    assert first["kind"] == "decision" and first["change_deg"] == pytest.approx(-15.0)
    assert later["kind"] == "review" and 5.0 < later["t_s"] < 12.5
    assert later["heading_deg"] + later["change_deg"] < -25.0
    assert av.reconsidered[0] >= 1
    assert not lost_well_clear(h)
    # Never reviewed (nor cleared), the first decision alone loses well clear
    av0, h0 = fly_loop(**kw, cfg=avoid.AvoidConfig(review_s=1e3, **AIRFRAME))
    assert len(av0.decisions[0]) == 1 and lost_well_clear(h0)


def test_the_turn_rate_escalates_to_the_airframes_when_the_band_stays_high():
    """Head-on 3.4 km (23 s to go) on the UAV's line: at DAIDALUS's 3 deg/s no maneuver is
    clear enough, so the escalated set is chosen, flown at the airframe's rate (g tan 45 deg
    / 50 m/s = 11.2 deg/s) and keeps well clear, where the base rate alone loses it."""
    av, h = fly_loop([3400.0, 0.0, 0.0], np.array([-100.0, 0.0, 0.0]), seconds=50.0,
                     alert_at=0.3)
    first = av.decisions[0][0]
    assert first["stage"] == "escalated"
    assert np.nanmin(first["bands"]) < av.cfg.alert_probability  # not a recovery
    rate = math.degrees(9.80665 / 50.0)  # tan 45 deg = 1
    assert first["turn_rate_dps"] == pytest.approx(rate, rel=1e-9)
    assert np.degrees(np.nanmax(np.abs(h["cmd"]))) == pytest.approx(rate, rel=1e-9)
    assert not lost_well_clear(h)
    # The same with the escalation's rate at the base rate (3 deg/s): well clear is lost
    cfg = avoid.AvoidConfig(max_turn_rate_dps=3.0, vertical_speed_mps=0.0)
    _, h0 = fly_loop([3400.0, 0.0, 0.0], np.array([-100.0, 0.0, 0.0]), seconds=50.0,
                     alert_at=0.3, cfg=cfg)
    assert lost_well_clear(h0)


def test_with_every_band_saturated_a_recovery_maneuver_is_flown():
    """Head-on 1.95 km (13 s to go), on the UAV's line and level: every maneuver, base and
    escalated, loses well clear (each band at or above the alert probability). The guidance
    still acts: the recovery's cylinders shrink until a maneuver keeps clear of one, and that
    maneuver is flown (not 'no change'); the NMAC the unmitigated flight has is avoided, and
    the recovery is reconsidered at the reviews while it flies."""
    av, h = fly_loop([1950.0, 0.0, 0.0], np.array([-100.0, 0.0, 0.0]), seconds=25.0,
                     alert_at=0.3)
    first = av.decisions[0][0]
    assert np.nanmin(first["bands"]) >= av.cfg.alert_probability  # saturated
    assert np.all(np.isfinite(first["bands"]))  # every maneuver evaluated
    assert first["stage"] == "recovery"
    assert first["change_deg"] != 0.0
    assert first["recovery_dthr_m"] < av.cfg.volume.dthr_m
    assert np.nanmin(first["recovery_bands"]) < av.cfg.alert_probability
    assert np.degrees(np.nanmax(np.abs(h["cmd"]))) > 10.0  # at the escalated rate
    nmac = daa.NMAC
    assert not np.any((h["sep"] <= nmac.dthr_m) & (np.abs(h["vsep"]) <= nmac.zthr_m))
    assert h["sep"].min() > 2 * nmac.dthr_m
    assert av.reconsidered[0] >= 3  # kept reconsidering


def test_a_lost_track_holds_until_the_intruder_has_passed():
    """The track is lost at 8 s, after the turn, with the intruder 4.8 km off and closing on a
    line that passes 50 m from the UAV's planned course: the last track carried forward keeps
    the return's band high until its predicted region has passed, so the UAV holds the
    avoidance heading and keeps well clear; a return band taken as 0 without a track would have
    cleared at 13 s and turned back into it."""
    kw = dict(intruder_p0=[6000.0, 50.0, 0.0], intruder_v=np.array([-100.0, 0.0, 0.0]),
              live_until=8.0)
    av, h = fly_loop(**kw)
    assert np.isfinite(av.start_time[0]) and av.start_time[0] < 8.0
    ret = np.array(av.return_band)[:, 0]
    lost = (h["t"] >= 8.0) & np.isfinite(ret)
    assert ret[lost][0] >= av.cfg.clear_probability  # the carried track is not clear at first
    assert av.end_time[0] > 25.0  # held long after the track was lost
    assert not lost_well_clear(h)
    # With the "hold" rule a lost track never clears
    av2, h2 = fly_loop(**kw, cfg=avoid.AvoidConfig(lost_track="hold", **AIRFRAME))
    assert np.isnan(av2.end_time[0]) and h2["mode"][-1] == avoid.AVOIDING


def test_light_components_move_a_band_by_their_share_of_the_weight():
    """The components beyond the largest holding ``sample_mass`` of the weight are read with
    ``light_samples`` points: a band then moves by exactly the light components' weighted
    difference between their two readings, so by at most their share of the weight
    (1 - sample_mass = 0.1); on this broad mixture (a prior's spread of ranges) by far less."""
    z0, P0 = synthetic_states()[0]
    rng = np.random.default_rng(7)
    comps = []
    for scale in np.geomspace(0.5, 2.0, 12):  # twelve ranges, the same bearings and time to go
        z = z0.copy()
        z[0] /= scale
        z[1] += rng.normal(0.0, 0.01)
        comps.append((z, P0 * np.outer([1 / scale] + [1] * 5, [1 / scale] + [1] * 5)))
    z = np.stack([c[0] for c in comps])[None]
    P = np.stack([c[1] for c in comps])[None]
    w = np.exp(-0.3 * np.arange(12))
    w /= w.sum()
    logw = np.log(w)[None]
    cfg = avoid.AvoidConfig(**AIRFRAME)
    v = np.array([[50.0, 0.0, 0.0]])
    fast = avoid.band_probabilities(logw, z, P, v, CHANGES, cfg)[0]
    full = avoid.band_probabilities(logw, z, P, v, CHANGES,
                                    avoid.AvoidConfig(sample_mass=1.0, **AIRFRAME))[0]
    kept, light = bands._split_components(w[None], cfg.mixture_mass, cfg.sample_mass)
    assert 2 <= light.sum() <= 10  # some of each
    # Each component's band read with 8 and with 32 points, by the kernel itself
    t = avoid.time_grid(cfg.lookahead_s, cfg.time_step_s)
    paths = paths_of(v, CHANGES, np.full(CHANGES.size, np.nan), cfg.turn_rate_rad_s, t)[0]
    each = {m: bands._block_probability(z[0], P[0], paths[None], np.zeros(12, int), cfg.volume,
                                        t, daa.standard_normal_points(cfg.samples)[:m])
            for m in (cfg.light_samples, cfg.samples)}
    moved = (kept[0] * light[0]) @ (each[cfg.light_samples] - each[cfg.samples])
    np.testing.assert_allclose(fast - full, moved, rtol=0, atol=1e-12)
    share = float((kept[0] * light[0]).sum())
    assert share <= 1.0 - cfg.sample_mass + 1e-12
    assert np.max(np.abs(fast - full)) <= share
    assert np.max(np.abs(fast - full)) < 0.02  # measured: far below the bound
    assert np.ptp(full) > 0.3  # bands that differ
