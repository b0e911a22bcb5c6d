"""Seeded runs on local processes, merged into canonical tables and metrics.

Runs are cut into fixed chunks of ``CHUNK_RUNS`` consecutive indices, whatever the number of
workers, and each chunk is tracked as one array batch (tracker/ steps many runs at once). Each
run draws only from its own ``SeedSequence(seed, spawn_key=(run,))``, the run-th child of the
batch's root. So a run's numbers do not depend on how many workers ran the batch, and the
merged tables, sorted by run and time, are the same bytes with any ``--workers``.

Worker processes are started with the spawn method (JSBSim and Rerun objects are not fork-safe,
and spawn behaves the same on every platform). A run that fails (an exception in its truth or
its tracking) is recorded with its reason and the rest of the batch goes on.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from tracker import metrics

from . import engine

CHUNK_RUNS = 50


@dataclass
class ChunkResult:
    runs: list  # run indices that succeeded, increasing
    t: np.ndarray
    z: np.ndarray  # (n, K, 6)
    P: np.ndarray
    live: np.ndarray
    updated: np.ndarray
    nis: np.ndarray
    mu: np.ndarray
    z_true: np.ndarray
    columns: list  # per run: dict of per-sample columns (run table)
    facts: list  # per run: geometry facts and end of track
    failed: dict = field(default_factory=dict)  # run -> reason


def run_seed(seed, run):
    return np.random.SeedSequence(seed, spawn_key=(run,))


def _reason(exc):
    frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" ({os.path.basename(frame.filename)}:{frame.lineno})" if frame else ""
    return f"{type(exc).__name__}: {exc}{where}"


def run_chunk(scenario, seed, runs) -> ChunkResult:
    """Simulate and track the given runs (a worker's unit of work)."""
    failed, encs, ok = {}, [], []
    for r in runs:
        try:
            enc = engine.simulate(scenario, run_seed(seed, r))
            engine.initial_guess(enc)
            encs.append(enc)
            ok.append(r)
        except Exception as exc:  # noqa: BLE001 - a run's failure is data, not a crash
            failed[r] = _reason(exc)
    try:
        res = engine.track(scenario, encs) if encs else None
        pairs = [(ok, encs, res)]
    except Exception:  # noqa: BLE001 - isolate the failing run(s) one at a time
        pairs = []
        for r, enc in zip(ok, encs, strict=True):
            try:
                pairs.append(([r], [enc], engine.track(scenario, [enc])))
            except Exception as exc:  # noqa: BLE001
                failed[r] = _reason(exc)
    keep_runs, keep_encs, parts = [], [], []
    for rs, es, res in pairs:
        if res is None:
            continue
        keep_runs += rs
        keep_encs += es
        parts.append(res)
    t = engine.sample_times(scenario)
    if not parts:
        return empty_chunk(t, failed)
    cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in
           ("z", "P", "live", "updated", "nis", "model_probabilities")}
    end_reason = [r for p in parts for r in p.end_reason]
    end_time = np.concatenate([p.end_time for p in parts])
    z_true = np.stack([e.z_true for e in keep_encs])
    err = metrics.state_error(cat["z"], z_true)
    nees = metrics.nees(np.where(cat["live"][..., None], err, np.nan), cat["P"])
    view = _ResultView(cat)
    columns, facts = [], []
    for i, enc in enumerate(keep_encs):
        columns.append(engine.run_table_columns(enc, view, i, nees[i]))
        f = engine.geometry_facts(enc)
        f.update(track_end=end_reason[i] or None,
                 track_end_s=None if np.isnan(end_time[i]) else float(end_time[i]),
                 range_error_m=enc.range_error_m, speed_error_mps=enc.speed_error_mps,
                 **{f"drawn:{k}": v for k, v in enc.drawn.items()})
        facts.append(f)
    return ChunkResult(keep_runs, t, cat["z"], cat["P"], cat["live"], cat["updated"],
                       cat["nis"], cat["model_probabilities"], z_true, columns, facts, failed)


class _ResultView:
    """The fields of a TrackResult that the run table reads, over concatenated chunks."""

    def __init__(self, cat):
        self.z, self.P, self.live = cat["z"], cat["P"], cat["live"]
        self.updated, self.nis = cat["updated"], cat["nis"]
        self.model_probabilities = cat["model_probabilities"]


def chunks(runs, size=CHUNK_RUNS):
    return [list(range(a, min(a + size, runs))) for a in range(0, runs, size)]


def default_workers():
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


def run_batch(scenario, runs, seed, workers=None):
    """All chunks, in-process for one worker, else on spawned processes; merged by run."""
    workers = workers or default_workers()
    work = chunks(runs)
    if workers == 1 or len(work) == 1:
        results = [run_chunk(scenario, seed, c) for c in work]
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(work)), mp_context=ctx) as pool:
            futures = [pool.submit(run_chunk, scenario, seed, c) for c in work]
            results = []
            for c, fut in zip(work, futures, strict=True):
                try:
                    results.append(fut.result())
                except Exception as exc:  # noqa: BLE001 - a dead worker fails its chunk only
                    t = engine.sample_times(scenario)
                    results.append(empty_chunk(t, {r: _reason(exc) for r in c}))
    return merge(results)


def empty_chunk(t, failed):
    """A chunk none of whose runs succeeded."""
    k = len(t)
    return ChunkResult([], t, np.empty((0, k, 6)), np.empty((0, k, 6, 6)),
                       np.empty((0, k), bool), np.empty((0, k), bool), np.empty((0, k)),
                       np.empty((0, k, 1)), np.empty((0, k, 6)), [], [], failed)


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


def merge(results) -> BatchResult:
    ok = [r for r in results if r.runs]
    failed = {}
    for r in results:
        failed.update(r.failed)
    t = results[0].t
    if not ok:
        ok = [empty_chunk(t, {})]

    def cat(name):
        return np.concatenate([getattr(r, name) for r in ok])

    return BatchResult(
        [i for r in ok for i in r.runs], t, cat("z"), cat("P"), cat("live"), cat("updated"),
        cat("nis"), cat("mu"), cat("z_true"),
        [c for r in ok for c in r.columns], [f for r in ok for f in r.facts],
        dict(sorted(failed.items())),
    )
