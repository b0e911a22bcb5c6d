"""The detect-and-avoid part of a run's Rerun recording (``recording.write_run_recording``
calls ``log_daa`` when the run carries DAA outputs, ``cosim.run.risk.ChunkDaa``).

- ``plots/daa/probability``: p_lowc and p_nmac per step, with the alert threshold;
- ``plots/daa/alert``: the alert state, 0 or 1 per step, drawn as steps;
- ``plots/daa/t_cpa``: predicted time to the horizontal CPA, at the estimate and its 16th/84th
  percentiles; ``plots/daa/miss``: horizontal miss (estimate, percentiles) and vertical miss;
- ``events/daa``: text events: the alert (its first step; its ends and new starts after it)
  and, with truth, the start of the true loss of well clear and of an NMAC;
- ``world/daa/cpa``: in 3D, the own-ship's and the intruder's predicted positions at the CPA
  joined by the miss vector, and a box of the 16-84 % spreads of the horizontal and vertical
  miss around the intruder's point (bounded for display like the covariance ellipsoid: an
  unbounded spread, which a range that may be infinite gives, is drawn orange at 10 km).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from tracker.msc import msc_to_cartesian

from .estimates import ELLIPSOID_MAX_SEMI_AXIS_M
from .events import log_text_events
from .palette import CLIPPED_COLOR, TARGET_COLOR, TRUE_COLOR, UAV_COLOR
from .plots import PLOTS
from .rerun_sends import Series, log_series, rgba, send, send_strips

DAA_PLOTS = f"{PLOTS}/daa"
ALERT = f"{DAA_PLOTS}/alert"
EVENTS = "events/daa"
CPA = "world/daa/cpa"
CPA_SPREAD = "world/daa/cpa/spread"
P_LOWC_COLOR = (234, 67, 53)
P_NMAC_COLOR = (160, 40, 160)
ALERT_COLOR = (255, 170, 0, 140)  # broad and translucent: p_lowc shows through
SPREAD_COLOR = (250, 160, 60, 200)


def daa_series(enc, chunk_daa, i):
    """Run ``i``'s DAA time series, {entity: Series} ({} without DAA outputs)."""
    if chunk_daa is None:
        return {}
    t = np.asarray(enc.t, float)
    est, cfg = chunk_daa.est, chunk_daa.cfg
    thr = np.full(len(t), cfg.alert_probability)
    with np.errstate(invalid="ignore"):
        clip = np.where(np.isfinite(est.hmd_hi[i]), est.hmd_hi[i], np.nan)
    return {
        f"{DAA_PLOTS}/probability": Series(
            t, np.column_stack([est.p_lowc[i], est.p_nmac[i], thr]),
            [f"p_lowc ({cfg.well_clear})", "p_nmac", "alert threshold"],
            [P_LOWC_COLOR, P_NMAC_COLOR, TRUE_COLOR], [2.0, 2.0, 1.0]),
        # The alert state, 0 or 1 at every step, drawn as steps: on from its first step.
        ALERT: Series(t, np.asarray(est.alert[i], float)[:, None], ["alert (0/1)"],
                      [ALERT_COLOR], [7.0], step=True),
        f"{DAA_PLOTS}/t_cpa": Series(
            t, np.column_stack([est.t_cpa[i], est.t_cpa_lo[i], est.t_cpa_hi[i]]),
            ["t_cpa estimate", "16 %", "84 %"], [P_LOWC_COLOR, TRUE_COLOR, TRUE_COLOR],
            [2.0, 1.0, 1.0]),
        f"{DAA_PLOTS}/miss": Series(
            t, np.column_stack([est.hmd[i], est.hmd_lo[i], clip, est.vmd[i]]),
            ["horizontal miss", "16 %", "84 %", "vertical miss (+ above)"],
            [P_LOWC_COLOR, TRUE_COLOR, TRUE_COLOR, UAV_COLOR], [2.0, 1.0, 1.0, 2.0]),
    }


def log_daa(rec, enc, chunk_daa, i):
    """Log run ``i``'s DAA outputs; returns the entity paths logged."""
    if chunk_daa is None:
        return []
    t = np.asarray(enc.t, float)
    out = log_series(rec, daa_series(enc, chunk_daa, i))
    out += log_text_events(rec, EVENTS, daa_events(t, chunk_daa, i), t[-1])
    out += _cpa_scene(rec, enc, t, chunk_daa, i)
    return out


def daa_events(t, chunk_daa, i):
    """[(t, level, text)]: the alert (its first step, at the run's ``alert_time_s``), each
    later end and new start of it, and with truth the start of the true loss of well clear and
    of an NMAC."""
    est, cfg = chunk_daa.est, chunk_daa.cfg
    ev = []
    alert = np.asarray(est.alert[i], bool)
    changes = np.flatnonzero(alert[1:] != alert[:-1]) + 1
    if alert.size and alert[0]:
        changes = np.concatenate([[0], changes])
    for n, k in enumerate(changes):
        if alert[k]:
            what = "DAA alert" if n == 0 else "DAA alert again"
            ev.append((t[k], "WARN", f"{what}: p_lowc {est.p_lowc[i, k]:.2f} >= "
                                     f"{cfg.alert_probability:g} for {cfg.alert_confirm_steps} "
                                     f"steps ({cfg.well_clear}); CPA in "
                                     f"{est.t_cpa[i, k]:.1f} s, {est.hmd[i, k]:.0f} m"))
        elif np.isfinite(est.p_lowc[i, k]):
            ev.append((t[k], "INFO", f"DAA alert ends: p_lowc {est.p_lowc[i, k]:.2f}"))
        else:
            ev.append((t[k], "INFO", "DAA alert ends: no estimate"))
    facts = chunk_daa.facts(i)
    for key, what in (("lowc_start_s", f"truth: loss of well clear ({cfg.well_clear})"),
                      ("nmac_start_s", "truth: NMAC")):
        if facts.get(key) is not None:
            ev.append((facts[key], "ERROR" if key == "nmac_start_s" else "WARN", what))
    return ev


def _cpa_scene(rec, enc, t, chunk_daa, i):
    est = chunk_daa.est
    ok = np.isfinite(est.t_cpa[i])
    if not ok.any():
        return []
    z = chunk_daa.z[i][ok]
    tc = est.t_cpa[i][ok][:, None]
    rel = msc_to_cartesian(z)
    own = enc.uav_position[ok] + enc.uav_velocity[ok] * tc
    intruder = own + rel[:, :3] + rel[:, 3:] * tc
    n = len(own)
    lines = np.stack([own, intruder], axis=1).reshape(-1, 3)
    send_strips(rec, CPA, t, lines, np.full(n, 2), ok.astype(int), TARGET_COLOR, 1.5)
    # The spread box: along the horizontal miss, across it, and vertical.
    miss = intruder - own
    h = np.hypot(miss[:, 0], miss[:, 1])
    heading = np.where(h > 1e-6, np.arctan2(miss[:, 1], miss[:, 0]),
                       np.arctan2(rel[:, 4], rel[:, 3]))
    half_h = 0.5 * (est.hmd_hi[i][ok] - est.hmd_lo[i][ok])
    half_v = 0.5 * (est.vmd_hi[i][ok] - est.vmd_lo[i][ok])
    half = np.column_stack([half_h, np.maximum(half_h, 1.0), half_v])
    with np.errstate(invalid="ignore"):
        clipped = ~np.all(np.isfinite(half) & (half <= ELLIPSOID_MAX_SEMI_AXIS_M), axis=1)
    half = np.clip(np.nan_to_num(half, nan=ELLIPSOID_MAX_SEMI_AXIS_M,
                                 posinf=ELLIPSOID_MAX_SEMI_AXIS_M), 1.0,
                   ELLIPSOID_MAX_SEMI_AXIS_M)
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(heading / 2), np.cos(heading / 2)])
    send(rec, CPA_SPREAD, t, rr.Boxes3D.columns(
        centers=intruder, half_sizes=half, quaternions=quats,
        colors=np.where(clipped, rgba(CLIPPED_COLOR), rgba(SPREAD_COLOR))).partition(
        ok.astype(int)))
    return [CPA, CPA_SPREAD]
