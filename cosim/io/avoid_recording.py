"""The avoidance part of a run's Rerun recording (``recording.write_run_recording`` calls
``log_avoid`` when the run flew the closed loop with avoidance, ``cosim.run.closed_loop``).

- ``plots/avoid/heading``: the UAV's flown track, its planned heading and the heading the
  guidance holds (deg);
- ``plots/avoid/turn``: the guidance's turn-rate command, the turn rate flown, and (JSBSim) the
  bank angle with the autopilot's bank limit (deg/s, deg);
- ``plots/avoid/vertical``: the UAV's height above the plan's altitude, the height commanded
  and the vertical speed commanded (m, m/s), where a vertical maneuver flew;
- ``plots/avoid/return``: the return's band (p_lowc of turning back to the planned heading)
  while the avoidance heading is held, with the clear probability;
- ``plots/avoid/bands``: the bands of the latest decision as a bar chart, one bar per maneuver
  evaluated, in the decision's order (``maneuvers`` of its record; 0 where not evaluated);
- ``world/avoid/bands`` and ``map/avoid/bands``: at each decision, one ray per maneuver from
  the UAV, 3 km long (a climb or descent tilted 10 deg up or down), coloured from green
  (band 0) to red (band 1), grey where not evaluated, the chosen one wide, until the clear;
- ``events/avoid``: the decisions (maneuver, its stage, its band, the straight line's), the
  clear and the capture of the planned heading.
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr

from ..truth.maneuvers import planned_heading
from .events import log_text_events
from .palette import TRUE_COLOR, UAV_COLOR
from .plots import PLOTS
from .rerun_sends import TIMELINE, line_series, ns, rgba, send, strip_array
from .trajectories import MAP, WORLD, map_xy

AVOID_PLOTS = f"{PLOTS}/avoid"
EVENTS = "events/avoid"
BANDS_3D = f"{WORLD}/avoid/bands"
BANDS_MAP = f"{MAP}/avoid/bands"
RAY_M = 3000.0
BAR_DEG = 12.0  # a band's bar in the chart: 12 of the 15 deg between heading changes
HOLD_COLOR = (234, 67, 53)
PLAN_COLOR = (120, 120, 120)


def band_color(p):
    """Green (0) through yellow to red (1)."""
    p = float(np.clip(np.nan_to_num(p, nan=1.0), 0.0, 1.0))
    return (int(255 * min(1.0, 2 * p)), int(200 * min(1.0, 2 * (1 - p))), 40)


def log_avoid(rec, enc, facts, columns, scenario):
    """Log a run's avoidance (its facts and per-sample columns from the closed loop); returns
    the entity paths logged."""
    if facts is None or columns is None or "avoid_mode" not in columns:
        return []
    t = np.asarray(enc.t, float)
    out = []
    v = enc.uav_velocity
    track = np.degrees(np.unwrap(np.arctan2(v[:, 1], v[:, 0])))
    planned = np.degrees(np.unwrap(planned_heading(enc.scenario, t, np.radians(track[0]))))
    held = np.full(len(t), np.nan)
    decisions = facts.get("avoid_decisions") or []
    mode = np.asarray(columns["avoid_mode"])
    for d in decisions:
        k = int(np.searchsorted(t, d["t_s"] - 1e-9))
        held[k:] = d["heading_deg"] + d["change_deg"]
    held = np.where(mode == 1, _unwrap_like(held, track), np.nan)
    out += line_series(rec, f"{AVOID_PLOTS}/heading", t, np.column_stack([track, planned, held]),
                   ["track flown (deg)", "planned heading", "heading held"],
                   [UAV_COLOR, PLAN_COLOR, HOLD_COLOR], [2.0, 1.0, 2.0])
    cmd = np.degrees(np.asarray(columns["avoid_turn_rate_cmd_rad_s"], float))
    rate = np.degrees(np.gradient(np.radians(track), t)) if len(t) > 1 else np.zeros(1)
    cols, names, colors, widths = [cmd, rate], ["turn-rate command (deg/s)",
                                                "turn rate flown"], [HOLD_COLOR, UAV_COLOR], \
        [2.0, 1.0]
    if enc.columns and "uav_roll_rad" in enc.columns:
        from ..truth.aircraft import AIRCRAFT_TYPES

        limit = math.degrees(AIRCRAFT_TYPES[scenario["uav"]["aircraft"]].gains.bank_limit_rad)
        cols += [np.degrees(enc.columns["uav_roll_rad"]), np.full(len(t), limit),
                 np.full(len(t), -limit)]
        names += ["bank (deg)", "bank limit", "-bank limit"]
        colors += [TRUE_COLOR, PLAN_COLOR, PLAN_COLOR]
        widths += [1.5, 1.0, 1.0]
    out += line_series(rec, f"{AVOID_PLOTS}/turn", t, np.column_stack(cols), names, colors, widths)
    vs_cmd = np.asarray(columns.get("avoid_vertical_speed_cmd_mps", np.full(len(t), np.nan)),
                        float)
    if np.isfinite(vs_cmd).any():
        height = -enc.uav_position[:, 2] + enc.uav_position[0, 2]
        out += line_series(rec, f"{AVOID_PLOTS}/vertical", t, np.column_stack([
            height, np.asarray(columns["avoid_altitude_cmd_m"], float), vs_cmd]),
            ["height above the plan (m)", "height commanded", "vertical speed commanded (m/s)"],
            [UAV_COLOR, HOLD_COLOR, TRUE_COLOR], [2.0, 1.0, 1.0])
    ret = np.asarray(columns["avoid_return_p_lowc"], float)
    clear = np.where(np.isfinite(ret), scenario["daa"]["clear_probability"], np.nan)
    out += line_series(rec, f"{AVOID_PLOTS}/return", t, np.column_stack([ret, clear]),
                   ["return's p_lowc", "clear probability"], [HOLD_COLOR, TRUE_COLOR],
                   [2.0, 1.0])
    if decisions:
        out += _bands(rec, enc, t, decisions, facts.get("avoid_end_s"))
    out += _events(rec, t, facts, decisions, mode)
    return out


def band_axis():
    """The bands chart's x axis: the heading changes (deg), left to right, and the order that
    takes a decision's bands (``HEADING_CHANGES_DEG``'s order: 0, +15, -15, ...) onto it."""
    from tracker.avoid import HEADING_CHANGES_DEG

    order = np.argsort(HEADING_CHANGES_DEG, kind="stable")
    return np.asarray(HEADING_CHANGES_DEG, float)[order], order


def _unwrap_like(deg, ref):
    """Angles (deg) shifted by whole turns to lie within 180 deg of ``ref``."""
    return ref + (deg - ref + 180.0) % 360.0 - 180.0


def _bands(rec, enc, t, decisions, clear_s=None):
    times = np.array([d["t_s"] for d in decisions])
    for d in decisions:  # one chart per decision
        rec.set_time(TIMELINE, duration=ns([d["t_s"]])[0])
        rec.log(f"{AVOID_PLOTS}/bands", rr.BarChart(np.nan_to_num(np.asarray(d["bands"], float))),
                strict=True)
    rec.reset_time()
    points, points_map, counts, colors, radii = [], [], [], [], []
    for d in decisions:
        k = int(np.clip(np.searchsorted(t, d["t_s"] - 1e-9), 0, len(t) - 1))
        origin = enc.uav_position[k]
        man = d["maneuvers"]
        for j, (change, height, p) in enumerate(zip(man["change_deg"], man["altitude_m"],
                                                     d["bands"], strict=True)):
            h = math.radians(d["heading_deg"] + change)
            tilt = 0.0 if height is None else math.copysign(math.radians(10.0), height)
            end = origin + RAY_M * np.array([math.cos(h) * math.cos(tilt),
                                             math.sin(h) * math.cos(tilt), -math.sin(tilt)])
            points.append(np.stack([origin, end]))
            points_map.append(map_xy(np.stack([origin, end])))
            colors.append(rgba(band_color(p) if np.isfinite(p) else PLAN_COLOR))
            radii.append(6.0 if j == d["chosen"] else 1.5)
        counts.append(len(d["bands"]))
    if clear_s is not None:  # the rays go at the clear
        times = np.append(times, clear_s)
        counts.append(0)
    counts = np.array(counts)
    colors = np.array(colors, np.uint32)
    radii = np.array([rr.Radius.ui_points(r) for r in radii], np.float32)
    two = np.full(len(points), 2)
    send(rec, BANDS_3D, times, rr.LineStrips3D.columns(
        strips=strip_array(np.concatenate(points), two), colors=colors,
        radii=radii).partition(counts))
    send(rec, BANDS_MAP, times, rr.LineStrips2D.columns(
        strips=strip_array(np.concatenate(points_map), two), colors=colors,
        radii=radii).partition(counts))
    return [f"{AVOID_PLOTS}/bands", BANDS_3D, BANDS_MAP]


def _maneuver_text(d):
    side = "right" if d["change_deg"] > 0 else "left" if d["change_deg"] < 0 else "straight"
    heading = (d["heading_deg"] + d["change_deg"]) % 360
    text = (f"turn {side} {abs(d['change_deg']):.0f} deg to {heading:.0f} deg at "
            f"{d['turn_rate_dps']:.1f} deg/s")
    if d.get("altitude_m") is not None:
        text += f", {'climb' if d['altitude_m'] > 0 else 'descend'} to {d['altitude_m']:+.0f} m"
    return text


def _events(rec, t, facts, decisions, mode):
    times, texts, levels = [], [], []
    for d in decisions:
        bands = np.asarray(d["bands"], float)
        stage = {"base": "", "escalated": "escalated, ",
                 "recovery": "recovery: no maneuver clear, "}[d["stage"]]
        extra = ""
        if d["stage"] == "recovery":
            extra = (f"; it keeps clear of {d['recovery_dthr_m']:.0f} m / "
                     f"{d['recovery_zthr_m']:.0f} m with p_lowc "
                     f"{d['recovery_bands'][d['chosen']]:.3f}")
        times.append(d["t_s"])
        texts.append(f"avoid: {_maneuver_text(d)} ({d['kind']}, {stage}its band p_lowc "
                     f"{bands[d['chosen']]:.3f}; straight on {_straight(d):.3f}{extra})")
        levels.append("WARN")
    if facts.get("avoid_end_s") is not None:
        times.append(facts["avoid_end_s"])
        texts.append("clear: the return's band stayed below the clear probability; back to the "
                     "planned heading")
        levels.append("INFO")
        after = np.flatnonzero((t > facts["avoid_end_s"]) & (mode == 0))
        if after.size:
            times.append(float(t[after[0]]))
            texts.append("on the planned heading: the plan resumes")
            levels.append("INFO")
    # each text after its time, as the run's other events (events.log_text_events)
    return log_text_events(rec, EVENTS, list(zip(times, levels, texts, strict=True)), t[-1])


def _straight(d):
    """The band of flying straight on, level (NaN where the decision did not evaluate it)."""
    man = d["maneuvers"]
    for change, height, p in zip(man["change_deg"], man["altitude_m"], d["bands"], strict=True):
        if abs(change) < 1e-9 and height is None:
            return float(p)
    return float("nan")
