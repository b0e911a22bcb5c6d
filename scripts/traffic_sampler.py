"""The encounter-model sampler against the model's own numbers (docs/traffic.md).

    python scripts/traffic_sampler.py --out docs/traffic-figures/sampler.png

With the parameter file of traffic.model_file ("auto": $AEM_DIR_BAYES/model/
uncor_1200code_v2p1.txt where that is set, otherwise the copy the package ships; --model-file
PATH to name one). It prints, and draws:

- per initial variable, the marginal of --draws samples of the initial network (the
  geographic domain and airspace class free) against the marginal computed exactly from the
  counts, and the largest absolute difference in any bin;
- per dynamic variable, over --tracks tracks of --seconds s: the mean time between the
  value's changes within a bin against 1 / its resample rate, and the mean time between bin
  changes against the chain's own, computed exactly from the transition counts (the chain's
  first --exact-steps seconds).

--quick: a small run (for the test suite).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from cosim.traffic import sampler
from cosim.traffic.model import read_model
from cosim.traffic.pairing import model_path

NAMES = {"G": "geographic domain G", "A": "airspace class A", "L": "altitude layer L",
         "v": "airspeed v (kt)", "\\dot v": "acceleration (kt/s)",
         "\\dot h": "vertical rate (ft/min)", "\\dot \\psi": "turn rate (deg/s)"}


def initial_check(model, tab, draws, rng, chunk=200_000):
    counts = [np.zeros(int(r)) for r in model.initial.cardinality]
    done = 0
    while done < draws:
        n = min(chunk, draws - done)
        bins = sampler.draw_initial(tab, n, rng)
        for i, c in enumerate(counts):
            c += np.bincount(bins[:, i], minlength=len(c))
        done += n
    exact = sampler.initial_marginals(model, tab.prior)
    return [c / draws for c in counts], exact


def dynamic_check(model, tab, tracks, seconds, exact_steps, rng, chunk=10_000):
    m = len(tab.dyn_t)
    at_risk, events = np.zeros(m), np.zeros(m)
    changes = np.zeros(m)
    early = np.zeros(m)
    done = 0
    while done < tracks:
        n = min(chunk, tracks - done)
        d = sampler.draw(tab, n, seconds, rng)
        for j, i in enumerate(tab.dyn_t):
            b, v = d.bins[:, :, j], d.values[:, :, j]
            same = (b[:, 1:] == b[:, :-1]) & (b[:, 1:] != model.zero_bins[i])
            at_risk[j] += same.sum()
            events[j] += np.sum(same & (v[:, 1:] != v[:, :-1]))
            moved = b[:, 1:] != b[:, :-1]
            changes[j] += moved.sum()
            early[j] += moved[:, :exact_steps].sum()
        done += n
    _, change = sampler.dynamic_marginals(model, exact_steps, tab.prior)
    exact_early = tracks * np.sum(change, axis=0)
    return at_risk, events, changes, early, exact_early


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-file", default="auto", help="the parameter file (default: "
                    "traffic.model_file's \"auto\": $AEM_DIR_BAYES/model/..., or the shipped copy)")
    ap.add_argument("--draws", type=int, default=1_000_000, help="initial-network samples")
    ap.add_argument("--tracks", type=int, default=100_000, help="tracks for the dynamics")
    ap.add_argument("--seconds", type=int, default=181, help="seconds per track")
    ap.add_argument("--exact-steps", type=int, default=30, help="seconds of the exact chain")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="a small run (the test suite's)")
    ap.add_argument("--out", help="the PNG to write")
    args = ap.parse_args(argv)
    if args.quick:
        args.draws, args.tracks, args.seconds, args.exact_steps = 20_000, 1_000, 61, 3
    model = read_model(model_path(args.model_file))
    tab = sampler.tables(model, 0.0)
    rng = np.random.default_rng(args.seed)

    emp, exact = initial_check(model, tab, args.draws, rng)
    print(f"initial network, {args.draws} draws: largest |sampled - exact| in any bin")
    worst = 0.0
    for i, label in enumerate(model.initial.labels):
        diff = float(np.abs(emp[i] - exact[i]).max())
        worst = max(worst, diff)
        print(f"  {NAMES.get(label, label):26s} {diff:.5f}")
    print(f"  {'all variables':26s} {worst:.5f}")

    at_risk, events, changes, early, exact_early = dynamic_check(
        model, tab, args.tracks, args.seconds, args.exact_steps, rng)
    print(f"dynamic network, {args.tracks} tracks of {args.seconds} s:")
    print("  variable                   within-bin change: mean s  1/rate  ratio   bin change "
          f"in the first {args.exact_steps} s: sampled  exact  ratio")
    rows = []
    for j, i in enumerate(tab.dyn_t):
        label = model.initial.labels[i]
        mean_time = at_risk[j] / max(events[j], 1)
        implied = 1.0 / model.resample_rates[i]
        rows.append((label, mean_time, implied, early[j], exact_early[j]))
        print(f"  {NAMES.get(label, label):26s} {mean_time:8.2f} {implied:8.2f} "
              f"{mean_time / implied:7.4f}   {early[j]:9.0f} {exact_early[j]:9.1f} "
              f"{early[j] / exact_early[j]:7.4f}   ({events[j]:.0f} within-bin changes; "
              f"{args.seconds - 1} s mean between bin changes "
              f"{args.tracks * (args.seconds - 1) / max(changes[j], 1):.1f})")
    if args.out:
        figure(model, emp, exact, rows, args)
        print(f"wrote {args.out}")
    return 0


def figure(model, emp, exact, rows, args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(15, 7))
    for i, ax in enumerate(axes.ravel()[:model.initial.n]):
        label = model.initial.labels[i]
        x = np.arange(len(exact[i]))
        ax.bar(x - 0.2, exact[i], 0.4, color="tab:gray", label="exact from the counts")
        ax.bar(x + 0.2, emp[i], 0.4, color="tab:blue", label=f"{args.draws:g} samples")
        ax.set_yscale("log")
        ax.set_title(f"{NAMES.get(label, label)}: max diff "
                     f"{np.abs(emp[i] - exact[i]).max():.4f}", fontsize=9)
        ax.set_xlabel("bin")
    axes[0, 0].legend(fontsize=8)
    ax = axes.ravel()[-1]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r[2] for r in rows], 0.4, color="tab:gray", label="1 / resample rate")
    ax.bar(x + 0.2, [r[1] for r in rows], 0.4, color="tab:blue",
           label=f"sampled ({args.tracks:g} tracks)")
    for k, r in enumerate(rows):
        ax.text(k + 0.2, r[1], f"{r[1] / r[2]:.3f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, [NAMES.get(r[0], r[0]).split(" (")[0] for r in rows], fontsize=8)
    ax.set_ylabel("mean s between changes within a bin")
    ax.legend(fontsize=8)
    fig.suptitle("The encounter-model sampler against the model's own numbers "
                 f"({Path(model.source).name})", fontsize=11)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
