"""The detect-and-avoid part of a run's Rerun recording (``recording.write_run_recording``
calls ``log_daa`` when the run carries DAA outputs, ``cosim.run.risk.ChunkDaa``).

- ``plots/daa/probability``: p_lowc and p_nmac per step, with the alert threshold;
- ``plots/daa/t_cpa``: predicted time to the horizontal CPA, at the estimate and its 16th/84th
  percentiles; ``plots/daa/miss``: horizontal miss (estimate, percentiles) and vertical miss;
- ``events/daa``: text events: the alert (its first step) and, with truth, the start of the
  true loss of well clear and of an NMAC;
- ``world/daa/cpa``: in 3D, the own-ship's and the intruder's predicted positions at the CPA
  joined by the miss vector, and a box of the 16-84 % spreads of the horizontal and vertical
  miss around the intruder's point (bounded for display like the covariance ellipsoid: an
  unbounded spread, which a range that may be infinite gives, is drawn orange at 10 km).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from tracker.msc import msc_to_cartesian

from .recording import (
    CLIPPED_COLOR,
    ELLIPSOID_MAX_SEMI_AXIS_M,
    PLOTS,
    TARGET_COLOR,
    TRUE_COLOR,
    UAV_COLOR,
    _rgba,
    _send,
    _send_strips,
    _series,
)

DAA_PLOTS = f"{PLOTS}/daa"
EVENTS = "events/daa"
CPA = "world/daa/cpa"
CPA_SPREAD = "world/daa/cpa/spread"
P_LOWC_COLOR = (234, 67, 53)
P_NMAC_COLOR = (160, 40, 160)
SPREAD_COLOR = (250, 160, 60, 200)


def log_daa(rec, enc, chunk_daa, i):
    """Log run ``i``'s DAA outputs; returns the entity paths logged."""
    if chunk_daa is None:
        return []
    t = np.asarray(enc.t, float)
    est, cfg = chunk_daa.est, chunk_daa.cfg
    thr = np.full(len(t), cfg.alert_probability)
    out = _series(rec, f"{DAA_PLOTS}/probability", t,
                  np.column_stack([est.p_lowc[i], est.p_nmac[i], thr]),
                  [f"p_lowc ({cfg.well_clear})", "p_nmac", "alert threshold"],
                  [P_LOWC_COLOR, P_NMAC_COLOR, TRUE_COLOR], [2.0, 2.0, 1.0])
    out += _series(rec, f"{DAA_PLOTS}/t_cpa", t,
                   np.column_stack([est.t_cpa[i], est.t_cpa_lo[i], est.t_cpa_hi[i]]),
                   ["t_cpa estimate", "16 %", "84 %"], [P_LOWC_COLOR, TRUE_COLOR, TRUE_COLOR],
                   [2.0, 1.0, 1.0])
    with np.errstate(invalid="ignore"):
        clip = np.where(np.isfinite(est.hmd_hi[i]), est.hmd_hi[i], np.nan)
    out += _series(rec, f"{DAA_PLOTS}/miss", t,
                   np.column_stack([est.hmd[i], est.hmd_lo[i], clip, est.vmd[i]]),
                   ["horizontal miss", "16 %", "84 %", "vertical miss (+ above)"],
                   [P_LOWC_COLOR, TRUE_COLOR, TRUE_COLOR, UAV_COLOR], [2.0, 1.0, 1.0, 2.0])
    out += _events(rec, t, chunk_daa, i)
    out += _cpa_scene(rec, enc, t, chunk_daa, i)
    return out


def _events(rec, t, chunk_daa, i):
    est, cfg = chunk_daa.est, chunk_daa.cfg
    times, texts, levels = [], [], []
    if np.isfinite(est.alert_time[i]):
        k = int(np.argmax(est.alert[i]))
        times.append(est.alert_time[i])
        texts.append(f"DAA alert: p_lowc {est.p_lowc[i, k]:.2f} >= {cfg.alert_probability:g} "
                     f"for {cfg.alert_confirm_steps} steps ({cfg.well_clear}); predicted CPA "
                     f"in {est.t_cpa[i, k]:.1f} s, {est.hmd[i, k]:.0f} m")
        levels.append("WARN")
    facts = chunk_daa.facts(i)
    for key, what in (("lowc_start_s", f"truth: loss of well clear ({cfg.well_clear})"),
                      ("nmac_start_s", "truth: NMAC")):
        if facts.get(key) is not None:
            times.append(facts[key])
            texts.append(what)
            levels.append("ERROR" if key == "nmac_start_s" else "WARN")
    if not times:
        return []
    order = np.argsort(times, kind="stable")
    _send(rec, EVENTS, np.asarray(times)[order], rr.TextLog.columns(
        text=[texts[j] for j in order], level=[levels[j] for j in order]))
    return [EVENTS]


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
    _send_strips(rec, CPA, t, lines, np.full(n, 2), ok.astype(int), TARGET_COLOR, 1.5)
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
    _send(rec, CPA_SPREAD, t, rr.Boxes3D.columns(
        centers=intruder, half_sizes=half, quaternions=quats,
        colors=np.where(clipped, _rgba(CLIPPED_COLOR), _rgba(SPREAD_COLOR))).partition(
        ok.astype(int)))
    return [CPA, CPA_SPREAD]
