"""Batches at scale: streaming, resume after a kill, backends, failures, progress."""

import io
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch, engine
from tests.cosim.faults import alive


def cosim_cmd(*args):
    return [sys.executable, "-m", "cosim.cli", *args]


SMALL_CHUNK = 5  # runs per chunk (COSIM_CHUNK_RUNS): many chunks of few runs, quickly


def test_killed_batch_resumes_to_the_same_bytes(tmp_path, monkeypatch):
    monkeypatch.setenv("COSIM_CHUNK_RUNS", str(SMALL_CHUNK))  # here and in the killed child
    runs = str(6 * SMALL_CHUNK)
    args = ["thesis-A", "--runs", runs, "--seed", "3", "--workers", "1", "--set",
            "tracker.filter=imm"]
    assert main(["batch", *args, "--out", str(tmp_path / "whole")]) == 0
    killed = tmp_path / "killed"
    proc = subprocess.Popen(cosim_cmd("batch", *args, "--out", str(killed)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((killed / "parts").glob("*.json"))) < 2:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list((killed / "parts").glob("*.json")))
    assert 2 <= done < 6 and not (killed / "runs.parquet").exists()
    assert main(["batch", "--resume", str(killed)]) == 0
    assert (killed / "runs.parquet").read_bytes() == (tmp_path / "whole" / "runs.parquet"
                                                      ).read_bytes()
    a = json.loads((killed / "metrics.json").read_text())
    b = json.loads((tmp_path / "whole" / "metrics.json").read_text())
    assert a == b and not (killed / "parts").exists()


def test_resume_refuses_a_different_batch(tmp_path, capsys):
    assert main(["batch", "thesis-A", "--runs", "3", "--seed", "1", "--out", str(tmp_path),
                 "--workers", "1"]) == 0
    assert main(["batch", "--resume", str(tmp_path), "--seed", "2"]) == 2
    assert "--seed: got 2, but the batch" in capsys.readouterr().err
    assert main(["batch", "--resume", str(tmp_path / "nothing")]) == 2


def test_resume_refuses_another_model_file_than_the_runs_read(tmp_path, capsys, monkeypatch):
    """traffic.model_file = "auto" finds $AEM_DIR_BAYES's file or the shipped one: a batch
    started on one is not resumed on the other (its runs would mix two models)."""
    from tests.cosim.traffic.synthetic import write_synthetic

    root = tmp_path / "em-model-manned-bayes"
    (root / "model").mkdir(parents=True)
    write_synthetic(root / "model" / "uncor_1200code_v2p1.txt")
    monkeypatch.setenv("AEM_DIR_BAYES", str(root))
    out = tmp_path / "B"
    short = ["--set", "traffic.t_cpa_s=40", "--set", "traffic.duration_s=50", "--set",
             "duration_s=50", "--set", 'daa.avoid="off"']
    assert main(["batch", "daa-uncor", "--runs", "1", "--seed", "1", "--out", str(out),
                 "--workers", "1", *short]) == 0
    assert "inputs" in json.loads((out / "batch.json").read_text())
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 0  # the same file
    capsys.readouterr()
    monkeypatch.delenv("AEM_DIR_BAYES")  # "auto" is now the shipped model
    assert main(["batch", "--resume", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs in traffic.model_file (the file found now is not the " \
        "one its runs read)" in err[0], err


def test_a_worker_that_finds_another_model_file_fails_its_chunk(tmp_path, monkeypatch):
    """A chunk task carries the digests of the files the parent's runs read; a worker whose
    "auto" finds other bytes (its own $AEM_DIR_BAYES, on another machine) raises, naming the
    key and the file, so the chunk is lost with that reason instead of flying another model."""
    from cosim.run import pools
    from cosim.scenario import resolve
    from tests.cosim.traffic.synthetic import write_synthetic

    root = tmp_path / "em-model-manned-bayes"
    (root / "model").mkdir(parents=True)
    write_synthetic(root / "model" / "uncor_1200code_v2p1.txt")
    sc = resolve("daa-uncor", ["traffic.t_cpa_s=40", "traffic.duration_s=50", "duration_s=50"])
    monkeypatch.setenv("AEM_DIR_BAYES", str(root))
    digests = engine.input_digests(sc)
    assert set(digests) == {"traffic.model_file"}
    monkeypatch.delenv("AEM_DIR_BAYES")  # this "worker" finds the shipped model
    task = (sc, 1, [0], 0, False, None, None, None, "unmitigated", digests)
    with pytest.raises(RuntimeError, match="traffic.model_file: this worker .* reads .*"
                                           "uncor_1200code_v2p1.txt, not the file the batch"):
        pools._run_chunk_task(task)


def test_dask_backend_gives_the_same_bytes(tmp_path, monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setenv("COSIM_CHUNK_RUNS", str(SMALL_CHUNK))
    runs = str(2 * SMALL_CHUNK + 2)  # three chunks, the last a short one
    common = ["thesis-B", "--runs", runs, "--seed", "5", "--set",
              "tracker.random_initial_errors=true"]
    assert main(["batch", *common, "--out", str(tmp_path / "p"), "--workers", "2"]) == 0
    assert main(["batch", *common, "--out", str(tmp_path / "d"), "--workers", "2",
                 "--backend", "dask"]) == 0
    assert (tmp_path / "p" / "runs.parquet").read_bytes() == \
        (tmp_path / "d" / "runs.parquet").read_bytes()


def test_ray_backend_gives_the_same_bytes(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("COSIM_CHUNK_RUNS", str(SMALL_CHUNK))
    common = ["thesis-A", "--runs", str(SMALL_CHUNK + 2), "--seed", "2"]  # two chunks
    assert main(["batch", *common, "--out", str(tmp_path / "p"), "--workers", "1"]) == 0
    assert main(["batch", *common, "--out", str(tmp_path / "r"), "--workers", "2",
                 "--backend", "ray"]) == 0
    assert (tmp_path / "p" / "runs.parquet").read_bytes() == \
        (tmp_path / "r" / "runs.parquet").read_bytes()


def test_an_aircraft_that_cannot_trim_fails_its_run_only(tmp_path):
    """Intruder speeds drawn per run from 55-150 m/s, descending at 5 deg: within the T-6's
    level envelope (so not refused up front), but it does not trim that descent at 65-95 m/s;
    those runs fail with JSBSim's reason and the others complete. The workers, ended by a
    signal once the batch is done, leave no aircraft folder behind."""
    speed = 'sample={"geometry.target_speed_mps" = {dist = "uniform", low = 55, high = 150}}'
    assert main(["batch", "jsbsim-A", "--runs", "6", "--seed", "4", "--out", str(tmp_path),
                 "--workers", "2", "--set", speed, "--set", "geometry.beta_deg=-5",
                 "--set", "duration_s=6"]) == 0
    # The workers that flew the chunks (chunks.json names them), gone, and their folders too
    pids = {c["pid"] for c in json.loads((tmp_path / "chunks.json").read_text())["chunks"]}
    assert len(pids) == 2 and not any(alive(pid) for pid in pids)
    assert [p.name for pid in pids
            for p in Path(tempfile.gettempdir()).glob(f"cosim-aircraft-{pid}-*")] == []
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert 0 < len(m["failed"]) < 6
    assert all("TrimError" in f["reason"] and "t6texan2" in f["reason"] for f in m["failed"])
    facts = pq.read_table(tmp_path / "run_facts.parquet").to_pydict()
    assert len(facts["run"]) == 6 - len(m["failed"])
    assert all(not 65 <= v <= 95 for v in facts["drawn:geometry.target_speed_mps"])


def test_progress_bar_on_a_terminal_and_silent_otherwise(tmp_path, capsys):
    stream = io.StringIO()
    bar = batch.Progress(stream, enabled=True)
    bar.start(10, 0)
    bar.advance(4, 1)
    bar.close()
    text = stream.getvalue()
    assert "4/10" in text and "failed=1" in text and "run/s" in text
    assert main(["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(tmp_path),
                 "--workers", "1"]) == 0
    captured = capsys.readouterr()
    assert "it/s" not in captured.err and "run/s" not in captured.err  # not a terminal
    assert "RMSE rrel" in captured.out and "ANEES" in captured.out
