"""What the commands print at the end, read as a user reads it: a mitigated run says what its
avoidance did (the turn, the clear, the separation kept, as its files and its flown trajectory
show); a mitigated batch counts its avoidances and its losses as flown and scores alerting only
on the runs its alerts did not change; the DAA line is words, not dictionary keys; ``rrel`` and
``ttg`` are spelled out; ``cosim track``'s mean NIS carries its verdict."""

from __future__ import annotations

import contextlib
import io
import json
import re

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.io import outputs

# A kinematic head-on conflict (fast): thesis-C's UAV meets an intruder 60 m off at 28 s and,
# with daa.avoid = "turn", turns away at its alert.
HEAD_ON = ['geometry.kind="cpa"', "geometry.t_cpa_s=28", "geometry.hmd_m=60",
           "geometry.vmd_m=-10", "geometry.relative_heading_deg=180", "duration_s=40",
           "sensor.sigma_az_mrad=1", "sensor.sigma_el_mrad=1", 'daa.avoid="turn"']
# The same with a miss drawn per run, 60 m to 3 km: some runs alert and turn, some fly their plan.
SAMPLED = HEAD_ON + ['sample={"geometry.hmd_m" = {dist = "uniform", low = 60, high = 3000}}']
KEY_LIKE = re.compile(r"\b[a-z]+_[a-z_]+ [\d-]")  # "false_alerts 20", "lowc_runs 0"


def sets(items):
    return sum((["--set", s] for s in items), [])


def printed(argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(argv)
    return status, out.getvalue().splitlines()


@pytest.fixture(scope="module")
def mitigated_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    status, lines = printed(["run", "thesis-C", "--seed", "3", "--out", str(d), *sets(HEAD_ON)])
    assert status == 0
    return lines, json.loads((d / "summary.json").read_text()), pq.read_table(
        d / "run.parquet").to_pydict(), d


@pytest.fixture(scope="module")
def mitigated_batch(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch")
    status, lines = printed(["batch", "thesis-C", "--runs", "4", "--seed", "3", "--workers", "1",
                             "--out", str(d), *sets(SAMPLED)])
    assert status == 0
    return lines, json.loads((d / "metrics.json").read_text()), pq.read_table(
        d / "run_facts.parquet").to_pylist()


def test_a_mitigated_run_says_when_it_turned_how_far_when_clear_and_the_separation(
        mitigated_run):
    lines, s, table, _ = mitigated_run
    (first,) = s["avoid_decisions"]
    side = "right" if first["change_deg"] > 0 else "left"
    (line,) = [x for x in lines if x.startswith("avoidance: ")]
    assert line.startswith(f"avoidance: turned {side} {abs(first['change_deg']):.0f} deg at "
                           f"{first['t_s']:.1f} s (to "
                           f"{(first['heading_deg'] + first['change_deg']) % 360:.0f} deg)")
    assert f"the track turned at most {s['max_heading_change_deg']:.0f} deg" in line
    assert f"clear at {s['avoid_end_s']:.1f} s, then back to the plan" in line
    assert line.endswith(f"separation kept: {s['hmd_m']:.0f} m horizontally and "
                         f"{abs(s['vmd_m']):.0f} m vertically at {s['t_cpa_s']:.1f} s")
    assert lines[1] == outputs.daa_run_line(s) == (
        f"DAA: alert at {s['alert_time_s']:.1f} s; truth: well clear kept")
    # The line against the flight itself: the UAV turned to the side it says, and the
    # intruder passed as far off as it says at the horizontal CPA.
    t = np.asarray(table["t_s"])
    yaw = np.degrees(np.unwrap(np.asarray(table["uav_yaw_rad"])))
    k0, k1 = (int(np.argmin(np.abs(t - x))) for x in (first["t_s"], s["avoid_end_s"]))
    assert np.sign(yaw[k1] - yaw[k0]) == np.sign(first["change_deg"])
    k = int(np.argmin(np.abs(t - s["t_cpa_s"])))
    uav, tgt = (np.column_stack([table[f"{who}_{a}_m"] for a in ("north", "east")])
                for who in ("uav", "target"))
    assert np.hypot(*(tgt[k] - uav[k])) == pytest.approx(s["hmd_m"], abs=15.0)


def test_a_run_spells_out_rrel(mitigated_run):
    lines, s, _, _ = mitigated_run
    assert "relative range error (rrel) at 10 s " in lines[0]


def test_a_mitigated_batch_counts_avoidances_and_losses_as_flown(mitigated_batch):
    lines, doc, facts = mitigated_batch
    avoiding = [f for f in facts if f["avoid_start_s"] is not None]
    plan = [f for f in facts if f["avoid_start_s"] is None]
    assert avoiding and plan  # the set mixes both
    miss = [f["miss_distance_m"] for f in facts]
    m = doc["daa"]["mitigated"]
    assert (m["runs"], m["avoiding_runs"], m["unchanged_runs"]) == (4, len(avoiding), len(plan))
    assert m["avoided_runs"] == sum(not f["lowc"] for f in avoiding)
    assert m["lowc_runs"] == sum(f["lowc"] for f in facts)
    assert m["nmac_runs"] == sum(f["nmac"] for f in facts)
    assert m["closest_approach_m"] == {"median": pytest.approx(np.median(miss)),
                                       "least": pytest.approx(min(miss))}
    assert m["alerting_unchanged"]["runs"] == len(plan)
    assert m["alerting_unchanged"]["alerted_runs"] == sum(
        f["alert_time_s"] is not None for f in plan)
    (said,) = [x for x in lines if ", mitigated (daa.avoid = \"turn\"): " in x]
    assert said.endswith(f"4 runs, {len(avoiding)} flew an avoidance and {m['avoided_runs']} of "
                         f"them kept well clear; as flown {m['lowc_runs']} lost well clear and "
                         f"{m['nmac_runs']} had an NMAC; closest approach median "
                         f"{np.median(miss):.0f} m, least {min(miss):.0f} m")
    (scored,) = [x for x in lines if x.startswith("alerting")]
    assert scored.startswith(f"alerting, on the {len(plan)} runs flown as planned: ")
    assert f"not on the {len(avoiding)} whose alert changed their flight" in scored
    assert not any(KEY_LIKE.search(x) for x in lines if "DAA" in x or "alerting" in x)
    assert not any("Brier" in x for x in lines)  # the flights it would score were changed
    # the batch's own alerting figures count the avoided runs' alerts as false: not printed
    assert doc["daa"]["false_alerts"] == len(avoiding)


def test_a_batch_spells_out_rrel_and_ttg_once(mitigated_batch):
    lines, _, _ = mitigated_batch
    text = "\n".join(lines)
    assert text.count("rrel: the relative range error (r_est - r) / r") == 1
    assert text.count("ttg: the time to go -r/rdot") == 1


def test_an_unmitigated_batch_scores_its_alerts_in_words(tmp_path):
    off = [s for s in HEAD_ON if not s.startswith("daa.avoid")] + ['daa.avoid="off"']
    status, lines = printed(["batch", "thesis-C", "--runs", "2", "--seed", "3", "--workers", "1",
                             "--out", str(tmp_path), *sets(off)])
    assert status == 0
    d = json.loads((tmp_path / "metrics.json").read_text())["daa"]
    assert "mitigated" not in d
    (line,) = [x for x in lines if x.startswith("DAA ")]
    assert line == (f"DAA do365-noncoop (alert: p_lowc >= {d['alert_probability']:g} for "
                    f"{d['alert_confirm_steps']} steps): 2 runs: {d['lowc_runs']} lost well "
                    f"clear, {d['alerted_runs']} alerted; {d['missed_alerts']} of the losses "
                    f"missed (no alert before it began), {d['false_alerts']} false alerts "
                    f"(alerted, well clear kept); median alert lead "
                    + ("n/a" if d["median_alert_lead_s"] is None
                       else f"{d['median_alert_lead_s']:.1f} s"))
    assert not KEY_LIKE.search(line)
    assert any(x.startswith("Brier p_lowc") for x in lines)


def test_track_says_whether_its_mean_nis_is_consistent(mitigated_run, tmp_path):
    _, _, _, d = mitigated_run
    status, lines = printed(["track", str(d / "record.parquet"), "--scenario", "thesis-C",
                             "--out", str(tmp_path / "t")])
    assert status == 0
    s = json.loads((tmp_path / "t" / "summary.json").read_text())
    lo, hi = s["nis_band_95"]
    word = ("consistent" if lo <= s["mean_nis"] <= hi else
            "overconfident" if s["mean_nis"] > hi else "underconfident")
    assert (word == "consistent") == s["nis_consistent"]
    assert lines[0].endswith(f"mean NIS {s['mean_nis']:.2f} (95 % band {lo:.2f}-{hi:.2f}): "
                             f"{word}")


@pytest.mark.parametrize("mean, word", [(2.0, "consistent"), (2.5, "overconfident"),
                                        (1.5, "underconfident"), (None, None)])
def test_the_nis_verdict_word(mean, word):
    assert outputs.nis_verdict(mean, [1.8, 2.2]) == word
