"""The events of a run's recording (``events``): a text log of what happened when, each text
after its time: the maneuvers (as flown: an own-ship maneuver that an avoidance suspended is
listed as suspended), the target leaving and coming back into the view, the tracks' starts and
ends, the closest approach."""

from __future__ import annotations

import numpy as np
import rerun as rr

from tracker import metrics

from .rerun_sends import send
from .scene import has_truth

EVENTS = "events"


def suspended_spans(res, i, t):
    """[(start, end)] (s) of run ``i``'s spans off its plan: from a closed loop's avoidance
    columns, each run of samples with ``avoid_mode`` not 0 (holding or returning), from its
    first sample to the first back on the plan (the run's end if it never came back). [] for a
    run that flew no avoidance."""
    loop = getattr(res, "loop", None)
    columns = None if loop is None else loop.columns[i]
    if not columns or "avoid_mode" not in columns:
        return []
    off = np.asarray(columns["avoid_mode"]) != 0
    edges = np.flatnonzero(np.diff(np.concatenate([[False], off, [False]]).astype(int)))
    return [(float(t[a]), float(t[b]) if b < len(t) else float(t[-1]))
            for a, b in zip(edges[::2], edges[1::2], strict=True)]


def maneuver_events(who, t0, t1, what, end, spans):
    """The events of one planned maneuver over [t0, t1] (s) of a run ending at ``end``: its
    start and end as planned, except where an avoidance span of ``spans`` held the own-ship
    off its plan: a maneuver wholly inside one is listed as suspended; one the avoidance cuts
    into says when it was suspended and when it resumed."""
    inside = [(a, b) for a, b in spans if a < t1 and b > t0]
    whole = [(a, b) for a, b in inside if a <= t0 and b >= t1]
    if whole:
        a, b = whole[0]
        return [(t0, "WARN", f"{who} maneuver suspended: {what} ({t0:g}-{t1:g} s) not flown: "
                             f"the avoidance held the own-ship off its plan ({a:.1f}-{b:.1f} s)")]
    ev = []
    if t0 <= end:
        held = [(a, b) for a, b in inside if a <= t0]
        ev.append((t0, "WARN" if held else "INFO", f"{who} maneuver: {what} ({t0:g}-{t1:g} s)" + (
            f", suspended by the avoidance until {held[0][1]:.1f} s" if held else "")))
    for a, b in inside:
        if a > t0:
            ev.append((a, "WARN", f"{who} maneuver suspended by the avoidance: {what}"))
        if b < t1:
            ev.append((b, "INFO", f"{who} maneuver resumes with the plan: {what}"))
    if t1 <= end and not any(a < t1 <= b for a, b in inside):
        ev.append((t1, "INFO", f"{who} maneuver ends: {what}"))
    return ev


def run_events(enc, res, i=0):
    """[(t, level, text)] of run i, in time order: maneuvers (an own-ship maneuver an avoidance
    suspended, as suspended), the target leaving and coming back into the view (bearings
    stopping and resuming, without truth), the track's start and end, the closest approach
    (with truth)."""
    t = np.asarray(enc.t, float)
    ev = []
    sc = enc.scenario
    spans = {"uav": suspended_spans(res, i, t), "target": []}  # the intruder flies its plan
    for side, who in (("uav", "UAV"), ("target", "intruder")):
        for seg in sc.get(side, {}).get("maneuvers", []) or []:
            if seg["kind"] == "rate-table":
                t0, t1 = seg["times_s"][0], seg["times_s"][-1]
                what = "rate table " + ", ".join(f"{r:g}" for r in seg["rates_dps"]) + " deg/s"
            else:
                t0, t1 = seg["start_s"], seg["start_s"] + seg["duration_s"]
                what = seg["kind"] + ("" if seg["kind"] == "cv" else
                                      f" {seg['direction']} {seg['rate_dps']:g} deg/s")
            ev += maneuver_events(who, t0, t1, what, t[-1], spans[side])
    seen = np.asarray(enc.valid, bool)
    word = ("target left the view", "target back in view") if has_truth(enc) else (
        "bearings stop", "bearings resume")
    for k in np.flatnonzero(seen[:-1] != seen[1:]) + 1:
        ev.append((t[k], "WARN" if not seen[k] else "INFO", word[int(seen[k])]))
    live = np.asarray(res.live[i], bool)
    ids = metrics.track_ids(res)[i]
    for k in np.flatnonzero(live & ~np.concatenate([[False], live[:-1]])):
        ev.append((t[k], "INFO", f"track {ids[k]} started"))
    for tr in res.tracks[i]:
        if tr["end_reason"]:
            ev.append((tr["end_s"], "ERROR" if tr["end_reason"] == "diverged" else "WARN",
                       f"track {tr['track_id']} ended: {tr['end_reason']}"))
    if has_truth(enc):
        rel = enc.target_position - enc.uav_position
        d = np.linalg.norm(rel, axis=1)
        k = int(np.argmin(d))
        ev.append((t[k], "INFO", f"closest approach: {d[k]:.0f} m"))
    return sorted(((float(a), b, c) for a, b, c in ev), key=lambda e: e[0])


def event_texts(times, texts, duration):
    """Each event's text after its time ("  5.0 s  UAV maneuver ..."), in a column as wide as
    the run's longest time: the Events view shows the time here, as the viewer's own time
    column (rerun 0.41) is drawn 32 px wide and cuts every time past 9 s."""
    width = len(f"{max(float(duration), 0.0):.1f}")
    return [f"{float(t):{width}.1f} s  {text}" for t, text in zip(times, texts, strict=True)]


def log_text_events(rec, entity, events, duration):
    """TextLog rows of ``events`` [(t, level, text)] (sorted by time here, stably), each text
    after its time (``event_texts``). Returns [entity], or [] if there are none."""
    if not events:
        return []
    ev = sorted(((float(a), b, c) for a, b, c in events), key=lambda e: e[0])
    times, levels, texts = zip(*ev, strict=True)
    send(rec, entity, np.array(times), rr.TextLog.columns(
        text=event_texts(times, texts, duration), level=list(levels)))
    return [entity]


def log_events(rec, enc, res, i=0):
    return log_text_events(rec, EVENTS, run_events(enc, res, i), enc.t[-1])
