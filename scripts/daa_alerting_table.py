"""Alerting of a finished batch at other alert settings, from its stored per-step p_lowc and
truth (no re-run): missed and false alerts and the median lead per threshold and confirmation.

    python scripts/daa_alerting_table.py BATCH_DIR [--thresholds 0.3,0.5,0.7,0.9] [--confirm 1,3,5]

Prints a Markdown table; the batch's own setting is the one in its metrics.json.

    python scripts/daa_alerting_table.py --tune DIR [DIR ...] --report DIR [DIR ...]
        [--thresholds ...] [--confirm ...] [--max-missed-pct 2]

chooses the operating point on the --tune batches alone (tracker.daa.choose_operating_point:
the fewest false alerts with at most --max-missed-pct of the losses missed) and prints it with
its figures on every batch, the --report ones never seen by the choice.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim.io.outputs import read_steps  # noqa: E402
from tracker import daa  # noqa: E402


def per_run(batch_dir):
    """(t (K,), p_lowc (N, K), lowc (N,), lowc_start (N,)) from runs.parquet and run_facts."""
    out = Path(batch_dir)
    order, t, steps = read_steps(out, ["p_lowc"])
    p = steps["p_lowc"]
    facts = pq.read_table(out / "run_facts.parquet",
                          columns=["run", "lowc", "lowc_start_s"]).to_pydict()
    idx = {r: i for i, r in enumerate(facts["run"])}
    lowc = np.array([facts["lowc"][idx[r]] for r in order], bool)
    start = np.array([np.nan if facts["lowc_start_s"][idx[r]] is None
                      else facts["lowc_start_s"][idx[r]] for r in order], float)
    return t, p, lowc, start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("batch_dir", nargs="?")
    ap.add_argument("--thresholds", default="0.3,0.5,0.7,0.9")
    ap.add_argument("--confirm", default="1,3,5")
    ap.add_argument("--tune", nargs="+", metavar="DIR", help="choose the rule on these batches")
    ap.add_argument("--report", nargs="*", default=[], metavar="DIR",
                    help="held-out batches the chosen rule is reported on")
    ap.add_argument("--max-missed-pct", type=float, default=2.0)
    args = ap.parse_args(argv)
    if (args.batch_dir is None) == (args.tune is None):
        ap.error("give one BATCH_DIR, or --tune DIR ... [--report DIR ...]")
    for d in [args.batch_dir] if args.tune is None else args.tune + args.report:
        if not (Path(d) / "runs.parquet").is_file():
            print(f"{d}: no runs.parquet (not a finished batch)", file=sys.stderr)
            return 2
    thresholds = [float(x) for x in args.thresholds.split(",")]
    confirms = [int(x) for x in args.confirm.split(",")]
    if args.tune is not None:
        return choose(args, thresholds, confirms)
    t, p, lowc, start = per_run(args.batch_dir)
    print("| alert at p_lowc >= | for steps | alerted | missed | false | median lead (s) |"
          " lead 10th pct (s) |")
    print("|---|---|---|---|---|---|---|")
    for thr in thresholds:
        for m in confirms:
            at = daa.first_time(daa.alerts(p, thr, m), t)
            f = daa.alerting_figures(lowc, start, at)
            lead = (start - at)[lowc & np.isfinite(at) & (start >= at)]
            med = "-" if f["median_alert_lead_s"] is None else f"{f['median_alert_lead_s']:.1f}"
            p10 = "-" if not lead.size else f"{np.percentile(lead, 10):.1f}"
            print(f"| {thr:g} | {m} | {f['alerted_runs']} | {f['missed_alerts']} of "
                  f"{f['lowc_runs']} | {f['false_alerts']} of {f['runs'] - f['lowc_runs']} | "
                  f"{med} | {p10} |")
    return 0


def _row(name, f):
    lowc, clear = f["lowc_runs"], f["runs"] - f["lowc_runs"]
    med = "-" if f["median_alert_lead_s"] is None else f"{f['median_alert_lead_s']:.1f}"
    return (f"| {name} | {f['runs']} | {f['missed_alerts']} of {lowc} "
            f"({100 * f['missed_alerts'] / max(lowc, 1):.1f} %) | {f['false_alerts']} of {clear} "
            f"({100 * f['false_alerts'] / max(clear, 1):.1f} %) | {med} |")


def choose(args, thresholds, confirms):
    tune = [per_run(d) for d in args.tune]
    best = daa.choose_operating_point(tune, thresholds, confirms, args.max_missed_pct / 100)
    if best is None:
        print(f"no rule of the grid misses at most {args.max_missed_pct:g} % of the losses on "
              "the tuning batches", file=sys.stderr)
        return 1
    thr, m, pooled = best
    print(f"chosen on {', '.join(args.tune)}: alert at p_lowc >= {thr:g} for {m} steps "
          f"(the fewest false alerts with at most {args.max_missed_pct:g} % missed)")
    print()
    print("| batch | runs | missed | false | median lead (s) |")
    print("|---|---|---|---|---|")
    print(_row("tuning, pooled", pooled))
    for d, s in zip(args.tune, tune, strict=True):
        print(_row(f"{d} (tuning)", daa.pooled_alerting([s], thr, m)))
    for d in args.report:
        print(_row(f"{d} (held out)", daa.pooled_alerting([per_run(d)], thr, m)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
