"""The importance weights of encounter-model encounters against the nominal distributions
(docs/traffic.md).

    python scripts/traffic_weights.py --runs 100000 --out docs/traffic-figures/weights.png

Draws --runs encounters of --scenario (default daa-uncor; --set KEY=VALUE as cosim's) as a
batch with --seed draws them, and prints the mean weight of the miss distances and, per bin,
the weighted share of the horizontal misses against the nominal (uniform over the proposal's
range) and of the vertical misses against the pairs' own shares: both the product's
(``nominal_vmd_bin_shares``) and plain sampling of --nominal-tracks pairs of the model's tracks
without rejection; each with its standard error. --quick: a small run (the test suite's).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from cosim.run.encounters import run_encounter
from cosim.scenario import resolve
from cosim.traffic import pairing
from cosim.traffic.pairing import FT


def natural_pairs(cfg, n, seed, chunk=2048):
    """Vertical misses (ft) at t_cpa_s of n pairs of the model's tracks (filters applied, no
    rejection on the miss): the bins' counts and how many fell within the edges."""
    model, tab = pairing.load(cfg)
    rng = np.random.default_rng(seed)
    counts = np.zeros(len(cfg.vmd_edges_ft) - 1)
    k = cfg.t_cpa_s

    def altitudes(speed, alt, m):
        out = []
        while len(out) < m:
            out += [c.altitude_m[k] for c in pairing._candidates(cfg, model, tab, chunk, rng,
                                                                   speed, alt) if c is not None]
        return np.array(out[:m])

    done = 0
    while done < n:
        m = min(chunk * 8, n - done)
        a = altitudes(cfg.intruder_speed_kt, cfg.intruder_altitude_ft, m)
        b = cfg.uav_altitude_m if cfg.ownship == "plan" else altitudes(
            cfg.ownship_speed_kt, cfg.ownship_altitude_ft, m)
        counts += np.histogram((a - b) / FT, cfg.vmd_edges_ft)[0]
        done += m
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="daa-uncor")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--nominal-tracks", type=int, default=1_000_000)
    ap.add_argument("--quick", action="store_true", help="a small run (the test suite's)")
    ap.add_argument("--out", help="the PNG to write")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.nominal_tracks = 200, 20_000
    sc = resolve(args.scenario, args.set)
    cfg = pairing.TrafficConfig.of(sc)
    encs = [run_encounter(sc, args.seed, i).encounter for i in range(args.runs)]
    n = len(encs)
    w = np.array([e.weight_miss for e in encs])
    print(f"{sc['name']}, {n} encounters (seed {args.seed}, own-ship {cfg.ownship}): mean "
          f"weight of the miss distances {w.mean():.4f} +- {w.std() / math.sqrt(n):.4f} "
          f"(standard error); mean trials {np.mean([e.trials for e in encs]):.2f}")
    refused = Counter()
    for e in encs:
        refused.update(e.refused)
    print("  refused: " + ", ".join(f"{k} {v}" for k, v in sorted(refused.items())))
    hmd = np.array([e.hmd_m for e in encs]) / FT
    vmd = np.array([e.vmd_m for e in encs]) / FT
    e_h = np.asarray(cfg.hmd_edges_ft)
    nominal_h = np.diff(e_h) / (e_h[-1] - e_h[0])
    product_v = np.array(pairing.nominal_vmd_bin_shares(cfg))
    counts = natural_pairs(cfg, args.nominal_tracks, args.seed + 1000)
    plain_v = counts / counts.sum()
    plain_se = np.sqrt(plain_v * (1 - plain_v) / counts.sum())
    table = {}
    for name, x, edges, nominal in (("HMD", hmd, e_h, nominal_h),
                                    ("VMD", vmd, np.asarray(cfg.vmd_edges_ft), product_v)):
        j = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(nominal) - 1)
        rows = []
        for b in range(len(nominal)):
            terms = w * (j == b)
            rows.append((edges[b], edges[b + 1], float(np.mean(j == b)), terms.mean(),
                         terms.std() / math.sqrt(n), nominal[b]))
        table[name] = rows
    print("  HMD bin (ft)            proposal  weighted   (se)     nominal  weighted-nominal")
    for lo, hi, q, m, se, p in table["HMD"]:
        print(f"  [{lo:7.0f}, {hi:7.0f})  {q:8.4f}  {m:8.4f} ({se:.4f})  {p:8.4f}  {m - p:+.4f}")
    print(f"  VMD bin (ft)            proposal  weighted   (se)     nominal  weighted-nominal  "
          f"plain sampling ({counts.sum():.0f} pairs within the edges) (se)")
    for (lo, hi, q, m, se, p), pv, ps in zip(table["VMD"], plain_v, plain_se, strict=True):
        print(f"  [{lo:7.0f}, {hi:7.0f})  {q:8.4f}  {m:8.4f} ({se:.4f})  {p:8.4f}  {m - p:+.4f}"
              f"            {pv:.4f} ({ps:.4f})  weighted-plain {m - pv:+.4f}")
    print(f"  vmd normalizer (acceptance within the edges) {pairing.vmd_normalizer(cfg):.4f}")
    if args.out:
        figure(table, plain_v, w, n, sc["name"], args.out)
        print(f"wrote {args.out}")
    return 0


def figure(table, plain_v, w, n, name, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, key in zip(axes, ("HMD", "VMD"), strict=True):
        rows = table[key]
        x = np.arange(len(rows))
        ax.bar(x - 0.27, [r[2] for r in rows], 0.27, color="tab:orange", label="drawn "
               "(proposal)")
        ax.bar(x, [r[3] for r in rows], 0.27, yerr=[2 * r[4] for r in rows], color="tab:blue",
               capsize=3, label="weighted (2 se)")
        ax.bar(x + 0.27, [r[5] for r in rows], 0.27, color="tab:gray", label="nominal")
        if key == "VMD":
            ax.plot(x + 0.27, plain_v, "k_", markersize=14, label="plain sampling")
        ax.set_xticks(x, [f"{r[0]:.0f}..{r[1]:.0f}" for r in rows], fontsize=8)
        ax.set_xlabel(f"{key} bin (ft)")
        ax.set_ylabel("share")
        ax.legend(fontsize=8)
    fig.suptitle(f"{name}: {n} encounters, mean weight of the miss distances {w.mean():.4f}",
                 fontsize=11)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
