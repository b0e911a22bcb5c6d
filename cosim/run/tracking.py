"""Tracking a recorded file (a user's bearings, docs/record-format.md) with the simulator's own
tracker defaults: ``cosim track``.

The tracker set-up is the scenario schema's: ``DEFAULTS["tracker"]`` and the sensor's noise
sigmas, changed by ``--set tracker.KEY=VALUE`` (and ``sensor.sigma_*_mrad``, which set R, and
``sensor.fov_*_deg``, which only draw the field of view in a recording) through the schema's
own validation, and turned into a ``TrackerConfig`` by ``engine.tracker_config``, as every
simulated run is. There is no truth: a track starts from the bearings alone (the prior of
``tracker.prior``, narrowed by a user's guesses where given); ``--scenario`` takes a
scenario's sensor, tracker and DAA settings, so a run's own ``record.parquet`` tracked with
its scenario gives the run's estimates bit for bit.
"""

from __future__ import annotations

import numpy as np

from tracker import metrics
from tracker.msc import msc_to_cartesian
from tracker.track import TrackResult, track_record

from ..scenario import ScenarioError, resolve, resolve_table
from ..scenario.schema import check_trackable
from . import engine, risk

# The scenario keys a record's tracking reads; the others describe a simulation.
TRACK_KEYS = ("tracker.", "sensor.sigma_az_mrad", "sensor.sigma_el_mrad", "sensor.fov_az_deg",
              "sensor.fov_el_deg", "sensor.detection_range_m", "sensor.detection_model",
              "sensor.detection_width_m", "daa.")


def tracking_scenario(overrides=(), scenario=None):
    """The scenario (``scenario``: a built-in name or a TOML file; default the schema's
    defaults) with ``overrides`` (``tracker.*`` and the sensor keys above), validated by the
    schema. Raises ``ScenarioError`` naming a key that is not allowed."""
    for text in overrides:
        key = text.split("=", 1)[0].strip()
        if not key.startswith(TRACK_KEYS):
            raise ScenarioError(f"--set {key}: not a tracking key; allowed with cosim track: "
                                "tracker.KEY, sensor.sigma_az_mrad, sensor.sigma_el_mrad, "
                                "sensor.fov_az_deg, sensor.fov_el_deg, "
                                "sensor.detection_range_m, sensor.detection_model, "
                                "sensor.detection_width_m, daa.KEY")
    if scenario is not None:
        sc = resolve(scenario, overrides)
    else:
        sc = resolve_table({"name": "track"}, overrides)
    check_trackable(sc)
    return sc


def check_start(scenario, init_range_m, init_closing_speed_mps):
    """A record has no truth: ``tracker.initial_guess`` must be a start that needs none
    ("bearings", or "head-on" / "thesis" with both guesses). Raises ``ScenarioError``."""
    start = scenario["tracker"]["initial_guess"]
    if start == "truth":
        raise ScenarioError('tracker.initial_guess: "truth" starts from the true state, which '
                            'a record does not have; allowed with cosim track: "bearings", or '
                            '"head-on" / "thesis" with --init-range-m and '
                            "--init-closing-speed-mps")
    if start in ("head-on", "thesis") and (init_range_m is None or init_closing_speed_mps is None):
        raise ScenarioError(f"tracker.initial_guess: {start!r} starts from a guess; allowed: "
                            "give --init-range-m and --init-closing-speed-mps, or the "
                            'default "bearings"')


def start_used(scenario, init_range_m, init_closing_speed_mps):
    """What a record's track started from (summary.json's ``start``)."""
    cfg = engine.tracker_config(scenario)
    kind = scenario["tracker"]["initial_guess"]
    if kind != "bearings":
        return {"kind": kind, "init_range_m": init_range_m,
                "init_closing_speed_mps": init_closing_speed_mps}
    out = {"kind": "bearings", "prior_range_m": list(cfg.prior_range_m),
           "prior_speed_mps": list(cfg.prior_speed_mps),
           "prior_climb_mps": cfg.prior_climb_sigma_mps, "heading": "unknown (uniform)",
           "mixture_components": cfg.mixture_cells().components}
    if init_range_m is not None:
        out["narrowed_by_range_m"] = [init_range_m, cfg.sigma_range_m]
    if init_closing_speed_mps is not None:
        out["narrowed_by_closing_speed_mps"] = [init_closing_speed_mps, cfg.sigma_speed_mps]
    return out


def track_file_record(record, scenario, init_range_m=None,
                      init_closing_speed_mps=None) -> TrackResult:
    """Track one record with the scenario's tracker set-up: from the bearings alone (the
    default ``tracker.initial_guess = "bearings"``; a range or closing-speed guess narrows
    the prior), or from a guess with "head-on" or "thesis" (see ``track_record``)."""
    cfg = engine.tracker_config(scenario)
    return track_record(record, cfg, init_range_m, init_closing_speed_mps,
                        start=scenario["tracker"]["initial_guess"])


def track_daa(record, res, scenario):
    """The DAA outputs of a tracked record (``cosim.run.risk.ChunkDaa`` without truth), or
    None with ``daa.enabled = false``."""
    cfg = risk.config(scenario)
    return None if cfg is None else risk.ChunkDaa(cfg, record.t, res.z, res.P, res.live,
                                                  components=res.components)


def track_columns(record, res, i=0):
    """track.parquet: one row per record row, in the run tables' vocabulary (docs/tables.md):
    every estimate ends ``_est`` before its unit, as in run.parquet."""
    z, P = res.z[i], res.P[i]
    live = np.asarray(res.live[i], bool)
    cols = {"t_s": record.t, "track_id": metrics.track_ids(res)[i].astype(np.int64), "live": live,
            "updated": np.asarray(res.updated[i], bool)}
    for j in range(6):
        cols[f"z{j + 1}_est"] = z[:, j]
    for j in range(6):
        cols[f"sigma_z{j + 1}"] = np.sqrt(P[:, j, j])
    with np.errstate(divide="ignore", invalid="ignore"):
        cols["range_est_m"] = 1.0 / z[:, 0]
        cols["sigma_range_m"] = np.sqrt(P[:, 0, 0]) / z[:, 0] ** 2  # first order
        cols["range_rate_est_mps"] = z[:, 3] / z[:, 0]
        cols["ttg_est_s"] = metrics.time_to_go(z)
        rel = msc_to_cartesian(np.where(live[:, None], z, np.nan))
    for j, axis in enumerate(("north", "east", "down")):
        cols[f"target_{axis}_est_m"] = record.position[:, j] + rel[:, j]
    cols["nis"] = res.nis[i]
    for j in range(res.model_probabilities.shape[2]):
        cols[f"mu{j + 1}"] = res.model_probabilities[i, :, j]
    if getattr(res, "daa", None) is not None:  # track_daa's outputs, set by the caller
        cols.update(res.daa.columns(i))
    return cols


def track_summary(record, res, scenario, init, source, i=0):
    """summary.json: the set-up, the track's life, the last estimate and the truth-free
    consistency check (the innovations of a consistent filter are white, so the summed NIS
    over n updates is chi-square with 2n dof: its time mean against that band)."""
    cols = track_columns(record, res, i)
    live = cols["live"]
    nis = res.nis[i][np.isfinite(res.nis[i])]
    band = metrics.chi2_band(nis.size, 2)[0] if nis.size else [None, None]
    last = int(np.flatnonzero(live)[-1]) if live.any() else None
    reason = res.end_reason[i] if res.end_reason else ""
    out = {
        "record": str(source),
        "rows": len(record),
        "bearings": int(record.valid.sum()),
        "duration_s": float(record.t[-1] - record.t[0]),
        **init,
        "tracker": scenario["tracker"],
        "sensor_sigma_mrad": [scenario["sensor"]["sigma_az_mrad"],
                              scenario["sensor"]["sigma_el_mrad"]],
        "tracks": int(len(set(cols["track_id"][live].tolist()))),
        "track_start_s": float(record.t[np.flatnonzero(live)[0]]) if live.any() else None,
        "track_end": reason or None,
        "track_end_s": None if not reason else float(res.end_time[i]),
        "updates": int(nis.size),
        "mean_nis": float(nis.mean()) if nis.size else None,
        "nis_band_95": [float(b) if b is not None else None for b in band],
    }
    out["nis_consistent"] = None if not nis.size else bool(band[0] <= out["mean_nis"] <= band[1])
    if last is not None:  # the last estimate (summary.json's names: no truth to tell apart)
        out["last"] = {k: float(cols[c][last]) for k, c in (
            ("t_s", "t_s"), ("range_m", "range_est_m"), ("sigma_range_m", "sigma_range_m"),
            ("range_rate_mps", "range_rate_est_mps"), ("ttg_s", "ttg_est_s"))}
    if getattr(res, "daa", None) is not None:
        d = res.daa
        out["daa"] = {"well_clear": d.cfg.well_clear, "lookahead_s": d.cfg.lookahead_s,
                      "alert_probability": d.cfg.alert_probability,
                      "alert_confirm_steps": d.cfg.alert_confirm_steps, **d.facts(i),
                      "max_p_lowc": float(np.nanmax(d.est.p_lowc[i])) if live.any() else None,
                      "max_p_nmac": float(np.nanmax(d.est.p_nmac[i])) if live.any() else None}
    return out
