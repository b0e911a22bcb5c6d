"""How much risk a mitigation leaves: RTCA DO-365's risk ratio, induced risk ratio and
loss-of-well-clear ratio, computed from per-encounter outcomes and importance weights.

The same encounters are flown unmitigated (the nominal) and mitigated; each encounter i has an
importance weight w_i (its encounter model's likelihood over the proposal it was drawn from)
and two outcomes, an event (NMAC for the risk ratio, loss of well clear for the LoWC ratio) in
the mitigated flight m_i and in the unmitigated one n_i. The definitions are MIT Lincoln
Laboratory's DEGAS ones (degas-core, ``code/metrics_code/metrics_calc/computeMetric.m``, used by
``calcRiskRatio.m`` and ``calcLowcRatio.m``):

- p_m = sum(w m) / sum(w), p_n = sum(w n) / sum(w); the ratio is p_m / p_n;
- the induced ratio counts the mitigated events that did not happen unmitigated:
  sum(w max(m - n, 0)) / sum(w) / p_n;
- the analytic standard error is sqrt(sum((w (m - p_m))^2)) / sum(w) / p_n (the nominal taken as
  fixed; DEGAS cites White 1980, Theorem 2);
- the 95 % confidence interval is a bootstrap of the encounters (pairs (w m, w n) resampled
  together) with the statistic sum(w m) / sum(w n), by the bias-corrected percentile method
  (MATLAB's ``bootci(..., 'type', 'cper')``): z0 = Phi^-1(share of resampled ratios below the
  ratio + half the share equal to it), and the interval is the resampled ratios' percentiles
  Phi(2 z0 -+ 1.96) (MATLAB's ``prctile``, numpy's "hazen" percentiles). DEGAS draws 100
  resamples; ``RESAMPLES`` draws more, from a fixed seed, so the interval is the same every time.

The induced ratio gets the same standard error and interval, with max(m - n, 0) as its metric.
``summaries`` gives several ratios of one set of encounters with every interval from the same
resamples, drawn a block at a time (the same draws as ``resample_indices``, so the same
intervals), so that a study of any size fits in memory. Everything is batch-first over
encounters and depends on numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr, ndtri

RESAMPLES = 2000
BOOTSTRAP_SEED = 20240101  # the one constant behind every interval
CONFIDENCE = 0.95


def _as_arrays(mitigated, unmitigated, weights):
    m = np.asarray(mitigated, bool).astype(float)
    n = np.asarray(unmitigated, bool).astype(float)
    w = np.ones_like(m) if weights is None else np.asarray(weights, float)
    if not (m.shape == n.shape == w.shape) or m.ndim != 1:
        raise ValueError("mitigated, unmitigated and weights must be equal-length 1-d arrays")
    if np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("weights must be positive and finite")
    return m, n, w


def ratio_value(mitigated, unmitigated, weights=None):
    """p_m / p_n (NaN when the nominal has no event)."""
    m, n, w = _as_arrays(mitigated, unmitigated, weights)
    den = np.sum(w * n)
    return float(np.sum(w * m) / den) if den > 0 else float("nan")


def analytic_se(metric, nominal, weights):
    """DEGAS's analytic standard error of sum(w metric) / sum(w nominal)."""
    m, n, w = _as_arrays(metric, nominal, weights)
    sw = np.sum(w)
    p_n = np.sum(w * n) / sw
    if p_n <= 0:
        return float("nan")
    p_m = np.sum(w * m) / sw
    return float(np.sqrt(np.sum((w * (m - p_m)) ** 2)) / sw / p_n)


def resample_indices(count, resamples=RESAMPLES, seed=BOOTSTRAP_SEED):
    """(resamples, count) encounter indices drawn with replacement, from a fixed seed."""
    return np.random.default_rng(seed).integers(0, count, size=(resamples, count))


def bootstrap_ci(metric, nominal, weights, indices=None, confidence=CONFIDENCE):
    """The bias-corrected percentile interval [lo, hi] of sum(w metric) / sum(w nominal) over
    the resampled encounters (``indices`` from ``resample_indices``)."""
    m, n, w = _as_arrays(metric, nominal, weights)
    x, y = w * m, w * n
    den = y.sum()
    if den <= 0:
        return [float("nan"), float("nan")]
    idx = resample_indices(m.size) if indices is None else indices
    return _interval(x.sum() / den, x[idx].sum(axis=1), y[idx].sum(axis=1), confidence)


def _interval(stat, boot_x, boot_y, confidence=CONFIDENCE):
    """The bias-corrected percentile interval of the statistic ``stat`` from the resampled
    sums of its numerator and denominator."""
    with np.errstate(invalid="ignore", divide="ignore"):
        boot = boot_x / boot_y
    return _percentile_interval(stat, boot, confidence)


def _percentile_interval(stat, boot, confidence=CONFIDENCE):
    """The bias-corrected percentile interval of ``stat`` from its resampled values."""
    boot = boot[~np.isnan(boot)]  # a resample without a nominal event: 0/0, left out
    if not boot.size:
        return [float("nan"), float("nan")]
    z0 = ndtri(np.mean(boot < stat) + np.mean(boot == stat) / 2.0)
    z_alpha = ndtri((1.0 - confidence) / 2.0)
    lo_pct = 100.0 * ndtr(2.0 * z0 + z_alpha)
    hi_pct = 100.0 * ndtr(2.0 * z0 - z_alpha)
    boot = np.sort(boot)
    return [prctile(boot, lo_pct), prctile(boot, hi_pct)]


def prctile(sorted_values, pct):
    """MATLAB's ``prctile`` of sorted values: the i-th smallest of n sits at 100 (i - 0.5) / n,
    linear between, the ends beyond (numpy's "hazen"; an infinite neighbour wins)."""
    x = np.asarray(sorted_values, float)
    pos = min(max(pct / 100.0 * x.size - 0.5, 0.0), x.size - 1.0)
    i = int(np.floor(pos))
    f = pos - i
    a, b = x[i], x[min(i + 1, x.size - 1)]
    if f == 0.0 or a == b:
        return float(a)
    if not (np.isfinite(a) and np.isfinite(b)):
        return float(b)
    return float(a + f * (b - a))


def ratio_summary(mitigated, unmitigated, weights=None, indices=None):
    """value, analytic se and bootstrap ci95 of the ratio and of its induced part, and the
    counts behind them (unweighted and weighted)."""
    m, n, w = _as_arrays(mitigated, unmitigated, weights)
    idx = resample_indices(m.size) if indices is None else indices
    induced = np.maximum(m - n, 0.0)
    den = np.sum(w * n)

    def block(metric):
        return {"value": float(np.sum(w * metric) / den) if den > 0 else None,
                "se": _none(analytic_se(metric, n, w)),
                "ci95": [_none(v) for v in bootstrap_ci(metric, n, w, idx)]}

    return {
        "ratio": block(m),
        "induced": block(induced),
        "counts": event_counts(m, n, induced, w),
    }


def _none(v):
    return None if v is None or not np.isfinite(v) else float(v)


# The most encounter indices one block of resamples holds (int64: 160 MB)
BLOCK_INDICES = 20_000_000


def resample_sums(columns, resamples=RESAMPLES, seed=BOOTSTRAP_SEED):
    """(resamples, C) sums of the columns (C, count) over each resample of the encounters:
    the resamples of ``resample_indices(count, resamples, seed)``, drawn a block of
    resamples at a time (the same draws, the same sums) so any count fits in memory."""
    columns = np.atleast_2d(np.asarray(columns, float))
    count = columns.shape[1]
    out = np.empty((resamples, columns.shape[0]))
    rng = np.random.default_rng(seed)
    block = max(1, BLOCK_INDICES // max(count, 1))
    for a in range(0, resamples, block):
        b = min(resamples, a + block)
        idx = rng.integers(0, count, size=(b - a, count))
        for j, col in enumerate(columns):
            out[a:b, j] = col[idx].sum(axis=1)
    return out


def summaries(cases, weights=None, resamples=RESAMPLES, seed=BOOTSTRAP_SEED, differences=()):
    """``ratio_summary`` of several (mitigated, unmitigated) pairs of the same encounters,
    ``cases`` {name: (mitigated, unmitigated)}, every interval from the same resamples (those
    ``ratio_summary`` draws by default: the same documents) drawn a block at a time:
    {name: summary}, None for each when there are no encounters. ``differences``: pairs
    (a, b) of cases; each gives {"a - b": {"value", "ci95"}}, the difference of the two ratios
    and its bias-corrected percentile interval over the same resamples (paired)."""
    names = list(cases)
    if not names:
        return {}
    arrays = {k: _as_arrays(*cases[k], weights) for k in names}
    count = next(iter(arrays.values()))[0].size
    if count == 0:
        return {**dict.fromkeys(names), **{f"{a} - {b}": None for a, b in differences}}
    columns, where = [], {}
    for k in names:
        m, n, w = arrays[k]
        induced = np.maximum(m - n, 0.0)
        where[k] = len(columns)
        columns += [w * m, w * induced, w * n]
    boot = resample_sums(columns, resamples, seed)
    out = {}
    for k in names:
        m, n, w = arrays[k]
        induced = np.maximum(m - n, 0.0)
        j = where[k]
        den = np.sum(w * n)

        def block(metric, col, den=den, n=n, w=w, j=j):
            value = float(np.sum(w * metric) / den) if den > 0 else None
            ci = [float("nan")] * 2 if den <= 0 else _interval(
                np.sum(w * metric) / den, boot[:, j + col], boot[:, j + 2])
            return {"value": value, "se": _none(analytic_se(metric, n, w)),
                    "ci95": [_none(v) for v in ci]}

        out[k] = {
            "ratio": block(m, 0),
            "induced": block(induced, 1),
            "counts": event_counts(m, n, induced, w),
        }
    for a, b in differences:
        va, vb = out[a]["ratio"]["value"], out[b]["ratio"]["value"]
        if va is None or vb is None:
            out[f"{a} - {b}"] = {"value": None, "ci95": [None, None]}
            continue
        ja, jb = where[a], where[b]
        with np.errstate(invalid="ignore", divide="ignore"):
            diff = boot[:, ja] / boot[:, ja + 2] - boot[:, jb] / boot[:, jb + 2]
        out[f"{a} - {b}"] = {"value": va - vb, "ci95": [
            _none(v) for v in _percentile_interval(va - vb, diff)]}
    return out


def event_counts(m, n, induced, w):
    """The counts behind a ratio: runs, weights, and the mitigated, unmitigated and induced
    events, plain and weighted."""
    return {"runs": int(m.size), "weight_sum": float(w.sum()),
            "mitigated_events": int(m.sum()), "unmitigated_events": int(n.sum()),
            "induced_events": int(induced.sum()),
            "mitigated_weighted": float(np.sum(w * m)),
            "unmitigated_weighted": float(np.sum(w * n)),
            "induced_weighted": float(np.sum(w * induced))}
