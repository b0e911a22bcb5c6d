"""The toolkit from Python: one encounter, a seeded batch, the track of a recorded file and a
risk study, each returned as its tables (``pyarrow.Table``) and summaries (dicts): the same
numbers as the ``cosim`` command (``cosim run``, ``batch``, ``track``, ``risk``), through the
same checks (a bad key raises ``ScenarioError`` naming it, a batch too large for the machine
``BatchError``, a bad record ``RecordError``).

A batch and a risk study start worker processes (spawn): a script that calls them needs the
``if __name__ == "__main__":`` guard, or each worker runs the script again and the pool
breaks (``BrokenProcessPool``).

    from cosim import api

    if __name__ == "__main__":
        one = api.run("thesis-A", seed=1)             # one.table, one.record, one.summary
        many = api.batch("thesis-A", runs=30, seed=1)  # many.runs, many.facts, many.metrics
        mine = api.track(one.record)                   # mine.table, mine.summary
        study = api.risk("daa-risk", runs=20, seed=1)  # study.summary (risk.json), study.facts
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tracker.records import BearingRecord, load_record, record_columns, record_from_columns

from .io import outputs
from .run import batch as batch_mod
from .scenario import resolve


class RunFailed(RuntimeError):
    """The encounter could not be flown or tracked (an aircraft that does not trim, say)."""


@dataclass
class Run:
    """One encounter: ``table`` (run.parquet's columns, one row per sample), ``record``
    (record.parquet's: the bearings and navigation the tracker was given, ``track``'s
    input), ``summary`` (summary.json)."""

    table: pa.Table
    record: pa.Table
    summary: dict
    result: object = field(repr=False, default=None)  # the run's ChunkResult (recordings)


@dataclass
class Batch:
    """A seeded batch: ``runs`` (runs.parquet), ``facts`` (run_facts.parquet, a row per run),
    ``metrics`` (metrics.json); ``folder``, where its files are (None: they were removed)."""

    runs: pa.Table
    facts: pa.Table
    metrics: dict
    folder: Path | None


@dataclass
class Track:
    """A record's track: ``table`` (track.parquet), ``summary`` (summary.json)."""

    table: pa.Table
    summary: dict
    result: object = field(repr=False, default=None)  # the TrackResult (recordings)


@dataclass
class Risk:
    """A risk study: ``summary`` (risk.json: the ratios, their CIs and counts), ``facts``
    (each arm's run_facts.parquet: "unmitigated", "tracker", "oracle"); ``folder``."""

    summary: dict
    facts: dict
    folder: Path | None


def scenario_of(scenario, overrides=()):
    """A resolved scenario: a built-in name or a TOML file with ``overrides`` ("KEY=VALUE"
    strings, as ``--set``), or a scenario already resolved (a dict, used as it is)."""
    if isinstance(scenario, dict):
        if overrides:
            raise ValueError("overrides: allowed only with a scenario name or file")
        return scenario
    return resolve(str(scenario), list(overrides))


def _seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: got {seed!r}; allowed: an integer >= 0")
    return seed


def run_outputs(sc, seed):
    """The files of one encounter (``cosim run``'s): (result, run table columns, record
    columns, summary). Raises RunFailed."""
    batch_mod.check_fits(sc, 1, 1, 1)
    result = batch_mod.run_chunk(sc, seed, [0], keep_arrays=True, keep_encounters=True)
    if result.failed:
        raise RunFailed(f"the run failed: {result.failed[0]}")
    return (result, result.columns[0], record_columns(result.encounters[0].record()),
            outputs.run_summary(result, sc, seed))


def run(scenario, seed=0, overrides=()) -> Run:
    """Simulate and track one encounter (run 0 of a batch with this seed)."""
    result, table, record, summary = run_outputs(scenario_of(scenario, overrides), _seed(seed))
    return Run(_table(table), _table(record), json.loads(json.dumps(outputs._clean(summary))),
               result)


def batch(scenario, runs, seed=0, overrides=(), workers=None, backend="processes",
          out=None) -> Batch:
    """A seeded batch of ``runs`` encounters on ``workers`` processes (default: all cores) or
    a Dask or Ray ``backend``; its files go to ``out`` (a folder it claims as ``cosim batch
    --out`` does), or to a temporary folder removed once its tables are read."""
    sc = scenario_of(scenario, overrides)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"runs: got {runs!r}; allowed: an integer >= 1")
    workers = workers or batch_mod.default_workers()
    with _folder(out) as folder:
        batch_mod.run_batch_to_dir(sc, runs, _seed(seed), folder, workers, backend)
        return Batch(pq.read_table(folder / "runs.parquet"),
                     pq.read_table(folder / "run_facts.parquet"),
                     json.loads((folder / "metrics.json").read_text()),
                     None if out is None else folder)


def track_outputs(record, sc, init_range_m=None, init_closing_speed_mps=None, source="record",
                  scenario_name=None):
    """``cosim track``'s outputs of a BearingRecord: (TrackResult, table columns, summary)."""
    from .run import tracking

    tracking.check_start(sc, init_range_m, init_closing_speed_mps)
    res = tracking.track_file_record(record, sc, init_range_m, init_closing_speed_mps)
    res.daa = tracking.track_daa(record, res, sc)
    init = {"init_range_m": init_range_m, "init_closing_speed_mps": init_closing_speed_mps,
            "start": tracking.start_used(sc, init_range_m, init_closing_speed_mps)}
    if scenario_name:
        init["scenario"] = scenario_name
    return (res, tracking.track_columns(record, res),
            tracking.track_summary(record, res, sc, init, source))


def track(record, scenario=None, overrides=(), init_range_m=None,
          init_closing_speed_mps=None) -> Track:
    """Track a record from the bearings alone (or narrowed by a range and closing-speed
    guess): ``record`` is a file (.csv, .parquet: docs/record-format.md), a table with its
    columns (a Run's ``record``) or a ``tracker.BearingRecord``; ``scenario``: where the
    sensor, tracker and DAA settings come from (default: the defaults), ``overrides`` as
    ``cosim track --set``."""
    from .run import tracking

    source = "record"
    if isinstance(record, str | Path):
        source, record = str(record), load_record(record)
    elif isinstance(record, pa.Table):
        record = record_from_columns({c: record.column(c).to_numpy(zero_copy_only=False)
                                      for c in record.column_names})
    elif not isinstance(record, BearingRecord):
        raise ValueError(f"record: got {type(record).__name__}; allowed: a file name, a "
                         "pyarrow Table of its columns or a tracker.BearingRecord")
    sc = tracking.tracking_scenario(list(overrides), scenario)
    batch_mod.check_memory(sc, len(record), 1, 1, f"the record has {len(record)} rows",
                           "fewer mixture components (tracker.mixture_*)")
    res, table, summary = track_outputs(record, sc, init_range_m, init_closing_speed_mps,
                                        source, scenario)
    return Track(_table(table), json.loads(json.dumps(outputs._clean(summary))), res)


def risk(scenario, runs=None, seed=0, overrides=(), workers=None, backend="processes",
         out=None, target_halfwidth=None, max_runs=None, proposal=None) -> Risk:
    """A risk study (``cosim risk``): every encounter flown unmitigated and mitigated on our
    tracker, the sensor-oracle and the oracle; its arms' batches go to ``out`` (or a temporary
    folder). ``runs`` encounters, or blocks of them until the tracker's risk ratio's 95 % CI
    half-width is at most ``target_halfwidth`` or ``max_runs`` have flown (``proposal``:
    "scenario" or "adaptive", the latter by default for such a study)."""
    from .run import risk_study

    sc = scenario_of(scenario, overrides)
    staged = target_halfwidth is not None
    limit = max_runs if staged else runs
    name = "max_runs" if staged else "runs"
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ValueError(f"{name}: got {limit!r}; allowed: an integer >= 1")
    study = risk_study.Study(sc, _seed(seed), runs=None if staged else runs,
                             target_halfwidth=target_halfwidth, max_runs=max_runs,
                             proposal=proposal or ("adaptive" if staged else "scenario"))
    why = study.problem()
    if why:
        raise ValueError(why)
    workers = workers or batch_mod.default_workers()
    with _folder(out) as folder:
        risk_study.run_study(study, folder, workers, backend)
        facts = {arm: pq.read_table(folder / arm / "run_facts.parquet")  # a fixed study's
                 for arm in risk_study.ARMS if (folder / arm / "run_facts.parquet").exists()}
        return Risk(json.loads((folder / "risk.json").read_text()), facts,
                    None if out is None else folder)


class _folder:
    """``out`` as a Path, or a temporary folder (a job folder inside it) removed at the end;
    the tables read from it are in memory by then."""

    def __init__(self, out):
        self.out, self.tmp = out, None

    def __enter__(self):
        if self.out is not None:
            return Path(self.out)
        self.tmp = tempfile.TemporaryDirectory(prefix="cosim-")
        return Path(self.tmp.name) / "job"

    def __exit__(self, *exc):
        if self.tmp is not None:
            self.tmp.cleanup()


def _table(columns):
    """The table of the columns as ``outputs.write_table`` writes them."""
    return pa.table({k: pa.array(v if isinstance(v, list) else np.asarray(v))
                     for k, v in columns.items()})
