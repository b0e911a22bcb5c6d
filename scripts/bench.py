"""Benchmarks, each measured side by side in one run and printed as ratios.

    python scripts/bench.py encounter # the JSBSim encounter, tracked, in the closed loop and
                                      # in every arm of a risk study, against bare JSBSim
    python scripts/bench.py autopilot # our XML autopilot against a Python skeleton of one
    python scripts/bench.py tracker   # cost per update: ours vs filterpy's objects
    python scripts/bench.py batch     # encounters per second on 1 and 2 workers, efficiency
    python scripts/bench.py logging   # a run's Rerun recording against the run itself
    python scripts/bench.py daa       # DAA risk per step against the tracker's

Wall-clock numbers on shared machines are noisy: each case takes the best of several repeats,
and only ratios measured in the same run are meant to be compared. ``--quick`` runs each once
on a few runs: a smoke test of the script (its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.tracker.encounters import encounter, level_bearings  # noqa: E402
from tracker.initialisation import initial_state  # noqa: E402
from tracker.prior import BearingsPrior  # noqa: E402
from tracker.reference import FilterpyImm, FilterpyMscEkf  # noqa: E402
from tracker.track import BearingsStart, HeadOnStart, TrackerConfig, track_batch  # noqa: E402


@functools.lru_cache(maxsize=1)
def _scratch_dir():
    """A folder for what stock JSBSim models write (removed when the benchmark exits)."""
    import atexit
    import shutil
    import tempfile

    path = tempfile.mkdtemp(prefix="cosim-bench-")
    atexit.register(shutil.rmtree, path, True)
    return path


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_tracker(repeats, batch_runs, duration_s=16.0):
    """Cost per update (predict + update) of ours against the lean filterpy assembly
    (tracker.reference: filterpy's ExtendedKalmanFilter / IMMEstimator on our models, the
    motion model built once per step), one run and ``batch_runs`` runs, side by side. Both
    sides run the same filter: the default MSC-EKF, the default IMM (seven models, their own
    process noise and the sojourn-time transition at the grid's step) and, as extra rows, the
    thesis's three-model IMM. "1 run" is the user's path: ``track_batch`` of one run (the
    compiled filters, ``tracker.single``), track rules included."""
    t, pu, vu, att, zt = encounter(duration=duration_s)
    k = len(t)
    y1, R = level_bearings(zt, np.random.default_rng(1))
    yb, _ = level_bearings(zt, np.random.default_rng(2), n_runs=batch_runs)
    z0 = initial_state(y1[0, 0, 0], y1[0, 0, 1], 3300.0, 160.0)
    dt = float(t[1] - t[0])
    cases = (
        ("msc-ekf", TrackerConfig(filter="msc-ekf"),
         lambda cfg, P0: FilterpyMscEkf(z0, P0, cfg.sigma_q)),
        ("imm", TrackerConfig(filter="imm"),
         lambda cfg, P0: FilterpyImm.from_imm(cfg.make_filter(), z0, P0, dt)),
        ("imm-thesis", TrackerConfig(filter="imm", imm_models="thesis"),
         lambda cfg, P0: FilterpyImm(z0, P0, cfg.sigma_q)),
    )
    rows, speedups, first = [], {}, {}
    for name, cfg, make_ref in cases:
        P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)

        def filterpy_run(cfg=cfg, P0=P0, make_ref=make_ref):
            ref = make_ref(cfg, P0)
            for i in range(1, k):
                ref.step(t[i] - t[i - 1], vu[i - 1], pu[i] - pu[i - 1], vu[i] - vu[i - 1],
                         y1[0, i], R[i])

        def ours(y, cfg=cfg, P0=P0):
            n = y.shape[0]
            track_batch(t, y, R, np.broadcast_to(pu, (n, k, 3)), np.broadcast_to(vu, (n, k, 3)),
                        cfg, 3300.0, 160.0, P0)

        t0 = time.perf_counter()
        ours(y1)  # the first single run in this process: numba's import, the cached code loaded
        first[name] = time.perf_counter() - t0
        per_update = {
            "filterpy": best_of(filterpy_run, repeats) / (k - 1),
            "1 run": best_of(lambda: ours(y1), repeats) / k,
            f"{batch_runs} runs": best_of(lambda: ours(yb), repeats) / (k * batch_runs),
        }
        base = per_update["filterpy"]
        for label, sec in per_update.items():
            rows.append((name, label, sec * 1e6, base / sec))
            if label != "filterpy":
                speedups[f"{name} {label} / filterpy"] = base / sec
    print(f"tracker: cost per update (predict + update), {k} steps, best of {repeats}; "
          "filterpy = the lean filterpy assembly (motion model once per step), same models")
    print(f"{'filter':10s} {'implementation':16s} {'us/update':>10s} "
          f"{'times faster than filterpy':>27s}")
    for name, label, us, ratio in rows:
        print(f"{name:10s} {label:16s} {us:10.2f} {ratio:26.1f}x")
    print("first single run in the process [s]: "
          + ", ".join(f"{name} {sec:.2f}" for name, sec in first.items())
          + " (numba's import and the compiled code loaded from its cache)")
    for runs in ("1 run", f"{batch_runs} runs"):
        for name in ("msc-ekf", "imm"):
            print(f"{name} {runs} / filterpy: {speedups[f'{name} {runs} / filterpy']:.1f}")
    bench_default_tracker(repeats, batch_runs, t, pu, vu, y1, yb, R)
    bench_reference_pf(repeats, None if duration_s >= 16.0 else duration_s)


def bench_default_tracker(repeats, batch_runs, t, pu, vu, y1, yb, R):
    """The product's default tracker (a track from the bearings alone: the mixture bank of
    MSC-EKFs from the bearings-only prior) against today's IMM (seven models from a head-on
    start with P1 at the guess), the same bearings side by side; "1 run" is track_batch of
    one run (both compiled)."""
    k = len(t)
    imm_cfg = TrackerConfig(filter="imm")
    default_cfg = TrackerConfig()
    prior = default_cfg.bearings_prior()
    # the encounter's intruder flies 100 m/s: the prior a user of it states covers that
    prior = BearingsPrior(prior.range_m, (20.0, 120.0), prior.climb_sigma_mps)

    def run(cfg, y, default):
        n = y.shape[0]
        start = (BearingsStart(prior, cfg.mixture_cells()) if default
                 else HeadOnStart(np.full(n, 3300.0), np.full(n, 160.0), cfg))
        track_batch(t, y, R, np.broadcast_to(pu, (n, k, 3)), np.broadcast_to(vu, (n, k, 3)),
                    cfg, start=start)

    for y in (y1, yb):  # the compiled code loaded before timing
        run(default_cfg, y[:1], True)
        run(imm_cfg, y[:1], False)
    ratios = {}
    for label, y in (("1 run", y1), (f"{batch_runs} runs", yb)):
        pairs = []
        for _ in range(repeats):  # side by side, alternating
            a = best_of(lambda y=y: run(default_cfg, y, True), 1)
            b = best_of(lambda y=y: run(imm_cfg, y, False), 1)
            pairs.append(a / b)
        ratios[label] = float(np.median(pairs))
    for label, r in ratios.items():
        print(f"default {label} / imm {label}: {r:.2f}")


def bench_reference_pf(repeats, duration_s=None):
    """The particle reference (``tracker.particle``, its default particle count) against the
    product's default track (the compiled single-run path) on one thesis-A run (cut to
    ``duration_s`` when given), the same tracker inputs, side by side: the median of the
    per-repetition ratios of their wall times."""
    from cosim.run import batch, engine
    from cosim.run.particle import DEFAULT_PARTICLES, reference_seed, tracker_inputs
    from cosim.scenario import resolve
    from tracker.particle import particle_reference

    sc = resolve("thesis-A", [] if duration_s is None else [f"duration_s={duration_s!r}"])
    enc = engine.simulate(sc, batch.run_seed(1, 0))
    t, y, R, pos, vel, sigma_q = tracker_inputs(sc, enc)
    prior = engine.tracker_config(sc).bearings_prior()

    def reference():
        particle_reference(t, y, R, pos, vel, prior, sigma_q, DEFAULT_PARTICLES,
                           reference_seed(1, 0))

    def default():
        engine.track(sc, [enc])

    reference()  # the compiled code loaded before timing
    default()
    ratios = [best_of(reference, 1) / best_of(default, 1) for _ in range(repeats)]
    print(f"reference-pf 1 run / default 1 run: {float(np.median(ratios)):.1f}")


def bare_jsbsim(scenario):
    """What JSBSim itself costs for the scenario's flight: both stock models (no autopilot)
    loaded, put at the scenario's initial conditions, trimmed, and stepped in lockstep for the
    whole encounter, with no property read."""
    import math

    import jsbsim

    from cosim.truth.aircraft import FT, RATE_HZ
    from cosim.truth.aircraft_folder import jsbsim_log_captured
    from cosim.truth.kinematic import target_start

    g = scenario["geometry"]
    heading = math.radians(g["uav_heading_deg"])
    rel_p0, v_tgt0 = target_start(g["range_m"], math.radians(g["az0_deg"]),
                                  math.radians(g["el0_deg"]), math.radians(g["alpha_deg"]),
                                  math.radians(g["beta_deg"]), g["target_speed_mps"], heading)
    lat0, lon0 = math.radians(g["origin_lat_deg"]), math.radians(g["origin_lon_deg"])
    conditions = [
        (scenario["uav"]["aircraft"], g["uav_speed_mps"], heading, 0.0, 0.0, 0.0,
         g["altitude_m"]),
        (scenario["target"]["aircraft"], float(np.linalg.norm(v_tgt0)),
         math.atan2(v_tgt0[1], v_tgt0[0]),
         math.atan2(-v_tgt0[2], math.hypot(v_tgt0[0], v_tgt0[1])),
         rel_p0[0], rel_p0[1], g["altitude_m"] - rel_p0[2]),
    ]
    fdms = []
    with jsbsim_log_captured():
        for model, speed, psi, gamma, north, east, alt in conditions:
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            fdm.set_output_path(_scratch_dir())  # the stock c172x opens a CSV log at load
            fdm.load_model(model)
            fdm.disable_output()
            fdm.set_dt(1.0 / RATE_HZ)
            fdm["ic/lat-geod-rad"] = lat0 + north / 6.371e6
            fdm["ic/long-gc-rad"] = lon0 + east / (6.371e6 * math.cos(lat0))
            fdm["ic/h-sl-ft"] = alt / FT
            fdm["ic/psi-true-rad"] = psi % (2.0 * math.pi)
            fdm["ic/vt-fps"] = speed / FT
            fdm["ic/gamma-rad"] = gamma
            if model == "t6texan2":  # gear up, as ours flies
                fdm["gear/gear-cmd-norm"] = 0.0
                fdm["gear/gear-pos-norm"] = 0.0
            fdm.run_ic()
            fdm["propulsion/set-running"] = -1
            fdm.do_trim(1)
            fdms.append(fdm)
    runs = [fdm.run for fdm in fdms]
    for _ in range(round(scenario["duration_s"] * RATE_HZ)):
        for run in runs:
            run()


def bench_encounter(repeats, warm_up=True, quick=False):
    """The JSBSim encounter (jsbsim-A, 25 s, both aircraft at 120 Hz) against bare JSBSim, each
    repetition a new geometry (the target's initial bearing moved by a few hundredths of a
    degree) so that no flight is reused; the cases alternate within each repetition, and the
    ratios are the medians of the per-repetition ratios. "risk-encounter": one encounter of
    a ``cosim risk daa-risk`` study, every arm of the study flown by the worker's chunk
    function (its run tables, facts and DAA outputs included), against bare JSBSim on that
    encounter's drawn geometry; each repetition the study's next run (seed 1)."""
    from cosim.run import batch, chunks, engine, risk_study
    from cosim.run import closed_loop as closed_loop_mod
    from cosim.scenario import resolve
    from cosim.truth import jsbsim as jsbsim_truth

    base = resolve("jsbsim-A")
    geometries = iter(np.linspace(-0.5, 0.5, 8 * (repeats + 1) + 1))

    def fresh(filter_name="msc-ekf"):
        sc = resolve("jsbsim-A", [f"geometry.az0_deg={float(next(geometries))!r}",
                                  f"tracker.filter=\"{filter_name}\""])
        return sc

    def flight():
        jsbsim_truth.fly(fresh())

    def tracked(filter_name):
        def run():
            sc = fresh(filter_name)
            enc = engine.simulate(sc, batch.run_seed(1, 0))
            engine.initial_guess(enc)
            engine.track(sc, [enc])
        return run

    def fresh_loop():
        # A collision course (jsbsim-C's geometry, the bearing moved a little each time) that the
        # UAV avoids on its own track
        return resolve("jsbsim-C", [f"geometry.az0_deg={float(next(geometries))!r}",
                                    "daa.avoid=\"turn\""])

    def closed_loop():
        sc = fresh_loop()
        loop = closed_loop_mod.fly_chunk(sc, [batch.run_seed(1, 0)], [0], "tracker")
        if loop.facts[0]["avoid_start_s"] is None:
            raise RuntimeError("the closed-loop case did not avoid")

    def guidance_off():  # the same loop without its guidance: what the loop costs but bands
        closed_loop_mod.fly_chunk(fresh_loop(), [batch.run_seed(1, 0)], [0], "unmitigated")

    # --quick: a 10 s encounter (its closest approach moved inside it)
    risk = resolve("daa-risk", ["duration_s=10", "geometry.t_cpa_s=7",
                                'sample={"geometry.t_cpa_s" = {dist = "uniform", low = 6.0, '
                                'high = 8.0}}'] if quick else [])
    risk_runs = iter(range(10 ** 6))
    risk_run = {}

    def risk_encounter():
        r = risk_run["run"] = next(risk_runs)
        for arm in risk_study.ARMS:
            out = chunks.run_chunk(risk, 1, [r], arm=arm)
            if out.failed:
                raise RuntimeError(f"daa-risk run {r}, arm {arm}: {out.failed}")

    def bare_risk():
        n_k = len(engine.sample_times(risk))
        drawn = closed_loop_mod.run_draws(risk, batch.run_seed(1, risk_run["run"]), n_k)
        bare_jsbsim(drawn.scenario)

    cases = {
        "bare-jsbsim": lambda: bare_jsbsim(fresh()),
        "encounter": flight,
        "tracked-msc-ekf": tracked("msc-ekf"),
        "tracked-imm": tracked("imm"),
        "closed-loop": closed_loop,
        "closed-loop-off": guidance_off,
        "bare-jsbsim-closed": lambda: bare_jsbsim(fresh_loop()),
        "risk-encounter": risk_encounter,
        "bare-jsbsim-risk": bare_risk,
    }
    for fn in cases.values() if warm_up else ():  # imports, the model XML, first loads
        fn()
    times = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    print(f"encounter: {base['name']}, {base['duration_s']:g} s, both aircraft at 120 Hz, "
          f"{repeats} repetitions, a new geometry each; closed-loop: jsbsim-C's collision "
          "course avoided on the track (tracker, DAA and guidance at 10 Hz, the UAV flown in "
          "the loop; -off: the same loop with its guidance off) against bare JSBSim on its "
          "geometry; risk-encounter: a daa-risk "
          f"encounter ({risk['duration_s']:g} s) in each arm of the study "
          f"({', '.join(risk_study.ARMS)}) against bare JSBSim on its geometry")
    print(f"{'case':18s} {'median [ms]':>12s} {'paired median / bare':>21s}")
    ratios = {}
    reference = {"closed-loop": "bare-jsbsim-closed", "closed-loop-off": "bare-jsbsim-closed",
                 "risk-encounter": "bare-jsbsim-risk", "bare-jsbsim-risk": "bare-jsbsim-risk"}
    for name, ts in times.items():
        ref = np.array(times[reference.get(name, "bare-jsbsim")])
        ratios[name] = float(np.median(np.array(ts) / ref))
        print(f"{name:18s} {1e3 * np.median(ts):12.1f} {ratios[name]:21.2f}")
    for name in ("encounter", "tracked-msc-ekf", "tracked-imm"):
        print(f"{name}/bare-jsbsim: {ratios[name]:.2f}")
    print(f"closed-loop/bare-jsbsim: {ratios['closed-loop']:.2f}")
    print(f"risk-encounter/bare-jsbsim: {ratios['risk-encounter']:.2f}")


def bench_autopilot(repeats, frames=3000):
    """Is the autopilot cheapest in JSBSim's XML? The stock c172x stepped 3000 frames bare, with
    a Python skeleton of an autopilot (12 property-node reads, 4 writes and about 60 float
    operations a frame: less than the real laws with their servos, limits and integrator
    triggers), and ours (the XML system), medians of ``repeats`` alternated repetitions."""
    import math

    import jsbsim

    from cosim.truth.aircraft import FT, Aircraft, Geodetic
    from cosim.truth.aircraft_folder import jsbsim_log_captured

    origin = Geodetic(math.radians(58.41), math.radians(15.62), 0.0)
    reads = ("attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
             "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
             "aero/beta-rad", "velocities/vtrue-fps", "position/h-sl-ft",
             "flight-path/psi-gt-rad", "velocities/h-dot-fps", "accelerations/n-pilot-z-norm")
    writes = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
              "fcs/throttle-cmd-norm")

    def stock():
        with jsbsim_log_captured():
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            fdm.set_output_path(_scratch_dir())  # the stock c172x opens a CSV log at load
            fdm.load_model("c172x")
            fdm.disable_output()
            fdm.set_dt(1.0 / 120)
            fdm["ic/lat-geod-rad"], fdm["ic/long-gc-rad"] = origin.lat_rad, origin.lon_rad
            fdm["ic/h-sl-ft"], fdm["ic/vt-fps"] = 1000.0 / FT, 50.0 / FT
            fdm.run_ic()
            fdm["propulsion/set-running"] = -1
            fdm.do_trim(1)
        return fdm

    def bare():
        run = stock().run
        t0 = time.perf_counter()
        for _ in range(frames):
            run()
        return time.perf_counter() - t0

    def skeleton():
        fdm = stock()
        pm = fdm.get_property_manager()
        r = [pm.get_node(n, False).get_double_value for n in reads]
        w0, w1, w2, w3 = (pm.get_node(n, False).set_double_value for n in writes)
        run = fdm.run
        i1 = i2 = i3 = i4 = 0.0
        t0 = time.perf_counter()
        for _ in range(frames):
            phi, th, _, p, q, yr, b, v, _, _, hd, nz = (read() for read in r)
            e1 = -phi
            i1 += e1 * 0.0083
            ail = min(max(0.5 * e1 + 0.1 * i1 - 0.05 * p, -1.0), 1.0)
            e2 = -hd
            i2 += e2 * 0.0083
            e3 = 0.01 * e2 + 0.002 * i2 - th
            i3 += e3 * 0.0083
            elev = min(max(-(0.8 * e3 + 0.2 * i3 - 0.1 * q + 0.05 * (nz - 1.0)), -1.0), 1.0)
            rud = min(max(0.3 * b + 0.05 * yr + 0.1 * ail, -1.0), 1.0)
            e4 = 164.0 - v
            i4 += e4 * 0.0083
            thr = min(max(0.6 + 0.01 * e4 + 0.001 * i4, 0.0), 1.0)
            # the commands are written, scaled to nothing: the stock aircraft flies trimmed
            w0(0.0 * ail)
            w1(0.0 * elev)
            w2(0.0 * rud)
            w3(0.6 + 0.0 * thr)
            run()
        return time.perf_counter() - t0

    def ours():
        run = Aircraft("c172x", origin=origin, airspeed_mps=50.0,
                       start_ned_m=(0.0, 0.0, -1000.0)).run_frame
        t0 = time.perf_counter()
        for _ in range(frames):
            run()
        return time.perf_counter() - t0

    cases = {"bare c172x": bare, "Python skeleton": skeleton, "our XML autopilot": ours}
    times = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            times[name].append(fn())
    print(f"autopilot: the stock c172x, {frames} frames at 120 Hz, medians of {repeats}")
    for name, ts in times.items():
        print(f"{name:18s} {np.median(ts) * 1e6 / frames:6.2f} us/frame")
    extra = {n: np.median(times[n]) - np.median(times["bare c172x"]) for n in cases}
    print(f"python-skeleton/xml-autopilot (cost beyond bare): "
          f"{extra['Python skeleton'] / extra['our XML autopilot']:.2f}")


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


def bench_batch(kinematic_runs, jsbsim_runs, workers_list=(1, 2), ceiling_loops=20_000_000,
                quick=False):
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
        ("JSBSim, IMM, one flight per run, 25 s", "jsbsim-A", [draw, "tracker.filter=imm"],
         jsbsim_runs),
        ("JSBSim, MSC-EKF, shared flight", "jsbsim-A", [], kinematic_runs // 2),
    ]
    if quick:  # one case: the pool, the parts and the merge, end to end
        cases = cases[:1]
    print("batch: encounters per second, whole batches (chunks by batch.chunk_plan: "
          f"{batch.CHUNK_RUNS} runs, or ceil(runs / {batch.TARGET_CHUNKS}) up to "
          f"{batch.FLIGHT_CHUNK_RUNS} where each run flies its own flight)")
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
    ceiling = machine_ceiling(workers_list[-1], ceiling_loops)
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

    print(f"daa: cost per live run-step, one chunk of {runs} runs, best of {repeats}; the DAA "
          "of the track's mixture (the product's) or of its mean alone, with the compiled "
          "kernel (tracker.daa_compiled) or the numpy one")
    print(f"{'scenario':10s} {'DAA set-up (volume, samples, of, kernel)':44s} {'us/step':>8s} "
          f"{'tracker us/step':>16s} {'DAA / tracker':>14s}")
    for name in ("thesis-A", "thesis-C"):
        sc = resolve(name)
        encs = [engine.simulate(sc, batch.run_seed(1, r)) for r in range(runs)]
        holder = {}

        def track(sc=sc, encs=encs, holder=holder):
            holder["res"] = engine.track(sc, encs)

        t_track = best_of(track, repeats)
        res = holder["res"]
        steps = int(res.live.sum())
        default = daa.DaaConfig()
        for wc, m, comps, kernel in (
                ("do365-noncoop", daa.DEFAULT_SAMPLES, True, "compiled"),
                ("do365-noncoop", daa.DEFAULT_SAMPLES, True, "numpy"),
                ("do365-noncoop", daa.DEFAULT_SAMPLES, False, "compiled"),
                ("do365-noncoop", daa.DEFAULT_SAMPLES, False, "numpy"),
                ("do365", daa.DEFAULT_SAMPLES, False, "compiled"),
                ("do365-noncoop", 2 * daa.DEFAULT_SAMPLES, False, "compiled")):
            cfg = daa.DaaConfig(well_clear=wc, samples=m)
            parts = res.components if comps else None
            saved = daa._COMPILED
            if kernel == "numpy":
                daa._COMPILED = False
            try:
                t_daa = best_of(lambda cfg=cfg, res=res, parts=parts: daa.assess(
                    res.t, res.z, res.P, res.live, cfg, parts), repeats)
            finally:
                daa._COMPILED = saved
            label = (f"{wc}, {m}, {'mixture' if comps else 'its mean'}, {kernel}"
                     + (" (default)" if cfg == default and comps and kernel == "compiled"
                        else ""))
            print(f"{name:10s} {label:44s} {t_daa / steps * 1e6:8.2f} "
                  f"{t_track / steps * 1e6:16.2f} {t_daa / t_track:13.2f}x")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=["encounter", "autopilot", "tracker", "batch", "logging",
                                     "daa"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch-runs", type=int, default=200)
    ap.add_argument("--kinematic-runs", type=int, default=4000)
    ap.add_argument("--jsbsim-runs", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="one repeat, a few runs: a smoke test")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats, args.batch_runs, args.kinematic_runs, args.jsbsim_runs = 1, 4, 8, 2
    if args.what == "encounter":
        bench_encounter(args.repeats if args.repeats != 5 else 15, warm_up=not args.quick,
                        quick=args.quick)
    elif args.what == "autopilot":
        bench_autopilot(args.repeats if args.repeats != 5 else 7, 300 if args.quick else 3000)
    elif args.what == "tracker":
        bench_tracker(args.repeats, args.batch_runs, 4.0 if args.quick else 16.0)
    elif args.what == "batch":
        bench_batch(args.kinematic_runs, args.jsbsim_runs,
                    ceiling_loops=2_000_000 if args.quick else 20_000_000, quick=args.quick)
    elif args.what == "logging":
        bench_logging(args.repeats)
    elif args.what == "daa":
        bench_daa(args.repeats, runs=4 if args.quick else 50)


if __name__ == "__main__":
    main()
