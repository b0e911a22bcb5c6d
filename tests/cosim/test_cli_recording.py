"""Recordings from the command line: cosim run --rrd, cosim batch --rrd-dir."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from cosim.cli import main
from cosim.io.recording import recording_id
from cosim.scenario import resolve
from tests.cosim.faults import ROOT, cosim_popen, tmpfs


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
    assert main(["batch", "thesis-A", "--runs", "8", "--seed", "1", "--out", str(tmp_path / "f"),
                 "--workers", "1", "--rrd-dir", str(tmp_path / "rrdf"), "--rrd-failed",
                 "--set", "tracker.p_init=P2", "--set", "tracker.initial_guess=thesis"]) == 0
    facts = pq.read_table(tmp_path / "f" / "run_facts.parquet").to_pydict()
    recorded = {r for r, rec in zip(facts["run"], facts["recording"], strict=True) if rec}
    assert recorded  # the rule has something to find here
    assert recorded == {p for p in range(8)
                        if (tmp_path / "rrdf" / f"run-{p:06d}.rrd").exists()}
    # Every recorded run says why; no other run was recorded.
    why = dict(zip(facts["run"], facts["recorded_because"], strict=True))
    assert {r for r, w in why.items() if w} == recorded
    assert all("NEES" in why[r] and "band" in why[r] or "track" in why[r] for r in recorded)
    # The rule, applied to the run table's own NEES, picks the same runs.
    from cosim.run.batch import failure_reasons

    table = pq.read_table(tmp_path / "f" / "runs.parquet").to_pydict()
    import numpy as np

    runs = np.array(table["run"])
    expect = set()
    for r in range(8):
        m = runs == r
        t = np.array(table["t_s"])[m]
        if failure_reasons(t, facts["track_list"][r], np.array(table["valid"])[m],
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


# ---------------------------------------------------------------- safe recordings


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_run_writes_exactly_the_file_asked_and_touches_nothing_else(tmp_path, capsys):
    folder = tmp_path / "rec"
    assert main(["batch", "thesis-A", "--runs", "2", "--seed", "4", "--out", str(tmp_path / "b"),
                 "--workers", "1", "--rrd-dir", str(folder), "--rrd-runs", "0"]) == 0
    (folder / "notes.txt").write_text("mine")
    before = _snapshot(folder)
    rrd = folder / "mine.rrd"
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(tmp_path / "o"), "--rrd",
                 str(rrd)]) == 0
    after = _snapshot(folder)
    assert set(after) == set(before) | {"mine.rrd"}
    assert all(after[name] == data for name, data in before.items())  # the batch's run 0 too
    assert [s.recording_id for s in RrdReader(rrd).recordings()] == [
        recording_id(resolve("thesis-A"), 1, 0)]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["recording"] == str(rrd) and Path(summary["recording"]).is_file()
    assert f"wrote {rrd} (open it with: rerun {rrd})" in capsys.readouterr().out


def test_parallel_runs_into_one_folder_keep_their_own_recordings(tmp_path):
    folder = tmp_path / "rec"
    folder.mkdir()
    procs = [cosim_popen("run", "thesis-A", "--seed", seed, "--out", tmp_path / f"o{seed}",
                         "--rrd", folder / f"seed{seed}.rrd") for seed in range(4)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert sorted(p.name for p in folder.iterdir()) == [f"seed{s}.rrd" for s in range(4)]
    for seed in range(4):
        ids = [s.recording_id for s in RrdReader(folder / f"seed{seed}.rrd").recordings()]
        assert ids == [recording_id(resolve("thesis-A"), seed, 0)]


def test_run_refuses_a_directory_as_its_recording_before_running(tmp_path, capsys):
    target = tmp_path / "x.rrd"
    target.mkdir()
    assert main(["run", "thesis-A", "--out", str(tmp_path / "o"), "--rrd", str(target)]) == 2
    assert capsys.readouterr().err == (f"cosim run: error: --rrd {target}: is a directory; "
                                       "allowed: a file name ending in .rrd\n")
    assert not (tmp_path / "o").exists()


def test_a_recording_that_cannot_be_written_names_the_users_path_and_loses_nothing(tmp_path,
                                                                                  capsys):
    small = tmp_path / "small"
    with tmpfs(small, size="64k"):  # room for the folder check, not for the recording
        rrd = small / "enc.rrd"
        out = tmp_path / "o"
        assert main(["run", "thesis-A", "--seed", "1", "--out", str(out), "--rrd",
                     str(rrd)]) == 1
        err = capsys.readouterr().err
        assert err == (f"cosim run: cannot write Rerun recording {rrd}: No space left on "
                       "device\n")
        assert list(small.iterdir()) == []  # no temporary left behind
    assert (out / "run.parquet").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == f"error: cannot write Rerun recording {rrd}: No space left " \
                                   "on device"


KILLED_WRITER = textwrap.dedent("""
    import resource, signal, sys
    from cosim.run import batch, engine
    from cosim.io.recording import write_run_recording
    from cosim.scenario import resolve
    sc = resolve("jsbsim-A", ["duration_s=8"])
    enc = engine.simulate(sc, batch.run_seed(1, 0))
    res = engine.track(sc, [enc])
    # Past this size the kernel kills the writer (SIGXFSZ, which Python ignores unless told)
    # in the middle of its write.
    signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
    write_run_recording(sys.argv[1], enc, res, 0, recording_id="killed")
""")


def test_the_next_write_removes_the_temporary_of_a_killed_writer(tmp_path):
    folder = tmp_path / "rec"
    folder.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(folder / "a.rrd")], env=env,
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == -signal.SIGXFSZ, res.stderr
    left = [p for p in folder.iterdir()]
    assert len(left) == 1 and left[0].name.startswith(".a.rrd.") and left[0].name.endswith(
        ".tmp") and left[0].stat().st_size == 200_000
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(tmp_path / "o"), "--rrd",
                 str(folder / "b.rrd")]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["b.rrd"]
