"""Maneuver schedules: validated scenario segments to a piecewise-constant turn rate.

Signs: a positive rate is a right turn (NED yaw). ``direction`` is the flying aircraft's own
side for the first turn. An S-turn's ``duration_s`` is the whole maneuver: half one way, half
back, so it ends on its initial heading. An SS-turn is two S-turns, the second mirrored
(right-left-left-right for "right"), so it also ends on its initial track line.

The planned heading (``planned_heading``) is the own-ship's track at t = 0 plus its schedule's
heading change since: what the closed loop's guidance returns to after an avoidance, and what
its recording draws as the plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TurnSchedule:
    """Turn rate (rad/s) on intervals [times[i], times[i+1]); zero outside."""

    times: np.ndarray  # (M+1,) breakpoints, increasing
    rates: np.ndarray  # (M,)

    def rate(self, t):
        t = np.asarray(t, float)
        if len(self.rates) == 0:
            return np.zeros_like(t)
        i = np.searchsorted(self.times, t, side="right") - 1
        inside = (i >= 0) & (i < len(self.rates))
        return np.where(inside, self.rates[np.clip(i, 0, len(self.rates) - 1)], 0.0)

    def breakpoints_between(self, t0, t1):
        return self.times[(self.times > t0) & (self.times < t1)]


def _pieces(seg):
    """(start, end, rate_rad_s) pieces of one segment."""
    kind = seg["kind"]
    if kind == "rate-table":
        ts, rs = seg["times_s"], seg["rates_dps"]
        return [(a, b, np.deg2rad(r)) for a, b, r in zip(ts[:-1], ts[1:], rs, strict=True)]
    if kind == "cv":
        return []
    start, dur = seg["start_s"], seg["duration_s"]
    w = np.deg2rad(seg["rate_dps"]) * (1.0 if seg["direction"] == "right" else -1.0)
    if kind == "ct":
        return [(start, start + dur, w)]
    pattern = (1, -1) if kind == "s-turn" else (1, -1, -1, 1)
    step = dur / len(pattern)
    return [(start + i * step, start + (i + 1) * step, s * w) for i, s in enumerate(pattern)]


def schedule(segments) -> TurnSchedule:
    times, rates = [], []
    for a, b, w in sorted(p for seg in segments for p in _pieces(seg)):
        if not times:
            times.append(a)
        elif a > times[-1] + 1e-12:  # straight flight between maneuvers
            times.append(a)
            rates.append(0.0)
        times.append(b)
        rates.append(w)
    return TurnSchedule(np.array(times, float), np.array(rates, float))



def planned_heading_offset(scenario, t):
    """The own-ship plan's heading change since t = 0 (rad) at the sample times t, unwrapped:
    the running integral of its schedule's rate over the times cut at the schedule's
    breakpoints, as the direction of a unit velocity ``kinematic.fly`` turns through it (the
    same operations, so the same values)."""
    sched = schedule(scenario["uav"]["maneuvers"])
    t = np.asarray(t, float)
    edges = np.union1d(t, sched.breakpoints_between(t[0], t[-1]))
    h = np.diff(edges)
    psi = np.concatenate([[0.0], np.cumsum(sched.rate(0.5 * (edges[:-1] + edges[1:])) * h)])
    c, s = np.cos(psi), np.sin(psi)
    k = np.searchsorted(edges, t)
    return np.unwrap(np.arctan2(s[k], c[k]))


def planned_heading(scenario, t, psi0):
    """The planned heading (rad) at the sample times t: the track at t = 0, ``psi0``, plus the
    plan's heading change since."""
    return psi0 + planned_heading_offset(scenario, t)


def plan_turn_rates(scenario, seconds):
    """The UAV plan's turn rate (deg/s) per second of the encounter: the mean over [k, k + 1)
    of its maneuvers' schedule (so the planned heading is exact at every second)."""
    sched = schedule(scenario["uav"]["maneuvers"])
    out = np.zeros(seconds)
    times, rates = sched.times, sched.rates
    for a, b, w in zip(times[:-1], times[1:], rates, strict=True):
        for k in range(max(int(np.floor(a)), 0), min(int(np.ceil(b)), seconds)):
            out[k] += w * max(0.0, min(b, k + 1) - max(a, k))
    return np.degrees(out)
