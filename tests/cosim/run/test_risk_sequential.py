"""Staged risk studies: the adaptive proposal's weighted estimates against plain Monte Carlo on
a set where NMACs are frequent enough to count directly; a study to a target half-width stops
at the same run with one worker or two, killed and resumed, to the same bytes; its blocks'
proposals and draws."""

import json
import math
import os
import signal

import numpy as np
import pytest

from cosim.run import batch, proposal, risk_study, risk_summary
from cosim.scenario import resolve
from cosim.scenario.sampling import draw
from tests.cosim.faults import cosim_popen, cosim_run, kill_quietly, wait_for

# Kinematic encounters, 9 s, 5 Hz, straight flights passing within 300 m and 40 m: about 4 in
# 10 are NMACs unmitigated; the UAV avoids on a track started from the truth, 7 s before the
# closest approach, and fails about one NMAC in three (with 16 s it fails none: the test of the
# weights on the mitigated arm would be 0 against 0)
FREQUENT = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=7", "duration_s=9", "uav.maneuvers=[]",
            "tracker.initial_guess=\"truth\"", "daa.avoid=\"turn\"", "daa.samples=8",
            "daa.avoid_turn_rate_dps=4", "sensor.rate_hz=5", "uav.process_noise_mps2=0",
            "target.process_noise_mps2=0",
            'sample={"geometry.hmd_m" = {dist = "uniform", low = -300.0, high = 300.0}, '
            '"geometry.vmd_m" = {dist = "uniform", low = -40.0, high = 40.0}, '
            '"geometry.relative_heading_deg" = {dist = "uniform", low = 120.0, high = 240.0}}']
RUNS = 200


def weighted_mean(x, w):
    """The importance-sampling mean sum(w x) / N, unbiased for the nominal mean whatever the
    proposal, and its standard error (plain: w = 1, the sample mean)."""
    wx = np.asarray(w, float) * np.asarray(x, float)
    return wx.mean(), wx.std(ddof=1) / math.sqrt(wx.size)


def test_the_adaptive_proposals_weighted_estimates_are_plain_monte_carlos(tmp_path):
    sc = resolve("thesis-C", FREQUENT)
    plain = {}
    for arm in ("unmitigated", "tracker"):  # the nominal drawn directly: every weight 1
        batch.run_batch_to_dir(sc, RUNS, 101, tmp_path / f"plain-{arm}", workers=1, arm=arm)
        plain[arm] = risk_summary.read_arm(tmp_path / f"plain-{arm}")
    assert not plain["unmitigated"]["failed"] and not plain["tracker"]["failed"]
    assert np.all(plain["unmitigated"]["weight"] == 1.0)
    study = risk_study.Study(sc, 202, runs=RUNS, proposal="adaptive", block_runs=50)
    doc = risk_study.run_study(study, tmp_path / "adaptive", workers=1)
    blocks = doc["study"]["blocks"]
    assert [b["proposal"]["adapted"] for b in blocks] == [False, True, True, True]
    cols = {arm: risk_summary.concatenate([risk_summary.read_arm(
        risk_study.block_folder(tmp_path / "adaptive", b["block"], arm), b["first_run"],
        proposal.ADAPTED_KEYS) for b in blocks]) for arm in ("unmitigated", "tracker")}
    assert doc["study"]["pilot_runs"] == 50 and doc["runs"]["in_estimate"] == RUNS - 50
    est = cols["unmitigated"]["run"] >= 50  # the pilot block fits the proposal only
    cols = {arm: {k: v[est] for k, v in c.items() if k != "failed"} for arm, c in cols.items()}
    w = cols["unmitigated"]["weight"]
    n, m = cols["unmitigated"]["nmac"], cols["tracker"]["nmac"]
    figures = {}
    for name, plain_x, x in (("p_nmac unmitigated", plain["unmitigated"]["nmac"], n),
                             ("p_nmac tracker", plain["tracker"]["nmac"], m)):
        figures[name] = (weighted_mean(plain_x, np.ones(RUNS)), weighted_mean(x, w))
    r_plain = plain["tracker"]["nmac"].sum() / plain["unmitigated"]["nmac"].sum()
    from tracker import risk_ratio

    se_plain = risk_ratio.analytic_se(plain["tracker"]["nmac"], plain["unmitigated"]["nmac"],
                                      np.ones(RUNS))
    r = doc["risk_ratio"]["tracker"]
    figures["risk ratio"] = ((r_plain, se_plain), (r["value"], r["se"]))
    text = "; ".join(f"{k}: plain {a:.4f} +- {sa:.4f}, adaptive {b:.4f} +- {sb:.4f}"
                     for k, ((a, sa), (b, sb)) in figures.items())
    for (a, sa), (b, sb) in figures.values():
        assert abs(a - b) <= 3.0 * math.hypot(sa, sb), text
    # the adapted blocks draw the NMAC cylinder more often than the nominal does
    h, v = cols["unmitigated"]["drawn:geometry.hmd_m"], cols["unmitigated"]["drawn:geometry.vmd_m"]
    inside = (np.abs(h) < 152.4) & (np.abs(v) < 30.48)
    assert inside.mean() > 0.55 > 152.4 / 300 * 30.48 / 40, text
    print(text)


def test_a_blocks_weights_are_nominal_over_its_own_proposal():
    """Draws of an adapted block's scenario (the sampler the study's runs use), weighted as the
    runs are (engine.run_weight): each key's weighted bin shares are the nominal's."""
    from cosim.run import engine
    from cosim.truth import cpa

    sc = resolve("thesis-C", FREQUENT)
    rng = np.random.default_rng(7)
    k = 400
    drawn0 = {key: rng.uniform(-30, 30, k) for key in proposal.ADAPTED_KEYS}
    drawn0["geometry.relative_heading_deg"] = rng.uniform(120, 240, k)
    n = (np.abs(drawn0["geometry.hmd_m"]) < 20)
    none = np.zeros(k, bool)
    adapted, how = proposal.fit(sc, drawn0, none, n, none, n, np.ones(k))
    assert how["adapted"]
    gen = np.random.default_rng(11)
    x, w = [], []
    for _ in range(4000):
        run, d = draw(adapted, adapted["sample"], gen)
        w.append(engine.run_weight(adapted, cpa.with_start_geometry(run), d))
        x.append([d[key] for key in proposal.ADAPTED_KEYS])
    x, w = np.array(x), np.array(w)
    for j, (lo, hi) in enumerate(((-300, 300), (-40, 40), (120, 240))):
        for a, b in ((lo, lo + 0.1 * (hi - lo)), (lo + 0.45 * (hi - lo), lo + 0.55 * (hi - lo))):
            share, se = weighted_mean((x[:, j] >= a) & (x[:, j] < b), w)
            assert abs(share - 0.1) < 4 * se, (j, a, b, share, se)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "ref"
    rc, stdout, err = cosim_run("risk", "thesis-C", *ARGS, "--out", out, "--workers", "1",
                                *sets())
    assert rc == 0, err
    return out, stdout


ARGS = ["--target-halfwidth", "0.15", "--max-runs", "400", "--block-runs", "20", "--seed", "3"]


def sets():
    return sum((["--set", s] for s in FREQUENT), [])


def test_a_study_to_a_target_halfwidth_stops_there_and_says_why(reference):
    out, stdout = reference
    doc = json.loads((out / "risk.json").read_text())
    s = doc["study"]
    assert s["kind"] == "sequential" and s["proposal"] == "adaptive"
    assert s["stopped"]["reason"] == "target" and s["stopped"]["halfwidth"] <= 0.15
    assert doc["runs"]["flown"] == s["flown"] == sum(b["runs"] for b in s["blocks"]) < 400
    lo, hi = doc["risk_ratio"]["tracker"]["ci95"]
    if hi > lo:  # the interval's half-width
        assert (hi - lo) / 2 == pytest.approx(s["stopped"]["halfwidth"])
    else:  # no mitigated NMAC: the bootstrap's [0, 0], the rule of three's half-width read
        assert lo == hi == 0.0 and s["stopped"]["halfwidth"] > 0
    # the block before the last did not meet the target: the study stopped at the first one
    blocks = [line for line in stdout.splitlines() if line.startswith("cosim risk: block ")]
    assert len(blocks) == len(s["blocks"]) and "<= 0.15" in blocks[-1]
    assert "> 0.15" in blocks[-2] or "the rule waits for" in blocks[-2]
    assert f"study: stopped after {s['flown']} encounters" in stdout
    assert [b["first_run"] for b in s["blocks"]] == [20 * i for i in range(len(s["blocks"]))]


def test_the_stopping_point_and_bytes_do_not_depend_on_workers_or_a_kill(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "cut"
    proc = cosim_popen("risk", "thesis-C", *ARGS, "--out", out, "--workers", "1", *sets())
    try:
        wait_for(lambda: (risk_study.block_folder(out, 1, "tracker") / "metrics.json").exists(),
                 "the second block's tracker arm", proc)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        kill_quietly(proc)
    assert not (out / "risk.json").exists()
    rc, _, err = cosim_run("risk", "--resume", out, "--workers", "2")
    assert rc == 0, err
    assert (out / "risk.json").read_bytes() == (ref / "risk.json").read_bytes()
    doc = json.loads((ref / "risk.json").read_text())
    for b in doc["study"]["blocks"]:
        for arm in risk_study.ARMS:
            a = risk_study.block_folder(out, b["block"], arm) / "run_facts.parquet"
            assert a.read_bytes() == (risk_study.block_folder(ref, b["block"], arm)
                                      / "run_facts.parquet").read_bytes()


def test_risk_proposals_script_quick(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    res = subprocess.run([sys.executable, str(root / "scripts" / "risk_proposals.py"),
                          "--quick", "--workers", "1", "--work", str(tmp_path),
                          "--set", "geometry.t_cpa_s=10", "--set", "duration_s=12"],
                         capture_output=True, text=True, timeout=900, cwd=root)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("daa-risk-analog: to a half-width of 0.3 within 20 encounters")
    flown = {}
    for p in ("scenario", "adaptive"):
        line = next(x for x in lines if x.startswith(f"proposal {p}: "))
        flown[p] = int(line.split()[2])
        assert "risk ratio tracker " in line and 10 <= flown[p] <= 20
        assert json.loads((tmp_path / p / "risk.json").read_text())["study"]["proposal"] == p
    assert lines[-1] == (f"adaptive / scenario encounters: {flown['adaptive']} / "
                         f"{flown['scenario']} = {flown['adaptive'] / flown['scenario']:.3f}")
