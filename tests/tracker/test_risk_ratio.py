"""tracker.risk_ratio against a hand computation, an exhaustive bootstrap of a tiny set, the
identity (both arms the same flights), and the interval's coverage by sampling."""

import itertools
import math

import numpy as np
import pytest
from scipy.stats import norm

from tracker import risk_ratio as rr

# Six encounters by hand: weights, NMAC unmitigated (n) and mitigated (m)
W = np.array([1.0, 2.0, 0.5, 4.0, 1.0, 1.5])  # sum 10
N = np.array([1, 1, 0, 1, 0, 1], bool)  # sum(w n) = 1 + 2 + 4 + 1.5 = 8.5, p_n = 0.85
M = np.array([0, 1, 1, 0, 0, 0], bool)  # sum(w m) = 2 + 0.5 = 2.5, p_m = 0.25


def test_ratio_and_induced_ratio_by_hand():
    s = rr.ratio_summary(M, N, W)
    assert s["ratio"]["value"] == pytest.approx(2.5 / 8.5)  # 0.2941
    # induced: encounter 2 only (m = 1, n = 0), weight 0.5
    assert s["induced"]["value"] == pytest.approx(0.5 / 8.5)
    # analytic se: w (m - p_m) = -0.25, 1.5, 0.375, -1, -0.25, -0.375; squares sum 3.65625
    assert s["ratio"]["se"] == pytest.approx(math.sqrt(3.65625) / 10 / 0.85)  # 0.22496
    # induced se: p = 0.05; w (ind - p) = -0.05, -0.1, 0.475, -0.2, -0.05, -0.075
    sq = 0.05**2 + 0.1**2 + 0.475**2 + 0.2**2 + 0.05**2 + 0.075**2
    assert s["induced"]["se"] == pytest.approx(math.sqrt(sq) / 10 / 0.85)
    c = s["counts"]
    assert (c["runs"], c["mitigated_events"], c["unmitigated_events"], c["induced_events"]) \
        == (6, 2, 4, 1)
    assert (c["weight_sum"], c["mitigated_weighted"], c["unmitigated_weighted"],
            c["induced_weighted"]) == pytest.approx((10.0, 2.5, 8.5, 0.5))
    assert rr.ratio_value(M, N, W) == pytest.approx(2.5 / 8.5)
    # Unweighted, the counts' ratio: 2 / 4
    assert rr.ratio_value(M, N) == pytest.approx(0.5)


def matlab_cper(stats, stat, alpha=0.05):
    """MATLAB's bias-corrected percentile interval, literally: z0 from the share below (and
    half the share equal), prctile at 100 Phi(2 z0 -+ z)."""
    stats = np.sort(np.asarray(stats, float))
    z0 = norm.ppf(np.mean(stats < stat) + np.mean(stats == stat) / 2)
    za = norm.ppf(alpha / 2)

    def prctile(p):  # the i-th of n at 100 (i - 0.5) / n, linear between (inf stays inf)
        n = len(stats)
        ranks = 100 * (np.arange(1, n + 1) - 0.5) / n
        j = np.searchsorted(ranks, p)
        if j == 0 or j == n:
            return float(stats[min(j, n - 1)])
        a, b = stats[j - 1], stats[j]
        f = (p - ranks[j - 1]) / (ranks[j] - ranks[j - 1])
        return float(b if np.isinf(b) and f > 0 else a + f * (b - a))

    return prctile(100 * norm.cdf(2 * z0 + za)), prctile(100 * norm.cdf(2 * z0 - za))


def test_bootstrap_interval_on_every_resample_of_a_small_set():
    """Four encounters, all 4^4 = 256 resamples handed in: the interval is MATLAB's cper of
    those ratios (0/0 resamples left out, as prctile leaves out NaN; x/0 is infinite)."""
    w = np.array([1.0, 3.0, 2.0, 0.5])
    n = np.array([1, 1, 0, 1], bool)
    m = np.array([0, 1, 1, 1], bool)
    idx = np.array(list(itertools.product(range(4), repeat=4)))
    lo, hi = rr.bootstrap_ci(m, n, w, indices=idx)
    x, y = w * m, w * n
    stats = [x[i].sum() / y[i].sum() if y[i].sum() > 0 else np.inf for i in idx
             if x[i].sum() > 0 or y[i].sum() > 0]
    ref = matlab_cper(stats, x.sum() / y.sum())
    assert (lo, hi) == pytest.approx(ref)
    assert lo < x.sum() / y.sum() < hi


def test_both_arms_the_same_flights_give_exactly_one():
    rng = np.random.default_rng(2)
    n = rng.random(300) < 0.2
    w = rng.uniform(0.1, 3.0, 300)
    s = rr.ratio_summary(n, n, w)
    assert s["ratio"]["value"] == 1.0
    assert s["ratio"]["ci95"] == [1.0, 1.0]
    assert s["induced"]["value"] == 0.0 and s["induced"]["ci95"] == [0.0, 0.0]


def test_no_nominal_event_gives_no_ratio():
    s = rr.ratio_summary(np.zeros(5, bool), np.zeros(5, bool), np.ones(5))
    assert s["ratio"]["value"] is None and s["ratio"]["ci95"] == [None, None]


def test_interval_covers_the_true_ratio_about_95_percent_of_the_time():
    """Sampled data sets of 400 weighted encounters (events nested: a mitigated event mostly
    happens where the nominal one did): the bias-corrected interval covers the population
    ratio in 90-98 % of 300 sets, and the analytic se is within 30 % of the ratio's spread."""
    rng = np.random.default_rng(7)
    count, sets = 400, 300
    # Population: weight w ~ U(0.2, 2); nominal event prob 0.3; mitigated given nominal 0.2,
    # given no nominal event 0.01. True ratio E[w m] / E[w n] with w independent of events:
    true = (0.3 * 0.2 + 0.7 * 0.01) / 0.3
    idx = rr.resample_indices(count, 1000, seed=5)
    hits, values, ses = 0, [], []
    for _ in range(sets):
        w = rng.uniform(0.2, 2.0, count)
        n = rng.random(count) < 0.3
        m = np.where(n, rng.random(count) < 0.2, rng.random(count) < 0.01)
        s = rr.ratio_summary(m, n, w, indices=idx)
        lo, hi = s["ratio"]["ci95"]
        hits += lo <= true <= hi
        values.append(s["ratio"]["value"])
        ses.append(s["ratio"]["se"])
    assert 0.90 <= hits / sets <= 0.98
    assert np.mean(ses) == pytest.approx(np.std(values), rel=0.3)
    assert np.mean(values) == pytest.approx(true, rel=0.05)


def test_bad_weights_are_refused():
    with pytest.raises(ValueError, match="weights"):
        rr.ratio_summary(M, N, -W)


def test_summaries_are_ratio_summary_on_the_same_resamples_drawn_in_blocks(monkeypatch):
    """Several ratios of one set, every interval from one stream of resamples drawn a block
    at a time: the documents ratio_summary gives each alone; the paired difference of two
    ratios is the bias-corrected percentile interval of the resampled differences."""
    rng = np.random.default_rng(3)
    n = rng.random(301) < 0.4
    a = n & (rng.random(301) < 0.3) | (rng.random(301) < 0.02)
    b = n & (rng.random(301) < 0.6)
    w = rng.random(301) + 0.2
    whole = {"a": rr.ratio_summary(a, n, w), "b": rr.ratio_summary(b, n, w)}
    monkeypatch.setattr(rr, "BLOCK_INDICES", 301 * 7)  # blocks of 7 resamples
    got = rr.summaries({"a": (a, n), "b": (b, n)}, w, differences=[("a", "b")])
    assert got["a"] == whole["a"] and got["b"] == whole["b"]
    idx = rr.resample_indices(301)
    x_a, x_b, y = (w * a)[idx].sum(1), (w * b)[idx].sum(1), (w * n)[idx].sum(1)
    diff = x_a / y - x_b / y
    va, vb = whole["a"]["ratio"]["value"], whole["b"]["ratio"]["value"]
    d = got["a - b"]
    assert d["value"] == pytest.approx(va - vb)
    lo, hi = matlab_cper(diff, va - vb)
    assert d["ci95"] == pytest.approx([lo, hi], abs=1e-12)
    assert rr.summaries({"a": (a[:0], n[:0])}, w[:0]) == {"a": None}
