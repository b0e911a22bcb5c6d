import pytest

from cosim.scenario import DEFAULTS, ScenarioError, builtin_names, parse_override, resolve


def test_builtins_resolve_with_the_thesis_geometry_and_the_product_tracker():
    assert builtin_names() == ["daa-crossing", "daa-head-on", "daa-overtake", "daa-random",
                               "daa-risk", "daa-risk-rear", "daa-uncor", "jsbsim-A", "jsbsim-B",
                               "jsbsim-C", "jsbsim-D", "thesis-A", "thesis-B", "thesis-C",
                               "thesis-D"]
    for name in builtin_names():
        if name.startswith("daa-"):
            continue  # the DAA world: test_daa_builtins_are_the_documented_world
        sc = resolve(name)
        assert sc["name"] == name
        assert sc["duration_s"] == 25.0
        assert sc["truth"] == ("jsbsim" if name.startswith("jsbsim") else "kinematic")
        assert sc["uav"]["maneuvers"] == [{"kind": "s-turn", "start_s": 5.0, "duration_s": 4.0,
                                           "direction": "right", "rate_dps": 4.0}]
        assert sc["target"]["maneuvers"] == []
        assert sc["daa"]["avoid"] == "off"  # thesis-* and jsbsim-* only report
        t = sc["tracker"]
        # the worlds' stated settings: the target in view from 3 km; the thesis's filter
        # process noise on its kinematic truth, calm air's 3e-3 on JSBSim's
        assert (t["filter"], t["initial_guess"], t["prior_range_m"], t["sigma_q_mps2"]) == (
            "msc-ekf", "bearings", [500.0, 5000.0],
            3e-3 if name.startswith("jsbsim") else 1e-4)
        # the thesis's intruder flies 100 m/s: the prior its world states covers it
        assert t["prior_speed_mps"] == [20.0, 120.0]
    for name in ("thesis-B", "jsbsim-B"):
        g = resolve(name)["geometry"]
        assert (g["az0_deg"], g["el0_deg"], g["alpha_deg"], g["beta_deg"]) == (-30, 0, 5, 0)


def test_daa_builtins_are_the_documented_world():
    """JSBSim truth in moderate turbulence and a 5-10 m/s wind, the SC-228 camera (1 mrad at
    10 Hz, 2.5 NM), a good GNSS/INS, CPA geometry, and their measured tracker settings."""
    for name in ("daa-head-on", "daa-crossing", "daa-overtake", "daa-random", "daa-risk"):
        sc = resolve(name)
        assert sc["name"] == name and sc["truth"] == "jsbsim"
        # daa-random scores alerting on the flights they warn of: open loop by default
        assert sc["daa"]["avoid"] == ("off" if name == "daa-random" else "turn")
        assert sc["daa"]["avoid_turn_rate_dps"] == 3.0
        assert sc["geometry"]["kind"] == "cpa"
        assert sc["environment"]["turbulence"] == "moderate"
        assert 5.0 <= sc["environment"]["wind_speed_mps"] <= 10.0 or "sample" in sc and \
            "environment.wind_speed_mps" in sc["sample"]
        s = sc["sensor"]
        assert (s["rate_hz"], s["sigma_az_mrad"], s["sigma_el_mrad"], s["detection_range_m"]) \
            == (10.0, 1.0, 1.0, 4630.0)
        assert sc["uav"]["nav_position_bias_sigma_m"] > 0 and sc["tracker"]["p_init"] == "P1"
    assert set(resolve("daa-random")["sample"]) >= {
        "geometry.t_cpa_s", "geometry.hmd_m", "geometry.vmd_m", "geometry.relative_heading_deg",
        "geometry.target_speed_mps", "environment.wind_speed_mps", "environment.wind_from_deg"}
    risk = resolve("daa-risk")["sample"]
    assert risk["geometry.relative_heading_deg"] == {"dist": "uniform", "low": -180.0,
                                                      "high": 180.0}
    assert [round(e / 0.3048) for e in risk["geometry.hmd_m"]["edges"]] == [
        -18228, -1500, -500, 500, 1500, 18228]  # ft: +-500, +-1500 and 3 NM
    assert [round(e / 0.3048) for e in risk["geometry.vmd_m"]["edges"]] == [
        -1500, -500, -100, 100, 500, 1500]


@pytest.mark.parametrize("override, message", [
    ("daa.well_clear=\"do365\"", "modified tau"),
    ("daa.enabled=false", "daa.enabled = true"),
    ("sensor.timestamp_bias_s=0.2", "one frame"),
    ("daa.avoid=\"swerve\"", "'off' | 'turn'"),
])
def test_avoidance_needs_what_the_closed_loop_uses(override, message):
    with pytest.raises(ScenarioError, match=message):
        resolve("daa-head-on", [override])


def test_without_avoidance_those_settings_stay_allowed():
    for override in ("daa.well_clear=\"do365\"", "daa.enabled=false",
                     "sensor.timestamp_bias_s=0.2"):
        resolve("daa-head-on", ["daa.avoid=\"off\"", override])


def test_overrides():
    sc = resolve("thesis-A", ["tracker.filter=\"imm\"", "geometry.range_m=2000",
                              "tracker.likelihood=innovation",
                              "uav.maneuvers=[{kind=\"ct\", start_s=1, duration_s=2, "
                              "direction=\"left\", rate_dps=3}]"])
    assert sc["tracker"]["filter"] == "imm" and sc["tracker"]["likelihood"] == "innovation"
    assert sc["geometry"]["range_m"] == 2000.0 and isinstance(sc["geometry"]["range_m"], float)
    assert len(sc["uav"]["maneuvers"]) == 1 and sc["uav"]["maneuvers"][0]["kind"] == "ct"
    assert DEFAULTS["tracker"]["filter"] == "msc-ekf"  # defaults untouched


def test_user_file_over_defaults(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('duration_s = 16\n[geometry]\naz0_deg = 10\n[[target.maneuvers]]\n'
                 'kind = "rate-table"\ntimes_s = [8, 9, 10]\nrates_dps = [5, -5]\n')
    sc = resolve(str(p))
    assert sc["name"] == "mine" and sc["duration_s"] == 16.0
    assert sc["geometry"]["az0_deg"] == 10.0 and sc["geometry"]["range_m"] == 3000.0
    assert sc["target"]["maneuvers"][0]["rates_dps"] == [5.0, -5.0]


@pytest.mark.parametrize("override, message", [
    ("geometry.range_m=-1", r"^geometry.range_m: got -1.0; allowed: a number in \(0, 1e\+06\]$"),
    ("sensor.fov_az_deg=200", r"^sensor.fov_az_deg: got 200.0; allowed: a number in \(0, 180\]"),
    ("sensor.rate_hz=0", r"^sensor.rate_hz: got 0.0; allowed"),
    ("uav.maneuvers=[{kind=\"s-turn\", start_s=1, duration_s=4, rate_dps=4}]",
     r"^uav.maneuvers\[0\].direction: missing"),
    ("uav.maneuvers=[{kind=\"s-turn\", start_s=1, duration_s=4, rate_dps=4, direction=\"up\"}]",
     r"^uav.maneuvers\[0\].direction: got 'up'; allowed: 'left' \| 'right'$"),
    ("tracker.filtr=\"imm\"", r"^tracker.filtr: unknown key; did you mean tracker.filter\?; "
                                r"allowed here: filter, "),
    ("tracker.filter=\"ukf\"", r"^tracker.filter: got 'ukf'; allowed: 'msc-ekf' \| 'imm'$"),
    ("duration_s=\"long\"", r"^duration_s: got 'long'; allowed: a number"),
    ("tracker.random_initial_errors=1", r"^tracker.random_initial_errors: got 1; allowed: true"),
    ("truth=\"flightgear\"", r"^truth: got 'flightgear'; allowed: 'kinematic' \| 'jsbsim'$"),
    ("uav.aircraft=\"f16\"", r"^uav.aircraft: got 'f16'; allowed: 'c172x' \| 't6texan2'$"),
    ("geometry=3", r"^geometry: allowed: a table"),
    ("nosuch.key=3", r"^nosuch: unknown table"),
])
def test_bad_values_name_the_key_and_what_is_allowed(override, message):
    with pytest.raises(ScenarioError, match=message) as info:
        resolve("thesis-A", [override])
    assert "\n" not in str(info.value)


def test_jsbsim_truth_needs_a_sample_rate_dividing_120_hz():
    assert resolve("jsbsim-A", ["sensor.rate_hz=20"])["sensor"]["rate_hz"] == 20.0
    with pytest.raises(ScenarioError, match=r"^sensor.rate_hz: got 7; allowed with truth"):
        resolve("jsbsim-A", ["sensor.rate_hz=7"])
    assert resolve("thesis-A", ["sensor.rate_hz=7"])["sensor"]["rate_hz"] == 7.0  # kinematic


def test_overlapping_maneuvers_and_bad_tables_are_refused():
    with pytest.raises(ScenarioError, match=r"uav.maneuvers\[1\]: starts at 3 s, inside"):
        resolve("thesis-A", ["uav.maneuvers=[{kind=\"ct\", start_s=1, duration_s=5, "
                             "direction=\"left\", rate_dps=4}, {kind=\"cv\", start_s=3, "
                             "duration_s=1}]"])
    with pytest.raises(ScenarioError, match=r"rates_dps: got 1 rates for 3 times"):
        resolve("thesis-A", ["target.maneuvers=[{kind=\"rate-table\", times_s=[1, 2, 3], "
                             "rates_dps=[4]}]"])
    with pytest.raises(ScenarioError, match=r"neither a built-in"):
        resolve("thesis-Z")


def test_parse_override_forms():
    assert parse_override("a.b=3") == (["a", "b"], 3)
    assert parse_override("a.b=imm") == (["a", "b"], "imm")  # the shell ate the quotes
    assert parse_override("a=[1, 2]") == (["a"], [1, 2])
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        parse_override("novalue")
    with pytest.raises(ScenarioError, match="not a TOML value"):
        parse_override("a=[1, ")


def test_the_scenario_tracker_defaults_are_the_apis():
    """One source: a scenario that sets no tracker key runs TrackerConfig's defaults, whatever
    its world (kinematic or JSBSim truth, calm or turbulent)."""
    import dataclasses

    from cosim.run import engine
    from tracker.track import TrackerConfig

    api = TrackerConfig()
    # (the built-ins' own stated settings set back to the defaults: the rest is the API's)
    back = ["tracker.prior_speed_mps=[20.0, 90.0]", 'tracker.prior_range_m="auto"',
            f"tracker.sigma_q_mps2={api.sigma_q!r}"]
    for name, world in (("jsbsim-A", ['environment.turbulence="severe"']), ("thesis-A", [])):
        cfg = engine.tracker_config(resolve(name, back + world))
        for f in dataclasses.fields(TrackerConfig):
            want = getattr(api, f.name)
            got = getattr(cfg, f.name)
            if isinstance(want, str):  # pytest 9's approx takes numbers only
                assert got == want, f.name
            else:
                assert got == pytest.approx(want, rel=1e-12), f.name
