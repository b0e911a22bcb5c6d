"""Helpers of the fault tests: real `cosim` processes, their workers, signals, small file
systems. Linux only (/proc); the deadlines only keep a broken build from hanging the suite."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 300.0


def cosim_popen(*args, env=None, **kw):
    """`cosim ...` as its own process (and process group), output captured."""
    full_env = dict(os.environ, **(env or {}))
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", *map(str, args)], cwd=ROOT,
                            env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, **kw)


def cosim_run(*args, env=None):
    """`cosim ...` to its end: (exit status, stdout, stderr)."""
    proc = cosim_popen(*args, env=env)
    out, err = proc.communicate(timeout=DEADLINE_S)
    return proc.returncode, out, err


def wait_for(condition, what, proc=None):
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the process ended ({proc.returncode}) before {what}: "
                        f"{proc.stderr.read() if proc.stderr else ''}")
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.01)


def parts_done(out):
    return len(list((Path(out) / "parts").glob("chunk-*.json")))


def _stat(pid):
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])  # state, ppid


def alive(pid):
    """Running (a zombie, dead but not yet reaped, is not)."""
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def workers_of(pid):
    """Pids of the pool workers (multiprocessing spawn children) of process ``pid``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        st = _stat(int(entry))
        if st is None or st[1] != pid or st[0] in ("Z", "X"):
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            found.append(int(entry))
    return sorted(found)


def ignores(pid, sig):
    """Whether process ``pid`` ignores signal ``sig`` (its SigIgn mask in /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) >> (int(sig) - 1) & 1)
    return False


def wait_gone(pids, what):
    wait_for(lambda: not any(alive(p) for p in pids), what)


def kill_quietly(proc):
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()


@contextlib.contextmanager
def tmpfs(path, size="256k", readonly=False):
    """A small tmpfs mounted at ``path`` (a full disk, or a read-only folder, for real), or a
    skip where this machine does not let us mount."""
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if readonly else "")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill(folder):
    """Fill a file system until it refuses another byte."""
    fd = os.open(Path(folder) / "filler", os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, b"\0")
    finally:
        os.close(fd)
