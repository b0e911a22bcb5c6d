"""Reliability diagram of a batch's p_lowc: predicted probability against the observed
frequency of a loss of well clear within the look-ahead (from the truth), over every live step of
every run, in the bins of metrics.json's ``daa.reliability``.

    python scripts/reliability_diagram.py BATCH_DIR [--out FILE.png] [--weighted]

Prints the bins as a table and writes the PNG (default BATCH_DIR/reliability.png). With
--weighted each step counts with its run's importance weight (run_facts.parquet ``weight``), as
an importance-sampled set's figures do, computed from runs.parquet (``p_lowc`` against
``lowc_ahead_true``); the table then adds each bin's effective steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def load(batch_dir):
    path = Path(batch_dir) / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"reliability_diagram: {path}: no such file (a cosim batch folder?)")
    doc = json.loads(path.read_text())
    if "reliability" not in doc.get("daa", {}):
        raise SystemExit(f"reliability_diagram: {path}: no daa.reliability (DAA was off, or "
                         "no run had a track)")
    return doc


def weighted(batch_dir, doc):
    """``doc`` with its reliability replaced by the weighted one (tracker.daa)."""
    import numpy as np
    import pyarrow.parquet as pq

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from cosim.io.outputs import read_steps
    from tracker import daa

    order, _, steps = read_steps(batch_dir, ["p_lowc", "lowc_ahead_true"])
    facts = pq.read_table(Path(batch_dir) / "run_facts.parquet")
    # a set sampled from its nominal distribution has no weights: each run weighs 1
    weight = dict(zip(facts.column("run").to_pylist(), facts.column("weight").to_pylist()
                      if "weight" in facts.column_names else [1.0] * facts.num_rows,
                      strict=True))
    rel = daa.weighted_reliability(steps["p_lowc"], steps["lowc_ahead_true"],
                                   [weight[r] for r in order])
    rel = {key: [None if isinstance(v, float) and v != v else v for v in np.asarray(a).tolist()]
           for key, a in rel.items()}
    return {**doc, "daa": {**doc["daa"], "reliability": rel, "weighted": True}}


def table(doc):
    rel = doc["daa"]["reliability"]
    edges = rel["bin_edges"]
    eff = rel.get("effective_steps")
    lines = ["| p_lowc bin | steps | mean predicted | observed frequency |"
             + (" effective steps |" if eff else ""), "|---|---|---|---|" + ("---|" if eff else "")]
    for i, n in enumerate(rel["count"]):
        mp, of = rel["mean_predicted"][i], rel["observed_frequency"][i]
        lines.append(f"| {edges[i]:.1f}-{edges[i + 1]:.1f} | {n} | "
                     f"{'-' if mp is None else format(mp, '.3f')} | "
                     f"{'-' if of is None else format(of, '.3f')} |"
                     + (f" {eff[i]:.0f} |" if eff else ""))
    return lines


def plot(doc, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    d = doc["daa"]
    rel = d["reliability"]
    edges = np.array(rel["bin_edges"], float)
    n = np.array(rel["count"], float)
    mp = np.array([np.nan if v is None else v for v in rel["mean_predicted"]], float)
    of = np.array([np.nan if v is None else v for v in rel["observed_frequency"]], float)
    fig, (ax, axn) = plt.subplots(2, 1, figsize=(5.5, 6.5), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly reliable")
    ok = n > 0
    # Binomial 95 % interval of each bin's observed frequency (normal approximation).
    se = np.sqrt(np.clip(of * (1 - of), 0, None) / np.maximum(n, 1))
    ax.errorbar(mp[ok], of[ok], yerr=1.96 * se[ok], fmt="o-", color="C0", capsize=3,
                label="p_lowc (95 % binomial interval)")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("observed frequency of loss of well clear")
    brier = d.get("brier_all_steps")
    runs = f"{d['runs']} runs{', weighted' if d.get('weighted') else ''}"
    ax.set_title(f"{doc['scenario']}: {d['well_clear']}, look-ahead {d['lookahead_s']:g} s, "
                 f"{runs}\nBrier score over all steps "
                 f"{'n/a' if brier is None else format(brier, '.4f')}", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    axn.bar(edges[:-1], n, width=np.diff(edges), align="edge", color="C0", alpha=0.5,
            edgecolor="C0")
    axn.set_yscale("log")
    axn.set_xlabel("predicted p_lowc")
    axn.set_ylabel("steps")
    axn.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("batch_dir")
    ap.add_argument("--out", help="the PNG to write (default BATCH_DIR/reliability.png)")
    ap.add_argument("--weighted", action="store_true",
                    help="weigh each step by its run's importance weight")
    args = ap.parse_args(argv)
    doc = load(args.batch_dir)
    if args.weighted:
        doc = weighted(args.batch_dir, doc)
    out = Path(args.out) if args.out else Path(args.batch_dir) / "reliability.png"
    print("\n".join(table(doc)))
    plot(doc, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
