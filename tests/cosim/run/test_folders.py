"""One folder, one job, for every command (cosim.run.folders): a folder that holds another
command's or another job's files, or lies inside one, is refused with one line, exit status 2,
nothing written or removed; --overwrite checks before it removes; a refused command leaves no
folder or lock file behind. Real commands on real folders."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import pytest

from cosim.cli import main
from cosim.run import folders
from tests.cosim.faults import tmpfs
from tests.cosim.test_cli_track import hand_written_record

BATCH = ["thesis-A", "--runs", "3", "--seed", "2", "--workers", "1"]


def snapshot(folder):
    """Every file under ``folder`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def refused(capsys, argv, *needles):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1 and err.startswith(f"cosim {argv[0]}: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    path = tmp_path_factory.mktemp("record") / "flight.csv"
    hand_written_record(path)
    return path


def track_args(record, out, *more):
    return ["track", str(record), "--out", str(out), "--init-range-m", "3500",
            "--init-closing-speed-mps", "140", *more]


def test_a_batch_into_a_run_folder_is_refused_and_overwrite_replaces_the_run(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(out)]) == 0
    marker = json.loads((out / folders.MARKER).read_text())
    assert marker["command"] == "run" and marker["state"] == "complete"
    assert marker["what"] == "thesis-A, seed 1"
    capsys.readouterr()
    before = snapshot(out)
    refused(capsys, ["batch", *BATCH, "--out", str(out)],
            f"--out {out}: holds a cosim run already (thesis-A, seed 1, complete); allowed: "
            "--overwrite to replace it, or another --out")
    assert snapshot(out) == before
    assert main(["batch", *BATCH, "--out", str(out), "--overwrite"]) == 0
    assert not {"run.parquet", "record.parquet", "summary.json"} & set(os.listdir(out))
    assert (out / "metrics.json").is_file()
    assert json.loads((out / folders.MARKER).read_text())["command"] == "batch"


def test_run_and_track_into_a_batch_folder_are_refused(tmp_path, capsys, record):
    out = tmp_path / "b"
    assert main(["batch", *BATCH, "--out", str(out)]) == 0
    capsys.readouterr()
    before = snapshot(out)
    held = f"--out {out}: holds a cosim batch already (thesis-A, 3 runs, seed 2, complete)"
    refused(capsys, ["run", "thesis-A", "--out", str(out)], held)
    refused(capsys, track_args(record, out), held)
    # The same batch again is refused too: a batch's way on is --resume (done: nothing to do).
    refused(capsys, ["batch", *BATCH, "--out", str(out)], held)
    assert snapshot(out) == before
    assert main(["batch", "--resume", str(out)]) == 0


def test_a_run_or_track_again_into_its_own_folder_and_not_into_anothers(tmp_path, capsys,
                                                                         record):
    out = tmp_path / "o"
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(out)]) == 0
    first = snapshot(out)
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(out)]) == 0  # the same job
    again = snapshot(out)
    again.pop(folders.LOCK_NAME)  # names its latest holder
    assert again == {k: v for k, v in first.items() if k != folders.LOCK_NAME}  # same bytes
    capsys.readouterr()
    first = snapshot(out)
    refused(capsys, ["run", "thesis-A", "--seed", "2", "--out", str(out)],
            "holds a cosim run already (thesis-A, seed 1, complete)")
    assert snapshot(out) == first
    assert main(["run", "thesis-A", "--seed", "2", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 2
    t = tmp_path / "t"
    assert main(track_args(record, t)) == 0
    assert main(track_args(record, t)) == 0
    capsys.readouterr()
    refused(capsys, track_args(record, t, "--set", "tracker.filter=imm"),
            f"--out {t}: holds a cosim track already (flight.csv, initial range 3500 m, closing "
            "speed 140 m/s, complete)")
    refused(capsys, ["run", "thesis-A", "--out", str(t)], "holds a cosim track already")


def test_a_folder_inside_another_jobs_folder_is_refused_and_nothing_is_made(tmp_path, capsys,
                                                                            record):
    out = tmp_path / "b"
    assert main(["batch", *BATCH, "--out", str(out)]) == 0
    (out / "parts").mkdir()  # as an unfinished batch has it
    capsys.readouterr()
    before = snapshot(out)
    inner = out / "parts" / "inner"
    says = f"is inside the folder of another job ({out} holds a cosim batch (thesis-A, 3 runs, " \
           "seed 2, complete)); allowed: an --out outside it"
    refused(capsys, ["batch", *BATCH, "--out", str(inner)], f"--out {inner}: {says}")
    refused(capsys, ["batch", *BATCH, "--out", str(inner), "--overwrite"], says)
    refused(capsys, ["run", "thesis-A", "--out", str(out / "a" / "b")], "inside the folder of")
    refused(capsys, track_args(record, out / "t"), "inside the folder of")
    assert snapshot(out) == before and sorted(p.name for p in (out / "parts").iterdir()) == []
    assert not (out / "a").exists() and not (out / "t").exists()
    # However the path is spelled.
    refused(capsys, ["run", "thesis-A", "--out", str(out / "parts" / ".." / "x")],
            "inside the folder of")


def test_refused_commands_leave_no_folder_and_no_lock_file(tmp_path, capsys):
    # An --rrd-dir that cannot be written: neither the new --out nor anything else is made.
    ro = tmp_path / "ro"
    new = tmp_path / "new" / "deep"
    with tmpfs(ro, readonly=True):
        refused(capsys, ["batch", *BATCH, "--out", str(new), "--rrd-dir", str(ro / "rrd"),
                         "--rrd-runs", "1"], f"cannot write --rrd-dir {ro / 'rrd'}")
    assert not (tmp_path / "new").exists()
    # A complete batch cannot record on --resume: its new --rrd-dir is not made either.
    out = tmp_path / "b"
    assert main(["batch", *BATCH, "--out", str(out)]) == 0
    capsys.readouterr()
    refused(capsys, ["batch", "--resume", str(out), "--rrd-dir", str(tmp_path / "r" / "x"),
                     "--rrd-runs", "1"], "the batch is complete")
    assert not (tmp_path / "r").exists()
    # A folder of files another command left without a marker: refused, no lock file added.
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for name in ("run.parquet", "summary.json"):
        (legacy / name).write_text("x")
    refused(capsys, ["batch", *BATCH, "--out", str(legacy)],
            "holds files of an earlier cosim run already (run.parquet, summary.json)")
    assert sorted(os.listdir(legacy)) == ["run.parquet", "summary.json"]
    # A run that fails writes nothing: its new folder goes again. (The T-6 trims level at
    # 80 m/s, so the scenario is not refused up front, but not descending at 5 deg.)
    assert main(["run", "jsbsim-A", "--out", str(tmp_path / "f"), "--set", "geometry.beta_deg=-5",
                 "--set", "geometry.target_speed_mps=80", "--set", "duration_s=2"]) == 1
    assert not (tmp_path / "f").exists()


def test_scheduler_without_a_cluster_backend_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    refused(capsys, ["batch", *BATCH, "--out", str(out), "--scheduler", "tcp://h:8786"],
            "--scheduler tcp://h:8786: the processes backend has no scheduler; allowed: "
            "--scheduler with --backend dask or --backend ray")
    assert not out.exists()


@pytest.mark.parametrize("value", ["abc", "0", "-1", "inf", "nan"])
def test_a_bad_hung_worker_floor_is_refused_up_front(tmp_path, capsys, monkeypatch, value):
    monkeypatch.setenv("COSIM_HUNG_FLOOR_S", value)
    out = tmp_path / "o"
    refused(capsys, ["batch", *BATCH, "--out", str(out)],
            f"COSIM_HUNG_FLOOR_S: got {value!r}; allowed: a number of seconds > 0")
    assert not out.exists()


def test_overwrite_removes_nothing_until_it_can_remove_everything(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["batch", *BATCH, "--out", str(out)]) == 0
    capsys.readouterr()
    # The old batch's parts on a read-only file system (as an unfinished batch leaves them).
    kept = tmp_path / "kept"
    (kept / "parts").mkdir(parents=True)
    (kept / "parts" / "chunk-000000.json").write_text("{}")
    with tmpfs(out / "parts"):
        shutil.copy(kept / "parts" / "chunk-000000.json", out / "parts")
        res = subprocess.run(["mount", "-o", "remount,ro", str(out / "parts")],
                             capture_output=True, text=True)
        if res.returncode != 0:
            pytest.skip(f"cannot remount read-only here: {res.stderr.strip()}")
        before = snapshot(out)
        err = refused(capsys, ["batch", "thesis-B", "--runs", "2", "--seed", "1", "--out",
                               str(out), "--workers", "1", "--overwrite"],
                      f"--out {out}: --overwrite cannot remove "
                      f"{out / 'parts' / 'chunk-000000.json'} (Read-only file system); nothing "
                      "was removed; allowed: make it writable, or another --out")
        assert "--resume" not in err
        assert snapshot(out) == before  # batch.json, its marker and results all kept
    # A file no one may remove (chattr +i), in an unfinished batch: refused before anything
    # goes, so the batch still resumes.
    pinned = tmp_path / "pinned"
    assert main(["batch", *BATCH, "--out", str(pinned)]) == 0
    (pinned / "parts").mkdir()
    victim = pinned / "parts" / "chunk-000000.json"
    victim.write_text("{}")
    (pinned / "metrics.json").unlink()
    marker = json.loads((pinned / folders.MARKER).read_text())
    (pinned / folders.MARKER).write_text(json.dumps(dict(marker, state="unfinished")))
    if subprocess.run(["chattr", "+i", str(victim)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not allowed here")
    try:
        capsys.readouterr()
        before = snapshot(pinned)
        refused(capsys, ["batch", "thesis-B", "--runs", "2", "--seed", "1", "--out",
                         str(pinned), "--workers", "1", "--overwrite"],
                f"--overwrite cannot remove {victim} (Operation not permitted: immutable or "
                "append-only); nothing was removed")
        assert snapshot(pinned) == before
    finally:
        subprocess.run(["chattr", "-i", str(victim)], capture_output=True)
    assert main(["batch", "--resume", str(pinned), "--workers", "1"]) == 0
    # Another job's folder among the files to remove: refused, nothing removed.
    other = tmp_path / "p"
    assert main(["run", "thesis-A", "--out", str(other / "parts" / "inner")]) == 0
    capsys.readouterr()
    before = snapshot(other)
    refused(capsys, ["batch", *BATCH, "--out", str(other), "--overwrite"],
            f"--overwrite would remove {other / 'parts' / 'inner'}, the folder of another job")
    assert snapshot(other) == before


def test_resume_takes_a_batch_folder_without_a_marker(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["batch", *BATCH, "--out", str(out)]) == 0
    (out / folders.MARKER).unlink()  # as a batch of an earlier version left it
    assert main(["batch", "--resume", str(out)]) == 0
    assert json.loads((out / folders.MARKER).read_text())["command"] == "batch"
    capsys.readouterr()
    refused(capsys, ["batch", "--resume", str(tmp_path)], f"--resume {tmp_path}: no batch.json")


# ---------------------------------------------------------------- files a job reads or adds


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A complete cosim run: D/run.parquet, D/record.parquet, D/summary.json."""
    out = tmp_path_factory.mktemp("run") / "D"
    assert main(["run", "thesis-A", "--seed", "1", "--out", str(out),
                 "--set", "duration_s=8"]) == 0
    return out


def test_track_overwrite_never_removes_the_record_it_reads(run_folder, capsys):
    """cosim track D/record.parquet --out D --overwrite deleted its own input with the run."""
    capsys.readouterr()
    before = snapshot(run_folder)
    refused(capsys, ["track", str(run_folder / "record.parquet"), "--out", str(run_folder),
                     "--overwrite"],
            f"--out {run_folder}: --overwrite would remove {run_folder / 'record.parquet'}, "
            "which this command reads; nothing was removed")
    assert snapshot(run_folder) == before


def test_a_recording_may_not_land_in_another_jobs_folder(run_folder, tmp_path, capsys):
    """cosim track --rrd FILE wrote into another job's complete folder without a word; so may
    cosim run --rrd and cosim batch --rrd-dir not. In the command's own folder it may."""
    capsys.readouterr()
    before = snapshot(run_folder)
    rec = run_folder / "record.parquet"
    says = f"lies in the folder of another job ({run_folder.resolve()} holds a cosim run"
    refused(capsys, ["track", str(rec), "--out", str(tmp_path / "t"), "--rrd",
                     str(run_folder / "t.rrd")], f"--rrd {(run_folder / 't.rrd').resolve()}: "
                                                 + says)
    refused(capsys, ["run", "thesis-A", "--out", str(tmp_path / "r"), "--rrd",
                     str(run_folder / "r.rrd")], says)
    refused(capsys, ["batch", *BATCH, "--out", str(tmp_path / "b"), "--rrd-dir",
                     str(run_folder / "rrd"), "--rrd-runs", "0"], says)
    refused(capsys, ["batch", *BATCH, "--out", str(tmp_path / "b"), "--rrd-dir",
                     str(run_folder), "--rrd-runs", "0"], says)  # the folder itself
    assert snapshot(run_folder) == before
    assert not any((tmp_path / n).exists() for n in ("t", "r", "b"))
    own = tmp_path / "own"
    assert main(["track", str(rec), "--out", str(own), "--rrd", str(own / "t.rrd")]) == 0
    assert (own / "t.rrd").stat().st_size > 0 and (own / "track.parquet").exists()
