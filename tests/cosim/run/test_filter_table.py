"""The filter table: every row on the same runs (ours is the batch's, the reference is
cosim.run.particle's on the same seed), the bound starts at the prior's range spread, the
oracle row is the truth start, and the same bytes with any number of workers."""

import json

import numpy as np
import pytest

from cosim.io.outputs import anees_verdict
from cosim.run import batch, filter_table
from cosim.run.particle import reference_runs
from cosim.scenario import resolve
from tracker import metrics

SETS = ["duration_s=9"]  # through the S-turn (5-9 s)
TIMES = (2.0, 5.0, 8.0)


@pytest.fixture(scope="module")
def table():
    return filter_table.filter_table("thesis-A", SETS, 3, 1, ["ours", "pf", "bound", "oracle",
                                                              "8x1"],
                                     n_particles=100, workers=1, times=TIMES)


def rows(doc):
    return {r["name"]: r for r in doc["rows"]}


def test_ours_is_the_batch_on_the_same_runs(table):
    sc = resolve("thesis-A", SETS)
    res = batch.run_batch(sc, 3, 1, workers=1)
    s = metrics.summarise(res.track_view(), res.z_true)
    ours = rows(table)["ours"]
    np.testing.assert_allclose(np.array(ours["rmse_rrel_per_step"], float), s["rmse_rrel"],
                               rtol=1e-12)
    counted = metrics.MetricSums.from_result(res.track_view(), res.z_true).arrays["n_nees"]
    assert ours["anees_time_mean"] == pytest.approx(
        anees_verdict(s["anees"], counted)["time_mean"], rel=1e-12)
    assert ours["diverged_tracks"] == sum(f["diverged_tracks"] for f in res.facts)
    assert table["runs_ok"] == 3 and table["times_s"] == list(TIMES)


def test_the_reference_is_cosim_run_particle_s_on_the_same_seed(table):
    sc = resolve("thesis-A", SETS)
    from cosim.run.engine import tracker_config

    ref = reference_runs(sc, 3, 1, tracker_config(sc).bearings_prior(), 100, workers=1)
    np.testing.assert_array_equal(np.array(rows(table)["pf"]["rmse_rrel_per_step"], float),
                                  ref.rrel_rmse())
    assert rows(table)["pf"]["ratio_to_reference"] == [1.0, 1.0, 1.0]


def test_the_bound_starts_at_the_prior_s_range_spread_and_falls_with_the_turn(table):
    """At the first bearing the bound is the prior's: range uniform over [500, 5000] m, sigma
    4500 / sqrt(12) m along the line of sight, over the true range (3 km here); the S-turn's
    bearings take it down by far more than the no-maneuver filter's 2-5 s decline."""
    b = np.array(rows(table)["bound"]["rmse_rrel_per_step"], float)
    np.testing.assert_allclose(b[0], 4500.0 / np.sqrt(12.0) / 3000.0, rtol=0.01)
    assert b[20] < b[0] and b[80] < 0.1 * b[20]
    assert rows(table)["bound"]["anees_time_mean"] is None


def test_the_oracle_row_is_the_truth_start_on_the_same_runs(table):
    """The oracle row is a batch with tracker.initial_guess = "truth" on the same runs, and a
    row's tracker settings are its own (the wide Gaussian is another start on those runs)."""
    r = rows(table)
    assert r["oracle"]["label"] == "oracle: truth start"
    sc = resolve("thesis-A", [*SETS, 'tracker.initial_guess="truth"'])
    res = batch.run_batch(sc, 3, 1, workers=1)
    s = metrics.summarise(res.track_view(), res.z_true)
    np.testing.assert_allclose(np.array(r["oracle"]["rmse_rrel_per_step"], float),
                               s["rmse_rrel"], rtol=1e-12)
    assert r["8x1"]["rmse_rrel"] != r["ours"]["rmse_rrel"] != r["oracle"]["rmse_rrel"]


def test_same_bytes_with_one_or_two_workers(monkeypatch):
    monkeypatch.setenv("COSIM_CHUNK_RUNS", "1")  # three chunks, to spread over the workers
    one = filter_table.filter_table("thesis-A", ["duration_s=3"], 3, 2, ["ours", "pf"],
                                    n_particles=50, workers=1, times=(2.0,))
    two = filter_table.filter_table("thesis-A", ["duration_s=3"], 3, 2, ["ours", "pf"],
                                    n_particles=50, workers=2, times=(2.0,))
    for doc in (one, two):
        doc.pop("reference_cpu_seconds_per_run")
    assert json.dumps(one) == json.dumps(two)


def test_bad_rows_and_keys_are_named():
    with pytest.raises(ValueError, match="--rows: unknown nope"):
        filter_table.row_scenarios("thesis-A", [], ["ours", "nope"])
    from cosim.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="tracker.mixture_ranges"):
        filter_table.row_scenarios("thesis-A", ["tracker.mixture_ranges=0"], ["ours"])


def test_a_scenario_that_avoids_flies_the_closed_loop_and_ours_is_its_track():
    """thesis-C with avoidance: the runs fly the closed loop on the scenario's own tracker (as
    a batch flies them) and our row, tracking the records flown, is that batch's track."""
    sets = ['daa.avoid="turn"']
    doc = filter_table.filter_table("thesis-C", sets, 2, 1, ["ours"], workers=1,
                                    times=(5.0, 15.0, 20.0))
    res = batch.run_batch(resolve("thesis-C", sets), 2, 1, workers=1)
    assert any(f["avoid_start_s"] is not None for f in res.facts)  # the UAV did turn away
    s = metrics.summarise(res.track_view(), res.z_true)
    np.testing.assert_allclose(np.array(rows(doc)["ours"]["rmse_rrel_per_step"], float),
                               s["rmse_rrel"], rtol=1e-9)
