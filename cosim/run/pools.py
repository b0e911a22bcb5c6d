"""Where chunks run, and what happens to the processes that run them.

Backends: ``processes`` (local, started with spawn: JSBSim and Rerun objects are not fork-safe,
and spawn behaves the same on every platform), ``dask`` (``--scheduler ADDRESS`` or a local
cluster) and ``ray`` (an address or a local instance); each task is a whole chunk
(``chunks.run_chunk``), and with an output folder its worker writes the chunk's part itself
(``parts.write_part``). ``iter_chunks`` yields the chunks as they finish, in any order.

A chunk whose worker died is not a failed run: the pool is rebuilt and the chunk run again
(``ATTEMPTS`` in all); a chunk that still cannot be finished comes back ``lost``. A worker
that hangs (stopped, deadlocked) is a dead worker: it beats a heartbeat as it runs, and one
silent for longer than its chunk's deadline is killed.

Signals (local backend): the workers ignore SIGINT (the parent decides) and die with their
parent (PR_SET_PDEATHSIG and a watcher thread); on SIGINT or SIGTERM the parent raises
``Interrupted``, cancels what has not started and ends the workers.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from ..io import outputs
from ..truth.aircraft import remove_aircraft_folders_of
from . import engine, folders
from .chunks import PHASES, ChunkResult, run_chunk
from .errors import BatchError
from .parts import write_part

BACKENDS = ("processes", "dask", "ray")
_EXTRAS = {"dask": "dask.distributed", "ray": "ray"}


def check_backend(backend, scheduler=None):
    """Refuse before any work a backend that is not known or not installed, an address the
    backend would not use (``--scheduler`` is Dask's and Ray's), and a bad
    ``COSIM_HUNG_FLOOR_S``."""
    if backend not in BACKENDS:
        raise BatchError(f"--backend: got {backend!r}; allowed: " + " | ".join(BACKENDS))
    if scheduler and backend not in _EXTRAS:
        raise BatchError(f"--scheduler {scheduler}: the {backend} backend has no scheduler; "
                         "allowed: --scheduler with --backend dask or --backend ray")
    if backend == "processes":
        hung_floor_s()  # its setting, read when the pool starts, checked now
    if backend in _EXTRAS:
        try:
            importlib.import_module(_EXTRAS[backend])
        except ImportError:
            raise BatchError(f"--backend {backend} needs the {backend} extra: pip install -e "
                             f"'.[{backend}]'") from None


def default_workers():
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


ATTEMPTS = 2  # a chunk whose worker died is run once more; then it is reported unfinished
_STARTED = None  # in a worker: the queue on which it says which chunk it starts
_BEATS = None  # in a worker: the shared heartbeat times, one per chunk
_DONE = None  # in a worker: the shared runs' worth done, one per chunk (the progress bar's)
# in a worker: each phase's share of a chunk's time (chunks.PHASES), measured on its last chunk
DEFAULT_PHASE_SHARES = (0.3, 0.3, 0.3, 0.1)  # a process's first chunk
_PHASE_SHARES = dict(zip(PHASES, DEFAULT_PHASE_SHARES, strict=True))


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: stop every process of the batch."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def interrupts_raise():
    """SIGINT and SIGTERM raise ``Interrupted`` in the main thread while the batch runs (a
    SIGTERM would otherwise end the process without stopping its workers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _die_with_parent(parent_pid):
    """End this worker when its parent dies, however it dies (SIGKILL included): Linux's
    PR_SET_PDEATHSIG, and everywhere a thread that watches the parent's pid."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="cosim-parent-watch", daemon=True).start()


def _worker_init(parent_pid, started, barrier, beats=None, done=None):
    """A pool worker's start: Ctrl-C is the parent's to handle (it stops the workers, so a
    Ctrl-C to the process group prints no traceback per worker); die with the parent; wait
    until every worker of the pool is up, so a small batch is spread over all of them."""
    global _STARTED, _BEATS, _DONE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    _die_with_parent(parent_pid)
    _STARTED = started
    _BEATS = beats
    _DONE = done
    try:
        barrier.wait(timeout=60.0)
    except threading.BrokenBarrierError:
        pass  # a worker that did not come up: go on without it


class ChunkProgress:
    """A chunk's progress in runs' worth (a float up to its runs), from its phases
    (``chunks.PHASES``) weighted by their share of the time of this worker's last chunk;
    ``tell(runs_worth)`` passes it on (to the parent's shared array, or the bar itself)."""

    def __init__(self, runs, tell):
        self.runs, self.tell = max(1, len(runs)), tell
        self.t0 = time.perf_counter()
        self.ends = {}

    def __call__(self, phase, done):
        self.ends[phase] = time.perf_counter()
        i = PHASES.index(phase)
        before = sum(_PHASE_SHARES[p] for p in PHASES[:i])
        self.tell(self.runs * (before + _PHASE_SHARES[phase] * min(1.0, done / self.runs)))

    def finished(self):
        """Measure this chunk's phases for the next one."""
        end, last, spans = time.perf_counter(), self.t0, {}
        for phase in PHASES:
            at = self.ends.get(phase, end if phase == PHASES[-1] else last)
            spans[phase], last = max(0.0, at - last), max(last, at)
        total = sum(spans.values())
        if total > 0 and all(p in self.ends for p in PHASES[:-1]):
            _PHASE_SHARES.update({p: spans[p] / total for p in PHASES})


def _check_inputs(scenario, expected):
    """The worker's files against the parent's digests (``engine.input_digests``)."""
    files = engine.input_files(scenario)
    for key, digest in expected.items():
        if folders.file_sha256(files[key]) != digest:
            raise RuntimeError(f"{key}: this worker ({socket.gethostname()}) reads "
                               f"{files[key]}, not the file the batch reads (SHA-256 "
                               f"{digest[:12]}...); allowed: the same file on every worker "
                               "(set $AEM_DIR_BAYES alike, or name the file)")


def _run_chunk_task(args, tell=None):
    """A worker's task. With an output folder the worker writes the chunk's part files itself
    (in parallel with the others) and returns only what the progress bar needs. Its progress
    goes to the parent's shared array (a pool's worker) or to ``tell`` (run in the parent)."""
    scenario, seed, runs, index, keep, out, record = args[:7]
    batch_id = args[7] if len(args) > 7 else None
    arm = args[8] if len(args) > 8 else None
    inputs = args[9] if len(args) > 9 else None
    if inputs:
        _check_inputs(scenario, inputs)
    beat = None
    if _BEATS is not None:
        def beat(beats=_BEATS):
            beats[index] = time.monotonic()
        beat()
    if _DONE is not None:
        def tell(runs_worth, done=_DONE):
            done[index] = runs_worth
    progress = None if tell is None else ChunkProgress(runs, tell)
    if _STARTED is not None:
        _STARTED.put((index, os.getpid()))
    t0 = time.perf_counter()
    chunk = run_chunk(scenario, seed, runs, index, keep, record, heartbeat=beat, arm=arm,
                      progress=progress)
    if progress is not None:
        progress.finished()
    chunk.worker = {"pid": os.getpid(), "host": socket.gethostname(),
                    "seconds": round(time.perf_counter() - t0, 3)}
    if out is None:
        return chunk
    if beat is not None:
        beat()
    write_part(out, chunk, runs, batch_id)
    return ChunkResult(index, chunk.runs, chunk.t, [], [], chunk.failed, worker=chunk.worker,
                       pid=chunk.pid)


def iter_chunks(scenario, seed, work, workers, backend="processes", scheduler=None,
                keep_arrays=False, out=None, record=None, batch_id=None, arm=None,
                on_progress=None):
    """Yield ChunkResults as they finish (any order). ``work``: [(index, runs), ...]. With
    ``out`` each chunk's parts are written there by its worker (the folder must be reachable
    from the workers: a shared file system on a cluster). A chunk that could not be finished
    (its worker died twice, or it raised outside a run) comes back with ``lost`` set.
    ``on_progress(runs_worth)``: the runs' worth done in the chunks still running, run by run
    (local processes; Dask and Ray report whole chunks)."""
    # The files the runs read, as the parent finds them: a worker that finds other bytes (its
    # own $AEM_DIR_BAYES, another machine) fails its chunk rather than mix another model in
    inputs = engine.input_digests(scenario)
    tasks = [(scenario, seed, runs, i, keep_arrays, None if out is None else str(out), record,
              batch_id, arm, inputs) for i, runs in work]
    check_backend(backend, scheduler)
    if backend == "processes" and (workers == 1 or len(tasks) <= 1):
        for task in tasks:
            try:
                result = _run_chunk_task(task, on_progress)
            except Exception as exc:  # noqa: BLE001 - the chunk's own fault
                result = _lost(task, scenario, _task_error(exc))
            yield result
    elif backend == "processes":
        yield from _iter_pool(tasks, workers, scenario, on_progress)
    elif backend == "dask":
        yield from _iter_dask(tasks, workers, scheduler, scenario)
    else:
        yield from _iter_ray(tasks, workers, scheduler, scenario)


def _lost(task, scenario, reason):
    runs, index = task[2], task[3]
    return ChunkResult(index, [], engine.sample_times(scenario), [], [], {}, lost=reason,
                       planned=list(runs))


def _task_error(exc):
    """A task that raised in its worker: an output that cannot be written ends the batch (the
    next chunk would fail the same way); anything else is that chunk's fault."""
    if isinstance(exc, outputs.OutputError):
        raise exc
    return f"{type(exc).__name__}: {exc}"


def _quiet_pool_manager_race(args):
    """``threading.excepthook`` that drops one known race of CPython's own ProcessPoolExecutor
    (3.11): when a worker dies while the pool is still spawning workers, its manager thread
    iterates the pool's process table as the submitting thread adds to it and dies with
    "dictionary changed size during iteration". The pool is broken either way, and
    ``_iter_pool`` handles a broken pool (rebuild, retry, or end with the resume command); the
    thread's traceback is noise on the user's terminal. Every other thread exception goes to
    the hook that was there before."""
    import concurrent.futures.process as cf_process

    manager = getattr(cf_process, "_ExecutorManagerThread", None)  # private: may go away
    if (manager is not None and isinstance(args.thread, manager)
            and args.exc_type is RuntimeError
            and "changed size during iteration" in str(args.exc_value)):
        return
    _PREVIOUS_EXCEPTHOOK(args)


_PREVIOUS_EXCEPTHOOK = threading.excepthook


def _iter_pool(tasks, workers, scenario, on_progress=None):
    """Local worker processes (spawn). A worker that dies breaks the pool: its finished chunks
    are kept, the pool is rebuilt and every unfinished chunk is submitted again; the chunk that
    was running on the dead worker is charged one attempt (``ATTEMPTS`` in all). A worker whose
    heartbeat stops for longer than its chunk's deadline (``Heartbeats``) is killed, and so
    dead."""
    ctx = mp.get_context("spawn")
    threading.excepthook = _quiet_pool_manager_race
    pending = {t[3]: t for t in tasks}
    attempts = dict.fromkeys(pending, 0)
    idle_breaks = 0
    beats = Heartbeats(ctx, max(pending) + 1, {i: len(t[2]) for i, t in pending.items()})
    while pending:
        n = min(workers, len(pending))
        started = ctx.SimpleQueue()
        pool = None
        running = {}  # chunk index -> worker pid, from the workers' own word
        # Workers inherit a blocked SIGINT/SIGTERM and set their own handling before they
        # unblock them: a Ctrl-C while they start cannot print a traceback in each.
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        futures = {}
        try:
            pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init,
                                       initargs=(os.getpid(), started, ctx.Barrier(n),
                                                 beats.times, beats.done))
            for i in sorted(pending):
                futures[pool.submit(_run_chunk_task, pending[i])] = i
        except (BrokenProcessPool, OSError):
            pass  # a worker died while the pool was filled (its queues may be closed already):
            # this round finds the pool broken
        finally:
            # pid -> Process: their exit codes tell which worker died
            procs = dict(pool._processes or {}) if pool is not None else {}
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        broken = len(futures) < len(pending)
        beats.restart()
        try:
            waiting = set(futures)
            while waiting:
                finished, waiting = wait(waiting, timeout=HEARTBEAT_POLL_S,
                                         return_when=FIRST_COMPLETED)
                _drain(started, running)
                results = []
                for fut in sorted(finished, key=futures.get):
                    i = futures[fut]
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    except Exception as exc:  # noqa: BLE001 - the chunk's own fault
                        running.pop(i, None)
                        result = _lost(pending.pop(i), scenario, _task_error(exc))
                    else:
                        del pending[i]
                        running.pop(i, None)
                        beats.finished(i, result)
                    results.append(result)
                if not broken:
                    beats.kill_hung(running, procs)
                if on_progress is not None:
                    on_progress(sum(beats.done[i] for i in running if i in pending))
                yield from results
        finally:
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            try:  # a signal now is handled once the workers are gone
                _stop(pool, procs)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        if not broken:
            break
        _drain(started, running)
        dead = {pid: p.exitcode for pid, p in procs.items()
                if p.exitcode not in (None, 0, -signal.SIGTERM)}
        suspects = [i for i in pending if running.get(i) in dead] or [
            i for i in pending if i in running]
        if not suspects:
            idle_breaks += 1
            if idle_breaks >= ATTEMPTS:  # workers die before they take any chunk
                codes = sorted(set(dead.values())) or ["unknown"]
                for i in sorted(pending):
                    yield _lost(pending[i], scenario, "worker processes died before they "
                                f"started a chunk (exit codes {codes})")
                return
        who = ", ".join(f"pid {pid} {beats.fate(pid, code)}" for pid, code in dead.items())
        what = "hung" if dead and all(pid in beats.hung for pid in dead) else "died"
        print(f"cosim: a worker process {what} ({who or 'unknown'}); the pool is restarted "
              f"and the {len(pending)} unfinished chunk(s) are run again", file=sys.stderr)
        for i in suspects:
            attempts[i] += 1
            if attempts[i] >= ATTEMPTS:
                pid = running.get(i)
                how = beats.fate(pid, dead[pid]) if pid in dead else "died"
                task = pending.pop(i)
                yield _lost(task, scenario, f"its worker process {how} on each of "
                            f"{attempts[i]} attempts (the last: pid {pid})")


# A hung worker is one whose chunk's heartbeat (``chunks.run_chunk`` beats after each run's
# flight, after the chunk's tracking and after each run's tables) has been silent for longer
# than the chunk's deadline: HUNG_FACTOR times its expected cost (its runs times the slowest
# seconds per run of the chunks finished so far; its longest silence, tracking all its runs at
# once, is a part of that cost), and at least the floor (HUNG_FLOOR_S: two minutes, so that a
# loaded machine or a paging one is not taken for a hang). Before any chunk has finished there
# is no cost to go by, and a new pool's workers import before they say anything: then the
# deadline is HUNG_FIRST_S. If no worker says anything for a deadline (workers stopped before
# they could name their chunk), every worker is taken as hung. Silence is counted from the
# parent's own last look when that was long ago: a batch stopped and continued whole (Ctrl-Z,
# fg) has hung no worker.
HUNG_FACTOR = 10
HUNG_FLOOR_S = 120.0  # COSIM_HUNG_FLOOR_S sets another floor
HUNG_FIRST_S = 600.0
HEARTBEAT_POLL_S = 0.5


class Heartbeats:
    """The parent's side of the workers' heartbeats: one shared time (CLOCK_MONOTONIC, the
    same in every process of the machine) per chunk, which the chunk's worker sets as it
    runs."""

    def __init__(self, ctx, size, runs_of):
        self.times = ctx.RawArray("d", size)
        self.done = ctx.RawArray("d", size)  # runs' worth done per chunk (the progress bar's)
        self.runs_of = runs_of
        self.per_run_s = None  # the slowest seconds per run of the finished chunks
        self.floor = hung_floor_s()
        self.hung = {}  # pid -> seconds it had been silent when it was killed
        self.restart()

    def restart(self):
        """A new pool: its workers start (imports) before they say anything."""
        self.looked = self.since = self.progress = time.monotonic()
        self.quiet_start = True

    def deadline(self, runs):
        if self.per_run_s is None:
            return max(self.floor, HUNG_FIRST_S)
        return max(self.floor, HUNG_FACTOR * self.per_run_s * runs)

    def finished(self, index, result):
        self.progress = time.monotonic()
        seconds = (result.worker or {}).get("seconds")
        if seconds is not None:
            per_run = seconds / max(1, self.runs_of[index])
            self.per_run_s = max(self.per_run_s or 0.0, per_run)

    def kill_hung(self, running, procs):
        """SIGKILL the workers whose chunk's heartbeat has been silent past its deadline (a
        stopped process takes no other signal), and every worker if none has said anything
        for that long (workers stopped before they could say which chunk they took); the pool
        then breaks as for a dead worker."""
        now = time.monotonic()
        if now - self.looked > 4 * HEARTBEAT_POLL_S:
            self.since = now  # this process was stopped itself: the silence is not theirs
        self.looked = now
        for index, pid in running.items():
            silent = now - max(self.times[index], self.since)
            if silent > self.deadline(self.runs_of[index]) and pid in procs:
                self._kill(pid, now - self.times[index])
        self.quiet_start = self.quiet_start and not running
        latest = max([self.since, self.progress, *(self.times[i] for i in running)])
        stall = (max(self.floor, HUNG_FIRST_S) if self.quiet_start
                 else self.deadline(max(self.runs_of.values())))
        if now - latest > stall:
            for pid, proc in procs.items():
                if proc.is_alive():
                    self._kill(pid, now - latest)

    def _kill(self, pid, silent):
        if pid not in self.hung:
            self.hung[pid] = silent
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)

    def fate(self, pid, code):
        if pid in self.hung:
            return f"sent no heartbeat for {self.hung[pid]:.0f} s and was killed"
        return _exit_text(code)


def hung_floor_s():
    """The least silence taken for a hung worker: ``HUNG_FLOOR_S``, or ``COSIM_HUNG_FLOOR_S``
    from the environment."""
    text = os.environ.get("COSIM_HUNG_FLOOR_S", "").strip()
    if not text:
        return HUNG_FLOOR_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise BatchError(f"COSIM_HUNG_FLOOR_S: got {text!r}; allowed: a number of seconds > 0")
    return value


def _exit_text(code):
    if code is None:
        return "died"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


def _drain(started, running):
    while not started.empty():
        index, pid = started.get()
        running[index] = pid


def _stop(pool, procs):
    """Cancel what has not started and end the workers now: terminate (SIGTERM, and SIGCONT
    so that a stopped worker takes it), and kill what is still alive a few seconds later."""
    if pool is None:
        return
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs.values():
        if p.is_alive():
            p.terminate()
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGCONT)
    for p in procs.values():
        p.join(5.0)
        if p.is_alive():
            p.kill()
            p.join(1.0)
        if not p.is_alive():
            remove_aircraft_folders_of(p.pid)
    # The workers are gone: let the pool's manager thread finish now, not in an exit handler
    # that would write to its closed pipes.
    with contextlib.suppress(OSError):
        pool.shutdown(wait=True)


def _iter_dask(tasks, workers, scheduler, scenario):
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(_run_chunk_task, task, pure=False, retries=ATTEMPTS - 1): task
                   for task in tasks}
        for fut in dask_completed(list(futures)):
            yield _result_or_lost(fut.result, futures[fut], scenario)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _iter_ray(tasks, workers, address, scenario):
    import ray

    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=ATTEMPTS - 1)(_run_chunk_task)
        pending = {remote.remote(task): task for task in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                yield _result_or_lost(lambda ref=ref: ray.get(ref), task, scenario)
    finally:
        if started:
            ray.shutdown()


def _result_or_lost(get, task, scenario):
    try:
        return get()
    except Exception as exc:  # noqa: BLE001 - a dead worker loses its chunk only
        return _lost(task, scenario, _task_error(exc))

