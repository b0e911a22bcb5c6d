"""A mitigated run's recording: the avoidance's plots, its bands (as a bar chart over the
heading change in degrees and as rays in 3D and on the map) and its decisions in the events,
each event after its time, at the times the run's facts give; the planned S-turn it suspended
listed as suspended, as the flown track shows; every plot on the run's window."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.io import avoid_recording, events
from tests.cosim.io.test_recording import Rec, assert_one_window, event_rows, rerun_verify

# A kinematic head-on conflict the UAV avoids (fast), alerted at 1.4 s: before thesis-C's
# planned S-turn (right at 4 deg/s over 5-9 s), which the avoidance suspends.
HEAD_ON = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=28", "geometry.hmd_m=60",
           "geometry.vmd_m=-10", "geometry.relative_heading_deg=180", "duration_s=40",
           "sensor.sigma_az_mrad=1", "sensor.sigma_el_mrad=1", "daa.avoid=\"turn\""]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("avoid-rrd")
    sets = sum((["--set", s] for s in HEAD_ON), [])
    assert main(["batch", "thesis-C", "--runs", "1", "--seed", "3", "--out", str(d / "b"),
                 "--workers", "1", "--rrd-dir", str(d / "rrd"), "--rrd-runs", "0",
                 *sets]) == 0
    path = d / "rrd" / "run-000000.rrd"
    rerun_verify(path)
    facts = pq.read_table(d / "b" / "run_facts.parquet").to_pylist()[0]
    table = pq.read_table(d / "b" / "runs.parquet").to_pydict()
    return Rec(path), facts, table


def test_the_avoidance_entities_are_recorded(recorded):
    rec, facts, _ = recorded
    assert facts["avoid_start_s"] is not None and facts["max_heading_change_deg"] > 0
    names = rec.entities
    for entity in (f"{avoid_recording.AVOID_PLOTS}/heading", f"{avoid_recording.AVOID_PLOTS}/turn",
                   f"{avoid_recording.AVOID_PLOTS}/bands", avoid_recording.BANDS_3D,
                   avoid_recording.BANDS_MAP):
        path = "/" + entity.lstrip("/")
        assert any(n == path or n.startswith(path + "/") for n in names), entity


def test_the_decisions_are_events_at_their_times(recorded):
    rec, facts, _ = recorded
    rows = event_rows(rec, "/" + avoid_recording.EVENTS)  # each row leads with its time
    turns = [r for r in rows if r[1].startswith("avoid: turn")]
    assert turns and turns[0][0] / 1e9 == pytest.approx(facts["avoid_start_s"])
    np.testing.assert_allclose([r[2] for r in rows], [r[0] / 1e9 for r in rows], atol=0.05)
    if facts["avoid_end_s"] is not None:
        clears = [r for r in rows if r[1].startswith("clear:")]
        assert clears and clears[0][0] / 1e9 == pytest.approx(facts["avoid_end_s"])


def test_the_bands_chart_is_over_the_heading_change_in_degrees(recorded):
    """One chart per decision: a bar at each heading change (deg), left to right, each bar the
    decision's band for that change."""
    rec, facts, _ = recorded
    entity = f"/{avoid_recording.AVOID_PLOTS}/bands"
    abscissa = [a[0]["buffer"] for a in rec.column(entity, "BarChart:abscissa")]
    values = [v[0]["buffer"] for v in rec.column(entity, "BarChart:values")]
    decisions = facts["avoid_decisions"]
    assert len(values) == len(decisions) > 0
    np.testing.assert_array_equal(rec.times(entity), [round(d["t_s"] * 1e9) for d in decisions])
    for x, v, d in zip(abscissa, values, decisions, strict=True):
        assert list(x) == sorted(x) and x[0] == -90.0 and x[-1] == 90.0
        man = d["maneuvers"]
        rate = man["turn_rate_dps"][d["chosen"]]
        level = [(c, abs(r - rate) > 1e-9, p) for c, h, r, p in zip(
            man["change_deg"], man["altitude_m"], man["turn_rate_dps"], d["bands"], strict=True)
            if h is None]
        band = {c: p for c, _, p in sorted(level, key=lambda m: m[1], reverse=True)}
        np.testing.assert_allclose(v, [np.nan_to_num(band[c]) for c in x], rtol=1e-6)
    assert any(d["change_deg"] in x for d in decisions)


def test_a_maneuver_the_avoidance_suspended_is_listed_as_suspended(recorded):
    """The S-turn planned for 5-9 s fell inside the avoidance (from its start, in the facts, to
    the plan's return): the events say it was not flown, at its planned start, and list no
    start or end of it. The flown track shows no S-turn then: over 5-9 s the heading goes one
    way (the avoidance's turn, its review or its hold), where the S-turn would have turned
    8 deg right and then 8 deg back, beyond the net change."""
    rec, facts, table = recorded
    assert facts["avoid_start_s"] < 5.0
    texts = [r[1] for r in event_rows(rec, "/events")]
    suspended = [x for x in texts if x.startswith("UAV maneuver suspended: s-turn right 4 deg/s "
                                                  "(5-9 s) not flown")]
    assert len(suspended) == 1 and f"({facts['avoid_start_s']:.1f}-" in suspended[0]
    assert not any(x.startswith(("UAV maneuver: ", "UAV maneuver ends")) for x in texts)
    t = np.asarray(table["t_s"])
    heading = np.degrees(np.unwrap(np.asarray(table["uav_yaw_rad"])))
    window = heading[(t >= 5.0) & (t <= 9.0)]
    assert np.ptp(window) - abs(window[-1] - window[0]) < 1.0


def test_every_plot_opens_on_the_runs_window(recorded):
    rec, _, table = recorded
    assert_one_window(rec.path, np.asarray(table["t_s"]))


@pytest.mark.parametrize("spans, expected", [
    ([], [(5.0, "INFO", "UAV maneuver: s-turn (5-9 s)"),
          (9.0, "INFO", "UAV maneuver ends: s-turn")]),
    ([(1.0, 4.0), (10.0, 20.0)], [(5.0, "INFO", "UAV maneuver: s-turn (5-9 s)"),
                                  (9.0, "INFO", "UAV maneuver ends: s-turn")]),
    ([(1.0, 30.0)], [(5.0, "WARN", "UAV maneuver suspended: s-turn (5-9 s) not flown: the "
                                   "avoidance held the own-ship off its plan (1.0-30.0 s)")]),
    ([(1.0, 7.0)], [(5.0, "WARN", "UAV maneuver: s-turn (5-9 s), suspended by the avoidance "
                                  "until 7.0 s"),
                    (7.0, "INFO", "UAV maneuver resumes with the plan: s-turn"),
                    (9.0, "INFO", "UAV maneuver ends: s-turn")]),
    ([(6.0, 12.0)], [(5.0, "INFO", "UAV maneuver: s-turn (5-9 s)"),
                     (6.0, "WARN", "UAV maneuver suspended by the avoidance: s-turn")]),
])
def test_a_maneuver_is_listed_as_the_avoidance_let_it_fly(spans, expected):
    assert events.maneuver_events("UAV", 5.0, 9.0, "s-turn", 40.0, spans) == expected
