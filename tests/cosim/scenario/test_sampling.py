import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch, engine
from cosim.scenario import ScenarioError, resolve

RATE_SAMPLE = 'sample={"target.maneuvers[0].rate_dps" = {dist = "normal", mean = 10, sigma = 5}}'
TARGET_S = ('target.maneuvers=[{kind="s-turn", start_s=8, duration_s=6, direction="right", '
            'rate_dps=10}]')


def test_each_run_draws_its_own_values_reproducibly():
    sc = resolve("thesis-A", [TARGET_S, RATE_SAMPLE])
    a = [engine.simulate(sc, batch.run_seed(3, r)).drawn for r in range(50)]
    b = [engine.simulate(sc, batch.run_seed(3, r)).drawn for r in range(50)]
    assert a == b
    rates = np.array([d["target.maneuvers[0].rate_dps"] for d in a])
    assert abs(rates.mean() - 10) < 2.5 and 3 < rates.std() < 7
    # The draw reaches the truth: a run's target turns at its drawn rate.
    enc = engine.simulate(sc, batch.run_seed(3, 0))
    v = enc.target_velocity
    heading = np.degrees(np.unwrap(np.arctan2(v[:, 1], v[:, 0])))
    k = np.searchsorted(enc.t, [8.0, 11.0])
    assert heading[k[1]] - heading[k[0]] == pytest.approx(3 * rates[0], abs=0.05)


def test_sampling_does_not_shift_the_other_streams():
    """Adding a [sample] table leaves the camera noise of every run as it was."""
    plain = engine.simulate(resolve("thesis-A", [TARGET_S]), batch.run_seed(1, 4))
    sampled = engine.simulate(resolve("thesis-A", [TARGET_S, RATE_SAMPLE]), batch.run_seed(1, 4))
    k = 60  # before the target's maneuver: same geometry, so the same bearings
    np.testing.assert_array_equal(plain.az[:k], sampled.az[:k])


@pytest.mark.parametrize("sample, message", [
    ('sample={"duration_s" = {dist="normal", mean=1, sigma=1}}', "cannot be sampled"),
    ('sample={"geometry.nope" = {dist="normal", mean=1, sigma=1}}', "no such key"),
    ('sample={"geometry.range_m" = {dist="gamma", k=1}}', "allowed"),
    ('sample={"geometry.range_m" = {dist="normal", mean=1}}', "needs numbers mean, sigma"),
    ('sample={"geometry.range_m" = {dist="uniform", low=3, high=1}}', "high < low"),
])
def test_bad_sample_tables_are_refused(sample, message):
    with pytest.raises(ScenarioError, match=message):
        resolve("thesis-A", [sample])


def test_a_draw_out_of_range_fails_that_run_only(tmp_path):
    wide = 'sample={"geometry.range_m" = {dist="normal", mean=500, sigma=800}}'
    assert main(["batch", "thesis-A", "--runs", "20", "--seed", "1", "--out", str(tmp_path),
                 "--workers", "1", "--set", wide]) == 0
    facts = pq.read_table(tmp_path / "run_facts.parquet").to_pydict()
    assert "drawn:geometry.range_m" in facts
    assert all(r > 0 for r in facts["drawn:geometry.range_m"])
    import json
    failed = json.loads((tmp_path / "metrics.json").read_text())["failed"]
    assert failed and all("geometry.range_m" in f["reason"] for f in failed)
    assert len(failed) + len(facts["run"]) == 20
