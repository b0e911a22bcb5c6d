"""The effect of each realism error source alone on the tracker (docs/realism.md).

    python scripts/realism_table.py [--scenario jsbsim-A] [--runs 200] [--seed 1] [--workers 2]
    python scripts/realism_table.py --autopilot [--runs 10]

Runs the scenario as it is ("calm, perfect") and with one error source at a time, each a
seeded batch of the same runs, and prints a Markdown table: the relative range error's RMSE at
10 and 15 s, the ANEES (time mean over the steps with tracks, and at 10 and 15 s) and the share
of steps whose ANEES lies inside its 95 % band. ``--set KEY=VALUE`` applies to every row (e.g.
tracker settings); ``--rows`` picks rows by name.

``--autopilot`` instead flies the scenario straight and level (no maneuvers) in each
turbulence intensity and prints how the UAV's autopilot holds altitude and airspeed: rms and
largest errors over the 25 s, the largest bank, the share of samples with the throttle at a
stop, and the largest aileron, elevator and rudder commands (1 = full travel), all read at the
sample rate (10 Hz: the flight keeps only poses at 120 Hz).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.run.batch import run_batch_to_dir  # noqa: E402
from cosim.scenario import resolve  # noqa: E402

ROWS = {
    "calm, perfect": [],
    "detection range 2000 m": ["sensor.detection_range_m=2000", 'tracker.prior_range_m="auto"'],
    "detection probability 0.8": ["sensor.detection_probability=0.8"],
    "time-stamp jitter 5 ms": ["sensor.timestamp_jitter_s=0.005"],
    "misalignment 1 mrad": ["sensor.misalignment_sigma_mrad=1.0"],
    "nav position 1 m (white)": ["uav.nav_position_sigma_m=1.0"],
    "nav position bias 1.5 m": ["uav.nav_position_bias_sigma_m=1.5"],
    # the process noise measured for moderate turbulence (docs/realism.md), not calm air's
    "moderate turbulence": ['environment.turbulence="moderate"', "tracker.sigma_q_mps2=0.7"],
}


def measure(scenario_name, overrides, runs, seed, workers):
    sc = resolve(scenario_name, overrides)
    with tempfile.TemporaryDirectory(prefix="realism-") as tmp:
        t0 = time.perf_counter()
        run_batch_to_dir(sc, runs, seed, tmp, workers=workers)
        wall = time.perf_counter() - t0
        doc = json.loads((Path(tmp) / "metrics.json").read_text())
    t = np.asarray(doc["time_s"])
    anees = np.array([np.nan if v is None else v for v in doc["anees"]], float)
    band = np.array([[np.nan, np.nan] if b is None or b[0] is None else b
                     for b in doc["nees_band_95"]], float)
    live = np.isfinite(anees)
    inside = (anees >= band[:, 0]) & (anees <= band[:, 1])

    def at(series, s):
        k = int(np.argmin(np.abs(t - s)))
        return series[k]

    return {
        "rrel10": doc["rmse_at_s"]["rrel"].get("10"),
        "rrel15": doc["rmse_at_s"]["rrel"].get("15"),
        "anees": float(np.nanmean(anees)) if live.any() else None,
        "anees10": at(anees, 10.0), "anees15": at(anees, 15.0),
        "inside": float(inside[live].mean()) if live.any() else None,
        "failed": len(doc["failed"]), "runs_ok": doc["runs_ok"], "wall": wall,
        "diverged": doc["tracks"]["diverged"],
    }


def autopilot_table(scenario_name, runs, seed):
    from cosim.run import batch, engine

    print(f"{scenario_name} without maneuvers, {runs} runs of seed {seed}, the UAV "
          "(mean over runs; max: the largest of all runs)\n")
    print("| turbulence | altitude error rms / max [m] | airspeed error rms / max [m/s] | "
          "max bank [deg] | throttle at a stop | max aileron / elevator / rudder |")
    print("|---|---|---|---|---|---|")
    for level in ("none", "light", "moderate", "severe"):
        sc = resolve(scenario_name, ["uav.maneuvers=[]", f'environment.turbulence="{level}"'])
        rows = []
        for r in range(runs):
            fr = engine.simulate(sc, batch.run_seed(seed, r)).columns  # at the sample rate
            alt = fr["uav_altitude_m"] - sc["geometry"]["altitude_m"]
            vt = fr["uav_airspeed_mps"] - sc["geometry"]["uav_speed_mps"]
            thr = fr["uav_throttle_cmd_norm"]
            rows.append([np.sqrt(np.mean(alt ** 2)), np.abs(alt).max(),
                         np.sqrt(np.mean(vt ** 2)), np.abs(vt).max(),
                         np.degrees(np.abs(fr["uav_roll_rad"]).max()),
                         np.mean((thr >= 0.999) | (thr <= 0.001)),
                         *(np.abs(fr[f"uav_{k}_cmd_norm"]).max()
                           for k in ("aileron", "elevator", "rudder"))])
        a = np.array(rows)
        mean, mx = a.mean(axis=0), a.max(axis=0)
        print(f"| {level} | {mean[0]:.2f} / {mx[1]:.2f} | {mean[2]:.2f} / {mx[3]:.2f} | "
              f"{mx[4]:.1f} | {100 * mean[5]:.0f} % (worst run {100 * mx[5]:.0f} %) | "
              f"{mx[6]:.2f} / {mx[7]:.2f} / {mx[8]:.2f} |", flush=True)


def fmt(v, spec):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="jsbsim-A")
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--rows", nargs="*", default=list(ROWS), metavar="NAME")
    ap.add_argument("--autopilot", action="store_true")
    args = ap.parse_args(argv)
    if args.autopilot:
        autopilot_table(args.scenario, args.runs, args.seed)
        return 0
    print(f"{args.scenario}, {args.runs} runs, seed {args.seed}"
          + (f", with {' '.join(args.set)}" if args.set else ""))
    print()
    print("| error source | rrel RMSE 10 s | rrel RMSE 15 s | ANEES mean | ANEES 10 s | "
          "ANEES 15 s | steps in 95 % band | diverged tracks | failed | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.rows:
        m = measure(args.scenario, [*args.set, *ROWS[name]], args.runs, args.seed, args.workers)
        inside = None if m["inside"] is None else 100 * m["inside"]
        print(f"| {name} | {fmt(m['rrel10'], '.4f')} | {fmt(m['rrel15'], '.4f')} | "
              f"{fmt(m['anees'], '.2f')} | {fmt(m['anees10'], '.2f')} | "
              f"{fmt(m['anees15'], '.2f')} | {fmt(inside, '.0f')} % | {m['diverged']} | "
              f"{m['failed']} | {m['wall']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
