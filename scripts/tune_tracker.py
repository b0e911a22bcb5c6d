"""Measure tracker settings on one scenario's runs: simulate the runs once, track them with each
setting, print the relative range error's RMSE and the ANEES (docs/realism.md).

    python scripts/tune_tracker.py daa-head-on --runs 100 --workers 2 \
        --try "tracker.sigma_q_mps2=0.5" \
        --try "tracker.sigma_q_mps2=1 tracker.sigma_bearing_mrad=1.2"

Each ``--try`` is a space-separated list of tracker overrides; the scenario's own settings are
always the first row. The runs are the batch's (``SeedSequence(seed, spawn_key=(run,))``).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.run import batch, engine  # noqa: E402
from cosim.scenario import resolve  # noqa: E402
from cosim.scenario.schema import apply_override, parse_override, validate  # noqa: E402
from tracker import metrics  # noqa: E402


def _simulate(args):
    name, overrides, seed, runs = args
    sc = resolve(name, overrides)
    out = []
    for r in runs:
        try:
            enc = engine.simulate(sc, batch.run_seed(seed, r))
            engine.initial_guess(enc)
            out.append(enc)
        except Exception as exc:  # noqa: BLE001 - report and go on
            print(f"run {r} failed: {exc}", file=sys.stderr)
    return out


def summary(scenario, encs):
    res = engine.track(scenario, encs)
    z_true = np.stack([e.z_true for e in encs])
    s = metrics.summarise(res, z_true)
    t = encs[0].t
    anees, band = s["anees"], s["nees_band_95"]
    live = np.isfinite(anees)
    inside = (anees >= band[:, 0]) & (anees <= band[:, 1])
    k = {x: int(np.argmin(np.abs(t - x))) for x in (10.0, 15.0, 20.0)}
    per_run = np.nanmean(np.where(res.live, s["nees"], np.nan), axis=1)
    return {"rrel": {x: s["rmse_rrel"][i] for x, i in k.items()},
            "anees": float(np.nanmean(anees)), "inside": float(inside[live].mean()),
            "anees_at": {x: anees[i] for x, i in k.items()},
            "median_run_nees": float(np.nanmedian(per_run))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--try", dest="tries", action="append", default=[], metavar="OVERRIDES")
    args = ap.parse_args(argv)
    base = resolve(args.scenario, args.set)
    t0 = time.perf_counter()
    parts = [list(range(i, args.runs, args.workers)) for i in range(args.workers)]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        encs = [e for part in pool.map(_simulate, [(args.scenario, args.set, args.seed, p)
                                                   for p in parts]) for e in part]
    print(f"{args.scenario}: {len(encs)} of {args.runs} runs simulated in "
          f"{time.perf_counter() - t0:.0f} s (seed {args.seed})\n")
    print("| tracker settings | rrel RMSE 10 s | 15 s | 20 s | ANEES mean | ANEES 10 s | 15 s "
          "| 20 s | steps in band | median run NEES |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for text in ["", *args.tries]:
        sc = validate(base)
        for item in text.split():
            path, value = parse_override(item)
            apply_override(sc, path, value)
        sc = validate(sc)
        m = summary(sc, encs)
        r, a = m["rrel"], m["anees_at"]
        print(f"| {text or 'as the scenario says'} | {r[10.0]:.4f} | {r[15.0]:.4f} | "
              f"{r[20.0]:.4f} | {m['anees']:.2f} | {a[10.0]:.2f} | {a[15.0]:.2f} | "
              f"{a[20.0]:.2f} | {100 * m['inside']:.0f} % | {m['median_run_nees']:.2f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
