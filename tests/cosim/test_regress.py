"""cosim regress is strict: nothing passes for want of a comparison, only --update writes
goldens, a metric that got worse fails and one that got better passes, and a file it cannot
read is one line naming it."""

from __future__ import annotations

import json
import re

import pytest

from cosim.cli import main

SUITE = """
[[case]]
name = "tiny"
scenario = "thesis-A"
set = ["duration_s=8"]
runs = 4
seed = 3
"""


@pytest.fixture
def suite(tmp_path):
    d = tmp_path / "suite"
    d.mkdir()
    (d / "suite.toml").write_text(SUITE)
    return d


@pytest.fixture
def pinned(suite, capsys):
    assert main(["regress", "--suite", str(suite), "--update"]) == 0
    capsys.readouterr()
    return suite


def test_a_missing_golden_fails_and_is_not_written(suite, capsys):
    assert main(["regress", "--suite", str(suite)]) == 1
    out = capsys.readouterr().out
    assert f"FAIL no golden {suite / 'golden' / 'tiny.json'}: write it with --update" in out
    assert "0 worse than their golden, 1 without a comparison" in out
    assert not (suite / "golden").exists()


def test_only_update_writes_goldens_and_then_they_pass(pinned, capsys):
    golden = pinned / "golden" / "tiny.json"
    written = golden.read_bytes()
    assert main(["regress", "--suite", str(pinned)]) == 0
    out = capsys.readouterr().out
    assert "1 cases, " in out and "metrics: 0 worse than their golden\n" in out
    assert golden.read_bytes() == written


def test_a_case_that_matches_nothing_fails(pinned, capsys):
    assert main(["regress", "--suite", str(pinned), "--case", "tinyy"]) == 1
    out = capsys.readouterr().out
    assert "tinyy" in out and "FAIL no such case; the suite has: tiny" in out
    assert main(["regress", "--suite", str(pinned), "--case", "tinyy", "--update"]) == 1


def test_a_metric_missing_from_the_golden_fails(pinned, capsys):
    golden = pinned / "golden" / "tiny.json"
    doc = json.loads(golden.read_text())
    del doc["metrics"]["anees_mean"]
    golden.write_text(json.dumps(doc))
    assert main(["regress", "--suite", str(pinned)]) == 1
    out = capsys.readouterr().out
    assert "anees_mean" in out and "FAIL missing from the golden: pin it with --update" in out


def test_a_golden_metric_the_run_no_longer_gives_fails(pinned, capsys):
    golden = pinned / "golden" / "tiny.json"
    doc = json.loads(golden.read_text())
    doc["metrics"]["rmse_rrel@30s"] = 0.01
    golden.write_text(json.dumps(doc))
    assert main(["regress", "--suite", str(pinned)]) == 1
    assert "FAIL the run no longer gives this metric" in capsys.readouterr().out


@pytest.mark.parametrize("text, says", [
    ("{", "not valid JSON"),
    ('{"case": {}, "metrics": {"anees_mean": "six"}}', "not a golden file"),
    ("[]", "not a golden file"),
    (b"\xff\xfe{}", "not UTF-8 text"),
])
def test_a_corrupt_golden_is_one_line_naming_it(pinned, capsys, text, says):
    golden = pinned / "golden" / "tiny.json"
    golden.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["regress", "--suite", str(pinned)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cosim regress: error: {golden}: {says}") and err.count("\n") == 1


@pytest.mark.parametrize("text, says", [
    ("[[case]\nname=", "not valid TOML"),
    (b"name = '\xff'", "not UTF-8 text"),
    ("[tolerance]\nrmse_rel = 0.1\n", "no [[case]] tables"),
    (SUITE.replace("runs = 4", "runs = 0"), "case[0].runs: got 0; allowed: an integer >= 1"),
    (SUITE.replace("seed = 3", "seed = \"3\""), "case[0].seed: got '3'"),
    (SUITE + SUITE, "case[1].name: 'tiny' is used twice"),
    (SUITE + "sede = 1\n", "case[0]: unknown key(s) sede"),
    (SUITE + "[tolerance]\nrmse_rel = -1\n", "[tolerance]: allowed"),
])
def test_a_corrupt_suite_is_one_line_naming_it(suite, capsys, text, says):
    (suite / "suite.toml").write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["regress", "--suite", str(suite)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cosim regress: error: {suite / 'suite.toml'}: ") and says in err
    assert err.count("\n") == 1


def test_a_suite_folder_without_its_file(tmp_path, capsys):
    assert main(["regress", "--suite", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"cosim regress: error: {tmp_path / 'suite.toml'}: no "
                                       "such file\n")


# ---------------------------------------------------------------- the comparison itself

TOL = {"rmse_rel": 0.02, "anees_abs": 0.25, "anis_abs": 0.08}


def verdict(metric, golden, now):
    from cosim.regress import compare

    (check,) = compare("c", {metric: golden}, {metric: now}, TOL)
    return check.ok, check.note


@pytest.mark.parametrize("now, ok, note", [
    (0.1000, True, ""), (0.1019, True, ""),  # within +2 %
    (0.1021, False, ""), (0.1100, False, ""),  # worse
    (0.0990, True, ""), (0.0970, True, "better"),  # better passes (and says so past 2 %)
])
def test_an_rmse_fails_only_when_it_rose_by_more_than_its_tolerance(now, ok, note):
    assert verdict("rmse_rrel@10s", 0.1, now) == (ok, note)


@pytest.mark.parametrize("metric, dof, t_abs", [("anees_mean", 6.0, 0.25),
                                                 ("anis_mean", 2.0, 0.08)])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_anees_and_anis_fail_when_further_from_their_dof_by_more_than_the_tolerance(
        metric, dof, t_abs, side):
    golden = dof + side * 2 * t_abs
    assert verdict(metric, golden, golden + side * 0.9 * t_abs)[0]  # further, within
    assert not verdict(metric, golden, golden + side * 1.1 * t_abs)[0]  # further, beyond
    assert not verdict(metric, golden, dof - side * 4 * t_abs)[0]  # overshot to the other side
    assert verdict(metric, golden, dof) == (True, "better")


@pytest.mark.parametrize("metric", ["failed_runs", "diverged_tracks"])
def test_one_more_failed_run_or_diverged_track_fails(metric):
    assert verdict(metric, 0.0, 0.0)[0] and verdict(metric, 3.0, 2.0)[0]
    assert not verdict(metric, 0.0, 1.0)[0] and not verdict(metric, 3.0, 4.0)[0]


@pytest.mark.parametrize("golden, now, ok", [(None, None, True), (None, 0.1, False),
                                             (0.1, None, False)])
def test_a_null_on_one_side_only_fails(golden, now, ok):
    for metric in ("rmse_rrel@10s", "anees_mean", "failed_runs"):
        if metric == "failed_runs" and golden is None and now is None:
            continue  # a count is always a number
        assert verdict(metric, golden, now)[0] == ok, metric


def test_a_golden_made_better_than_now_fails_the_command(pinned, capsys):
    """End to end: a golden RMSE 10 % below today's (today is worse) fails `cosim regress`
    with its row; the same golden 10 % above passes, as better."""
    golden = pinned / "golden" / "tiny.json"
    doc = json.loads(golden.read_text())
    now = dict(doc["metrics"])
    doc["metrics"]["rmse_rrel@5s"] = now["rmse_rrel@5s"] / 1.1
    golden.write_text(json.dumps(doc))
    assert main(["regress", "--suite", str(pinned)]) == 1
    out = capsys.readouterr().out
    assert re.search(r"^tiny +rmse_rrel@5s .* FAIL", out, re.M), out
    assert "1 worse than their golden" in out
    doc["metrics"] = dict(now, **{"rmse_rrel@5s": now["rmse_rrel@5s"] * 1.1})
    golden.write_text(json.dumps(doc))
    assert main(["regress", "--suite", str(pinned)]) == 0
    assert "0 worse than their golden, 1 better (pin them with --update)" in \
        capsys.readouterr().out


@pytest.mark.parametrize("metric, value, says", [
    ("rmse_rrel@5s", 1e9, "metrics.rmse_rrel@5s: got 1e+09, "),
    ("anees_mean", 1e9, "metrics.anees_mean: got 1e+09, "),
    ("rmse_ttg@10s", -0.5, "metrics.rmse_ttg@10s: got -0.5; allowed: a number >= 0"),
    ("failed_runs", 7, "metrics.failed_runs: got 7; allowed: a count of the case's runs"),
    ("failed_runs", 0.5, "metrics.failed_runs: got 0.5"),
])
def test_an_implausible_golden_is_an_error_not_better(pinned, capsys, metric, value, says):
    """A golden no run of the case could give (an RMSE of 1e9 would let anything pass as
    better) is one line naming the file, exit 2."""
    golden = pinned / "golden" / "tiny.json"
    doc = json.loads(golden.read_text())
    doc["metrics"][metric] = value
    golden.write_text(json.dumps(doc))
    assert main(["regress", "--suite", str(pinned)]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith(f"cosim regress: error: {golden}: {says}"), captured.err
    assert captured.err.count("\n") == 1 and "better" not in captured.out
