"""The closed loop: the same draws as the open loop, the arms on the same noise, the command
reaching the autopilot, the turn flown to the lowest band's side and back, capture offsets
from the truth flown so far only."""

import math

import numpy as np
import pytest

from cosim.run import batch, closed_loop, engine
from cosim.scenario import resolve

# A head-on conflict with room to avoid: 6 km, closing 150 m/s, passing 60 m right
HEAD_ON = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=40", "geometry.hmd_m=60",
           "geometry.vmd_m=-10", "geometry.relative_heading_deg=180", "duration_s=80",
           "uav.maneuvers=[]"]


def loop(scenario, arm, runs=(0,), seed=3):
    return closed_loop.fly_chunk(scenario, [batch.run_seed(seed, r) for r in runs],
                                 list(runs), arm)


@pytest.mark.parametrize("extra", [[], ["sensor.timestamp_jitter_s=0.004",
                                        "sensor.misalignment_sigma_mrad=0.5",
                                        "uav.nav_attitude_noise_mrad=0.2",
                                        "uav.nav_position_bias_sigma_m=2",
                                        "uav.nav_velocity_sigma_mps=0.05",
                                        "sensor.detection_probability=0.9",
                                        "uav.process_noise_mps2=0.01"]])
def test_the_unmitigated_loop_is_the_open_loop(extra):
    """Guidance off, the loop draws and flies what engine.simulate and engine.track do: the
    same truth, bearings and track, bit for bit (capture offsets: the truth interpolated the
    open loop's way, to rounding)."""
    sc = resolve("thesis-A", ["duration_s=12", *extra])
    runs = (0, 1, 2)
    lr = loop(sc, "unmitigated", runs)
    encs = [engine.simulate(sc, batch.run_seed(3, r)) for r in runs]
    res = engine.track(sc, encs)
    exact = not extra
    for i, enc in enumerate(encs):
        got = lr.encounters[i]
        for name in ("uav_position", "uav_velocity", "uav_attitude", "target_position",
                     "target_velocity", "nav_attitude"):
            np.testing.assert_array_equal(getattr(got, name), getattr(enc, name), name)
        assert np.array_equal(got.valid, enc.valid)
        if exact:
            np.testing.assert_allclose(got.az, enc.az, rtol=0, atol=1e-14, equal_nan=True)
        else:
            np.testing.assert_allclose(got.az, enc.az, rtol=0, atol=1e-12, equal_nan=True)
        assert got.draws == enc.draws and got.drawn == enc.drawn
    if exact:
        np.testing.assert_allclose(lr.track.z, res.z, rtol=1e-9, equal_nan=True)
    else:
        np.testing.assert_allclose(lr.track.z, res.z, rtol=1e-6, equal_nan=True)
    assert lr.track.tracks == res.tracks


def test_the_unmitigated_jsbsim_loop_flies_the_open_loop_flight():
    sc = resolve("jsbsim-A", ["duration_s=6"])
    lr = loop(sc, "unmitigated")
    enc = engine.simulate(sc, batch.run_seed(3, 0))
    got = lr.encounters[0]
    for name in ("uav_position", "uav_velocity", "target_position", "target_velocity"):
        np.testing.assert_array_equal(getattr(got, name), getattr(enc, name), name)
    np.testing.assert_allclose(got.uav_attitude, enc.uav_attitude, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.az, enc.az, rtol=0, atol=1e-12, equal_nan=True)
    for k, v in enc.columns.items():
        np.testing.assert_array_equal(got.columns[k], v, k)


@pytest.fixture(scope="module")
def head_on_arms():
    sc = resolve("thesis-C", HEAD_ON + ["daa.avoid=\"turn\"", "sensor.sigma_az_mrad=1",
                                        "sensor.sigma_el_mrad=1"])
    return sc, {arm: loop(sc, arm, (0, 1)) for arm in closed_loop.ARMS}


def test_the_arms_fly_the_same_noise(head_on_arms):
    """Until a run's first command reaches its autopilot every arm flies and sees the same
    bits; afterwards the camera's noise (measured minus true bearing) is still the same draw
    at every frame, and so are the navigation errors."""
    sc, arms = head_on_arms
    base = arms["unmitigated"]
    for arm in ("tracker", "oracle"):
        lr = arms[arm]
        for i in range(2):
            start = lr.facts[i]["avoid_start_s"]
            assert start is not None, arm
            t = base.encounters[i].t
            before = t <= start + 0.1 + 1e-9  # the command flies from the next frame
            a, b = base.encounters[i], lr.encounters[i]
            np.testing.assert_array_equal(a.uav_position[before], b.uav_position[before])
            np.testing.assert_array_equal(a.az[before], b.az[before])
            assert not np.allclose(a.uav_position[~before], b.uav_position[~before])
            both = a.valid & b.valid
            noise_a = a.az[both] - np.arctan2(*_rel_ne(a)[both].T[::-1])
            noise_b = b.az[both] - np.arctan2(*_rel_ne(b)[both].T[::-1])
            np.testing.assert_allclose(noise_a, noise_b, rtol=0, atol=1e-9)
            assert np.std(noise_a) > 5e-4  # 1 mrad noise really is there


def _rel_ne(enc):
    """Bearing-frame north/east of the target for an unbanked kinematic UAV (az = target
    direction minus heading)."""
    rel = enc.target_position - enc.uav_position
    h = enc.uav_attitude[:, 2]
    fwd = rel[:, 0] * np.cos(h) + rel[:, 1] * np.sin(h)
    right = -rel[:, 0] * np.sin(h) + rel[:, 1] * np.cos(h)
    return np.column_stack([fwd, right])


def test_the_mitigated_arms_avoid_and_return(head_on_arms):
    """The head-on conflict (60 m miss) unmitigated loses well clear; the tracker and oracle
    arms choose the lowest band (the smaller change, right first, within the tie tolerance),
    fly a turn to that side, keep well clear, clear the conflict and come back to the planned
    heading (north)."""
    sc, arms = head_on_arms
    from tracker import daa

    dthr = daa.VOLUMES[sc["daa"]["well_clear"]].dthr_m
    for i in range(2):
        a = arms["unmitigated"].encounters[i]
        miss0 = np.min(np.hypot(*(a.target_position - a.uav_position)[:, :2].T))
        assert miss0 < 200.0
        for arm in ("tracker", "oracle"):
            f = arms[arm].facts[i]
            enc = arms[arm].encounters[i]
            first = f["avoid_decisions"][0]
            bands = np.array(first["bands"])
            changes = np.array(first["maneuvers"]["change_deg"])
            pick = first["chosen"]
            assert changes[pick] == pytest.approx(first["change_deg"])
            tol = closed_loop.AvoidConfig().tie_tolerance
            assert bands[pick] <= np.nanmin(bands) + tol
            smaller = np.abs(changes) < abs(first["change_deg"]) - 1e-9
            assert np.all(bands[smaller] > np.nanmin(bands) + tol)  # no smaller change would do
            side = np.sign(first["change_deg"])
            track = np.degrees(np.unwrap(np.arctan2(enc.uav_velocity[:, 1],
                                                    enc.uav_velocity[:, 0])))
            flown = track[np.argmax(np.abs(track))]
            assert np.sign(flown) == side and abs(flown) > 10.0  # the turn flown: that side
            assert np.all(side * track > -1.0)  # and never to the other
            assert f["max_heading_change_deg"] == pytest.approx(abs(flown), abs=1.0)
            miss = np.min(np.hypot(*(enc.target_position - enc.uav_position)[:, :2].T))
            assert miss > dthr, arm
            assert f["avoid_end_s"] is not None and f["avoid_end_s"] > f["avoid_start_s"]
            assert abs(track[-1]) < 2.5  # back on the planned heading
            assert arms[arm].columns[i]["avoid_mode"][-1] == 0  # the plan resumed


def test_the_oracle_decides_on_the_truth(head_on_arms):
    """The oracle arm's DAA is the truth's: its first alert comes at the first frame whose
    true straight-line path loses well clear within the look-ahead with certainty."""
    _, arms = head_on_arms
    p = arms["oracle"].p_lowc
    assert np.nanmax(p) == pytest.approx(1.0) and np.nanmin(p) < 1e-6
    assert np.all(np.isfinite(p))  # live from the first frame: no track needed
    # the outputs' DAA of the oracle's estimate is the one the loop acted on
    from tracker import daa

    z, P, live, comps = arms["oracle"].estimate
    sc, _ = head_on_arms
    from cosim.run import risk

    arms["oracle"].check_daa(daa.assess(arms["oracle"].encounters[0].t, z, P, live,
                                        risk.config(sc), comps))


def test_the_command_reaches_the_jsbsim_autopilot():
    """The guidance's command of frame k is what our autopilot flies over [t_k+1, t_k+2]: its
    turn-rate command property, read at each sample before that frame's command is written
    (the one the last interval flew), holds it at sample k + 2; and the UAV turns with it."""
    sc = resolve("jsbsim-C", HEAD_ON + ["duration_s=30", "geometry.t_cpa_s=28",
                                        "daa.avoid=\"turn\"", "sensor.sigma_az_mrad=1",
                                        "sensor.sigma_el_mrad=1"])
    lr = loop(sc, "tracker")
    cmd = lr.columns[0]["avoid_turn_rate_cmd_rad_s"]
    ap = lr.encounters[0].columns["uav_turn_rate_cmd_rad_s"]
    k = np.flatnonzero(np.isfinite(cmd[:-2]))
    assert k.size > 50
    np.testing.assert_array_equal(ap[k + 2], cmd[k])
    turn = lr.encounters[0].columns["uav_turn_rate_rad_s"]
    assert np.degrees(np.min(turn)) < -2.5  # the aircraft itself turns left at ~3 deg/s


def test_capture_offsets_read_only_the_truth_flown(monkeypatch):
    """Images taken a frame after their stamp (bias = 1 / rate): every interpolation the loop
    makes lies within the frames flown so far, and equals the open loop's truth. Taken later
    still (a bias the scenario allows without avoidance), they are clipped to the flown time:
    the same bearings as a frame's bias, not the future the open loop reads."""
    from cosim.truth import jsbsim as jsbsim_truth

    seen = []
    real = jsbsim_truth.ClosedLoopFlight.relative_at

    def watched(self, times, k):
        seen.append((float(np.max(times)), self.uav.frame / 120.0))
        return real(self, times, k)

    monkeypatch.setattr(jsbsim_truth.ClosedLoopFlight, "relative_at", watched)
    az = {}
    for bias in (0.1, 0.15):
        seen.clear()
        sc = resolve("jsbsim-A", ["duration_s=3", f"sensor.timestamp_bias_s={bias}"])
        lr = loop(sc, "unmitigated")
        assert len(seen) == len(lr.encounters[0].t)
        assert all(when <= flown + 1e-12 for when, flown in seen)
        assert sum(abs(when - flown) < 1e-9 for when, flown in seen) > 20  # at the edge
        az[bias] = lr.encounters[0].az
    enc = engine.simulate(resolve("jsbsim-A", ["duration_s=3", "sensor.timestamp_bias_s=0.1"]),
                          batch.run_seed(3, 0))
    np.testing.assert_allclose(az[0.1], enc.az, rtol=0, atol=2e-9, equal_nan=True)
    np.testing.assert_array_equal(az[0.15][:-1], az[0.1][:-1])


def test_batch_with_avoidance_writes_the_avoidance_facts(tmp_path):
    import pyarrow.parquet as pq

    from cosim.cli import main

    out = tmp_path / "b"
    assert main(["batch", "thesis-C", "--runs", "2", "--seed", "1", "--out", str(out),
                 "--workers", "1", *sum((["--set", s] for s in HEAD_ON + [
                     "daa.avoid=\"turn\""]), [])]) == 0
    facts = pq.read_table(out / "run_facts.parquet").to_pylist()
    for f in facts:
        assert f["avoid_start_s"] is not None and f["max_heading_change_deg"] > 5.0
        assert not f["nmac"] and f["avoid_decisions"]
    runs = pq.read_table(out / "runs.parquet").column_names
    assert {"avoid_mode", "avoid_turn_rate_cmd_rad_s", "avoid_return_p_lowc"} <= set(runs)
    assert math.isfinite(facts[0]["hmd_m"])
