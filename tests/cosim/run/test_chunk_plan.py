"""Chunks sized by cost: runs that fly their own JSBSim flight are spread over every worker."""

import os

import pytest

from cosim.cli import main
from cosim.run import batch
from cosim.scenario import resolve

DRAWN_GEOMETRY = 'sample={"geometry.az0_deg" = {dist = "uniform", low = -1, high = 1}}'
DRAWN_GUESS = 'sample={"tracker.range_error_m" = {dist = "normal", mean = 0, sigma = 300}}'


def test_chunk_plan_sizes_by_cost_and_covers_every_run_once():
    kinematic = resolve("thesis-A", [DRAWN_GEOMETRY])
    shared_flight = resolve("jsbsim-A", [DRAWN_GUESS])  # the flight does not change per run
    own_flight = resolve("jsbsim-A", [DRAWN_GEOMETRY])
    assert not batch.flies_per_run(kinematic) and not batch.flies_per_run(shared_flight)
    assert batch.flies_per_run(own_flight)
    assert batch.flies_per_run(resolve("jsbsim-A", ['sample={"geometry.uav_speed_mps" = '
                                                    '{dist = "uniform", low = 48, high = 52}}']))
    assert [len(c) for c in batch.chunk_plan(kinematic, 120)] == [50, 50, 20]
    assert [len(c) for c in batch.chunk_plan(shared_flight, 40)] == [40]
    for runs, size in ((1, 1), (3, 1), (40, 2), (64, 2), (65, 3), (1000, 8), (10**6, 8)):
        plan = batch.chunk_plan(own_flight, runs)
        assert [r for c in plan for r in c] == list(range(runs))
        assert {len(c) for c in plan[:-1]} <= {size} and 0 < len(plan[-1]) <= size
        assert len(plan) >= min(runs, batch.TARGET_CHUNKS // 2)
    # A pure function of (scenario, runs): the resume check and the merge rely on it
    assert batch.chunk_plan(own_flight, 40) == batch.chunk_plan(resolve(
        "jsbsim-A", [DRAWN_GEOMETRY]), 40)


@pytest.fixture(scope="module")
def own_flight_batches(tmp_path_factory):
    """40 runs of jsbsim-A, each flying its own (sampled) geometry, on 1 and 2 workers."""
    tmp = tmp_path_factory.mktemp("own-flight")
    args = ["jsbsim-A", "--runs", "40", "--seed", "4", "--set", DRAWN_GEOMETRY, "--set",
            "duration_s=6"]
    for w in ("1", "2"):
        assert main(["batch", *args, "--out", str(tmp / w), "--workers", w]) == 0
    return tmp


def test_a_small_jsbsim_batch_gives_the_same_bytes_on_one_and_two_workers(own_flight_batches):
    one, two = own_flight_batches / "1", own_flight_batches / "2"
    for name in ("runs.parquet", "run_facts.parquet", "metrics.json"):
        assert (one / name).read_bytes() == (two / name).read_bytes(), name


def test_a_small_jsbsim_batch_runs_in_separate_worker_processes():
    sc = resolve("jsbsim-A", [DRAWN_GEOMETRY, "duration_s=6"])
    plan = batch.chunk_plan(sc, 40)
    assert len(plan) == 20
    done = list(batch.iter_chunks(sc, 4, list(enumerate(plan)), workers=2))
    assert sorted(c.index for c in done) == list(range(20))
    assert sorted(r for c in done for r in c.runs) == list(range(40))
    pids = {c.pid for c in done}
    assert len(pids) == 2 and os.getpid() not in pids
