"""Every script in scripts/ runs, as a user runs it (``python scripts/NAME.py ...``, its quick
option where it is long), so that none can rot unseen. ``COVERED`` names the test that runs
each script; a new script without one fails here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"

# script -> the test (file::function) that runs it
COVERED = {
    "airframe_envelopes.py": "tests/cosim/truth/test_histories.py::"
                             "test_the_envelope_script_remakes_the_table",
    "autopilot_check.py": "tests/test_scripts.py::test_autopilot_check",
    "bench.py": "tests/test_scripts.py::test_bench_quick",
    "daa_alerting_table.py": "tests/cosim/run/test_risk.py::test_daa_alerting_table_script",
    "doc_figures.py": "tests/scripts/test_doc_figures.py::"
                      "test_the_quick_figures_hold_and_a_moved_one_is_named",
    "filter_table.py": "tests/test_scripts.py::test_filter_table_quick",
    "particle_convergence.py": "tests/test_scripts.py::test_particle_convergence",
    "realism_table.py": "tests/test_scripts.py::test_realism_table",
    "reliability_diagram.py": "tests/cosim/run/test_risk.py::test_reliability_diagram_script",
    "reproduce_thesis.py": "tests/cosim/test_thesis_reproduction.py::"
                           "test_quick_reproduction_writes_report_figures_and_verdicts",
    "rerun_screenshot.py": "tests/test_scripts.py::test_rerun_screenshot_recording_only",
    "risk_figure.py": "tests/cosim/run/test_risk_study.py::"
                      "test_the_study_writes_its_arms_ratios_and_table",
    "risk_cost.py": "tests/cosim/run/test_risk_cluster.py::test_risk_cost_script_quick",
    "risk_proposals.py": "tests/cosim/run/test_risk_sequential.py::"
                         "test_risk_proposals_script_quick",
    "track_example.py": "tests/test_scripts.py::test_track_example",
    "traffic_flown.py": "tests/cosim/traffic/test_traffic_scripts.py::test_flown_script_quick",
    "traffic_sampler.py": "tests/cosim/traffic/test_traffic_scripts.py::test_sampler_script_quick",
    "traffic_weights.py": "tests/cosim/traffic/test_traffic_scripts.py::test_weights_script_quick",
    "tune_tracker.py": "tests/test_scripts.py::test_tune_tracker",
}


def script(name, *args, cwd):
    res = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)], cwd=cwd,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, f"{name}: exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_every_script_is_run_by_a_named_test():
    assert sorted(p.name for p in SCRIPTS.glob("*.py")) == sorted(COVERED)
    for name, node in COVERED.items():
        path, func = node.split("::")
        assert re.search(rf"^def {func}\(", (ROOT / path).read_text(), re.M), (name, node)


def test_track_example(tmp_path):
    """The record it writes loads, both filters track it to the end, the range error shrinks
    from about the guess's 10 % to under 1 %."""
    out = script("track_example.py", "--out", tmp_path, cwd=tmp_path)
    assert (tmp_path / "example_record.csv").exists()
    assert f"record: {tmp_path / 'example_record.csv'} (201 rows, " in out
    rows = [line.split("|") for line in out.splitlines() if re.match(r"^\s+\d+\.\d +\d", line)]
    first, last = rows[0], rows[-1]
    assert 0.05 < float(first[1].split()[0]) < 0.2  # guessed 3300 m for 3000
    assert all(abs(float(cell.split()[0])) < 0.01 for cell in last[1:])
    assert "msc-ekf: track lived to the end" in out and "imm: track lived to the end" in out


def test_autopilot_check(tmp_path):
    """Both aircraft, right and left: the achieved turn rate within 0.5 % of the command and
    the S-turn ending within 0.5 deg of its heading (the README's table)."""
    out = script("autopilot_check.py", cwd=tmp_path)
    turns = [line.split() for line in out.splitlines()
             if re.match(r"^(c172x|t6texan2)\s+(right|left)\s", line)]
    assert sorted((r[0], r[1]) for r in turns) == [("c172x", "left"), ("c172x", "right"),
                                                   ("t6texan2", "left"), ("t6texan2", "right")]
    for r in turns:
        assert abs(float(r[3]) - 100.0) < 0.5, r  # achieved / commanded, %
        assert abs(float(r[-2])) < 0.5, r  # S end, deg
    assert "Straight and level, 30 s" in out


BENCH_SAYS = {
    "encounter": ("tracked-imm/bare-jsbsim: ", "closed-loop/bare-jsbsim: ",
                  "risk-encounter/bare-jsbsim: "),
    "autopilot": "python-skeleton/xml-autopilot (cost beyond bare): ",
    "tracker": ("imm 1 run / filterpy: ", "reference-pf 1 run / default 1 run: "),
    "batch": "this machine: pure-CPU processes",
    "logging": "jsbsim-A ",
    "daa": "DAA / tracker",
}


@pytest.mark.parametrize("what", sorted(BENCH_SAYS))
def test_bench_quick(tmp_path, what):
    """Each benchmark runs end to end once (--quick: its numbers mean nothing)."""
    out = script("bench.py", what, "--quick", cwd=tmp_path)
    says = BENCH_SAYS[what]
    for line in (says,) if isinstance(says, str) else says:
        assert line in out, out
    if what == "tracker":  # the particle reference costs far more than the default track
        ratio = re.search(r"^reference-pf 1 run / default 1 run: ([0-9.]+)$", out, re.M)
        assert ratio and float(ratio.group(1)) > 1.0, out
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing left in the cwd


def test_realism_table(tmp_path):
    out = script("realism_table.py", "--scenario", "thesis-A", "--runs", "2", "--workers", "1",
                 "--rows", "calm, perfect", "detection probability 0.8", cwd=tmp_path)
    rows = [line for line in out.splitlines() if line.startswith("| calm") or
            line.startswith("| detection")]
    assert len(rows) == 2 and all(line.count("|") == 11 for line in rows), out
    assert "n/a" not in rows[0]


def test_tune_tracker(tmp_path):
    out = script("tune_tracker.py", "thesis-A", "--runs", "2", "--workers", "1", "--try",
                 "tracker.sigma_q_mps2=0.01", cwd=tmp_path)
    assert "thesis-A: 2 of 2 runs simulated" in out
    assert "| as the scenario says |" in out and "| tracker.sigma_q_mps2=0.01 |" in out


def test_rerun_screenshot_recording_only(tmp_path):
    """What the screenshot script does without a graphics stack: its options and the
    recording it would open in the viewer (the viewer and its screenshot need a Vulkan
    driver, not on a machine of the suite's kind)."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "run.rrd"
    out = script("rerun_screenshot.py", "--scenario", "thesis-B", "--set",
                 'tracker.filter="imm"', "--keep-rrd", rrd, "--recording-only", cwd=tmp_path)
    assert out.startswith(f"{rrd}: ")
    entities = {line.split()[0] for line in RrdReader(rrd).store().summary().splitlines()
                if line.strip()}
    for e in ("/world/uav", "/world/intruder", "/world/estimate", "/plots/nees"):
        assert e in entities, e
    res = subprocess.run([sys.executable, str(SCRIPTS / "rerun_screenshot.py"),
                          "--recording-only"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2 and "--recording-only needs --keep-rrd FILE" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]


def test_filter_table_quick(tmp_path):
    """--quick: 3 runs, our tracker, the reference, the bound and the wide Gaussian, printed
    and written (JSON, Markdown); a bad row is one line, exit 2, nothing written."""
    import json

    out = script("filter_table.py", "thesis-A", "--quick", "--workers", "1", "--out",
                 tmp_path / "t", cwd=tmp_path)
    assert out.startswith("thesis-A: 3 of 3 runs (seed 1); reference 200 particles, ")
    doc = json.loads((tmp_path / "t" / "filter_table.json").read_text())
    assert [r["name"] for r in doc["rows"]] == ["ours", "pf", "bound", "8x1"]
    assert doc["times_s"] == [2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0]
    table = (tmp_path / "t" / "filter_table.md").read_text()
    assert table in out and table.count("\n") == 6
    rows = {r["name"]: r for r in doc["rows"]}
    assert rows["pf"]["ratio_to_reference"] == [1.0] * 7
    assert rows["bound"]["anees_time_mean"] is None and rows["ours"]["diverged_tracks"] == 0
    assert "| ours (16 x 8 mixture of MSC-EKFs) | " in table
    res = subprocess.run([sys.executable, str(SCRIPTS / "filter_table.py"), "thesis-A",
                          "--quick", "--rows", "ours", "nonsense", "--out", tmp_path / "bad"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip().count("\n") == 0 and "--rows: unknown nonsense" in res.stderr
    assert not (tmp_path / "bad").exists()


def test_particle_convergence(tmp_path):
    """Two counts on the same 2 short runs: the RMSE table, the ratio, the CPU seconds, and a
    verdict (exit 0 converged, 1 not: 50 particles on 2 runs may be either)."""
    res = subprocess.run([sys.executable, str(SCRIPTS / "particle_convergence.py"), "thesis-A",
                          "--runs", "2", "--seed", "1", "--particles", "50", "--workers", "1",
                          "--set", "duration_s=3"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode in (0, 1), res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("thesis-A: 2 runs (seed 1), prior range ")
    assert "speed (20.0, 120.0) m/s" in lines[0]  # thesis-A's own prior (tracker.prior_*)
    row = next(line.split() for line in lines if line.startswith("   2.0 "))
    assert abs(float(row[2]) / float(row[1]) - float(row[3])) < 2e-3
    assert "CPU seconds per run with 200 particles: " in res.stdout
    assert lines[-1] == ("converged" if res.returncode == 0 else
                         "not converged (a ratio beyond 1 +- 0.03)")
