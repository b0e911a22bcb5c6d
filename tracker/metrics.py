"""Performance and consistency metrics over runs (thesis table 4.2, plus NEES and NIS).

All take per-run, per-step arrays (N runs, K steps) and a ``live`` mask (N, K): a statistic at
a step is taken over the runs whose track is live there, and is NaN where none is. Errors are
estimate minus truth in the level frame, azimuth wrapped.

- ``rmse``: per step and state, sqrt(mean over live runs of err^2); ``time_mean`` averages it.
- ``mean_sigma``: sqrt(mean over live runs of P_ii), to hold against the RMSE.
- ``relative_range_error``: (r_est - r) / r with r = 1/z1; ``time_to_go``: -1/z4.
- ``nees`` (6 dof, in MSC) and ``nis`` (2 dof, on updated steps) per run and step;
  ``average_over_runs`` gives ANEES/ANIS, and ``chi2_band`` the two-sided 95% band of an
  average of n independent chi-square(dof) values: chi2.ppf([0.025, 0.975], n dof) / n.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import chi2

from .msc import wrap_angle


def state_error(z_est, z_true):
    err = np.asarray(z_est, float) - np.asarray(z_true, float)
    err[..., 1] = wrap_angle(err[..., 1])
    return err


def _masked(values, live):
    live = np.asarray(live, bool)
    extra = values.ndim - live.ndim
    m = live.reshape(live.shape + (1,) * extra)
    return np.where(m, values, np.nan), m


def count_live(live):
    return np.asarray(live, bool).sum(axis=0)


def rmse(err, live):
    """Root mean square over live runs, per step (and trailing dims): (N, K, ...) -> (K, ...)."""
    v, m = _masked(np.asarray(err, float) ** 2, live)
    n = np.broadcast_to(m, v.shape).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(np.nansum(v, axis=0) / np.maximum(n, 1)), np.nan)


def mean_sigma(P, live):
    """sqrt(mean over live runs of the diagonal of P): (N, K, 6, 6) -> (K, 6)."""
    diag = np.diagonal(np.asarray(P, float), axis1=-2, axis2=-1)
    v, m = _masked(diag, live)
    n = np.broadcast_to(m, v.shape).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(np.nansum(v, axis=0) / np.maximum(n, 1)), np.nan)


def time_mean(series, t=None, t_min=None, t_max=None):
    """Mean over time steps (optionally within [t_min, t_max]) of a per-step series, NaN-aware."""
    s = np.asarray(series, float)
    if t is not None:
        t = np.asarray(t, float)
        sel = np.ones_like(t, bool)
        if t_min is not None:
            sel &= t >= t_min
        if t_max is not None:
            sel &= t <= t_max
        s = s[sel]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: NaN is the answer
        return np.nanmean(s, axis=0)


def relative_range_error(z_est, z_true):
    """(r_est - r) / r = z1_true / z1_est - 1."""
    return np.asarray(z_true)[..., 0] / np.asarray(z_est)[..., 0] - 1.0


def time_to_go(z):
    """-1/z4 = -r/rdot (s); positive while closing."""
    return -1.0 / np.asarray(z)[..., 3]


def nees(err, P):
    """err^T P^-1 err per run and step: (N, K, 6), (N, K, 6, 6) -> (N, K)."""
    err = np.asarray(err, float)
    P = np.asarray(P, float)
    out = np.full(err.shape[:-1], np.nan)
    ok = np.all(np.isfinite(err), -1) & np.all(np.isfinite(P), (-1, -2))
    if ok.any():
        sol = np.linalg.solve(P[ok], err[ok][..., None])[..., 0]
        out[ok] = np.sum(err[ok] * sol, axis=-1)
    return out


def average_over_runs(values, mask):
    """Mean over runs where mask is true, per step; returns (mean (K,), count (K,))."""
    v, m = _masked(np.asarray(values, float), mask)
    n = m.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.nansum(v, axis=0) / np.maximum(n, 1), np.nan), n


def chi2_band(n_runs, dof, confidence=0.95):
    """Two-sided band for the average of n_runs chi-square(dof) values: (K, 2), NaN where 0."""
    n = np.atleast_1d(np.asarray(n_runs, float))
    a = (1.0 - confidence) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = chi2.ppf(a, n * dof) / n
        hi = chi2.ppf(1.0 - a, n * dof) / n
    band = np.stack([lo, hi], axis=-1)
    band[n <= 0] = np.nan
    return band


def summarise(result, z_true):
    """The standard set of metrics of a ``TrackResult`` against the true MSC states (N, K, 6)."""
    live = result.live
    err = state_error(result.z, z_true)
    rrel = relative_range_error(result.z, z_true)
    ttg_err = time_to_go(result.z) - time_to_go(z_true)
    nees_runs = nees(np.where(live[..., None], err, np.nan), result.P)
    anees, n_nees = average_over_runs(nees_runs, live)
    upd = result.updated & live
    anis, n_nis = average_over_runs(result.nis, upd)
    out = {
        "t": result.t,
        "n_tracks": count_live(live),
        "rmse": rmse(err, live),  # (K, 6)
        "rmse_rrel": rmse(rrel, live),
        "rmse_ttg": rmse(ttg_err, live),
        "sigma": mean_sigma(result.P, live),
        "nees": nees_runs,
        "anees": anees,
        "nees_band_95": chi2_band(n_nees, 6),
        "anis": anis,
        "nis_band_95": chi2_band(n_nis, 2),
        "model_probabilities": average_over_runs(result.model_probabilities, live)[0],
    }
    out["rmse_time_mean"] = time_mean(out["rmse"])
    return out
