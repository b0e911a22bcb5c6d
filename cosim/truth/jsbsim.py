"""JSBSim truth: both aircraft flown by JSBSim under our autopilot, on the same 120 Hz frames.

The UAV starts at the scenario origin's north-east point at ``geometry.altitude_m`` and the
target where the kinematic geometry puts it (relative to the UAV's velocity heading); each is
trimmed at its initial condition (the target on its flight path, climbing or descending with
``beta``), then both fly their maneuver schedules: S-turns, SS-turns and single turns as heading
targets (a finite roll rate makes a timed S-turn end off its heading, see
``cosim.aircraft.HeadingLegs``), rate tables as timed turn-rate commands. A climbing or
descending target holds a ramped altitude with the climb rate fed forward. An intruder of the
encounter model (``history``: its airframe and clipped track) starts where its track starts and
flies it under ``cosim.truth.histories.HistoryPilot`` (docs/traffic.md, "The flight").

The air mass is JSBSim's (:mod:`cosim.truth.environment`): a steady wind the aircraft are
trimmed in, and MIL-F-8785C turbulence seeded per run and aircraft. A calm flight does not depend
on the run's seed (JSBSim is deterministic and has no noise then), so each process flies a calm
scenario once and reuses it for every run of it (``fly`` is cached on everything that shapes
the flight); a turbulent flight is the run's own and is flown for it, uncached, after a warm-up
that makes its turbulence stationary at t = 0. The camera noise, the initial errors and the
navigation errors are drawn per run.

Speed: the flight costs about 1.5 times what JSBSim itself costs for the two stock models
(``scripts/bench.py encounter``). The aircraft do not interact, so each flies its whole flight
in a tight loop of its own; commands are planned ahead (``ManeuverCommander.plan``); reads go
through bound property-node readers into flat lists: the pose every frame (the recording's
120 Hz poses, ``JsbsimFlight.full_rate``), the sample columns (with the geodetic position that
gives the body attitude) only on sample frames, the track angle only while a heading maneuver
flies. The result is bit for bit that of stepping with ``Aircraft.state()`` every frame, the
attitude to 1e-10 rad (``tests/cosim/truth/test_jsbsim_flight``).
Each flight loads its two FDMs afresh: a reset FDM does not fly the same bits (see
docs/benchmarks.md).

A closed loop (``ClosedLoopFlight``) flies the intruder's whole flight at once (it does not
react) and the UAV a camera frame at a time (``_Stepper``: the same reads, commands and steps as
the whole flight's loop, so on its plan it flies those bits), on its plan or at a command from
outside (a turn rate, and a vertical speed to an altitude through the autopilot's vertical-speed
mode), through the same autopilot XML. A planned heading maneuver that commands from outside
suspended is not flown later: when the plan resumes it flies the rest of the maneuver's planned
heading changes from where it resumes (``ResumedLegs``), so the plan holds the heading it would
have by then.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..traffic.tracks import Track
from . import environment, histories
from .aircraft import FT, RATE_HZ, STATE_PROPERTIES, Aircraft, Geodetic
from .guidance import HeadingLegs, wrap_pi
from .kinematic import target_start

# Per-sample columns kept for each aircraft (names of cosim.aircraft.AircraftState)
SAMPLE_FIELDS = ("roll_rad", "pitch_rad", "yaw_rad", "sideslip_rad", "turn_rate_rad_s",
                 "turn_rate_cmd_rad_s", "bank_cmd_rad", "aileron_cmd_norm",
                 "elevator_cmd_norm", "rudder_cmd_norm", "throttle_cmd_norm", "airspeed_mps",
                 "altitude_m")


def steps_per_sample(rate_hz):
    """Frames of 1/120 s per sample; the sample rate must divide 120."""
    n = RATE_HZ / rate_hz
    if abs(n - round(n)) > 1e-9:
        raise ValueError(f"sensor.rate_hz = {rate_hz:g} does not divide {RATE_HZ} Hz")
    return int(round(n))


class ManeuverCommander:
    """Turn-rate commands of one aircraft from its validated maneuver segments.

    ``turn_rate(t, track_rad)`` gives the command at time ``t`` (call it every frame);
    ``plan(n_frames)`` gives every frame's command ahead, so the flight loop reads the track
    angle only while a heading-target maneuver flies."""

    def __init__(self, segments):
        self.items = []
        for seg in sorted(segments, key=lambda s: s.get("start_s", s.get("times_s", [0])[0])):
            kind = seg["kind"]
            if kind == "cv":
                continue
            if kind == "rate-table":
                rates = tuple(math.radians(r) for r in seg["rates_dps"])
                self.items.append((seg["times_s"][0], "table", (tuple(seg["times_s"]), rates)))
                continue
            sign = 1.0 if seg["direction"] == "right" else -1.0
            rate = sign * math.radians(seg["rate_dps"])
            make = {"s-turn": HeadingLegs.s_turn, "ss-turn": HeadingLegs.ss_turn,
                    "ct": HeadingLegs.turn}[kind]
            self.items.append((seg["start_s"], "legs", make(seg["start_s"], seg["duration_s"],
                                                            rate)))
        self._starts = [start for start, _, _ in self.items]

    def _active(self, t):
        # The last item started by t (items are sorted by start); None before the first
        i = bisect.bisect_right(self._starts, t + 1e-9) - 1
        return self.items[i] if i >= 0 else None

    def turn_rate(self, t, track_rad):
        active = self._active(t)
        if active is None:
            return 0.0
        _, kind, item = active
        if kind == "legs":
            return item.turn_rate(t, track_rad)
        return self._table_rate(item, t)

    @staticmethod
    def _table_rate(item, t):
        times, rates = item
        i = bisect.bisect_right(times, t) - 1
        return rates[i] if 0 <= i < len(rates) else 0.0

    def plan(self, n_frames):
        """The command of every frame 0..n_frames-1 at t = frame / 120 s: a float where it is
        fixed in advance (no maneuver, a rate table), else the :class:`HeadingLegs` that flies
        then (call its ``turn_rate(t, track)`` in that frame, in order)."""
        out = [0.0] * n_frames
        if not self.items:
            return out
        # Each item holds from its first frame (the test of _active) to the next item's
        first = [next((k for k in range(n_frames) if start <= k / RATE_HZ + 1e-9), n_frames)
                 for start in self._starts] + [n_frames]
        for (_, kind, item), a, b in zip(self.items, first[:-1], first[1:], strict=True):
            if kind == "legs":
                out[a:b] = [item] * (b - a)
            else:
                out[a:b] = [self._table_rate(item, k / RATE_HZ) for k in range(a, b)]
        return out


def planned_offset(legs: HeadingLegs, t_s):
    """The heading change (rad) a :class:`HeadingLegs` maneuver plans by ``t_s``: its legs
    flown one after another at its rate from its start (the kinematic maneuver's headings)."""
    elapsed = max(0.0, t_s - legs.start_s)
    rate = abs(legs.rate_rad_s)
    heading = 0.0
    for target in legs.offsets_rad:
        span = abs(target - heading) / rate
        if elapsed <= span:
            return heading + math.copysign(rate * elapsed, target - heading)
        elapsed -= span
        heading = target
    return heading


class ResumedLegs:
    """The rest of a heading maneuver that commands from outside suspended, from ``resume_s``
    on: the maneuver's planned heading changes since then (``planned_offset``), added to the
    track where it resumes, each flown with the maneuver's capture law and rate. A maneuver
    whose planned span ended before the resume holds the track it resumes on."""

    def __init__(self, legs: HeadingLegs, resume_s):
        self.legs, self.resume_s = legs, resume_s
        self.offset0 = planned_offset(legs, resume_s)
        self._initial = None
        self._unwrapped = None

    def turn_rate(self, t_s, track_rad):
        unwrapped = self._unwrapped
        if unwrapped is None:
            unwrapped = track_rad
        else:
            unwrapped += (track_rad - unwrapped + math.pi) % (2.0 * math.pi) - math.pi
        self._unwrapped = unwrapped
        if self._initial is None:
            self._initial = unwrapped
        legs = self.legs
        target = self._initial + planned_offset(legs, t_s) - self.offset0
        rate = abs(legs.rate_rad_s)
        return min(max((target - unwrapped) / legs.capture_time_s, -rate), rate)


@dataclass
class JsbsimFlight:
    """Both aircraft at the sample times, and at the full 120 Hz rate (in memory)."""

    t: np.ndarray  # (K,) sample times
    uav_position: np.ndarray  # (K, 3) NED, origin frame
    uav_velocity: np.ndarray
    uav_attitude: np.ndarray  # (K, 3) roll, pitch, yaw of the body in the origin's NED frame
    target_position: np.ndarray
    target_velocity: np.ndarray
    target_attitude: np.ndarray
    columns: dict  # per-sample extra columns: uav_*/target_* of SAMPLE_FIELDS
    full_rate: dict  # 120 Hz poses: "t", "<side>_north_m", _east_m, _down_m, _roll_rad,
    # _pitch_rad, _yaw_rad (JSBSim's local-level Euler angles) for side "uav" and "target"


def _truth_key(scenario, turbulence_seeds=None, history=None):
    """Everything that shapes the flight: the grid, the geometry (start keys derived for
    ``kind = "cpa"``), both aircraft and their maneuvers, the air mass, when turbulent, the
    run's turbulence seeds, and an intruder's history (``cosim.truth.histories.Clipped``: its
    airframe and clipped track) when it flies one."""
    keep = {k: scenario[k] for k in ("duration_s", "geometry", "uav", "target", "environment")}
    if history is not None:
        keep["history"] = {"airframe": history.airframe,
                           "track": {k: np.asarray(v, float).tolist()
                                     for k, v in history.track.columns().items()}}
    keep["rate_hz"] = scenario["sensor"]["rate_hz"]
    for side in ("uav", "target"):  # noise and navigation errors do not change the flight
        keep[side] = {k: v for k, v in keep[side].items() if not k.startswith("nav_")}
    if environment.turbulent(scenario["environment"]):
        if turbulence_seeds is None:
            raise ValueError("a turbulent flight needs the run's turbulence seeds")
        keep["turbulence_seeds"] = list(turbulence_seeds)
    return json.dumps(keep, sort_keys=True)


def fly(scenario, turbulence_seeds=None, history=None) -> JsbsimFlight:
    """Both aircraft's flight; ``turbulence_seeds`` (one per aircraft, from
    ``environment.turbulence_seeds``) is needed when the scenario is turbulent; ``history``
    (a ``cosim.truth.histories.Clipped``) an intruder flying an encounter model's track. Calm
    flights are cached per process; turbulent ones are the run's own and are not."""
    key = _truth_key(scenario, turbulence_seeds, history)
    if environment.turbulent(scenario["environment"]):
        return _fly(key)
    return _fly_cached(key)


@lru_cache(maxsize=8)
def _fly_cached(key) -> JsbsimFlight:
    return _fly(key)


def _fly(key) -> JsbsimFlight:
    setup = _setup(json.loads(key))
    aircraft = setup.build()
    try:
        flown = setup.recorders(aircraft)
        _fly_frames([flown["uav"], flown["target"]], setup.n_frames, setup.every,
                    setup.warm_frames)
    finally:
        for a in aircraft.values():
            a.close()
    return _flight_arrays(flown, setup)


@dataclass
class _Setup:
    """Where both aircraft start and how the flight is cut into frames."""

    sc: dict
    origin: Geodetic
    heading: float
    rel_p0: np.ndarray
    v_tgt0: np.ndarray
    uav_start: np.ndarray
    wind: np.ndarray
    warmup: float
    warm_frames: int
    every: int
    n_samples: int
    history: object = None  # the intruder's (airframe, clipped track), when it flies one

    @property
    def n_frames(self):
        return (self.n_samples - 1) * self.every

    def build(self):
        """Both aircraft, trimmed at their starts (a warm-up starts each back along its ground
        velocity, to be at its start at 0), in turbulence when the scenario has it."""
        sc, g = self.sc, self.sc["geometry"]
        tgt_speed = float(np.linalg.norm(self.v_tgt0))
        tgt_gamma = math.atan2(-self.v_tgt0[2], math.hypot(self.v_tgt0[0], self.v_tgt0[1]))
        v_uav0 = g["uav_speed_mps"] * np.array([math.cos(self.heading),
                                                math.sin(self.heading), 0.0])
        aircraft = {}
        try:
            aircraft["uav"] = Aircraft(sc["uav"]["aircraft"], origin=self.origin,
                                       airspeed_mps=g["uav_speed_mps"], heading_rad=self.heading,
                                       start_ned_m=self.uav_start - (v_uav0 + self.wind)
                                       * self.warmup, wind_ned_mps=self.wind)
            model, gains = sc["target"]["aircraft"], None
            start = self.uav_start + self.rel_p0 - (self.v_tgt0 + self.wind) * self.warmup
            if self.history is not None:
                model = self.history[0]
                gains = histories.pilot_gains(model)
                start = histories.level_start(start)
            aircraft["target"] = Aircraft(
                model, origin=self.origin, airspeed_mps=tgt_speed,
                heading_rad=math.atan2(self.v_tgt0[1], self.v_tgt0[0]), start_ned_m=start,
                flight_path_rad=tgt_gamma, wind_ned_mps=self.wind, gains=gains)
            seeds = sc.get("turbulence_seeds", (None, None))
            for a, seed in zip(aircraft.values(), seeds, strict=True):
                environment.set_turbulence(a, sc["environment"], seed)
        except BaseException:
            for a in aircraft.values():
                a.close()
            raise
        return aircraft

    def recorders(self, aircraft):
        climb = {"uav": 0.0, "target": -float(self.v_tgt0[2])}
        commanders = {side: ManeuverCommander(self.sc[side]["maneuvers"]) for side in aircraft}
        if self.history is not None:
            model, track = self.history
            commanders["target"] = histories.HistoryPilot(
                aircraft["target"], track, self.n_frames, self.warm_frames, self.wind, model)
        return {side: _Recorder(a, commanders[side], climb[side])
                for side, a in aircraft.items()}


def _setup(sc) -> _Setup:
    g = sc["geometry"]
    env = sc["environment"]
    warmup = environment.warmup_s(env)
    every = steps_per_sample(sc["rate_hz"])
    n_samples = int(np.floor(sc["duration_s"] * sc["rate_hz"] + 1e-9)) + 1
    origin = Geodetic(math.radians(g["origin_lat_deg"]), math.radians(g["origin_lon_deg"]), 0.0)
    heading = math.radians(g["uav_heading_deg"])
    uav_start = np.array([0.0, 0.0, -g["altitude_m"]])
    history = None
    if "history" in sc:  # the intruder flies an encounter model's track from its start
        h = sc["history"]
        track = Track(**{k: np.asarray(v, float) for k, v in h["track"].items()})
        history = (h["airframe"], track)
        p0, v0 = histories.ned_states(track, [0.0])
        rel_p0, v_tgt0 = p0[0] - uav_start, v0[0]
    else:
        rel_p0, v_tgt0 = target_start(g["range_m"], math.radians(g["az0_deg"]),
                                      math.radians(g["el0_deg"]), math.radians(g["alpha_deg"]),
                                      math.radians(g["beta_deg"]), g["target_speed_mps"],
                                      heading)
    return _Setup(sc, origin, heading, rel_p0, v_tgt0, uav_start,
                  environment.wind_ned(env), warmup, int(round(warmup * RATE_HZ)), every,
                  n_samples, history)


def _flight_arrays(flown, setup: _Setup) -> JsbsimFlight:
    """Both aircraft's recorded rows as the flight's arrays."""
    every, n_frames = setup.every, setup.n_frames
    out, columns = {}, {}
    full_rate = {"t": np.arange(n_frames + 1) / RATE_HZ}
    for side, rec in flown.items():
        pose, samples = rec.arrays()
        ned = _ned_rows(rec.c_ned0_ecef, pose[:, :3] - rec.ecef0_ft)
        for j, axis in enumerate(("north", "east", "down")):
            full_rate[f"{side}_{axis}_m"] = ned[:, j]
        for j, name in enumerate(("roll_rad", "pitch_rad", "yaw_rad")):
            full_rate[f"{side}_{name}"] = pose[:, 3 + j]
        out[f"{side}_position"] = ned[::every]
        out[f"{side}_velocity"] = _ned_rows(rec.c_ned0_ecef, samples[:, :3])
        # Body attitude in the origin's NED frame (JSBSim's own Euler angles are relative to
        # the local level where the aircraft is, 0.5 mrad off 3 km away).
        out[f"{side}_attitude"] = _origin_attitude(rec.c_ned0_ecef, samples)
        for j, name in enumerate(SAMPLE_FIELDS):
            columns[f"{side}_{name}"] = samples[:, 3 + j] * _SAMPLED_SCALE.get(name, 1.0)
    columns = {f"{side}_{k}": columns[f"{side}_{k}"] for side in flown for k in SAMPLE_FIELDS}
    t = np.arange(setup.n_samples) / setup.sc["rate_hz"]
    return JsbsimFlight(t, out["uav_position"], out["uav_velocity"], out["uav_attitude"],
                        out["target_position"], out["target_velocity"], out["target_attitude"],
                        columns, full_rate)


def _origin_attitude(c_ned0_ecef, samples):
    """Roll, pitch, yaw (N, 3) of the body in the origin's NED frame from sample rows, row by
    row (a closed loop's one sample gets the bits of the whole flight's)."""
    from .jsbsim_compiled import origin_attitude_rows

    return origin_attitude_rows(np.ascontiguousarray(c_ned0_ecef, float),
                                np.ascontiguousarray(samples, float))


# What the flight reads, and when. Every frame: the pose for the recording's 120 Hz poses
# (ECEF position, JSBSim's Euler angles; the camera's time-stamp errors interpolate between
# them). Every sample: the ECEF velocity, then SAMPLE_FIELDS (as AircraftState names, from
# the properties below), then the geodetic latitude and longitude (the body attitude in the
# origin frame follows from them and the Euler angles). The track angle only while a
# heading-target maneuver flies.
_POSE = ("ecef_x", "ecef_y", "ecef_z", "phi", "theta", "psi")
_SAMPLE_KEYS = ("vecef_x", "vecef_y", "vecef_z", "phi", "theta", "psi", "beta", "track_rate",
                "turn_rate_cmd", "bank_cmd", "aileron_cmd", "elevator_cmd", "rudder_cmd",
                "throttle_cmd", "vtrue", "h_sl")
_SAMPLED_SCALE = {"airspeed_mps": FT, "altitude_m": FT}  # JSBSim's ft and ft/s to SI
_SAMPLE_KEYS += ("lat", "lon")  # with phi, theta, psi: the body's attitude to ECEF
assert len(_SAMPLE_KEYS) == 5 + len(SAMPLE_FIELDS)


def _ned_rows(c_ned0_ecef, rows_ft):
    """``c_ned0_ecef @ row * FT`` for every row, as a stacked matmul: the same bits as the
    per-row product (a (N, 3) @ (3, 3) product sums in another order)."""
    return (c_ned0_ecef @ rows_ft[:, :, None])[:, :, 0] * FT


class _Recorder:
    """One aircraft in the lockstep loop: its bound property readers and writers, its
    commander, and the rows it records (flat Python lists: appending floats to a list measured
    faster than writing rows of a preallocated array, 1.7 against 2.3 ms a flight)."""

    def __init__(self, aircraft, commander, climb_mps):
        self.aircraft = aircraft
        self.ecef0_ft, self.c_ned0_ecef = aircraft.origin_frame
        names = STATE_PROPERTIES
        self.read_pose = aircraft.readers(*(names[k] for k in _POSE))
        self.read_sample = aircraft.readers(*(names[k] for k in _SAMPLE_KEYS))
        (self.read_track,) = aircraft.readers(names["track"])
        self.set_turn_rate = aircraft.writer(names["turn_rate_cmd"])
        self.set_altitude_hold_ft = aircraft.writer("ap/altitude-hold-ft")
        self.set_climb_ff_fps = aircraft.writer("ap/climb-rate-ff-fps")
        self.run = aircraft.run_frame
        self.commander = commander
        self.climb_mps = climb_mps
        (read_h,) = aircraft.readers(names["h_sl"])
        self.h0_m = read_h() * FT
        self.turn_rate_sent = aircraft.get(names["turn_rate_cmd"])
        self.pose, self.samples = [], []

    def arrays(self):
        return (np.array(self.pose).reshape(-1, len(_POSE)),
                np.array(self.samples).reshape(-1, len(_SAMPLE_KEYS)))


def _fly_frames(flown, n_frames, every, warm_frames=0):
    """Record, command and step every aircraft for ``n_frames`` frames of 1/120 s (reading
    frame 0 to ``n_frames``), after ``warm_frames`` frames flown straight and not recorded (the
    turbulence's warm-up). The aircraft do not interact, so each flies its whole flight in
    turn, on the same frames, in a loop of local names: the same reads, commands and order per
    frame as ``Aircraft.state()``, ``set_turn_rate``, ``set_climb`` and ``step``."""
    for f in flown:
        _fly_one(f, n_frames, every, warm_frames)


def _fly_one(f, n_frames, every, warm_frames=0):
    _Stepper(f, n_frames, every, warm_frames).advance(n_frames)


class _Stepper:
    """One aircraft's flight, flown a range of frames at a time: ``advance(to)`` commands and
    steps the frames up to ``to`` and reads each new frame (the pose every frame, the sample
    row on sample frames), after a warm-up and the read of frame 0 at construction. Flown in
    one range or in many, the reads, commands and steps are the same, in the same order.
    ``advance(to, rate)`` flies those frames at the turn-rate command ``rate`` instead of the
    plan (a closed loop's command from outside); ``vertical = (speed_mps, height_m)`` flies
    them in the autopilot's vertical-speed mode to ``height_m`` above the plan's altitude
    (None: the plan's altitude hold). The first frame on the plan after commands resumes a
    suspended heading maneuver (``ResumedLegs``)."""

    def __init__(self, f, n_frames, every, warm_frames=0):
        self.f, self.every, self.frame = f, every, 0
        self.plan = f.commander.plan(n_frames)
        self.commanded = False  # the last frames flew a command from outside
        self.vertical = None  # the vertical command flown, (speed_mps, height_m)
        self.plan_hold_ft = f.aircraft.get("ap/altitude-hold-ft")
        climb_mps, h0_m = f.climb_mps, f.h0_m
        self.hold_ft = getattr(f.commander, "hold_ft", None)  # a history's own altitudes
        # the ramped altitude to hold in each frame; its rate is fed forward
        if climb_mps and self.hold_ft is None:
            dt = 1.0 / RATE_HZ
            self.hold_ft = [(h0_m + climb_mps * ((frame + warm_frames) / RATE_HZ + dt)) / FT
                            for frame in range(-warm_frames, n_frames)]
            f.set_climb_ff_fps(climb_mps / FT)  # the same every frame: the property keeps it
        self.warm_frames = warm_frames
        sent = f.turn_rate_sent
        if warm_frames:  # the warm-up: straight (no maneuver starts before 0), not recorded
            f.set_turn_rate(0.0)
            sent = 0.0
        self.sent = sent
        run, hold = f.run, self.hold_ft
        for frame in range(-warm_frames, 0):
            if hold is not None:
                f.set_altitude_hold_ft(hold[frame + warm_frames])
            if not run():
                raise RuntimeError(f"{f.aircraft.model}: JSBSim stopped in the warm-up")
        self._read(0)

    def _read(self, frame):
        f = self.f
        f.pose.extend([read() for read in f.read_pose])
        if frame % self.every == 0:
            f.samples.extend([read() for read in f.read_sample])

    def _resume(self, frame):
        """The plan flies again from ``frame``: a heading maneuver it had started or was due
        to start flies its rest from here (its entries replaced until the next maneuver)."""
        item = self.plan[frame] if frame < len(self.plan) else 0.0
        if item.__class__ is float or isinstance(item, ResumedLegs):
            return
        resumed = ResumedLegs(item, frame / RATE_HZ)
        plan = self.plan
        for k in range(frame, len(plan)):
            if plan[k] is not item:
                break
            plan[k] = resumed

    def _command_vertical(self, vertical, frame):
        """Write a change of the vertical command: the vertical-speed mode to a height above
        the plan's altitude, or back to the plan's altitude hold."""
        f = self.f
        a = f.aircraft
        plan_ft = self.plan_hold_ft if self.hold_ft is None else \
            self.hold_ft[min(frame + self.warm_frames, len(self.hold_ft) - 1)]
        if vertical is None:
            a.set("ap/vs-engage", 0.0)
            f.set_altitude_hold_ft(plan_ft)
            f.set_climb_ff_fps(f.climb_mps / FT)
        else:
            speed_mps, height_m = vertical
            f.set_altitude_hold_ft(plan_ft + height_m / FT)
            a.set("ap/vs-cmd-fps", speed_mps / FT)
            f.set_climb_ff_fps(0.0)
            a.set("ap/vs-engage", 1.0)
        self.vertical = vertical

    def advance(self, to_frame, rate=None, vertical=None):
        f = self.f
        if rate is None and self.commanded:
            self._resume(self.frame)
        self.commanded = rate is not None
        if vertical != self.vertical:
            self._command_vertical(vertical, self.frame)
        read_x, read_y, read_z, read_phi, read_theta, read_psi = f.read_pose
        read_sample, read_track = f.read_sample, f.read_track
        add_pose, add_sample = f.pose.extend, f.samples.extend
        set_turn_rate, run, copysign = f.set_turn_rate, f.run, math.copysign
        set_altitude_hold_ft, warm_frames = f.set_altitude_hold_ft, self.warm_frames
        hold_ft = self.hold_ft if vertical is None else None  # the plan's ramp, unless commanded
        plan, every, sent = self.plan, self.every, self.sent
        commanded = None if rate is None else float(rate)
        for frame in range(self.frame, to_frame):
            if commanded is None:
                rate = plan[frame]
                if rate.__class__ is not float:  # a heading-target maneuver: it needs the track
                    rate = float(rate.turn_rate(frame / RATE_HZ, wrap_pi(read_track())))
            else:
                rate = commanded
            # An unchanged command is not rewritten (the property keeps its value); a zero's
            # sign counts, as writing it would. (A planned float repeats as the same object:
            # `is` first.)
            if rate is not sent and (rate != sent or (
                    rate == 0.0 and copysign(1.0, rate) != copysign(1.0, sent))):
                set_turn_rate(rate)
            sent = rate
            if hold_ft is not None:
                set_altitude_hold_ft(hold_ft[frame + warm_frames])
            if not run():
                raise RuntimeError(f"{f.aircraft.model}: JSBSim stopped at t = "
                                   f"{f.aircraft.time_s:.3f} s")
            add_pose((read_x(), read_y(), read_z(), read_phi(), read_theta(), read_psi()))
            if (frame + 1) % every == 0:
                add_sample([read() for read in read_sample])
        self.sent = sent
        self.frame = to_frame


class ClosedLoopFlight:
    """One run's two aircraft for a closed loop. The intruder does not react, so it flies its
    whole plan at once; the UAV is flown a camera frame at a time (``advance``), on its plan
    or at a command from outside (turn rate, vertical speed), through the same autopilot XML.
    Flown on its plan only, it is the flight ``fly`` gives, bit for bit. ``uav_at(k)`` reads
    sample k of the UAV (flown by then), ``relative_at(times)`` interpolates the relative
    position and the UAV's attitude between the 120 Hz frames flown so far (a cubic through
    the four frames around each time, the attitude by slerp), and ``finish`` returns the
    ``JsbsimFlight``."""

    def __init__(self, scenario, turbulence_seeds=None, history=None):
        self.setup = setup = _setup(json.loads(_truth_key(scenario, turbulence_seeds,
                                                          history)))
        aircraft = setup.build()
        try:
            self.flown = setup.recorders(aircraft)
            _fly_one(self.flown["target"], setup.n_frames, setup.every, setup.warm_frames)
            aircraft["target"].close()
            self.uav = _Stepper(self.flown["uav"], setup.n_frames, setup.every,
                                setup.warm_frames)
        except BaseException:
            for a in aircraft.values():
                a.close()
            raise
        self._aircraft = aircraft
        rec = self.flown["target"]
        pose, samples = rec.arrays()
        self.target_ned = _ned_rows(rec.c_ned0_ecef, pose[:, :3] - rec.ecef0_ft)
        self.target_velocity = _ned_rows(rec.c_ned0_ecef, samples[:, :3])
        self.t_frames = np.arange(setup.n_frames + 1) / RATE_HZ
        uav = self.flown["uav"]
        self._c = np.ascontiguousarray(uav.c_ned0_ecef, float)
        self._ecef0 = np.ascontiguousarray(uav.ecef0_ft, float)

    @property
    def every(self):
        return self.setup.every

    def advance(self, k, rate=None, vertical=None):
        """Fly the UAV to sample k (frame k * every); ``rate`` (rad/s) instead of the plan's
        turns, ``vertical = (speed_mps, height_m)`` (a vertical speed to a height above the
        plan's altitude) instead of its altitude hold."""
        self.uav.advance(min(k * self.setup.every, self.setup.n_frames), rate, vertical)

    def uav_at(self, k):
        """Position, velocity (3,) NED and attitude (3,) in the origin frame at sample k
        (``fly``'s values: the same rows, with the rotations as matrices; the attitude to
        rounding)."""
        from .jsbsim_compiled import origin_attitude_rows

        rec = self.flown["uav"]
        n, m = len(_POSE), len(_SAMPLE_KEYS)
        f = k * self.setup.every
        row = np.array(rec.samples[k * m:(k + 1) * m])[None]
        c = rec.c_ned0_ecef
        pos = c @ (np.array(rec.pose[f * n:f * n + 3]) - rec.ecef0_ft) * FT
        return pos, c @ row[0, :3] * FT, origin_attitude_rows(self._c, row)[0]

    def relative_at(self, times, k):
        """Relative position (n, 3) and the UAV's attitude (n, 3) at ``times`` within the
        frames flown: the positions by the cubic through the four frames around each time,
        the attitude by slerp between the two frames around it turned into the origin frame
        with the tilt of the nearest sample (at most k), as ``engine``'s interpolation of a
        whole flight does. A time within 1e-9 of a frame's is taken as that frame's."""
        from .jsbsim_compiled import relative_at

        rec = self.flown["uav"]
        n_pose, last, every = len(_POSE), self.uav.frame, self.setup.every
        times = np.asarray(times, float)
        out_p = np.empty((times.size, 3))
        out_att = np.empty((times.size, 3))
        pose = rec.pose
        for i, tq in enumerate(times.tolist()):
            near = round(tq * RATE_HZ)
            if abs(tq * RATE_HZ - near) < 1e-9:  # a frame's own time (to rounding): exactly
                tq = float(self.t_frames[min(max(near, 0), last)])
            j = min(max(math.floor(tq * RATE_HZ + 1e-9), 0), last)
            lo = min(max(j - 1, 0), max(last - 3, 0))
            hi = min(lo + 4, last + 1)
            b = min(j + 1, last)
            frac = min(max((tq - self.t_frames[j]) * RATE_HZ, 0.0), 1.0) if b > j else 0.0
            ks = min(max(round(tq * RATE_HZ / every), 0), k)
            fk = ks * every
            _, _, att_k = self.uav_at(ks)
            out_p[i], out_att[i] = relative_at(
                tq, self.t_frames[lo:hi], np.array(pose[lo * n_pose:hi * n_pose]).reshape(-1, 6),
                self.target_ned[lo:hi], j - lo, b - lo, float(frac), self._c, self._ecef0, FT,
                att_k, np.array(pose[fk * n_pose + 3:fk * n_pose + 6]))
        return out_p, out_att

    def target_at_samples(self):
        return self.target_ned[::self.setup.every], self.target_velocity

    def finish(self) -> JsbsimFlight:
        self.close()
        return _flight_arrays(self.flown, self.setup)

    def close(self):
        for a in self._aircraft.values():
            a.close()
