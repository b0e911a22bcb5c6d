"""cosim track --rrd on a record of a simulated encounter: the DAA alert as a 0/1 series and its
starts and ends as events at the times of the track's own alert column and summary."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch, engine
from cosim.scenario import resolve
from tests.cosim.io.test_recording import Rec, event_rows, rerun_verify
from tracker.records import save_record


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """thesis-C's bearings and own-ship (a collision course; no truth in the record), tracked
    from the bearings alone in its calm world (the thesis's 1e-4 m/s^2) with a quick alert
    rule (p_lowc >= 0.5 for 3 steps, where the default's 0.3 for 10 never lets go): the alert
    comes, ends, comes again and ends."""
    d = tmp_path_factory.mktemp("track-rrd")
    enc = engine.simulate(resolve("thesis-C"), batch.run_seed(1, 0))
    save_record(enc.record(), d / "flight.parquet")
    assert main(["track", str(d / "flight.parquet"), "--out", str(d / "out"), "--rrd",
                 str(d / "t.rrd"), "--set", "daa.alert_probability=0.5", "--set",
                 "daa.alert_confirm_steps=3", "--set", "tracker.sigma_q_mps2=1e-4"]) == 0
    rerun_verify(d / "t.rrd")
    return (pq.read_table(d / "out" / "track.parquet").to_pydict(),
            json.loads((d / "out" / "summary.json").read_text()), Rec(d / "t.rrd"))


def test_alert_series_and_events_are_the_tracks(tracked):
    cols, summary, rec = tracked
    t = np.asarray(cols["t_s"])
    alert = np.asarray(cols["alert"], bool)
    got = np.array(rec.column("/plots/daa/alert", "Scalars:scalars"), float)[:, 0]
    np.testing.assert_array_equal(rec.times("/plots/daa/alert"), np.round(t * 1e9))
    np.testing.assert_array_equal(got, alert.astype(float))
    changes = np.flatnonzero(alert[1:] != alert[:-1]) + 1
    assert alert[changes[0]] and len(changes) >= 3  # on, off, on again
    rows = event_rows(rec, "/events/daa")
    assert [r[1].split(":")[0] for r in rows] == (
        ["DAA alert"] + ["DAA alert ends" if not alert[k] else "DAA alert again"
                         for k in changes[1:]])
    np.testing.assert_array_equal([r[0] for r in rows], np.round(t[changes] * 1e9))
    assert rows[0][0] / 1e9 == pytest.approx(summary["daa"]["alert_time_s"])
    assert rows[0][2] == pytest.approx(summary["daa"]["alert_time_s"], abs=0.05)
    assert not any("truth" in r[1] for r in rows)  # a record has no truth


def test_the_track_recording_has_the_sigma_plot_without_truth(tracked):
    cols, _, rec = tracked
    live = np.asarray(cols["live"], bool)
    sig = np.array(rec.column("/plots/range_sigma", "Scalars:scalars"), float)
    np.testing.assert_allclose(sig[:, 0], np.asarray(cols["sigma_range_m"])[live], rtol=1e-12)
    assert np.all(np.isnan(sig[:, 1]))  # no truth: no error
    assert "/plots/range_error" not in rec.entities and "/plots/nees" not in rec.entities
