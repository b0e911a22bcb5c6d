"""JSBSim truth: both aircraft flown by JSBSim under our autopilot, in lockstep at 120 Hz.

The UAV starts at the scenario origin's north-east point at ``geometry.altitude_m`` and the
target where the kinematic geometry puts it (relative to the UAV's velocity heading); each is
trimmed at its initial condition (the target on its flight path, climbing or descending with
``beta``), then both fly their maneuver schedules: S-turns, SS-turns and single turns as heading
targets (a finite roll rate makes a timed S-turn end off its heading, see
``cosim.aircraft.HeadingLegs``), rate tables as timed turn-rate commands. A climbing or
descending target holds a ramped altitude with the climb rate fed forward.

The air mass is JSBSim's (:mod:`cosim.truth.environment`): a steady wind the aircraft are
trimmed in, and MIL-F-8785C turbulence seeded per run and aircraft. A calm flight does not depend
on the run's seed (JSBSim is deterministic and has no noise then), so each process flies a calm
scenario once and reuses it for every run of it (``fly`` is cached on everything that shapes
the flight); a turbulent flight is the run's own and is flown for it, uncached, after a warm-up
that makes its turbulence stationary at t = 0. The camera noise, the initial errors and the
navigation errors are drawn per run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from . import environment
from .aircraft import RATE_HZ, Aircraft, Geodetic
from .guidance import HeadingLegs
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
    """Turn-rate commands of one aircraft from its validated maneuver segments."""

    def __init__(self, segments):
        self.items = []
        for seg in sorted(segments, key=lambda s: s.get("start_s", s.get("times_s", [0])[0])):
            kind = seg["kind"]
            if kind == "cv":
                continue
            if kind == "rate-table":
                self.items.append((seg["times_s"][0], "table", seg))
                continue
            sign = 1.0 if seg["direction"] == "right" else -1.0
            rate = sign * math.radians(seg["rate_dps"])
            make = {"s-turn": HeadingLegs.s_turn, "ss-turn": HeadingLegs.ss_turn,
                    "ct": HeadingLegs.turn}[kind]
            self.items.append((seg["start_s"], "legs", make(seg["start_s"], seg["duration_s"],
                                                            rate)))

    def turn_rate(self, t, track_rad):
        active = None
        for start, kind, item in self.items:
            if start <= t + 1e-9:
                active = (kind, item)
        if active is None:
            return 0.0
        kind, item = active
        if kind == "legs":
            return item.turn_rate(t, track_rad)
        times, rates = item["times_s"], item["rates_dps"]
        i = int(np.searchsorted(times, t, side="right")) - 1
        return math.radians(rates[i]) if 0 <= i < len(rates) else 0.0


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
    full_rate: dict  # "t", "uav_*", "target_*" arrays at 120 Hz


def _truth_key(scenario, turbulence_seeds=None):
    """Everything that shapes the flight: the grid, the geometry (start keys derived for
    ``kind = "cpa"``), both aircraft and their maneuvers, the air mass and, when turbulent, the
    run's turbulence seeds."""
    keep = {k: scenario[k] for k in ("duration_s", "geometry", "uav", "target", "environment")}
    keep["rate_hz"] = scenario["sensor"]["rate_hz"]
    for side in ("uav", "target"):  # noise and navigation errors do not change the flight
        keep[side] = {k: v for k, v in keep[side].items() if not k.startswith("nav_")}
    if environment.turbulent(scenario["environment"]):
        if turbulence_seeds is None:
            raise ValueError("a turbulent flight needs the run's turbulence seeds")
        keep["turbulence_seeds"] = list(turbulence_seeds)
    return json.dumps(keep, sort_keys=True)


def fly(scenario, turbulence_seeds=None) -> JsbsimFlight:
    """Both aircraft's flight; ``turbulence_seeds`` (one per aircraft, from
    ``environment.turbulence_seeds``) is needed when the scenario is turbulent. Calm flights are
    cached per process; turbulent ones are the run's own and are not."""
    key = _truth_key(scenario, turbulence_seeds)
    if environment.turbulent(scenario["environment"]):
        return _fly(key)
    return _fly_cached(key)


@lru_cache(maxsize=8)
def _fly_cached(key) -> JsbsimFlight:
    return _fly(key)


def _fly(key) -> JsbsimFlight:
    sc = json.loads(key)
    g = sc["geometry"]
    env = sc["environment"]
    wind = environment.wind_ned(env)
    warmup = environment.warmup_s(env)
    first_frame = -int(round(warmup * RATE_HZ))
    every = steps_per_sample(sc["rate_hz"])
    n_samples = int(np.floor(sc["duration_s"] * sc["rate_hz"] + 1e-9)) + 1
    origin = Geodetic(math.radians(g["origin_lat_deg"]), math.radians(g["origin_lon_deg"]), 0.0)
    heading = math.radians(g["uav_heading_deg"])
    rel_p0, v_tgt0 = target_start(g["range_m"], math.radians(g["az0_deg"]),
                                  math.radians(g["el0_deg"]), math.radians(g["alpha_deg"]),
                                  math.radians(g["beta_deg"]), g["target_speed_mps"], heading)
    uav_start = np.array([0.0, 0.0, -g["altitude_m"]])
    tgt_speed = float(np.linalg.norm(v_tgt0))
    tgt_gamma = math.atan2(-v_tgt0[2], math.hypot(v_tgt0[0], v_tgt0[1]))
    # A warm-up starts each aircraft back along its ground velocity, to be at its start at 0
    v_uav0 = g["uav_speed_mps"] * np.array([math.cos(heading), math.sin(heading), 0.0])
    aircraft = {
        "uav": Aircraft(sc["uav"]["aircraft"], origin=origin, airspeed_mps=g["uav_speed_mps"],
                        heading_rad=heading, start_ned_m=uav_start - (v_uav0 + wind) * warmup,
                        wind_ned_mps=wind),
        "target": Aircraft(sc["target"]["aircraft"], origin=origin, airspeed_mps=tgt_speed,
                           heading_rad=math.atan2(v_tgt0[1], v_tgt0[0]),
                           start_ned_m=uav_start + rel_p0 - (v_tgt0 + wind) * warmup,
                           flight_path_rad=tgt_gamma, wind_ned_mps=wind),
    }
    seeds = sc.get("turbulence_seeds", (None, None))
    for a, seed in zip(aircraft.values(), seeds, strict=True):
        environment.set_turbulence(a, env, seed)
    commanders = {side: ManeuverCommander(sc[side]["maneuvers"]) for side in aircraft}
    climb = {"uav": 0.0, "target": -float(v_tgt0[2])}
    h0 = {side: a.state().altitude_m for side, a in aircraft.items()}
    full = {side: [] for side in aircraft}
    rotations = {side: [] for side in aircraft}
    n_frames = (n_samples - 1) * every
    try:
        for frame in range(first_frame, n_frames + 1):
            t = frame / RATE_HZ
            for side, a in aircraft.items():
                s = a.state()
                if frame >= 0:
                    full[side].append(s)
                    if frame % every == 0:
                        rotations[side].append(a.body_to_ned())
                if frame == n_frames:
                    continue
                a.set_turn_rate(commanders[side].turn_rate(t, s.track_rad))
                if climb[side]:
                    a.set_climb(h0[side] + climb[side] * (t + warmup + 1.0 / RATE_HZ),
                                climb[side])
            if frame < n_frames:
                for a in aircraft.values():
                    a.step()
    finally:
        for a in aircraft.values():
            a.close()
    out = {}
    full_rate = {"t": np.arange(n_frames + 1) / RATE_HZ}
    columns = {}
    for side in aircraft:
        rows = full[side]
        names = rows[0].as_dict().keys()
        arrays = {k: np.array([getattr(r, k) for r in rows]) for k in names}
        arrays["t_s"] = arrays["t_s"] - warmup  # JSBSim's clock started with the warm-up
        for k, v in arrays.items():
            full_rate[f"{side}_{k}"] = v
        sel = slice(0, None, every)
        out[f"{side}_position"] = np.column_stack(
            [arrays["north_m"][sel], arrays["east_m"][sel], arrays["down_m"][sel]])
        out[f"{side}_velocity"] = np.column_stack(
            [arrays["v_north_mps"][sel], arrays["v_east_mps"][sel], arrays["v_down_mps"][sel]])
        # Body attitude in the origin's NED frame (JSBSim's own Euler angles are relative to
        # the local level where the aircraft is, 0.5 mrad off 3 km away).
        out[f"{side}_attitude"] = Rotation.from_matrix(np.array(rotations[side])).as_euler(
            "ZYX")[:, ::-1]
        for k in SAMPLE_FIELDS:
            columns[f"{side}_{k}"] = arrays[k][sel]
    t = np.arange(n_samples) / sc["rate_hz"]
    return JsbsimFlight(t, out["uav_position"], out["uav_velocity"], out["uav_attitude"],
                        out["target_position"], out["target_velocity"], out["target_attitude"],
                        columns, full_rate)
