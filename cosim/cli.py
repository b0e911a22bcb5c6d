"""The ``cosim`` command: show a scenario, run one encounter, run a seeded batch.

Orchestration only: everything it does is a call into ``scenario``, ``engine``, ``batch`` and
``outputs``. Bad input (a scenario key, a flag) ends with one line naming it, exit status 2,
and nothing written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .io import outputs
from .run import batch as batch_mod
from .scenario import ScenarioError, builtin_names, resolve, to_toml

EPILOG_MAIN = """examples:
  cosim show thesis-A
  cosim run thesis-A --seed 1 --out out/run1
  cosim run jsbsim-A --seed 1 --rrd encounter.rrd      # then: rerun encounter.rrd
  cosim batch thesis-A --runs 30 --seed 1 --out out/A --set tracker.filter="imm"

built-in scenarios: {names}
"""


class UsageError(Exception):
    pass


# A batch streams its runs to disk chunk by chunk, but the merge holds one row of facts per run
# (about 1 kB) in memory: a million runs is about a gigabyte.
MAX_RUNS = 1_000_000


def _scenario(args):
    return resolve(args.scenario, args.set or [])


def _out_dir(path):
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    return out


def cmd_show(args):
    sys.stdout.write(to_toml(_scenario(args)))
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
    outputs.ensure_folder(out, "--out")
    result = batch_mod.run_chunk(sc, args.seed, [0], keep_arrays=True,
                                 keep_encounters=rrd is not None)
    if result.failed:
        print(f"cosim run: the run failed: {result.failed[0]}", file=sys.stderr)
        return 1
    outputs.write_table(out / "run.parquet", result.columns[0])
    summary = outputs.run_summary(result, sc, args.seed)
    status = 0
    if rrd is not None:  # after the run's table: a recording that fails loses nothing else
        spec = batch_mod.RecordSpec(str(rrd.parent), frozenset([0]), targets=((0, str(rrd)),))
        written = batch_mod.record_run(spec, sc, args.seed, 0, result.encounters[0],
                                       result.view, 0)
        summary["recording"] = written
        if written.startswith("error: "):
            print(f"cosim run: {written[len('error: '):]}", file=sys.stderr)
            status = 1
        else:
            print(f"wrote {written} (open it with: rerun {written})")
    outputs.write_json(out / "summary.json", summary)
    rr = summary["rrel_at_s"]
    print(f"{sc['name']} seed {args.seed}: {summary['bearings']} bearings, closest approach "
          f"{summary['miss_distance_m']:.0f} m at {summary['closest_approach_s']:.1f} s; "
          f"rrel at 10 s {_fmt(rr.get('10'))}, at 20 s {_fmt(rr.get('20'))}")
    print(f"wrote {out / 'run.parquet'} and {out / 'summary.json'}")
    return status


def cmd_batch(args):
    if args.resume:
        meta = batch_mod.read_batch_meta(args.resume)
        sc, runs, seed = meta["scenario"], meta["runs"], meta["seed"]
        for flag, given, there in (("--runs", args.runs, runs), ("--seed", args.seed, seed)):
            if given is not None and given != there:
                raise UsageError(f"{flag}: got {given}, but the batch in {args.resume} has "
                                 f"{there}; allowed: leave it out or give the same")
        if args.scenario or args.set:
            raise UsageError("--resume: takes the scenario from the batch folder; allowed: "
                             "no NAME|FILE and no --set with --resume")
        if args.out is not None or args.overwrite:
            raise UsageError("--resume: finishes the batch in its own folder; allowed: no "
                             "--out and no --overwrite with --resume")
        out = Path(args.resume)
    else:
        if not args.scenario:
            raise UsageError("NAME|FILE: missing; allowed: a built-in scenario or a TOML file "
                             "(or --resume DIR)")
        for flag, value in (("--runs", args.runs), ("--seed", args.seed), ("--out", args.out)):
            if value is None:
                raise UsageError(f"{flag}: missing; allowed: see cosim batch --help")
        sc = _scenario(args)
        runs, seed = args.runs, args.seed
        if runs < 1 or runs > MAX_RUNS:
            raise UsageError(f"--runs: got {runs}; allowed: an integer in [1, {MAX_RUNS}]")
        if seed < 0:
            raise UsageError("--seed: allowed: an integer >= 0")
        out = _out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers: allowed: an integer >= 1")
    workers = args.workers or batch_mod.default_workers()
    record = _record_spec(args, runs)
    t0 = time.perf_counter()
    try:
        doc = batch_mod.run_batch_to_dir(sc, runs, seed, out, workers, args.backend,
                                         args.scheduler, resume=bool(args.resume),
                                         progress=batch_mod.Progress(), record=record,
                                         overwrite=args.overwrite)
    except outputs.UnusableFolder:
        raise
    except outputs.OutputError as exc:  # during the batch: what finished is kept
        raise outputs.OutputError(exc.path, f"{exc.cause}; the finished chunks are kept: "
                                  f"resume with: cosim batch --resume {out}") from None
    wall = time.perf_counter() - t0
    for line in outputs.summary_table(doc):
        print(line)
    for f in doc["failed"]:
        print(f"  run {f['run']} failed: {f['reason']}", file=sys.stderr)
    if record is not None:
        _report_recordings(out)
    print(f"{wall:.1f} s on {workers} workers ({args.backend}); wrote {out}/metrics.json, "
          "runs.parquet, run_facts.parquet, scenario.toml, versions.json, chunks.json")
    return 0 if doc["runs_ok"] else 1


def _record_spec(args, runs):
    if not args.rrd_dir:
        if args.rrd_runs or args.rrd_failed:
            raise UsageError("--rrd-runs/--rrd-failed: allowed only with --rrd-dir DIR")
        return None
    chosen = set()
    for part in (args.rrd_runs or "").split(","):
        if not part.strip():
            continue
        try:
            r = int(part)
        except ValueError:
            raise UsageError(f"--rrd-runs: got {part!r}; allowed: run indices like 0,5,7"
                             ) from None
        if not 0 <= r < runs:
            raise UsageError(f"--rrd-runs: run {r} is not in the batch; allowed: 0 .. "
                             f"{runs - 1}")
        chosen.add(r)
    if not chosen and not args.rrd_failed:
        raise UsageError("--rrd-dir: allowed with --rrd-runs 0,5,7 and/or --rrd-failed")
    folder = Path(args.rrd_dir)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"--rrd-dir {args.rrd_dir}: exists and is not a directory")
    return batch_mod.RecordSpec(str(folder), frozenset(chosen), bool(args.rrd_failed))


def _report_recordings(out):
    import pyarrow.parquet as pq

    path = Path(out) / "run_facts.parquet"
    if not path.exists():
        return
    facts = pq.read_table(path).to_pydict()
    for run, rec in zip(facts["run"], facts.get("recording", []), strict=False):
        if rec is None:
            continue
        if rec.startswith("error: "):
            print(f"  run {run}: recording failed: {rec[len('error: '):]}", file=sys.stderr)
        else:
            print(f"  run {run}: {rec}")


def cmd_regress(args):
    from . import regress

    try:
        checks = regress.run_suite(args.suite, update=args.update, workers=args.workers or 1,
                                   only=args.case)
    except regress.RegressError as exc:
        raise UsageError(str(exc)) from None
    failures = [c for c in checks if not c.ok]
    cases = sorted({c.case for c in checks if c.ok or c.metric != "case"})
    if args.update and not failures:
        print(f"wrote goldens of {len(cases)} cases in {args.suite}/golden")
        return 0
    for line in regress.table(checks, failures_only=not args.verbose):
        print(line)
    better = [c for c in checks if c.note == "better"]
    print(f"{len(cases)} cases, {len(checks)} metrics: {len(failures)} failed"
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
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp, optional=False):
        sp.add_argument("scenario", metavar="NAME|FILE", nargs="?" if optional else None,
                        help=f"a built-in scenario ({names}) or a TOML file")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key with a TOML value (lists are replaced "
                             "whole); repeatable")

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
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    common(sp, optional=True)
    sp.add_argument("--runs", type=int, help="number of runs")
    sp.add_argument("--seed", type=int, help="root seed")
    sp.add_argument("--out", metavar="DIR", help="output folder")
    sp.add_argument("--workers", type=int, default=None,
                    help="worker processes (default: all cores)")
    sp.add_argument("--backend", choices=batch_mod.BACKENDS, default="processes",
                    help="where the chunks run (dask and ray are optional extras)")
    sp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="an existing Dask scheduler or Ray cluster address (default: a local "
                         "one)")
    sp.add_argument("--resume", metavar="DIR", default=None,
                    help="finish the batch in DIR without redoing its finished runs")
    sp.add_argument("--overwrite", action="store_true",
                    help="replace the batch files already in --out DIR (otherwise a folder "
                         "that holds a batch is refused)")
    sp.add_argument("--rrd-dir", metavar="DIR", help="write Rerun recordings of chosen runs "
                    "here (run-NNNNNN.rrd)")
    sp.add_argument("--rrd-runs", metavar="LIST", help="runs to record, e.g. 0,5,7")
    sp.add_argument("--rrd-failed", action="store_true", help="also record runs whose track "
                    "diverged or whose run-averaged NEES lies outside its 95 %% band")
    sp.set_defaults(func=cmd_batch)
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
    except (ScenarioError, UsageError, batch_mod.BatchError, outputs.UnusableFolder) as exc:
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
