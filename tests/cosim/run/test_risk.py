"""DAA outputs of real batches: the run tables' per-step columns, the per-run truth facts
(checked against the true trajectories on a 1 ms grid), metrics.json's daa section and the
summary, the must-show geometries in miniature, the reliability diagram script, and the
scenario keys."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.io import outputs
from cosim.run import batch, engine
from cosim.scenario import ScenarioError, resolve
from tracker import daa
from tracker.daa import DaaConfig

ROOT = Path(__file__).resolve().parents[3]
FT = 0.3048
COLUMNS = ("t_cpa_est_s", "hmd_est_m", "vmd_est_m", "p_nmac", "p_lowc", "t_cpa_p16_s",
           "t_cpa_p84_s", "hmd_p16_m", "hmd_p84_m", "vmd_p16_m", "vmd_p84_m", "alert",
           "nmac_true", "lowc_true", "lowc_ahead_true")
FACTS = ("nmac", "nmac_start_s", "lowc", "lowc_start_s", "alert_time_s", "alert_lead_s")


def first_violation_fine(enc, dthr, zthr, dt=1e-3):
    """First time the true trajectories (positions linearly interpolated on a 1 ms grid) are
    inside the cylinder: an independent check of the interval method (TTHR 0)."""
    tf = np.arange(enc.t[0], enc.t[-1], dt)
    rel = np.stack([np.interp(tf, enc.t, (enc.target_position - enc.uav_position)[:, j])
                    for j in range(3)], axis=1)
    inside = (np.hypot(rel[:, 0], rel[:, 1]) <= dthr) & (np.abs(rel[:, 2]) <= zthr)
    return tf[np.argmax(inside)] if inside.any() else None


@pytest.fixture(scope="module")
def collision_batch(tmp_path_factory):
    out = tmp_path_factory.mktemp("c")
    sc = resolve("thesis-C")
    doc = batch.run_batch_to_dir(sc, 6, 1, out, workers=1)
    return sc, out, doc


def test_run_table_has_the_daa_columns(collision_batch):
    _, out, _ = collision_batch
    table = pq.read_table(out / "runs.parquet").to_pydict()
    for c in COLUMNS:
        assert c in table, c
    live = np.array(table["live"])
    p = np.array(table["p_lowc"], float)
    assert np.isfinite(p[live]).all() and np.isnan(p[~live]).all()
    assert np.all((p[live] >= 0) & (p[live] <= 1))
    assert np.all(np.array(table["p_nmac"])[live] <= p[live] + 1e-12)


def test_truth_facts_against_a_fine_grid(collision_batch):
    sc, out, _ = collision_batch
    facts = pq.read_table(out / "run_facts.parquet").to_pydict()
    for c in FACTS:
        assert c in facts, c
    for run in range(3):
        enc = engine.simulate(sc, batch.run_seed(1, run))
        assert facts["nmac"][run] and facts["lowc"][run]  # a collision course
        for key, (d, z) in (("lowc_start_s", (2200 * FT, 450 * FT)),
                            ("nmac_start_s", (500 * FT, 100 * FT))):
            assert facts[key][run] == pytest.approx(first_violation_fine(enc, d, z), abs=2e-3)
        lead = facts["lowc_start_s"][run] - facts["alert_time_s"][run]
        assert facts["alert_lead_s"][run] == pytest.approx(lead)


def test_metrics_daa_section_and_summary(collision_batch):
    sc, out, doc = collision_batch
    d = json.loads((out / "metrics.json").read_text())["daa"]
    facts = pq.read_table(out / "run_facts.parquet").to_pydict()
    assert d["well_clear"] == "do365-noncoop"
    assert d["alert_probability"] == DaaConfig().alert_probability
    assert d["runs"] == 6 and d["lowc_runs"] == sum(facts["lowc"]) == 6
    alerted = [a is not None for a in facts["alert_time_s"]]
    assert d["alerted_runs"] == sum(alerted)
    leads = [x for x in facts["alert_lead_s"] if x is not None and x >= 0]
    assert d["median_alert_lead_s"] == pytest.approx(np.median(leads))
    assert d["missed_alerts"] == 6 - len(leads) and d["false_alerts"] == 0
    assert set(d["brier_at_s"]) == {"2", "5", "8", "10", "12", "15", "20"}
    # The Brier score at 10 s from the run table: p_lowc against lowc_ahead_true
    table = pq.read_table(out / "runs.parquet").to_pydict()
    t = np.array(table["t_s"])
    at = np.isclose(t, 10.0) & np.array(table["live"])
    p = np.array(table["p_lowc"], float)[at]
    o = np.array(table["lowc_ahead_true"], float)[at]
    assert d["brier_at_s"]["10"] == pytest.approx(np.mean((p - o) ** 2))
    lines = outputs.summary_table(doc)
    cfg = DaaConfig()
    assert any(line.startswith(f"DAA do365-noncoop (alert: p_lowc >= {cfg.alert_probability:g} for "
                               f"{cfg.alert_confirm_steps} steps): 6 runs: 6 lost well clear, ")
               for line in lines)
    assert any(line.startswith("Brier p_lowc") for line in lines)


def test_passing_traffic_has_no_loss_of_suas_well_clear(tmp_path):
    """thesis-B passes 1.34 km off: no sUAS (2000 ft) loss in truth, and no alert."""
    sc = resolve("thesis-B", ["daa.well_clear=\"suas\""])
    doc = batch.run_batch_to_dir(sc, 4, 1, tmp_path, workers=1)
    assert doc["daa"]["lowc_runs"] == 0 and doc["daa"]["nmac_runs"] == 0
    assert doc["daa"]["false_alerts"] == doc["daa"]["alerted_runs"]


def test_daa_off_leaves_no_trace(tmp_path):
    sc = resolve("thesis-A", ["daa.enabled=false"])
    doc = batch.run_batch_to_dir(sc, 2, 1, tmp_path, workers=1)
    assert "daa" not in doc
    table = pq.read_table(tmp_path / "runs.parquet")
    assert "p_lowc" not in table.column_names
    assert "lowc" not in pq.read_table(tmp_path / "run_facts.parquet").column_names


def test_the_chosen_volume_changes_p_lowc_not_p_nmac(collision_batch, tmp_path):
    sc = resolve("thesis-C", ["daa.well_clear=\"do365\""])
    batch.run_batch_to_dir(sc, 2, 1, tmp_path, workers=1)
    a = pq.read_table(collision_batch[1] / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "runs.parquet").to_pydict()
    n = len(b["t_s"])
    np.testing.assert_array_equal(a["p_nmac"][:n], b["p_nmac"])
    pa, pb = np.array(a["p_lowc"][:n], float), np.array(b["p_lowc"], float)
    ok = np.isfinite(pa)
    assert np.all(pb[ok] >= pa[ok] - 0.1)  # the cooperative volume is the larger one
    assert np.any(pb[ok] > pa[ok] + 0.05)


def test_reliability_diagram_script(collision_batch, tmp_path):
    _, out, _ = collision_batch
    png = tmp_path / "rel.png"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "reliability_diagram.py"),
                          str(out), "--out", str(png)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| 0.9-1.0 |" in res.stdout
    # weighted by the runs' weights (all 1 here): the same bins, with their effective steps
    w = subprocess.run([sys.executable, str(ROOT / "scripts" / "reliability_diagram.py"),
                        str(out), "--out", str(png), "--weighted"], capture_output=True,
                       text=True, timeout=300)
    assert w.returncode == 0, w.stderr
    plain = [r.split("|")[1:5] for r in res.stdout.splitlines() if re.match(r"^\| 0\.\d-", r)]
    weighted = [r.split("|")[1:6] for r in w.stdout.splitlines() if re.match(r"^\| 0\.\d-", r)]
    assert [r[:4] for r in weighted] == plain and len(plain) == 10
    assert all(float(r[4]) <= int(r[1]) for r in weighted)
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "reliability_diagram.py"),
                          str(tmp_path / "none")], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "metrics.json: no such file" in bad.stderr


def test_daa_alerting_table_script(collision_batch):
    """Other thresholds from the stored p_lowc, no re-run: the batch's own setting (0.5, 3
    steps) gives the figures in its metrics.json."""
    _, out, doc = collision_batch
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "daa_alerting_table.py"),
                          str(out), "--thresholds", "0.5,0.9", "--confirm", "3"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = [line.split("|")[1:-1] for line in res.stdout.splitlines()
            if re.match(r"^\| 0\.\d+ \|", line)]
    assert [(r[0].strip(), r[1].strip()) for r in rows] == [("0.5", "3"), ("0.9", "3")]
    d = doc["daa"]
    assert int(rows[0][2]) == d["alerted_runs"]
    assert rows[0][3].strip() == f"{d['missed_alerts']} of {d['lowc_runs']}"
    assert int(rows[1][2]) <= int(rows[0][2])  # a higher threshold alerts no more often


def test_daa_alerting_table_chooses_on_tuning_batches_and_reports_held_out(collision_batch,
                                                                          tmp_path):
    """--tune picks the rule from the tuning batches alone and reports it on the held-out
    ones; its pooled row is the one-batch table's row for that rule."""
    _, out, _ = collision_batch
    script = str(ROOT / "scripts" / "daa_alerting_table.py")
    res = subprocess.run([sys.executable, script, "--tune", str(out), "--report", str(out),
                          "--thresholds", "0.5,0.9", "--confirm", "3", "--max-missed-pct", "100"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    m = re.search(r"^chosen on .*: alert at p_lowc >= ([\d.]+) for (\d+) steps", res.stdout,
                  re.M)
    assert m, res.stdout
    one = subprocess.run([sys.executable, script, str(out), "--thresholds", m[1],
                          "--confirm", m[2]], capture_output=True, text=True, timeout=300)
    row = [r for r in one.stdout.splitlines() if r.startswith(f"| {m[1]} |")][0].split("|")
    pooled = [r for r in res.stdout.splitlines() if r.startswith("| tuning, pooled |")][0]
    held = [r for r in res.stdout.splitlines() if "(held out)" in r][0]
    assert pooled.split("|")[3].split("(")[0].strip() == row[4].strip()  # missed
    assert pooled.split("|")[2:] == held.split("|")[2:]  # the same batch, the same figures
    bad = subprocess.run([sys.executable, script, "--tune", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "none: no runs.parquet" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.parametrize("override, message", [
    ("daa.well_clear=\"tcas\"", r"^daa.well_clear: got 'tcas'; allowed: 'do365-noncoop' \| "
                                r"'do365' \| 'suas' \| 'nmac'$"),
    ("daa.lookahead_s=0", r"^daa.lookahead_s: got 0.0; allowed: a number in \(0, 600\]$"),
    ("daa.alert_probability=2", r"^daa.alert_probability: got 2.0; allowed: a number in "),
    ("daa.alert_confirm_steps=0", r"^daa.alert_confirm_steps: got 0; allowed: an integer"),
    ("daa.samples=1.5", r"^daa.samples: got 1.5; allowed: an integer in \[2, 65536\]$"),
])
def test_daa_keys_are_validated(override, message):
    with pytest.raises(ScenarioError, match=message) as info:
        resolve("thesis-A", [override])
    assert "\n" not in str(info.value)


def test_volumes_are_the_references():
    v = daa.VOLUMES
    assert (v["do365-noncoop"].dthr_m, v["do365-noncoop"].zthr_m, v["do365-noncoop"].tthr_s) \
        == pytest.approx((670.56, 137.16, 0.0))
    assert (v["do365"].dthr_m, v["do365"].zthr_m, v["do365"].tthr_s) == pytest.approx(
        (1219.2, 137.16, 35.0))
    assert (v["suas"].dthr_m, v["suas"].zthr_m) == pytest.approx((609.6, 76.2))
    assert (v["nmac"].dthr_m, v["nmac"].zthr_m) == pytest.approx((152.4, 30.48))


def test_summary_says_n_a_where_no_track_was_live():
    d = {"well_clear": "suas", "alert_probability": 0.5, "alert_confirm_steps": 3, "runs": 3,
         "lowc_runs": 0, "alerted_runs": 0, "missed_alerts": 0, "false_alerts": 0,
         "median_alert_lead_s": None, "brier_at_s": {"5": 0.01, "10": float("nan")}}
    lines = outputs.daa_summary_lines(d, ("5", "10", "15"))
    assert lines[0].endswith("median alert lead n/a")
    assert lines[1].split()[2:] == ["0.0100", "n/a", "n/a"]
