"""Seeded batches of runs, in memory or streamed to a folder; the modules of a batch:

- ``chunks``: how runs are cut into chunks (``chunk_plan``), and what a worker runs on one
  (``run_chunk``: simulate, track, assemble, record the chosen runs);
- ``pools``: where chunks run (local processes, Dask, Ray), signals, dead and hung workers;
- ``folders``: one folder, one job (the lock and claim every command takes on its ``--out``);
- ``parts``: a batch's folder: ``batch.json``, the parts its chunks leave, resume, the merge;
- ``progress``: the progress bar;
- ``errors``: how a batch ends other than done.

Each run draws only from its own ``SeedSequence(seed, spawn_key=(run,))``, so a run's numbers
do not depend on how the batch was split, and the merged tables, sorted by run and time, are the
same bytes with any ``--workers`` or backend.

``run_batch`` returns a batch in memory (one run, a study); ``run_batch_to_dir`` streams it:
each finished chunk is written at once to ``DIR/parts/`` by its worker, so a killed batch keeps
what it finished and ``--resume`` runs only the rest; at the end the parts are merged in chunk
order. This module re-exports the names other modules use from a batch.
"""

from __future__ import annotations

import contextlib
import json
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import outputs
from .chunks import (  # noqa: F401 - the batch's names, used from here
    CHUNK_RUNS,
    FLIGHT_CHUNK_RUNS,
    TARGET_CHUNKS,
    ChunkResult,
    RecordSpec,
    ResultView,
    check_fits,
    check_memory,
    chunk_plan,
    chunk_size,
    chunks,
    failure_reasons,
    flies_per_run,
    loop_arm,
    record_run,
    run_chunk,
    run_seed,
)
from .errors import BatchError, BatchIncomplete, BatchInterrupted  # noqa: F401
from .folders import FolderBusy, FolderRefused, claim_folder  # noqa: F401
from .parts import (  # noqa: F401
    BATCH_FILES,
    BATCH_FORMAT,
    batch_id,
    batch_meta,
    finished_parts,
    merge_parts,
    plan_of,
    read_batch_meta,
    record_finished,
    remove_temporaries,
    scan_parts,
)
from .pools import (  # noqa: F401
    ATTEMPTS,
    BACKENDS,
    Interrupted,
    check_backend,
    default_workers,
    interrupts_raise,
    iter_chunks,
)
from .progress import Progress  # noqa: F401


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
        return ResultView(self.t, {"z": self.z, "P": self.P, "live": self.live,
                                    "updated": self.updated, "nis": self.nis,
                                    "model_probabilities": self.mu,
                                    "track_id": self.track_id})


def run_batch(scenario, runs, seed, workers=None, backend="processes", scheduler=None,
              record=None):
    """A batch in memory: every run's arrays, merged by run."""
    workers = workers or default_workers()
    check_fits(scenario, runs, workers, chunk_size(scenario, runs))
    work = list(enumerate(chunk_plan(scenario, runs)))
    results = sorted(iter_chunks(scenario, seed, work, workers, backend, scheduler,
                                 keep_arrays=True, record=record), key=lambda c: c.index)
    lost = {r.index: (r.planned, r.lost) for r in results if r.lost}
    if lost:
        raise BatchIncomplete(None, lost, runs)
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



def run_batch_to_dir(scenario, runs, seed, out, workers=None, backend="processes",
                     scheduler=None, resume=False, progress=None, record=None,
                     overwrite=False, arm=None, within=None):
    """Run (or finish) a batch into ``out``; returns the metrics document. ``arm``: one arm
    of a risk study (``closed_loop.ARMS``), part of the batch's identity; ``within``: the
    study's Claim (its folder holds the arm's).

    The folder is claimed for the whole batch (``folders.claim_folder``): a new batch refuses
    a folder that holds another job's files (``overwrite`` replaces them) or lies inside
    another job's folder. ``resume`` checks the folder's parts against its batch.json, keeps
    the verified ones and runs the rest (missing or damaged parts). Every refusal comes before
    anything is written. Raises BatchError (bad input), folders.FolderRefused,
    BatchIncomplete (chunks that could not be finished), BatchInterrupted (SIGINT/SIGTERM)
    or outputs.OutputError (a write during the batch; the message says how to resume).
    """
    out = Path(out)
    workers = workers or default_workers()
    if resume:
        old = read_batch_meta(out)
        meta = batch_meta(scenario, runs, seed, old["chunk_runs"], arm)
        new = json.loads(json.dumps(outputs._clean(meta)))
        if old != new:
            what = [k for k in ("scenario", "runs", "seed", "format", "arm")
                    if old.get(k) != new.get(k)]
            files = sorted(k for k in set(old.get("inputs", {})) | set(new.get("inputs", {}))
                           if old.get("inputs", {}).get(k) != new.get("inputs", {}).get(k))
            what += [f"{k} (the file found now is not the one its runs read)" for k in files]
            raise BatchError(f"--resume {out}: the batch there differs in "
                             + ", ".join(what) + "; resume it with its own settings")
    else:
        meta = batch_meta(scenario, runs, seed, arm=arm)
    check_fits(scenario, runs, workers, meta["chunk_runs"])
    check_backend(backend, scheduler)
    if record is not None:
        outputs.ensure_folder(record.folder, "--rrd-dir", create=False)
    bid, plan = batch_id(meta), plan_of(meta)
    what = f"{scenario['name']}, {runs} runs, seed {seed}"
    with claim_folder(out, "batch", bid, what, overwrite=overwrite, resume=resume,
                      resumable=True, flag="--resume" if resume else "--out",
                      within=within) as claim, \
            interrupts_raise():
        done = {}
        try:
            if resume:
                found = claim.found
                said = found is not None and not found.legacy and found.state == "complete"
                if (out / "metrics.json").exists() and (said or not (out / "parts").exists()):
                    if record is not None:
                        raise BatchError(f"--resume {out}: the batch is complete; its runs "
                                         "cannot be recorded on resume (run them again in a "
                                         "new batch with --rrd-dir)")
                    claim.finish()
                    return json.loads((out / "metrics.json").read_text())
            else:
                outputs.write_json(out / "batch.json", meta)
            if record is not None:
                claim.make_folder(record.folder, "--rrd-dir")
            try:
                if resume:
                    remove_temporaries(out)
                    done, _bad = scan_parts(out, bid, plan)
                    if record is not None:
                        record_finished(out, scenario, seed, record, done, plan, arm)
                work = [(i, c) for i, c in enumerate(plan) if i not in done]
                if progress is not None:
                    progress.start(runs, sum(len(plan[i]) for i in done))
                lost = {}
                gen = iter_chunks(scenario, seed, work, workers, backend, scheduler, out=out,
                                  record=record, batch_id=bid, arm=arm,
                                  on_progress=None if progress is None else progress.running)
                with contextlib.closing(gen):
                    for chunk in gen:
                        if chunk.lost:
                            lost[chunk.index] = (chunk.planned, chunk.lost)
                            continue
                        done[chunk.index] = chunk
                        if progress is not None:
                            progress.advance(len(chunk.runs) + len(chunk.failed),
                                             len(chunk.failed))
                if progress is not None:
                    progress.close()
                if lost:
                    raise BatchIncomplete(out, lost, runs)
                doc = merge_parts(out, scenario, runs, seed, meta)
                claim.finish()
                return doc
            except outputs.UnusableFolder:
                raise
            except outputs.OutputError as exc:  # during the batch: what finished is kept
                raise outputs.OutputError(exc.path, f"{exc.cause}; the finished chunks are "
                                          f"kept: resume with: cosim batch --resume {out}"
                                          ) from None
        except Interrupted as exc:
            for s in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C must not cut this
                signal.signal(s, signal.SIG_IGN)
            if progress is not None:
                progress.close()
            try:  # the workers are gone: count what they left on disk
                done = scan_parts(out, bid, plan)[0]
            except BatchError:
                pass
            kept = [i for i in range(len(plan)) if i in done]
            raise BatchInterrupted(exc.signum, out, len(kept), len(plan),
                                   sum(len(plan[i]) for i in kept), runs) from None

