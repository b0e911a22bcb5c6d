"""daa-uncor flown (docs/traffic.md, "The flight"): a run flies the encounter ``cosim
encounters`` writes for its seed, with its weight, the intruder's airframe and clipped seconds
in its facts, and passes the UAV where the drawn geometry puts it."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq

from cosim.cli import main
from cosim.run.encounters import run_encounter
from cosim.scenario import resolve

SHORT = ["traffic.t_cpa_s=40", "traffic.duration_s=50", "duration_s=50"]


def sets(*pairs):
    return [x for p in pairs for x in ("--set", p)]


def test_a_daa_uncor_run_flies_its_encounter(tmp_path, model_file):
    keys = [f'traffic.model_file="{model_file}"', *SHORT]
    out = tmp_path / "run"
    assert main(["run", "daa-uncor", "--seed", "3", "--out", str(out), *sets(*keys)]) == 0
    facts = json.loads((out / "summary.json").read_text())
    drawn = run_encounter(resolve("daa-uncor", keys), 3, 0)
    assert facts["weight"] == drawn.weight  # the encounter cosim encounters writes
    assert facts["intruder_airframe"] in ("c172x", "t6texan2")
    assert facts["intruder_clipped_share"] == facts["intruder_clipped_s"] / 50
    assert facts["intruder_clipped_s"] >= max(facts[f"intruder_clipped_{k}_s"] for k in
                                              ("speed", "climb", "turn"))
    # at the drawn closest approach, the intruder where the encounter puts it relative to
    # the UAV (both carried by the same wind; turbulence and the UAV's own flight between)
    t = pq.read_table(out / "run.parquet").to_pydict()
    k = int(np.argmin(np.abs(np.asarray(t["t_s"]) - 40.0)))
    flown = np.array([t[f"target_{a}_m"][k] - t[f"uav_{a}_m"][k] for a in ("north", "east")])
    enc = drawn.encounter
    rel = np.array([enc.intruder.north_m[40] - enc.ownship.north_m[40],
                    enc.intruder.east_m[40] - enc.ownship.east_m[40]])
    assert np.linalg.norm(flown - rel) < 60.0, (flown, rel)
    dh = -(t["target_down_m"][k] - t["uav_down_m"][k])
    assert abs(dh - (enc.intruder.altitude_m[40] - enc.ownship.altitude_m[40])) < 15.0
