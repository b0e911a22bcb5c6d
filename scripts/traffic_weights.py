"""The importance weights of encounter-model encounters against the nominal distributions
(docs/traffic.md).

    python scripts/traffic_weights.py --runs 100000 --out docs/traffic-figures/weights.png

Draws --runs encounters of --scenario (default daa-uncor; --set KEY=VALUE as cosim's) as a
batch with --seed draws them, and prints, over every pair that passed the vertical rejection
(the kept encounters and the pairs the checks after the draw refused), the mean weight of the
miss distances and, per bin, the weighted share of the horizontal misses against the nominal
(uniform over the proposal's range) and of the vertical misses against the pairs' own shares
(the product's ``nominal_vmd_bin_shares``, and plain sampling of --nominal-tracks pairs of the
model's tracks without rejection), each with its standard error; and the same over the kept
encounters alone (their weighted shares over their weights' sum), which the checks condition.
--quick: a small run (the test suite's).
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


def shares(x, w, edges, n):
    """Per bin: the weighted share mean(w * 1_bin) over n draws and its standard error."""
    j = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        terms = w * (j == b)
        out.append((terms.sum() / n, terms.std() / math.sqrt(n), np.mean(j == b)))
    return out


def normalized_shares(x, w, edges):
    """Per bin: sum(w * 1_bin) / sum(w) and its (ratio estimator's) standard error."""
    j = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        share = np.sum(w * (j == b)) / np.sum(w)
        se = math.sqrt(np.mean((w * ((j == b) - share)) ** 2) / len(w)) / np.mean(w)
        out.append((share, se))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="daa-uncor")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--nominal-tracks", type=int, default=1_000_000,
                    help="pairs of plain sampling for the vertical misses (0: none)")
    ap.add_argument("--quick", action="store_true", help="a small run (the test suite's)")
    ap.add_argument("--out", help="the PNG to write")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.nominal_tracks = 200, 20_000
    sc = resolve(args.scenario, args.set)
    cfg = pairing.TrafficConfig.of(sc)
    encs = [run_encounter(sc, args.seed, i).encounter for i in range(args.runs)]
    n = len(encs)
    refused = Counter()
    for e in encs:
        refused.update(e.refused)
    kept = np.array([(e.hmd_m / FT, e.vmd_m / FT, e.weight_hmd, e.weight_vmd) for e in encs])
    later = np.array([(h, v, wh, wv) for e in encs for (_, h, v, wh, wv) in e.refused_draws]
                     ).reshape(-1, 4)
    every = np.concatenate([kept, later])
    n_all = len(every)
    w_all, w = every[:, 2] * every[:, 3], kept[:, 2] * kept[:, 3]
    print(f"{sc['name']}, {n} encounters (seed {args.seed}, own-ship {cfg.ownship}); mean "
          f"trials {np.mean([e.trials for e in encs]):.2f}; refused: "
          + ", ".join(f"{k} {v}" for k, v in sorted(refused.items())))
    print(f"  every pair past the vertical rejection ({n_all}: the {n} kept and the "
          f"{len(later)} the checks after the draw refused): mean weight of the miss distances "
          f"{w_all.mean():.4f} +- {w_all.std() / math.sqrt(n_all):.4f} (standard error)")
    print(f"  the kept encounters: mean weight {w.mean():.4f} +- {w.std() / math.sqrt(n):.4f}")
    e_h = np.asarray(cfg.hmd_edges_ft)
    e_v = np.asarray(cfg.vmd_edges_ft)
    nominal_h = np.diff(e_h) / (e_h[-1] - e_h[0])
    nominal_v = np.array(pairing.nominal_vmd_bin_shares(cfg))
    plain = None
    if args.nominal_tracks > 0:
        counts = natural_pairs(cfg, args.nominal_tracks, args.seed + 1000)
        plain = counts / counts.sum()
        plain_se = np.sqrt(plain * (1 - plain) / counts.sum())
        print(f"  the vertical misses of {args.nominal_tracks} pairs of plain sampling: "
              f"{counts.sum():.0f} within the edges")
    table = {}
    for name, col, edges, nominal in (("HMD", 0, e_h, nominal_h), ("VMD", 1, e_v, nominal_v)):
        a = shares(every[:, col], w_all, edges, n_all)
        b = normalized_shares(kept[:, col], w, edges)
        table[name] = (edges, nominal, a, b)
        print(f"  {name} bin (ft)           drawn  weighted (se)     nominal   diff    | kept, "
              "weighted / their sum (se)   diff" + ("   | plain sampling (se)"
                                                     if name == "VMD" and plain is not None
                                                     else ""))
        for k in range(len(nominal)):
            (m, se, q), (m2, se2) = a[k], b[k]
            line = (f"  [{edges[k]:7.0f}, {edges[k + 1]:7.0f})  {q:7.4f}  {m:7.4f} ({se:.4f})  "
                    f"{nominal[k]:7.4f}  {m - nominal[k]:+.4f}  |  {m2:7.4f} ({se2:.4f})  "
                    f"{m2 - nominal[k]:+.4f}")
            if name == "VMD" and plain is not None:
                line += f"  |  {plain[k]:.4f} ({plain_se[k]:.4f})"
            print(line)
    print(f"  vmd normalizer (acceptance within the edges) {pairing.vmd_normalizer(cfg):.4f}")
    if args.out:
        figure(table, plain, w_all, n_all, n, sc["name"], args.out)
        print(f"wrote {args.out}")
    return 0


def figure(table, plain, w_all, n_all, n, name, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, key in zip(axes, ("HMD", "VMD"), strict=True):
        edges, nominal, a, b = table[key]
        x = np.arange(len(nominal))
        ax.bar(x - 0.27, [r[2] for r in a], 0.27, color="tab:orange", label="drawn "
               "(proposal)")
        ax.bar(x, [r[0] for r in a], 0.27, yerr=[2 * r[1] for r in a], color="tab:blue",
               capsize=3, label="weighted (2 se)")
        ax.bar(x + 0.27, nominal, 0.27, color="tab:gray", label="nominal")
        ax.plot(x, [r[0] for r in b], "rx", label="kept encounters, weighted")
        if key == "VMD" and plain is not None:
            ax.plot(x + 0.27, plain, "k_", markersize=14, label="plain sampling")
        ax.set_xticks(x, [f"{edges[k]:.0f}..{edges[k + 1]:.0f}" for k in x], fontsize=8)
        ax.set_xlabel(f"{key} bin (ft)")
        ax.set_ylabel("share")
        ax.legend(fontsize=8)
    fig.suptitle(f"{name}: {n} encounters ({n_all} pairs past the vertical rejection), mean "
                 f"weight of the miss distances {w_all.mean():.4f}", fontsize=11)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
