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

TRACK = ["--init-range-m", "3000", "--init-closing-speed-mps", "150"]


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
