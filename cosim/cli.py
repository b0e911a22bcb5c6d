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
import os
import sys
import time
from pathlib import Path

from tracker.records import record_columns

from .io import outputs
from .run import batch as batch_mod
from .run import folders
from .scenario import ScenarioError, builtin_descriptions, builtin_names, resolve, to_toml

EPILOG_MAIN = """examples:
  cosim list
  cosim show thesis-A
  cosim run thesis-A --seed 1 --out out/run1
  cosim run jsbsim-A --seed 1 --rrd encounter.rrd      # then: rerun encounter.rrd
  cosim batch thesis-A --runs 30 --seed 1 --out out/A --set tracker.filter="imm"
  cosim track flight.csv --out out/track --init-range-m 3000 --init-closing-speed-mps 150
  cosim encounters daa-uncor --runs 5 --seed 1 --out out/enc   # sampled, not flown

built-in scenarios: {names} (cosim list describes them)
"""


class UsageError(Exception):
    pass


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


def _rrd_target(text):
    """--rrd FILE, checked before the run: a .rrd name, not a folder, in a folder that exists
    and takes new files."""
    rrd = Path(text)
    if rrd.suffix != ".rrd":
        raise UsageError(f"--rrd {text}: allowed: a file name ending in .rrd")
    if rrd.is_dir():
        raise UsageError(f"--rrd {text}: is a directory; allowed: a file name ending in .rrd")
    if not rrd.parent.is_dir():
        raise UsageError(f"--rrd {text}: the folder {rrd.parent} does not exist")
    outputs.ensure_folder(rrd.parent, "--rrd", label=f"--rrd {text}")
    return rrd


def cmd_run(args):
    sc = _scenario(args)
    if args.seed < 0:
        raise UsageError("--seed: allowed: an integer >= 0")
    out = _out_dir(args.out)
    batch_mod.check_fits(sc, 1, 1, 1)
    rrd = _rrd_target(args.rrd) if args.rrd else None
    job = folders.job_digest("run", sc, args.seed, None if rrd is None else str(rrd))
    with folders.claim_folder(out, "run", job, f"{sc['name']}, seed {args.seed}",
                              overwrite=args.overwrite, rerun=True) as claim:
        return _run_into(claim, sc, args.seed, rrd)


def _run_into(claim, sc, seed, rrd):
    out = claim.path
    result = batch_mod.run_chunk(sc, seed, [0], keep_arrays=True, keep_encounters=True)
    if result.failed:
        print(f"cosim run: the run failed: {result.failed[0]}", file=sys.stderr)
        return 1
    outputs.write_table(out / "run.parquet", result.columns[0])
    # What the tracker was given (bearings, navigation, mounting): cosim track reproduces the
    # run's estimates from it alone.
    outputs.write_table(out / "record.parquet", record_columns(result.encounters[0].record()))
    summary = outputs.run_summary(result, sc, seed)
    status = 0
    if rrd is not None:  # after the run's table: a recording that fails loses nothing else
        spec = batch_mod.RecordSpec(str(rrd.parent), frozenset([0]), targets=((0, str(rrd)),))
        written = batch_mod.record_run(spec, sc, seed, 0, result.encounters[0],
                                       result.view, 0)
        summary["recording"] = written
        if written.startswith("error: "):
            print(f"cosim run: {written[len('error: '):]}", file=sys.stderr)
            status = 1
        else:
            say(f"wrote {written} (open it with: rerun {written})")
    outputs.write_json(out / "summary.json", summary)
    claim.finish()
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
        return sc, runs, seed, Path(args.resume), meta
    if not args.scenario:
        raise UsageError("NAME|FILE: missing; allowed: a built-in scenario or a TOML file "
                         "(or --resume DIR)")
    for flag, value in (("--runs", args.runs), ("--seed", args.seed), ("--out", args.out)):
        if value is None:
            raise UsageError(f"{flag}: required (except with --resume DIR); allowed: see "
                             f"cosim {command} --help")
    sc = _scenario(args)
    runs, seed = args.runs, args.seed
    if runs < 1 or runs > MAX_RUNS:
        raise UsageError(f"--runs: got {runs}; allowed: an integer in [1, {MAX_RUNS}]")
    if seed < 0:
        raise UsageError("--seed: allowed: an integer >= 0")
    return sc, runs, seed, None, None


def cmd_batch(args):
    sc, runs, seed, out, meta = _job_inputs(args, "batch", batch_mod.read_batch_meta, "batch")
    if out is None:
        out = _out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    workers = args.workers or batch_mod.default_workers()
    record = _record_spec(args, runs)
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
    if record is not None:
        _report_recordings(out)
    say(f"{wall:.1f} s on {workers} workers ({args.backend}); wrote {out}/metrics.json, "
        "runs.parquet, run_facts.parquet, scenario.toml, versions.json, chunks.json")
    return 0 if doc["runs_ok"] else 1


def cmd_risk(args):
    from .run import risk_study

    sc, runs, seed, out, _ = _job_inputs(args, "risk", risk_study.read_study, "study")
    if out is None:
        if sc["daa"]["avoid"] != "turn":
            say(f"cosim risk: {sc['name']} has daa.avoid = {sc['daa']['avoid']!r}: the "
                "mitigated arms fly as the unmitigated one (every ratio 1)")
        out = _out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    workers = args.workers or batch_mod.default_workers()
    t0 = time.perf_counter()
    try:
        doc = risk_study.run_study(sc, runs, seed, out, workers, args.backend, args.scheduler,
                                   resume=bool(args.resume), overwrite=args.overwrite,
                                   progress=batch_mod.Progress())
    except risk_study.RiskInterrupted as exc:
        print(f"cosim risk: {exc}", file=sys.stderr)
        return 128 + exc.signum
    wall = time.perf_counter() - t0
    for line in risk_study.summary_table(doc):
        say(line)
    say(f"{wall:.1f} s on {workers} workers ({args.backend}); wrote {out}/risk.json and the "
        "arms' batches (" + ", ".join(f"{out}/{a}" for a in risk_study.ARMS) + ")")
    return 0 if doc["runs"]["in_every_arm"] else 1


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
                             encounters.file_digest(config.model_file))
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


def _record_spec(args, runs):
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
    import pyarrow.parquet as pq

    path = Path(out) / "run_facts.parquet"
    if not path.exists():
        return
    facts = pq.read_table(path).to_pydict()
    n = len(facts["run"])
    for run, rec, why in zip(facts["run"], facts.get("recording", [None] * n),
                             facts.get("recorded_because", [None] * n), strict=True):
        if rec is None:
            continue
        if rec.startswith("error: "):
            print(f"  run {run}: recording failed: {rec[len('error: '):]}", file=sys.stderr)
        else:
            say(f"  run {run}: {rec} ({why})")


def cmd_track(args):
    import math

    from tracker.records import RecordError, load_record

    from .run import tracking

    for flag, value, ok, allowed in (
            ("--init-range-m", args.init_range_m, lambda v: v > 0, "a number > 0"),
            ("--init-closing-speed-mps", args.init_closing_speed_mps, lambda v: True, "a number")):
        if value is not None and not (math.isfinite(value) and ok(value)):
            raise UsageError(f"{flag}: got {value:g}; allowed: {allowed}")
    sc = tracking.tracking_scenario(args.set or [], args.scenario)
    tracking.check_start(sc, args.init_range_m, args.init_closing_speed_mps)
    out = _out_dir(args.out)
    if args.rrd:
        _rrd_target(args.rrd)
    try:
        record = load_record(args.file)
    except FileNotFoundError:
        raise UsageError(f"{args.file}: no such file") from None
    except (RecordError, OSError, ValueError) as exc:  # pyarrow's parse errors are ValueErrors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        first = first.removeprefix(f"{args.file}: ")  # named once
        raise UsageError(f"{args.file}: {first}") from None
    job = folders.job_digest("track", folders.file_sha256(args.file), sc, args.init_range_m,
                             args.init_closing_speed_mps, args.rrd)
    what = ", ".join([Path(args.file).name] + [
        f"{name} {value:g} {unit}" for name, value, unit in (
            ("initial range", args.init_range_m, "m"),
            ("closing speed", args.init_closing_speed_mps, "m/s")) if value is not None])
    with folders.claim_folder(out, "track", job, what, overwrite=args.overwrite,
                              rerun=True) as claim:
        return _track_into(claim, args, record, sc)


def _track_into(claim, args, record, sc):
    from .run import tracking

    out = claim.path
    res = tracking.track_file_record(record, sc, args.init_range_m, args.init_closing_speed_mps)
    res.daa = tracking.track_daa(record, res, sc)  # columns, summary and recording show it
    init = {"init_range_m": args.init_range_m,
            "init_closing_speed_mps": args.init_closing_speed_mps,
            "start": tracking.start_used(sc, args.init_range_m, args.init_closing_speed_mps)}
    if args.scenario:
        init["scenario"] = args.scenario
    summary = tracking.track_summary(record, res, sc, init, args.file)
    outputs.write_table(out / "track.parquet", tracking.track_columns(record, res))
    outputs.write_json(out / "summary.json", summary)
    claim.finish()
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


def _fmt(v):
    return "n/a" if v is None or v != v else f"{v:.4f}"


def build_parser():
    names = ", ".join(builtin_names())
    p = argparse.ArgumentParser(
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
        need.add_argument("--seed", type=int, metavar="S", help="root seed")
        need.add_argument("--out", metavar="DIR", help="output folder")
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

    sp = sub.add_parser("run", help="one encounter: run.parquet and summary.json",
                        description="Simulate and track one encounter; write DIR/run.parquet "
                                    "(one row per sample: truth, bearing, estimate, sigma, "
                                    "model probabilities) and DIR/summary.json.",
                        epilog="examples:\n  cosim run thesis-A --seed 1 --out out/run1\n"
                               "  cosim run jsbsim-A --seed 1 --rrd encounter.rrd   "
                               "# then: rerun encounter.rrd",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    common(sp)
    sp.add_argument("--seed", type=int, default=0, help="root seed (default 0); the run is "
                    "run 0 of a batch with this seed")
    sp.add_argument("--out", default="out/run", metavar="DIR", help="output folder")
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
                        usage="cosim batch NAME|FILE --runs N --seed S --out DIR [options]\n"
                              "       cosim batch --resume DIR [--workers N] [--backend ...]",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    job_options(sp, "runs", "the batch", "replace another job's files in --out DIR "
                "(otherwise a folder that holds another batch, run or track is refused)")
    sp.add_argument("--rrd-dir", metavar="DIR", help="write Rerun recordings of chosen runs "
                    "here (run-NNNNNN.rrd)")
    sp.add_argument("--rrd-runs", metavar="LIST", help="runs to record: indices and ranges, "
                    "e.g. 0-9,15")
    sp.add_argument("--rrd-failed", action="store_true", help="also record the runs whose "
                    "track diverged or ended while bearings still came, or whose NEES left its "
                    "95 %% chi-square band; run_facts.parquet says why (recorded_because)")
    sp.set_defaults(func=cmd_batch)
    sp = sub.add_parser("risk", help="risk ratios: the runs flown unmitigated, mitigated on our "
                                     "tracker and on the oracle",
                        description="Fly every encounter three ways on the same seeds (the same "
                                    "turbulence and camera noise): unmitigated, mitigated on our "
                                    "tracker, and mitigated on the oracle (the true relative "
                                    "state as the estimate: the limit of the avoidance logic), "
                                    "each arm a batch folder in DIR; then write DIR/risk.json "
                                    "(risk ratio, induced risk ratio and LoWC ratio with their "
                                    "standard errors and bootstrap 95 % CIs, as DEGAS defines "
                                    "them; the counts behind them; the alert statistics) and "
                                    "print the table (docs/avoidance.md).",
                        epilog="examples:\n  cosim risk daa-risk --runs 500 --seed 1 --out out/risk"
                               "\n  cosim risk --resume out/risk",
                        usage="cosim risk NAME|FILE --runs N --seed S --out DIR [options]\n"
                              "       cosim risk --resume DIR [--workers N] [--backend ...]",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    job_options(sp, "encounters", "the study", "replace another job's files in --out DIR "
                "(otherwise a folder that holds another study, batch, run or track is refused)")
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
                        epilog="examples:\n  cosim track flight.csv --out out/track\n"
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
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, UsageError, batch_mod.BatchError, folders.FolderRefused,
            outputs.UnusableFolder) as exc:
        print(f"cosim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (batch_mod.BatchIncomplete, outputs.OutputError) as exc:
        print(f"cosim {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except batch_mod.BatchInterrupted as exc:
        print(f"cosim {args.command}: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
