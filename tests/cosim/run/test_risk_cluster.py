"""A risk study on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes
started from the shell, the study sent to them with ``--backend dask --scheduler``, the same
risk.json bytes as the local run, and again with one worker killed in the middle of the study;
the cost script of docs/cluster.md."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.run import risk_study
from tests.cosim.faults import DEADLINE_S, cosim_popen, cosim_run, kill_quietly, parts_done

ROOT = Path(__file__).resolve().parents[3]
DASK = Path(sys.executable).with_name("dask")
# daa-head-on cut to 8 s: JSBSim truth in turbulence, the UAV alerting and turning on its track
STUDY = ["daa-head-on", "--runs", "8", "--seed", "2", "--set", "duration_s=8", "--set",
         "geometry.t_cpa_s=7"]

pytest.importorskip("dask.distributed")


def start(args, log):
    return subprocess.Popen([str(DASK), *map(str, args)], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, cwd=ROOT)


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two single-threaded workers without nannies (a killed worker stays dead),
    as a user starts them; yields (address, worker processes)."""
    from dask.distributed import Client

    log = open(tmp_path / "cluster.log", "w")
    file = tmp_path / "scheduler.json"
    procs = [start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", file], log)]
    try:
        deadline = time.monotonic() + DEADLINE_S
        while not file.exists() or not file.read_text().strip():
            assert procs[0].poll() is None, (tmp_path / "cluster.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        workers = [start(["worker", address, "--nthreads", "1", "--no-nanny",
                          "--no-dashboard", "--name", f"w{i}", "--local-directory",
                          tmp_path / f"w{i}"], log) for i in range(2)]
        procs += workers
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=DEADLINE_S)
        yield address, workers
    finally:
        for p in reversed(procs):
            stop(p)
        log.close()


def arm_bytes(out):
    return {(arm, name): (out / arm / name).read_bytes() for arm in risk_study.ARMS
            for name in ("runs.parquet", "run_facts.parquet", "metrics.json")}


def test_a_real_dask_cluster_gives_the_local_bytes_with_a_worker_killed(cluster, tmp_path):
    address, workers = cluster
    local = tmp_path / "local"
    rc, _, err = cosim_run("risk", *STUDY, "--out", local, "--workers", "1")
    assert rc == 0, err
    on_dask = tmp_path / "dask"
    rc, _, err = cosim_run("risk", *STUDY, "--out", on_dask, "--backend", "dask",
                           "--scheduler", address)
    assert rc == 0, err
    assert (on_dask / "risk.json").read_bytes() == (local / "risk.json").read_bytes()
    assert arm_bytes(on_dask) == arm_bytes(local)
    ran_on = {c["pid"] for arm in risk_study.ARMS for c in json.loads(
        (on_dask / arm / "chunks.json").read_text())["chunks"]}
    assert ran_on == {w.pid for w in workers}  # the chunks ran on the two worker processes
    doc = json.loads((local / "risk.json").read_text())
    assert doc["alerts"]["tracker"]["avoided_runs"] >= 4  # the closed loop acted
    # again, one worker killed once the study is under way: the other finishes it
    killed = tmp_path / "killed"
    proc = cosim_popen("risk", *STUDY, "--out", killed, "--backend", "dask", "--scheduler",
                       address)
    try:
        deadline = time.monotonic() + DEADLINE_S
        while parts_done(killed / "tracker") < 1:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the study did not reach its tracker arm"
            time.sleep(0.05)
        os.kill(workers[0].pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=DEADLINE_S)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 0, err
    assert workers[0].wait(timeout=30) == -signal.SIGKILL
    assert (killed / "risk.json").read_bytes() == (local / "risk.json").read_bytes()
    assert arm_bytes(killed) == arm_bytes(local)
    after = {c["pid"] for arm in ("sensor-oracle", "oracle") for c in json.loads(
        (killed / arm / "chunks.json").read_text())["chunks"]}
    assert after == {workers[1].pid}


def test_risk_cost_script_quick():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "risk_cost.py"), "--quick"],
                         capture_output=True, text=True, timeout=DEADLINE_S, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("scenario daa-head-on (jsbsim truth, 8 s at 10 Hz: 81 frames), "
                               "2 encounters, seed 1")
    per = {}
    for arm in risk_study.ARMS:
        line = next(x for x in lines if x.startswith(f"arm {arm}: "))
        per[arm] = float(line.split()[2])
        assert per[arm] > 0 and "encounters per core-hour" in line
    study = next(x for x in lines if x.startswith("full study (4 arms and the summary): "))
    assert float(study.split(": ")[1].split()[0]) >= sum(per.values()) - 1e-3
    assert next(x for x in lines if x.startswith("10^6 encounters: "))
