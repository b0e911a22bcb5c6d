"""Wind and turbulence through JSBSim's own atmosphere, and the kinematic truth's steady wind."""

import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch, engine
from cosim.scenario import resolve
from cosim.truth import environment
from cosim.truth import jsbsim as jsbsim_truth
from cosim.truth.aircraft import FT, Aircraft, Geodetic

WEST_WIND = ["uav.maneuvers=[]", "environment.wind_speed_mps=10", "environment.wind_from_deg=270"]
ORIGIN = Geodetic(math.radians(58.41), math.radians(15.62), 0.0)


def encounter(name, *overrides, run=0, seed=1):
    return engine.simulate(resolve(name, list(overrides)), batch.run_seed(seed, run))


def test_wind_vector_is_meteorological():
    w = environment.wind_ned({"wind_speed_mps": 10.0, "wind_from_deg": 270.0})
    np.testing.assert_allclose(w, [0.0, 10.0, 0.0], atol=1e-12)  # from the west: blows east
    w = environment.wind_ned({"wind_speed_mps": 4.0, "wind_from_deg": 45.0})
    np.testing.assert_allclose(w, [-4 / math.sqrt(2), -4 / math.sqrt(2), 0.0], atol=1e-12)


@pytest.mark.parametrize("name", ["jsbsim-A", "thesis-A"])
def test_a_west_wind_drifts_the_ground_track_east(name):
    """The UAV flies north at 50 m/s through the air: in a 10 m/s west wind its ground track
    drifts east at 10 m/s while its heading (the body's yaw) stays north and, with JSBSim, its
    true airspeed stays 50 m/s. Its velocity through the air is unchanged."""
    calm = encounter(name, "uav.maneuvers=[]")
    e = encounter(name, *WEST_WIND)
    drift = (e.uav_position[-1] - e.uav_position[0]) / e.t[-1]
    assert drift[1] == pytest.approx(10.0, abs=1.0)
    assert drift[0] == pytest.approx(50.0, abs=1.0)
    assert np.abs(np.degrees(e.uav_attitude[:, 2])).max() < 0.5
    np.testing.assert_allclose(e.uav_velocity[:, 1] - calm.uav_velocity[:, 1], 10.0, atol=1.0)
    if name == "jsbsim-A":
        np.testing.assert_allclose(e.columns["uav_airspeed_mps"], 50.0, atol=0.2)
        # the intruder is carried by the same wind: the relative geometry is the calm one
        rel, rel0 = e.target_position - e.uav_position, calm.target_position - calm.uav_position
        assert np.abs(rel - rel0).max() < 10.0


def test_wind_is_set_in_the_trimmed_aircraft_not_before_the_trim():
    """JSBSim's initial condition takes a wind as airspeed - ground velocity while its flight
    model takes airspeed = ground velocity - wind: an aircraft given its wind through ic/vw-*
    before the trim would fly another airspeed. Ours flies its trimmed airspeed and heading,
    and its ground velocity is exactly air velocity + wind."""
    wind = np.array([3.0, -8.0, 0.0])
    a = Aircraft("c172x", origin=ORIGIN, airspeed_mps=50.0, heading_rad=math.radians(30.0),
                 start_ned_m=(0.0, 0.0, -1500.0), wind_ned_mps=wind)
    s = a.state()
    air = 50.0 * np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0)), 0.0])
    np.testing.assert_allclose([s.v_north_mps, s.v_east_mps], (air + wind)[:2], atol=0.01)
    assert s.airspeed_mps == pytest.approx(50.0, abs=1e-3)
    assert math.degrees(s.yaw_rad) == pytest.approx(30.0, abs=1e-6)
    assert a.get("atmosphere/wind-north-fps") * FT == pytest.approx(wind[0], abs=1e-9)
    assert a.get("atmosphere/wind-east-fps") * FT == pytest.approx(wind[1], abs=1e-9)
    a.run_for(10.0)  # straight and level: no turn wound up by the wind's track change
    assert math.degrees(a.state().yaw_rad) == pytest.approx(30.0, abs=0.5)


def test_turbulence_levels_are_jsbsims_milspec_ones():
    """MIL-F-8785C: light/moderate/severe = probability-of-exceedance curves 3/4/6 and 15, 30,
    45 kt at 20 ft (JSBSim's FGWinds documentation)."""
    assert {k: v[0] for k, v in environment.TURBULENCE_LEVELS.items()} == {
        "light": 3, "moderate": 4, "severe": 6}
    assert environment.TURBULENCE_LEVELS["moderate"][1] / FT == pytest.approx(50.6, abs=0.1)
    sig = [environment.dryden_sigmas({"turbulence": t}, 1500.0)[0]
           for t in ("light", "moderate", "severe")]
    np.testing.assert_allclose(sig, [2.19, 3.18, 7.07], atol=0.01)


def test_jsbsim_gusts_have_the_milspec_intensity_and_follow_the_seed():
    """Moderate turbulence at 1500 m: the gust velocities JSBSim produces (4 seeds x 60 s of a
    c172x, north, east and down pooled) have the MIL-F-8785C sigma of 3.18 m/s within 25 %
    (light would be 2.19, severe 7.07). The same seed gives the same gusts, another seed
    other gusts."""
    env = {"turbulence": "moderate"}

    def gusts(seed, seconds):
        a = Aircraft("c172x", origin=ORIGIN, airspeed_mps=50.0, start_ned_m=(0.0, 0.0, -1500.0))
        environment.set_turbulence(a, env, seed)
        out = []
        for _ in range(int(seconds * 120)):
            a.step()
            out.append([a.get(f"atmosphere/turb-{k}-fps") * FT for k in ("north", "east",
                                                                           "down")])
        return np.array(out)

    runs = [gusts(seed, 60.0) for seed in (11, 12, 13, 14)]
    sigma = np.sqrt(np.mean(np.concatenate(runs)[:, :] ** 2))
    # 3.18 m/s: MIL-F-8785C Fig. 7, curve 10^-3, at 4921 ft (10.6 ft/s at 3750 ft, 10.1 at
    # 7500 ft, interpolated), by hand
    assert sigma == pytest.approx(10.44 * FT, rel=0.25)
    np.testing.assert_array_equal(gusts(11, 2.0), runs[0][:240])
    assert not np.allclose(runs[0][:240], runs[1][:240])


def test_turbulent_batches_are_deterministic_and_runs_fly_different_air(tmp_path):
    """The same seed gives the same runs.parquet bytes with 1 and 2 workers; two runs of a
    batch fly different trajectories; the calm flight of the same scenario is another."""
    args = ["batch", "jsbsim-A", "--runs", "4", "--seed", "5", "--set",
            'environment.turbulence="moderate"']
    for w in ("1", "2"):
        assert main([*args, "--out", str(tmp_path / w), "--workers", w]) == 0
    assert (tmp_path / "1" / "runs.parquet").read_bytes() == \
        (tmp_path / "2" / "runs.parquet").read_bytes()
    t = pq.read_table(tmp_path / "1" / "runs.parquet", columns=["run", "uav_altitude_m"])
    run, alt = (t.column(k).to_numpy() for k in ("run", "uav_altitude_m"))
    alt = [alt[run == r] for r in range(4)]
    assert min(np.abs(alt[i] - alt[j]).max() for i in range(4) for j in range(i)) > 0.5
    facts = pq.read_table(tmp_path / "1" / "run_facts.parquet")
    assert len(set(facts.column("turbulence_seed_uav").to_pylist())) == 4


def test_moderate_turbulence_is_held_by_the_autopilot():
    """Straight and level for 25 s: calm, the UAV holds 1500 m and 50 m/s to within 0.1 m and
    0.1 m/s; in moderate turbulence its errors grow (rms a few metres and about the gusts'
    3.2 m/s) but stay bounded (no divergence), and its aileron, elevator and rudder stay
    inside their travel. (The throttle does saturate: holding airspeed in 3 m/s gusts needs
    more power than the c172x has above its trim; docs/realism.md.)"""
    calm = encounter("jsbsim-A", "uav.maneuvers=[]").columns
    assert np.abs(calm["uav_altitude_m"] - 1500.0).max() < 0.1
    assert np.abs(calm["uav_airspeed_mps"] - 50.0).max() < 0.1
    for run in range(2):
        c = encounter("jsbsim-A", "uav.maneuvers=[]", 'environment.turbulence="moderate"',
                      run=run).columns
        alt, vt = c["uav_altitude_m"] - 1500.0, c["uav_airspeed_mps"] - 50.0
        assert 0.5 < np.sqrt(np.mean(alt ** 2)) < 15.0 and np.abs(alt).max() < 30.0
        assert 0.5 < np.sqrt(np.mean(vt ** 2)) < 6.0 and np.abs(vt).max() < 15.0
        for k in ("aileron", "elevator", "rudder"):
            assert np.abs(c[f"uav_{k}_cmd_norm"]).max() < 0.95
        assert np.abs(np.degrees(c["uav_roll_rad"])).max() < 15.0


def test_the_flight_cache_keys_on_the_air_and_the_seed():
    """A calm flight is never reused for a turbulent one, a turbulent flight needs its seeds,
    and two seeds give two flights."""
    calm = resolve("jsbsim-A")
    windy = resolve("jsbsim-A", ["environment.wind_speed_mps=5"])
    turb = resolve("jsbsim-A", ['environment.turbulence="light"'])
    keys = {jsbsim_truth._truth_key(calm), jsbsim_truth._truth_key(windy),
            jsbsim_truth._truth_key(turb, (1, 2)), jsbsim_truth._truth_key(turb, (1, 3))}
    assert len(keys) == 4
    assert jsbsim_truth._truth_key(calm, (1, 2)) == jsbsim_truth._truth_key(calm)
    with pytest.raises(ValueError, match="turbulence seeds"):
        jsbsim_truth.fly(turb)
