"""Detect-and-avoid outputs of a chunk of runs: the track's predicted CPA and probabilities
(``tracker.daa``), its alerts, and the truth they are scored against.

The truth side uses the true relative trajectory at the sample times and the flown path
between them (``tracker.daa.truth_losses``): a loss of well clear that begins between samples
is found with its time.
"""

from __future__ import annotations

import numpy as np

from tracker import daa

# The per-step columns of the run tables (NaN where the track is not live).
ESTIMATE_COLUMNS = {
    "t_cpa_est_s": "t_cpa", "t_cpa_p16_s": "t_cpa_lo", "t_cpa_p84_s": "t_cpa_hi",
    "hmd_est_m": "hmd", "hmd_p16_m": "hmd_lo", "hmd_p84_m": "hmd_hi",
    "vmd_est_m": "vmd", "vmd_p16_m": "vmd_lo", "vmd_p84_m": "vmd_hi",
    "p_nmac": "p_nmac", "p_lowc": "p_lowc",
}


def config(scenario) -> daa.DaaConfig | None:
    d = scenario["daa"]
    if not d["enabled"]:
        return None
    return daa.DaaConfig(well_clear=d["well_clear"], lookahead_s=d["lookahead_s"],
                         alert_probability=d["alert_probability"],
                         alert_confirm_steps=d["alert_confirm_steps"], samples=d["samples"])


class ChunkDaa:
    """A chunk's DAA outputs: estimates for every run, truth-based facts where truth exists."""

    def __init__(self, cfg: daa.DaaConfig, t, z, P, live, x_true=None, components=None):
        self.cfg = cfg
        self.t = np.asarray(t, float)
        self.z = z
        self.est = daa.assess(t, z, P, live, cfg, components)
        self.truth = self.sums = None
        if x_true is not None:
            lowc, lowc_start = daa.truth_losses(x_true, t, cfg.volume)
            nmac, nmac_start = daa.truth_losses(x_true, t, daa.NMAC)
            self.truth = {"lowc": lowc, "lowc_start": lowc_start, "nmac": nmac,
                          "nmac_start": nmac_start,
                          "lowc_ahead": daa.loss_ahead(lowc_start, t, cfg.lookahead_s)}
            self.sums = daa.DaaSums.from_arrays(self.est.p_lowc, self.truth["lowc_ahead"])

    def columns(self, i):
        cols = {name: getattr(self.est, field)[i] for name, field in ESTIMATE_COLUMNS.items()}
        cols["alert"] = self.est.alert[i]
        if self.truth is not None:
            cols["nmac_true"] = self.truth["nmac"][i]
            cols["lowc_true"] = self.truth["lowc"][i]
            cols["lowc_ahead_true"] = self.truth["lowc_ahead"][i]
        return cols

    def facts(self, i):
        at = self.est.alert_time[i]
        f = {"alert_time_s": None if np.isnan(at) else float(at)}
        if self.truth is not None:
            tr = self.truth
            start = np.nanmin(tr["lowc_start"][i]) if tr["lowc"][i].any() else np.nan
            nmac_start = np.nanmin(tr["nmac_start"][i]) if tr["nmac"][i].any() else np.nan
            f.update(nmac=bool(tr["nmac"][i].any()),
                     nmac_start_s=None if np.isnan(nmac_start) else float(nmac_start),
                     lowc=bool(tr["lowc"][i].any()),
                     lowc_start_s=None if np.isnan(start) else float(start),
                     alert_lead_s=None if np.isnan(start) or np.isnan(at)
                     else float(start - at))
        return f


def truth_states(encounters):
    """(N, K, 6) true Cartesian relative states (NED) of the encounters."""
    return np.stack([np.concatenate([e.target_position - e.uav_position,
                                     e.target_velocity - e.uav_velocity], axis=1)
                     for e in encounters])


def metrics_section(cfg_dict, facts, sums, t, report_times):
    """metrics.json's ``daa`` section from the runs' facts and the merged per-step sums."""
    ok = [f for f in facts if "lowc" in f]
    lowc = np.array([f["lowc"] for f in ok], bool)
    start = np.array([np.nan if f["lowc_start_s"] is None else f["lowc_start_s"] for f in ok])
    alert = np.array([np.nan if f["alert_time_s"] is None else f["alert_time_s"] for f in ok])
    doc = {"well_clear": cfg_dict["well_clear"],
           "alert_probability": cfg_dict["alert_probability"],
           "alert_confirm_steps": cfg_dict["alert_confirm_steps"],
           "lookahead_s": cfg_dict["lookahead_s"], "samples": cfg_dict["samples"]}
    doc.update(daa.alerting_figures(lowc, start, alert))
    doc["nmac_runs"] = int(sum(f["nmac"] for f in ok))
    if sums is not None:
        s = sums.finish()
        idx = {f"{x:g}": int(np.argmin(np.abs(t - x))) for x in report_times
               if x <= t[-1] + 1e-9}
        doc["brier_at_s"] = {k: s["brier"][i] for k, i in idx.items()}
        doc["brier_runs_at_s"] = {k: s["brier_n"][i] for k, i in idx.items()}
        doc["brier_all_steps"] = s["brier_all_steps"]
        doc["reliability"] = s["reliability"]
    return doc
