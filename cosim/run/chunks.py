"""The chunk: how a batch's runs are cut into chunks, and what a worker runs on one.

Runs are cut into chunks of consecutive indices by ``chunk_plan(scenario, runs)``, a pure
function of the scenario and the run count (never of the workers or the backend), and each chunk
is tracked as one array batch (tracker/ steps many runs at once). Chunks are sized by cost:
``CHUNK_RUNS`` runs where runs are cheap (kinematic truth, or one JSBSim flight shared by every
run in a process); where every run flies its own JSBSim flight (a sampled geometry or aircraft
setting: the flight is then most of the cost), few enough runs that the batch has about
``TARGET_CHUNKS`` chunks, so that a batch of any size keeps every worker busy.

Each run draws only from its own ``SeedSequence(seed, spawn_key=(run,))``, the run-th child of
the batch's root, so a run's numbers do not depend on how the batch was split.

``run_chunk`` simulates and tracks a chunk's runs, assembles their tables, facts and metric
sums (``ChunkResult``), and writes the Rerun recordings of the runs chosen for one (in the
process that holds the runs' arrays). A run that fails (an exception in its truth or its
tracking) is recorded with its reason and the others go on. ``check_fits`` refuses up front a
chunk that cannot fit in memory.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker import metrics
from tracker.track import MixtureSteps

from . import engine, risk
from .errors import BatchError, exception_text

CHUNK_RUNS = 50  # the most runs in a chunk
FLIGHT_CHUNK_RUNS = 8  # the most where every run flies its own JSBSim flight (1-3 s of work)
TARGET_CHUNKS = 32  # where runs fly their own flights: about this many chunks (at least half
# as many, when there are the runs), more than there are workers so that uneven runs even out
# Sampled keys that leave the JSBSim flight unchanged (see jsbsim._truth_key): the camera's
# field of view, navigation errors, tracker settings; any other gives every run its own flight.
_FLIGHT_NEUTRAL = ("tracker.", "sensor.fov_", "uav.nav_", "target.nav_")


def run_seed(seed, run):
    return np.random.SeedSequence(seed, spawn_key=(run,))


@dataclass
class ChunkResult:
    index: int
    runs: list  # run indices that succeeded, increasing
    t: np.ndarray
    columns: list  # per run: dict of per-sample columns (the run table)
    facts: list  # per run: geometry facts, end of track, initial errors, drawn values
    failed: dict = field(default_factory=dict)  # run -> reason
    sums: metrics.MetricSums | None = None  # None when no run succeeded
    arrays: dict | None = None  # z, P, live, updated, nis, mu, z_true (in-memory batches)
    worker: dict | None = None  # pid, host and seconds of the process that ran it
    lost: str | None = None  # why the chunk could not be finished (then runs is empty)
    planned: list | None = None  # a lost chunk's runs
    encounters: list | None = None  # with keep_encounters
    view: object = None
    pid: int = field(default_factory=os.getpid)  # the process that ran it (never written)
    daa_sums: object = None  # tracker.daa.DaaSums of the chunk (None when DAA is off)


@dataclass(frozen=True)
class RecordSpec:
    """Which runs of a batch get a Rerun recording, and where."""

    folder: str
    runs: frozenset = frozenset()
    failed: bool = False  # also the runs that fail (see failure_reasons)
    targets: tuple = ()  # (run, path) pairs: these runs go to exactly that path

    def path(self, run):
        for r, target in self.targets:
            if r == run:
                return Path(target)
        return Path(self.folder) / f"run-{run:06d}.rrd"


def failure_reasons(t, tracks, usable, nees_row):
    """Why a run's tracking failed, as short phrases ([] if it did not): a track diverged; a
    track ended, not for want of bearings, while bearings still came (the track was lost, not
    the target); or its NEES left the 95 % band of the per-run test
    ``tracker.metrics.run_nees_test``."""
    out = []
    for tr in tracks:
        why, end = tr["end_reason"], tr["end_s"]
        if why == "diverged":
            out.append(f"track {tr['track_id']} diverged at {end:.1f} s")
        elif why and why != "no-measurement" and np.any(usable & (t > end)):
            out.append(f"track {tr['track_id']} ended early ({why}) at {end:.1f} s while "
                       "bearings still came")
    bad = metrics.run_nees_test(nees_row)
    if bad is not None:
        k, v, lo, hi = bad
        side = "above" if v > hi else "below"
        n = int(np.isfinite(nees_row).sum())
        out.append(f"NEES {v:.3g} at {t[k]:.1f} s {side} the run's 95 % band [{lo:.3g}, "
                   f"{hi:.3g}] (chi2(6), Bonferroni over its {n} steps)")
    return out


def loop_arm(scenario, arm=None):
    """The closed-loop arm a chunk flies: ``arm`` when given (``cosim risk``'s arms), else
    "tracker" when the scenario avoids (``daa.avoid = "turn"``), else None (open loop)."""
    if arm is not None:
        return arm
    return "tracker" if scenario["daa"]["avoid"] == "turn" else None


def run_chunk(scenario, seed, runs, index=0, keep_arrays=False, record=None,
              keep_encounters=False, heartbeat=None, arm=None, progress=None) -> ChunkResult:
    """Simulate and track the given runs (a worker's unit of work); with ``record`` (a
    RecordSpec) also write the chosen runs' Rerun recordings (in this process: the run's arrays
    are here). ``keep_encounters``: also keep the runs' Encounters and the result view (to
    record a run later, in the same process). ``heartbeat()`` is called as the work goes on:
    after each run's flight, after the chunk's tracking, after each run's tables (the pool
    takes a worker whose heartbeat stops for a hung one; the closed loop beats every frame). A
    scenario that avoids, or an ``arm`` of ``closed_loop.ARMS``, flies the closed loop
    (``cosim.run.closed_loop``). ``progress(phase, done)`` says how far the chunk is, run by
    run (``PHASES``; the progress bar's, nothing else depends on it)."""
    beat = heartbeat or _no_beat
    report = progress or _no_progress
    arm = loop_arm(scenario, arm)
    if arm is not None:
        return _run_loop_chunk(scenario, seed, runs, index, keep_arrays, record,
                               keep_encounters, arm, beat, report)
    failed, encs, ok = {}, [], []
    for flown, r in enumerate(runs):
        if flown:
            report("flights", flown)
        beat()
        try:
            enc = engine.simulate(scenario, run_seed(seed, r))
            if enc.scenario["tracker"]["initial_guess"] == "thesis":
                engine.initial_guess(enc)  # refuses a guess that is not a range
            encs.append(enc)
            ok.append(r)
        except Exception as exc:  # noqa: BLE001 - a run's failure is data, not a crash
            failed[r] = exception_text(exc)
    report("flights", len(runs))
    beat()
    try:
        pairs = [(ok, encs, engine.track(scenario, encs))] if encs else []
    except Exception:  # noqa: BLE001 - isolate the failing run(s) one at a time
        pairs = []
        for r, enc in zip(ok, encs, strict=True):
            beat()
            try:
                pairs.append(([r], [enc], engine.track(scenario, [enc])))
            except Exception as exc:  # noqa: BLE001
                failed[r] = exception_text(exc)
    report("tracking", len(runs))
    beat()
    t = engine.sample_times(scenario)
    try:
        return _assemble(scenario, seed, index, t, pairs, failed, keep_arrays, record,
                         keep_encounters, beat, report=report)
    except Exception:  # noqa: BLE001 - a run whose estimate breaks the summaries (a singular
        # covariance in its NEES, say) fails alone: find it one run at a time
        good = []
        for rs, es, _ in pairs:
            for r, enc in zip(rs, es, strict=True):
                beat()
                try:
                    one = ([r], [enc], engine.track(scenario, [enc]))
                    _assemble(scenario, seed, index, t, [one], {}, False, None, False)
                    good.append(one)
                except Exception as exc:  # noqa: BLE001
                    failed[r] = exception_text(exc)
        return _assemble(scenario, seed, index, t, good, failed, keep_arrays, record,
                         keep_encounters, beat)


def _no_beat():
    pass


# A chunk's phases, in order: each run's flight, the chunk's tracking, its DAA and summaries,
# each run's tables (a closed loop flies, tracks and avoids its runs together, frame by frame:
# its "flights" count frames in runs' worth)
PHASES = ("flights", "tracking", "summaries", "tables")


def _no_progress(phase, done):
    pass


def _run_loop_chunk(scenario, seed, runs, index, keep_arrays, record, keep_encounters, arm,
                    beat, report=_no_progress):
    """A chunk flown in the closed loop: its runs fly, track and avoid together."""
    from . import closed_loop

    t = engine.sample_times(scenario)
    beats = [0]

    def frame_beat():  # after each run's start, then once a frame
        beats[0] += 1
        frames = beats[0] - len(runs)
        if frames > 0:
            report("flights", len(runs) * min(1.0, frames / len(t)))
        beat()

    try:
        loop = closed_loop.fly_chunk(scenario, [run_seed(seed, r) for r in runs], runs, arm,
                                     heartbeat=frame_beat)
    except Exception as exc:  # noqa: BLE001 - the loop's failure fails its runs
        return ChunkResult(index, [], t, [], [], {r: exception_text(exc) for r in runs})
    pairs = [(loop.runs, loop.encounters, loop.track)] if loop.runs else []
    report("tracking", len(runs))
    try:
        return _assemble(scenario, seed, index, t, pairs, loop.failed, keep_arrays, record,
                         keep_encounters, beat, loop=loop, report=report)
    except Exception as exc:  # noqa: BLE001 - runs flown together fail together
        why = exception_text(exc)
        return ChunkResult(index, [], t, [], [], {**loop.failed, **dict.fromkeys(loop.runs,
                                                                                 why)})


def _assemble(scenario, seed, index, t, pairs, failed, keep_arrays, record, keep_encounters,
              beat=_no_beat, loop=None, report=_no_progress):
    """The ChunkResult of tracked runs: run tables, facts, metric sums (and recordings); a
    closed loop's (``loop``) also its DAA as acted on and its avoidance facts and columns."""
    if not pairs:
        return ChunkResult(index, [], t, [], [], dict(sorted(failed.items())))
    keep_runs = [r for rs, _, _ in pairs for r in rs]
    keep_encs = [e for _, es, _ in pairs for e in es]
    cat = {k: np.concatenate([getattr(res, k) for _, _, res in pairs]) for k in
           ("z", "P", "live", "updated", "nis", "model_probabilities", "track_id", "model_z")}
    end_reason = [r for _, _, res in pairs for r in res.end_reason]
    end_time = np.concatenate([res.end_time for _, _, res in pairs])
    tracks = [tr for _, _, res in pairs for tr in res.tracks]
    z_true = np.stack([e.z_true for e in keep_encs])
    view = ResultView(t, cat)
    view.end_reason, view.end_time, view.tracks = end_reason, end_time, tracks
    sums = metrics.MetricSums.from_result(view, z_true)
    err = metrics.state_error(cat["z"], z_true)
    nees = metrics.nees(np.where(cat["live"][..., None], err, np.nan), cat["P"])
    components = MixtureSteps.concatenate([res.components for _, _, res in pairs],
                                          [res.z.shape[0] for _, _, res in pairs], len(t))
    daa_cfg = risk.config(scenario)
    z_d, P_d, live_d = cat["z"], cat["P"], cat["live"]
    if loop is not None:  # the estimate its DAA acted on: the track's, or the oracle's
        z_d, P_d, live_d, components = loop.estimate
    chunk_daa = None if daa_cfg is None else risk.ChunkDaa(
        daa_cfg, t, z_d, P_d, live_d, risk.truth_states(keep_encs), components)
    if loop is not None and chunk_daa is not None:
        loop.check_daa(chunk_daa.est)
    view.daa = chunk_daa  # recordings draw it
    view.loop = loop
    report("summaries", len(keep_encs) + len(failed))
    columns, facts = [], []
    for i, enc in enumerate(keep_encs):
        if i:
            report("tables", i)
        beat()
        columns.append(engine.run_table_columns(enc, view, i, nees[i]))
        f = engine.geometry_facts(enc)
        if chunk_daa is not None:
            columns[-1].update(chunk_daa.columns(i))
            f.update(chunk_daa.facts(i))
        if loop is not None:
            columns[-1].update(loop.columns[i])
            f.update(loop.facts[i])
        live_nees = nees[i][cat["live"][i] & np.isfinite(nees[i])]
        f.update(track_end=end_reason[i] or None,
                 track_end_s=None if np.isnan(end_time[i]) else float(end_time[i]),
                 tracks=len(tracks[i]),
                 diverged_tracks=sum(x["end_reason"] == "diverged" for x in tracks[i]),
                 track_list=tracks[i],
                 range_error_m=enc.range_error_m, speed_error_mps=enc.speed_error_mps,
                 mean_nees=float(live_nees.mean()) if live_nees.size else None,
                 nees_steps=int(live_nees.size),
                 **{f"drawn:{k}": v for k, v in enc.drawn.items()})
        if record is not None:
            why = ["chosen (--rrd-runs)"] if keep_runs[i] in record.runs else []
            if record.failed:
                why += failure_reasons(t, tracks[i], np.asarray(enc.valid, bool), nees[i])
            f["recording"] = f["recorded_because"] = None
            if why:
                f["recording"] = record_run(record, scenario, seed, keep_runs[i], enc, view, i)
                f["recorded_because"] = "; ".join(why)
        facts.append(f)
    arrays = dict(cat, z_true=z_true, mu=cat["model_probabilities"]) if keep_arrays else None
    result = ChunkResult(index, keep_runs, t, columns, facts, dict(sorted(failed.items())), sums,
                         arrays, daa_sums=None if chunk_daa is None else chunk_daa.sums)
    if keep_encounters:
        result.encounters, result.view = keep_encs, view
    return result


def record_run(spec, scenario, seed, run, enc, view, i):
    """Write one run's recording; a failure is reported in its facts, not raised."""
    from ..io.recording import RecordingError, recording_id, write_run_recording

    path = spec.path(run)
    try:
        write_run_recording(path, enc, view, i, recording_id=recording_id(scenario, seed, run),
                            properties={"seed": seed, "run": run})
        return str(path)
    except RecordingError as exc:
        return f"error: {exc}"


class ResultView:
    """The fields of a TrackResult that the run table, the metric sums and the recordings
    read."""

    def __init__(self, t, cat):
        self.t = t
        self.z, self.P, self.live = cat["z"], cat["P"], cat["live"]
        self.updated, self.nis = cat["updated"], cat["nis"]
        self.model_probabilities = cat["model_probabilities"]
        self.track_id = cat.get("track_id")
        self.model_z = cat.get("model_z")


def chunks(runs, size=CHUNK_RUNS):
    return [list(range(a, min(a + size, runs))) for a in range(0, runs, size)]


def flies_per_run(scenario):
    """Whether every run of a JSBSim scenario flies its own flight (a sampled key that the
    flight depends on, or a UAV that avoids on its own track); otherwise a process flies it
    once for all its runs."""
    if scenario["truth"] != "jsbsim":
        return False
    if scenario["daa"]["avoid"] == "turn":  # the UAV acts on its own track
        return True
    return any(not key.startswith(_FLIGHT_NEUTRAL) for key in scenario.get("sample", {}))


def chunk_size(scenario, runs):
    """Runs per chunk: ``CHUNK_RUNS``, or for runs that each fly their own JSBSim flight
    ``ceil(runs / TARGET_CHUNKS)``, at most ``FLIGHT_CHUNK_RUNS`` (40 runs: 20 chunks of 2).
    A pure function of (scenario, runs), unless ``COSIM_CHUNK_RUNS`` is set; a batch keeps its
    chunk size in its batch.json, which resume and merge read."""
    env = _env_chunk_runs()
    if env is not None:
        return env
    if not flies_per_run(scenario):
        return CHUNK_RUNS
    return max(1, min(FLIGHT_CHUNK_RUNS, -(-runs // TARGET_CHUNKS)))


def chunk_plan(scenario, runs):
    """The batch's chunks: lists of consecutive run indices, in order."""
    return chunks(runs, chunk_size(scenario, runs))


def _env_chunk_runs():
    """``COSIM_CHUNK_RUNS`` from the environment (None when unset): runs per chunk of a new
    batch over the rule of ``chunk_size`` (a batch keeps its size in its batch.json)."""
    text = os.environ.get("COSIM_CHUNK_RUNS", "").strip()
    if not text:
        return None
    try:
        size = int(text)
    except ValueError:
        size = 0
    if size < 1:
        raise BatchError(f"COSIM_CHUNK_RUNS: got {text!r}; allowed: an integer >= 1")
    return size


# Memory a chunk holds per run and sample time while it is tracked (estimate, covariance,
# truth, bearings, run table): 1.2-1.5 kB measured with tracemalloc for kinematic, IMM and
# JSBSim runs; rounded up. A bearings start holds a mixture: per component and sample, 412-495
# bytes more (peak RSS of a 50-run thesis-A chunk: 0.90 GB with the default 128 components,
# 2.76 GB with 512; tracemalloc 0.49 kB at 512-2048 components); rounded up.
BYTES_PER_RUN_SAMPLE = 2048
BYTES_PER_COMPONENT_SAMPLE = 512


def _physical_memory():
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_fits(scenario, runs, workers, chunk_runs):
    """Refuse up front a batch whose every run would fail: a scenario that cannot be flown yet,
    values the tracker cannot use, speeds its airframes cannot trim at, or chunks that cannot
    be held in this machine's memory at once (MemoryError in each)."""
    from ..scenario.schema import check_trackable
    from ..traffic import check_flyable as check_traffic_flyable

    check_traffic_flyable(scenario)
    check_trackable(scenario)
    check_airframes(scenario)
    k = len(engine.sample_times(scenario))
    check_memory(scenario, k, min(chunk_runs, runs), max(1, min(workers, -(-runs // chunk_runs))),
                 f"duration_s {scenario['duration_s']:g} at sensor.rate_hz "
                 f"{scenario['sensor']['rate_hz']:g} is {k} samples per run")


def mixture_components(tracker):
    """The components a track's start holds: the bearings start's mixture, else one."""
    if tracker["initial_guess"] != "bearings":
        return 1
    return tracker["mixture_ranges"] * tracker["mixture_headings"] * tracker["mixture_speeds"]


def check_memory(scenario, k, chunk_runs, parallel, samples_text,
                 allowed="fewer mixture components, a shorter duration_s, a lower "
                         "sensor.rate_hz, fewer --workers or a smaller COSIM_CHUNK_RUNS"):
    """Refuse tracking that this machine cannot hold at once: ``parallel`` chunks of
    ``chunk_runs`` runs of ``k`` samples, each run with its mixture's components (each chunk
    would fail with MemoryError, or page for hours)."""
    memory = _physical_memory()
    if not memory:
        return
    m = mixture_components(scenario["tracker"])
    per_chunk = chunk_runs * k * (BYTES_PER_RUN_SAMPLE + m * BYTES_PER_COMPONENT_SAMPLE)
    if per_chunk * parallel > memory:
        gb = 1e9
        trk = scenario["tracker"]
        mixture = (f", with a mixture of {m} components (tracker.mixture_ranges "
                   f"{trk['mixture_ranges']} x mixture_headings {trk['mixture_headings']} x "
                   f"mixture_speeds {trk['mixture_speeds']})" if m > 1 else "")
        runs = f"a chunk of {chunk_runs} runs" if chunk_runs > 1 else "a run"
        on = f", on each of {parallel} workers," if parallel > 1 else ""
        raise BatchError(
            f"{samples_text}{mixture}: {runs} needs about {per_chunk / gb:.3g} GB{on} and this "
            f"machine has {memory / gb:.1f} GB; allowed: {allowed}")


def trim_speeds(model, altitude_lo, altitude_hi):
    """(lowest, highest) true airspeed at which ``model`` trims straight and level at every
    altitude in [altitude_lo, altitude_hi] (``aircraft.TRIM_ENVELOPES``, edges interpolated;
    (inf, -inf) above its last row), or None for a model without a measured envelope."""
    from ..truth.aircraft import TRIM_ENVELOPES

    rows = TRIM_ENVELOPES.get(model)
    if rows is None:
        return None
    if altitude_hi > rows[-1][0]:
        return math.inf, -math.inf
    alts = np.array([r[0] for r in rows])
    at = np.unique(np.clip(np.concatenate([[altitude_lo, altitude_hi],
                                           alts[(alts > altitude_lo) & (alts < altitude_hi)]]),
                           alts[0], alts[-1]))
    lo = np.interp(at, alts, [r[1] for r in rows])
    hi = np.interp(at, alts, [r[2] for r in rows])
    return float(lo.max()), float(hi.min())


def check_airframes(scenario):
    """Refuse up front JSBSim runs whose airframe cannot fly the scenario's speed (fixed or
    sampled) at its altitude: each such run would fail its trim on its own. Names the key,
    the airframe and where it trims."""
    from ..scenario.schema import key_range

    if scenario["truth"] != "jsbsim":
        return
    alt_lo, alt_hi, _ = key_range(scenario, "geometry.altitude_m")
    for side in ("uav", "target"):
        key = f"geometry.{side}_speed_mps"
        model = scenario[side]["aircraft"]
        edges = trim_speeds(model, alt_lo, alt_hi)
        if edges is None:
            continue
        v_lo, v_hi, sampled = key_range(scenario, key)
        lo, hi = edges
        if lo <= v_lo and v_hi <= hi:
            continue
        alt = f"{alt_lo:g} m" if alt_lo == alt_hi else f"{alt_lo:g}-{alt_hi:g} m"
        got = (f"sample.{key}: draws {v_lo:g}-{v_hi:g} m/s" if sampled
               else f"{key}: got {v_lo:g} m/s")
        if lo <= hi:
            where, allowed = f"trims in level flight at {lo:g}-{hi:g} m/s", "speeds in that range"
        else:
            where, allowed = "does not trim in level flight", "a lower geometry.altitude_m"
        raise BatchError(f"{got}, but the {side}'s {model} {where} at {alt} "
                         f"(geometry.altitude_m); allowed: {allowed}, or another "
                         f"{side}.aircraft")
