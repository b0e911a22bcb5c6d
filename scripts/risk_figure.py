"""The figure of a ``cosim risk`` study: its ratios with their 95 % intervals, and each
encounter's horizontal miss flown unmitigated against mitigated.

    python scripts/risk_figure.py out/risk --out docs/avoidance-figures/risk.png

Left: the risk ratio, induced risk ratio and LoWC ratio of our tracker, the sensor-oracle and
the oracle (oracle studies both), the bars at the values and the whiskers at the bootstrap 95 %
CIs (risk.json). Right: per encounter, the horizontal miss at the closest approach flown
without avoidance (x) and with it (y), each mitigated arm, the marker's area by the encounter's
weight, misses up to 2.5 km (those that pass farther are off the plot); the lines mark DO-365's
non-cooperative well-clear radius (2200 ft) and the NMAC radius (500 ft). A staged study's
blocks (DIR/blocks/block-BBBB/ARM) are read in run order.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

FT = 0.3048
ARMS = ("unmitigated", "tracker", "sensor-oracle", "oracle")
MITIGATED = ("tracker", "sensor-oracle", "oracle")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", help="the study folder (cosim risk --out DIR)")
    ap.add_argument("--out", required=True, help="the PNG to write")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    study = Path(args.study)
    doc = json.loads((study / "risk.json").read_text())
    blocks = doc.get("study", {}).get("blocks")
    facts = {}
    for arm in ARMS:
        facts[arm] = {}
        where = ([(study / arm, 0)] if not blocks else
                 [(study / "blocks" / f"block-{b['block']:04d}" / arm, b["first_run"])
                  for b in blocks])
        for folder, first in where:
            path = folder / "run_facts.parquet"
            if path.exists():  # an arm whose every run failed has none
                facts[arm].update({first + r["run"]: r for r in pq.read_table(path).to_pylist()})
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    keys = [("risk_ratio", "risk ratio"), ("induced_risk_ratio", "induced risk ratio"),
            ("lowc_ratio", "LoWC ratio")]
    colors = {"oracle": "tab:gray", "sensor-oracle": "tab:blue", "tracker": "tab:red"}
    names = {"oracle": "oracle", "sensor-oracle": "sensor-oracle", "tracker": "our tracker"}
    width = 0.27
    for j, arm in enumerate(MITIGATED):
        x = np.arange(len(keys)) + (j - 1) * width
        vals, lo, hi = [], [], []
        for key, _ in keys:
            b = doc[key][arm] or {}
            v = b.get("value")
            vals.append(np.nan if v is None else v)
            ci = b.get("ci95") or [None, None]
            lo.append(np.nan if ci[0] is None or v is None else v - ci[0])
            hi.append(np.nan if ci[1] is None or v is None else ci[1] - v)
        ax.bar(x, vals, width, color=colors[arm], label=names[arm],
               yerr=np.array([lo, hi]), capsize=4)
        for xi, v in zip(x, vals, strict=True):
            if np.isfinite(v):
                ax.text(xi, v, f"{v:.3f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(np.arange(len(keys)), [k[1] for k in keys])
    ax.set_ylabel("ratio (mitigated / unmitigated), 95 % CI")
    r = doc["runs"]
    ax.set_title(f"{doc['scenario']}: {r['in_every_arm']} encounters, seed {doc['seed']}")
    ax.legend()
    common = sorted(set.intersection(*(set(facts[arm]) for arm in ARMS)))
    w = np.array([facts["unmitigated"][k].get("weight", 1.0) for k in common])
    size = 60.0 * w / w.max() + 4.0 if common else w
    h0 = np.abs([facts["unmitigated"][k]["hmd_m"] for k in common])
    for arm in MITIGATED:
        h1 = np.abs([facts[arm][k]["hmd_m"] for k in common])
        bx.scatter(h0, h1, s=size, color=colors[arm], alpha=0.6, label=names[arm])
    top = 2500.0  # the conflicts; encounters that pass farther are off the plot
    bx.plot([0, top], [0, top], color="k", lw=0.8)
    for radius, what in ((2200 * FT, "well clear 2200 ft"), (500 * FT, "NMAC 500 ft")):
        bx.axhline(radius, color="tab:green", lw=0.8, ls="--")
        bx.axvline(radius, color="tab:green", lw=0.8, ls="--")
        bx.text(top, radius, what, ha="right", va="bottom", fontsize=8, color="tab:green")
    bx.set_xlim(0, top)
    bx.set_ylim(0, top)
    bx.set_xlabel("|horizontal miss| flown unmitigated (m)")
    bx.set_ylabel("|horizontal miss| flown mitigated (m)")
    bx.set_title("per encounter (marker area: weight)")
    bx.legend(loc="lower right")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
