"""The figures the README and docs/*.md quote, each with the command that makes it.

Every quoted number is marked in the markdown, invisibly on GitHub:

    rrel RMSE <!-- fig:daa-random-rrel-10s -->0.219<!-- /fig --> at 10 s

(a block, such as a printed summary, is marked the same way around its lines). A figure is
made by a *source*, a ``cosim ...`` command or a script run into a fresh folder, and read
from what it wrote (a ``metrics.json`` key, ``run_facts.parquet``, a printed line) or from
the scenario defaults. Slow sources carry, beside their figures in the doc, the date and commit
they were measured on:

    <!-- stamp:daa-random-200 -->measured 2026-12-25 at 9622d65<!-- /stamp -->

    python scripts/doc_figures.py --list             # every figure, its source and doc
    python scripts/doc_figures.py --check            # re-run the quick sources, compare
    python scripts/doc_figures.py --check --slow     # ... and the slow ones
    python scripts/doc_figures.py --quick --check    # only the quick ones (what a test runs)
    python scripts/doc_figures.py --write [--slow]   # rewrite the docs' values (and stamps)
    python scripts/doc_figures.py --write --only daa-random-anees --use daa-random-200=out/R
                                    # read a folder its command already wrote

A figure is compared at the precision the doc prints it (its format). ``--check`` exits 1
naming each figure that moved, with its doc value and the new one; 2 on a doc that lacks a
registered figure's marker, holds a marker no figure registers or one that opens a line
(markdown would show that line raw), or a slow figure without its source's stamp in the same
file. A stamp's commit is the last one that changed the code (cosim, tracker, aircraft,
scripts), so a docs-only commit does not move it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

FIG = re.compile(r"<!-- fig:([\w.-]+) -->(.*?)<!-- /fig -->", re.S)
STAMP = re.compile(r"<!-- stamp:([\w.-]+) -->(.*?)<!-- /stamp -->", re.S)


@dataclass(frozen=True)
class Source:
    """A command whose output the figures are read from; ``{out}`` is a fresh folder.
    ``argv`` None: nothing is run (the figure reads the package's defaults)."""
    name: str
    argv: tuple[str, ...] | None
    quick: bool

    def shown(self) -> str:
        if self.argv is None:
            return "the scenario defaults (cosim.scenario.schema.DEFAULTS)"
        argv = [Path(self.argv[0]).name, *self.argv[1:]]
        return " ".join(a for a in argv if a != "--out" and a != "{out}").replace(
            " {out}/", " DIR/")


@dataclass(frozen=True)
class Figure:
    name: str
    source: str
    read: Callable[[Path, str], object]   # (output folder, stdout) -> value
    how: str                              # how it is read, for --list
    fmt: str = "{}"
    docs: tuple[str, ...] = field(default=())   # where it sits (checked against the markers)

    def text(self, value) -> str:
        return self.fmt.format(value)


def metrics(*keys, file="metrics.json"):
    def read(out: Path, stdout: str):
        value = json.loads((out / file).read_text())
        for k in keys:
            value = value[k]
        return value
    return read, f"{file} " + ".".join(map(str, keys))


def default(section, key):
    def read(out: Path, stdout: str):
        from cosim.scenario.schema import DEFAULTS
        return DEFAULTS[section][key]
    return read, f"DEFAULTS[{section!r}][{key!r}]"


def printed(pattern, group=1):
    rx = re.compile(pattern, re.M)

    def read(out: Path, stdout: str):
        m = rx.search(stdout)
        if m is None:
            raise ValueError(f"no printed line matches {pattern!r}")
        return m.group(group)
    return read, f"printed line /{pattern}/"


def daa_block(out: Path, stdout: str):
    lines = [ln for ln in stdout.splitlines() if ln.startswith(("DAA ", "Brier "))]
    return "\n```\n" + "\n".join(lines) + "\n```\n"


def recorded_share(out: Path, stdout: str):
    import pyarrow.parquet as pq
    facts = pq.read_table(out / "run_facts.parquet").to_pylist()
    n = sum(1 for r in facts if r.get("recorded_because"))
    return f"{n} ({100.0 * n / len(facts):.1f} %"


def anees_window(lo_s, hi_s):
    def read(out: Path, stdout: str):
        m = json.loads((out / "metrics.json").read_text())
        vals = [a for t, a in zip(m["time_s"], m["anees"], strict=True)
                if lo_s <= t <= hi_s and a is not None and math.isfinite(a)]
        return sum(vals) / len(vals)
    return read, f"metrics.json mean of anees over {lo_s}-{hi_s} s"


def clear_runs(out: Path, stdout: str):
    daa = json.loads((out / "metrics.json").read_text())["daa"]
    return daa["runs"] - daa["lowc_runs"]


def failed_runs(out: Path, stdout: str):
    return len(json.loads((out / "metrics.json").read_text())["failed"])


WELL_CLEAR_M = (671.0, 137.0)   # DO-365 non-cooperative DTHR 2200 ft, ZTHR 450 ft


def false_alert_misses(out: Path, stdout: str):
    """Where the false alerts' encounters pass: outside the volume horizontally or vertically
    (run_facts.parquet hmd_m, vmd_m of the runs that alerted and kept well clear)."""
    import pyarrow.parquet as pq
    facts = [r for r in pq.read_table(out / "run_facts.parquet").to_pylist()
             if r["alert_time_s"] is not None and not r["lowc"]]
    if not facts:
        return "none"
    horiz = sorted(abs(r["hmd_m"]) for r in facts if abs(r["hmd_m"]) > WELL_CLEAR_M[0])
    vert = sorted(abs(r["vmd_m"]) for r in facts if abs(r["hmd_m"]) <= WELL_CLEAR_M[0])
    parts = []
    if horiz:
        parts.append(f"{len(horiz)} passing {horiz[0]:.0f}-{horiz[-1]:.0f} m off horizontally")
    if vert:
        parts.append(f"{len(vert)} {vert[0]:.0f}-{vert[-1]:.0f} m off vertically")
    return " and ".join(parts)


def alert_times(out: Path, stdout: str):
    """The alerted runs' first alert: median (10th-90th percentile), run_facts.parquet."""
    import numpy as np
    import pyarrow.parquet as pq
    t = [r["alert_time_s"] for r in pq.read_table(out / "run_facts.parquet").to_pylist()
         if r["alert_time_s"] is not None]
    p10, p50, p90 = np.percentile(t, [10, 50, 90])
    return f"{p50:.1f} s (10th-90th percentile {p10:.1f}-{p90:.1f}"


def share(count_key, of_key):
    def read(out: Path, stdout: str):
        daa = json.loads((out / "metrics.json").read_text())["daa"]
        of = daa[of_key] if of_key == "lowc_runs" else daa["runs"] - daa["lowc_runs"]
        return 100.0 * daa[count_key] / of
    return read, f"metrics.json 100 * daa.{count_key} / daa.{of_key}"


def live_steps(out: Path, stdout: str):
    return sum(json.loads((out / "metrics.json").read_text())["daa"]["reliability"]["count"])


def observed_between(lo, hi):
    def read(out: Path, stdout: str):
        rel = json.loads((out / "metrics.json").read_text())["daa"]["reliability"]
        freq = [f for a, b, f in zip(rel["bin_edges"][:-1], rel["bin_edges"][1:],
                                      rel["observed_frequency"], strict=True)
                if a >= lo - 1e-9 and b <= hi + 1e-9]
        return f"{100 * min(freq):.0f}-{100 * max(freq):.0f}"
    return read, f"metrics.json daa.reliability observed_frequency of the bins {lo}-{hi}"


def brier_line(out: Path, stdout: str):
    brier = json.loads((out / "metrics.json").read_text())["daa"]["brier_at_s"]
    return ", ".join(f"{brier[t]:.3f}" for t in ("2", "5", "8", "10", "12", "15", "20"))


ALERT_TABLE = ("--thresholds", "0.2,0.3,0.5,0.7", "--confirm", "3,10,15")


def alerting_table(out: Path, stdout: str):
    """scripts/daa_alerting_table.py on the batch folder (no re-run), the default rule bold."""
    from cosim.scenario.schema import DEFAULTS
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "daa_alerting_table.py"),
                          str(out), *ALERT_TABLE], capture_output=True, text=True, check=True)
    rule = f"| {DEFAULTS['daa']['alert_probability']:g} | " \
           f"{DEFAULTS['daa']['alert_confirm_steps']:d} |"
    rows = []
    for line in res.stdout.strip().splitlines():
        if line.startswith(rule):
            line = "| " + " | ".join(f"**{c.strip()}**" for c in line.strip("|").split("|")) \
                + " |"
        rows.append(line)
    return "\n" + "\n".join(rows) + "\n"


def run_fact(run, key):
    def read(out: Path, stdout: str):
        import pyarrow.parquet as pq
        return pq.read_table(out / "run_facts.parquet").to_pylist()[run][key]
    return read, f"run_facts.parquet run {run} {key}"


def first_decision(run, what):
    """The run's first avoidance decision (run_facts.parquet avoid_decisions[0]): its straight-on
    band, its lowest level turn ("lowest": band at change), the change chosen."""
    def read(out: Path, stdout: str):
        import pyarrow.parquet as pq
        d = pq.read_table(out / "run_facts.parquet").to_pylist()[run]["avoid_decisions"][0]
        level = [(b, c) for b, c, a in zip(d["bands"], d["maneuvers"]["change_deg"],
                                           d["maneuvers"]["altitude_m"], strict=True)
                 if a is None]
        if what == "straight":
            return f"{level[0][0]:.3f}"
        if what == "lowest":
            b, c = min(level)
            return f"{c:+.0f} deg ({b:.3f})"
        if what == "chosen":
            return f"{d['maneuvers']['change_deg'][d['chosen']]:+.0f} deg, {d['stage']}"
        return f"{d[what]:.1f}"
    return read, f"run_facts.parquet run {run} avoid_decisions[0] {what}"


def _recorded(out: Path) -> list[str]:
    import pyarrow.parquet as pq
    return [r["recorded_because"] for r in pq.read_table(out / "run_facts.parquet").to_pylist()
            if r.get("recorded_because")]


def recorded_count(out: Path, stdout: str):
    return len(_recorded(out))


def recorded_nees(out: Path, stdout: str):
    """Of the runs --rrd-failed recorded, those recorded on their NEES alone."""
    return sum(1 for why in _recorded(out) if why.startswith("NEES"))


def recorded_diverged(out: Path, stdout: str):
    """Of the runs --rrd-failed recorded, those whose track diverged or ended early."""
    return sum(1 for why in _recorded(out) if not why.startswith("NEES"))


def range_at(t_s):
    """The run's range estimate against the truth, its sigma and the CV model's probability at
    t_s (run.parquet: 1/z1, the truth from rrel, sigma_z1 / z1^2, mu1)."""
    def read(out: Path, stdout: str):
        import pyarrow.parquet as pq
        run = pq.read_table(out / "run.parquet").to_pydict()
        i = min(range(len(run["t_s"])), key=lambda k: abs(run["t_s"][k] - t_s))
        z1, rrel = run["z1_est"][i], run["rrel"][i]
        return (f"{1 / z1:.0f} m against the true {1 / z1 / (1 + rrel):.0f} m, sigma "
                f"{run['sigma_z1'][i] / z1 ** 2:.0f} m; the CV model holds {run['mu1'][i]:.3f}")
    return read, f"run.parquet at {t_s} s: 1/z1_est, the truth from rrel, sigma_z1/z1^2, mu1"


def _facts(out: Path) -> list[dict]:
    import pyarrow.parquet as pq
    return pq.read_table(out / "run_facts.parquet").to_pylist()


def facts_range(key, fmt="{:.1f}"):
    def read(out: Path, stdout: str):
        vals = [r[key] for r in _facts(out) if r.get(key) is not None]
        return f"{fmt.format(min(vals))}-{fmt.format(max(vals))}"
    return read, f"run_facts.parquet {key}: least-most"


def facts_median_abs(key):
    def read(out: Path, stdout: str):
        import numpy as np
        return float(np.median([abs(r[key]) for r in _facts(out)]))
    return read, f"run_facts.parquet median |{key}|"


def facts_count(key):
    def read(out: Path, stdout: str):
        return sum(1 for r in _facts(out) if r.get(key) is not None)
    return read, f"run_facts.parquet runs with {key}"


def table_block(out: Path, stdout: str):
    """The Markdown table a script printed (its lines that start with |)."""
    return "\n" + "\n".join(ln for ln in stdout.splitlines() if ln.startswith("|")) + "\n"


def filter_row(row, key, fmt):
    def read(out: Path, stdout: str):
        table = json.loads((out / "filter_table.json").read_text())
        r = next(r for r in table["rows"] if r["name"] == row)
        return ", ".join(fmt.format(v) for v in r[key])
    return read, f"filter_table.json row {row} {key}"


def filter_row_value(row, key):
    def read(out: Path, stdout: str):
        table = json.loads((out / "filter_table.json").read_text())
        return next(r for r in table["rows"] if r["name"] == row)[key]
    return read, f"filter_table.json row {row} {key}"


def cosim(*args):
    return (str(BIN / "cosim"), *args)


SOURCES = {s.name: s for s in [
    Source("defaults", None, quick=True),
    # the README's quick start
    Source("thesis-A-30", cosim("batch", "thesis-A", "--runs", "30", "--seed", "1",
                                "--out", "{out}"), quick=True),
    # the screenshots' runs (docs/recording.md), as the build flies them today
    Source("jsbsim-A-run", cosim("run", "jsbsim-A", "--seed", "1", "--out", "{out}"),
           quick=True),
    Source("daa-head-on-open-run", cosim("run", "daa-head-on", "--seed", "1", "--set",
                                         'daa.avoid="off"', "--out", "{out}"), quick=True),
    Source("thesis-B-imm-run", cosim("run", "thesis-B", "--seed", "1", "--set",
                                     'tracker.filter="imm"', "--out", "{out}"), quick=False),
    Source("daa-head-on-avoid-7", cosim("batch", "daa-head-on", "--runs", "2", "--seed", "7",
                                        "--set", "duration_s=70", "--out", "{out}"),
           quick=False),
    Source("daa-head-on-20-turn", cosim("batch", "daa-head-on", "--runs", "20", "--seed", "7",
                                        "--out", "{out}"), quick=False),
    Source("daa-head-on-20-off", cosim("batch", "daa-head-on", "--runs", "20", "--seed", "7",
                                       "--set", 'daa.avoid="off"', "--out", "{out}"),
           quick=False),
    Source("filter-table-daa-random", (
        sys.executable, str(ROOT / "scripts" / "filter_table.py"), "daa-random", "--runs", "200",
        "--seed", "1", "--workers", "2", "--rows", "ours", "pf", "bound", "--times", "5", "10",
        "15", "20", "--out", "{out}"), quick=False),
    Source("thesis-A-200-rrd-failed", cosim(
        "batch", "thesis-A", "--runs", "200", "--seed", "1", "--out", "{out}",
        "--rrd-dir", "{out}/rrd", "--rrd-failed"), quick=False),
    # calm JSBSim: each process flies the encounter once, so 200 runs cost seconds
    Source("jsbsim-A-200", cosim("batch", "jsbsim-A", "--runs", "200", "--seed", "1",
                                 "--out", "{out}"), quick=True),
    Source("thesis-A-200-p2", cosim(
        "batch", "thesis-A", "--runs", "200", "--seed", "1", "--set",
        'tracker.initial_guess="thesis"', "--set", 'tracker.p_init="P2"', "--out", "{out}",
        "--rrd-dir", "{out}/rrd", "--rrd-failed"), quick=False),
    Source("thesis-C-200", cosim("batch", "thesis-C", "--runs", "200", "--seed", "1",
                                 "--out", "{out}"), quick=False),
    Source("daa-random-200", cosim("batch", "daa-random", "--runs", "200", "--seed", "1",
                                   "--out", "{out}"), quick=False),
]}


def _fig(name, source, reader, fmt="{}", docs=()):
    read, how = reader if isinstance(reader, tuple) else (reader, reader.__name__)
    return Figure(name, source, read, how, fmt, tuple(docs))


FIGURES = [
    _fig("daa-alert-probability", "defaults", default("daa", "alert_probability"), "{:g}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-alert-confirm-steps", "defaults", default("daa", "alert_confirm_steps"), "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("tracker-sigma-q-default", "defaults", default("tracker", "sigma_q_mps2"), "{:g}",
         ["docs/design.md"]),
    _fig("thesis-A-30-rrel-5s", "thesis-A-30", metrics("rmse_at_s", "rrel", "5"), "{:.3f}",
         ["docs/design.md"]),
    _fig("thesis-A-30-anees", "thesis-A-30",
         metrics("anees_verdict", "time_mean"), "{:.2f}", ["docs/design.md"]),
    _fig("thesis-A-30-daa-summary", "thesis-A-30", daa_block, docs=["docs/daa.md"]),
    _fig("jsbsim-A-run-alert", "jsbsim-A-run", printed(r"^DAA: alert at ([\d.]+) s"),
         docs=["docs/recording.md"]),
    _fig("jsbsim-A-run-lowc", "jsbsim-A-run", printed(r"loss of well clear at ([\d.]+) s"),
         docs=["docs/recording.md"]),
    _fig("daa-head-on-open-run-alert", "daa-head-on-open-run",
         printed(r"^DAA: alert at ([\d.]+) s"), docs=["docs/recording.md", "docs/daa.md"]),
    _fig("daa-head-on-open-run-lowc", "daa-head-on-open-run",
         printed(r"loss of well clear at ([\d.]+) s"), docs=["docs/recording.md", "docs/daa.md"]),
    _fig("thesis-B-imm-run-12s", "thesis-B-imm-run", range_at(12.0),
         docs=["docs/recording.md"]),
    _fig("thesis-B-imm-run-daa", "thesis-B-imm-run", printed(r"^DAA: (.*?);"),
         docs=["docs/recording.md"]),
    _fig("avoid-7-alert", "daa-head-on-avoid-7", run_fact(1, "alert_time_s"), "{:.1f}",
         ["docs/avoidance.md"]),
    _fig("avoid-7-straight", "daa-head-on-avoid-7", first_decision(1, "straight"),
         docs=["docs/avoidance.md"]),
    _fig("avoid-7-lowest", "daa-head-on-avoid-7", first_decision(1, "lowest"),
         docs=["docs/avoidance.md"]),
    _fig("avoid-7-chosen", "daa-head-on-avoid-7", first_decision(1, "chosen"),
         docs=["docs/avoidance.md"]),
    _fig("avoid-7-end", "daa-head-on-avoid-7", run_fact(1, "avoid_end_s"), "{:.1f}",
         ["docs/avoidance.md"]),
    _fig("avoid-7-miss", "daa-head-on-avoid-7", run_fact(1, "miss_distance_m"), "{:.0f}",
         ["docs/avoidance.md"]),
    _fig("dho20-off-nmac", "daa-head-on-20-off", metrics("daa", "nmac_runs"), "{:d}",
         ["docs/avoidance.md"]),
    _fig("dho20-off-lowc", "daa-head-on-20-off", metrics("daa", "lowc_runs"), "{:d}",
         ["docs/avoidance.md"]),
    _fig("dho20-off-hmd", "daa-head-on-20-off", facts_median_abs("hmd_m"), "{:.1f}",
         ["docs/avoidance.md"]),
    _fig("dho20-off-alerted", "daa-head-on-20-off", metrics("daa", "alerted_runs"), "{:d}",
         ["docs/avoidance.md"]),
    _fig("dho20-turn-nmac", "daa-head-on-20-turn", metrics("daa", "mitigated", "nmac_runs"),
         "{:d}", ["docs/avoidance.md"]),
    _fig("dho20-turn-lowc", "daa-head-on-20-turn", metrics("daa", "mitigated", "lowc_runs"),
         "{:d}", ["docs/avoidance.md"]),
    _fig("dho20-turn-hmd", "daa-head-on-20-turn", facts_median_abs("hmd_m"), "{:.1f}",
         ["docs/avoidance.md"]),
    _fig("dho20-turn-alerted", "daa-head-on-20-turn", facts_count("alert_time_s"), "{:d}",
         ["docs/avoidance.md"]),
    _fig("dho20-turn-turned", "daa-head-on-20-turn",
         metrics("daa", "mitigated", "avoiding_runs"), "{:d}", ["docs/avoidance.md"]),
    _fig("dho20-turn-alert-times", "daa-head-on-20-turn", facts_range("alert_time_s"),
         docs=["docs/avoidance.md"]),
    _fig("dho20-turn-heading", "daa-head-on-20-turn", facts_range("max_heading_change_deg"),
         docs=["docs/avoidance.md"]),
    _fig("dho20-turn-ended", "daa-head-on-20-turn", facts_count("avoid_end_s"), "{:d}",
         ["docs/avoidance.md"]),
    _fig("filter-daa-table", "filter-table-daa-random", table_block,
         docs=["docs/tracking-from-bearings.md"]),
    _fig("filter-daa-pf-cost", "filter-table-daa-random",
         metrics("reference_cpu_seconds_per_run", file="filter_table.json"), "{:.2f}",
         ["docs/tracking-from-bearings.md"]),
    _fig("filter-daa-ratios", "filter-table-daa-random",
         filter_row("ours", "ratio_to_reference", "{:.2f}"),
         docs=["docs/tracking-from-bearings.md", "README.md"]),
    _fig("filter-daa-both-live", "filter-table-daa-random",
         filter_row("ours", "ratio_to_reference_both_live", "{:.2f}"),
         docs=["docs/tracking-from-bearings.md"]),
    _fig("filter-daa-scored", "filter-table-daa-random", filter_row("ours", "n_scored", "{}"),
         docs=["docs/tracking-from-bearings.md"]),
    _fig("filter-daa-bound", "filter-table-daa-random",
         filter_row("bound", "ratio_to_reference", "{:.2f}"),
         docs=["docs/tracking-from-bearings.md"]),
    _fig("filter-daa-pf-anees", "filter-table-daa-random",
         filter_row_value("pf", "anees_time_mean"), "{:.2f}",
         ["docs/tracking-from-bearings.md"]),
    _fig("thesis-A-200-recorded", "thesis-A-200-rrd-failed", recorded_share,
         docs=["README.md"]),
    _fig("thesis-A-200-rrel-5s", "thesis-A-200-rrd-failed", metrics("rmse_at_s", "rrel", "5"),
         "{:.3f}", ["docs/design.md"]),
    _fig("thesis-A-200-rrel-12s", "thesis-A-200-rrd-failed",
         metrics("rmse_at_s", "rrel", "12"), "{:.5f}", ["docs/design.md"]),
    _fig("thesis-A-200-anees", "thesis-A-200-rrd-failed", metrics("anees_verdict", "time_mean"),
         "{:.2f}", ["docs/design.md"]),
    _fig("thesis-A-200-diverged", "thesis-A-200-rrd-failed", metrics("tracks", "diverged"),
         "{:d}", ["docs/design.md"]),
    _fig("jsbsim-A-200-rrel-12s", "jsbsim-A-200", metrics("rmse_at_s", "rrel", "12"),
         "{:.5f}", ["docs/design.md"]),
    _fig("jsbsim-A-200-anees", "jsbsim-A-200", metrics("anees_verdict", "time_mean"),
         "{:.2f}", ["docs/design.md"]),
    _fig("jsbsim-A-200-diverged", "jsbsim-A-200", metrics("tracks", "diverged"), "{:d}",
         ["docs/design.md"]),
    _fig("thesis-A-200-p2-recorded", "thesis-A-200-p2", recorded_count, "{:d}",
         ["README.md"]),
    _fig("thesis-A-200-p2-diverged-runs", "thesis-A-200-p2", recorded_diverged, "{:d}",
         ["README.md"]),
    _fig("thesis-A-200-p2-nees-runs", "thesis-A-200-p2", recorded_nees, "{:d}",
         ["README.md"]),
    _fig("thesis-C-200-brier-2s", "thesis-C-200", metrics("daa", "brier_at_s", "2"),
         "{:.4f}", ["docs/daa.md"]),
    _fig("thesis-C-200-brier-5s", "thesis-C-200", metrics("daa", "brier_at_s", "5"),
         "{:.4f}", ["docs/daa.md"]),
    _fig("thesis-C-200-lead", "thesis-C-200", metrics("daa", "median_alert_lead_s"),
         "{:.1f}", ["docs/daa.md"]),
    _fig("thesis-C-200-anees", "thesis-C-200", metrics("anees_verdict", "time_mean"),
         "{:.2f}", ["docs/daa.md"]),
    _fig("thesis-C-200-anees-8-18s", "thesis-C-200", anees_window(8.0, 18.0), "{:.2f}",
         ["docs/daa.md"]),
    _fig("thesis-C-200-alerted", "thesis-C-200", metrics("daa", "alerted_runs"), "{:d}",
         ["README.md", "docs/daa.md"]),
]
for _t in ("5", "10", "15"):
    FIGURES.append(_fig(f"daa-random-rrel-{_t}s", "daa-random-200",
                        metrics("rmse_at_s", "rrel", _t), "{:.3f}",
                        ["docs/daa.md"] + (["README.md"] if _t != "5" else [])))
FIGURES += [
    _fig("daa-random-anees", "daa-random-200", metrics("anees_verdict", "time_mean"),
         "{:.2f}", ["README.md", "docs/daa.md"]),
    _fig("daa-random-lowc-runs", "daa-random-200", metrics("daa", "lowc_runs"), "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-random-missed", "daa-random-200", metrics("daa", "missed_alerts"), "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-random-false", "daa-random-200", metrics("daa", "false_alerts"), "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-random-lead", "daa-random-200", metrics("daa", "median_alert_lead_s"),
         "{:.1f}", ["README.md", "docs/daa.md"]),
    _fig("daa-random-tracks", "daa-random-200", metrics("tracks", "started"), "{:d}",
         ["docs/daa.md"]),
    _fig("daa-random-diverged", "daa-random-200", metrics("tracks", "diverged"), "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-random-failed", "daa-random-200", failed_runs, "{:d}", ["README.md"]),
    _fig("daa-random-anees-verdict", "daa-random-200", metrics("anees_verdict", "verdict"),
         docs=["README.md"]),
    _fig("daa-random-clear-runs", "daa-random-200", clear_runs, "{:d}",
         ["README.md", "docs/daa.md"]),
    _fig("daa-random-missed-pct", "daa-random-200", share("missed_alerts", "lowc_runs"),
         "{:.1f}", ["docs/daa.md"]),
    _fig("daa-random-false-pct", "daa-random-200", share("false_alerts", "clear"),
         "{:.1f}", ["docs/daa.md"]),
    _fig("daa-random-alert-times", "daa-random-200", alert_times, docs=["docs/daa.md"]),
    _fig("daa-random-live-steps", "daa-random-200", live_steps, "{:,}", ["docs/daa.md"]),
    _fig("daa-random-observed-0.1-0.5", "daa-random-200", observed_between(0.1, 0.5),
         docs=["docs/daa.md"]),
    _fig("daa-random-brier", "daa-random-200", brier_line, docs=["docs/daa.md"]),
    _fig("daa-random-alerting-table", "daa-random-200", alerting_table,
         docs=["docs/daa.md"]),
    _fig("daa-random-false-misses", "daa-random-200", false_alert_misses,
         docs=["README.md", "docs/daa.md"]),
]
BY_NAME = {f.name: f for f in FIGURES}
assert len(BY_NAME) == len(FIGURES) and all(f.source in SOURCES for f in FIGURES)


def doc_files(root: Path) -> list[Path]:
    return [p for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))]
            if p.exists()]


def markers(root: Path) -> dict[str, list[tuple[Path, int, str]]]:
    """figure name -> [(file, line, doc text)]"""
    found: dict[str, list] = {}
    for path in doc_files(root):
        text = path.read_text()
        for m in FIG.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            found.setdefault(m.group(1), []).append((path, line, m.group(2)))
    return found


def layout_errors(root: Path) -> list[str]:
    """What ties the registry to the docs: each figure marked where it says, each marker
    registered, each slow figure with its source's stamp in the same file."""
    found = markers(root)
    errors = [f"{path.relative_to(root)}:{line}: marker fig:{name} is not a registered figure"
              for name, places in found.items() if name not in BY_NAME
              for path, line, _ in places]
    for path in doc_files(root):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            # a line that opens with an HTML comment is an HTML block in markdown: the rest of
            # the line would be shown raw and the paragraph broken (a block figure's own
            # marker line is meant to be one)
            if re.match(r"\s*<!-- (fig|stamp):", line) and \
                    not re.fullmatch(r"<!-- fig:[\w.-]+ -->", line.strip()):
                errors.append(f"{path.relative_to(root)}:{n}: a marker opens the line; "
                              "start the line with a word")
    for fig in FIGURES:
        files = {str(p.relative_to(root)) for p, _, _ in found.get(fig.name, [])}
        for doc in fig.docs:
            if doc not in files:
                errors.append(f"{doc}: no marker for figure {fig.name}")
        if not SOURCES[fig.source].quick:
            for doc in files:
                stamps = {m.group(1) for m in STAMP.finditer((root / doc).read_text())}
                if fig.source not in stamps:
                    errors.append(f"{doc}: slow figure {fig.name} without its "
                                  f"<!-- stamp:{fig.source} --> (date and commit measured)")
    return errors


def run_source(src: Source, work: Path, log=sys.stderr) -> tuple[Path, str]:
    out = work / src.name
    if src.argv is None:
        return out, ""
    argv = [a.replace("{out}", str(out)) for a in src.argv]
    print(f"running {src.name}: {src.shown()}", file=log, flush=True)
    res = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{src.name}: exit {res.returncode}: {res.stderr.strip()[-2000:]}")
    return out, res.stdout


CODE = ("cosim", "tracker", "aircraft", "scripts", "pyproject.toml",
        ":(exclude)scripts/doc_figures.py")


def commit() -> str:
    """The last commit that changed what a figure is made of (the code, not the docs), and
    whether the code measured differs from it."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
    head = git("log", "-1", "--format=%h", "--abbrev=7", "--", *CODE) or "unknown"
    return head + (" with uncommitted changes" if git("status", "--porcelain", "--", *CODE)
                   else "")


def measure(figs: list[Figure], work: Path, made: dict[str, Path]) -> dict[str, str]:
    values = {}
    for name in dict.fromkeys(f.source for f in figs):
        if name in made:   # a folder the source's command already wrote
            out = made[name]
            log = out / "stdout.txt"
            stdout = log.read_text() if log.exists() else ""
        else:
            out, stdout = run_source(SOURCES[name], work)
        for fig in figs:
            if fig.source == name:
                values[fig.name] = fig.text(fig.read(out, stdout))
    return values


def write(root: Path, values: dict[str, str], stamped: set[str]) -> list[Path]:
    stamp = f"measured {datetime.date.today().isoformat()} at {commit()}"
    changed = []
    for path in doc_files(root):
        text = path.read_text()
        new = FIG.sub(lambda m: (f"<!-- fig:{m.group(1)} -->{values[m.group(1)]}<!-- /fig -->"
                                 if m.group(1) in values else m.group(0)), text)
        new = STAMP.sub(lambda m: (f"<!-- stamp:{m.group(1)} -->{stamp}<!-- /stamp -->"
                                   if m.group(1) in stamped else m.group(0)), new)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="re-run and compare (exit 1: moved); the default")
    mode.add_argument("--write", action="store_true", help="re-run and rewrite the docs")
    mode.add_argument("--list", action="store_true", help="list the figures")
    ap.add_argument("--quick", action="store_true", help="only the quick figures")
    ap.add_argument("--slow", action="store_true", help="also the slow figures")
    ap.add_argument("--only", nargs="+", metavar="FIGURE", help="only these figures")
    ap.add_argument("--use", nargs="+", default=[], metavar="SOURCE=DIR",
                    help="read a source from the folder its command already wrote (its "
                         "printed lines from DIR/stdout.txt) instead of running it")
    ap.add_argument("--root", type=Path, default=ROOT,
                    help="the folder holding README.md and docs/ (default: this repository)")
    args = ap.parse_args(argv)
    root = args.root.resolve()
    if args.only:
        unknown = [n for n in args.only if n not in BY_NAME]
        if unknown:
            print(f"doc_figures: unknown figure(s) {', '.join(unknown)}; --list names them",
                  file=sys.stderr)
            return 2
    made = {}
    for item in args.use:
        name, sep, folder = item.partition("=")
        if not sep or name not in SOURCES or not Path(folder).is_dir():
            print(f"doc_figures: --use {item}: expected SOURCE=DIR with SOURCE one of "
                  f"{', '.join(SOURCES)} and DIR an existing folder", file=sys.stderr)
            return 2
        made[name] = Path(folder)
    errors = layout_errors(root)
    if errors:
        for e in errors:
            print(f"doc_figures: {e}", file=sys.stderr)
        return 2
    found = markers(root)
    if args.list:
        for fig in FIGURES:
            src = SOURCES[fig.source]
            places = ", ".join(f"{p.relative_to(root)}:{ln}" for p, ln, _ in found[fig.name])
            doc = found[fig.name][0][2].strip().replace("\n", " ")[:40]
            print(f"{fig.name} [{'quick' if src.quick else 'slow'}] = {doc}\n"
                  f"    from: {src.shown()}\n    read: {fig.how}\n    in: {places}")
        return 0
    figs = [f for f in FIGURES if (not args.only or f.name in args.only)
            and (SOURCES[f.source].quick
                 or (not args.quick and (args.slow or f.source in made)))]
    skipped = [f.name for f in FIGURES if (not args.only or f.name in args.only)
               and f not in figs]
    with tempfile.TemporaryDirectory(prefix="doc-figures-") as work:
        try:
            values = measure(figs, Path(work), made)
        except (RuntimeError, ValueError, KeyError, OSError) as exc:
            print(f"doc_figures: {exc}", file=sys.stderr)
            return 1
    if args.write:
        stamped = {f.source for f in figs if not SOURCES[f.source].quick}
        for path in write(root, values, stamped):
            print(f"wrote {path.relative_to(root)}")
        return 0
    moved = []
    for fig in figs:
        for path, line, doc in found[fig.name]:
            if doc != values[fig.name]:
                moved.append(f"{fig.name} moved ({path.relative_to(root)}:{line}): doc "
                             f"{doc.strip()!r}, now {values[fig.name].strip()!r}")
    for m in moved:
        print(m)
    print(f"{len(figs)} figures checked, {len(moved)} moved"
          + (f"; {len(skipped)} slow ones skipped (--slow runs them)" if skipped else ""))
    return 1 if moved else 0


if __name__ == "__main__":
    sys.exit(main())
