"""The cosim command, run as a user runs it (real processes for the batch)."""

import json
import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main


def cosim(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True,
                          text=True, timeout=600,
                          env=None if env is None else {**os.environ, **env})


def test_help_says_what_and_gives_examples():
    top = cosim("--help")
    assert top.returncode == 0 and "examples:" in top.stdout and "cosim batch" in top.stdout
    for sub in ("show", "run", "batch"):
        out = cosim(sub, "--help")
        assert out.returncode == 0 and "example" in out.stdout and f"cosim {sub}" in out.stdout


def test_show_prints_the_resolved_scenario(capsys):
    assert main(["show", "thesis-B", "--set", "tracker.filter=imm"]) == 0
    text = capsys.readouterr().out
    assert 'name = "thesis-B"' in text and 'filter = "imm"' in text and "az0_deg = -30.0" in text


def test_run_writes_its_table_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "thesis-A", "--seed", "3", "--out", str(out)]) == 0
    table = pq.read_table(out / "run.parquet")
    assert table.num_rows == 251  # 25 s at 10 Hz, both ends
    for col in ("t_s", "z1_true", "az_rad", "valid", "z1_est", "sigma_z6", "mu1", "nees"):
        assert col in table.column_names
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["leaves_view_s"] == pytest.approx(18.5, abs=0.15)
    # cosim run --seed S is run 0 of a batch with seed S.
    assert main(["batch", "thesis-A", "--runs", "1", "--seed", "3", "--out",
                 str(tmp_path / "b"), "--workers", "1"]) == 0
    runs = pq.read_table(tmp_path / "b" / "runs.parquet")
    np.testing.assert_array_equal(runs.column("z1_est").to_numpy(),
                                  table.column("z1_est").to_numpy())


def test_batch_bytes_do_not_depend_on_the_number_of_workers(tmp_path):
    runs = "11"  # three chunks of at most 4 runs: two worker processes share them
    for w in (1, 2):
        res = cosim("batch", "thesis-A", "--runs", runs, "--seed", "7", "--out",
                    str(tmp_path / f"w{w}"), "--workers", str(w), "--set", "tracker.filter=imm",
                    "--set", "tracker.random_initial_errors=true",
                    env={"COSIM_CHUNK_RUNS": "4"})
        assert res.returncode == 0, res.stderr
    a = (tmp_path / "w1" / "runs.parquet").read_bytes()
    b = (tmp_path / "w2" / "runs.parquet").read_bytes()
    assert a == b
    m1 = json.loads((tmp_path / "w1" / "metrics.json").read_text())
    m2 = json.loads((tmp_path / "w2" / "metrics.json").read_text())
    assert m1 == m2


def test_metrics_contract(tmp_path):
    assert main(["batch", "thesis-A", "--runs", "12", "--seed", "1", "--out", str(tmp_path),
                 "--workers", "1", "--set", "tracker.filter=imm"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    k = len(m["time_s"])
    assert k == 251 and m["time_s"][10] == 1.0 and m["time_s"][-1] == 25.0
    assert len(m["n_tracks"]) == k and m["n_tracks"][0] == 12
    assert set(m["rmse"]) == {"rrel", "ttg", "z1", "z2", "z3", "z4", "z5", "z6"}
    assert set(m["sigma"]) == {"z1", "z2", "z3", "z4", "z5", "z6"}
    assert all(len(v) == k for v in list(m["rmse"].values()) + list(m["sigma"].values()))
    assert len(m["anees"]) == k and len(m["anis"]) == k
    assert len(m["nees_band_95"][5]) == 2 and m["nees_band_95"][5][0] < 6 < m["nees_band_95"][5][1]
    assert m["runs"] == 12 and m["failed"] == [] and m["seed"] == 1 and "rrel" in m["units"]
    # Past the end of every track (leaves the view at 18.5 s, ends 2 s later): null.
    assert m["n_tracks"][-1] == 0 and m["rmse"]["rrel"][-1] is None
    assert list(m["model_probabilities"]) == ["cv", "ct+5", "ct-5", "ct+10", "ct-10", "ct+15",
                                              "ct-15"]
    for name in ("scenario.toml", "versions.json", "runs.parquet", "run_facts.parquet"):
        assert (tmp_path / name).exists()


def test_a_failing_run_is_reported_and_the_rest_survive(tmp_path):
    """With the thesis's start and a range-error sigma of 3 km some runs draw a negative
    initial range: those fail with their reason, the others complete."""
    assert main(["batch", "thesis-A", "--runs", "12", "--seed", "2", "--out", str(tmp_path),
                 "--workers", "1", "--set", "tracker.initial_guess=thesis",
                 "--set", "tracker.range_error_m=3000"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    failed = {f["run"] for f in m["failed"]}
    assert 0 < len(failed) < 12 and m["runs_ok"] == 12 - len(failed)
    assert all("initial range guess" in f["reason"] for f in m["failed"])
    runs = set(pq.read_table(tmp_path / "runs.parquet").column("run").to_pylist())
    assert runs == set(range(12)) - failed


@pytest.mark.parametrize("args, key", [
    (["--set", "geometry.range_m=-5"], "geometry.range_m"),
    (["--set", "sensor.fov_az_deg=181"], "sensor.fov_az_deg"),
    (["--set", "sensor.rate_hz=0"], "sensor.rate_hz"),
    (["--set", "uav.maneuvers=[{kind=\"s-turn\", start_s=5, duration_s=4, rate_dps=4}]"],
     "uav.maneuvers[0].direction"),
    (["--set", "tracker.nonsense=1"], "tracker.nonsense"),
    (["--set", "tracker.omega_max_dps=\"fast\""], "tracker.omega_max_dps"),
    (["--runs", "0"], "--runs"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, args, key):
    out = tmp_path / "never"
    full = ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out)]
    if args[0] == "--runs":
        full[3] = args[1]
    else:
        full += args
    assert main(full) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and "allowed" in err
    assert not out.exists()


@pytest.mark.parametrize("setting, key", [
    ("environment.wind_speed_mps=51", "environment.wind_speed_mps"),
    ("environment.wind_from_deg=360", "environment.wind_from_deg"),
    ("environment.turbulence=\"strong\"", "environment.turbulence"),
    ("environment.turbulence=\"light\"", "environment.turbulence"),  # kinematic truth
    ("sensor.detection_range_m=-1", "sensor.detection_range_m"),
    ("sensor.detection_probability=0", "sensor.detection_probability"),
    ("sensor.detection_probability=1.5", "sensor.detection_probability"),
    ("sensor.timestamp_bias_s=2", "sensor.timestamp_bias_s"),
    ("sensor.timestamp_jitter_s=-0.1", "sensor.timestamp_jitter_s"),
    ("sensor.misalignment_sigma_mrad=-1", "sensor.misalignment_sigma_mrad"),
    ("uav.nav_position_sigma_m=-1", "uav.nav_position_sigma_m"),
    ("uav.nav_velocity_sigma_mps=101", "uav.nav_velocity_sigma_mps"),
    ("uav.nav_position_bias_sigma_m=-2", "uav.nav_position_bias_sigma_m"),
    ("geometry.kind=\"end\"", "geometry.kind"),
    ("geometry.t_cpa_s=0", "geometry.t_cpa_s"),
    ("geometry.hmd_m=2e5", "geometry.hmd_m"),
    ("geometry.vmd_m=\"up\"", "geometry.vmd_m"),
    ("geometry.relative_heading_deg=400", "geometry.relative_heading_deg"),
    ("tracker.sigma_bearing_mrad=-1", "tracker.sigma_bearing_mrad"),
])
def test_new_keys_out_of_range_one_line_exit_2_nothing_written(tmp_path, capsys, setting, key):
    out = tmp_path / "never"
    assert main(["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                 "--set", setting]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and "allowed" in err
    assert not out.exists()


def test_a_cpa_geometry_without_relative_motion_is_bad_input(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["run", "thesis-A", "--out", str(out), "--set", "geometry.kind=\"cpa\"",
                 "--set", "geometry.relative_heading_deg=0",
                 "--set", "geometry.target_speed_mps=50"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "geometry.relative_heading_deg" in err
    assert not out.exists()


def test_list_names_every_builtin_with_its_description():
    from cosim.scenario import builtin_descriptions, builtin_names

    out = cosim("list")
    assert out.returncode == 0
    lines = out.stdout.splitlines()
    for name, truth, description in builtin_descriptions():
        assert any(line.startswith(name) and truth in line and description in line
                   for line in lines), name
    assert len(builtin_names()) == 15  # thesis-A..D, jsbsim-A..D, 7 daa-*


def test_version():
    from importlib import metadata

    out = cosim("--version")
    assert out.returncode == 0 and metadata.version("uav-cosim") in out.stdout


def test_a_file_can_build_on_a_builtin(tmp_path, capsys):
    mine = tmp_path / "mine.toml"
    mine.write_text('base = "jsbsim-A"\n[geometry]\nrange_m = 4000\n')
    assert main(["show", str(mine)]) == 0
    text = capsys.readouterr().out
    import tomllib

    sc = tomllib.loads(text)
    assert sc["truth"] == "jsbsim" and sc["geometry"]["range_m"] == 4000.0
    assert sc["name"] == "mine" and sc["description"].startswith("based on jsbsim-A: ")
    assert "base" not in sc
    # Everything else is jsbsim-A's.
    from cosim.scenario import resolve

    want = resolve("jsbsim-A", ["geometry.range_m=4000"])
    assert {k: v for k, v in sc.items() if k not in ("name", "description")} == {
        k: v for k, v in want.items() if k not in ("name", "description")}
    # A chain: a file on a file (relative to it), its own keys last.
    (tmp_path / "sub").mkdir()
    top = tmp_path / "sub" / "top.toml"
    top.write_text('base = "../mine.toml"\nduration_s = 10\n')
    assert main(["show", str(top)]) == 0
    sc = tomllib.loads(capsys.readouterr().out)
    assert sc["truth"] == "jsbsim" and sc["geometry"]["range_m"] == 4000.0
    assert sc["duration_s"] == 10.0


@pytest.mark.parametrize("files, message", [
    ({"a.toml": 'base = "a.toml"\n'}, "is its own base"),
    ({"a.toml": 'base = "b.toml"\n', "b.toml": 'base = "a.toml"\n'}, "is its own base"),
    ({"a.toml": 'base = "nowhere"\n'}, "a.toml: base = 'nowhere': neither a built-in"),
    ({"a.toml": "base = 3\n"}, "base: got 3"),
    ({"a.toml": 'base = "thesis-A"\n[tracker]\nfilter = "ukf"\n'}, "tracker.filter"),
])
def test_bad_bases(tmp_path, capsys, files, message):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    assert main(["show", str(tmp_path / "a.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_batch_help_marks_its_required_options():
    out = cosim("batch", "--help").stdout
    assert "cosim batch NAME|FILE --runs N --out DIR [--seed S]" in out
    assert "required (except with --resume DIR)" in out
    err = cosim("batch", "thesis-A", "--seed", "2", "--out", "x").stderr.strip()
    assert err == ("cosim batch: error: --runs: required (except with --resume DIR); allowed: "
                   "see cosim batch --help")
    assert "required: --out" in cosim("track", "f.csv").stderr


def test_run_lists_take_ranges():
    from cosim.cli import UsageError, parse_run_list

    assert parse_run_list("0-9,15", 20) == set(range(10)) | {15}
    assert parse_run_list(" 3 , 3-4,", 5) == {3, 4}
    for text, msg in (("5-2", "low <= high"), ("0-20", "run 20 is not in the batch"),
                      ("a-b", "got 'a-b'")):
        with pytest.raises(UsageError, match=msg):
            parse_run_list(text, 20)


def test_a_closed_pipe_ends_quietly(tmp_path):
    """cosim batch ... | head -1: no traceback, the batch's files are all written. (The reader
    here, `true`, has gone before the batch prints its first line: every write meets a closed
    pipe.)"""
    out = tmp_path / "b"
    cmd = (f"{sys.executable} -m cosim.cli batch thesis-A --runs 3 --seed 1 --out {out} "
           "--workers 1 | true; exit ${PIPESTATUS[0]}")
    res = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr and "BrokenPipe" not in res.stderr, res.stderr
    assert (out / "metrics.json").exists() and (out / "versions.json").exists()
    res = subprocess.run(["bash", "-c", f"{sys.executable} -m cosim.cli show thesis-A | head -1"],
                         capture_output=True, text=True, timeout=600)
    assert res.stdout == 'name = "thesis-A"\n' and res.stderr == ""
