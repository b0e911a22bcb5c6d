"""The autopilot's standard checks: steady turns, straight and level, S-turns to heading
targets beside timed ones. ``tests/cosim/truth/test_aircraft.py`` asserts on the figures and
``scripts/autopilot_check.py`` prints them."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .aircraft import RATE_HZ, Aircraft, AircraftState, Geodetic
from .guidance import HeadingLegs, wrap_pi

# Where the checks fly: Linkoping, the seed thesis's home, at the study's 1500 m
CHECK_ORIGIN = Geodetic(math.radians(58.41), math.radians(15.62), 1500.0)
# The study's conditions: the UAV at 50 m/s turning 4 deg/s, the intruder at 100 m/s, 10 deg/s
CHECK_CONDITIONS = {
    "c172x": (50.0, math.radians(4.0)),
    "t6texan2": (100.0, math.radians(10.0)),
}


@dataclass(frozen=True)
class Flight:
    """Samples of a flight, one per frame, as arrays named after :class:`AircraftState`."""

    samples: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.samples[name]

    def window(self, t0_s: float, t1_s: float) -> np.ndarray:
        t = self.samples["t_s"]
        return (t >= t0_s) & (t < t1_s)


def fly(aircraft: Aircraft, duration_s: float, command: Callable[[AircraftState], float]):
    """Fly ``duration_s``, setting the turn rate to ``command(state)`` every frame."""
    rows = []
    state = aircraft.state()
    for _ in range(round(duration_s * RATE_HZ)):
        aircraft.set_turn_rate(command(state))
        aircraft.step()
        state = aircraft.state()
        rows.append(state)
    return Flight({k: np.array([getattr(r, k) for r in rows]) for k in rows[0].as_dict()})


@dataclass(frozen=True)
class TurnFigures:
    """A steady turn after a step command, measured over a window after the roll-in."""

    model: str
    rate_cmd_rad_s: float
    rate_achieved_rad_s: float  # slope of the unwrapped track over the window
    max_abs_sideslip_rad: float  # over the window
    max_abs_sideslip_roll_in_rad: float  # over the whole turn, roll-in included
    max_altitude_error_m: float  # over the window, from the altitude hold
    max_airspeed_error_mps: float  # over the window, from the airspeed hold
    steady_bank_rad: float  # mean bank over the window
    roll_in_s: float  # from the step to 90 % of the steady bank

    @property
    def rate_ratio(self) -> float:
        return self.rate_achieved_rad_s / self.rate_cmd_rad_s


def measure_turn(
    model: str,
    rate_rad_s: float | None = None,
    *,
    airspeed_mps: float | None = None,
    straight_s: float = 3.0,
    turn_s: float = 20.0,
    window_s: tuple[float, float] = (5.0, 20.0),
) -> TurnFigures:
    """Fly straight, step the turn-rate command to ``rate_rad_s``, hold it; measure."""
    default_speed, default_rate = CHECK_CONDITIONS[model]
    speed = default_speed if airspeed_mps is None else airspeed_mps
    rate = default_rate if rate_rad_s is None else rate_rad_s
    with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
        altitude_hold, airspeed_hold = ac.altitude_hold_m, ac.airspeed_hold_mps
        t_step = ac.time_s + straight_s
        flight = fly(ac, straight_s + turn_s, lambda s: rate if s.t_s >= t_step else 0.0)
    t = flight["t_s"]
    w = flight.window(t_step + window_s[0], t_step + window_s[1])
    turning = t >= t_step
    track = np.unwrap(flight["track_rad"])
    steady_bank = float(np.mean(flight["roll_rad"][w]))
    reached = turning & (flight["roll_rad"] * math.copysign(1.0, steady_bank) >= 0.9 * abs(
        steady_bank
    ))
    return TurnFigures(
        model=model,
        rate_cmd_rad_s=rate,
        rate_achieved_rad_s=float(np.polyfit(t[w], track[w], 1)[0]),
        max_abs_sideslip_rad=float(np.max(np.abs(flight["sideslip_rad"][w]))),
        max_abs_sideslip_roll_in_rad=float(np.max(np.abs(flight["sideslip_rad"][turning]))),
        max_altitude_error_m=float(np.max(np.abs(flight["altitude_m"][w] - altitude_hold))),
        max_airspeed_error_mps=float(np.max(np.abs(flight["airspeed_mps"][w] - airspeed_hold))),
        steady_bank_rad=steady_bank,
        roll_in_s=float(t[np.argmax(reached)] - t_step) if reached.any() else math.inf,
    )


@dataclass(frozen=True)
class LevelFigures:
    """Straight and level flight under the autopilot."""

    model: str
    duration_s: float
    max_altitude_error_m: float
    max_airspeed_error_mps: float
    max_abs_bank_rad: float
    track_change_rad: float


def measure_straight_and_level(model: str, duration_s: float = 30.0) -> LevelFigures:
    speed, _ = CHECK_CONDITIONS[model]
    with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
        altitude_hold, airspeed_hold = ac.altitude_hold_m, ac.airspeed_hold_mps
        track0 = ac.state().track_rad
        flight = fly(ac, duration_s, lambda s: 0.0)
    return LevelFigures(
        model=model,
        duration_s=duration_s,
        max_altitude_error_m=float(np.max(np.abs(flight["altitude_m"] - altitude_hold))),
        max_airspeed_error_mps=float(np.max(np.abs(flight["airspeed_mps"] - airspeed_hold))),
        max_abs_bank_rad=float(np.max(np.abs(flight["roll_rad"]))),
        track_change_rad=wrap_pi(float(flight["track_rad"][-1]) - track0),
    )


@dataclass(frozen=True)
class STurnFigures:
    """An S-turn flown to heading targets, beside the same S-turn flown on a timer."""

    model: str
    rate_rad_s: float
    duration_s: float
    peak_offset_rad: float  # largest track change, signed (the kinematic one: rate * D / 2)
    final_heading_error_rad: float  # track change ``settle_s`` after the kinematic end
    timed_final_heading_error_rad: float  # the same, flying the timed rate schedule


def measure_s_turn(
    model: str,
    rate_rad_s: float | None = None,
    duration_s: float = 4.0,
    *,
    start_s: float = 2.0,
    settle_s: float = 6.0,
) -> STurnFigures:
    """Fly an S-turn (first turn to the side of ``rate_rad_s``'s sign) to heading targets and
    on a timer; measure each one's heading ``settle_s`` after the kinematic S-turn would end."""
    speed, default_rate = CHECK_CONDITIONS[model]
    rate = default_rate if rate_rad_s is None else rate_rad_s
    total_s = start_s + duration_s + settle_s

    def track_change(command):
        with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
            t0 = ac.time_s
            flight = fly(ac, total_s, lambda s: command(s.t_s - t0, s))
        change = np.unwrap(flight["track_rad"]) - flight["track_rad"][0]
        return change

    legs = HeadingLegs.s_turn(start_s, duration_s, rate)
    targeted = track_change(lambda t, s: legs.turn_rate(t, s.track_rad))

    def timed(t, _state):
        if start_s <= t < start_s + duration_s / 2:
            return rate
        if start_s + duration_s / 2 <= t < start_s + duration_s:
            return -rate
        return 0.0

    on_timer = track_change(timed)
    peak = targeted[np.argmax(np.abs(targeted))]
    return STurnFigures(
        model=model,
        rate_rad_s=rate,
        duration_s=duration_s,
        peak_offset_rad=float(peak),
        final_heading_error_rad=float(targeted[-1]),
        timed_final_heading_error_rad=float(on_timer[-1]),
    )
