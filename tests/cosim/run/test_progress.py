"""The progress bar moves run by run: the workers say how far their chunks are, and the bar
never touches what a batch writes."""

from __future__ import annotations

import io

from cosim.run import batch, pools
from cosim.run.chunks import PHASES
from cosim.scenario import resolve


class Watched(batch.Progress):
    """A progress bar on a fake terminal that keeps every count it showed."""

    def __init__(self):
        super().__init__(io.StringIO(), enabled=True)
        self.shown = []

    def _show(self, runs_worth):
        super()._show(runs_worth)
        self.shown.append(self.bar.n)


def test_one_worker_moves_the_bar_run_by_run_within_its_chunk(tmp_path, monkeypatch):
    # The phases' weights are the last chunk's of this process (another test's, in a shared
    # test process): a process's first chunk starts from the defaults
    monkeypatch.setattr(pools, "_PHASE_SHARES",
                        dict(zip(PHASES, pools.DEFAULT_PHASE_SHARES, strict=True)))
    sc = resolve("thesis-A", ["duration_s=6"])
    bar = Watched()
    batch.run_batch_to_dir(sc, 12, 1, tmp_path / "b", workers=1, progress=bar)
    steps = sorted(set(bar.shown))
    assert steps[-1] == 12 and bar.shown == sorted(bar.shown)  # to the end, never back
    assert len([n for n in steps if 0 < n < 12]) >= 6, bar.shown  # not 0 then 12: run by run


def test_pool_workers_report_their_chunks_run_by_run(tmp_path, monkeypatch):
    """Two workers, two chunks of 30 runs of JSBSim-free flights: the parent sees counts
    between the chunks' ends (the workers' shared counters), and the batch's bytes are those
    of a batch without a bar."""
    monkeypatch.setenv("COSIM_CHUNK_RUNS", "30")
    sc = resolve("thesis-A", ["duration_s=15"])
    bar = Watched()
    batch.run_batch_to_dir(sc, 60, 1, tmp_path / "bar", workers=2, progress=bar)
    assert bar.shown[-1] == 60 and bar.shown == sorted(bar.shown)
    assert {n for n in bar.shown if n % 30}, bar.shown  # a count no chunk's end gives
    batch.run_batch_to_dir(sc, 60, 1, tmp_path / "quiet", workers=2)
    for name in ("runs.parquet", "metrics.json", "run_facts.parquet"):
        assert (tmp_path / "bar" / name).read_bytes() == (tmp_path / "quiet" / name).read_bytes()
