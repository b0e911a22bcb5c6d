"""``cosim encounters``: the sampled encounters written without flying them, read back and
checked against their geometry and their own histories; run i is the batch's run i; bad input
refused in one line (exit 2) with nothing written; run, batch and risk refuse to fly them."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.run.encounters import run_encounter
from cosim.scenario import resolve
from cosim.traffic.tracks import integrate

# MIT LL's uncor_1200code_v2p1.txt as cosim/traffic/data ships it
SHIPPED_SHA256 = "24704dd14e5ff5df0291fa3ded567322d4ec5aa1c7ad4ca64392bfe69e80c4ee"


def cosim(*args):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def read_tracks(path):
    rows = list(csv.DictReader(open(path)))
    out = {}
    for side in ("ownship", "intruder"):
        mine = [r for r in rows if r["aircraft"] == side]
        out[side] = {k: np.array([float(r[k]) for r in mine]) for k in mine[0] if k != "aircraft"}
    return out


def rk4(trk):
    """The aircraft's path from its histories alone, by RK4 at 50 ms (independent of
    traffic.tracks' quadrature)."""
    n, e = trk["north_m"][0], trk["east_m"][0]
    v, psi = trk["airspeed_mps"][0], math.radians(trk["heading_deg"][0])
    out_n, out_e = [n], [e]
    steps = 20
    for k in range(len(trk["t_s"]) - 1):
        a, hd = trk["acceleration_mps2"][k], trk["vertical_rate_mps"][k]
        w = math.radians(trk["turn_rate_dps"][k])

        def f(y, a=a, hd=hd, w=w):
            vh = math.sqrt(y[2] ** 2 - hd ** 2)
            return np.array([vh * math.cos(y[3]), vh * math.sin(y[3]), a, w])

        y, h = np.array([n, e, v, psi]), 1.0 / steps
        for _ in range(steps):
            k1 = f(y)
            k2 = f(y + h / 2 * k1)
            k3 = f(y + h / 2 * k2)
            k4 = f(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        n, e, v, psi = y
        out_n.append(n)
        out_e.append(e)
    return np.array(out_n), np.array(out_e)


def test_encounters_daa_uncor_5_runs_seed_1(tmp_path, model_file):
    out = tmp_path / "D"
    model = f'traffic.model_file="{model_file}"'
    res = cosim("encounters", "daa-uncor", "--runs", 5, "--seed", 1, "--out", out, "--set", model)
    assert res.returncode == 0, res.stderr
    assert "5 of 5 encounters" in res.stdout
    doc = json.loads((out / "encounters.json").read_text())
    assert doc["runs"] == doc["runs_ok"] == 5 and doc["failed"] == [] and doc["seed"] == 1
    assert doc["t_cpa_s"] == 150 and doc["duration_s"] == 180 and doc["ownship"] == "plan"
    assert abs(sum(doc["nominal_vmd_bin_shares"]) - 1) < 1e-12
    geometry = list(csv.DictReader(open(out / "geometry.csv")))
    assert [int(g["run"]) for g in geometry] == list(range(5))
    sc = resolve("daa-uncor", [model])
    for g in geometry:
        run = int(g["run"])
        tracks = read_tracks(out / "tracks" / f"run-{run:06d}.csv")
        own, intr = tracks["ownship"], tracks["intruder"]
        assert len(own["t_s"]) == len(intr["t_s"]) == 181
        k = int(float(g["t_cpa_s"]))
        assert k == 150
        # the drawn geometry at the closest approach
        dn, de = intr["north_m"][k] - own["north_m"][k], intr["east_m"][k] - own["east_m"][k]
        assert abs(math.hypot(dn, de) - abs(float(g["hmd_m"]))) < 1e-6
        assert abs(intr["altitude_m"][k] - own["altitude_m"][k] - float(g["vmd_m"])) < 1e-6
        assert abs(float(g["hmd_ft"]) * 0.3048 - float(g["hmd_m"])) < 1e-9
        assert float(g["weight"]) == pytest.approx(
            float(g["weight_hmd"]) * float(g["weight_vmd"]) * float(g["relative_speed_mps"]),
            rel=1e-12)
        # the histories, integrated, give the file's positions (ours and an independent RK4)
        for trk in (own, intr):
            again = integrate(trk["airspeed_mps"][0], math.radians(trk["heading_deg"][0]),
                              trk["north_m"][0], trk["east_m"][0], trk["altitude_m"][0],
                              trk["acceleration_mps2"][:-1], trk["vertical_rate_mps"][:-1],
                              np.radians(trk["turn_rate_dps"][:-1]))
            assert np.abs(again.north_m - trk["north_m"]).max() < 1e-6
            assert np.abs(again.altitude_m - trk["altitude_m"]).max() < 1e-6
            assert np.allclose(again.airspeed_mps, trk["airspeed_mps"], rtol=0, atol=1e-9)
            n, e = rk4(trk)
            assert np.abs(n - trk["north_m"]).max() < 1e-3 and np.abs(e - trk["east_m"]).max() \
                < 1e-3
        # the UAV on its plan, with daa-uncor's S-turn at 115-119 s
        assert own["heading_deg"][117] == pytest.approx(8.0) and own["altitude_m"][0] == 1500.0
        # run i is the batch's run i
        mine = run_encounter(sc, 1, run)
        assert mine.encounter.hmd_m == float(g["hmd_m"]) and mine.weight == float(g["weight"])
        assert np.array_equal(mine.encounter.intruder.north_m, intr["north_m"])
    # the same command again: the same bytes
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file() and
              not p.name.startswith(".")}
    res = cosim("encounters", "daa-uncor", "--runs", 5, "--seed", 1, "--out", out, "--set", model)
    assert res.returncode == 0, res.stderr
    after = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file() and
             not p.name.startswith(".")}
    assert before == after and len(before) == 8


@pytest.mark.parametrize("args,message", [
    (["encounters", "daa-risk", "--runs", "2", "--seed", "1"],
     "geometry.kind: got 'cpa'; allowed for cosim encounters: 'uncor'"),
    (["encounters", "daa-uncor", "--runs", "0", "--seed", "1"], "--runs: got 0"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "-1"], "--seed: allowed"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--set",
      'traffic.model_file="/nonexistent/uncor.txt"'], "traffic.model_file: '/nonexistent/"
                                                      "uncor.txt' is not a file"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--set",
      "traffic.vmd_proportions=[1.0, 2.0]"], "traffic.vmd_proportions: got 2 for 6 bins"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--set",
      "traffic.t_cpa_s=150.5"], "traffic.t_cpa_s: got 150.5; allowed: whole seconds"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--set",
      "traffic.ownship=\"both\""], "traffic.ownship: got 'both'; allowed: 'plan' | 'model'"),
    (["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--set",
      "traffic.duration_s=160"], "duration_s: got 180 with traffic.duration_s 160"),
])
def test_bad_input_is_refused_in_one_line_and_nothing_is_written(tmp_path, capsys, model_file,
                                                                 args, message):
    out = tmp_path / "never"
    sets = ["--set", f'traffic.model_file="{model_file}"'] if "model_file" not in str(args) \
        else []
    assert main([*args, "--out", str(out), *sets]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not out.exists()


def test_a_malformed_model_file_is_refused_in_one_line(tmp_path, capsys, model_file):
    bad = tmp_path / "bad.txt"
    bad.write_text(Path(model_file).read_text().replace("# r_transition", "# r_transitions"))
    assert main(["encounters", "daa-uncor", "--runs", "1", "--seed", "1", "--out",
                 str(tmp_path / "o"), "--set", f'traffic.model_file="{bad}"']) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"cosim encounters: error: {bad}: line 28: unknown section '# r_transitions'"
                   "; allowed: labels_initial, G_initial, r_initial, N_initial, "
                   "labels_transition, G_transition, r_transition, N_transition, boundaries, "
                   "resample_rates")


def test_auto_finds_the_model_where_mit_ll_s_tools_do(tmp_path, capsys, model_file,
                                                      monkeypatch):
    short = ["--set", "traffic.t_cpa_s=40", "--set", "traffic.duration_s=50", "--set",
             "duration_s=50"]
    # Without $AEM_DIR_BAYES: the model this package ships, MIT LL's file unchanged
    monkeypatch.delenv("AEM_DIR_BAYES", raising=False)
    assert main(["encounters", "daa-uncor", "--runs", "1", "--seed", "1", "--out",
                 str(tmp_path / "shipped"), *short]) == 0
    shipped = json.loads((tmp_path / "shipped" / "encounters.json").read_text())
    assert shipped["model_sha256"] == SHIPPED_SHA256
    # A folder without the model is one line
    monkeypatch.setenv("AEM_DIR_BAYES", str(tmp_path / "empty"))
    assert main(["encounters", "daa-uncor", "--runs", "1", "--seed", "1", "--out",
                 str(tmp_path / "a")]) == 2
    assert "traffic.model_file: \"auto\" found no" in capsys.readouterr().err
    root = tmp_path / "em-model-manned-bayes"
    (root / "model").mkdir(parents=True)
    (root / "model" / "uncor_1200code_v2p1.txt").write_text(Path(model_file).read_text())
    monkeypatch.setenv("AEM_DIR_BAYES", str(root))
    assert main(["encounters", "daa-uncor", "--runs", "1", "--seed", "1", "--out",
                 str(tmp_path / "b"), "--set", "traffic.t_cpa_s=40", "--set",
                 "traffic.duration_s=50", "--set", "duration_s=50"]) == 0
    assert (tmp_path / "b" / "tracks" / "run-000000.csv").exists()
    # another job's folder is refused, as every command's
    assert main(["encounters", "daa-uncor", "--runs", "2", "--seed", "1", "--out",
                 str(tmp_path / "b"), "--set", "traffic.t_cpa_s=40", "--set",
                 "traffic.duration_s=50", "--set", "duration_s=50"]) == 2
    assert "holds a cosim encounters already" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["run", "batch", "risk"])
@pytest.mark.parametrize("overrides, key", [
    (["truth=\"kinematic\"", "environment.turbulence=\"none\""], "truth: "),
    (["traffic.ownship=\"model\""], "traffic.ownship: ")])
def test_what_cannot_be_flown_yet_is_refused_in_one_line(tmp_path, capsys, command, overrides,
                                                          key, model_file):
    args = [command, "daa-uncor", "--out", str(tmp_path / "x"), "--seed", "1", "--set",
            f'traffic.model_file="{model_file}"']
    for o in overrides:
        args += ["--set", o]
    if command != "run":
        args += ["--runs", "2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and key in err and "allowed" in err, err
    assert not (tmp_path / "x").exists()
