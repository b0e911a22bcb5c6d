"""Benchmarks, each measured side by side in one run and printed as ratios.

    python scripts/bench.py tracker   # cost per update: ours vs filterpy's objects
    python scripts/bench.py batch     # encounters per second on 1 and 2 workers, efficiency
    python scripts/bench.py logging   # a run's Rerun recording against the run itself

Wall-clock numbers on shared machines are noisy: each case takes the best of several repeats,
and only ratios measured in the same run are meant to be compared.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.tracker.encounters import encounter, level_bearings  # noqa: E402
from tracker.initialisation import initial_state  # noqa: E402
from tracker.reference import FilterpyImm, FilterpyMscEkf  # noqa: E402
from tracker.track import TrackerConfig, track_batch  # noqa: E402


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_tracker(repeats, batch_runs):
    t, pu, vu, att, zt = encounter(duration=16.0)
    k = len(t)
    y1, R = level_bearings(zt, np.random.default_rng(1))
    yb, _ = level_bearings(zt, np.random.default_rng(2), n_runs=batch_runs)
    rows = []
    for name, ref_cls in (("msc-ekf", FilterpyMscEkf), ("imm", FilterpyImm)):
        cfg = TrackerConfig(filter=name)
        P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)

        def filterpy_run(ref_cls=ref_cls, P0=P0):
            ref = ref_cls(initial_state(y1[0, 0, 0], y1[0, 0, 1], 3300.0, 160.0), P0)
            for i in range(1, k):
                ref.step(t[i] - t[i - 1], vu[i - 1], pu[i] - pu[i - 1], vu[i] - vu[i - 1],
                         y1[0, i], R[i])

        def ours(y, cfg=cfg, P0=P0):
            n = y.shape[0]
            track_batch(t, y, R, np.broadcast_to(pu, (n, k, 3)), np.broadcast_to(vu, (n, k, 3)),
                        cfg, 3300.0, 160.0, P0)

        per_update = {
            "filterpy": best_of(filterpy_run, repeats) / (k - 1),
            "ours, 1 run": best_of(lambda: ours(y1), repeats) / k,
            f"ours, {batch_runs} runs batched": best_of(lambda: ours(yb), repeats)
            / (k * batch_runs),
        }
        base = per_update["filterpy"]
        for label, sec in per_update.items():
            rows.append((name, label, sec * 1e6, base / sec))
    print(f"tracker: cost per update (predict + update), {k} steps, best of {repeats}")
    print(f"{'filter':8s} {'implementation':28s} {'us/update':>10s} {'speed-up vs filterpy':>21s}")
    for name, label, us, ratio in rows:
        print(f"{name:8s} {label:28s} {us:10.2f} {ratio:20.1f}x")


def _busy(n):
    x = 0
    for i in range(n):
        x += i
    return x


def machine_ceiling(workers, n=20_000_000):
    """Efficiency of ``workers`` independent CPU-bound processes on this machine: the best any
    batch can scale to here (shared virtual CPUs often give far less than 100 %)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pool.map(_busy, [1000] * workers)  # start the workers before timing
        t0 = time.perf_counter()
        pool.map(_busy, [n])
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        pool.map(_busy, [n] * workers)
        many = time.perf_counter() - t0
    return one / many


def bench_batch(kinematic_runs, jsbsim_runs, workers_list=(1, 2)):
    """Whole batches through the CLI's path (chunks, parts on disk, merge), timed end to end,
    including starting the worker processes."""
    import tempfile

    from cosim.run import batch
    from cosim.scenario import resolve

    # JSBSim flights do not depend on the seed and are flown once per scenario and process;
    # a drawn geometry makes every run fly its own, as a Monte Carlo over geometry does.
    draw = 'sample={"geometry.az0_deg" = {dist = "uniform", low = -1, high = 1}}'
    cases = [
        ("kinematic, MSC-EKF", "thesis-A", [], kinematic_runs),
        ("kinematic, IMM", "thesis-A", ["tracker.filter=imm"], kinematic_runs),
        ("JSBSim, MSC-EKF, one flight per run", "jsbsim-A", [draw, "duration_s=12"],
         jsbsim_runs),
        ("JSBSim, MSC-EKF, shared flight", "jsbsim-A", [], kinematic_runs // 2),
    ]
    print(f"batch: encounters per second, whole batches ({batch.CHUNK_RUNS} runs per chunk)")
    print(f"{'case':38s} {'runs':>6s} " + " ".join(f"{f'{w} worker(s)':>12s}"
                                                 for w in workers_list) + "  efficiency")
    for label, name, sets, runs in cases:
        sc = resolve(name, sets)
        rates = []
        for w in workers_list:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                batch.run_batch_to_dir(sc, runs, 1, tmp, workers=w)
                rates.append(runs / (time.perf_counter() - t0))
        eff = rates[-1] / rates[0] / workers_list[-1]
        print(f"{label:38s} {runs:6d} " + " ".join(f"{r:12.1f}" for r in rates)
              + f"  {100 * eff:9.0f} %")
    ceiling = machine_ceiling(workers_list[-1])
    print(f"{'this machine: pure-CPU processes':38s} {'':6s} {'':12s} {'':12s}  "
          f"{100 * ceiling:9.0f} %  (the ceiling: {workers_list[-1]} independent busy loops "
          "against one)")


def bench_logging(repeats):
    """Cost of writing one run's .rrd (cosim.io.recording) against simulating and tracking it."""
    import tempfile

    from cosim.io.recording import write_run_recording
    from cosim.run import batch, engine
    from cosim.scenario import resolve
    from cosim.truth import jsbsim as jsbsim_truth

    print(f"logging: one run's recording against the run, best of {repeats}")
    print(f"{'scenario':10s} {'run [s]':>9s} {'recording [s]':>14s} {'recording / run':>16s}")
    for name in ("thesis-A", "jsbsim-A"):
        sc = resolve(name)
        holder = {}

        def run(sc=sc, holder=holder):
            jsbsim_truth._fly_cached.cache_clear()  # a run flies its aircraft
            enc = engine.simulate(sc, batch.run_seed(1, 0))
            holder["enc"], holder["res"] = enc, engine.track(sc, [enc])

        t_run = best_of(run, repeats)
        with tempfile.TemporaryDirectory() as tmp:
            t_rec = best_of(lambda tmp=tmp, h=holder: write_run_recording(
                f"{tmp}/run.rrd", h["enc"], h["res"], 0, recording_id="bench"), repeats)
        print(f"{name:10s} {t_run:9.3f} {t_rec:14.3f} {100 * t_rec / t_run:15.0f} %")


def bench_daa(repeats, runs=50):
    """DAA per step (tracker/daa.py: predicted CPA, p_nmac, p_lowc, alerts) against tracking
    the same chunk (a batch's unit: 50 runs of 251 steps), side by side."""
    from cosim.run import batch, engine
    from cosim.scenario import resolve
    from tracker import daa

    print(f"daa: cost per live run-step, one chunk of {runs} runs, best of {repeats}")
    print(f"{'scenario':10s} {'DAA set-up':34s} {'us/step':>8s} {'tracker us/step':>16s} "
          f"{'DAA / tracker':>14s}")
    for name in ("thesis-A", "thesis-C"):
        sc = resolve(name)
        encs = [engine.simulate(sc, batch.run_seed(1, r)) for r in range(runs)]
        holder = {}

        def track(sc=sc, encs=encs, holder=holder):
            holder["res"] = engine.track(sc, encs)

        t_track = best_of(track, repeats)
        res = holder["res"]
        steps = int(res.live.sum())
        for wc, m in (("do365-noncoop", daa.DEFAULT_SAMPLES), ("do365", daa.DEFAULT_SAMPLES),
                      ("do365-noncoop", 2 * daa.DEFAULT_SAMPLES)):
            cfg = daa.DaaConfig(well_clear=wc, samples=m)
            t_daa = best_of(lambda cfg=cfg, res=res: daa.assess(res.t, res.z, res.P, res.live,
                                                                cfg), repeats)
            label = f"{wc}, {m} samples" + (" (default)" if wc == "do365-noncoop"
                                             and m == daa.DEFAULT_SAMPLES else "")
            print(f"{name:10s} {label:34s} {t_daa / steps * 1e6:8.2f} "
                  f"{t_track / steps * 1e6:16.2f} {t_daa / t_track:13.2f}x")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=["tracker", "batch", "logging", "daa"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch-runs", type=int, default=200)
    ap.add_argument("--kinematic-runs", type=int, default=4000)
    ap.add_argument("--jsbsim-runs", type=int, default=100)
    args = ap.parse_args(argv)
    if args.what == "tracker":
        bench_tracker(args.repeats, args.batch_runs)
    elif args.what == "batch":
        bench_batch(args.kinematic_runs, args.jsbsim_runs)
    elif args.what == "logging":
        bench_logging(args.repeats)
    elif args.what == "daa":
        bench_daa(args.repeats)


if __name__ == "__main__":
    main()
