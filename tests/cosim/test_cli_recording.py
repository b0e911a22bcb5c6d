"""Recordings from the command line: cosim run --rrd, cosim batch --rrd-dir."""

import pyarrow.parquet as pq
import pytest

from cosim.cli import main


def test_run_writes_a_recording(tmp_path, capsys):
    rrd = tmp_path / "encounter.rrd"
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(tmp_path / "o"), "--rrd",
                 str(rrd)]) == 0
    assert rrd.stat().st_size > 10_000
    assert f"rerun {rrd}" in capsys.readouterr().out
    assert not list(tmp_path.glob("run-*.rrd"))  # renamed into place, nothing left beside it


def test_batch_records_the_chosen_runs_and_the_inconsistent_ones(tmp_path):
    out = tmp_path / "b"
    assert main(["batch", "thesis-A", "--runs", "8", "--seed", "1", "--out", str(out),
                 "--workers", "1", "--set", "tracker.p_init=P1", "--rrd-dir",
                 str(out / "rrd"), "--rrd-runs", "0,5"]) == 0
    assert sorted(p.name for p in (out / "rrd").glob("*.rrd")) == ["run-000000.rrd",
                                                                  "run-000005.rrd"]
    # The thesis's P2 start: inconsistent in some runs.
    assert main(["batch", "thesis-A", "--runs", "8", "--seed", "1", "--out", str(out / "f"),
                 "--workers", "1", "--rrd-dir", str(out / "rrdf"), "--rrd-failed",
                 "--set", "tracker.p_init=P2", "--set", "tracker.initial_guess=thesis"]) == 0
    facts = pq.read_table(out / "f" / "run_facts.parquet").to_pydict()
    recorded = {r for r, rec in zip(facts["run"], facts["recording"], strict=True) if rec}
    assert recorded  # the rule has something to find here
    assert recorded == {p for p in range(8) if (out / "rrdf" / f"run-{p:06d}.rrd").exists()}
    # Every recorded run says why; no other run was recorded.
    why = dict(zip(facts["run"], facts["recorded_because"], strict=True))
    assert {r for r, w in why.items() if w} == recorded
    assert all("NEES" in why[r] and "band" in why[r] or "track" in why[r] for r in recorded)
    # The rule, applied to the run table's own NEES, picks the same runs.
    from cosim.run.batch import failure_reasons

    table = pq.read_table(out / "f" / "runs.parquet").to_pydict()
    import numpy as np

    runs = np.array(table["run"])
    expect = set()
    for r in range(8):
        m = runs == r
        t = np.array(table["t_s"])[m]
        if failure_reasons(t, facts["track_list"][r], np.array(table["in_view"])[m],
                           np.array(table["nees"], float)[m]):
            expect.add(r)
    assert expect == recorded


@pytest.mark.parametrize("args, message", [
    (["--rrd-runs", "0,9"], "--rrd-runs: run 9 is not in the batch"),
    (["--rrd-runs", "x"], "--rrd-runs: got 'x'"),
    ([], "--rrd-dir: allowed with --rrd-runs"),
])
def test_bad_recording_options(tmp_path, capsys, args, message):
    assert main(["batch", "thesis-A", "--runs", "3", "--seed", "1", "--out", str(tmp_path / "o"),
                 "--rrd-dir", str(tmp_path / "r"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_run_refuses_a_missing_folder_before_running(tmp_path, capsys):
    assert main(["run", "thesis-A", "--out", str(tmp_path / "o"), "--rrd",
                 str(tmp_path / "nope" / "x.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err
