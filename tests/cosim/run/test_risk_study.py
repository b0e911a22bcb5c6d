"""cosim risk: the three arms on the same seeds, risk.json, the printed table, a study's folder
(its lock, an interrupt with real signals, resume to the same bytes), and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import risk_study
from tests.cosim.faults import cosim_popen, cosim_run, kill_quietly, parts_done, wait_for

ROOT = Path(__file__).resolve().parents[3]

# Kinematic head-on encounters, importance-sampled over the miss distance: fast, and a conflict
# in most runs
HEAD_ON = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=28", "geometry.vmd_m=-10",
           "geometry.relative_heading_deg=180", "duration_s=40", "uav.maneuvers=[]",
           "tracker.initial_guess=\"truth\"", "sensor.sigma_az_mrad=1", "sensor.sigma_el_mrad=1",
           'sample={"geometry.hmd_m" = {dist = "piecewise-uniform", edges = [-900.0, -150.0, '
           '150.0, 900.0], weights = [0.25, 0.5, 0.25], nominal = {dist = "uniform", low = '
           '-900.0, high = 900.0}}}']


def sets(extra=()):
    return sum((["--set", s] for s in (*HEAD_ON, *extra)), [])


def test_avoidance_off_in_both_arms_gives_ratios_of_exactly_one(tmp_path, capsys):
    out = tmp_path / "off"
    assert main(["risk", "thesis-C", "--runs", "6", "--seed", "2", "--out", str(out),
                 "--workers", "1", *sets()]) == 0
    doc = json.loads((out / "risk.json").read_text())
    for arm in ("tracker", "sensor-oracle", "oracle"):
        for key in ("risk_ratio", "lowc_ratio"):
            block = doc[key][arm]
            if block["value"] is not None:  # no nominal event: no ratio
                assert block["value"] == 1.0 and block["ci95"] == [1.0, 1.0], (key, arm)
        assert doc["lowc_ratio"][arm]["value"] == 1.0
        assert doc["induced_risk_ratio"][arm]["value"] in (0.0, None)
    assert doc["runs"]["in_every_arm"] == 6 and doc["weighted"]
    text = capsys.readouterr().out
    assert "daa.avoid = 'off'" in text
    assert risk_study.TABLE_HEADER in text


def test_the_study_writes_its_arms_ratios_and_table(tmp_path, capsys):
    out = tmp_path / "on"
    assert main(["risk", "thesis-C", "--runs", "6", "--seed", "2", "--out", str(out),
                 "--workers", "2", *sets(["daa.avoid=\"turn\""])]) == 0
    doc = json.loads((out / "risk.json").read_text())
    facts = {arm: pq.read_table(out / arm / "run_facts.parquet").to_pylist()
             for arm in risk_study.ARMS}
    # the arms flew the same encounters (the same draws, the same weights)
    for arm in ("tracker", "sensor-oracle", "oracle"):
        assert [f["drawn:geometry.hmd_m"] for f in facts[arm]] == \
            [f["drawn:geometry.hmd_m"] for f in facts["unmitigated"]]
        assert json.loads((out / arm / "batch.json").read_text())["arm"] == arm
    # the counts behind the ratios are the arms' own facts
    w = [f["weight"] for f in facts["unmitigated"]]
    lowc0 = [f["lowc"] for f in facts["unmitigated"]]
    for arm in ("tracker", "sensor-oracle", "oracle"):
        c = doc["counts"][arm]["lowc"]
        lowc = [f["lowc"] for f in facts[arm]]
        assert c["unmitigated_events"] == sum(lowc0) and c["mitigated_events"] == sum(lowc)
        nominal = sum(x for x, y in zip(w, lowc0, strict=True) if y)
        assert c["unmitigated_weighted"] == pytest.approx(nominal)
        v = doc["lowc_ratio"][arm]["value"]
        assert v == pytest.approx(sum(x for x, y in zip(w, lowc, strict=True) if y) / nominal)
        assert v < 0.5  # the avoidance works
        assert doc["alerts"][arm]["avoided_runs"] >= 3
    assert sum(lowc0) >= 4
    text = capsys.readouterr().out.splitlines()
    i = text.index(risk_study.TABLE_HEADER)
    assert text[i + 1] == "|---|---|---|---|"
    assert [row.split(" | ")[0] for row in text[i + 2:i + 5]] == [
        "| our tracker", "| sensor-oracle (an oracle study)", "| oracle (an oracle study)"]
    assert "oracle studies" in doc["oracle_note"] and "not a bound" in doc["oracle_note"]
    assert "limit of this avoidance logic" not in "\n".join(text)
    # every ratio of every mitigated arm, each with its value, se and interval
    for key in ("risk_ratio", "induced_risk_ratio", "lowc_ratio"):
        assert set(doc[key]) == {"tracker", "sensor-oracle", "oracle"}
        for block in doc[key].values():
            assert set(block) == {"value", "se", "ci95"}
    # scripts/risk_figure.py draws the study
    png = tmp_path / "risk.png"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "risk_figure.py"), str(out),
                          "--out", str(png)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_study_folder_is_one_job(tmp_path, capsys):
    """A second study, or a batch, on a folder a study holds is refused (exit 2); a study on a
    folder holding a finished study needs --overwrite or --resume."""
    out = tmp_path / "busy"
    proc = cosim_popen("risk", "thesis-C", "--runs", "30", "--seed", "1", "--out", out,
                       "--workers", "1", *sets(["daa.avoid=\"turn\""]),
                       env={"COSIM_CHUNK_RUNS": "3"})
    try:
        wait_for(lambda: (out / "unmitigated" / "batch.json").exists(), "the study", proc)
        for cmd in ("risk", "batch"):
            rc, _, err = cosim_run(cmd, "thesis-C", "--runs", "2", "--seed", "1", "--out",
                                   out, "--workers", "1", *sets())
            assert rc == 2, err
            assert "another cosim risk is running" in err and "pid" in err
        # nor may another job write inside the study's folder, beside its own arms
        rc, _, err = cosim_run("batch", "thesis-C", "--runs", "2", "--seed", "1", "--out",
                               out / "inner", "--workers", "1", *sets())
        assert rc == 2 and "inside the folder of another job" in err, err
        assert not (out / "inner").exists()
    finally:
        kill_quietly(proc)


@pytest.mark.parametrize("sig", [signal.SIGTERM])
def test_an_interrupted_study_resumes_to_the_same_bytes(tmp_path, sig):
    args = ["thesis-C", "--runs", "6", "--seed", "4", "--workers", "1",
            *sets(["daa.avoid=\"turn\""])]
    env = {"COSIM_CHUNK_RUNS": "2"}
    ref = tmp_path / "ref"
    rc, _, err = cosim_run("risk", *args, "--out", ref, env=env)
    assert rc == 0, err
    out = tmp_path / "cut"
    proc = cosim_popen("risk", *args, "--out", out, env=env)
    try:
        wait_for(lambda: parts_done(out / "tracker") >= 1, "the tracker arm's first part",
                 proc)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 128 + sig, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"cosim risk: interrupted by {signal.Signals(sig).name}: kept "
                               "unmitigated complete, tracker ")
    assert lines[0].endswith(f"resume with: cosim risk --resume {out}")
    assert not (out / "risk.json").exists()
    rc, _, err = cosim_run("risk", "--resume", out, "--workers", "2", env=env)
    assert rc == 0, err
    assert (out / "risk.json").read_bytes() == (ref / "risk.json").read_bytes()
    for arm in risk_study.ARMS:
        assert (out / arm / "run_facts.parquet").read_bytes() == \
            (ref / arm / "run_facts.parquet").read_bytes()


@pytest.mark.parametrize("argv, message", [
    (["risk", "thesis-C", "--runs", "0", "--seed", "1", "--out", "X"], "--runs"),
    (["risk", "thesis-C", "--seed", "1", "--out", "X"], "--runs: required"),
    (["risk", "--resume", "nowhere"], "not a risk study folder"),
    (["risk", "thesis-C", "--runs", "2", "--seed", "1", "--out", "X", "--set",
      "daa.avoid=\"dodge\""], "daa.avoid"),
    (["risk", "thesis-C", "--runs", "2", "--target-halfwidth", "0.1", "--max-runs", "9",
      "--seed", "1", "--out", "X"], "--runs: a study to a --target-halfwidth takes --max-runs"),
    (["risk", "thesis-C", "--target-halfwidth", "0.1", "--seed", "1", "--out", "X"],
     "--target-halfwidth and --max-runs: allowed only together"),
    (["risk", "thesis-C", "--target-halfwidth", "0", "--max-runs", "9", "--seed", "1", "--out",
      "X"], "--target-halfwidth: got 0; allowed: a number > 0"),
    (["risk", "thesis-C", "--target-halfwidth", "nan", "--max-runs", "9", "--seed", "1",
      "--out", "X"], "--target-halfwidth: got nan"),
    (["risk", "thesis-C", "--target-halfwidth", "0.1", "--max-runs", "0", "--seed", "1",
      "--out", "X"], "--max-runs: got 0"),
    (["risk", "thesis-C", "--runs", "5", "--block-runs", "2", "--seed", "1", "--out", "X"],
     "--block-runs: a study in blocks only"),
    (["risk", "thesis-C", "--runs", "5", "--allow-failures", "-1", "--seed", "1", "--out", "X"],
     "--allow-failures: got -1"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / a) if a in ("X", "nowhere") else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "X").exists()
