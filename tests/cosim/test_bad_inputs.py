"""Inputs a new user hit that were silently wrong, ended in a traceback or hung: each is now
one line on stderr naming the key or file, the documented exit status and nothing written (or,
where the input is fine, a clean result without warnings). Real commands throughout: the CLI's
``main`` in this process, or a ``cosim`` process where a regression would hang."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from cosim.cli import main
from tests.cosim.faults import cosim_run
from tests.cosim.test_cli_inputs import refused
from tests.cosim.test_cli_track import hand_written_record

TRACK = ["--init-range-m", "3000", "--init-closing-speed-mps", "150",
         "--set", "tracker.sigma_q_mps2=3e-3"]  # the hand-written record's calm world


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "flight.csv"
    hand_written_record(path)
    return path


def _rewrite(src, dst, change):
    """A copy of the CSV record ``src`` with ``change(header, row)`` applied to each row."""
    import csv

    with open(src, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    with open(dst, "w", newline="") as fh:
        csv.writer(fh).writerows([header] + [change(header, list(r)) for r in rows[1:]])
    return dst


# ---------------------------------------------------------------- silently wrong


@pytest.fixture
def pinned_suite(tmp_path, capsys):
    d = tmp_path / "suite"
    d.mkdir()
    (d / "suite.toml").write_text('[[case]]\nname = "tiny"\nscenario = "thesis-A"\n'
                                  'set = ["duration_s=8"]\nruns = 4\nseed = 3\n')
    assert main(["regress", "--suite", str(d), "--update"]) == 0
    capsys.readouterr()
    return d


@pytest.mark.parametrize("value", ["Infinity", "-Infinity", "NaN"])
def test_a_non_finite_golden_is_refused_not_better(pinned_suite, capsys, value):
    golden = pinned_suite / "golden" / "tiny.json"
    doc = json.loads(golden.read_text())
    doc["metrics"]["rmse_rrel@5s"] = float(value.replace("Infinity", "inf"))
    golden.write_text(json.dumps(doc))  # Python's json writes Infinity / NaN
    assert value in golden.read_text()
    err = refused(capsys, ["regress", "--suite", str(pinned_suite)],
                  f"{golden}: metrics.rmse_rrel@5s: got ", "allowed: a finite number or null")
    assert "better" not in err


def test_knots_are_refused_by_cosim_track(record, tmp_path, capsys):
    knots = 3600.0 / 1852.0

    def in_knots(header, row):
        for c in ("vn_mps", "ve_mps", "vd_mps"):
            row[header.index(c)] = f"{float(row[header.index(c)]) * knots:.4f}"
        return row
    bad = _rewrite(record, tmp_path / "knots.csv", in_knots)
    out = tmp_path / "o"
    refused(capsys, ["track", str(bad), "--out", str(out), *TRACK],
            f"{bad}: t_s: the own-ship moves 0.514 times as far as its velocity",
            "velocity in knots?", out=out)


def test_si_with_navigation_noise_is_tracked(record, tmp_path, capsys):
    rng = np.random.default_rng(4)

    def noisy(header, row):
        for c in ("north_m", "east_m", "down_m"):
            row[header.index(c)] = f"{float(row[header.index(c)]) + rng.normal(0, 3.0):.4f}"
        for c in ("vn_mps", "ve_mps", "vd_mps"):
            row[header.index(c)] = f"{float(row[header.index(c)]) + rng.normal(0, 0.2):.4f}"
        return row
    path = _rewrite(record, tmp_path / "noisy.csv", noisy)
    assert main(["track", str(path), "--out", str(tmp_path / "o"), *TRACK]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("key", ["sensor.sigma_az_mrad", "sensor.sigma_el_mrad"])
def test_cosim_track_refuses_a_zero_bearing_noise(record, tmp_path, capsys, key):
    """Was exit 0, a mean NIS of 5.8e12 and a diverged track."""
    out = tmp_path / "o"
    refused(capsys, ["track", str(record), "--out", str(out), *TRACK, "--set", f"{key}=0"],
            f"{key}: got 0; allowed for tracking: a number in (0, 1000]", out=out)


def test_a_zero_camera_noise_is_tracked_with_the_filters_own(record, tmp_path, capsys):
    """tracker.sigma_bearing_mrad replaces the camera's sigmas in the filter: then it may be 0."""
    assert main(["track", str(record), "--out", str(tmp_path / "o"), *TRACK, "--set",
                 "sensor.sigma_az_mrad=0", "--set", "tracker.sigma_bearing_mrad=0.2"]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["nis_consistent"] and summary["track_end"] is None


BELOW = [
    # the reported case: a CPA 3 km below a UAV at 1500 m
    (["geometry.kind=\"cpa\"", "geometry.vmd_m=-3000"], "geometry.vmd_m: the target would fly "
     "at -1500 m, below the ground, at t = 0 s"),
    # a start 3 km out at -40 deg elevation from 1500 m (-428 m), descending at beta -2 deg
    (["geometry.el0_deg=-40"], "geometry.el0_deg: the target would fly at -516 m, below the "
     "ground, at t = 25 s"),
    # a descending target (beta = -10 deg at 100 m/s, 17.4 m/s down) that reaches the ground
    (["geometry.altitude_m=300", "geometry.beta_deg=-10"], "geometry.beta_deg: the target would "
     "fly at -134 m, below the ground, at t = 25 s"),
]


@pytest.mark.parametrize("truth", ["thesis-A", "jsbsim-A"])
@pytest.mark.parametrize("sets, says", BELOW)
def test_a_target_below_the_ground_is_refused_up_front(tmp_path, capsys, truth, sets, says):
    out = tmp_path / "o"
    flags = [a for s in sets for a in ("--set", s)]
    refused(capsys, ["run", truth, "--out", str(out), *flags], says, out=out)
    refused(capsys, ["batch", truth, "--runs", "2", "--seed", "1", "--out", str(out), *flags],
            says, out=out)
    refused(capsys, ["show", truth, *flags], says)


def test_the_ground_rule_is_the_flown_altitude():
    """The rule's lowest altitude is the one the truth flies: a descending target is lowest at
    the end, where the rule says (kinematic: exactly; JSBSim's altitude hold on a ramp, within
    3 m at the 2 deg the scenarios use)."""
    from cosim.run import batch, engine
    from cosim.scenario import resolve

    sets = ["geometry.altitude_m=300", "duration_s=15"]
    # 300 + 3000 sin(0) - 100 sin(2 deg) 15 = 247.6 m at the end (thesis-A's beta is -2 deg)
    expected = 300.0 - 100.0 * math.sin(math.radians(2.0)) * 15.0
    for name, tol in (("thesis-A", 0.05), ("jsbsim-A", 3.0)):
        enc = engine.simulate(resolve(name, sets), batch.run_seed(1, 0))
        altitude = -enc.target_position[:, 2]
        assert altitude.min() == pytest.approx(expected, abs=tol), name
        assert np.argmin(altitude) >= len(altitude) - 2
        assert -enc.uav_position[:, 2].min() == pytest.approx(300.0, abs=tol)


def test_a_cpa_after_the_run_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    refused(capsys, ["run", "thesis-A", "--out", str(out), "--set", "geometry.kind=\"cpa\"",
                     "--set", "geometry.t_cpa_s=30"],
            "geometry.t_cpa_s: got 30 with duration_s 25; allowed with kind = \"cpa\": a closest "
            "approach within the run", out=out)


@pytest.mark.parametrize("command", ["show", "run", "batch"])
def test_a_wrong_length_sojourn_list_is_refused(tmp_path, capsys, command):
    """cosim show printed it; run and batch failed every run, a sampled batch each run."""
    out = tmp_path / "o"
    argv = {"show": ["show", "thesis-A"], "run": ["run", "thesis-A", "--out", str(out)],
            "batch": ["batch", "thesis-A", "--runs", "3", "--seed", "1", "--out", str(out),
                      "--set", 'sample={"geometry.az0_deg" = {dist="uniform", low=-5, '
                               'high=5}}']}[command]
    refused(capsys, argv + ["--set", "tracker.filter=\"imm\"", "--set",
                            "tracker.imm_sojourn_s=[5, 5]"],
            "tracker.imm_sojourn_s: got 2 values for 7 models (tracker.imm_models); allowed: "
            "one number (the turn models') or one per model", out=out)


def test_a_sojourn_list_of_the_right_length_runs(capsys):
    assert main(["show", "thesis-A", "--set", "tracker.imm_models=[0, 5, -5]", "--set",
                 "tracker.imm_sojourn_s=[40, 5, 5]"]) == 0
    assert "imm_sojourn_s = [\n    40.0,\n    5.0,\n    5.0,\n]" in capsys.readouterr().out


# ---------------------------------------------------------------- tracebacks and poor messages


def test_a_one_row_record_is_summarised(record, tmp_path, capsys):
    """Was a TypeError while printing the summary (no update, so no NIS band)."""
    one = tmp_path / "one.csv"
    one.write_text("\n".join(record.read_text().splitlines()[:2]) + "\n")
    assert main(["track", str(one), "--out", str(tmp_path / "o"), *TRACK]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert f"{one}: 1 rows, 1 bearings; track 0.0-0.0 s" in captured.out
    assert "no update, so no mean NIS" in captured.out
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["mean_nis"] is None and summary["updates"] == 0


@pytest.mark.parametrize("workers", ["-1", "0"])
def test_regress_refuses_a_bad_worker_count(pinned_suite, capsys, monkeypatch, workers):
    """Was a ValueError traceback from the process pool (with more than one chunk)."""
    monkeypatch.setenv("COSIM_CHUNK_RUNS", "2")
    refused(capsys, ["regress", "--suite", str(pinned_suite), "--workers", workers],
            "--workers: allowed: an integer >= 1")


@pytest.mark.parametrize("what", ["scenario", "record", "suite", "base"])
def test_a_fifo_is_refused_before_it_is_opened(tmp_path, what):
    """Reading a FIFO waits for a writer: it hung with no message. A cosim process, so that a
    regression shows as a failure rather than a hung test run."""
    fifo = tmp_path / ("flight.csv" if what == "record" else "suite.toml" if what == "suite"
                       else "s.toml")
    os.mkfifo(fifo)
    out = tmp_path / "o"
    if what == "scenario":
        argv, says = ["run", fifo, "--out", out], f"scenario {fifo}: is a FIFO (named pipe), "
    elif what == "base":
        user = tmp_path / "user.toml"
        user.write_text('base = "s.toml"\n')
        argv, says = ["run", user, "--out", out], f"{user}: base = 's.toml': is a FIFO (named " \
                                                  "pipe), "
    elif what == "record":
        argv, says = ["track", fifo, "--out", out, *TRACK], f"{fifo}: is a FIFO (named pipe), " \
                                                            "not a regular file"
    else:
        argv, says = ["regress", "--suite", tmp_path], f"{fifo}: is a FIFO (named pipe), "
    code, stdout, stderr = cosim_run(*argv)
    assert code == 2 and stdout == "" and stderr.count("\n") == 1, stderr
    assert says in stderr and "Traceback" not in stderr
    assert not out.exists()


def test_a_character_device_is_refused(tmp_path):
    code, _, stderr = cosim_run("show", "/dev/zero")
    assert code == 2 and stderr == ("cosim show: error: scenario /dev/zero: is a character "
                                    "device, not a regular file; allowed: a built-in name or a "
                                    "TOML file\n")


def test_a_utf8_bom_is_skipped(tmp_path, capsys):
    """Some Windows editors start a UTF-8 file with a byte-order mark, which TOML does not
    allow: it was "not valid TOML" with no reason given; it reads as the text it shows."""
    text = 'base = "thesis-A"\nduration_s = 10\n'
    plain, bom = tmp_path / "plain.toml", tmp_path / "bom.toml"
    plain.write_text(text, encoding="utf-8")
    bom.write_text(text, encoding="utf-8-sig")
    assert bom.read_bytes().startswith(b"\xef\xbb\xbf")
    assert main(["show", str(plain)]) == 0
    want = capsys.readouterr().out
    assert main(["show", str(bom)]) == 0
    got = capsys.readouterr()
    assert got.err == "" and got.out == want.replace('name = "plain"', 'name = "bom"')


def test_a_bom_in_a_suite_is_skipped(pinned_suite, capsys):
    suite = pinned_suite / "suite.toml"
    suite.write_bytes(b"\xef\xbb\xbf" + suite.read_bytes())
    assert main(["regress", "--suite", str(pinned_suite)]) == 0
    assert "0 worse than their golden" in capsys.readouterr().out


@pytest.mark.parametrize("key, spec, says", [
    # every run of 20 drew a range and about a third failed, 20 lines and exit 1 (or 0)
    ("geometry.range_m", "{dist='normal', mean=500, sigma=1000}",
     "sample.geometry.range_m.sigma: got 1000 with mean 500: a draw below 0 has probability "
     "0.31 and would fail its run; allowed: mean +- 4 sigma within a number in (0, 1e+06]"),
    ("geometry.target_speed_mps", "{dist='normal', mean=100, sigma=30}",
     "sample.geometry.target_speed_mps.sigma: got 30 with mean 100: a draw below 0 has "
     "probability 0.00043"),
    ("geometry.el0_deg", "{dist='uniform', low=-95, high=5}",
     "sample.geometry.el0_deg.low: got -95; allowed: a number in (-90, 90)"),
])
def test_a_distribution_that_leaves_its_keys_range_is_refused(tmp_path, capsys, key, spec,
                                                              says):
    out = tmp_path / "o"
    refused(capsys, ["batch", "thesis-A", "--runs", "20", "--seed", "1", "--out", str(out),
                     "--set", f'sample={{"{key}" = {spec}}}'], says, out=out)


def _empty_bearings(header, row):
    for c in ("az_rad", "el_rad"):
        row[header.index(c)] = ""
    row[header.index("valid")] = "false"
    return row


def test_a_record_without_any_bearing(record, tmp_path):
    """Its bearing columns are empty in every row (a CSV column of no values at all, which
    pyarrow reads as type null): no track, no warning, exit 0."""
    path = _rewrite(record, tmp_path / "none.csv", _empty_bearings)
    code, stdout, stderr = cosim_run("track", path, "--out", tmp_path / "o", *TRACK)
    assert code == 0 and stderr == "", stderr
    assert f"{path}: 241 rows, no usable bearing: no track" in stdout
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["bearings"] == 0 and summary["mean_nis"] is None


def test_a_run_without_any_bearing(tmp_path):
    """A camera that sees nothing (it looks backwards, the target ahead until the run ends at
    15 s): no 'Mean of empty slice' warnings."""
    code, stdout, stderr = cosim_run("run", "thesis-A", "--out", tmp_path / "o", "--set",
                                     "sensor.mount_yaw_deg=180", "--set", "duration_s=15")
    assert code == 0 and stderr == "", stderr
    assert "0 bearings" in stdout
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["mean_nis"] is None and summary["mean_nees"] is None


# ---------------------------------------------------------------- the fault battery's last ones


def test_an_infinite_bearing_is_no_measurement(record, tmp_path, capsys):
    """docs/record-format.md: a non-finite bearing is no measurement. An inf was refused as
    "not an angle in radians (degrees?)"."""
    def change(header, row):
        if row[header.index("t_s")] in ("1.0", "1"):
            row[header.index("az_rad")] = "inf"
        if row[header.index("t_s")] in ("1.5",):
            row[header.index("el_rad")] = "-inf"
        return row

    bad = _rewrite(record, tmp_path / "inf.csv", change)
    assert main(["track", str(bad), "--out", str(tmp_path / "o")]) == 0
    with_inf = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert main(["track", str(record), "--out", str(tmp_path / "p")]) == 0
    plain = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert with_inf["bearings"] == plain["bearings"] - 2
    capsys.readouterr()

    def nav_inf(header, row):  # navigation must be finite: named as such, not as degrees
        if row[header.index("t_s")] in ("1.0", "1"):
            row[header.index("yaw_rad")] = "inf"
        return row

    refused(capsys, ["track", str(_rewrite(record, tmp_path / "nav.csv", nav_inf)), "--out",
                     str(tmp_path / "q")], "yaw_rad: row ", "is not finite")


def test_a_parquet_or_binary_file_named_csv_is_one_clean_line(record, tmp_path, capsys):
    """A Parquet file named .csv gave an error line carrying a raw NUL byte."""
    assert main(["run", "thesis-A", "--out", str(tmp_path / "r"), "--set", "duration_s=5"]) == 0
    capsys.readouterr()
    named_csv = tmp_path / "record.csv"
    named_csv.write_bytes((tmp_path / "r" / "record.parquet").read_bytes())
    err = refused(capsys, ["track", str(named_csv), "--out", str(tmp_path / "o")],
                  f"{named_csv}: is a Parquet file (it starts with PAR1), not CSV; allowed: "
                  "name it .parquet")
    assert err.isprintable() or err[:-1].isprintable()
    binary = tmp_path / "image.csv"
    binary.write_bytes(b"t_s,az_rad\n\x00\x01\x02\xff")
    err = refused(capsys, ["track", str(binary), "--out", str(tmp_path / "o")],
                  "is binary (it holds NUL bytes), not CSV text")
    assert "\0" not in err


def test_an_error_line_never_carries_control_characters():
    from cosim.cli import _printable

    assert _printable("row 3: \x00\x1b[31mred") == "row 3: \\x00\\x1b[31mred"
    assert _printable("plain, ünïcode ok") == "plain, ünïcode ok"


def test_a_sampled_rate_table_entry_out_of_range_is_refused_up_front(tmp_path, capsys):
    """Was caught per run (exit 1, a line per run, a batch of NaN)."""
    out = tmp_path / "o"
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                     "--set", 'uav.maneuvers=[{kind="rate-table", times_s=[5, 6, 7], '
                              'rates_dps=[3, -3]}]',
                     "--set", 'sample={"uav.maneuvers[0].rates_dps[1]" = {dist="uniform", '
                              'low=-400.0, high=0.0}}'],
            "sample.uav.maneuvers[0].rates_dps[1].low: got -400.0; allowed: a number in "
            "[-180, 180]", out=out)
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                     "--set", 'uav.maneuvers=[{kind="rate-table", times_s=[5, 6, 7], '
                              'rates_dps=[3, -3]}]',
                     "--set", 'sample={"uav.maneuvers[0].times_s[0]" = {dist="normal", '
                              'mean=1.0, sigma=2.0}}'],
            "sample.uav.maneuvers[0].times_s[0].sigma: got 2 with mean 1", out=out)


@pytest.mark.parametrize("args, says", [
    (["run", "jsbsim-A", "--set", "geometry.target_speed_mps=1000"],
     "geometry.target_speed_mps: got 1000 m/s, but the target's t6texan2 trims in level flight "
     "at 49.5-154.5 m/s at 1500 m (geometry.altitude_m); allowed: speeds in that range, or "
     "another target.aircraft"),
    (["run", "daa-head-on", "--set", "geometry.target_speed_mps=40"],
     "geometry.target_speed_mps: got 40 m/s, but the target's t6texan2"),
    (["batch", "daa-risk", "--runs", "4", "--set", 'sample={"geometry.target_speed_mps" = '
      '{dist="uniform", low=35.0, high=75.0}}'],
     "sample.geometry.target_speed_mps: draws 35-75 m/s, but the target's t6texan2 trims in "
     "level flight at 49.5-154.5 m/s"),
    (["risk", "daa-head-on", "--runs", "2", "--set", "geometry.target_speed_mps=1000"],
     "geometry.target_speed_mps: got 1000 m/s"),
    (["run", "jsbsim-A", "--set", "geometry.uav_speed_mps=80"],
     "geometry.uav_speed_mps: got 80 m/s, but the uav's c172x trims in level flight at "
     "22.5-64.5 m/s"),
    (["run", "jsbsim-A", "--set", "geometry.altitude_m=13000"],
     "but the uav's c172x does not trim in level flight at 13000 m (geometry.altitude_m); "
     "allowed: a lower geometry.altitude_m, or another uav.aircraft"),
    (["batch", "jsbsim-A", "--runs", "4", "--set", "geometry.uav_speed_mps=60", "--set",
      'sample={"geometry.altitude_m" = {dist="uniform", low=1500.0, high=8000.0}}'],
     "geometry.uav_speed_mps: got 60 m/s, but the uav's c172x trims in level flight at "
     "42-51.5 m/s at 1500-8000 m"),
])
def test_a_scenario_its_airframes_cannot_fly_is_refused_up_front(tmp_path, capsys, args, says):
    """Each run failed on its own (the T-6 does not trim at 1000 m/s; a risk study's arms were
    left behind with a traceback): now one line naming the key, the airframe and where it
    flies, before any work."""
    out = tmp_path / "o"
    command = [*args, "--out", str(out)] + (["--seed", "1"] if args[0] != "run" else [])
    refused(capsys, command, says, out=out)


def test_the_stored_envelopes_are_where_jsbsim_trims():
    """Each stored edge at 1500 m trims and 1 m/s beyond it does not (the refusal above rests
    on these numbers: scripts/autopilot_check.py --envelope measures them)."""
    import importlib.util
    from pathlib import Path

    from cosim.run.chunks import trim_speeds

    spec = importlib.util.spec_from_file_location(
        "autopilot_check", Path(__file__).resolve().parents[2] / "scripts" / "autopilot_check.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    for model in ("c172x", "t6texan2"):
        lo, hi = trim_speeds(model, 1500.0, 1500.0)
        assert script.trims(model, lo, 1500.0) and script.trims(model, hi, 1500.0), model
        assert not script.trims(model, lo - 1.0, 1500.0), model
        assert not script.trims(model, hi + 1.0, 1500.0), model
    # the script's own search, on a coarse grid, finds the same edges to its step
    found = script.trim_envelope("t6texan2", 1500.0, grid=range(40, 171, 65), step=4.0)
    assert abs(found[0] - 49.5) <= 4.0 and abs(found[1] - 154.5) <= 4.0, found


def test_a_mixture_that_cannot_fit_is_refused_not_hung(tmp_path, capsys, record):
    """256 x 256 x 64 components (4.2 million, each key in range) was accepted and hung: now
    refused as --runs is, by the memory it needs; a cosim process so that a hang fails."""
    big = ["--set", "tracker.mixture_ranges=256", "--set", "tracker.mixture_headings=256",
           "--set", "tracker.mixture_speeds=64"]
    for argv in (["run", "thesis-A", "--out", tmp_path / "r", *big],
                 ["batch", "thesis-A", "--runs", "2", "--out", tmp_path / "b", *big],
                 ["track", record, "--out", tmp_path / "t", *big]):
        code, stdout, stderr = cosim_run(*argv)
        assert code == 2 and stdout == "" and stderr.count("\n") == 1, stderr
        assert "with a mixture of 4194304 components (tracker.mixture_ranges 256 x " \
               "mixture_headings 256 x mixture_speeds 64)" in stderr and " GB" in stderr
    assert not any((tmp_path / n).exists() for n in "rbt")
