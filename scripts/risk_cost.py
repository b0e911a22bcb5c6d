"""What a risk study costs: CPU seconds per encounter of each arm and of a whole study on this
machine, encounters per core-hour, and the core-hours of a study of a million encounters.

    python scripts/risk_cost.py daa-risk --runs 8 --seed 1
    python scripts/risk_cost.py --quick            # 2 runs of a short daa-head-on (the test's)

Each arm is flown as a risk study flies it (``cosim.run.batch.run_batch_to_dir`` with the arm,
the scenario's chunk plan, one worker: in this process), timed by this process's CPU time, not
by the wall clock (on a shared machine the wall clock counts the others' work too; a core-hour
is an hour of one core); then risk.json's summary of the arms (``risk_summary.summarise``, its
bootstrap) the same way. A whole study is the four arms and the summary; a cluster adds the
transfer of each chunk's task and parts (small: a chunk's tables) and the idle ends of blocks.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

QUICK = ("daa-head-on", ["duration_s=8", "geometry.t_cpa_s=7"], 2)
MILLION = 1_000_000


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="daa-risk",
                    help="a built-in scenario or a TOML file (default daa-risk)")
    ap.add_argument("--runs", type=int, default=8, help="encounters to fly (default 8)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--quick", action="store_true", help="2 runs of daa-head-on cut to 8 s")
    args = ap.parse_args(argv)
    from cosim.run import batch, engine, risk_study, risk_summary
    from cosim.scenario import resolve

    name, sets, runs = (QUICK if args.quick else (args.scenario, args.set, args.runs))
    sc = resolve(name, sets)
    k = len(engine.sample_times(sc))
    print(f"scenario {sc['name']} ({sc['truth']} truth, {sc['duration_s']:g} s at "
          f"{sc['sensor']['rate_hz']:g} Hz: {k} frames), {runs} encounters, seed {args.seed}, "
          f"chunks of {batch.chunk_size(sc, runs)} runs, CPU time of this process")
    cost = {}
    with tempfile.TemporaryDirectory() as tmp:
        cols = {}
        for arm in risk_study.ARMS:
            t0 = time.process_time()
            batch.run_batch_to_dir(sc, runs, args.seed, Path(tmp) / arm, workers=1, arm=arm)
            cost[arm] = (time.process_time() - t0) / runs
            cols[arm] = risk_summary.read_arm(Path(tmp) / arm)
            failed = len(cols[arm]["failed"])
            print(f"arm {arm}: {cost[arm]:.3f} CPU s per encounter ({3600 / cost[arm]:.0f} "
                  "encounters per core-hour)" + (f"; {failed} runs failed" if failed else ""))
        t0 = time.process_time()
        risk_summary.summarise(sc, args.seed, {"kind": "fixed"}, cols, runs, runs)
        summary = time.process_time() - t0
    study = sum(cost.values()) + summary / runs
    print(f"summary (risk.json, {runs} encounters): {summary:.3f} CPU s")
    print(f"full study ({len(risk_study.ARMS)} arms and the summary): {study:.3f} CPU s per "
          f"encounter ({3600 / study:.0f} encounters per core-hour)")
    print(f"10^6 encounters: {MILLION * study / 3600:.0f} core-hours (a fixed study on the "
          "scenario's proposal; the summary of 10^6 encounters adds minutes, not hours)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
