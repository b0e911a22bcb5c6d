"""JSBSim truth end to end: lockstep flight, the body-fixed camera, the tracker on top."""

import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import batch, engine
from cosim.scenario import resolve
from cosim.truth import jsbsim as jsbsim_truth
from tracker.msc import bearing_of


def encounter(name, *overrides, run=0):
    return engine.simulate(resolve(name, list(overrides)), batch.run_seed(1, run))


def test_straight_flight_reproduces_the_kinematic_geometry():
    """Without maneuvers JSBSim flies the docs/design.md geometry: scenario A passes about 99 m off
    at 20 s. In scenario D the body-fixed camera looks along the body x-axis, pitched up by the
    trimmed pitch attitude: the target below leaves its 15 deg limit earlier than the kinematic
    7.4 s, and a camera mounted down by that pitch brings the exit back to 7.4 s."""
    a = engine.geometry_facts(encounter("jsbsim-A", "uav.maneuvers=[]"))
    assert a["closest_approach_s"] == pytest.approx(20.0, abs=0.15)
    assert a["miss_distance_m"] == pytest.approx(98.7, abs=5.0)
    assert a["miss_right_m"] == pytest.approx(70.0, abs=5.0)
    assert a["miss_down_m"] == pytest.approx(70.0, abs=5.0)
    d = encounter("jsbsim-D", "uav.maneuvers=[]")
    pitch = np.degrees(d.columns["uav_pitch_rad"][:10].mean())
    assert 0.5 < pitch < 5.0
    assert 5.0 < engine.geometry_facts(d)["leaves_view_s"] < 7.0
    level = encounter("jsbsim-D", "uav.maneuvers=[]", f"sensor.mount_pitch_deg={-pitch}")
    assert engine.geometry_facts(level)["leaves_view_s"] == pytest.approx(7.4, abs=0.3)


def test_lockstep_samples_and_full_rate_truth():
    enc = encounter("jsbsim-A")
    k = len(enc.t)
    assert k == 251 and enc.full_rate["t"].shape == (25 * 120 + 1,)
    # Samples are the 120 Hz frames at the sample times, exactly.
    np.testing.assert_array_equal(enc.uav_position[:, 0], enc.full_rate["uav_north_m"][::12])
    for col in ("uav_roll_rad", "uav_sideslip_rad", "uav_turn_rate_cmd_rad_s",
                "target_aileron_cmd_norm", "target_bank_cmd_rad"):
        assert enc.columns[col].shape == (k,)
    # The UAV's S-turn is a real coordinated turn: it banks about 20 deg and ends within 1 deg
    # of its initial heading.
    roll = np.degrees(enc.columns["uav_roll_rad"])
    assert 17.0 < roll.max() < 23.0 and -23.0 < roll.min() < -17.0
    v = enc.uav_velocity
    track = np.degrees(np.unwrap(np.arctan2(v[:, 1], v[:, 0])))
    assert abs(track[-1] - track[0]) < 1.0 and track.max() - track.min() > 7.0
    assert np.abs(np.degrees(enc.columns["uav_sideslip_rad"])).max() < 1.0


def test_banking_moves_the_target_out_of_the_body_fixed_view():
    """Target 30 deg left (scenario B). A hard right turn banks the UAV about 39 deg: the
    camera's elevation axis tilts and the target leaves the 15 deg elevation limit; with the
    kinematic (unbanked) truth it stays in view."""
    turn = ('uav.maneuvers=[{kind="ct", start_s=2, duration_s=1.5, direction="right", '
            'rate_dps=8}]')
    jsb = encounter("jsbsim-B", turn)
    kin = encounter("thesis-B", turn)
    gone = ~jsb.valid & (jsb.t < 10.0)
    assert gone.sum() >= 10  # at least a second out of view during the turn
    window = gone
    assert kin.valid[window].all() and jsb.valid[jsb.t < 2.0].all()
    assert np.abs(np.degrees(jsb.columns["uav_roll_rad"][window])).max() > 25.0
    # Out-of-view steps only predict; the track survives the 2 s gap.
    res = engine.track(jsb.scenario, [jsb])
    assert not res.updated[0, window].any() and res.live[0, window].all()


def test_camera_bearings_follow_the_body_attitude():
    """The bearings the tracker is given, converted with the own-ship attitude, are the true
    line of sight within the camera noise."""
    enc = encounter("jsbsim-A", "sensor.sigma_az_mrad=0", "sensor.sigma_el_mrad=0")
    y, _ = enc.record().level_bearings(1e-4, 1e-4)
    az, el = bearing_of(enc.target_position - enc.uav_position)
    ok = enc.valid
    np.testing.assert_allclose(y[ok, 0], az[ok], atol=1e-9)
    np.testing.assert_allclose(y[ok, 1], el[ok], atol=1e-9)


def test_navigation_attitude_error_goes_into_the_bearings():
    enc = encounter("thesis-A", "sensor.sigma_az_mrad=0", "sensor.sigma_el_mrad=0",
                    "uav.nav_yaw_bias_mrad=1.0", "uav.nav_attitude_noise_mrad=0.2")
    y, _ = enc.record().level_bearings(1e-4, 1e-4)
    az, _ = bearing_of(enc.target_position - enc.uav_position)
    err = (y[enc.valid, 0] - az[enc.valid]) * 1e3
    assert err.mean() == pytest.approx(1.0, abs=0.05) and err.std() == pytest.approx(0.2, rel=0.2)


def test_sample_rate_must_divide_120():
    with pytest.raises(ValueError, match="does not divide"):
        jsbsim_truth.steps_per_sample(7.0)
    assert jsbsim_truth.steps_per_sample(20.0) == 6


def test_jsbsim_batch_is_deterministic_and_agrees_with_the_kinematic_twin(tmp_path,
                                                                          monkeypatch):
    """20 runs of jsbsim-A against thesis-A (MSC-EKF with P1): the same bytes with 1 and 2
    workers (the 2-worker batch really spread over two processes), and relative range errors
    within a factor of 2 of the kinematic twin at 12 s."""
    monkeypatch.setenv("COSIM_CHUNK_RUNS", "5")
    p1 = ["--set", "tracker.p_init=P1"]
    for w in ("1", "2"):
        assert main(["batch", "jsbsim-A", "--runs", "20", "--seed", "1", "--out",
                     str(tmp_path / f"j{w}"), "--workers", w, *p1]) == 0
    assert (tmp_path / "j1" / "runs.parquet").read_bytes() == \
        (tmp_path / "j2" / "runs.parquet").read_bytes()
    pids = {w: [c["pid"] for c in json.loads((tmp_path / f"j{w}" / "chunks.json").read_text())[
        "chunks"]] for w in ("1", "2")}
    assert len(pids["1"]) == len(pids["2"]) > 1
    assert set(pids["1"]) == {os.getpid()}  # one worker: this process, serially
    assert len(set(pids["2"])) == 2 and os.getpid() not in pids["2"]
    assert main(["batch", "thesis-A", "--runs", "20", "--seed", "1", "--out",
                 str(tmp_path / "k"), "--workers", "1", *p1]) == 0
    j = json.loads((tmp_path / "j1" / "metrics.json").read_text())["rmse_at_s"]["rrel"]["12"]
    k = json.loads((tmp_path / "k" / "metrics.json").read_text())["rmse_at_s"]["rrel"]["12"]
    assert 0.5 < j / k < 2.0
    runs = pq.read_table(tmp_path / "j1" / "runs.parquet")
    assert {"target_roll_rad", "uav_aileron_cmd_norm", "target_turn_rate_rad_s"} <= set(
        runs.column_names)


def test_run_table_attitude_is_the_origin_frame_of_the_recording_and_the_tracker():
    """run.parquet's roll/pitch/yaw are the body attitude in the origin's NED frame (what the
    recording shows and the tracker is given); JSBSim's local-level angles, which differ by up to
    half a milliradian 3 km out, are kept as *_local_level_rad."""
    res = batch.run_batch(resolve("jsbsim-A"), runs=1, seed=1, workers=1)
    cols = res.columns[0]
    enc = engine.simulate(resolve("jsbsim-A"), batch.run_seed(1, 0))
    for side, att in (("uav", enc.uav_attitude), ("target", enc.target_attitude)):
        for j, angle in enumerate(("roll", "pitch", "yaw")):
            np.testing.assert_array_equal(cols[f"{side}_{angle}_rad"], att[:, j])
            np.testing.assert_array_equal(cols[f"{side}_{angle}_local_level_rad"],
                                          enc.columns[f"{side}_{angle}_rad"])
    d = np.abs(cols["target_pitch_rad"] - cols["target_pitch_local_level_rad"])
    assert 1e-4 < d.max() < 1e-3  # the two frames do differ, by the earth's curvature
