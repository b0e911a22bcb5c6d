"""How many encounters a risk study to a target half-width takes with the scenario's own
proposal and with the adaptive one, and the ratios each gives with their 95 % CIs.

    python scripts/risk_proposals.py daa-risk --target-halfwidth 0.05 --max-runs 10000 --seed 1
    python scripts/risk_proposals.py --target-halfwidth 0.05 --seed 1     # the kinematic analog
    python scripts/risk_proposals.py --quick                              # the test's

Each proposal flies its own study (``cosim risk SCENARIO --target-halfwidth H --max-runs N
--seed S --proposal scenario|adaptive``) into a folder of --work (kept, so a killed comparison
resumes: each study is resumed where it stopped). Without a scenario the comparison runs on
the kinematic analog of daa-risk (``ANALOG``): thesis-C's straight flights with daa-risk's
importance-sampled miss distances, any relative heading, its intruder speeds and relative-speed
weights, 30 s encounters at 5 Hz with the CPA at 28 s, tracks started from the truth at the
first bearing (so an intruder outside the camera's +-110 deg is never tracked, as on
daa-risk): a closed loop that costs about a twentieth of daa-risk's.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ANALOG_BASE = "thesis-C"
ANALOG = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=28", "duration_s=30", "uav.maneuvers=[]",
          "tracker.initial_guess=\"truth\"", "daa.avoid=\"turn\"", "daa.samples=8",
          "sensor.rate_hz=5", "uav.process_noise_mps2=0", "target.process_noise_mps2=0",
          "weight.relative_speed=true",
          'sample={"geometry.hmd_m" = {dist = "piecewise-uniform", edges = [-5556.0, -457.2, '
          '-152.4, 152.4, 457.2, 5556.0], weights = [0.2, 0.15, 0.3, 0.15, 0.2], nominal = '
          '{dist = "uniform", low = -5556.0, high = 5556.0}}, "geometry.vmd_m" = {dist = '
          '"piecewise-uniform", edges = [-457.2, -152.4, -30.48, 30.48, 152.4, 457.2], weights '
          '= [0.1, 0.2, 0.4, 0.2, 0.1], nominal = {dist = "uniform", low = -457.2, high = '
          '457.2}}, "geometry.relative_heading_deg" = {dist = "uniform", low = -180.0, high = '
          '180.0}, "geometry.target_speed_mps" = {dist = "uniform", low = 60.0, high = 120.0}}']
QUICK = {"target_halfwidth": 0.3, "max_runs": 20, "block_runs": 10}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=None,
                    help="a built-in scenario or a TOML file (default: the kinematic analog)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--target-halfwidth", type=float, default=0.05)
    ap.add_argument("--max-runs", type=int, default=10000)
    ap.add_argument("--block-runs", type=int, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--work", default=None, help="folder of the two studies (default: a "
                    "temporary one)")
    ap.add_argument("--quick", action="store_true", help="the analog to a half-width of 0.3 "
                    "within 20 runs, blocks of 10 (the test's)")
    args = ap.parse_args(argv)
    from cosim.run import risk_study
    from cosim.scenario import resolve

    if args.quick:
        args.target_halfwidth, args.max_runs = QUICK["target_halfwidth"], QUICK["max_runs"]
        args.block_runs = QUICK["block_runs"]
    if args.scenario is None:
        sc = resolve(ANALOG_BASE, [*ANALOG, *args.set])
        sc["name"] = "daa-risk-analog"
    else:
        sc = resolve(args.scenario, args.set)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="risk-proposals-"))
    print(f"{sc['name']}: to a half-width of {args.target_halfwidth:g} within {args.max_runs} "
          f"encounters, seed {args.seed}; studies in {work}", flush=True)
    flown = {}
    for proposal in risk_study.PROPOSALS:
        study = risk_study.Study(sc, args.seed, target_halfwidth=args.target_halfwidth,
                                 max_runs=args.max_runs, proposal=proposal,
                                 block_runs=args.block_runs or risk_study.BLOCK_RUNS)
        out = work / proposal
        t0 = time.perf_counter()
        doc = risk_study.run_study(study, out, args.workers, resume=(out / "study.json").exists(),
                                   report=lambda text: print(f"  {text}", flush=True))
        wall = time.perf_counter() - t0
        s = doc["study"]
        flown[proposal] = s["flown"]
        cells = "; ".join(f"{arm} {_cell(doc['risk_ratio'][arm])}"
                          for arm in risk_study.MITIGATED)
        print(f"proposal {proposal}: {s['flown']} encounters ({s['stopped']['text']}); risk "
              f"ratio {cells}; LoWC ratio tracker {_cell(doc['lowc_ratio']['tracker'])}; "
              f"{wall:.0f} s", flush=True)
    print(f"adaptive / scenario encounters: {flown['adaptive']} / {flown['scenario']} = "
          f"{flown['adaptive'] / flown['scenario']:.3f}")
    return 0


def _cell(block):
    if not block or block["value"] is None:
        return "n/a"
    lo, hi = block["ci95"]
    fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    return f"{block['value']:.3f} [{fmt(lo)}, {fmt(hi)}]"


if __name__ == "__main__":
    sys.exit(main())
