"""Seeded runs on local processes or a cluster, streamed to disk and merged canonically.

Runs are cut into chunks of consecutive indices by ``chunk_plan(scenario, runs)``, a pure
function of the scenario and the run count (never of the workers or the backend), and each chunk
is tracked as one array batch (tracker/ steps many runs at once). Chunks are sized by cost:
``CHUNK_RUNS`` runs where runs are cheap (kinematic truth, or one JSBSim flight shared by every
run in a process); where every run flies its own JSBSim flight (a sampled geometry or aircraft
setting: the flight is then most of the cost), few enough runs that the batch has about
``TARGET_CHUNKS`` chunks, so that a batch of any size keeps every worker busy.

Each run draws only from its own ``SeedSequence(seed, spawn_key=(run,))``, the run-th
child of the batch's root. So a run's numbers do not depend on how the batch was split, and the
merged tables, sorted by run and time, are the same bytes with any ``--workers`` or backend.

``run_batch`` returns a batch in memory (one run, a study); ``run_batch_to_dir`` streams it:
each finished chunk is written at once to ``DIR/parts/`` (its rows, its per-run facts, its
metric sums), so a killed batch keeps what it finished and ``--resume`` runs only the rest.
At the end the parts are merged in chunk order into ``runs.parquet``, ``run_facts.parquet``
and ``metrics.json``, and removed.

Backends: ``processes`` (local, started with spawn: JSBSim and Rerun objects are not fork-safe,
and spawn behaves the same on every platform), ``dask`` (``--scheduler ADDRESS`` or a local
cluster) and ``ray`` (an address or a local instance); each task is a whole chunk. A run that
fails (an exception in its truth or its tracking) is recorded with its reason and the batch goes
on; a chunk whose worker died is recorded as failed runs with the worker's error.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import sys
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tracker import daa, metrics

from ..io import outputs
from . import engine, risk

CHUNK_RUNS = 50  # the most runs in a chunk
FLIGHT_CHUNK_RUNS = 8  # the most where every run flies its own JSBSim flight (1-3 s of work)
TARGET_CHUNKS = 32  # where runs fly their own flights: about this many chunks (at least half
# as many, when there are the runs), more than there are workers so that uneven runs even out
# Sampled keys that leave the JSBSim flight unchanged (see jsbsim._truth_key): the camera's
# field of view, navigation errors, tracker settings; any other gives every run its own flight.
_FLIGHT_NEUTRAL = ("tracker.", "sensor.fov_", "uav.nav_", "target.nav_")
BACKENDS = ("processes", "dask", "ray")
BATCH_FORMAT = 1


class BatchError(RuntimeError):
    """A batch that cannot go on (e.g. a --resume folder that holds another batch)."""


def run_seed(seed, run):
    return np.random.SeedSequence(seed, spawn_key=(run,))


def _reason(exc):
    frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" ({os.path.basename(frame.filename)}:{frame.lineno})" if frame else ""
    return f"{type(exc).__name__}: {exc}{where}"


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
    pid: int = field(default_factory=os.getpid)  # the process that ran it (never written)
    daa_sums: object = None  # tracker.daa.DaaSums of the chunk (None when DAA is off)


@dataclass(frozen=True)
class RecordSpec:
    """Which runs of a batch get a Rerun recording, and where."""

    folder: str
    runs: frozenset = frozenset()
    failed: bool = False  # also the runs that fail (see failure_reasons)

    def path(self, run):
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


def run_chunk(scenario, seed, runs, index=0, keep_arrays=False, record=None) -> ChunkResult:
    """Simulate and track the given runs (a worker's unit of work); with ``record`` (a
    RecordSpec) also write the chosen runs' Rerun recordings (in this process: the run's arrays
    are here)."""
    failed, encs, ok = {}, [], []
    for r in runs:
        try:
            enc = engine.simulate(scenario, run_seed(seed, r))
            if enc.scenario["tracker"]["initial_guess"] == "thesis":
                engine.initial_guess(enc)  # refuses a guess that is not a range
            encs.append(enc)
            ok.append(r)
        except Exception as exc:  # noqa: BLE001 - a run's failure is data, not a crash
            failed[r] = _reason(exc)
    try:
        pairs = [(ok, encs, engine.track(scenario, encs))] if encs else []
    except Exception:  # noqa: BLE001 - isolate the failing run(s) one at a time
        pairs = []
        for r, enc in zip(ok, encs, strict=True):
            try:
                pairs.append(([r], [enc], engine.track(scenario, [enc])))
            except Exception as exc:  # noqa: BLE001
                failed[r] = _reason(exc)
    t = engine.sample_times(scenario)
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
    view = _ResultView(t, cat)
    view.end_reason, view.end_time, view.tracks = end_reason, end_time, tracks
    sums = metrics.MetricSums.from_result(view, z_true)
    err = metrics.state_error(cat["z"], z_true)
    nees = metrics.nees(np.where(cat["live"][..., None], err, np.nan), cat["P"])
    daa_cfg = risk.config(scenario)
    chunk_daa = None if daa_cfg is None else risk.ChunkDaa(
        daa_cfg, t, cat["z"], cat["P"], cat["live"], risk.truth_states(keep_encs))
    view.daa = chunk_daa  # recordings draw it
    columns, facts = [], []
    for i, enc in enumerate(keep_encs):
        columns.append(engine.run_table_columns(enc, view, i, nees[i]))
        f = engine.geometry_facts(enc)
        if chunk_daa is not None:
            columns[-1].update(chunk_daa.columns(i))
            f.update(chunk_daa.facts(i))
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
                f["recording"] = _record(record, scenario, seed, keep_runs[i], enc, view, i)
                f["recorded_because"] = "; ".join(why)
        facts.append(f)
    arrays = dict(cat, z_true=z_true, mu=cat["model_probabilities"]) if keep_arrays else None
    return ChunkResult(index, keep_runs, t, columns, facts, dict(sorted(failed.items())), sums,
                       arrays, daa_sums=None if chunk_daa is None else chunk_daa.sums)


def _record(spec, scenario, seed, run, enc, view, i):
    """Write one run's recording; a failure is reported in its facts, not raised."""
    from ..io.recording import RecordingError, recording_id, write_run_recording

    path = spec.path(run)
    try:
        write_run_recording(path, enc, view, i, recording_id=recording_id(scenario, seed, run),
                            properties={"seed": seed, "run": run})
        return str(path)
    except RecordingError as exc:
        return f"error: {exc}"


class _ResultView:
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
    flight depends on); otherwise a process flies it once for all its runs."""
    if scenario["truth"] != "jsbsim":
        return False
    return any(not key.startswith(_FLIGHT_NEUTRAL) for key in scenario.get("sample", {}))


def chunk_size(scenario, runs):
    """Runs per chunk: ``CHUNK_RUNS``, or for runs that each fly their own JSBSim flight
    ``ceil(runs / TARGET_CHUNKS)``, at most ``FLIGHT_CHUNK_RUNS`` (40 runs: 20 chunks of 2).
    A pure function of (scenario, runs): resume and merge recompute the same plan."""
    if not flies_per_run(scenario):
        return CHUNK_RUNS
    return max(1, min(FLIGHT_CHUNK_RUNS, -(-runs // TARGET_CHUNKS)))


def chunk_plan(scenario, runs):
    """The batch's chunks: lists of consecutive run indices, in order."""
    return chunks(runs, chunk_size(scenario, runs))


def default_workers():
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


# ---------------------------------------------------------------------------- executors


def _run_chunk_task(args):
    """A worker's task. With an output folder the worker writes the chunk's part files itself
    (in parallel with the others) and returns only what the progress bar needs."""
    scenario, seed, runs, index, keep, out, record = args
    chunk = run_chunk(scenario, seed, runs, index, keep, record)
    if out is None:
        return chunk
    write_part(out, chunk)
    return ChunkResult(index, chunk.runs, chunk.t, [], [], chunk.failed, pid=chunk.pid)


def iter_chunks(scenario, seed, work, workers, backend="processes", scheduler=None,
                keep_arrays=False, out=None, record=None):
    """Yield ChunkResults as they finish (any order). ``work``: [(index, runs), ...]. With
    ``out`` each chunk's parts are written there by its worker (the folder must be reachable
    from the workers: a shared file system on a cluster)."""
    tasks = [(scenario, seed, runs, i, keep_arrays, None if out is None else str(out), record)
             for i, runs in work]
    if backend not in BACKENDS:
        raise BatchError(f"--backend: got {backend!r}; allowed: " + " | ".join(BACKENDS))
    if backend == "processes" and (workers == 1 or len(tasks) <= 1):
        for task in tasks:
            yield _run_chunk_task(task)
    elif backend == "processes":
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
            futures = {pool.submit(_run_chunk_task, task): task for task in tasks}
            for fut in as_completed(futures):
                yield _result_or_failure(fut.result, futures[fut], scenario)
    elif backend == "dask":
        yield from _iter_dask(tasks, workers, scheduler, scenario)
    else:
        yield from _iter_ray(tasks, workers, scheduler, scenario)


def _result_or_failure(get, task, scenario):
    try:
        return get()
    except Exception as exc:  # noqa: BLE001 - a dead worker fails its chunk only
        _, _, runs, index, _, out, _ = task
        chunk = ChunkResult(index, [], engine.sample_times(scenario), [], [],
                            {r: f"worker failed: {_reason(exc)}" for r in runs})
        if out is not None:  # its worker could not write the part: record the failures
            write_part(out, chunk)
        return chunk


def _iter_dask(tasks, workers, scheduler, scenario):
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise BatchError("--backend dask needs the dask extra: pip install -e '.[dask]'"
                         ) from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(_run_chunk_task, task, pure=False): task for task in tasks}
        for fut in dask_completed(list(futures)):
            yield _result_or_failure(fut.result, futures[fut], scenario)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _iter_ray(tasks, workers, address, scenario):
    try:
        import ray
    except ImportError:
        raise BatchError("--backend ray needs the ray extra: pip install -e '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(_run_chunk_task)
        pending = {remote.remote(task): task for task in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                yield _result_or_failure(lambda ref=ref: ray.get(ref), task, scenario)
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------- in memory


@dataclass
class BatchResult:
    runs: list
    t: np.ndarray
    z: np.ndarray
    P: np.ndarray
    live: np.ndarray
    updated: np.ndarray
    nis: np.ndarray
    mu: np.ndarray
    z_true: np.ndarray
    columns: list
    facts: list
    failed: dict
    track_id: np.ndarray | None = None  # (N, K)

    def track_view(self):
        """The batch as the TrackResult-like view that ``tracker.metrics`` reads."""
        return _ResultView(self.t, {"z": self.z, "P": self.P, "live": self.live,
                                    "updated": self.updated, "nis": self.nis,
                                    "model_probabilities": self.mu,
                                    "track_id": self.track_id})


def run_batch(scenario, runs, seed, workers=None, backend="processes", scheduler=None,
              record=None):
    """A batch in memory: every run's arrays, merged by run."""
    workers = workers or default_workers()
    work = list(enumerate(chunk_plan(scenario, runs)))
    results = sorted(iter_chunks(scenario, seed, work, workers, backend, scheduler,
                                 keep_arrays=True, record=record), key=lambda c: c.index)
    ok = [r for r in results if r.runs]
    failed = {k: v for r in results for k, v in r.failed.items()}
    t = results[0].t
    k = len(t)

    def cat(name, empty):
        return np.concatenate([r.arrays[name] for r in ok]) if ok else empty

    return BatchResult(
        [i for r in ok for i in r.runs], t, cat("z", np.empty((0, k, 6))),
        cat("P", np.empty((0, k, 6, 6))), cat("live", np.empty((0, k), bool)),
        cat("updated", np.empty((0, k), bool)), cat("nis", np.empty((0, k))),
        cat("mu", np.empty((0, k, 1))), cat("z_true", np.empty((0, k, 6))),
        [c for r in ok for c in r.columns], [f for r in ok for f in r.facts],
        dict(sorted(failed.items())), cat("track_id", np.empty((0, k), np.int64)),
    )


# ---------------------------------------------------------------------------- streamed to disk


def _part_paths(out, index):
    base = Path(out) / "parts" / f"chunk-{index:06d}"
    return base.with_suffix(".parquet"), base.with_suffix(".json"), base.with_suffix(".npz")


def _daa_sums_path(out, index):
    return Path(out) / "parts" / f"chunk-{index:06d}.daa.npz"


def write_part(out, chunk: ChunkResult):
    """A finished chunk's rows, facts and sums; the .json is written last and marks it done."""
    table_path, meta_path, sums_path = _part_paths(out, chunk.index)
    table_path.parent.mkdir(parents=True, exist_ok=True)
    if chunk.runs:
        outputs.write_table(table_path, outputs.runs_columns(chunk.runs, chunk.columns))
        outputs.atomic_write(sums_path, lambda tmp: chunk.sums.save(tmp), suffix=".npz")
        if chunk.daa_sums is not None:
            outputs.atomic_write(_daa_sums_path(out, chunk.index),
                                 lambda tmp: chunk.daa_sums.save(tmp), suffix=".npz")
    outputs.write_json(meta_path, {"index": chunk.index, "runs": chunk.runs,
                                   "facts": chunk.facts,
                                   "failed": {str(k): v for k, v in chunk.failed.items()}})


def finished_parts(out):
    """Indices of the chunks whose parts are complete."""
    done = set()
    for meta in (Path(out) / "parts").glob("chunk-*.json"):
        try:
            done.add(json.loads(meta.read_text())["index"])
        except (ValueError, KeyError):
            continue  # a part being written when the batch was killed: redo its chunk
    return done


def _batch_meta(scenario, runs, seed):
    return {"format": BATCH_FORMAT, "scenario": scenario, "runs": runs, "seed": seed,
            "chunk_runs": chunk_size(scenario, runs)}


def read_batch_meta(out):
    path = Path(out) / "batch.json"
    if not path.exists():
        raise BatchError(f"--resume {out}: no batch.json there; nothing to resume")
    return json.loads(path.read_text())


def run_batch_to_dir(scenario, runs, seed, out, workers=None, backend="processes",
                     scheduler=None, resume=False, progress=None, record=None):
    """Run (or finish) a batch into ``out``; returns the metrics document."""
    out = Path(out)
    workers = workers or default_workers()
    meta = _batch_meta(scenario, runs, seed)
    if resume:
        old = read_batch_meta(out)
        if old != json.loads(json.dumps(meta)):
            what = [k for k in ("scenario", "runs", "seed", "chunk_runs", "format")
                    if old.get(k) != json.loads(json.dumps(meta)).get(k)]
            raise BatchError(f"--resume {out}: the batch there differs in "
                             + ", ".join(what) + "; resume it with its own settings")
    else:
        out.mkdir(parents=True, exist_ok=True)
        if (out / "parts").exists():
            shutil.rmtree(out / "parts")
        outputs.write_json(out / "batch.json", meta)
    done = finished_parts(out) if resume else set()
    plan = chunk_plan(scenario, runs)
    work = [(i, c) for i, c in enumerate(plan) if i not in done]
    if progress is not None:
        progress.start(runs, sum(len(c) for i, c in enumerate(plan) if i in done))
    if record is not None:
        Path(record.folder).mkdir(parents=True, exist_ok=True)
    for chunk in iter_chunks(scenario, seed, work, workers, backend, scheduler, out=out,
                             record=record):
        if progress is not None:
            progress.advance(len(chunk.runs) + len(chunk.failed), len(chunk.failed))
    if progress is not None:
        progress.close()
    return merge_parts(out, scenario, runs, seed)


def merge_parts(out, scenario, runs, seed):
    """The final files from the parts, in chunk order; then the parts go."""
    out = Path(out)
    n_chunks = len(chunk_plan(scenario, runs))
    missing = sorted(set(range(n_chunks)) - finished_parts(out))
    if missing:
        raise BatchError(f"{out}: chunks {missing[:5]} not finished")
    sums, facts, ok_runs, failed, daa_sums = None, [], [], {}, None
    writer = None
    tmp_runs = out / ".runs.parquet.partial"
    try:
        for i in range(n_chunks):
            table_path, meta_path, sums_path = _part_paths(out, i)
            part = json.loads(meta_path.read_text())
            failed.update({int(k): v for k, v in part["failed"].items()})
            if not part["runs"]:
                continue
            ok_runs += part["runs"]
            facts += [{"run": r, **f} for r, f in zip(part["runs"], part["facts"], strict=True)]
            table = pq.read_table(table_path)
            if writer is None:
                writer = pq.ParquetWriter(tmp_runs, table.schema, compression=outputs.COMPRESSION)
            writer.write_table(table)
            s = metrics.MetricSums.load(sums_path)
            sums = s if sums is None else sums + s
            if _daa_sums_path(out, i).exists():
                d = daa.DaaSums.load(_daa_sums_path(out, i))
                daa_sums = d if daa_sums is None else daa_sums + d
        if writer is None:
            pq.write_table(pa.table({"run": pa.array([], pa.int64())}), tmp_runs)
        else:
            writer.close()
        os.replace(tmp_runs, out / "runs.parquet")
    finally:
        if tmp_runs.exists():
            tmp_runs.unlink()
    t = engine.sample_times(scenario)
    daa_doc = None if not scenario["daa"]["enabled"] else risk.metrics_section(
        scenario["daa"], facts, daa_sums, t, outputs.REPORT_TIMES_S)
    doc = outputs.write_batch_summary(out, sums, t, facts, dict(sorted(failed.items())),
                                      scenario, seed, runs, len(ok_runs), daa_doc)
    shutil.rmtree(out / "parts", ignore_errors=True)
    return doc


class Progress:
    """A progress bar with rate and ETA on a terminal (tqdm), silent otherwise."""

    def __init__(self, stream=None, enabled=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.bar = None
        self.failed = 0

    def start(self, total, already):
        if self.enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=already, unit="run", file=self.stream,
                            dynamic_ncols=True, smoothing=0.1)

    def advance(self, n, failed):
        if self.bar is not None:
            self.failed += failed
            if self.failed:
                self.bar.set_postfix(failed=self.failed, refresh=False)
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
