"""The progress bar of a batch: runs done, failures, rate and ETA on a terminal, nothing
otherwise. It moves run by run: the workers report how far their chunks are (``pools``)."""

from __future__ import annotations

import sys


class Progress:
    """A progress bar with rate and ETA on a terminal (tqdm), silent otherwise."""

    def __init__(self, stream=None, enabled=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.bar = None
        self.failed = 0
        self.finished = 0  # runs of finished chunks

    def start(self, total, already):
        if self.enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=already, unit="run", file=self.stream,
                            dynamic_ncols=True, smoothing=0.1)
            self.finished = already

    def advance(self, n, failed):
        """A chunk of ``n`` runs finished (``failed`` of them failed)."""
        if self.bar is not None:
            self.failed += failed
            if self.failed:
                self.bar.set_postfix(failed=self.failed, refresh=False)
            self.finished += n
            self._show(0.0)

    def running(self, runs_worth):
        """The runs' worth done in the chunks still running (their workers report it run by
        run): the bar moves between chunks."""
        if self.bar is not None:
            self._show(runs_worth)

    def _show(self, runs_worth):
        shown = min(self.bar.total, self.finished + int(runs_worth))
        if shown > self.bar.n:  # never backwards (a chunk run again starts from nothing)
            self.bar.update(shown - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
