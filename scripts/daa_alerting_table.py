"""Alerting of a finished batch at other alert settings, from its stored per-step p_lowc and
truth (no re-run): missed and false alerts and the median lead per threshold and confirmation.

    python scripts/daa_alerting_table.py BATCH_DIR [--thresholds 0.3,0.5,0.7,0.9] [--confirm 1,3,5]

Prints a Markdown table; the batch's own setting is the one in its metrics.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tracker import daa  # noqa: E402


def per_run(batch_dir):
    """(t (K,), p_lowc (N, K), lowc (N,), lowc_start (N,)) from runs.parquet and run_facts."""
    out = Path(batch_dir)
    table = pq.read_table(out / "runs.parquet", columns=["run", "t_s", "p_lowc"]).to_pydict()
    facts = pq.read_table(out / "run_facts.parquet",
                          columns=["run", "lowc", "lowc_start_s"]).to_pydict()
    runs = np.array(table["run"])
    order = np.unique(runs)
    k = int(np.sum(runs == order[0]))
    t = np.array(table["t_s"], float)[:k]
    p = np.array(table["p_lowc"], float).reshape(len(order), k)
    idx = {r: i for i, r in enumerate(facts["run"])}
    lowc = np.array([facts["lowc"][idx[r]] for r in order], bool)
    start = np.array([np.nan if facts["lowc_start_s"][idx[r]] is None
                      else facts["lowc_start_s"][idx[r]] for r in order], float)
    return t, p, lowc, start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("batch_dir")
    ap.add_argument("--thresholds", default="0.3,0.5,0.7,0.9")
    ap.add_argument("--confirm", default="1,3,5")
    args = ap.parse_args(argv)
    t, p, lowc, start = per_run(args.batch_dir)
    print("| alert at p_lowc >= | for steps | alerted | missed | false | median lead (s) |"
          " lead 10th pct (s) |")
    print("|---|---|---|---|---|---|---|")
    for thr in (float(x) for x in args.thresholds.split(",")):
        for m in (int(x) for x in args.confirm.split(",")):
            at = daa.first_time(daa.alerts(p, thr, m), t)
            f = daa.alerting_figures(lowc, start, at)
            lead = (start - at)[lowc & np.isfinite(at) & (start >= at)]
            med = "-" if f["median_alert_lead_s"] is None else f"{f['median_alert_lead_s']:.1f}"
            p10 = "-" if not lead.size else f"{np.percentile(lead, 10):.1f}"
            print(f"| {thr:g} | {m} | {f['alerted_runs']} | {f['missed_alerts']} of "
                  f"{f['lowc_runs']} | {f['false_alerts']} of {f['runs'] - f['lowc_runs']} | "
                  f"{med} | {p10} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
