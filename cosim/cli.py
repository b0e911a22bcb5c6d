"""The ``cosim`` command: list and show scenarios, run one encounter, run a seeded batch, track
a recorded file, run the regression suite.

Orchestration only: everything it does is a call into ``scenario``, ``engine``, ``batch``,
``tracking`` and ``outputs``. Bad input (a scenario key, a flag, a record file) ends with one
line naming it, exit status 2, and nothing written; exit status 1 means the work itself failed.
Output to a closed pipe (``cosim ... | head -1``) stops quietly; the command still finishes its
work and returns its own status.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

from .io import outputs
from .run import batch as batch_mod
from .run import engine, folders
from .scenario import (
    ScenarioError,
    builtin_descriptions,
    builtin_names,
    did_you_mean,
    resolve,
    to_toml,
)

EPILOG_MAIN = """examples:
  cosim list
  cosim show thesis-A
  cosim run thesis-A --seed 1 --out out/run1
  cosim run jsbsim-A --seed 1 --rrd encounter.rrd      # then: rerun encounter.rrd
  cosim batch thesis-A --runs 30 --seed 1 --out out/A --set tracker.filter="imm"
  cosim track out/run1/record.parquet --out out/track   # the record cosim run wrote
  cosim encounters daa-uncor --runs 5 --seed 1 --out out/enc   # sampled, not flown

built-in scenarios: {names} (cosim list describes them)
"""


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    """argparse, with a "did you mean" for a mistyped command or choice, and numbers such as
    -1e9 or -inf taken as an option's value (argparse takes only -1 and -1.5 for numbers)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.I)

    def error(self, message):
        choice = re.match(r"argument (\S+): invalid choice: '([^']*)' \(choose from (.*)\)$",
                          message)
        if choice:
            message += did_you_mean(choice.group(2), re.findall(r"'([^']*)'", choice.group(3)))
        super().error(message)

    def unrecognized(self, extra):
        """Exit 2 with this (sub)command's usage, naming the arguments it does not take and
        the closest flag."""
        flags = [f for a in self._actions for f in a.option_strings]
        hint = "".join(did_you_mean(x.split("=")[0], flags) for x in extra if x.startswith("-"))
        self.error("unrecognized arguments: " + " ".join(extra) + hint.replace("?; did", "? did"))


DEFAULT_SEED = 0  # every command that draws: cosim run, batch, risk

# A batch streams its runs to disk chunk by chunk, but the merge holds one row of facts per run
# (about 1 kB) in memory: a million runs is about a gigabyte.
MAX_RUNS = 1_000_000


def say(text=""):
    """Print a line to stdout; once stdout is a closed pipe, print nothing more (no traceback)
    and let the command finish its work."""
    global _stdout_closed
    if _stdout_closed:
        return
    try:
        print(text, flush=True)
    except BrokenPipeError:
        _stdout_closed = True
        # Later writes, and the interpreter's own flush at exit, go nowhere.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


_stdout_closed = False


def package_version():
    from importlib import metadata

    try:
        return metadata.version("uav-cosim")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def _scenario(args):
    return resolve(args.scenario, args.set or [])


def _out_dir(path):
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    return out


def cmd_show(args):
    say(to_toml(_scenario(args)).rstrip("\n"))
    return 0


def cmd_list(args):
    rows = builtin_descriptions()
    width = max(len(n) for n, _, _ in rows)
    for name, truth, description in rows:
        say(f"{name:{width}s}  {truth:9s}  {description}")
    say()
    say("cosim show NAME prints one as TOML; a file of your own can start from one with "
        "base = \"NAME\"")
    return 0


def _rrd_target(text, out):
    """--rrd FILE, checked before the run: a .rrd name, not a folder, in a folder that exists
    and takes new files, and not in another job's folder (in ``out``, this job's, it may)."""
    rrd = Path(text)
    if rrd.suffix != ".rrd":
        raise UsageError(f"--rrd {text}: allowed: a file name ending in .rrd")
    if rrd.is_dir():
        raise UsageError(f"--rrd {text}: is a directory; allowed: a file name ending in .rrd")
    if rrd.parent.resolve() == Path(out).resolve():
        return rrd  # in the command's own folder, which its claim makes and checks
    if not rrd.parent.is_dir():
        raise UsageError(f"--rrd {text}: the folder {rrd.parent} does not exist")
    folders.check_outside_other_jobs(rrd, "--rrd", out)
    outputs.ensure_folder(rrd.parent, "--rrd", label=f"--rrd {text}")
    return rrd


class Stopped(KeyboardInterrupt):
    """SIGINT or SIGTERM ended the command; ``note`` says what it left."""

    def __init__(self, signum, note=""):
        super().__init__(signal.Signals(signum).name)
        self.signum, self.note = signum, note


def _raise_stopped(signum, frame):
    raise Stopped(signum)


@contextlib.contextmanager
def _claimed(out, command, job, what, **kwargs):
    """``folders.claim_folder``, and on SIGINT or SIGTERM a ``Stopped`` that says what the
    folder holds once the claim has let it go (nothing, or the unfinished job to redo)."""
    try:
        with folders.claim_folder(out, command, job, what, **kwargs) as claim:
            try:
                yield claim
            except KeyboardInterrupt as exc:
                signum = getattr(exc, "signum", signal.SIGINT)
                note = (f"; {out} holds the unfinished {command}: the same command again "
                        "redoes it" if claim.holds_output() else f"; nothing was kept in {out}")
                raise Stopped(signum, note) from None
    except Stopped:
        raise
    except KeyboardInterrupt as exc:  # while the folder was claimed: the claim undid itself
        raise Stopped(getattr(exc, "signum", signal.SIGINT),
                      f"; nothing was kept in {out}") from None


def _write_all(claim, files, what, also=()):
    """Write ``files`` ({name: (writer, content)}) into the claim's folder and mark the job
    complete, all or none: a write that fails (a full disk) removes every one of them (an
    earlier run's of the same job too) and the files in ``also`` (its recording), and the
    error says so."""
    out = claim.path
    try:
        for name, (write, content) in files.items():
            write(out / name, content)
        claim.finish()
    except outputs.OutputError as exc:
        for path in [*(out / name for name in files), *also]:
            outputs.remove_quietly(path)
        kept = f"nothing of the {what} was kept in {out}" + (
            f" (nor {', '.join(map(str, also))})" if also else "")
        raise outputs.OutputError(exc.path, f"{exc.cause}; {kept}") from None


def cmd_run(args):
    sc = _scenario(args)
    engine.check_inputs(sc)
    if args.seed < 0:
        raise UsageError("--seed: allowed: an integer >= 0")
    out = _out_dir(args.out)
    batch_mod.check_fits(sc, 1, 1, 1)
    rrd = _rrd_target(args.rrd, out) if args.rrd else None
    job = folders.job_digest("run", sc, args.seed, None if rrd is None else str(rrd))
    with _claimed(out, "run", job, f"{sc['name']}, seed {args.seed}",
                  overwrite=args.overwrite, rerun=True) as claim:
        return _run_into(claim, sc, args.seed, rrd)


def _run_into(claim, sc, seed, rrd):
    from . import api

    out = claim.path
    try:
        result, table, record, summary = api.run_outputs(sc, seed)
    except api.RunFailed as exc:
        print(f"cosim run: {exc}", file=sys.stderr)
        return 1
    status, recorded = 0, []
    if rrd is not None:  # a recording that fails loses nothing else
        spec = batch_mod.RecordSpec(str(rrd.parent), frozenset([0]), targets=((0, str(rrd)),))
        written = batch_mod.record_run(spec, sc, seed, 0, result.encounters[0],
                                       result.view, 0)
        summary["recording"] = written
        if written.startswith("error: "):
            print(f"cosim run: {written[len('error: '):]}", file=sys.stderr)
            status = 1
        else:
            recorded.append(rrd)
            say(f"wrote {written} (open it with: rerun {written})")
    # What the tracker was given (bearings, navigation, mounting): cosim track reproduces the
    # run's estimates from it alone.
    _write_all(claim, {"run.parquet": (outputs.write_table, table),
                       "record.parquet": (outputs.write_table, record),
                       "summary.json": (outputs.write_json, summary)}, "run", recorded)
    rr = summary["rrel_at_s"]
    say(f"{sc['name']} seed {seed}: {summary['bearings']} bearings, closest approach "
        f"{summary['miss_distance_m']:.0f} m at {summary['closest_approach_s']:.1f} s; "
        f"relative range error (rrel) at 10 s {_fmt(rr.get('10'))}, at 20 s {_fmt(rr.get('20'))}")
    for line in (outputs.daa_run_line(summary), outputs.avoidance_run_line(summary)):
        if line:
            say(line)
    say(f"wrote {out / 'run.parquet'}, {out / 'record.parquet'} and {out / 'summary.json'}")
    return status


def _job_inputs(args, command, read_meta, noun):
    """A batch's or a risk study's scenario, runs, seed, folder and (on --resume) its stored
    description, with the flags checked against each other: (sc, runs, seed, out, meta)."""
    if args.resume:
        meta = read_meta(args.resume)
        sc, runs, seed = meta["scenario"], meta["runs"], meta["seed"]
        for flag, given, there in (("--runs", args.runs, runs), ("--seed", args.seed, seed)):
            if given is not None and given != there:
                raise UsageError(f"{flag}: got {given}, but the {noun} in {args.resume} has "
                                 f"{there}; allowed: leave it out or give the same")
        if args.scenario or args.set:
            raise UsageError(f"--resume: takes the scenario from the {noun} folder; allowed: "
                             "no NAME|FILE and no --set with --resume")
        if args.out is not None or args.overwrite:
            raise UsageError(f"--resume: finishes the {noun} in its own folder; allowed: no "
                             "--out and no --overwrite with --resume")
        engine.check_inputs(sc)
        return sc, runs, seed, Path(args.resume), meta
    if not args.scenario:
        raise UsageError("NAME|FILE: missing; allowed: a built-in scenario or a TOML file "
                         "(or --resume DIR)")
    for flag, value in (("--runs", args.runs), ("--out", args.out)):
        if value is None:
            raise UsageError(f"{flag}: required (except with --resume DIR); allowed: see "
                             f"cosim {command} --help")
    sc = _scenario(args)
    runs, seed = args.runs, DEFAULT_SEED if args.seed is None else args.seed
    if runs < 1 or runs > MAX_RUNS:
        raise UsageError(f"--runs: got {runs}; allowed: an integer in [1, {MAX_RUNS}]")
    if seed < 0:
        raise UsageError("--seed: allowed: an integer >= 0")
    engine.check_inputs(sc)
    return sc, runs, seed, None, None


def cmd_batch(args):
    sc, runs, seed, out, meta = _job_inputs(args, "batch", batch_mod.read_batch_meta, "batch")
    if out is None:
        out = _out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    workers = args.workers or batch_mod.default_workers()
    record = _record_spec(args, runs, out)
    t0 = time.perf_counter()
    doc = batch_mod.run_batch_to_dir(sc, runs, seed, out, workers, args.backend,
                                     args.scheduler, resume=bool(args.resume),
                                     progress=batch_mod.Progress(), record=record,
                                     overwrite=args.overwrite,
                                     arm=meta.get("arm") if args.resume else None)
    wall = time.perf_counter() - t0
    for line in outputs.summary_table(doc):
        say(line)
    for f in doc["failed"]:
        print(f"  run {f['run']} failed: {f['reason']}", file=sys.stderr)
    lost = _report_recordings(out) if record is not None else (0, 0)
    say(f"{wall:.1f} s on {workers} workers ({args.backend}); wrote {out}/metrics.json, "
        "runs.parquet, run_facts.parquet, scenario.toml, versions.json, chunks.json")
    if lost[0]:  # a write during the work failed: the batch's own files are complete
        print(f"cosim batch: error: {lost[0]} of {lost[1]} recordings could not be written "
              f"(above); the batch's results in {out} are complete", file=sys.stderr)
        return 1
    return 0 if doc["runs_ok"] else 1


def cmd_risk(args):
    """Exit status as ``main``'s, and 1 also when a run failed in an arm (it is left out of
    every ratio) beyond ``--allow-failures``."""
    import math

    from .run import risk_study

    sequential = args.target_halfwidth is not None or args.max_runs is not None
    if args.resume:
        old = risk_study.read_study(args.resume)
        for flag, given, key in (("--target-halfwidth", args.target_halfwidth,
                                  "target_halfwidth"), ("--max-runs", args.max_runs, "max_runs"),
                                 ("--proposal", args.proposal, "proposal"),
                                 ("--block-runs", args.block_runs, "block_runs")):
            if given is not None and given != old[key]:
                raise UsageError(f"{flag}: got {given}, but the study in {args.resume} has "
                                 f"{old[key]}; allowed: leave it out or give the same")
        if args.runs is not None and old["runs"] is None:
            raise UsageError(f"--runs: the study in {args.resume} is sequential (--max-runs "
                             f"{old['max_runs']}); allowed: leave it out")
    elif sequential:
        if args.runs is not None:
            raise UsageError("--runs: a study to a --target-halfwidth takes --max-runs instead; "
                             "allowed: --runs N, or --target-halfwidth H --max-runs N")
        if args.target_halfwidth is None or args.max_runs is None:
            raise UsageError("--target-halfwidth and --max-runs: allowed only together")
        if not (math.isfinite(args.target_halfwidth) and args.target_halfwidth > 0):
            raise UsageError(f"--target-halfwidth: got {args.target_halfwidth:g}; allowed: a "
                             "number > 0")
        if not 1 <= args.max_runs <= MAX_RUNS:
            raise UsageError(f"--max-runs: got {args.max_runs}; allowed: an integer in "
                             f"[1, {MAX_RUNS}]")
    if args.block_runs is not None and not 1 <= args.block_runs <= MAX_RUNS:
        raise UsageError(f"--block-runs: got {args.block_runs}; allowed: an integer in "
                         f"[1, {MAX_RUNS}]")
    if args.block_runs is not None and not args.resume and not sequential and \
            args.proposal != "adaptive":
        raise UsageError("--block-runs: a study in blocks only; allowed with --target-halfwidth "
                         "or --proposal adaptive")
    if args.allow_failures is not None and args.allow_failures < 0:
        raise UsageError(f"--allow-failures: got {args.allow_failures}; allowed: an integer "
                         ">= 0")
    job = argparse.Namespace(**vars(args))
    if sequential and not args.resume:
        job.runs = args.max_runs  # checked above; _job_inputs checks the rest
    sc, runs, seed, out, meta = _job_inputs(job, "risk", risk_study.read_study, "study")
    if meta is not None:
        study = risk_study.from_meta(meta)
    else:
        study = risk_study.Study(
            sc, seed, runs=None if sequential else runs,
            target_halfwidth=args.target_halfwidth, max_runs=args.max_runs,
            proposal=args.proposal or ("adaptive" if sequential else "scenario"),
            block_runs=args.block_runs or risk_study.BLOCK_RUNS)
    if out is None:
        if sc["daa"]["avoid"] != "turn":
            say(f"cosim risk: {sc['name']} has daa.avoid = {sc['daa']['avoid']!r}: the "
                "mitigated arms fly as the unmitigated one (every ratio 1)")
        out = _out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    workers = args.workers or batch_mod.default_workers()
    spec = _record_spec(args, study.limit, out)
    record = None if spec is None else (spec.folder, spec.runs, spec.failed)
    allowed = args.allow_failures or 0
    t0 = time.perf_counter()
    try:
        doc = risk_study.run_study(study, out, workers, args.backend, args.scheduler,
                                   resume=bool(args.resume), overwrite=args.overwrite,
                                   progress=batch_mod.Progress(), record=record,
                                   report=lambda text: say(f"cosim risk: {text}"))
    except risk_study.RiskInterrupted as exc:
        print(f"cosim risk: {exc}", file=sys.stderr)
        return 128 + exc.signum
    wall = time.perf_counter() - t0
    if doc["runs"]["in_every_arm"]:
        for line in risk_study.summary_table(doc, allowed):
            say(line)
    where = "blocks" if study.staged else ", ".join(risk_study.ARMS)
    say(f"{wall:.1f} s on {workers} workers ({args.backend}); wrote {out}/risk.json and the "
        f"arms' batches ({out}/{{{where}}})")
    if record is not None:
        for arm in risk_study.ARMS:
            for folder in sorted(out.glob(f"**/{arm}")):
                if (folder / "batch.json").exists():
                    _report_recordings(folder)
    r = doc["runs"]
    lost = r["failed_in_an_arm"]
    if not lost:
        return 0
    first = lost[0]
    arms = [a for a in risk_study.ARMS if any(f["run"] == first for f in r["failed"][a])]
    reason = next((f["reason"] for a in arms for f in r["failed"][a] if f["run"] == first),
                  "not flown in every arm")
    what = (f"run {first} failed in {', '.join(arms) or 'an arm'}: {reason}")
    if not r["in_every_arm"]:
        print(f"cosim risk: error: every run failed in an arm ({len(lost)} of {r['flown']}; "
              f"{what}); no ratio; risk.json lists each", file=sys.stderr)
        return 1
    if len(lost) > allowed:
        print(f"cosim risk: error: {len(lost)} run(s) failed in an arm and are left out of "
              f"every ratio ({what}); risk.json lists each; allowed: --allow-failures "
              f"{len(lost)} to accept the ratios without them", file=sys.stderr)
        return 1
    return 0


def cmd_encounters(args):
    from .run import encounters

    sc = _scenario(args)
    if args.runs < 1 or args.runs > MAX_RUNS:
        raise UsageError(f"--runs: got {args.runs}; allowed: an integer in [1, {MAX_RUNS}]")
    if args.seed < 0:
        raise UsageError("--seed: allowed: an integer >= 0")
    config = encounters.check_scenario(sc)
    out = _out_dir(args.out)
    job = folders.job_digest("encounters", sc, args.runs, args.seed,
                             folders.file_sha256(config.model_file))
    with folders.claim_folder(out, "encounters", job,
                              f"{sc['name']}, {args.runs} runs, seed {args.seed}",
                              overwrite=args.overwrite, rerun=True) as claim:
        doc = encounters.write_encounters(claim.path, sc, args.runs, args.seed)
        claim.finish()
    for f in doc["failed"]:
        print(f"  run {f['run']} failed: {f['reason']}", file=sys.stderr)
    say(f"{sc['name']} seed {args.seed}: {doc['runs_ok']} of {args.runs} encounters; wrote "
        f"{out}/encounters.json, geometry.csv, scenario.toml and tracks/run-NNNNNN.csv")
    return 0 if not doc["failed"] else 1


def _record_spec(args, runs, out):
    if not args.rrd_dir:
        if args.rrd_runs or args.rrd_failed:
            raise UsageError("--rrd-runs/--rrd-failed: allowed only with --rrd-dir DIR")
        return None
    chosen = parse_run_list(args.rrd_runs or "", runs)
    if not chosen and not args.rrd_failed:
        raise UsageError("--rrd-dir: allowed with --rrd-runs 0-9,15 and/or --rrd-failed")
    folder = Path(args.rrd_dir)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"--rrd-dir {args.rrd_dir}: exists and is not a directory")
    folders.check_outside_other_jobs(folder, "--rrd-dir", out, folder=True)
    return batch_mod.RecordSpec(str(folder), frozenset(chosen), bool(args.rrd_failed))


def parse_run_list(text, runs):
    """'0-9,15' -> {0, .., 9, 15}: run indices and inclusive ranges, each in 0 .. runs - 1."""
    chosen = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise UsageError(f"--rrd-runs: got {part!r}; allowed: run indices and ranges like "
                             "0-9,15") from None
        if b < a:
            raise UsageError(f"--rrd-runs: got {part!r}; allowed: a range low-high with low <= "
                             "high")
        for r in (a, b):
            if not 0 <= r < runs:
                raise UsageError(f"--rrd-runs: run {r} is not in the batch; allowed: 0 .. "
                                 f"{runs - 1}")
        chosen.update(range(a, b + 1))
    return chosen


def _report_recordings(out):
    """Print each recording of the batch; returns (failed, recorded)."""
    import pyarrow.parquet as pq

    path = Path(out) / "run_facts.parquet"
    if not path.exists():
        return 0, 0
    facts = pq.read_table(path).to_pydict()
    n = len(facts["run"])
    failed = total = 0
    for run, rec, why in zip(facts["run"], facts.get("recording", [None] * n),
                             facts.get("recorded_because", [None] * n), strict=True):
        if rec is None:
            continue
        total += 1
        if rec.startswith("error: "):
            failed += 1
            print(f"  run {run}: recording failed: {rec[len('error: '):]}", file=sys.stderr)
        else:
            say(f"  run {run}: {rec} ({why})")
    return failed, total


def cmd_track(args):
    import math

    from tracker.records import RecordError, load_record

    from .run import tracking
    from .run.engine import tracker_config

    sc = tracking.tracking_scenario(args.set or [], args.scenario)
    fastest = tracker_config(sc).max_relative_speed_mps  # a track faster than this has diverged
    for flag, value, ok, allowed in (
            ("--init-range-m", args.init_range_m, lambda v: v > 0, "a number > 0"),
            ("--init-closing-speed-mps", args.init_closing_speed_mps,
             lambda v: abs(v) <= fastest, f"a number in [-{fastest:g}, {fastest:g}] (m/s, "
             f"positive closing; the tracker ends a track faster than {fastest:g} m/s)")):
        if value is not None and not (math.isfinite(value) and ok(value)):
            raise UsageError(f"{flag}: got {value:g}; allowed: {allowed}")
    tracking.check_start(sc, args.init_range_m, args.init_closing_speed_mps)
    out = _out_dir(args.out)
    if args.rrd:
        _rrd_target(args.rrd, out)
    try:
        record = load_record(args.file)
    except FileNotFoundError:
        raise UsageError(f"{args.file}: no such file") from None
    except (RecordError, OSError, ValueError) as exc:  # pyarrow's parse errors are ValueErrors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        first = first.removeprefix(f"{args.file}: ")  # named once
        raise UsageError(f"{args.file}: {_printable(first)}") from None
    batch_mod.check_memory(sc, len(record), 1, 1, f"{args.file} has {len(record)} rows",
                           "fewer mixture components (tracker.mixture_*)")
    job = folders.job_digest("track", folders.file_sha256(args.file), sc, args.init_range_m,
                             args.init_closing_speed_mps, args.rrd)
    what = ", ".join([Path(args.file).name] + [
        f"{name} {value:g} {unit}" for name, value, unit in (
            ("initial range", args.init_range_m, "m"),
            ("closing speed", args.init_closing_speed_mps, "m/s")) if value is not None])
    with _claimed(out, "track", job, what, overwrite=args.overwrite, rerun=True,
                  inputs=[args.file]) as claim:
        return _track_into(claim, args, record, sc)


def _track_into(claim, args, record, sc):
    from . import api

    out = claim.path
    res, columns, summary = api.track_outputs(record, sc, args.init_range_m,
                                              args.init_closing_speed_mps, args.file,
                                              args.scenario)
    _write_all(claim, {"track.parquet": (outputs.write_table, columns),
                       "summary.json": (outputs.write_json, summary)}, "track")
    if args.rrd:
        from .io.recording import RecordingError, RecordScene, write_run_recording

        scene = RecordScene.of(record, sc)
        try:
            write_run_recording(args.rrd, scene, res, 0,
                                recording_id=f"track-{Path(args.file).stem}",
                                properties={"record": str(args.file)},
                                name=f"track of {Path(args.file).name}")
        except RecordingError as exc:
            print(f"cosim track: {exc}", file=sys.stderr)
            return 1
        say(f"wrote {args.rrd} (open it with: rerun {args.rrd})")
    for line in outputs.track_lines(summary, args.file):
        say(line)
    say(f"wrote {out / 'track.parquet'} and {out / 'summary.json'}")
    return 0


def cmd_regress(args):
    from . import regress

    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    try:
        checks = regress.run_suite(args.suite, update=args.update, workers=args.workers or 1,
                                   only=args.case)
    except regress.RegressError as exc:
        raise UsageError(str(exc)) from None
    failures = [c for c in checks if not c.ok]
    cases = sorted({c.case for c in checks if c.ok or c.metric != "case"})
    if args.update and not failures:
        say(f"wrote goldens of {len(cases)} cases in {args.suite}/golden")
        return 0
    for line in regress.table(checks, failures_only=not args.verbose):
        say(line)
    better = [c for c in checks if c.note == "better"]
    unmatched = [c for c in failures if c.tolerance in regress.NO_COMPARISON]
    say(f"{len(cases)} cases, {len(checks)} metrics: {len(failures) - len(unmatched)} worse "
        "than their golden"
        + (f", {len(unmatched)} without a comparison" if unmatched else "")
        + (f", {len(better)} better (pin them with --update)" if better else ""))
    return 1 if failures else 0


def _printable(text):
    """``text`` with control characters (a NUL from a binary file, say) escaped: one clean
    line for the terminal."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _fmt(v):
    return "n/a" if v is None or v != v else f"{v:.4f}"



def rrd_options(sp, where, which, why=""):
    """--rrd-dir, --rrd-runs and --rrd-failed of a batch or a study."""
    sp.add_argument("--rrd-dir", metavar="DIR", help=f"write Rerun recordings of chosen runs "
                    f"{where}")
    sp.add_argument("--rrd-runs", metavar="LIST", help=f"{which}: indices and ranges, "
                    "e.g. 0-9,15")
    sp.add_argument("--rrd-failed", action="store_true", help="also record the runs whose "
                    "track diverged or ended while bearings still came, or whose NEES left its "
                    f"95 %% chi-square band{why}")

def build_parser():
    names = ", ".join(builtin_names())
    p = Parser(
        prog="cosim",
        description="UAV sense-and-avoid encounters with angle-only tracking: simulate, "
                    "track, summarise.",
        epilog=EPILOG_MAIN.format(names=names),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version",
                   version=f"cosim {package_version()} (uav-cosim)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("list", help="the built-in scenarios with their descriptions",
                        description="List the built-in scenarios: name, truth, description.",
                        epilog="example:\n  cosim list",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.set_defaults(func=cmd_list)

    def common(sp, optional=False):
        sp.add_argument("scenario", metavar="NAME|FILE", nargs="?" if optional else None,
                        help=f"a built-in scenario ({names}) or a TOML file")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key with a TOML value (lists are replaced "
                             "whole); repeatable")

    def job_options(sp, what, job, overwrite_help):
        """The options ``cosim batch`` and ``cosim risk`` share: the scenario, runs, seed and
        folder, the workers and where they run, --resume and --overwrite."""
        common(sp, optional=True)
        need = sp.add_argument_group("required (except with --resume DIR)")
        need.add_argument("--runs", type=int, metavar="N", help=f"number of {what}")
        need.add_argument("--out", metavar="DIR", help="output folder")
        sp.add_argument("--seed", type=int, metavar="S", help=f"root seed (default "
                        f"{DEFAULT_SEED}; with --resume: the folder's)")
        sp.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all cores)")
        sp.add_argument("--backend", choices=batch_mod.BACKENDS, default="processes",
                        help="where the chunks run (dask and ray are optional extras)")
        sp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="an existing Dask scheduler or Ray cluster address (default: a local "
                             "one)")
        sp.add_argument("--resume", metavar="DIR", default=None,
                        help=f"finish {job} in DIR without redoing its finished runs")
        sp.add_argument("--overwrite", action="store_true", help=overwrite_help)

    sp = sub.add_parser("show", help="print the resolved scenario as TOML",
                        description="Print the resolved scenario (defaults, file, --set) as "
                                    "TOML.",
                        epilog="example:\n  cosim show thesis-B --set tracker.filter=\"imm\"",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    common(sp)
    sp.set_defaults(func=cmd_show)

    sp = sub.add_parser("run", help="one encounter: run.parquet, record.parquet, summary.json",
                        description="Simulate and track one encounter; write DIR/run.parquet "
                                    "(one row per sample: truth, bearing, estimate, sigma, "
                                    "model probabilities), DIR/record.parquet (what the "
                                    "tracker was given: bearings and own-ship navigation, the "
                                    "input of cosim track, docs/record-format.md) and "
                                    "DIR/summary.json (DIR: --out, default out/run).",
                        epilog="examples:\n  cosim run thesis-A --seed 1 --out out/run1\n"
                               "  cosim track out/run1/record.parquet --out out/track   "
                               "# track its bearings again, without truth\n"
                               "  cosim run jsbsim-A --seed 1 --rrd encounter.rrd   "
                               "# then: rerun encounter.rrd",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    common(sp)
    sp.add_argument("--seed", type=int, default=DEFAULT_SEED, metavar="S",
                    help=f"root seed (default {DEFAULT_SEED}); the run is run 0 of a batch with "
                         "this seed")
    sp.add_argument("--out", default="out/run", metavar="DIR",
                    help="output folder (default: out/run)")
    sp.add_argument("--overwrite", action="store_true",
                    help="replace another job's files in --out DIR (otherwise a folder that "
                         "holds another run, batch or track is refused)")
    sp.add_argument("--rrd", metavar="FILE", help="also write a Rerun recording of the run "
                    "(open it with: rerun FILE)")
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("batch", help="seeded runs on processes or a cluster: metrics, tables",
                        description="Run N seeded encounters on local processes (spawn), a Dask "
                                    "or a Ray cluster and write DIR/metrics.json, runs.parquet, "
                                    "run_facts.parquet, scenario.toml and versions.json. Runs "
                                    "are streamed to DIR/parts/ as chunks finish, so --resume "
                                    "DIR finishes a killed batch. The same seed gives the same "
                                    "runs.parquet bytes with any --workers or --backend.",
                        epilog="examples:\n  cosim batch thesis-A --runs 30 --seed 1 --out out/A "
                               "--workers 2\n  cosim batch --resume out/A\n"
                               "  cosim batch thesis-A --runs 5000 --seed 1 --out out/big "
                               "--backend dask --scheduler tcp://host:8786",
                        usage="cosim batch NAME|FILE --runs N --out DIR [--seed S] [options]\n"
                              "       cosim batch --resume DIR [--workers N] [--backend ...]",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    job_options(sp, "runs", "the batch", "replace another job's files in --out DIR "
                "(otherwise a folder that holds another batch, run or track is refused)")
    rrd_options(sp, "here (run-NNNNNN.rrd)", "runs to record",
                "; run_facts.parquet says why (recorded_because)")
    sp.set_defaults(func=cmd_batch)
    sp = sub.add_parser("risk", help="risk ratios: the runs flown unmitigated, mitigated on our "
                                     "tracker and on the oracle arms",
                        description="Fly every encounter four ways on the same seeds (the same "
                                    "turbulence and camera noise): unmitigated, mitigated on our "
                                    "tracker, and two oracle studies: mitigated on the "
                                    "sensor-oracle (the true state while the camera sees the "
                                    "intruder, from its first detection) and on the oracle (the "
                                    "true state at every frame), each arm a batch folder in DIR; "
                                    "then write DIR/risk.json (risk ratio, induced risk ratio "
                                    "and LoWC ratio with their standard errors and bootstrap "
                                    "95 % CIs, as DEGAS defines them; the counts behind them; "
                                    "the runs that failed; the alert statistics) and print the "
                                    "table (docs/avoidance.md). Exit status 1 when a run failed "
                                    "in an arm (unless --allow-failures).",
                        epilog="examples:\n  cosim risk daa-risk --runs 500 --seed 1 --out out/risk"
                               "\n  cosim risk daa-risk --target-halfwidth 0.05 --max-runs 10000 "
                               "--seed 1 --out out/ci\n  cosim risk --resume out/risk",
                        usage="cosim risk NAME|FILE --runs N --out DIR [--seed S] [options]\n"
                              "       cosim risk NAME|FILE --target-halfwidth H --max-runs N "
                              "--out DIR [--seed S] [options]\n"
                              "       cosim risk --resume DIR [--workers N] [--backend ...]",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    job_options(sp, "encounters (a fixed study; or --target-halfwidth with --max-runs)",
                "the study", "replace another job's files in --out DIR (otherwise a folder "
                "that holds another study, batch, run or track is refused)")
    seq = sp.add_argument_group("a study to the confidence asked for")
    seq.add_argument("--target-halfwidth", type=float, metavar="H", default=None,
                     help="fly blocks of encounters until the 95 %% CI half-width of our "
                          "tracker's risk ratio is at most H (checked after each block, in run "
                          "order), or --max-runs have flown")
    seq.add_argument("--max-runs", type=int, metavar="N", default=None,
                     help="the most encounters a --target-halfwidth study flies")
    seq.add_argument("--proposal", choices=("scenario", "adaptive"), default=None,
                     help="where encounters are drawn from: the scenario's own [sample] "
                          "proposal, or adaptive (a pilot block from it, then cross-entropy "
                          "importance sampling of the miss distances and relative heading); "
                          "default: adaptive with --target-halfwidth, scenario with --runs")
    seq.add_argument("--block-runs", type=int, metavar="N", default=None,
                     help="runs per block of a staged study (default 100; later blocks a tenth "
                          "of the runs flown)")
    sp.add_argument("--allow-failures", type=int, metavar="N", default=None,
                    help="accept up to N runs that failed in an arm (left out of every ratio, "
                         "the table says how many) instead of exiting 1")
    rrd_options(sp, "here, each arm's in DIR/ARM (run-NNNNNN.rrd)",
                "runs to record in every arm")
    sp.set_defaults(func=cmd_risk)
    sp = sub.add_parser("encounters", help="the encounters of an encounter-model scenario, "
                                           "sampled, not flown: tracks and weights as CSV",
                        description="Sample the encounters of a geometry.kind = \"uncor\" "
                                    "scenario (MIT LL's uncorrelated encounter model, paired as "
                                    "its encounter generation tool pairs tracks; run i as a "
                                    "batch with this seed draws it) without flying them, and "
                                    "write DIR/tracks/run-NNNNNN.csv (per aircraft and second: "
                                    "position, altitude, airspeed, heading, vertical rate, turn "
                                    "rate, acceleration), DIR/geometry.csv (per encounter: the "
                                    "miss distances, the weight), DIR/encounters.json and "
                                    "DIR/scenario.toml (docs/traffic.md).",
                        epilog="example:\n  cosim encounters daa-uncor --runs 5 --seed 1 --out D",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    common(sp)
    need = sp.add_argument_group("required")
    need.add_argument("--runs", type=int, metavar="N", required=True, help="encounters")
    need.add_argument("--seed", type=int, metavar="S", required=True, help="root seed")
    need.add_argument("--out", metavar="DIR", required=True, help="output folder")
    sp.add_argument("--overwrite", action="store_true",
                    help="replace another job's files in --out DIR (otherwise a folder that "
                         "holds another job is refused)")
    sp.set_defaults(func=cmd_encounters)
    sp = sub.add_parser("track", help="track your own bearings: track.parquet, summary.json",
                        description="Track a recorded file of bearings and own-ship navigation "
                                    "(CSV or Parquet, docs/record-format.md) with the "
                                    "simulator's tracker defaults, and write DIR/track.parquet "
                                    "(per row: track_id, live, updated, z1..z6 and their "
                                    "sigmas, range, range rate, time to go, the estimated "
                                    "target position, NIS, model probabilities) and "
                                    "DIR/summary.json. No truth is needed.",
                        epilog="examples:\n  cosim run thesis-A --seed 1 --out out/run1 && "
                               "cosim track out/run1/record.parquet --out out/track\n"
                               "  cosim track flight.csv --out out/track --init-range-m 3000 "
                               "   # a range guess narrows the prior\n"
                               "  cosim run daa-crossing --seed 5 --out D && cosim track "
                               "D/record.parquet --scenario daa-crossing --out E\n"
                               "  cosim track flight.parquet --out out/t "
                               "--set tracker.filter=\"imm\" --rrd track.rrd",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.add_argument("file", metavar="FILE", help="the record (.csv or .parquet)")
    need = sp.add_argument_group("required")
    need.add_argument("--out", metavar="DIR", required=True, help="output folder")
    sp.add_argument("--scenario", metavar="NAME|FILE", default=None,
                    help="take the sensor, tracker and DAA settings from this scenario (a "
                         "built-in or a TOML file); default: the scenario defaults")
    sp.add_argument("--init-range-m", type=float, default=None, metavar="R",
                    help="a range guess (m) that narrows the prior (sigma "
                         "tracker.p1_sigma_range_m); optional")
    sp.add_argument("--init-closing-speed-mps", type=float, default=None, metavar="V",
                    help="a closing-speed guess (m/s, positive closing) that narrows the prior "
                         "(sigma tracker.p1_sigma_speed_mps); optional")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="tracker.KEY=VALUE (or sensor.sigma_az_mrad, sensor.sigma_el_mrad, "
                         "sensor.fov_az_deg, sensor.fov_el_deg, sensor.detection_range_m, "
                         "sensor.detection_model, sensor.detection_width_m, "
                         "daa.KEY); repeatable")
    sp.add_argument("--overwrite", action="store_true",
                    help="replace another job's files in --out DIR (otherwise a folder that "
                         "holds another track, run or batch is refused)")
    sp.add_argument("--rrd", metavar="FILE", help="also write a Rerun recording (bearings, "
                    "own-ship, estimate, covariance; no truth)")
    sp.set_defaults(func=cmd_track)

    from .regress import SUITE_DIR

    sp = sub.add_parser("regress", help="the fixed-seed regression suite against its goldens",
                        description="Run the committed regression suite (fixed-seed cases with "
                                    "golden metrics) and fail with a table (case, metric, "
                                    "golden, now, tolerance) where the tracker got worse.",
                        epilog="examples:\n  cosim regress\n  cosim regress --update   # "
                               "after a change you mean",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.add_argument("--suite", default=str(SUITE_DIR), metavar="DIR",
                    help="suite folder with suite.toml and golden/ (default: the committed one)")
    sp.add_argument("--update", action="store_true", help="rewrite the goldens")
    sp.add_argument("--case", action="append", help="run only this case (repeatable)")
    sp.add_argument("--workers", type=int, default=None, help="worker processes per case")
    sp.add_argument("--verbose", action="store_true", help="print every metric, not only "
                    "failures")
    sp.set_defaults(func=cmd_regress)
    return p


def main(argv=None):
    """Exit status: 0 done; 1 the work failed (a run, a chunk that could not be finished, a
    write during the work, a regression); 2 bad input (a scenario key, a flag, a file or
    folder that cannot be used, checked before the work starts); 128 + N stopped by signal N
    (130 SIGINT, 143 SIGTERM), the batch folder resumable."""
    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _raise_stopped) if main_thread else None
    command = "cosim"
    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        command = f"cosim {args.command}"
        if extra:
            subcommands = next(a for a in parser._actions
                               if isinstance(a, argparse._SubParsersAction))
            subcommands.choices[args.command].unrecognized(extra)
        return args.func(args)
    except (ScenarioError, UsageError, batch_mod.BatchError, folders.FolderRefused,
            outputs.UnusableFolder) as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 2
    except (batch_mod.BatchIncomplete, outputs.OutputError) as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 1
    except batch_mod.BatchInterrupted as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM (Stopped) outside a batch's pool
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"{command}: interrupted by {signal.Signals(signum).name}"
              f"{getattr(exc, 'note', '')}", file=sys.stderr)
        return 128 + signum
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
