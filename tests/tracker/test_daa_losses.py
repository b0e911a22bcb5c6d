"""The truth's losses of well clear (tracker.daa.truth_losses, loss_interval) against a dense
reference: DAIDALUS's predicate written out (tests/tracker/daa_reference.py) on turning paths
known in closed form, and the miss distance at tangency against exact rational arithmetic."""

from fractions import Fraction

import numpy as np
import pytest

from tests.tracker.daa_reference import violates
from tracker import daa


def turning_encounters(n, rng):
    """Closed-form relative motion: the own-ship straight and level north at 50 m/s, the
    intruder in a coordinated turn (3-12 deg/s either way, 60-150 m/s, climbing or
    descending) set up to pass near it in about 30 s. Returns state(t) -> (n, 6) NED, t a
    time or one time per encounter (n,)."""
    speed = rng.uniform(60.0, 150.0, n)
    rate = np.radians(rng.uniform(3.0, 12.0, n)) * rng.choice([-1.0, 1.0], n)
    t_meet = rng.uniform(25.0, 35.0, n)
    heading_meet = np.pi + rng.uniform(-1.0, 1.0, n)  # roughly head-on at the meeting
    psi0 = heading_meet - rate * t_meet
    miss = rng.normal(0.0, 500.0, (n, 2))
    climb = rng.normal(0.0, 3.0, n)
    h_miss = rng.normal(0.0, 80.0, n)

    def arc(t):  # the intruder's displacement since t = 0 on its turn
        psi = psi0 + rate * t
        return np.stack([speed / rate * (np.sin(psi) - np.sin(psi0)),
                         -speed / rate * (np.cos(psi) - np.cos(psi0))], -1), psi

    meet_disp, _ = arc(t_meet)
    own_meet = np.stack([50.0 * t_meet, np.zeros(n)], -1)
    p0 = own_meet + miss - meet_disp  # intruder's start: at the own-ship + miss at t_meet

    def state(t):
        disp, psi = arc(t)
        rel_h = p0 + disp - np.stack([50.0 * t * np.ones(n), np.zeros(n)], -1)
        v_h = np.stack([speed * np.cos(psi) - 50.0, speed * np.sin(psi)], -1)
        down = -(h_miss + climb * (t - t_meet))
        return np.concatenate([rel_h, down[:, None], v_h, -climb[:, None] * np.ones((n, 1))],
                              1)

    return state


def dense_first_loss(state, vol, t_end, dt=4e-3):
    """The first instant the predicate holds, to 1e-9 s: a 4 ms grid, then bisection on the
    closed-form state. NaN where it never holds within [0, t_end]."""
    first = None
    for t in np.arange(0.0, t_end + dt / 2, dt):
        x = state(t)
        hit = violates(x[:, :2], x[:, 3:5], -x[:, 2], -x[:, 5], vol.dthr_m, vol.zthr_m,
                       vol.tthr_s)
        if first is None:
            first = np.where(hit, 0.0, np.nan)
            continue
        new = np.isnan(first) & hit
        first[new] = t
        if np.isfinite(first).all():
            break
    lo, hi = first - dt, first.copy()
    for _ in range(25):
        mid = 0.5 * (lo + hi)
        x = state(np.nan_to_num(mid))  # each encounter at its own time
        hit = violates(x[:, :2], x[:, 3:5], -x[:, 2], -x[:, 5], vol.dthr_m, vol.zthr_m,
                       vol.tthr_s)
        lo, hi = np.where(hit, lo, mid), np.where(hit, mid, hi)
    return np.where(first > 0, hi, first)


@pytest.mark.parametrize("name", ["do365", "do365-noncoop", "nmac"])
def test_a_turning_truths_loss_starts_where_a_dense_reference_says(name):
    """10 Hz samples of turning paths: each first loss within 1e-5 s of the dense reference's
    (holding each sample's velocity over its interval, do365's began up to 0.1 s late here,
    0.21 s early or 0.09 s late in the DAIDALUS comparison)."""
    vol = daa.VOLUMES[name]
    n = 60
    state = turning_encounters(n, np.random.default_rng(11))
    t = np.arange(0.0, 45.0 + 1e-9, 0.1)
    x = np.stack([state(tk) for tk in t], axis=1)  # (n, K, 6)
    in_loss, start = daa.truth_losses(x, t, vol)
    first = np.array([np.nanmin(s) if np.isfinite(s).any() else np.nan for s in start])
    ref = dense_first_loss(state, vol, 45.0)
    assert np.array_equal(np.isfinite(first), np.isfinite(ref))
    assert np.isfinite(ref).sum() >= 5 and (~np.isfinite(ref)).sum() >= 4  # both kinds
    err = first - ref
    assert np.nanmax(np.abs(err)) < 1e-5, np.nanmax(np.abs(err))
    # the sample whose interval holds the start is the one flagged first
    k = np.array([np.flatnonzero(row)[0] if row.any() else -1 for row in in_loss])
    hit = k >= 0
    assert np.all(t[k[hit]] <= ref[hit] + 1e-9) and np.all(ref[hit] < t[k[hit]] + 0.1 + 1e-5)


def test_the_miss_distance_keeps_its_precision_at_tangency():
    """Lines that graze the do365 disc (4000 ft) from 5-50 km away, missing by D (1 +- 1e-13):
    the verdict 'the line crosses the disc' (which decides a 35 s do365 interval) agrees with
    exact rational arithmetic on the same floats."""
    vol = daa.VOLUMES["do365"]
    D = vol.dthr_m
    rng = np.random.default_rng(2)
    n = 4000
    ang = rng.uniform(0, 2 * np.pi, n)
    vhat = np.stack([np.cos(ang), np.sin(ang)], 1)
    normal = np.stack([-np.sin(ang), np.cos(ang)], 1)
    delta = rng.choice([-1.0, 1.0], n) * 10 ** rng.uniform(-14, -12, n)
    s = normal * (D * (1 + delta))[:, None] - vhat * rng.uniform(5e3, 5e4, (n, 1))
    v = vhat * rng.uniform(20.0, 300.0, (n, 1))
    _, _, m2 = daa._t_star(s, v)
    d2 = Fraction(D) ** 2
    exact = np.array([(Fraction(a) * Fraction(d) - Fraction(b) * Fraction(c)) ** 2
                      / (Fraction(c) ** 2 + Fraction(d) ** 2) <= d2
                      for (a, b), (c, d) in zip(s, v, strict=True)])
    assert np.mean(m2 <= D * D) == pytest.approx(np.mean(exact), abs=0.3)  # both sides met
    assert np.array_equal(m2 <= D * D, exact)
    old = np.sum(s * s, 1) - np.sum(s * v, 1) ** 2 / np.sum(v * v, 1)  # the form it replaced
    assert not np.array_equal(old <= D * D, exact)  # which this test would have caught
