"""The DAA entities of a run's recording, read back and held against the run's outputs."""

import numpy as np
import pytest

from cosim.run import batch
from cosim.scenario import resolve
from tests.cosim.io.test_recording import Rec, rerun_verify


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("daa")
    sc = resolve("thesis-C")
    spec = batch.RecordSpec(str(tmp), frozenset([0]))
    res = batch.run_batch(sc, runs=1, seed=1, workers=1, record=spec)
    path = spec.path(0)
    rerun_verify(path)
    return res, Rec(path)


def test_probabilities_and_predicted_cpa_are_series(recorded):
    res, rec = recorded
    cols = res.columns[0]
    for entity in ("/plots/daa/probability", "/plots/daa/t_cpa", "/plots/daa/miss",
                   "/events/daa", "/world/daa/cpa", "/world/daa/cpa/spread"):
        assert entity in rec.entities, entity
    t_ns = rec.times("/plots/daa/probability")
    scalars = np.array(rec.column("/plots/daa/probability", "Scalars:scalars"), float)
    k = np.round(np.asarray(cols["t_s"]) * 1e9).astype(np.int64)
    sel = np.isin(k, t_ns)
    np.testing.assert_allclose(scalars[:, 0], np.asarray(cols["p_lowc"])[sel])
    np.testing.assert_allclose(scalars[:, 1], np.asarray(cols["p_nmac"])[sel])


def test_alert_and_truth_are_events(recorded):
    res, rec = recorded
    f = res.facts[0]
    texts = [v[0] for v in rec.column("/events/daa", "TextLog:text")]
    times = rec.times("/events/daa") / 1e9
    alert = [i for i, s in enumerate(texts) if s.startswith("DAA alert")]
    assert len(alert) == 1 and times[alert[0]] == pytest.approx(f["alert_time_s"])
    loss = [i for i, s in enumerate(texts) if "loss of well clear" in s]
    assert times[loss[0]] == pytest.approx(f["lowc_start_s"], abs=1e-9)
    assert any("NMAC" in s for s in texts)


def test_cpa_box_sits_at_the_predicted_intruder_position(recorded):
    res, rec = recorded
    cols = res.columns[0]
    rows = rec.column("/world/daa/cpa/spread", "Boxes3D:centers")
    live = np.isfinite(np.asarray(cols["t_cpa_est_s"], float))
    assert [len(r) for r in rows] == live.astype(int).tolist()  # cleared where no track
    # Own-ship and intruder at the predicted CPA are hmd_est horizontally apart.
    strips = rec.column("/world/daa/cpa", "LineStrips3D:strips")
    ends = np.array([s[0] for s in strips if s], float)  # (n, 2, 3)
    hmd = np.hypot(*(ends[:, 1, :2] - ends[:, 0, :2]).T)
    np.testing.assert_allclose(hmd, np.asarray(cols["hmd_est_m"])[live], rtol=1e-5, atol=0.05)
