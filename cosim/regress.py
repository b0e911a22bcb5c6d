"""Regression against fixed seeds: a committed suite of cases with golden metrics.

A suite is a folder with ``suite.toml`` (its cases and tolerances) and ``golden/CASE.json``
(the metrics the tracker had when the goldens were last written with ``--update``). Each case is
a scenario (built-in or a file beside the suite), ``--set`` overrides, a number of runs and a
seed; the same seed gives the same numbers bit for bit, so the tolerances only absorb what other
platforms' floating point may do, and a real change of the tracker shows.

A metric fails when it got *worse* by more than its tolerance: an RMSE rose by more than its
relative tolerance, ANEES or ANIS moved further from its degrees of freedom (6, 2) by more than
its absolute tolerance, or more runs failed. Improvements pass (and are reported), so
``--update`` can pin them.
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
from .scenario.schema import BUILTIN_DIR, resolve

# Package data (cosim/regression/), so that `cosim regress` runs from a plain install too.
SUITE_DIR = Path(__file__).resolve().parent / "regression"
RMSE_TIMES_S = (5.0, 8.0, 10.0, 12.0, 15.0)
DEFAULT_TOLERANCE = {"rmse_rel": 0.02, "anees_abs": 0.25, "anis_abs": 0.08}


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


def load_suite(suite_dir=SUITE_DIR):
    suite_dir = Path(suite_dir)
    with open(suite_dir / "suite.toml", "rb") as fh:
        suite = tomllib.load(fh)
    tol = dict(DEFAULT_TOLERANCE, **suite.get("tolerance", {}))
    return suite["case"], tol


def compare(name, golden, now, tol):
    checks = []
    for metric, g in golden.items():
        n = now.get(metric)
        if metric in ("failed_runs", "diverged_tracks"):
            ok = n is not None and n <= g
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
    """Run every case; compare with (or, with ``update``, rewrite) its golden. Returns checks."""
    suite_dir = Path(suite_dir)
    cases, tol = load_suite(suite_dir)
    checks = []
    for case in cases:
        if only and case["name"] not in only:
            continue
        now = case_metrics(case, suite_dir, workers)
        path = suite_dir / "golden" / f"{case['name']}.json"
        if update or not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, {"case": case, "metrics": now})
            checks += [Check(case["name"], k, v, v, "written", True, "golden written")
                       for k, v in now.items()]
            continue
        golden = json.loads(path.read_text())
        if golden["case"] != case:
            checks.append(Check(case["name"], "case", 0.0, 0.0, "same set-up", False,
                                "the case changed since its golden: run with --update"))
            continue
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
