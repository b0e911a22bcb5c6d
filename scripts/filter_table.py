"""The filter table: on one scenario's runs, the relative range error's RMSE at 2, 5, 8, 10, 12,
15, 20 s, the time-mean ANEES and the diverged tracks of our tracker, the particle reference,
the posterior bound with the prior and every other start tried, all on the same runs
(``cosim.run.filter_table``). Prints the table in Markdown; ``--out DIR`` also writes
DIR/filter_table.json and DIR/filter_table.md.

    python scripts/filter_table.py thesis-A --runs 200 --seed 1 --out out/table \\
        --set 'sample={"geometry.range_m" = {dist = "uniform", low = 1000, high = 4600}, \\
                       "geometry.alpha_deg" = {dist = "uniform", low = -180, high = 180}}'
    python scripts/filter_table.py daa-random --runs 200 --seed 1 --rows ours pf \\
        --times 5 10 15 20
    python scripts/filter_table.py thesis-A --quick        # 3 runs, 4 rows, 200 particles

Rows (``--rows``, in this order by default): ours (the scenario's tracker), pf (the reference,
``--particles``, default 1000), bound, 16x1, 8x1, 8x8, 24x8, 16x8x2, imm, oracle (the
truth start: an oracle, not a filter). Exit status 0 done, 1 every run failed, 2 bad input
(one line, nothing run or written), 130 / 143 stopped by SIGINT / SIGTERM (every worker
stopped, nothing written).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.run import batch  # noqa: E402
from cosim.run.filter_table import (  # noqa: E402
    DEFAULT_PARTICLES,
    QUICK_PARTICLES,
    QUICK_ROWS,
    QUICK_RUNS,
    ROWS,
    filter_table,
    markdown,
    row_scenarios,
)
from cosim.run.particle import REPORT_TIMES_S  # noqa: E402
from cosim.scenario import ScenarioError  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--runs", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--quick", action="store_true",
                    help=f"{QUICK_RUNS} runs of seed 1, rows {' '.join(QUICK_ROWS)}, "
                         f"{QUICK_PARTICLES} particles (unless given)")
    ap.add_argument("--rows", nargs="+", metavar="ROW", help=f"from {', '.join(ROWS)}")
    ap.add_argument("--particles", type=int)
    ap.add_argument("--times", type=float, nargs="+", default=list(REPORT_TIMES_S))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", metavar="DIR", help="also write filter_table.json and .md here")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs = QUICK_RUNS if args.runs is None else args.runs
        args.seed = 1 if args.seed is None else args.seed
        args.rows = list(QUICK_ROWS) if args.rows is None else args.rows
        args.particles = QUICK_PARTICLES if args.particles is None else args.particles
    args.particles = DEFAULT_PARTICLES if args.particles is None else args.particles
    try:
        if args.runs is None or args.seed is None:
            raise ValueError("--runs and --seed are needed (or --quick)")
        if args.runs < 1 or args.particles < 2:
            raise ValueError("--runs must be >= 1 and --particles >= 2")
        if args.workers is not None and args.workers < 1:
            raise ValueError("--workers must be >= 1")
        if any(not 0 <= x <= 3600 for x in args.times):
            raise ValueError("--times: seconds in [0, 3600]")
        rows = list(ROWS) if args.rows is None else args.rows
        if len(set(rows)) != len(rows):
            raise ValueError("--rows: each row once")
        row_scenarios(args.scenario, args.set, rows)  # every row's scenario checks
        if args.out:
            out = Path(args.out).resolve()
            parent = out if out.exists() else out.parent
            if (out.exists() and not out.is_dir()) or not parent.is_dir() \
                    or not os.access(parent, os.W_OK):
                raise ValueError(f"--out {args.out}: not a writable folder (or a new one in a "
                                 "writable folder)")
    except (ScenarioError, ValueError) as exc:
        print(f"filter_table: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter()
    try:
        doc = filter_table(args.scenario, args.set, args.runs, args.seed, rows,
                           args.particles, args.workers, tuple(args.times))
    except batch.Interrupted as exc:
        print(f"filter_table: stopped by {signal.Signals(exc.signum).name}; nothing written",
              file=sys.stderr)
        return 128 + exc.signum
    wall = time.perf_counter() - wall
    if not doc["runs_ok"]:
        print(f"filter_table: every run failed: {doc['failed']}", file=sys.stderr)
        return 1
    table = markdown(doc)
    if args.out:  # written before printing: a closed pipe does not lose them
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "filter_table.json").write_text(json.dumps(doc, indent=1) + "\n")
        (out / "filter_table.md").write_text(table)
    ref = doc["reference_cpu_seconds_per_run"]
    print(f"{args.scenario}: {doc['runs_ok']} of {args.runs} runs (seed {args.seed}); "
          + (f"reference {doc['n_particles']} particles, {ref:.2f} CPU s a run; "
             if ref is not None else "") + f"{wall:.0f} s wall")
    print(table, end="")
    if doc["failed"]:
        print(f"failed runs: {doc['failed']}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # output into a closed pipe (| head -1): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(0)
