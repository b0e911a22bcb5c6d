"""The intruder of a ``geometry.kind = "uncor"`` run as JSBSim flies it (docs/traffic.md, "The
flight"): the run's encounter drawn from its "traffic" stream as ``cosim encounters`` draws
it (``cosim.run.encounters.run_encounter``: the same encounter for the same seed and run),
the airframe of ``AIRCRAFT_TYPES`` with a measured envelope that clips its track in the
fewest seconds of the run, the track clipped to that airframe (``cosim.truth.histories``),
and the run's facts of it: the airframe and the clipped seconds (any command, and by
command), with their share of the run's seconds."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

from ..traffic import pairing
from ..truth import histories
from ..truth.aircraft import AIRCRAFT_TYPES
from ..truth.maneuvers import plan_turn_rates


@dataclass
class FlownIntruder:
    encounter: pairing.Encounter
    clipped: histories.Clipped  # the airframe and the track it flies
    facts: dict  # run_facts: intruder_airframe, intruder_clipped_s, ...


def airframes():
    """The airframes a history can fly: those with a measured envelope."""
    return [m for m, t in AIRCRAFT_TYPES.items() if t.envelope is not None]


def flown_intruder(scenario, rng) -> tuple[dict, FlownIntruder]:
    """The run's encounter from its "traffic" stream ``rng`` (``scenario``: the run's, its
    [sample] keys drawn), and the run's scenario with ``target.aircraft`` the chosen
    airframe."""
    config = pairing.TrafficConfig.of(scenario)
    enc = pairing.sample_encounter(config, rng, plan_turn_rates(scenario, config.duration_s))
    end_s = scenario["duration_s"]
    clipped = histories.choose(enc.intruder, airframes(), int(config.t_cpa_s), end_s)
    any_s, speed_s, climb_s, turn_s = clipped.count(0, end_s)
    seconds = max(1, int(math.ceil(end_s - 1e-9)))
    facts = {"intruder_airframe": clipped.airframe, "intruder_clipped_s": any_s,
             "intruder_clipped_share": any_s / seconds, "intruder_clipped_speed_s": speed_s,
             "intruder_clipped_climb_s": climb_s, "intruder_clipped_turn_s": turn_s}
    sc = dict(scenario)
    sc["target"] = copy.deepcopy(scenario["target"])
    sc["target"]["aircraft"] = clipped.airframe
    return sc, FlownIntruder(enc, clipped, facts)


@dataclass
class FlownErrors:
    """One run's flown intruder against its (clipped) history, second by second over the
    flight: per second k, the reference's commands held over [k, k + 1) and airspeed at k,
    and JSBSim's means over that second (the turn rate of its heading through the air, the
    vertical rate) and airspeed at k; ``clipped`` the seconds whose commands were clipped."""

    turn_rate_rad_s: tuple  # (reference (T,), flown (T,))
    vertical_rate_mps: tuple
    airspeed_mps: tuple  # flown: JSBSim's true airspeed, through the (gusting) air
    clipped: object  # (T,) bool
    mean_air_speed_mps: object = None  # (T,) flown: through the mean air mass (ground less
    # the steady wind)


def flown_errors(enc, clipped: histories.Clipped, wind_ned_mps) -> FlownErrors:
    """``enc`` an ``engine.Encounter`` of a flown history (samples at whole seconds among its
    times). The history is the motion through the air mass, which the wind carries: the
    heading flown is that of the ground velocity less the steady wind; the airspeed JSBSim's
    (through the gusting air, which the autopilot holds); the altitude JSBSim's above sea
    level (the origin's tangent plane falls away from the level the autopilot holds: 31 m
    20 km out)."""
    import numpy as np

    t = np.asarray(enc.t)
    T = int(np.floor(t[-1] + 1e-9))
    rows = np.searchsorted(t, np.arange(T + 1) - 1e-9)
    air = enc.target_velocity[rows] - np.asarray(wind_ned_mps, float)
    heading = np.unwrap(np.arctan2(air[:, 1], air[:, 0]))
    altitude = enc.columns["target_altitude_m"][rows]  # JSBSim's h-sl, which it holds
    speed = enc.columns["target_airspeed_mps"][rows]
    tr = clipped.track
    return FlownErrors((tr.turn_rate_rad_s[:T], np.diff(heading)),
                       (tr.vertical_rate_mps[:T], np.diff(altitude)),
                       (tr.airspeed_mps[:T], speed[:T]), clipped.seconds[:T],
                       np.linalg.norm(air, axis=1)[:T])
