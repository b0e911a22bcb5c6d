"""The time series of a run's recording (``plots/``): range and its sigma, the relative range
error, time to go, NEES and NIS with their 95 % bands, the IMM's model probabilities and
per-model ranges, the autopilots; and the y ranges their views open on."""

from __future__ import annotations

import functools

import numpy as np

from tracker import metrics

from .estimates import model_colors, model_display_names, range_sigma
from .palette import BAND_COLOR, ESTIMATE_COLOR, SIGMA_COLOR, TRUE_COLOR
from .rerun_sends import Series, log_series
from .scene import has_truth

PLOTS = "plots"
# Autopilot series (enc.columns "<side>_<key>", radians), plotted in deg/s and deg.
AUTOPILOT_SERIES = (
    ("turn_rate_cmd_rad_s", "turn rate cmd (deg/s)", (255, 255, 255), 1.0),
    ("turn_rate_rad_s", "turn rate (deg/s)", (66, 133, 244), 2.0),
    ("bank_cmd_rad", "bank cmd (deg)", (251, 188, 5), 1.0),
    ("roll_rad", "bank (deg)", (234, 67, 53), 2.0),
)


@functools.lru_cache(maxsize=8)
def _chi2_band(dof):
    return tuple(metrics.chi2_band(1, dof)[0])


def time_series(enc, res, i=0):
    """The time series of run ``i``: {entity under ``plots/``: Series}. Without truth: the
    estimates and the NIS only."""
    t = np.asarray(enc.t, float)
    z, P, live = res.z[i], res.P[i], np.asarray(res.live[i], bool)
    zl = np.where(live[:, None], z, np.nan)
    est, true, band = ESTIMATE_COLOR, TRUE_COLOR, BAND_COLOR
    truth = has_truth(enc)
    out = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        r_true = 1.0 / enc.z_true[:, 0] if truth else np.full(len(t), np.nan)
        r_est = 1.0 / zl[:, 0]
        sigma = np.where(live, range_sigma(z, P), np.nan)
        out[f"{PLOTS}/range"] = Series(
            t, np.column_stack([r_true, r_est, r_est - sigma, r_est + sigma]),
            ["true", "estimate", "estimate - 1 sigma", "estimate + 1 sigma"],
            [true, est, SIGMA_COLOR, SIGMA_COLOR], [1.5, 2.0, 1.0, 1.0])
        out[f"{PLOTS}/range_sigma"] = Series(
            t, np.column_stack([sigma, np.abs(r_est - r_true)]),
            ["sigma_range (first order)", "|r_est - r|"], [est, true], [2.0, 1.5])
        if truth:
            out[f"{PLOTS}/range_error"] = Series(
                t, metrics.relative_range_error(zl, enc.z_true), ["(r_est - r) / r"], [est],
                [2.0])
        ttg_true = metrics.time_to_go(enc.z_true) if truth else np.full(len(t), np.nan)
        out[f"{PLOTS}/time_to_go"] = Series(
            t, np.column_stack([ttg_true, metrics.time_to_go(zl)]), ["true", "estimate"],
            [true, est], [1.5, 2.0])
    stats = [("nis", res.nis[i], 2)]
    if truth:
        with np.errstate(divide="ignore", invalid="ignore"):
            nees = metrics.nees(metrics.state_error(zl, enc.z_true)[None], P[None])[0]
        stats.insert(0, ("nees", nees, 6))
    for key, values, dof in stats:
        lo, hi = _chi2_band(dof)
        out[f"{PLOTS}/{key}"] = Series(
            t, np.column_stack([values, np.full(len(t), lo), np.full(len(t), hi)]),
            [key.upper(), f"chi2({dof}) 2.5 %", f"chi2({dof}) 97.5 %"], [est, band, band],
            [2.0, 1.0, 1.0])
    mu = res.model_probabilities[i]
    if mu.shape[1] > 1:
        m = mu.shape[1]
        out[f"{PLOTS}/model_probability"] = Series(
            t, np.where(live[:, None], mu, np.nan), model_display_names(enc.scenario, m),
            model_colors(enc.scenario, m), [2.0] * m)
    model_z = getattr(res, "model_z", None)
    if model_z is not None and np.shape(model_z)[2] > 1:
        mz = np.where(live[:, None, None], np.asarray(model_z[i], float), np.nan)
        m = mz.shape[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"{PLOTS}/range_models"] = Series(
                t, 1.0 / mz[:, :, 0],
                [f"{name} range" for name in model_display_names(enc.scenario, m)],
                model_colors(enc.scenario, m), [1.5] * m)
    cols = enc.columns or {}
    for side in ("uav", "target"):
        keys = [f"{side}_{key}" for key, *_ in AUTOPILOT_SERIES]
        if all(k in cols for k in keys):
            out[f"{PLOTS}/autopilot/{side}"] = Series(
                t, np.rad2deg(np.column_stack([cols[k] for k in keys])),
                [name for _, name, _, _ in AUTOPILOT_SERIES],
                [c for *_, c, _ in AUTOPILOT_SERIES], [w for *_, w in AUTOPILOT_SERIES])
    return out


def log_time_series(rec, enc, res, i=0):
    """Log ``time_series`` (entities under ``plots/``); returns their paths."""
    return log_series(rec, time_series(enc, res, i))


def statistic_axis(values, dof, quantile=0.95, headroom=1.15):
    """The y range of a NEES or NIS plot: from 0 to the larger of 1.5 times the band's top and
    the run's ``quantile`` (a few spikes do not squash the band; the band always shows)."""
    hi = _chi2_band(dof)[1]
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    top = float(np.quantile(v, quantile)) * headroom if v.size else 0.0
    return (0.0, max(1.5 * hi, top))


def sigma_axis(values, quantile=0.95, headroom=1.15):
    """The y range of the range-sigma plot: from 0 to its ``quantile`` (the early, wide sigma
    of an unobservable range does not squash the rest), at least 1 m."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return (0.0, max(float(np.quantile(v, quantile)) * headroom if v.size else 0.0, 1.0))
