"""daa-uncor: the risk set on the encounter model, in daa-risk's DAA world, with the tool's
defaults; the [traffic] keys checked in one line naming the key."""

from __future__ import annotations

import pytest

from cosim.scenario import ScenarioError, resolve


def test_daa_uncor_is_the_risk_set_on_the_model_in_the_daa_world():
    sc, risk = resolve("daa-uncor"), resolve("daa-risk")
    assert sc["geometry"]["kind"] == "uncor" and sc["truth"] == "jsbsim"
    assert sc["weight"]["relative_speed"] is True
    own = ("wind_speed_mps", "wind_from_deg", "filter")
    for table in ("environment", "sensor", "tracker", "daa"):  # daa-risk's world ...
        assert {k: v for k, v in sc[table].items() if k not in own} == \
            {k: v for k, v in risk[table].items() if k not in own}, table
    # ... but a bank of IMMs inside the mixture: the model's intruders turn and climb
    assert (sc["tracker"]["filter"], risk["tracker"]["filter"]) == ("imm", "msc-ekf")
    assert sc["sample"] == {k: v for k, v in risk["sample"].items() if k.startswith(
        "environment.")}  # ... with its wind drawn as daa-risk's
    assert sc["daa"]["avoid"] == "turn"  # the closed loop on
    tr = sc["traffic"]  # the tool's defaults (Example_Inputs/UncorVsUncor.ini)
    assert (tr["t_cpa_s"], tr["duration_s"], sc["duration_s"]) == (150.0, 180.0, 180.0)
    assert (tr["min_initial_horizontal_nm"], tr["min_initial_vertical_ft"]) == (1.5, 800.0)
    assert tr["vmd_edges_ft"] == [-1500, -500, -100, 0, 100, 500, 1500]
    assert tr["vmd_proportions"] == [1 / 2, 1 / 1.5, 1, 1, 1 / 1.5, 1 / 2]
    assert tr["hmd_edges_ft"] == [-18240, -1500, -500, 0, 500, 1500, 18240]
    assert tr["hmd_proportions"] == [1 / 1.5, 1 / 1.25, 1, 1, 1 / 1.25, 1 / 1.5]
    assert (tr["geographic_domain"], tr["airspace_class"], tr["ownship"]) == (1, 4, "plan")
    # the UAV's S-turn 35 s before the closest approach, as daa-risk's (5 s into 40 s)
    (turn,) = sc["uav"]["maneuvers"]
    assert turn["start_s"] == tr["t_cpa_s"] - 35.0
    (r_turn,) = risk["uav"]["maneuvers"]
    assert r_turn["start_s"] == risk["geometry"]["t_cpa_s"] - 35.0


@pytest.mark.parametrize("override, message", [
    ("traffic.prior=-1", r"^traffic.prior: got -1.0; allowed: a number in \[0, 1e\+09\]$"),
    ("traffic.hmd_edges_ft=[0.0, 0.0]", r"^traffic.hmd_edges_ft: got \[0.0, 0.0\]; allowed: "
     r"strictly increasing bin edges$"),
    ("traffic.intruder_speed_kt=[300.0, 30.0]", r"^traffic.intruder_speed_kt: got \[300.0, "
     r"30.0\]; allowed: \[lo, hi\] with lo < hi"),
    ("traffic.geographic_domain=1.5", r"^traffic.geographic_domain: got 1.5; allowed: an "
     r"integer in \[0, 64\]$"),
    ("traffic.t_cpa_s=180", r"^traffic.t_cpa_s: got 180 with duration_s 180; allowed: a "
     r"closest approach before the encounter ends$"),
    ("geometry.kind=\"uncorrelated\"", r"^geometry.kind: got 'uncorrelated'; allowed: 'start' "
     r"\| 'cpa' \| 'uncor'$"),
])
def test_traffic_keys_are_checked_in_one_line(override, message):
    with pytest.raises(ScenarioError, match=message):
        resolve("daa-uncor", [override])
