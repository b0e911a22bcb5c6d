"""cosim regress is strict (issue 11): nothing passes for want of a comparison, only --update
writes goldens, and a file it cannot read is one line naming it."""

from __future__ import annotations

import json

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
