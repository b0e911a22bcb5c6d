"""Regression against fixed seeds: a committed suite of cases with golden metrics.

A suite is a folder with ``suite.toml`` (its cases and tolerances) and ``golden/CASE.json``
(the metrics the tracker had when the goldens were last written with ``--update``). Each case is
a scenario (built-in or a file beside the suite), ``--set`` overrides, a number of runs and a
seed; the same seed gives the same numbers bit for bit, so the tolerances only absorb what other
platforms' floating point may do, and a real change of the tracker shows.

A metric fails when it got *worse* by more than its tolerance: an RMSE rose by more than its
relative tolerance, ANEES or ANIS moved further from its degrees of freedom (6, 2) by more than
its absolute tolerance, or more runs failed. Improvements pass (and are reported), so
``--update`` can pin them; a golden no run of the case could have given (negative, a count
that is not one of the case's runs, or more than ``IMPLAUSIBLE`` times the run's own value,
which would let anything pass as "better") is an error naming the file.

Nothing passes for want of a comparison: a case without a golden, a metric the golden lacks (or
the run no longer gives), and a ``--case`` that names no case all fail; only ``--update``
writes goldens. A suite or golden file that cannot be read raises ``RegressError`` naming it.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io.outputs import at_times, write_json
from .run import batch
from .scenario.schema import BUILTIN_DIR, load_toml, not_a_regular_file, resolve

# Package data (cosim/regression/), so that `cosim regress` runs from a plain install too.
SUITE_DIR = Path(__file__).resolve().parent / "regression"
RMSE_TIMES_S = (5.0, 8.0, 10.0, 12.0, 15.0)
DEFAULT_TOLERANCE = {"rmse_rel": 0.02, "anees_abs": 0.25, "anis_abs": 0.08}
# A golden RMSE, ANEES or ANIS more than this many times the run's own is not this case's (a
# real improvement of that size changes the case: pin it with --update)
IMPLAUSIBLE = 10.0


class RegressError(Exception):
    """A suite or golden file that cannot be read; the message names the file."""


@dataclass
class Check:
    case: str
    metric: str
    golden: float
    now: float
    tolerance: str
    ok: bool
    note: str = ""


def case_metrics(case, suite_dir, workers=1):
    """The metrics a case pins: rrel RMSE at fixed times, ttg RMSE at 10 s, time-mean ANEES and
    ANIS over the steps with live tracks, the number of failed runs and of diverged tracks."""
    name = case["scenario"]
    source = name if (BUILTIN_DIR / f"{name}.toml").exists() else str(suite_dir / name)
    sc = resolve(source, list(case.get("set", [])))
    res = batch.run_batch(sc, case["runs"], case["seed"], workers=workers)
    from tracker import metrics

    s = metrics.summarise(res.track_view(), res.z_true) if res.runs else None
    out = {"failed_runs": len(res.failed),
           "diverged_tracks": sum(f["diverged_tracks"] for f in res.facts)}
    if s is None:
        return out
    t = res.t
    for k, v in at_times(t, s["rmse_rrel"], RMSE_TIMES_S).items():
        out[f"rmse_rrel@{k}s"] = v
    out["rmse_ttg@10s"] = at_times(t, s["rmse_ttg"], (10.0,)).get("10")
    out["anees_mean"] = float(np.nanmean(s["anees"]))
    out["anis_mean"] = float(np.nanmean(s["anis"]))
    return {k: (None if v is None or not math.isfinite(v) else float(v)) for k, v in out.items()}


CASE_KEYS = {"name": str, "scenario": str, "runs": int, "seed": int, "set": list}
# The "tolerance" of the checks that fail for want of a comparison (not for being worse)
NO_COMPARISON = ("a golden file", "a case of the suite", "in the golden", "still measured",
                 "same set-up")


def _read_toml(path):
    kind = not_a_regular_file(path)
    if kind and kind != "a directory":
        raise RegressError(f"{path}: is {kind}, not a regular file; allowed: a suite file")
    try:
        return load_toml(path)
    except FileNotFoundError:
        raise RegressError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RegressError(f"{path}: is a directory, not a suite file") from None
    except OSError as exc:
        raise RegressError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise RegressError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from None
    except tomllib.TOMLDecodeError as exc:
        raise RegressError(f"{path}: not valid TOML ({exc})") from None


def load_suite(suite_dir=SUITE_DIR):
    """The suite's cases and tolerances, checked: each case has a unique name, a scenario,
    runs >= 1 and a seed >= 0 (and optionally a list of --set strings)."""
    path = Path(suite_dir) / "suite.toml"
    suite = _read_toml(path)
    cases = suite.get("case")
    if not isinstance(cases, list) or not cases:
        raise RegressError(f"{path}: no [[case]] tables; allowed: one or more [[case]] with "
                           "name, scenario, runs, seed")
    names = set()
    for i, case in enumerate(cases):
        where = f"{path}: case[{i}]"
        if not isinstance(case, dict):
            raise RegressError(f"{where}: not a table")
        for key, kind in CASE_KEYS.items():
            if key == "set" and key not in case:
                continue
            v = case.get(key)
            if not isinstance(v, kind) or isinstance(v, bool) or (
                    kind is int and v < (1 if key == "runs" else 0)):
                what = {"runs": "an integer >= 1", "seed": "an integer >= 0",
                        "set": "a list of KEY=VALUE strings"}.get(key, "a string")
                raise RegressError(f"{where}.{key}: got {v!r}; allowed: {what}")
        if not all(isinstance(x, str) for x in case.get("set", [])):
            raise RegressError(f"{where}.set: allowed: a list of KEY=VALUE strings")
        unknown = set(case) - set(CASE_KEYS)
        if unknown:
            raise RegressError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; allowed: "
                               + ", ".join(CASE_KEYS))
        if case["name"] in names:
            raise RegressError(f"{where}.name: {case['name']!r} is used twice")
        names.add(case["name"])
    tol = suite.get("tolerance", {})
    if not isinstance(tol, dict) or set(tol) - set(DEFAULT_TOLERANCE) or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0
            for v in tol.values()):
        raise RegressError(f"{path}: [tolerance]: allowed: " + ", ".join(DEFAULT_TOLERANCE)
                           + " as numbers >= 0")
    return cases, dict(DEFAULT_TOLERANCE, **tol)


def read_golden(path):
    """A golden file: {"case": {...}, "metrics": {name: finite number or null}}."""
    kind = not_a_regular_file(path)
    if kind:
        raise RegressError(f"{path}: is {kind}, not a regular file; allowed: a golden file")
    try:
        golden = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise RegressError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise RegressError(f"{path}: not UTF-8 text ({exc.reason})") from None
    except ValueError as exc:
        raise RegressError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(golden, dict) or not isinstance(golden.get("case"), dict) or \
            not isinstance(golden.get("metrics"), dict) or any(
                v is not None and (isinstance(v, bool) or not isinstance(v, int | float))
                for v in golden["metrics"].values()):
        raise RegressError(f"{path}: not a golden file; allowed: {{\"case\": {{...}}, "
                           "\"metrics\": {name: number or null}} as --update writes it")
    for name, v in golden["metrics"].items():
        # JSON as Python reads it takes Infinity and NaN; --update writes null for those,
        # and an infinite golden would make every value pass as "better".
        if v is not None and not math.isfinite(v):
            raise RegressError(f"{path}: metrics.{name}: got {v}; allowed: a finite number or "
                               "null (as --update writes it)")
        if v is not None and v < 0:
            raise RegressError(f"{path}: metrics.{name}: got {v:g}; allowed: a number >= 0 "
                               "(as --update writes it)")
        runs = golden["case"].get("runs")
        if name == "failed_runs" and v is not None and not (
                float(v).is_integer() and (not isinstance(runs, int) or v <= runs)):
            raise RegressError(f"{path}: metrics.{name}: got {v:g}; allowed: a count of the "
                               f"case's runs (0 .. {runs})")
    return golden


def check_plausible(path, golden, now):
    """Refuse a golden that lets anything pass as "better": an RMSE, ANEES or ANIS more than
    ``IMPLAUSIBLE`` times the run's own value."""
    for metric, g in golden.items():
        n = now.get(metric)
        if g is None or n is None or not metric.startswith(("rmse", "anees", "anis")):
            continue
        if g > IMPLAUSIBLE * max(n, 1e-12):
            raise RegressError(f"{path}: metrics.{metric}: got {g:g}, {g / max(n, 1e-12):.3g} "
                               f"times this run's {n:.6g}: not a golden of this case; allowed: "
                               f"within {IMPLAUSIBLE:g}x of the run's value (rewrite it with "
                               "cosim regress --update after a change you mean)")


def compare(name, golden, now, tol):
    checks = []
    for metric in now:
        if metric not in golden:
            checks.append(Check(name, metric, None, now[metric], "in the golden", False,
                                "missing from the golden: pin it with --update"))
    for metric, g in golden.items():
        n = now.get(metric)
        if metric not in now:
            checks.append(Check(name, metric, g, None, "still measured", False,
                                "the run no longer gives this metric"))
            continue
        if metric in ("failed_runs", "diverged_tracks"):
            ok = n is not None and g is not None and n <= g
            checks.append(Check(name, metric, g, n, "no more", ok))
            continue
        if g is None or n is None:
            checks.append(Check(name, metric, g, n, "both defined", g is None and n is None))
            continue
        if metric.startswith("rmse"):
            limit = g * (1.0 + tol["rmse_rel"])
            ok = n <= limit
            note = "better" if n < g * (1.0 - tol["rmse_rel"]) else ""
            checks.append(Check(name, metric, g, n, f"+{100 * tol['rmse_rel']:g} %", ok, note))
        else:
            dof = 6.0 if metric.startswith("anees") else 2.0
            t_abs = tol["anees_abs"] if metric.startswith("anees") else tol["anis_abs"]
            ok = abs(n - dof) <= abs(g - dof) + t_abs
            note = "better" if abs(n - dof) < abs(g - dof) - t_abs else ""
            checks.append(Check(name, metric, g, n, f"|x - {dof:g}| +{t_abs:g}", ok, note))
    return checks


def run_suite(suite_dir=SUITE_DIR, update=False, workers=1, only=None):
    """Run every case (or those named in ``only``); compare with (or, with ``update``,
    rewrite) its golden. Returns checks; a missing golden, a metric missing from a golden and
    a name in ``only`` that matches no case are failed checks."""
    suite_dir = Path(suite_dir)
    cases, tol = load_suite(suite_dir)
    checks = []
    known = {c["name"] for c in cases}
    for name in only or ():
        if name not in known:
            checks.append(Check(name, "case", None, None, "a case of the suite", False,
                                "no such case; the suite has: " + ", ".join(sorted(known))))
    for case in cases:
        if only and case["name"] not in only:
            continue
        path = suite_dir / "golden" / f"{case['name']}.json"
        golden = None if update or not path.exists() else read_golden(path)
        if golden is None and not update:
            checks.append(Check(case["name"], "golden", None, None, "a golden file", False,
                                f"no golden {path}: write it with --update"))
            continue
        now = case_metrics(case, suite_dir, workers)
        if update:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, {"case": case, "metrics": now})
            checks += [Check(case["name"], k, v, v, "written", True, "golden written")
                       for k, v in now.items()]
            continue
        if golden["case"] != case:
            checks.append(Check(case["name"], "case", None, None, "same set-up", False,
                                "the case changed since its golden: run with --update"))
            continue
        check_plausible(path, golden["metrics"], now)
        checks += compare(case["name"], golden["metrics"], now, tol)
    return checks


def table(checks, failures_only=True):
    rows = [c for c in checks if not c.ok or not failures_only]
    head = f"{'case':34s} {'metric':16s} {'golden':>12s} {'now':>12s} {'tolerance':>14s}  note"
    lines = [head, "-" * len(head)]

    def fmt(v):
        return "n/a" if v is None else f"{v:.6g}"
    for c in rows:
        lines.append(f"{c.case:34s} {c.metric:16s} {fmt(c.golden):>12s} {fmt(c.now):>12s} "
                     f"{c.tolerance:>14s}  {'FAIL ' if not c.ok else ''}{c.note}")
    return lines
