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
    from .encounters import plan_turn_rates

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
