"""A risk study's failures, none of which can change its answer silently: a run that raises in
the closed loop fails alone (the others bit for bit as in its chunk), risk.json lists the failed
runs per arm, the command exits 1 unless --allow-failures accepts them, a study whose every run
fails says so in one line; resume redoes an arm whose finished files are damaged or missing;
the study says at once what it does; its arms' runs are recorded."""

import json
import signal
import time

import numpy as np
import pytest

from cosim.run import batch, closed_loop, risk_study
from cosim.scenario import resolve
from tests.cosim.faults import cosim_popen, cosim_run, kill_quietly

# Kinematic head-on encounters whose tracker starts from the thesis's guess: the initial range
# plus an error of 2.5 km sigma. With seed 9 run 3's guess is a negative range: the product
# refuses it (engine.initial_guess), inside the loop's track start.
GUESS = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=12", "geometry.vmd_m=-10",
         "geometry.relative_heading_deg=180", "duration_s=14", "uav.maneuvers=[]",
         "daa.avoid=\"turn\"", "daa.samples=8", "tracker.initial_guess=\"thesis\"",
         "tracker.random_initial_errors=true", "tracker.range_error_m=2500",
         'sample={"geometry.hmd_m" = {dist = "uniform", low = -600.0, high = 600.0}}']
SEED, BAD = 9, 3


def sets(extra=()):
    return sum((["--set", s] for s in (*GUESS, *extra)), [])


def fly(sc, runs, arm="tracker"):
    return closed_loop.fly_chunk(sc, [batch.run_seed(SEED, r) for r in runs], list(runs), arm)


def test_a_run_that_raises_in_the_loop_fails_alone_the_others_bit_for_bit():
    sc = resolve("thesis-C", GUESS)
    full = fly(sc, range(5))
    others = [r for r in range(5) if r != BAD]
    assert full.runs == others and list(full.failed) == [BAD]
    assert full.failed[BAD].startswith("ValueError: initial range guess ")
    rest = fly(sc, others)
    assert not rest.failed
    for name in ("z", "P", "live", "nis"):
        np.testing.assert_array_equal(getattr(full.track, name), getattr(rest.track, name))
    for name in ("p_lowc", "alert"):
        np.testing.assert_array_equal(getattr(full, name), getattr(rest, name))
    for a, b in zip(full.encounters, rest.encounters, strict=True):
        np.testing.assert_array_equal(a.uav_position, b.uav_position)
        np.testing.assert_array_equal(a.az, b.az)
    assert json.dumps(full.facts) == json.dumps(rest.facts)  # (NaN bands compare as text)


@pytest.fixture(scope="module")
def failed_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("failed") / "study"
    rc, stdout, err = cosim_run("risk", "thesis-C", "--runs", "5", "--seed", SEED, "--out", out,
                                "--workers", "1", *sets())
    return out, rc, stdout, err


def test_a_failed_run_is_listed_per_arm_and_the_study_exits_1(failed_study):
    out, rc, stdout, err = failed_study
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("cosim risk: error: 1 run(s) failed in an arm and are left out "
                               f"of every ratio (run {BAD} failed in unmitigated, tracker, "
                               "sensor-oracle, oracle: ValueError: initial range guess")
    assert lines[0].endswith("allowed: --allow-failures 1 to accept the ratios without them")
    doc = json.loads((out / "risk.json").read_text())
    r = doc["runs"]
    assert r["failed_in_an_arm"] == [BAD] and r["in_every_arm"] == 4 and r["flown"] == 5
    for arm in risk_study.ARMS:
        assert [f["run"] for f in r["failed"][arm]] == [BAD]
        assert "initial range guess" in r["failed"][arm][0]["reason"]
    assert doc["counts"]["tracker"]["nmac"]["runs"] == 4
    assert "1 excluded from every ratio: failed in an arm (unmitigated 1, tracker 1, " \
           "sensor-oracle 1, oracle 1" in stdout


def test_allow_failures_accepts_them_and_the_table_says_so(failed_study):
    out, _, _, _ = failed_study
    before = (out / "risk.json").read_bytes()
    rc, stdout, err = cosim_run("risk", "--resume", out, "--allow-failures", "1", "--workers",
                                "1")
    assert rc == 0, err
    assert "1 excluded from every ratio" in stdout and "allowed by --allow-failures 1" in stdout
    assert (out / "risk.json").read_bytes() == before
    rc, _, err = cosim_run("risk", "--resume", out, "--allow-failures", "0", "--workers", "1")
    assert rc == 1 and "--allow-failures 1" in err


@pytest.mark.parametrize("damage", ["truncate run_facts", "lose runs.parquet"])
def test_resume_redoes_an_arm_whose_files_are_damaged(failed_study, tmp_path, damage):
    import shutil

    src, _, _, _ = failed_study
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    ref = (out / "risk.json").read_bytes()
    if damage == "truncate run_facts":
        path = out / "tracker" / "run_facts.parquet"
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        (out / "risk.json").unlink()
    else:
        (out / "sensor-oracle" / "runs.parquet").unlink()
    rc, stdout, err = cosim_run("risk", "--resume", out, "--allow-failures", "1", "--workers",
                                "1")
    assert rc == 0, err
    arm = "tracker" if damage == "truncate run_facts" else "sensor-oracle"
    said = [line for line in stdout.splitlines() if "the arm is flown again" in line]
    assert len(said) == 1 and f"{out / arm}:" in said[0], stdout
    assert (out / "risk.json").read_bytes() == ref
    assert (out / arm / "runs.parquet").read_bytes() == (src / arm / "runs.parquet").read_bytes()


def test_a_study_whose_every_run_fails_says_so_in_one_line(tmp_path):
    out = tmp_path / "o"
    # guesses of 1000 km sigma: with seed 5 both runs' are negative ranges, refused per run
    rc, stdout, err = cosim_run("risk", "thesis-C", "--runs", "2", "--seed", "5", "--out",
                                out, "--workers", "1", *sets(["tracker.range_error_m=1e6"]))
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("cosim risk: error: every run failed in an arm (2 of 2; run 0 "
                               "failed in unmitigated, tracker, sensor-oracle, oracle: "
                               "ValueError: initial range guess "), lines[0]
    doc = json.loads((out / "risk.json").read_text())
    assert doc["runs"]["in_every_arm"] == 0 and doc["risk_ratio"]["tracker"] is None
    assert "| mitigation |" not in stdout


def test_a_big_study_says_what_it_does_at_once(tmp_path):
    out = tmp_path / "big"
    proc = cosim_popen("risk", "thesis-C", "--runs", "1000000", "--seed", "1", "--out", out,
                       "--workers", "1", *sets())
    try:
        first = proc.stdout.readline()
        t_line = time.monotonic()
        assert first.startswith("cosim risk: flying thesis-C, 1000000 runs, seed 1: every "
                                "encounter in 4 arms (unmitigated, tracker, sensor-oracle, "
                                "oracle), 4000000 closed-loop flights, into "), first
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 130, err
    assert time.monotonic() - t_line < 300
    assert err.strip().splitlines()[-1].endswith(f"resume with: cosim risk --resume {out}")


def test_the_arms_runs_are_recorded(tmp_path):
    out, rrd = tmp_path / "rec", tmp_path / "rrd"
    rc, stdout, err = cosim_run("risk", "thesis-C", "--runs", "2", "--seed", "1", "--out", out,
                                "--workers", "1", "--rrd-dir", rrd, "--rrd-runs", "1",
                                *sets(["tracker.initial_guess=\"truth\""]))
    assert rc == 0, err
    for arm in risk_study.ARMS:
        path = rrd / arm / "run-000001.rrd"
        assert path.read_bytes()[:4] == b"RRF2", arm
        assert f"run 1: {path} (chosen (--rrd-runs))" in stdout
    assert not list(rrd.glob("*/run-000000.rrd"))
