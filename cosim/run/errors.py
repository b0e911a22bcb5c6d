"""The ways a batch ends other than done, one exception each, and the exit status the command
gives it: ``BatchError`` bad input (2), ``BatchIncomplete`` chunks that could not be finished
(1), ``BatchInterrupted`` SIGINT or SIGTERM (128 + the signal). Every module of a batch
(``chunks``, ``pools``, ``parts``, ``batch``) raises these; ``exception_text`` is the one line a
failed run records as its reason, for the open and the closed loop alike."""

from __future__ import annotations

import os
import signal
import traceback


class BatchError(RuntimeError):
    """A batch that cannot start (bad input: a --resume folder that does not match its parts,
    a backend that is not installed, a chunk size that is not a number); exit status 2."""


class BatchIncomplete(RuntimeError):
    """Chunks that could not be finished (their worker died or hung twice, or they raised
    outside a run); the folder keeps every finished chunk. Exit status 1."""

    def __init__(self, out, lost, runs):
        self.out, self.lost, self.total = out, dict(sorted(lost.items())), runs
        n = sum(len(r) for r, _ in self.lost.values())
        first = next(iter(self.lost.values()))
        where = f"; finish it with: cosim batch --resume {out}" if out is not None else ""
        super().__init__(f"{n} of {runs} runs did not run ({len(self.lost)} chunk(s), first "
                         f"{span_text(first[0])}: {first[1]}){where}")


class BatchInterrupted(RuntimeError):
    """SIGINT or SIGTERM stopped the batch; the folder keeps every finished chunk."""

    def __init__(self, signum, out, kept_chunks, chunks_total, kept_runs, runs):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}: kept {kept_chunks} of "
                         f"{chunks_total} chunks ({kept_runs} of {runs} runs) in {out}; resume "
                         f"with: cosim batch --resume {out}")


def span_text(runs):
    """"run 7" or "runs 30-39": a chunk's runs in a message."""
    return f"run {runs[0]}" if len(runs) == 1 else f"runs {runs[0]}-{runs[-1]}"


def exception_text(exc):
    """A run's failure as its one-line reason: the exception's type and message and where it
    was raised ("ValueError: ... (jsbsim.py:120)")."""
    frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" ({os.path.basename(frame.filename)}:{frame.lineno})" if frame else ""
    return f"{type(exc).__name__}: {exc}{where}"
