"""The encounter model's histories as JSBSim flies them (docs/traffic.md, "The flight").

    python scripts/traffic_flown.py --runs 50 --seed 1

Flies the intruders of --runs encounters of --scenario (default daa-uncor, in its world:
wind and turbulence drawn as the scenario draws them; --set KEY=VALUE as cosim's) as a batch
with --seed flies them, and prints, over the seconds whose commands were not clipped, the RMS
error of JSBSim's flown turn rate (of its heading through the mean air mass, mean over each
second), vertical rate (mean over each second) and airspeed (JSBSim's true airspeed, through
the gusting air, at each second; the speed through the mean air mass besides) against the
history's,
with the goals; the share of clipped seconds, by command; and the airframes chosen.
--quick: 2 encounters of 40 s (the test suite's).
"""

from __future__ import annotations

import argparse
import math
from collections import Counter

import numpy as np

from cosim.run import engine
from cosim.run.chunks import run_seed
from cosim.run.intruder_history import flown_errors
from cosim.scenario import resolve
from cosim.scenario.sampling import draw
from cosim.truth import environment

KT = 1852.0 / 3600.0
FPM = 0.3048 / 60.0
GOALS = {"turn rate": (0.5, "deg/s", math.degrees(1.0)), "vertical rate": (150.0, "ft/min",
                                                                            1.0 / FPM),
         "airspeed": (2.0, "kt", 1.0 / KT)}


def fly_run(sc, seed, run):
    """One run's flown intruder: its ``FlownErrors`` and facts."""
    enc = engine.simulate(sc, run_seed(seed, run))
    rngs = engine.run_streams(run_seed(seed, run))  # the run's own draws, again
    scenario, _ = draw(sc, sc["sample"], rngs["sampling"])
    _, flown = engine.intruder_history(scenario, rngs)
    e = flown_errors(enc, flown.clipped, environment.wind_ned(enc.scenario["environment"]))
    return e, flown.facts, flown.encounter.intruder


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="daa-uncor")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="2 encounters of 40 s")
    args = ap.parse_args(argv)
    sets = list(args.set)
    if args.quick:
        args.runs = 2
        sets = ["duration_s=40", *sets]
    sc = resolve(args.scenario, sets)
    errors, airframes, failed = {k: [] for k in GOALS}, Counter(), []
    clipped, mean_air, to_sampled = Counter(), [], []
    seconds = 0
    for i in range(args.runs):
        try:
            e, facts, sampled = fly_run(sc, args.seed, i)
        except Exception as exc:  # noqa: BLE001 - a run that does not fly is counted
            failed.append((i, str(exc).splitlines()[0]))
            continue
        airframes[facts["intruder_airframe"]] += 1
        keep = ~np.asarray(e.clipped, bool)
        for name, (ref, flown) in zip(GOALS, (e.turn_rate_rad_s, e.vertical_rate_mps,
                                              e.airspeed_mps), strict=True):
            errors[name].append((np.asarray(flown) - np.asarray(ref))[keep])
        # outside the clipped seconds the rates are the sampled ones; the airspeed is not
        # where an earlier acceleration was clipped
        to_sampled.append((np.asarray(e.airspeed_mps[1]) - sampled.airspeed_mps[:len(keep)])
                          [keep])
        mean_air.append((np.asarray(e.mean_air_speed_mps) - np.asarray(e.airspeed_mps[0]))[keep])
        seconds += len(keep)
        clipped.update({k: facts[f"intruder_clipped_{k}"] for k in ("s", "speed_s", "climb_s",
                                                                    "turn_s")})
    flown_runs = args.runs - len(failed)
    print(f"{sc['name']}: {flown_runs} of {args.runs} encounters flown (seed {args.seed}, "
          f"{sc['duration_s']:g} s each, {seconds} seconds); airframes: "
          + ", ".join(f"{k} {v}" for k, v in sorted(airframes.items())))
    for i, why in failed:
        print(f"  run {i} not flown: {why}")
    print(f"  clipped seconds: {clipped['s']} ({clipped['s'] / max(seconds, 1):.4f} of them); "
          f"by command: speed {clipped['speed_s']}, vertical rate {clipped['climb_s']}, turn "
          f"rate {clipped['turn_s']}")
    print("  flown against the history, outside the clipped seconds:")
    print("  quantity          RMS error    goal     seconds   meets")
    for name, (goal, unit, scale) in GOALS.items():
        x = np.concatenate(errors[name]) if errors[name] else np.array([np.nan])
        rms = float(np.sqrt(np.mean(x ** 2))) * scale
        print(f"  {name:15s}  {rms:8.3f}  <= {goal:g} {unit:7s} {x.size:6d}   "
              f"{'yes' if rms <= goal else 'NO'}")
    x = np.concatenate(to_sampled) if to_sampled else np.array([np.nan])
    print(f"  (the airspeed against the sampled history's, not the clipped one's: RMS error "
          f"{float(np.sqrt(np.mean(x ** 2))) / KT:.3f} kt)")
    x = np.concatenate(mean_air) if mean_air else np.array([np.nan])
    print(f"  (the speed through the mean air mass, ground less wind: RMS error "
          f"{float(np.sqrt(np.mean(x ** 2))) / KT:.3f} kt)")
    return 0 if flown_runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
