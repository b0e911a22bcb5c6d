"""Batches under faults, with real processes, signals and files: one batch per
folder, dead workers, Ctrl-C and SIGTERM, SIGKILL, resume checks, full disks; and the numbers
the merge must keep (metrics from every chunk, chunk order, resume redoing nothing)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch
from cosim.scenario import resolve
from tests.cosim.faults import (
    alive,
    cosim_popen,
    cosim_run,
    fill,
    ignores,
    kill_quietly,
    parts_done,
    tmpfs,
    wait_for,
    wait_gone,
    workers_of,
)
from tests.cosim.test_cli_track import hand_written_record
from tracker import metrics

CHUNK = 3
ENV = {"COSIM_CHUNK_RUNS": str(CHUNK)}
RUNS = 30  # 10 chunks
ARGS = ["thesis-A", "--runs", str(RUNS), "--seed", "5", "--set", "tracker.filter=imm"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The batch run whole, on one worker, with nothing going wrong."""
    out = tmp_path_factory.mktemp("reference") / "whole"
    old = os.environ.get("COSIM_CHUNK_RUNS")
    os.environ["COSIM_CHUNK_RUNS"] = str(CHUNK)
    try:
        assert main(["batch", *ARGS, "--out", str(out), "--workers", "1"]) == 0
    finally:
        if old is None:
            del os.environ["COSIM_CHUNK_RUNS"]
        else:
            os.environ["COSIM_CHUNK_RUNS"] = old
    return out


def same_batch(out, reference):
    assert (out / "runs.parquet").read_bytes() == (reference / "runs.parquet").read_bytes()
    assert json.loads((out / "metrics.json").read_text()) == json.loads(
        (reference / "metrics.json").read_text())
    assert (out / "run_facts.parquet").read_bytes() == (reference / "run_facts.parquet"
                                                         ).read_bytes()
    assert not (out / "parts").exists()


@pytest.fixture
def chunked(monkeypatch):
    monkeypatch.setenv("COSIM_CHUNK_RUNS", str(CHUNK))


# ---------------------------------------------------------------- 1: one batch per folder


def test_a_second_batch_on_a_running_folder_is_refused_at_once_naming_the_holder(tmp_path):
    out = tmp_path / "X"
    first = cosim_popen("batch", "thesis-A", "--runs", "4000", "--seed", "7", "--out", out,
                        "--workers", "1", env=ENV)
    try:
        wait_for(lambda: parts_done(out) >= 1, "the first part", first)
        rc, stdout, err = cosim_run("batch", "thesis-B", "--runs", "600", "--seed", "7",
                                    "--out", out, "--workers", "1", env=ENV)
        assert first.poll() is None, "the first batch must still be running for this test"
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert f"another cosim batch is running in this folder (pid {first.pid} " in err
        assert "cosim batch thesis-A --runs 4000 --seed 7" in err and "started 20" in err
        assert json.loads((out / "batch.json").read_text())["scenario"]["name"] == "thesis-A"
        # Nor may a cosim run or a cosim track write into it.
        record = tmp_path / "flight.csv"
        hand_written_record(record)
        for argv in (["run", "thesis-A", "--out", out],
                     ["track", record, "--out", out, "--init-range-m", "3500",
                      "--init-closing-speed-mps", "140"]):
            rc, _, err = cosim_run(*argv)
            assert rc == 2 and len(err.strip().splitlines()) == 1, err
            assert f"another cosim batch is running in this folder (pid {first.pid} " in err
        assert first.poll() is None
        assert not {"run.parquet", "track.parquet", "summary.json"} & set(os.listdir(out))
    finally:
        kill_quietly(first)
    # Its parts are untouched: the first batch resumes to its own numbers.
    assert batch.finished_parts(out)


def test_a_fresh_batch_refuses_a_folder_that_holds_another_batch(tmp_path, capsys, chunked):
    out = tmp_path / "X"
    assert main(["batch", "thesis-A", "--runs", "45", "--seed", "7", "--out", str(out),
                 "--workers", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(["batch", "thesis-B", "--runs", "30", "--seed", "7", "--out", str(out),
                 "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "--out " + str(out) + ": holds a cosim batch already (thesis-A, 45 runs, seed 7, " \
        "complete)" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    (out / "notes.txt").write_text("mine")  # not a batch file: kept by --overwrite
    assert main(["batch", "thesis-B", "--runs", "30", "--seed", "7", "--out", str(out),
                 "--workers", "1", "--overwrite"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "thesis-B" and m["runs"] == m["runs_ok"] == 30
    assert sorted(set(pq.read_table(out / "runs.parquet").column("run").to_pylist())) == list(
        range(30))
    assert (out / "notes.txt").read_text() == "mine"


# ---------------------------------------------------------------- 2: dead workers


def test_a_killed_worker_costs_its_chunk_a_retry_not_the_batch(tmp_path, reference):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *ARGS, "--out", out, "--workers", "2", env=ENV)
    try:
        wait_for(lambda: parts_done(out) >= 2 and workers_of(proc.pid), "two parts", proc)
        victim = workers_of(proc.pid)[0]
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 0, err
    assert f"a worker process died (pid {victim} was killed by SIGKILL)" in err
    assert "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs_ok"] == RUNS and m["failed"] == []
    same_batch(out, reference)


def test_workers_that_keep_dying_end_the_batch_non_zero_with_the_resume_command(tmp_path,
                                                                              reference):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *ARGS, "--out", out, "--workers", "2", env=ENV)
    killed = set()

    def keep_killing():  # every worker the batch starts dies, for as long as it runs
        while proc.poll() is None:
            for pid in workers_of(proc.pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                    killed.add(pid)
                except ProcessLookupError:
                    pass
            time.sleep(0.005)

    killer = threading.Thread(target=keep_killing)
    killer.start()
    try:
        _, err = proc.communicate(timeout=300)
    finally:
        killer.join()
        kill_quietly(proc)
    assert proc.returncode == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("cosim batch: error: ") and "runs did not run" in last
    assert f"finish it with: cosim batch --resume {out}" in last and "Traceback" not in err
    assert len(killed) >= 2 and not (out / "metrics.json").exists()
    # Nothing was lost that had finished; the batch finishes when its workers are left alone.
    rc, _, err = cosim_run("batch", "--resume", out, "--workers", "2")
    assert rc == 0, err
    same_batch(out, reference)


# ---------------------------------------------------------------- 2b: hung workers

# Cheap chunks (2 short runs): a hung worker's deadline (at least the floor, 10 times its
# chunk's expected cost) is a few seconds, so it is found soon.
HUNG_FLOOR_S = 3
SMALL_ENV = {"COSIM_CHUNK_RUNS": "2"}
HUNG_ENV = dict(SMALL_ENV, COSIM_HUNG_FLOOR_S=str(HUNG_FLOOR_S))
SMALL = ["thesis-A", "--runs", "40", "--seed", "5", "--set", "duration_s=5"]


@pytest.fixture(scope="module")
def small_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("small") / "whole"
    rc, _, err = cosim_run("batch", *SMALL, "--out", out, "--workers", "1", env=SMALL_ENV)
    assert rc == 0, err
    return out


def test_a_stopped_worker_is_killed_and_its_chunk_run_again(tmp_path, small_reference):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *SMALL, "--out", out, "--workers", "2", env=HUNG_ENV)
    try:
        wait_for(lambda: parts_done(out) >= 2 and len(workers_of(proc.pid)) == 2, "two parts",
                 proc)
        victim = workers_of(proc.pid)[0]
        os.kill(victim, signal.SIGSTOP)  # hung for good: it never beats again
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 0, err
    assert f"cosim: a worker process hung (pid {victim} sent no heartbeat for " in err
    assert "and was killed); the pool is restarted and the " in err and "Traceback" not in err
    assert not alive(victim)
    same_batch(out, small_reference)


def test_ctrl_c_stops_a_batch_whose_worker_is_stopped(tmp_path, small_reference):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *SMALL, "--out", out, "--workers", "2", env=SMALL_ENV)
    try:
        wait_for(lambda: parts_done(out) >= 2 and len(workers_of(proc.pid)) == 2, "two parts",
                 proc)
        pool = workers_of(proc.pid)
        os.kill(pool[0], signal.SIGSTOP)  # the default floor: not yet taken for hung
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cosim batch: interrupted by SIGINT: kept "), err
    wait_gone(pool, "the workers, the stopped one too, to end")
    rc, _, err = cosim_run("batch", "--resume", out, "--workers", "2")
    assert rc == 0, err
    same_batch(out, small_reference)


def test_a_batch_stopped_and_continued_whole_has_no_hung_worker(tmp_path, small_reference):
    """Ctrl-Z and fg stop every process of the batch, the parent too: no worker was silent
    while the parent looked, so none is killed however long the stop."""
    out = tmp_path / "X"
    proc = cosim_popen("batch", *SMALL, "--out", out, "--workers", "2", env=HUNG_ENV)
    try:
        wait_for(lambda: parts_done(out) >= 2 and len(workers_of(proc.pid)) == 2, "two parts",
                 proc)
        pool = workers_of(proc.pid)
        os.killpg(proc.pid, signal.SIGSTOP)
        # Longer than any chunk's deadline: the floor, or 10 times the slowest chunk so far.
        seconds = [json.loads(p.read_text())["worker"]["seconds"]
                   for p in (out / "parts").glob("chunk-*.json")]
        time.sleep(2 * max(HUNG_FLOOR_S, 10 * max(seconds)) + 1)
        os.killpg(proc.pid, signal.SIGCONT)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 0, err
    assert "hung" not in err and "died" not in err, err
    chunks = json.loads((out / "chunks.json").read_text())["chunks"]
    assert {c["pid"] for c in chunks} == set(pool)  # the same two workers did every chunk
    same_batch(out, small_reference)


# ---------------------------------------------------------------- 3: signals


@pytest.mark.parametrize("sig, target, workers", [
    (signal.SIGINT, "group", 2),  # Ctrl-C in a terminal: the whole process group
    (signal.SIGTERM, "main", 2),  # a scheduler or `kill`
    (signal.SIGINT, "group", 1),
])
def test_ctrl_c_and_sigterm_stop_every_process_and_leave_it_resumable(tmp_path, reference, sig,
                                                                      target, workers):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *ARGS, "--out", out, "--workers", workers, env=ENV)
    try:
        wait_for(lambda: parts_done(out) >= 1 and (workers == 1 or len(workers_of(proc.pid))
                                                   == workers), "a part", proc)
        pool = workers_of(proc.pid)
        # Ctrl-C is the parent's to handle: the workers ignore it (no traceback from each)
        assert all(ignores(pid, signal.SIGINT) for pid in pool)
        assert not ignores(proc.pid, signal.SIGINT)
        if target == "group":
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 128 + sig, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # one line, no traceback from the batch or its workers
    kept = parts_done(out)
    assert lines[0].startswith(f"cosim batch: interrupted by {signal.Signals(sig).name}: kept "
                               f"{kept} of 10 chunks ({kept * CHUNK} of {RUNS} runs) in {out}")
    assert lines[0].endswith(f"resume with: cosim batch --resume {out}")
    assert 1 <= kept < 10
    wait_gone(pool, "the workers to end")
    rc, _, err = cosim_run("batch", "--resume", out, "--workers", "2")
    assert rc == 0, err
    same_batch(out, reference)


def test_sigkill_of_the_batch_takes_its_workers_with_it(tmp_path, reference):
    out = tmp_path / "X"
    proc = cosim_popen("batch", *ARGS, "--out", out, "--workers", "2", env=ENV)
    try:
        wait_for(lambda: parts_done(out) >= 1 and len(workers_of(proc.pid)) == 2, "a part",
                 proc)
        pool = workers_of(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=300)
        wait_gone(pool, "the workers to die with their parent")
        kept = parts_done(out)
        time.sleep(1.0)  # a worker that lived on would write more parts
        assert parts_done(out) == kept < 10
    finally:
        kill_quietly(proc)
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0
    same_batch(out, reference)


# ---------------------------------------------------------------- 7: resume checks


def killed_batch(tmp_path, chunks=3):
    """A batch folder with its first ``chunks`` parts, as a SIGKILL leaves it."""
    out = tmp_path / "X"
    proc = cosim_popen("batch", *ARGS, "--out", out, "--workers", "1", env=ENV)
    try:
        wait_for(lambda: parts_done(out) >= chunks, f"{chunks} parts", proc)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=300)
    finally:
        kill_quietly(proc)
    for extra in sorted((out / "parts").glob("chunk-*.json"))[chunks:]:
        for p in (out / "parts").glob(extra.stem + ".*"):
            p.unlink()
    return out, proc.pid


def test_resume_refuses_a_batch_json_that_does_not_match_its_parts(tmp_path, capsys):
    out, _ = killed_batch(tmp_path, 2)
    meta = json.loads((out / "batch.json").read_text())
    meta["scenario"]["tracker"]["filter"] = "msc-ekf"  # an edited batch.json: another batch
    (out / "batch.json").write_text(json.dumps(meta))
    assert main(["batch", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "batch.json does not match its parts (chunk-000000.json was written by another " \
           "batch)" in err and len(err.strip().splitlines()) == 1
    assert not (out / "runs.parquet").exists() and parts_done(out) == 2
    # An edit the schema refuses is named too.
    meta["scenario"]["sensor"]["rate_hz"] = -1
    (out / "batch.json").write_text(json.dumps(meta))
    assert main(["batch", "--resume", str(out)]) == 2
    assert "its scenario is not valid: sensor.rate_hz: got -1.0" in capsys.readouterr().err
    (out / "batch.json").write_text("{")
    assert main(["batch", "--resume", str(out)]) == 2
    assert f"{out / 'batch.json'}: unreadable" in capsys.readouterr().err


def _edit_part(path, edit):
    part = json.loads(path.read_text())
    edit(part)
    path.write_text(json.dumps(part, indent=1))


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


@pytest.mark.parametrize("damage", [
    lambda parts: _truncate(parts / "chunk-000001.parquet"),
    lambda parts: (parts / "chunk-000001.npz").unlink(),
    lambda parts: (parts / "chunk-000001.json").write_text('{"index": 1'),
    lambda parts: (parts / "chunk-000001.json").unlink(),
    lambda parts: (parts / "chunk-000001.parquet").write_bytes(
        (parts / "chunk-000002.parquet").read_bytes()),
], ids=["truncated-table", "missing-sums", "corrupt-json", "missing-part", "swapped-table"])
def test_resume_redoes_a_missing_or_corrupt_part(tmp_path, reference, damage, monkeypatch):
    out, _ = killed_batch(tmp_path, 3)
    damage(out / "parts")
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0
    same_batch(out, reference)


def test_a_part_whose_facts_were_edited_is_damaged_and_redone(tmp_path, reference):
    """The digest covers the part's .json too: an edited fact, an edited track list or a
    part without its digest is redone on resume, and the merge has the true facts."""
    out, killed_pid = killed_batch(tmp_path, 4)
    parts = out / "parts"
    _edit_part(parts / "chunk-000000.json", lambda p: p["facts"][2].update(miss_distance_m=1.0))
    _edit_part(parts / "chunk-000001.json", lambda p: p["facts"][0]["track_list"].pop())
    _edit_part(parts / "chunk-000002.json", lambda p: p.pop("sha256"))
    assert batch.finished_parts(out) == {3}
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0
    same_batch(out, reference)
    ran = {c["index"]: c["pid"] for c in json.loads((out / "chunks.json").read_text())["chunks"]}
    assert [i for i in range(10) if ran[i] == killed_pid] == [3]


def test_the_merge_removes_the_parts_and_nothing_else(tmp_path, reference):
    """A folder in parts/ that is not a part (another job's, written before folders were
    claimed) outlives the merge; a part's temporary whose writer is gone does not."""
    out, _ = killed_batch(tmp_path, 2)
    inner = out / "parts" / "inner"
    inner.mkdir()
    (inner / "run.parquet").write_text("kept")
    (out / "parts" / ".chunk-000001.parquet.0a1b2c-1-0a1b2c3d.tmp").write_text("a dead writer's")
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0
    assert [p.name for p in (out / "parts").iterdir()] == ["inner"]
    assert (inner / "run.parquet").read_text() == "kept"
    ran = (out / "chunks.json").read_bytes()
    assert main(["batch", "--resume", str(out)]) == 0  # complete: nothing to redo
    assert (out / "chunks.json").read_bytes() == ran
    shutil.move(out / "parts", tmp_path / "moved")
    same_batch(out, reference)


def test_resume_runs_only_the_unfinished_chunks(tmp_path, reference):
    out, killed_pid = killed_batch(tmp_path, 3)
    kept = sorted(json.loads(p.read_text())["index"] for p in (out / "parts").glob("*.json"))
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0
    same_batch(out, reference)
    ran = {c["index"]: c["pid"] for c in json.loads((out / "chunks.json").read_text())["chunks"]}
    assert [i for i, pid in ran.items() if pid == killed_pid] == kept == [0, 1, 2]
    assert {ran[i] for i in range(3, 10)} == {os.getpid()}


def test_resume_records_runs_of_finished_chunks(tmp_path, capsys):
    out, _ = killed_batch(tmp_path, 2)
    rrd = tmp_path / "rrd"
    assert main(["batch", "--resume", str(out), "--workers", "1", "--rrd-dir", str(rrd),
                 "--rrd-runs", "3,25"]) == 0
    assert sorted(p.name for p in rrd.iterdir()) == ["run-000003.rrd", "run-000025.rrd"]
    facts = pq.read_table(out / "run_facts.parquet").to_pydict()
    named = {r: rec for r, rec in zip(facts["run"], facts["recording"], strict=True) if rec}
    assert named == {3: str(rrd / "run-000003.rrd"), 25: str(rrd / "run-000025.rrd")}
    assert "run 3: " + str(rrd / "run-000003.rrd") in capsys.readouterr().out


# ---------------------------------------------------------------- 6: full disk


def test_a_full_disk_during_a_batch_is_one_line_exit_1_and_resumable(tmp_path, reference):
    small = tmp_path / "small"
    part = (reference / "runs.parquet").stat().st_size // 10
    with tmpfs(small, size=f"{int(3.5 * part) // 1024}k"):  # room for about three parts
        out = small / "X"
        rc, _, err = cosim_run("batch", *ARGS, "--out", out, "--workers", "1", env=ENV)
        assert rc == 1, err
        line = err.strip().splitlines()
        assert len(line) == 1 and "Traceback" not in err, err
        assert line[0].startswith(f"cosim batch: error: cannot write {out}/")
        assert ": No space left on device; the finished chunks are kept: resume with: cosim " \
               f"batch --resume {out}" in line[0]
        kept = parts_done(out)
        assert 1 <= kept < 10
        shutil.copytree(out, tmp_path / "X")
    moved = tmp_path / "X"
    assert batch.finished_parts(moved) == set(range(kept))
    assert main(["batch", "--resume", str(moved), "--workers", "1"]) == 0
    same_batch(moved, reference)


def test_an_unusable_out_is_refused_before_any_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    with tmpfs(ro, readonly=True):
        assert main(["batch", *ARGS, "--out", str(ro / "X"), "--workers", "1"]) == 2
        err = capsys.readouterr().err
        assert err == f"cosim batch: error: cannot write --out {ro / 'X'}: Read-only file " \
                      "system\n"
        assert main(["batch", *ARGS, "--out", str(ro), "--workers", "1"]) == 2
        assert "Read-only file system" in capsys.readouterr().err
        assert main(["batch", *ARGS, "--out", str(tmp_path / "X"), "--workers", "1",
                     "--rrd-dir", str(ro / "rrd"), "--rrd-runs", "1"]) == 2
        assert f"cannot write --rrd-dir {ro / 'rrd'}: Read-only file system" in \
            capsys.readouterr().err
        assert not (tmp_path / "X" / "batch.json").exists()
    full = tmp_path / "full"
    with tmpfs(full, size="64k"):
        fill(full)
        assert main(["batch", *ARGS, "--out", str(full / "X"), "--workers", "1"]) == 2
        assert "No space left on device" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert main(["batch", *ARGS, "--out", str(tmp_path / "file" / "X"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err == (f"cosim batch: error: cannot write --out {tmp_path / 'file' / 'X'}: not a "
                   f"directory ({tmp_path / 'file'} is a file)\n")


# ---------------------------------------------------------------- 10: the merge's numbers


def test_streamed_metrics_equal_tracker_metrics_on_the_same_runs(tmp_path, chunked):
    """A batch of 5 chunks (the last one short), some runs failing: metrics.json from the
    streamed, merged chunk sums equals tracker.metrics computed on all the runs at once, and
    the rows are in run order."""
    # The thesis's start with a fixed 2.5 km range-error sigma: some runs draw a negative
    # initial range and fail with their reason, in several chunks
    sample = 'sample={"tracker.range_error_m" = {dist = "normal", mean = 0, sigma = 2500}}'
    overrides = [sample, "tracker.initial_guess=thesis", "tracker.random_initial_errors=false"]
    args = ["thesis-B", "--runs", "93", "--seed", "3"] + [a for o in overrides
                                                           for a in ("--set", o)]
    assert main(["batch", *args, "--out", str(tmp_path / "X"), "--workers", "2"]) == 0
    doc = json.loads((tmp_path / "X" / "metrics.json").read_text())
    sc = resolve("thesis-B", overrides)
    res = batch.run_batch(sc, 93, 3, workers=1)
    assert 0 < len(res.failed) < 20 and doc["runs_ok"] == len(res.runs)
    s = metrics.summarise(res.track_view(), res.z_true)

    def arr(v):
        return np.array([np.nan if x is None else x for x in v], float)

    np.testing.assert_array_equal(doc["n_tracks"], s["n_tracks"])
    np.testing.assert_allclose(arr(doc["rmse"]["rrel"]), s["rmse_rrel"], rtol=1e-12)
    np.testing.assert_allclose(arr(doc["rmse"]["z1"]), s["rmse"][:, 0], rtol=1e-12)
    np.testing.assert_allclose(arr(doc["anees"]), s["anees"], rtol=1e-12)
    np.testing.assert_allclose(arr(doc["anis"]), s["anis"], rtol=1e-12)
    assert [f["run"] for f in doc["failed"]] == sorted(res.failed)
    table = pq.read_table(tmp_path / "X" / "runs.parquet")
    run = np.asarray(table.column("run"))
    assert np.all(np.diff(run) >= 0) and sorted(set(run)) == res.runs
    np.testing.assert_array_equal(np.asarray(table.column("z1_est")), np.concatenate(
        [c["z1_est"] for c in res.columns]))
    assert [r for r in pq.read_table(tmp_path / "X" / "run_facts.parquet").column("run")
            .to_pylist()] == res.runs


# ---------------------------------------------------------------- the fault battery's last ones


@pytest.mark.parametrize("spare_pages", [0, 1])
def test_a_full_disk_during_cosim_run_keeps_nothing(tmp_path, spare_pages):
    """cosim run on a disk that fills up left run.parquet and record.parquet without
    summary.json: now all its files or none. The disk holds the two tables and the claim, and
    then not the summary (spare_pages 0) or not the final marker (1)."""
    args = ["run", "thesis-A", "--seed", "1", "--set", "duration_s=5"]
    assert main([*args, "--out", str(tmp_path / "ref")]) == 0
    pages = sum(-(-(tmp_path / "ref" / n).stat().st_size // 4096)
                for n in ("run.parquet", "record.parquet"))
    small = tmp_path / "small"
    with tmpfs(small, size=f"{4 * (pages + 2 + spare_pages)}k"):
        rc, out, err = cosim_run(*args, "--out", small / "X")
        assert rc == 1 and out == "" and err.count("\n") == 1, err
        failed = "summary.json" if spare_pages == 0 else ".cosim-job.json"
        assert err == (f"cosim run: error: cannot write {small / 'X' / failed}: No space left "
                       f"on device; nothing of the run was kept in {small / 'X'}\n")
        assert os.listdir(small) == []  # no table, no marker, no lock, no folder


def test_a_batch_whose_recordings_all_fail_exits_1(tmp_path):
    """Its --rrd-dir fills up: the batch's own files are complete, the recordings are not,
    and the batch says so with exit status 1 (it exited 0)."""
    rrd = tmp_path / "rrd"
    with tmpfs(rrd, size="64k"):
        rc, out, err = cosim_run("batch", "thesis-A", "--runs", "2", "--seed", "1", "--out",
                                 tmp_path / "b", "--workers", "1", "--rrd-dir", rrd,
                                 "--rrd-runs", "0-1", "--set", "duration_s=8")
        assert rc == 1, err
        lines = err.strip().splitlines()
        assert [line for line in lines if "recording failed" in line] and "Traceback" not in err
        assert lines[-1] == (f"cosim batch: error: 2 of 2 recordings could not be written "
                             f"(above); the batch's results in {tmp_path / 'b'} are complete")
        assert not list(rrd.glob("*.rrd"))
    assert (tmp_path / "b" / "metrics.json").exists()
    assert json.loads((tmp_path / "b" / ".cosim-job.json").read_text())["state"] == "complete"


def test_sigterm_in_cosim_run_is_one_line_and_leaves_nothing(tmp_path):
    """SIGTERM while cosim run works left the folder's lock and an unfinished marker and said
    nothing: now one line, exit 143, and the folder as it was (here: none)."""
    out = tmp_path / "X"
    proc = cosim_popen("run", "jsbsim-A", "--seed", "1", "--out", out)
    try:
        wait_for(lambda: (out / ".cosim-job.json").exists(), "the claim", proc)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 143, stderr
    assert stderr == f"cosim run: interrupted by SIGTERM; nothing was kept in {out}\n"
    assert not out.exists()


def _numpy_loaded(pid):
    try:
        return "_multiarray_umath" in open(f"/proc/{pid}/maps").read()
    except OSError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_command_starts_is_one_line(tmp_path, sig):
    """Ctrl-C 1.5 s after `cosim run jsbsim-A` started (the modules still importing) printed
    Python's 20-line KeyboardInterrupt traceback. The console script (pyproject's
    cosim.command:main) ends it with one line and 128 + the signal."""
    import subprocess
    import sys
    import tomllib

    from tests.cosim.faults import ROOT

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["cosim"] == "cosim.command:main"
    out = tmp_path / "X"
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from cosim.command import main; "
                             "sys.exit(main())", "run", "jsbsim-A", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            # as from a shell: a test worker may ignore SIGINT, and an ignored
                            # signal stays ignored in its children
                            preexec_fn=lambda: signal.signal(sig, signal.SIG_DFL))
    try:
        wait_for(lambda: _numpy_loaded(proc.pid), "numpy's import", proc)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 128 + sig, stderr
    assert stderr == (f"cosim: interrupted by {signal.Signals(sig).name} while starting; "
                      "nothing was done\n")
    assert stdout == "" and not out.exists()
