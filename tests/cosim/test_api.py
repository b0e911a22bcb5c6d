"""cosim.api gives what the command writes: the same tables and summaries, through the same
checks (its README example runs as a script in tests/test_readme.py)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cosim import api
from cosim.cli import main
from cosim.scenario import ScenarioError

SHORT = ["duration_s=8"]


def same(table, path):
    """The table has the file's columns, types and values (NaN where the file has NaN)."""
    import numpy as np

    other = pq.read_table(path)
    assert table.schema == other.schema
    for name in table.column_names:
        a = table.column(name).to_numpy(zero_copy_only=False)
        b = other.column(name).to_numpy(zero_copy_only=False)
        if a.dtype.kind == "f":
            assert np.array_equal(a, b, equal_nan=True), name
        else:
            assert list(a) == list(b), name
    return True


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["run", "thesis-A", "--seed", "3", "--out", str(out), "--set", SHORT[0]]) == 0
    return out


def test_run_returns_the_files_cosim_run_writes(cli_run):
    one = api.run("thesis-A", seed=3, overrides=SHORT)
    assert same(one.table, cli_run / "run.parquet")
    assert same(one.record, cli_run / "record.parquet")
    assert one.summary == json.loads((cli_run / "summary.json").read_text())


def test_track_of_a_run_record_is_cosim_tracks(cli_run, tmp_path):
    assert main(["track", str(cli_run / "record.parquet"), "--out", str(tmp_path / "t")]) == 0
    cli = tmp_path / "t" / "track.parquet"
    cli_summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    from_file = api.track(cli_run / "record.parquet")
    from_table = api.track(pq.read_table(cli_run / "record.parquet"))
    assert same(from_file.table, cli) and same(from_table.table, cli)
    assert from_file.summary == cli_summary
    assert from_table.summary["record"] == "record"  # a table has no file name
    guessed = api.track(cli_run / "record.parquet", init_range_m=3000.0)
    assert guessed.summary["start"]["kind"] == "bearings" and guessed.summary != cli_summary


def test_batch_returns_cosim_batchs_tables_and_leaves_no_folder(tmp_path):
    assert main(["batch", "thesis-A", "--runs", "3", "--seed", "2", "--out", str(tmp_path / "b"),
                 "--workers", "1", "--set", SHORT[0]]) == 0
    before = set(Path(tempfile.gettempdir()).glob("cosim-*"))
    many = api.batch("thesis-A", runs=3, seed=2, overrides=SHORT, workers=2)
    assert set(Path(tempfile.gettempdir()).glob("cosim-*")) == before and many.folder is None
    assert same(many.runs, tmp_path / "b" / "runs.parquet")
    assert same(many.facts, tmp_path / "b" / "run_facts.parquet")
    assert many.metrics == json.loads((tmp_path / "b" / "metrics.json").read_text())
    kept = api.batch("thesis-A", runs=3, seed=2, overrides=SHORT, workers=1,
                     out=tmp_path / "kept")
    assert kept.folder == tmp_path / "kept"
    assert (kept.folder / "runs.parquet").read_bytes() == \
        (tmp_path / "b" / "runs.parquet").read_bytes()


def test_bad_input_raises_the_commands_error():
    with pytest.raises(ScenarioError, match="did you mean thesis-A"):
        api.run("thesis-a")
    with pytest.raises(ScenarioError, match="tracker.fliter: unknown key; did you mean"):
        api.run("thesis-A", overrides=["tracker.fliter=\"imm\""])
    with pytest.raises(ValueError, match="runs: got 0"):
        api.batch("thesis-A", runs=0)
    with pytest.raises(ValueError, match="seed: got -1"):
        api.run("thesis-A", seed=-1)
    from cosim.run.errors import BatchError

    with pytest.raises(BatchError, match="the target's t6texan2 trims in level flight"):
        api.run("jsbsim-A", overrides=["geometry.target_speed_mps=1000"])
