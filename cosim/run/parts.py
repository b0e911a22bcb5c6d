"""A batch's folder on disk: its description (``batch.json``), the parts its chunks leave in
``DIR/parts/``, resume and the final merge.

``batch.json`` holds what defines the batch (scenario, runs, seed, chunk size); its digest is
the batch's identity (``batch_id``), written into each part. A part is a finished chunk's rows,
facts and metric sums, written by the worker that ran it; its ``.json``, written last, marks it
done and holds the size and SHA-256 of every other file of the part. ``read_part`` checks a
part against its batch and its files: a part of another batch is refused (``BatchError``), a
missing, truncated or damaged one is ``CorruptPart`` (its chunk is run again). At the end
``merge_parts`` merges the parts in chunk order into ``runs.parquet``, ``run_facts.parquet``
and ``metrics.json``, so the bytes do not depend on which worker finished first, and removes
them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tracker import daa, metrics

from ..io import outputs
from . import engine, folders, risk
from .chunks import ChunkResult, RecordSpec, chunk_size, chunks, run_chunk
from .errors import BatchError, BatchIncomplete
from .folders import COMMAND_FILES

BATCH_FORMAT = 1
BATCH_FILES = COMMAND_FILES["batch"]


def _part_paths(out, index):
    base = Path(out) / "parts" / f"chunk-{index:06d}"
    return base.with_suffix(".parquet"), base.with_suffix(".json"), base.with_suffix(".npz")


def _daa_sums_path(out, index):
    return Path(out) / "parts" / f"chunk-{index:06d}.daa.npz"


def _file_digest(path):
    return {"bytes": os.path.getsize(path), "sha256": folders.file_sha256(path)}


def write_part(out, chunk: ChunkResult, planned=None, batch_id=None):
    """A finished chunk's rows, facts and sums (and DAA sums); the .json, written last, marks
    it done and holds the batch's id, the chunk's planned runs and the size and digest of its
    files."""
    table_path, meta_path, sums_path = _part_paths(out, chunk.index)
    try:
        table_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise outputs.OutputError(table_path.parent, outputs.os_cause(exc)) from None
    files = {}
    if chunk.runs:
        outputs.write_table(table_path, outputs.runs_columns(chunk.runs, chunk.columns))
        outputs.atomic_write(sums_path, lambda tmp: chunk.sums.save(tmp), suffix=".npz")
        files = {"parquet": _file_digest(table_path), "npz": _file_digest(sums_path)}
        if chunk.daa_sums is not None:
            daa_path = _daa_sums_path(out, chunk.index)
            outputs.atomic_write(daa_path, lambda tmp: chunk.daa_sums.save(tmp), suffix=".npz")
            files["daa"] = _file_digest(daa_path)
    write_part_json(meta_path, {
        "batch": batch_id, "index": chunk.index,
        "chunk": list(planned) if planned is not None else sorted([*chunk.runs, *chunk.failed]),
        "runs": chunk.runs, "facts": chunk.facts,
        "failed": {str(k): v for k, v in chunk.failed.items()}, "files": files,
        "worker": chunk.worker})


def write_part_json(path, part):
    """A part's .json, sealed: ``sha256`` is the digest of everything else in it (its facts,
    failures, runs and the digests of its other files), so an edit to any of it is found."""
    body = json.loads(json.dumps(outputs._clean({k: v for k, v in part.items()
                                                  if k != "sha256"})))
    outputs.write_json(path, {**body, "sha256": _json_digest(body)})


def _json_digest(body):
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


class CorruptPart(Exception):
    """A part that is incomplete or damaged: its chunk is run again."""


def read_part(out, index, batch_id, planned):
    """A finished part's metadata, checked against its batch and its files. Raises
    CorruptPart (redo the chunk) or BatchError (the part belongs to another batch)."""
    table_path, meta_path, sums_path = _part_paths(out, index)
    try:
        part = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise CorruptPart("not written") from None
    except (OSError, ValueError) as exc:
        raise CorruptPart(f"unreadable {meta_path.name}: {exc}") from None
    if not isinstance(part, dict):
        raise CorruptPart(f"unreadable {meta_path.name}")
    seal = part.pop("sha256", None)
    if seal != _json_digest(part):
        raise CorruptPart(f"{meta_path.name} is not the file its part was written with"
                          if seal is not None else f"{meta_path.name} has no digest")
    if part.get("batch") != batch_id:
        raise BatchError(f"{out}: batch.json does not match its parts ({meta_path.name} was "
                         "written by another batch); allowed: resume a folder as its batch "
                         "left it, or start it anew with --overwrite")
    try:
        ok = part["index"] == index and part["chunk"] == list(planned) and sorted(
            [*part["runs"], *map(int, part["failed"])]) == list(planned) and len(
            part["facts"]) == len(part["runs"])
        for name, path in (("parquet", table_path), ("npz", sums_path),
                           ("daa", _daa_sums_path(out, index))):
            if name == "daa" and name not in part["files"]:
                continue
            if part["runs"] and _file_digest(path) != part["files"][name]:
                raise CorruptPart(f"{path.name} is not the file its part was written with")
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptPart(f"{meta_path.name} is incomplete ({exc})") from None
    except OSError as exc:
        raise CorruptPart(f"{exc.filename or meta_path.name}: {outputs.os_cause(exc)}") \
            from None
    if not ok:
        raise CorruptPart(f"{meta_path.name} does not describe chunk {index} of this batch")
    return part


def scan_parts(out, batch_id, plan):
    """The verified parts ({index: part}) and the damaged ones ({index: why})."""
    done, bad = {}, {}
    for i, planned in enumerate(plan):
        try:
            done[i] = read_part(out, i, batch_id, planned)
        except CorruptPart as exc:
            if str(exc) != "not written":
                bad[i] = str(exc)
    return done, bad


def finished_parts(out):
    """Indices of the chunks whose parts are complete (checked against batch.json)."""
    meta = read_batch_meta(out)
    return set(scan_parts(out, batch_id(meta), plan_of(meta))[0])


def batch_meta(scenario, runs, seed, chunk_runs=None, arm=None):
    meta = {"format": BATCH_FORMAT, "scenario": scenario, "runs": runs, "seed": seed,
            "chunk_runs": chunk_runs or chunk_size(scenario, runs)}
    if arm is not None:  # one arm of a risk study (cosim risk): part of the batch's identity
        meta["arm"] = arm
    # The files the runs read ("auto" may find another one on resume): their SHA-256 are part
    # of the batch's identity, so a resume on another file is refused, not mixed in
    inputs = engine.input_digests(scenario)
    if inputs:
        meta["inputs"] = inputs
    return meta


def batch_id(meta):
    """The batch's identity, written into each of its parts: a digest of its batch.json."""
    text = json.dumps(outputs._clean(meta), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def plan_of(meta):
    return chunks(meta["runs"], meta["chunk_runs"])


def read_batch_meta(out):
    """batch.json of a batch folder, checked: its scenario is validated again, so an edited
    file is refused here rather than run."""
    from ..scenario.schema import ScenarioError, check_samples, validate

    path = Path(out) / "batch.json"
    if not Path(out).is_dir():
        raise BatchError(f"--resume {out}: not a batch folder (no such directory)")
    if not path.exists():
        raise BatchError(f"--resume {out}: no batch.json there; nothing to resume")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BatchError(f"{path}: unreadable ({outputs.os_cause(exc)})") from None
    keys = {"format", "scenario", "runs", "seed", "chunk_runs"}
    if not isinstance(meta, dict) or not keys <= set(meta) <= keys | {"arm", "inputs"}:
        raise BatchError(f"{path}: not a batch description; allowed: the keys "
                         + ", ".join(sorted(keys)) + " (and a risk study's arm, the digests "
                         "of the files its runs read)")
    from .closed_loop import ARMS

    if "arm" in meta and meta["arm"] not in ARMS:
        raise BatchError(f"{path}: arm {meta['arm']!r}; allowed: " + " | ".join(ARMS))
    if meta["format"] != BATCH_FORMAT:
        raise BatchError(f"{path}: format {meta['format']!r}; this version reads format "
                         f"{BATCH_FORMAT}")
    for key in ("runs", "seed", "chunk_runs"):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if key == "seed" else 1):
            raise BatchError(f"{path}: {key} is {v!r}; allowed: an integer >= "
                             f"{0 if key == 'seed' else 1}")
    try:
        scenario = validate(meta["scenario"])
        check_samples(scenario, scenario["sample"])
    except ScenarioError as exc:
        raise BatchError(f"{path}: its scenario is not valid: {exc}") from None
    return meta


def remove_temporaries(out):
    """Temporaries of a killed batch's processes (their writers are dead)."""
    for folder in (out, out / "parts"):
        outputs.remove_stale_temporaries(folder)


def record_finished(out, scenario, seed, record, done, plan, arm=None):
    """Recordings asked for on --resume of runs whose chunks were already finished: those runs
    are run again (their numbers do not depend on the batch) and their parts' facts name the
    recordings. With --rrd-failed a finished chunk is run again whole (whether a run failed is
    decided from its per-step arrays, which the parts do not keep)."""
    for i, part in sorted(done.items()):
        facts = dict(zip(part["runs"], part["facts"], strict=True))

        def recorded(r, facts=facts):
            rec = facts[r].get("recording")
            return isinstance(rec, str) and Path(rec).exists()

        chosen = [r for r in part["runs"] if r in record.runs and not recorded(r)]
        redo = list(part["runs"]) if record.failed else chosen
        if not redo:
            continue
        spec = RecordSpec(record.folder, frozenset(chosen), record.failed, record.targets)
        again = run_chunk(scenario, seed, redo, i, record=spec, arm=arm)
        for r, f in zip(again.runs, again.facts, strict=True):
            if "recording" in f and not recorded(r):
                facts[r]["recording"] = f["recording"]
                facts[r]["recorded_because"] = f.get("recorded_because")
        write_part_json(_part_paths(out, i)[1], part)



def merge_parts(out, scenario, runs, seed, meta=None):
    """The final files from the parts, in chunk order; then the parts go."""
    out = Path(out)
    meta = meta or read_batch_meta(out)
    plan = plan_of(meta)
    done, bad = scan_parts(out, batch_id(meta), plan)
    missing = sorted(set(range(len(plan))) - set(done))
    if missing:
        raise BatchIncomplete(out, {i: (plan[i], bad.get(i, "not written")) for i in missing},
                              runs)
    sums, facts, ok_runs, failed, workers, daa_sums = None, [], [], {}, [], None
    writer = None
    tmp_runs = outputs.temp_path(out / "runs.parquet")
    try:
        for i in range(len(plan)):
            table_path, _, sums_path = _part_paths(out, i)
            part = done[i]
            workers.append({"index": i, "runs": [plan[i][0], plan[i][-1]], **(
                part.get("worker") or {})})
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
            if "daa" in part["files"]:
                d = daa.DaaSums.load(_daa_sums_path(out, i))
                daa_sums = d if daa_sums is None else daa_sums + d
        if writer is None:
            pq.write_table(pa.table({"run": pa.array([], pa.int64())}), tmp_runs)
        else:
            writer.close()
        os.replace(tmp_runs, out / "runs.parquet")
    except OSError as exc:
        raise outputs.OutputError(out / "runs.parquet", outputs.os_cause(exc)) from None
    finally:
        if tmp_runs.exists():
            tmp_runs.unlink()
    t = engine.sample_times(scenario)
    daa_doc = None if not scenario["daa"]["enabled"] else risk.metrics_section(
        scenario["daa"], facts, daa_sums, t, outputs.REPORT_TIMES_S)
    doc = outputs.write_batch_summary(out, sums, t, facts, dict(sorted(failed.items())),
                                      scenario, seed, runs, len(ok_runs), daa_doc)
    # Which process ran which chunk, and for how long (not in metrics.json: it differs from
    # one execution to the next, the results do not).
    outputs.write_json(out / "chunks.json", {"chunks": workers})
    remove_parts(out)
    return doc


_PART_FILE = re.compile(r"^\.?chunk-\d{6}\.")  # a part's files and their temporaries


def remove_parts(out):
    """Remove the batch's part files (and temporaries of their writers, all done now), then
    ``parts/`` if nothing else is in it: files that are not a part's are not the batch's."""
    folder = Path(out) / "parts"
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        if _PART_FILE.match(name):
            outputs.remove_quietly(folder / name)
    with contextlib.suppress(OSError):
        folder.rmdir()
