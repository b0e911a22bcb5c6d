"""The encounter model's histories as aircraft fly them (docs/traffic.md, "The flight"): the
airframe that fits a track, the track clipped where it asks more than that airframe gives
(every clipped second counted), the references the JSBSim pilot follows and the pilot itself,
and a track's states at any time.

Clipping, second by second from the start (``clip``), within the airframe's usable envelope
(``Envelope``, from its table of steady flights measured with JSBSim's trim, with margins):

- the airspeed stays within the band it flies at the altitude: from ``STALL_MARGIN`` times its
  slowest steady speed to the speed where its steepest steady climb has fallen to
  ``CLIMB_RESERVE_MPS`` (full power, with a reserve to hold it);
- the vertical rate within ``CLIMB_USE`` of its steepest steady climb and descent at the
  speed, and the acceleration within what is left of them (the specific excess power: a
  vertical rate and an acceleration share it, the vertical rate first);
- the turn rate within a coordinated turn's at the bank the autopilot allows (its bank limit
  less ``BANK_RESERVE_RAD``), and the stall margin (``STALL_MARGIN``) at the turn's load.

A second whose command was changed is clipped. The clipped commands are integrated from the
(clipped) initial state and the result moved rigidly (turned about the vertical, shifted in
position and altitude) so that at the closest approach it is where the sampled track is, on
its heading: the encounter keeps its drawn geometry, and its weight stays the drawn one's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..traffic import tracks as tracks_
from ..traffic.tracks import Track, integrate
from .aircraft import AIRCRAFT_TYPES, FT, FlightEnvelope

KT = 1852.0 / 3600.0
G = 9.80665
STALL_MARGIN = 1.15
CLIMB_USE = 0.8
CLIMB_RESERVE_MPS = 1.0
BANK_RESERVE_RAD = math.radians(5.0)
# The JSBSim pilot of a history: the heading (ground track) error fed back into the turn-rate
# command (1/s), and the climb-rate limit it gives the autopilot (ft/s; the envelope bounds
# the climbs it is asked for)
TRACK_GAIN_PER_S = 0.25
HISTORY_CLIMB_LIMIT_FPS = 40.0


class Envelope:
    """An airframe's usable envelope (see the module) from its ``FlightEnvelope`` table:
    linear in altitude between the table's rows (held beyond them) and in speed."""

    def __init__(self, table: FlightEnvelope, bank_limit_rad):
        self.altitudes = np.asarray(table.altitudes_m, float)
        speeds = np.asarray(table.speeds_kt, float) * KT
        climb = np.asarray(table.climb_mps, float)
        descent = np.asarray(table.descent_mps, float)
        self.rows = []
        for c, d in zip(climb, descent, strict=True):
            ok = np.isfinite(c)
            s, c, d = speeds[ok], c[ok], d[ok]
            slowest = s[0]
            # the fastest usable speed: where the climb falls to the reserve
            above = np.flatnonzero(c >= CLIMB_RESERVE_MPS)
            j = above[-1]
            fastest = s[j] if j == len(s) - 1 else s[j] + (s[j + 1] - s[j]) * (
                c[j] - CLIMB_RESERVE_MPS) / (c[j] - c[j + 1])
            self.rows.append((STALL_MARGIN * slowest, fastest, slowest, s, c, d))
        self.bank_rad = bank_limit_rad - BANK_RESERVE_RAD

    def _rows(self, altitude_m):
        h = float(np.clip(altitude_m, self.altitudes[0], self.altitudes[-1]))
        i = int(np.clip(np.searchsorted(self.altitudes, h) - 1, 0, len(self.altitudes) - 2))
        f = (h - self.altitudes[i]) / (self.altitudes[i + 1] - self.altitudes[i])
        return self.rows[i], self.rows[i + 1], f

    def speed_band(self, altitude_m):
        """(slowest, fastest) usable true airspeed (m/s) at the altitude."""
        a, b, f = self._rows(altitude_m)
        return (1 - f) * a[0] + f * b[0], (1 - f) * a[1] + f * b[1]

    def vertical_rates(self, airspeed_mps, altitude_m):
        """(steepest descent, steepest climb) usable (m/s) at the speed and altitude."""
        a, b, f = self._rows(altitude_m)
        lo = (1 - f) * np.interp(airspeed_mps, a[3], a[5]) + f * np.interp(airspeed_mps, b[3],
                                                                           b[5])
        hi = (1 - f) * np.interp(airspeed_mps, a[3], a[4]) + f * np.interp(airspeed_mps, b[3],
                                                                           b[4])
        return CLIMB_USE * min(lo, 0.0), CLIMB_USE * max(hi, 0.0)

    def max_turn_rate(self, airspeed_mps, altitude_m):
        """The coordinated turn rate (rad/s) at the usable bank: the autopilot's limit less
        the reserve, and a load that keeps the stall margin."""
        a, b, f = self._rows(altitude_m)
        slowest = (1 - f) * a[2] + f * b[2]
        cos_stall = min(1.0, (STALL_MARGIN * slowest / max(airspeed_mps, 1e-6)) ** 2)
        bank = min(self.bank_rad, math.acos(cos_stall))
        return G * math.tan(bank) / max(airspeed_mps, 1e-6)


def envelope(model) -> Envelope:
    t = AIRCRAFT_TYPES[model]
    if t.envelope is None:
        raise ValueError(f"{model} has no flight envelope table; known: "
                         f"{sorted(k for k, v in AIRCRAFT_TYPES.items() if v.envelope)}")
    return Envelope(t.envelope, t.gains.bank_limit_rad)


@dataclass(frozen=True)
class Clipped:
    """A track as an airframe flies it: ``track`` the clipped history (the sampled one itself
    when nothing was clipped), and per second of the track, which commands were clipped."""

    airframe: str
    track: Track
    speed: np.ndarray  # (T,) bool: the acceleration (or the initial airspeed, second 0)
    climb: np.ndarray  # the vertical rate
    turn: np.ndarray  # the turn rate

    @property
    def seconds(self):
        """(T,) bool: any command clipped in that second."""
        return self.speed | self.climb | self.turn

    def count(self, start_s=0, end_s=None):
        """Clipped seconds in [start_s, end_s): any, speed, climb, turn."""
        sl = slice(int(start_s), None if end_s is None else int(math.ceil(end_s)))
        return tuple(int(x[sl].sum()) for x in (self.seconds, self.speed, self.climb,
                                                 self.turn))


def clip(track: Track, airframe: str, anchor_row: int) -> Clipped:
    """``track`` within ``airframe``'s usable envelope (see the module), moved to be where the
    sampled track is at ``anchor_row`` (the closest approach)."""
    env = envelope(airframe)
    T = len(track.t_s) - 1
    a_s, hd_s, w_s = (track.acceleration_mps2[:T], track.vertical_rate_mps[:T],
                      track.turn_rate_rad_s[:T])
    a_c, hd_c, w_c = a_s.copy(), hd_s.copy(), w_s.copy()
    flags = np.zeros((3, T), bool)
    h = float(track.altitude_m[0])
    lo, hi = env.speed_band(h)
    v0 = float(np.clip(track.airspeed_mps[0], lo, hi))
    if T:
        flags[0, 0] = v0 != track.airspeed_mps[0]
    v = v0
    for k in range(T):
        d_lo, d_hi = env.vertical_rates(v, h)
        hd = min(max(hd_s[k], d_lo), d_hi)
        lo, hi = env.speed_band(h)
        a = min(max(a_s[k], lo - v), hi - v)  # v at the second's end within the band
        # the excess power the vertical rate leaves: hdot + v a / g within [d_lo, d_hi]
        a = min(max(a, (d_lo - hd) * G / v), (d_hi - hd) * G / v)
        w_max = min(env.max_turn_rate(v, h), env.max_turn_rate(v + a, h))
        w = min(max(w_s[k], -w_max), w_max)
        flags[0, k] |= a != a_s[k]
        flags[1, k] = hd != hd_s[k]
        flags[2, k] = w != w_s[k]
        a_c[k], hd_c[k], w_c[k] = a, hd, w
        v += a
        h += hd
    if not flags.any():
        return Clipped(airframe, track, *flags)
    flown = integrate(v0, float(track.heading_rad[0]), float(track.north_m[0]),
                      float(track.east_m[0]), float(track.altitude_m[0]), a_c, hd_c, w_c)
    k = anchor_row
    flown = flown.moved(float(track.heading_rad[k] - flown.heading_rad[k]), k,
                        (float(track.north_m[k]), float(track.east_m[k])))
    flown = dataclasses.replace(flown, altitude_m=flown.altitude_m + (track.altitude_m[k] -
                                                                      flown.altitude_m[k]))
    return Clipped(airframe, flown, *flags)


def choose(track: Track, airframes, anchor_row: int, end_s=None) -> Clipped:
    """The airframe of ``airframes`` that clips the track in the fewest seconds before
    ``end_s`` (the first of equals), and the track it flies."""
    best = None
    for model in airframes:
        c = clip(track, model, anchor_row)
        if best is None or c.count(0, end_s)[0] < best.count(0, end_s)[0]:
            best = c
    return best


# ------------------------------------------------------------------ states at any time


def ned_states(track: Track, times, wind_ned_mps=(0.0, 0.0, 0.0)):
    """Positions and velocities (K, 3) over ground, NED, at ``times``: the track's path
    through the air mass carried by the steady wind (position + wind t)."""
    times = np.asarray(times, float)
    s = tracks_.at(track, times)
    wind = np.asarray(wind_ned_mps, float)
    p = np.stack([s.north_m, s.east_m, -s.altitude_m], axis=-1) + wind * times[:, None]
    return p, s.velocity_ned() + wind


# ------------------------------------------------------------------ the JSBSim pilot's references


@dataclass
class PilotReference:
    """What a JSBSim history pilot follows, frame by frame (frame f at window time f / rate,
    the encounter's time start_s + f / rate): the ground track and, led by the airframe's
    roll-in, its rate; the airspeed; the altitude to hold and the vertical rate fed forward
    (read ``climb_lead_s`` ahead)."""

    track_rad: list  # the reference's ground track at the end of each frame
    track_rate_rad_s: list  # the ground track's rate, led by the turn lead
    airspeed_fps: list  # at the end of each frame
    altitude_ft: list  # per frame from -warm_frames: the altitude to hold (h-sl)
    climb_fps: list  # per frame from -warm_frames: the vertical rate fed forward


def _ground_track(s: tracks_.States, wind):
    vh = s.horizontal_speed_mps
    c, sn = np.cos(s.heading_rad), np.sin(s.heading_rad)
    vg = np.stack([vh * c + wind[0], vh * sn + wind[1]], axis=-1)
    dvh = np.where(vh > 0, s.airspeed_mps * s.acceleration_mps2 / np.maximum(vh, 1e-9), 0.0)
    w = s.turn_rate_rad_s
    dvg = np.stack([dvh * c - vh * w * sn, dvh * sn + vh * w * c], axis=-1)
    chi = np.arctan2(vg[:, 1], vg[:, 0])
    rate = (vg[:, 0] * dvg[:, 1] - vg[:, 1] * dvg[:, 0]) / np.maximum(
        np.sum(vg * vg, axis=1), 1e-9)
    return chi, rate


def pilot_reference(track: Track, start_s, n_frames, warm_frames, rate_hz, wind_ned_mps,
                    turn_lead_s, climb_lead_s=0.0) -> PilotReference:
    """The references of ``track`` flown from ``start_s`` for ``n_frames`` frames of
    1 / ``rate_hz`` s, after ``warm_frames`` of warm-up (flown on the start's altitude and
    vertical rate, extrapolated back)."""
    wind = np.asarray(wind_ned_mps, float)
    last = len(track.t_s) - 1
    dt = 1.0 / rate_hz
    ends = np.minimum(start_s + (np.arange(n_frames) + 1) * dt, last)
    s_end = tracks_.at(track, ends)
    chi, _ = _ground_track(s_end, wind)
    led = tracks_.at(track, np.minimum(start_s + np.arange(n_frames) * dt + turn_lead_s, last))
    _, rate = _ground_track(led, wind)
    own = np.arange(-warm_frames, n_frames) * dt  # window time of each frame's start
    s_now = tracks_.at(track, np.minimum(start_s + np.maximum(own + climb_lead_s, 0.0), last))
    s_end_all = tracks_.at(track, np.minimum(start_s + np.maximum(own + dt, 0.0), last))
    start = tracks_.at(track, [float(start_s)])
    h0, hd0 = float(start.altitude_m[0]), float(start.vertical_rate_mps[0])
    # the warm-up flies straight on from the start's state, back from it
    alt = np.where(own + dt < 0.0, h0 + hd0 * (own + dt), s_end_all.altitude_m)
    climb = np.where(own < 0.0, hd0, s_now.vertical_rate_mps)
    return PilotReference(chi.tolist(), rate.tolist(), (s_end.airspeed_mps / FT).tolist(),
                          (alt / FT).tolist(), (climb / FT).tolist())


# ------------------------------------------------------------------ the JSBSim pilot


# How far ahead (s) each airframe's pilot reads its references: the turn rate (the roll-in its
# autopilot needs: bank command filter, roll-rate limit) and the vertical rate fed forward
# (the pitch-up). Chosen on the maneuvering histories of tests/cosim/truth/test_histories.py
# (steps in turn rate, climb and speed at once), never on the encounter model's.
TURN_LEAD_S = {"c172x": 0.7, "t6texan2": 0.7}
CLIMB_LEAD_S = {"c172x": 0.5, "t6texan2": 0.6}


def pilot_gains(model):
    """The airframe's autopilot gains with the climb-rate limit a history pilot gives it."""
    return dataclasses.replace(AIRCRAFT_TYPES[model].gains,
                               climb_rate_limit_fps=HISTORY_CLIMB_LIMIT_FPS)


class HistoryPilot:
    """The commands of a JSBSim intruder flying a track, frame by frame (a commander for
    ``cosim.truth.jsbsim``'s stepper: ``plan`` gives it for every frame, and it is called
    with the frame's time and the ground track flown): the turn rate of the reference's ground
    track, led by the airframe's roll-in, plus ``TRACK_GAIN_PER_S`` times the track error; the
    airspeed to hold; the vertical rate fed forward, with ``hold_ft`` the altitude held each
    frame (the stepper writes it)."""

    def __init__(self, aircraft, track: Track, n_frames, warm_frames, wind_ned_mps, model):
        from .aircraft import RATE_HZ

        self.rate_hz = RATE_HZ
        ref = pilot_reference(track, 0.0, max(n_frames, 1), warm_frames, RATE_HZ,
                              wind_ned_mps, TURN_LEAD_S[model], CLIMB_LEAD_S[model])
        self.chi, self.rate = ref.track_rad, ref.track_rate_rad_s
        self.airspeed_fps, self.climb_fps = ref.airspeed_fps, ref.climb_fps
        self.hold_ft = ref.altitude_ft
        self.warm_frames = warm_frames
        self.set_airspeed_fps = aircraft.writer("ap/airspeed-hold-fps")
        self.set_climb_ff_fps = aircraft.writer("ap/climb-rate-ff-fps")
        self.set_climb_ff_fps(self.climb_fps[0])  # the warm-up's

    def plan(self, n_frames):
        return [self] * n_frames

    def turn_rate(self, t_s, track_rad):
        f = min(int(round(t_s * self.rate_hz)), len(self.chi) - 1)
        self.set_airspeed_fps(self.airspeed_fps[f])
        self.set_climb_ff_fps(self.climb_fps[f + self.warm_frames])
        error = (self.chi[f] - track_rad + math.pi) % (2.0 * math.pi) - math.pi
        return self.rate[f] + TRACK_GAIN_PER_S * error


EARTH_RADIUS_M = 6.371e6


def level_start(start_ned_m):
    """Where to place a history's aircraft in the origin's tangent plane so that its altitude
    above sea level, which its autopilot holds and the history's altitudes are, is the
    history's: the plane falls away from the level by d^2 / 2 (R + h) at a distance d (31 m
    20 km out; to about 1 % with a spherical earth's radius)."""
    n, e, d = (float(x) for x in start_ned_m)
    h = -d
    return np.array([n, e, -(h - (n * n + e * e) / (2.0 * (EARTH_RADIUS_M + h)))])
