"""Avoidance guidance from an angle-only track: the maneuvers the own-ship may fly, the choice
among them, when a decision is reviewed, escalated or a recovery, and when the conflict is over.

Everything here needs only the track (``tracker.avoid.bands``' mixtures) and the own-ship's
navigation (position, velocity) and plan (heading, altitude), never the truth.

**Maneuvers.** A maneuver is a heading change (0 and every 15 deg left and right up to 90 deg,
``HEADING_CHANGES_DEG``) flown at a turn rate, and a vertical one: keep the vertical state, or
climb or descend at ``vertical_speed_mps`` (DAIDALUS's vertical rate, 500 fpm) to
``altitude_change_m`` above or below the plan's altitude, captured there by the autopilot's
altitude law. The *base* set is the level turns at ``turn_rate_dps`` (DAIDALUS's 3 deg/s) and
the straight climb and descent; the *escalated* set the same at ``max_turn_rate`` (the
airframe's: g tan(bank limit) / V, about 11 deg/s for the c172x at 50 m/s) and every turn
combined with the climb and with the descent.

**Bands.** Each maneuver's band is its p_lowc (``tracker.avoid.bands.path_probabilities``).

**Choice.** The lowest band; a smaller maneuver within ``tie_tolerance`` of it is preferred:
by the size of its heading change, then level before vertical, right before left (the rule of
the air for head-on traffic), climb before descent. At a review the maneuver being flown comes
first (it is kept unless another is lower by more than the tolerance).

**Decision.** On a confirmed alert (plan or return flying) the base set is evaluated; if its
chosen band is at or above ``escalate_probability`` the escalated set is, and the maneuver is
flown at its rate (the run stays escalated until the clear). If every band of the escalated set
is at or above ``alert_probability`` (no maneuver is clear), the guidance still acts, as
DAIDALUS's recovery bands do: the cylinder is shrunk step by step (by ``recovery_factor``, each
axis floored at the NMAC cylinder) and the maneuvers are chosen at the largest cylinder where
one is below the alert probability (the largest predicted separation it keeps); if none is even
at the NMAC cylinder, the lowest NMAC band. The planned maneuvers are suspended.

**Review.** While avoiding, every ``review_s`` (0.5 s) with a live track: the band of the
maneuver being flown (from where the own-ship is) and of the return are evaluated. If the held
band is at most ``tie_tolerance`` no other maneuver can be lower by more than the tolerance, so
nothing else is evaluated; otherwise the run's set (escalated once the held band reaches
``escalate_probability``) is, with the recovery when it is saturated, and the choice may change.

**Clear.** The return is the turn back to the planned heading at the base rate (and to the
plan's altitude). Its band is evaluated every review; once it has stayed below
``clear_probability`` for ``clear_confirm_s`` the conflict is over and the own-ship returns.
With a live track the band is the track's. A lost track (``lost_track = "propagate"``) holds the
avoidance until the intruder's predicted region has cleared: the band is that of the last live
track's distribution carried forward on its straight line, with the own-ship's path since then
as flown (its navigation positions) and the return from where it is now; with ``"hold"`` a lost
track never clears. The plan resumes once the planned heading (and altitude) is captured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..daa import NMAC, VOLUMES, Volume
from .bands import (
    TrackSamples,
    sampled_probabilities,
    time_grid,
    track_samples,
)
from .paths import airframe_turn_rate, capture_rate, own_offsets, vertical_offsets, wrap_pi

HEADING_CHANGES_DEG = (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 75.0, -75.0,
                       90.0, -90.0)  # in order of preference: smaller first, right first
DEFAULT_TURN_RATE_DPS = 3.0  # DAIDALUS's default kinematic own-ship turn rate
DEFAULT_CLEAR_PROBABILITY = 0.1
DEFAULT_CLEAR_CONFIRM_S = 5.0
DEFAULT_TIE_TOLERANCE = 0.02
# The bands' time grid: against a 0.02 s grid the bands move by at most 0.008 (0.003 at the
# 99th percentile) on tests/tracker/test_avoid.py's states, far below the 32 samples' own error
DEFAULT_TIME_STEP_S = 0.25
DEFAULT_ESCALATE_PROBABILITY = 0.1
DEFAULT_VERTICAL_SPEED_MPS = 500 * 0.3048 / 60  # DAIDALUS's vertical rate, 500 fpm
DEFAULT_ALTITUDE_CHANGE_M = 150.0
DEFAULT_ALTITUDE_GAIN = 0.13  # 1/s: the c172x's altitude law (cosim.truth.aircraft)
DEFAULT_RECOVERY_FACTOR = 0.9  # DAIDALUS's 1 - ca_factor
CAPTURE_TIME_S = 1.0  # the heading-capture law's time constant (cosim.truth.guidance's)
CAPTURED_RAD = math.radians(2.0)  # a heading this close to its target is held
CAPTURED_M = 5.0  # an altitude this close to the plan's is the plan's
REVIEW_S = 0.5  # how often a held maneuver and the return are reviewed
LOST_TRACK_RULES = ("propagate", "hold")
# Maneuvers evaluated at a time, in order of preference, until the choice is settled
ORDERED_CHUNKS = (3, 4, 8)

NOMINAL, AVOIDING, RETURNING = 0, 1, 2
STAGES = ("base", "escalated", "recovery")


@dataclass(frozen=True)
class AvoidConfig:
    turn_rate_dps: float = DEFAULT_TURN_RATE_DPS
    # The escalation's turn rate: a number, or None for the airframe's (bank_limit_deg at the
    # own-ship's speed; without a bank limit the base rate: no escalation of the rate).
    max_turn_rate_dps: float | None = None
    bank_limit_deg: float | None = None
    escalate_probability: float = DEFAULT_ESCALATE_PROBABILITY
    alert_probability: float = 0.3  # a band at or above it is not clear (the DAA's alert)
    vertical_speed_mps: float = DEFAULT_VERTICAL_SPEED_MPS  # 0: no vertical maneuvers
    altitude_change_m: float = DEFAULT_ALTITUDE_CHANGE_M
    altitude_gain: float = DEFAULT_ALTITUDE_GAIN
    recovery_factor: float = DEFAULT_RECOVERY_FACTOR
    clear_probability: float = DEFAULT_CLEAR_PROBABILITY
    clear_confirm_s: float = DEFAULT_CLEAR_CONFIRM_S
    lost_track: str = "propagate"
    tie_tolerance: float = DEFAULT_TIE_TOLERANCE
    time_step_s: float = DEFAULT_TIME_STEP_S
    review_s: float = REVIEW_S
    # The bands read a mixture's largest components holding this share of its weight (the
    # rest, at most 1 - mixture_mass, moves a band by at most that much); of those, the ones
    # beyond the largest holding sample_mass are read with light_samples points.
    mixture_mass: float = 1.0 - 1e-3
    sample_mass: float = 0.9
    light_samples: int = 8
    well_clear: str = "do365-noncoop"
    lookahead_s: float = 60.0
    samples: int = 32
    heading_changes_deg: tuple = HEADING_CHANGES_DEG

    def __post_init__(self):
        if self.well_clear not in VOLUMES:
            raise ValueError(f"well_clear must be one of {tuple(VOLUMES)}")
        if VOLUMES[self.well_clear].tthr_s > 0:
            raise ValueError(f"well_clear {self.well_clear!r} has a modified-tau threshold; "
                             "the avoidance bands support the cylinders (TTHR = 0): "
                             + ", ".join(k for k, v in VOLUMES.items() if v.tthr_s == 0))
        if not self.turn_rate_dps > 0 or not self.time_step_s > 0:
            raise ValueError("turn_rate_dps and time_step_s must be positive")
        if self.max_turn_rate_dps is not None and not self.max_turn_rate_dps > 0:
            raise ValueError("max_turn_rate_dps must be positive (or None: the airframe's)")
        if not 0.0 <= self.clear_probability <= 1.0 or self.clear_confirm_s < 0:
            raise ValueError("clear_probability must lie in [0, 1], clear_confirm_s >= 0")
        if not 0.0 < self.recovery_factor < 1.0:
            raise ValueError("recovery_factor must lie in (0, 1)")
        if self.lost_track not in LOST_TRACK_RULES:
            raise ValueError(f"lost_track must be one of {LOST_TRACK_RULES}")
        if self.vertical_speed_mps < 0 or self.altitude_change_m < 0 or \
                not self.altitude_gain > 0:
            raise ValueError("vertical_speed_mps and altitude_change_m must be >= 0, "
                             "altitude_gain > 0")

    @property
    def volume(self) -> Volume:
        return VOLUMES[self.well_clear]

    @property
    def turn_rate_rad_s(self) -> float:
        return math.radians(self.turn_rate_dps)

    @property
    def vertical(self) -> bool:
        return self.vertical_speed_mps > 0 and self.altitude_change_m > 0

    def max_turn_rate_rad_s(self, speed_mps):
        """The escalation's turn rate (rad/s) at the own-ship's speed (N,): the key's, else the
        airframe's, never below the base rate."""
        speed = np.asarray(speed_mps, float)
        if self.max_turn_rate_dps is not None:
            rate = np.full(speed.shape, math.radians(self.max_turn_rate_dps))
        elif self.bank_limit_deg is not None:
            rate = airframe_turn_rate(speed, math.radians(self.bank_limit_deg))
        else:
            rate = np.full(speed.shape, self.turn_rate_rad_s)
        return np.maximum(rate, self.turn_rate_rad_s)


# ------------------------------------------------------------------ maneuvers


@dataclass(frozen=True)
class Maneuvers:
    """A set of J maneuvers: heading change (rad), vertical (0 keep, +1 climb, -1 descend to
    the altitude change), and whether it flies at the escalated rate."""

    change: np.ndarray
    vertical: np.ndarray
    escalated: np.ndarray

    def __len__(self):
        return self.change.size


def maneuver_set(cfg: AvoidConfig, escalated: bool) -> Maneuvers:
    """The base set (level turns at the base rate, the straight climb and descent) or the
    escalated one (the same at the escalated rate, and every turn with a climb or descent)."""
    changes = np.radians(np.asarray(cfg.heading_changes_deg, float))
    rows = [(c, 0) for c in changes]
    if cfg.vertical:
        rows += [(0.0, 1), (0.0, -1)]
        if escalated:
            rows += [(c, v) for c in changes if c != 0.0 for v in (1, -1)]
    ch, vert = (np.array(x, float) for x in zip(*rows, strict=True))
    return Maneuvers(ch, vert, np.full(ch.size, escalated))


def preference(changes_rad, vertical=None, first=None):
    """The maneuvers' indices in order of preference: ``first`` (J,) bool (the maneuver being
    flown) before all, then the smaller change, level before vertical, right before left,
    climb before descent."""
    changes = np.asarray(changes_rad, float)
    vert = np.zeros(changes.size) if vertical is None else np.asarray(vertical, float)
    lead = np.zeros(changes.size) if first is None else -np.asarray(first, float)
    return np.lexsort((-vert, -np.sign(changes), np.abs(vert), np.round(np.abs(changes), 12),
                       lead))


def settled(p, order, tie_tolerance):
    """Whether the choice from bands p (N, J), evaluated for some maneuvers only (NaN: not
    yet), is the choice from all of them (N,): the first in ``order`` with a band within the
    tolerance of 0 (no band is lower than 0) has every more preferred band above the lowest
    so far plus the tolerance (no lower band can bring one of those within it)."""
    pp = np.asarray(p, float)[:, order]
    best = np.nanmin(np.where(np.isfinite(pp), pp, np.inf), axis=1)
    low = np.isfinite(pp) & (pp <= tie_tolerance)
    has = low.any(axis=1)
    c0 = np.argmax(low, axis=1)
    before = np.arange(pp.shape[1])[None, :] < c0[:, None]
    clear_before = np.all(~before | (np.isfinite(pp) & (pp > best[:, None] + tie_tolerance)),
                          axis=1)
    return has & clear_before


def choose(p, changes_rad, tie_tolerance=DEFAULT_TIE_TOLERANCE, vertical=None, first=None):
    """Index (N,) of the chosen maneuver per row of bands p (N, J) (NaN: not evaluated): the
    most preferred (``preference``) whose band is within ``tie_tolerance`` of the row's
    lowest; -1 for a row without bands."""
    p = np.asarray(p, float)
    pref = preference(changes_rad, vertical, first)
    pp = p[:, pref]
    best = np.nanmin(np.where(np.isfinite(pp), pp, np.inf), axis=1)
    ok = np.isfinite(pp) & (pp <= best[:, None] + tie_tolerance)
    pick = np.argmax(ok, axis=1)
    return np.where(ok.any(axis=1), pref[pick], -1)


def recovery_volumes(volume: Volume, factor):
    """DAIDALUS's recovery cylinders: the volume shrunk by ``factor`` a step, each axis floored
    at the NMAC cylinder's, down to the NMAC cylinder (the last)."""
    out = []
    d, z = volume.dthr_m, volume.zthr_m
    while d > NMAC.dthr_m or z > NMAC.zthr_m:
        d, z = max(NMAC.dthr_m, d * factor), max(NMAC.zthr_m, z * factor)
        out.append(Volume(f"recovery-{len(out) + 1}", d, z))
    return out


# ------------------------------------------------------------------ the state machine


@dataclass
class _Own:
    """The own-ship at a step, per run (N,): heading, speed, climb rate, altitude above the
    plan's, navigation position and velocity (N, 3) NED."""

    heading: np.ndarray
    speed: np.ndarray
    climb: np.ndarray
    height: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


class Avoidance:
    """The avoidance logic of N runs, stepped at every camera frame (batch-first).

    ``step`` takes the frame's track (mixture, live), its confirmed alert, the own-ship's
    navigation (velocity, position) and plan (heading, altitude), and returns the turn-rate
    command (N,) for the autopilot, NaN where the plan flies; ``vertical_speed_cmd`` (m/s, NaN:
    the plan) and ``altitude_cmd`` (m above the plan's altitude) are the vertical command of the
    same step. Per run it keeps the first avoidance's start, the last clear, the decisions and
    the return bands over time.
    """

    def __init__(self, n, config: AvoidConfig):
        self.cfg = config
        self.changes = np.radians(np.asarray(config.heading_changes_deg, float))
        self.sets = {False: maneuver_set(config, False), True: maneuver_set(config, True)}
        self.recovery = recovery_volumes(config.volume, config.recovery_factor)
        self.t_grid = time_grid(config.lookahead_s, config.time_step_s)
        self.mode = np.full(n, NOMINAL)
        self.target = np.full(n, np.nan)  # the heading held while avoiding (rad)
        self.target_height = np.full(n, np.nan)  # the altitude flown to (m above the plan's)
        self.rate = np.full(n, config.turn_rate_rad_s)  # the maneuver's turn rate
        self.escalated = np.zeros(n, bool)
        self.vertical_used = np.zeros(n, bool)
        self.clear_since = np.full(n, np.nan)
        self.reviewed = np.full(n, -np.inf)  # when the maneuver and return were last reviewed
        self.last_return = np.full(n, np.nan)
        self.start_time = np.full(n, np.nan)  # the first avoidance's start
        self.end_time = np.full(n, np.nan)  # the last clear (the return begins)
        self.decisions = [[] for _ in range(n)]  # dicts: t_s, heading, maneuver, bands, ...
        # (t, logw, z, P, position, velocity) of the last live track reviewed
        self.last_track = [None] * n
        self.return_band = []  # per step (N,): the return's p_lowc while avoiding, else NaN
        self.commands = []  # per step (N,)
        self.vertical_commands = []  # per step (N,) m/s
        self.altitude_commands = []  # per step (N,) m above the plan's
        self.modes = []  # per step (N,)
        self.band_evaluations = 0  # kernel passes (maneuvers x runs), for the cost's account
        self.reconsidered = np.zeros(n, int)  # reviews that evaluated the whole set again
        self.vertical_speed_cmd = np.full(n, np.nan)
        self.altitude_cmd = np.full(n, np.nan)
        self._samples_cache = {}
        self._paths_cache = {}

    # ----- evaluation

    def _paths(self, own: _Own, sel, change, rate, height_target, t, base_offset=None):
        """Own-ship offsets (len(sel), J, G, 3) for runs sel: heading changes (n, J) at rates
        (n, J), altitude targets (n, J) (m above the plan's; NaN keep the vertical state)."""
        cfg = self.cfg
        h = own_offsets(own.speed[sel], own.heading[sel], change, rate, t - t[0])
        v = vertical_offsets(own.height[sel], own.climb[sel], height_target,
                             cfg.vertical_speed_mps, cfg.altitude_gain, t - t[0])
        paths = np.concatenate([h, v[..., None]], axis=-1)
        if base_offset is not None:
            paths = paths + base_offset
        return paths

    def _maneuver_columns(self, own, sel, maneuvers: Maneuvers):
        """Per run (n, J): heading change, turn rate and altitude target of each maneuver."""
        cfg = self.cfg
        n = sel.size
        change = np.broadcast_to(maneuvers.change, (n, len(maneuvers)))
        base = np.full(n, cfg.turn_rate_rad_s)
        fast = cfg.max_turn_rate_rad_s(own.speed[sel])
        rate = np.where(maneuvers.escalated[None, :], fast[:, None], base[:, None])
        keep = self.target_height[sel][:, None]  # the vertical state flown, kept
        height = np.where(maneuvers.vertical[None, :] == 0, keep,
                          maneuvers.vertical[None, :] * cfg.altitude_change_m)
        return change, rate, height

    def _held_columns(self, own, sel):
        """The maneuver being flown, from where the own-ship is: (n, 1) change, rate, height."""
        change = wrap_pi(self.target[sel] - own.heading[sel])[:, None]
        return change, self.rate[sel][:, None], self.target_height[sel][:, None]

    def _return_columns(self, own, sel, planned):
        cfg = self.cfg
        change = wrap_pi(planned[sel] - own.heading[sel])[:, None]
        back = np.where(self.vertical_used[sel] | (np.abs(own.height[sel]) > CAPTURED_M), 0.0,
                        np.nan)[:, None]
        return change, np.full(change.shape, cfg.turn_rate_rad_s), back

    def _track_samples(self, track, sel):
        """Runs sel's tracks as the kernel's samples, each run's drawn once a step."""
        logw, z, P, _ = track
        cfg = self.cfg
        key = ("runs", sel.tobytes())
        joined = self._samples_cache.get(key)
        if joined is not None:
            return joined
        parts = []
        for i in sel:
            part = self._samples_cache.get(int(i))
            if part is None:
                part = self._samples_cache[int(i)] = track_samples(
                    logw[i:i + 1], z[i:i + 1], P[i:i + 1], cfg.samples, cfg.mixture_mass,
                    cfg.sample_mass, cfg.light_samples)
            parts.append(part)
        joined = self._samples_cache[key] = TrackSamples.concat(parts)
        return joined

    def _bands(self, track, sel, columns, volume=None):
        """p_lowc (n, J) of runs sel's tracks on the maneuvers' paths (columns: change, rate,
        height (n, J) each)."""
        own = track[3]
        cfg = self.cfg
        # A recovery's bisection evaluates the same maneuvers against one cylinder after
        # another: their paths are computed once a step
        key = (sel.tobytes(),) + tuple(np.ascontiguousarray(c, float).tobytes() for c in columns)
        paths = self._paths_cache.get(key)
        if paths is None:
            paths = self._paths_cache[key] = self._paths(own, sel, *columns, self.t_grid)
        self.band_evaluations += paths.shape[0] * paths.shape[1]
        return sampled_probabilities(self._track_samples(track, sel), paths, self.t_grid,
                                     volume or cfg.volume)

    def _ordered_bands(self, track, sel, cols, order, volume=None, below=None, known=None):
        """Bands (n, J) of runs sel's maneuvers (cols: change, rate, height (n, J) each)
        evaluated in ``order`` a few at a time, each run only until its choice is settled
        (``settled``; with ``below``, until a band is below it): NaN where not evaluated.
        ``known`` (n, J): bands already evaluated (NaN elsewhere), not evaluated again."""
        cfg = self.cfg
        n, n_j = cols[0].shape
        p = np.full((n, n_j), np.nan) if known is None else np.array(known, float)
        active = np.arange(n)
        a = 0
        for size in ORDERED_CHUNKS + (n_j,):
            if a >= n_j or not active.size:
                break
            idx = np.array([j for j in order[a:a + size] if np.isnan(p[active, j]).any()], int)
            a += size
            if idx.size:
                p[np.ix_(active, idx)] = self._bands(
                    track, sel[active], tuple(c[np.ix_(active, idx)] for c in cols), volume)
            done = (np.nanmin(np.where(np.isfinite(p[active]), p[active], np.inf), axis=1)
                    < below) if below is not None else settled(p[active], order,
                                                               cfg.tie_tolerance)
            active = active[~done]
        return p

    def _local_columns(self, own, sel):
        """The held maneuver's neighbours, from where the own-ship is: its heading 15 deg to
        either side, and its heading with the climb and the descent (with a vertical maneuver
        flying: the other one, and back to the plan's altitude); at the run's rate: (n, J)
        change, rate, height."""
        cfg = self.cfg
        held = wrap_pi(self.target[sel] - own.heading[sel])
        step = math.radians(15.0)
        change = [held - step, held + step]
        height = [self.target_height[sel]] * 2
        if cfg.vertical:  # level: the climb and the descent; climbing: the other and level
            flown = self.target_height[sel]
            level = np.isnan(flown)
            for up, other in ((cfg.altitude_change_m, -flown), (-cfg.altitude_change_m, 0.0)):
                change.append(held)
                height.append(np.where(level, up, other))
        change = np.stack(change, axis=1)
        return change, np.broadcast_to(self.rate[sel][:, None], change.shape), \
            np.stack(height, axis=1)

    def _review(self, t, track, sel, held, held_band):
        """A review's choice between the held maneuver (its band ``held_band`` (n,)) and its
        neighbours (``_local_columns``; the held one first)."""
        cfg = self.cfg
        own = track[3]
        local = self._local_columns(own, sel)
        cols = tuple(np.concatenate([h, c], axis=1) for h, c in zip(held, local, strict=True))
        n_j = cols[0].shape[1]
        first = np.zeros(n_j, bool)
        first[0] = True
        for r, i in enumerate(sel):
            change = cols[0][r]
            # a maneuver's vertical counts as level for the preference where it is the one held
            vert_r = np.where(np.isnan(cols[2][r]) | (cols[2][r] == self.target_height[i]),
                              0.0, np.sign(np.nan_to_num(cols[2][r])))
            order = preference(change, vert_r, first)
            known = np.full((1, n_j), np.nan)
            known[0, 0] = held_band[r]
            p = self._ordered_bands(track, sel[r:r + 1], tuple(c[r:r + 1] for c in cols),
                                    order, known=known)[0]
            pick = choose(p[None], change, cfg.tie_tolerance, vert_r, first)[0]
            if pick >= 0:
                self._apply(t, own, i, "review", "escalated" if self.escalated[i] else "base",
                            self.escalated[i], tuple(c[r] for c in cols), p, pick, None, True)

    def _decide(self, t, track, sel, kind, held=None, escalate=None):
        """Choose for runs sel (a new decision, or a review with the held maneuver's columns
        ``held`` (change, rate, height (n, 1) each) in the whole set, escalated where
        ``escalate``); records and applies every change."""
        cfg = self.cfg
        own = track[3]
        escalate = self.escalated[sel].copy() if escalate is None else \
            self.escalated[sel] | np.asarray(escalate, bool)
        results = [None] * sel.size
        # The base set where the run is not escalated; then the escalated set where it is or
        # where the base set's choice is not clear enough
        for stage_escalated in (False, True):
            rows = np.flatnonzero(escalate == stage_escalated)
            if not rows.size:
                continue
            man = self.sets[stage_escalated]
            cols = self._maneuver_columns(own, sel[rows], man)
            change, vert, first = man.change, man.vertical, None
            if held is not None:  # the held maneuver first (at the escalated rate there)
                h_change, h_rate, h_height = (h[rows] for h in held)
                if stage_escalated:
                    h_rate = np.maximum(h_rate, cols[1][:, :1])
                cols = tuple(np.concatenate([h, c], axis=1) for h, c in
                             zip((h_change, h_rate, h_height), cols, strict=True))
                change, vert = np.concatenate([[0.0], change]), np.concatenate([[0.0], vert])
                first = np.concatenate([[True], np.zeros(len(man), bool)])
            p = self._ordered_bands(track, sel[rows], cols, preference(change, vert, first))
            pick = choose(p, change, cfg.tie_tolerance, vert, first)
            chosen = p[np.arange(rows.size), np.maximum(pick, 0)]
            for j, r in enumerate(rows):
                if pick[j] < 0:
                    continue
                if not stage_escalated and chosen[j] >= cfg.escalate_probability:
                    escalate[r] = True  # evaluated again in the escalated set
                    continue
                results[r] = (stage_escalated, tuple(c[j] for c in cols), p[j], pick[j],
                              first, vert)
        for r, res in enumerate(results):
            if res is None:
                continue
            esc, cols, p_row, pick, first, vert = res
            stage, level = ("escalated" if esc else "base"), None
            if np.nanmin(p_row) >= cfg.alert_probability:  # no maneuver is clear: recover
                stage = "recovery"
                level, pick = self._recover(track, sel[r:r + 1], cols, vert, first)
            self._apply(t, own, sel[r], kind, stage, esc, cols, p_row, pick, level,
                        held is not None)

    def _recover(self, track, sel, cols, vert, first):
        """The recovery's choice for one run (cols: change, rate, height (J,) each): the
        largest recovery cylinder where a maneuver's band is below the alert probability
        (bisection: the bands fall as the cylinder shrinks), else the lowest NMAC band.
        Returns ((cylinder index, its bands), pick)."""
        cfg = self.cfg
        vols = self.recovery
        cols2 = tuple(c[None] for c in cols)
        change = cols[0] if first is None else np.concatenate([[0.0], cols[0][1:]])
        order = preference(change, vert, first)

        def clear_at(k):  # some maneuver below the alert probability at cylinder k
            p = self._ordered_bands(track, sel, cols2, order, vols[k], cfg.alert_probability)
            return np.nanmin(np.where(np.isfinite(p), p, np.inf)) < cfg.alert_probability

        last = len(vols) - 1
        k = last
        if clear_at(last):
            lo, hi = -1, last  # lo: saturated (-1: the well-clear volume), hi: not
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if clear_at(mid):
                    hi = mid
                else:
                    lo = mid
            k = hi
        p = self._ordered_bands(track, sel, cols2, order, vols[k])[0]
        return (k, p), choose(p[None], change, cfg.tie_tolerance, vert, first)[0]

    def _apply(self, t, own, i, kind, stage, escalated, cols, bands, pick, level, review):
        change, rate, height = (c[pick] for c in cols)
        if review and pick == 0 and not (escalated and not self.escalated[i]):
            return  # the maneuver being flown is kept (and at its rate)
        heading = float(own.heading[i])
        rec = {"t_s": float(t), "kind": kind, "stage": stage, "heading_deg": math.degrees(heading),
               "change_deg": float(np.degrees(change)),
               "altitude_m": None if not np.isfinite(height) else float(height),
               "turn_rate_dps": float(np.degrees(rate)),
               "bands": [float(x) for x in bands],
               "maneuvers": {"change_deg": [float(x) for x in np.degrees(cols[0])],
                             "altitude_m": [None if not np.isfinite(x) else float(x)
                                            for x in cols[2]],
                             "turn_rate_dps": [float(x) for x in np.degrees(cols[1])]},
               "chosen": int(pick), "recovery_dthr_m": None, "recovery_zthr_m": None,
               "recovery_bands": None}
        if level is not None:
            k, b = level
            rec.update(recovery_dthr_m=self.recovery[k].dthr_m,
                       recovery_zthr_m=self.recovery[k].zthr_m,
                       recovery_bands=[float(x) for x in b])
        self.decisions[i].append(rec)
        self.target[i] = heading + change
        self.rate[i] = rate
        self.escalated[i] = self.escalated[i] or escalated
        if np.isfinite(height):
            self.target_height[i] = height
            self.vertical_used[i] = True
        if self.mode[i] != AVOIDING and np.isnan(self.start_time[i]):
            self.start_time[i] = t
        self.mode[i] = AVOIDING
        self.clear_since[i] = np.nan
        self.reviewed[i] = t

    # ----- the lost track's return

    def _propagated_return(self, t, i, own, planned):
        """The return's band for run i from its last live track, carried forward: the
        own-ship's offsets from the straight line it flew then, as flown since (navigation)
        and as the return would fly from now."""
        t_l, logw, z, P, p_l, v_l = self.last_track[i][:6]
        cfg = self.cfg
        if len(self.last_track[i]) == 6:  # its samples, drawn once
            self.last_track[i] += (track_samples(logw[None], z[None], P[None], cfg.samples,
                                                 cfg.mixture_mass, cfg.sample_mass,
                                                 cfg.light_samples),)
        s_now = t - t_l
        grid = s_now + self.t_grid
        flown = own.position[i] - p_l - v_l * s_now  # NED
        dv = own.velocity[i] - v_l
        base = np.array([flown[0], flown[1], -flown[2]])[None, None, None, :] \
            + (self.t_grid[:, None] * np.array([dv[0], dv[1], -dv[2]]))[None, None]
        sel = np.array([i])
        cols = self._return_columns(own, sel, planned)
        paths = self._paths(own, sel, *cols, grid, base_offset=base)
        self.band_evaluations += 1
        return sampled_probabilities(self.last_track[i][6], paths, grid, cfg.volume)[0, 0]

    # ----- the step

    def step(self, t, live, log_weights, z, P, alert, own_velocity, planned_heading,
             own_position=None, planned_altitude=None):
        cfg = self.cfg
        n = self.mode.size
        live = np.asarray(live, bool)
        alert = np.asarray(alert, bool) & live
        if not (alert.any() or (self.mode != NOMINAL).any()):  # the plan flies everywhere
            self.last_track = [None] * n
            none = np.full(n, np.nan)
            return self._record(none, none, none, none)
        v = np.asarray(own_velocity, float)
        pos = np.zeros((n, 3)) if own_position is None else np.asarray(own_position, float)
        plan_alt = np.zeros(n) if planned_altitude is None else \
            np.asarray(planned_altitude, float)
        own = _Own(np.arctan2(v[:, 1], v[:, 0]), np.hypot(v[:, 0], v[:, 1]), -v[:, 2],
                   -pos[:, 2] - plan_alt, pos, v)
        planned = np.asarray(planned_heading, float)
        # A new decision on a confirmed alert where the plan or the return flies; the reviews
        # of the maneuvers held (the held band and the return's) every review_s, a decision
        # being the first
        new = np.flatnonzero(alert & (self.mode != AVOIDING))
        due_time = t - self.reviewed >= cfg.review_s - 1e-9
        ret = np.where(self.mode == AVOIDING, self.last_return, np.nan)
        if new.size or (due_time & (self.mode == AVOIDING)).any():
            track = (np.asarray(log_weights, float), np.asarray(z, float),
                     np.asarray(P, float), own)
            self._samples_cache = {}  # each run's track drawn once a step
            self._paths_cache = {}
            if new.size:
                self._decide(t, track, new, "decision")
            holding = self.mode == AVOIDING
            due = holding & due_time
            due[new] = holding[new]
            self._review_held(t, track, due, live, new, planned, ret)
        back_on = (self.mode == RETURNING) & (np.abs(wrap_pi(planned - own.heading))
                                              < CAPTURED_RAD)
        back_on &= ~self.vertical_used | (np.abs(own.height) < CAPTURED_M)
        if back_on.any():
            self.mode[back_on] = NOMINAL
            self.escalated[back_on] = False
            self.vertical_used[back_on] = False
            self.target_height[back_on] = np.nan
            self.rate[back_on] = cfg.turn_rate_rad_s
        av = self.mode == AVOIDING
        rt = self.mode == RETURNING
        target = np.where(av, self.target, planned)
        rate = np.where(av, self.rate, cfg.turn_rate_rad_s)
        cmd = np.where(av | rt, capture_rate(own.heading, target, rate), np.nan)
        up = av & np.isfinite(self.target_height)
        down = rt & self.vertical_used
        vs = np.where(up | down, cfg.vertical_speed_mps, np.nan)
        alt = np.where(up, self.target_height, np.where(down, 0.0, np.nan))
        return self._record(cmd, vs, alt, ret)

    def _review_held(self, t, track, due, live, new, planned, ret):
        """The reviews of the runs ``due`` (N,) bool: with a live track its held maneuver's
        and the return's bands, and a review of the choice where another could be better;
        with a lost track the return's band from the last live track carried forward. Then
        the clear: writes ``ret`` (N,), the return's bands."""
        cfg = self.cfg
        own = track[3]
        sel = np.flatnonzero(due & live)
        if sel.size:
            held = self._held_columns(own, sel)
            back = self._return_columns(own, sel, planned)
            cols = tuple(np.concatenate([a, b], axis=1) for a, b in zip(held, back, strict=True))
            p = self._bands(track, sel, cols)
            p = np.where(np.isnan(p), 1.0, p)  # a track the kernel cannot read: not clear
            ret[sel] = p[:, 1]
            # Another maneuver can only win by more than the tolerance over the held one: its
            # neighbours are reviewed; where its band is at the escalation's level, the whole
            # escalated set (and the recovery where nothing is clear)
            again = (p[:, 0] > cfg.tie_tolerance) & ~np.isin(sel, new)
            high = again & (p[:, 0] >= cfg.escalate_probability)
            near = again & ~high
            self.reconsidered[sel[again]] += 1
            if near.any():
                self._review(t, track, sel[near], tuple(h[near] for h in held), p[near, 0])
            if high.any():
                self._decide(t, track, sel[high], "review", held=tuple(h[high] for h in held),
                             escalate=np.ones(high.sum(), bool))
            self.reviewed[sel] = t
            for i in sel:  # the last live track reviewed, for a lost track's return
                self.last_track[i] = (float(t), track[0][i].copy(), track[1][i].copy(),
                                      track[2][i].copy(), own.position[i].copy(),
                                      own.velocity[i].copy())
        for i in np.flatnonzero(due & ~live):
            ret[i] = np.nan
            if cfg.lost_track == "propagate" and self.last_track[i] is not None:
                p_back = self._propagated_return(t, i, own, planned)
                ret[i] = 1.0 if np.isnan(p_back) else p_back
            self.reviewed[i] = t
        checked = np.flatnonzero(due)
        if checked.size:
            p_back = ret[checked]
            self.last_return[checked] = p_back
            below = np.isfinite(p_back) & (p_back < cfg.clear_probability)
            since = self.clear_since[checked]
            since = np.where(below, np.where(np.isnan(since), t, since), np.nan)
            self.clear_since[checked] = since
            done = below & (t - since >= cfg.clear_confirm_s - 1e-9)
            for i in checked[done]:
                self.mode[i] = RETURNING
                self.end_time[i] = t
                self.clear_since[i] = np.nan

    def _record(self, cmd, vs, alt, ret):
        self.vertical_speed_cmd, self.altitude_cmd = vs, alt
        self.return_band.append(ret)
        self.commands.append(cmd)
        self.vertical_commands.append(vs)
        self.altitude_commands.append(alt)
        self.modes.append(self.mode.copy())
        return cmd
