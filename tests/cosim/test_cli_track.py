"""cosim track on a record written by hand in the documented format (docs/record-format.md),
not by our simulator: the estimate against the truth that wrote it, the same numbers through
the Python API, a recording without truth, and bad files."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.run import engine
from cosim.scenario import resolve_table
from tracker import load_record, track_record

G = 9.80665
AXES = ("north", "east", "down")


def rotation(roll, pitch, yaw):
    """Body-to-NED rotation matrix of Z-Y-X Euler angles, written out."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def hand_written_record(path, seed=5):
    """A UAV at 60 m/s, 1000 m up, flying east, banked S-turn (5 deg/s, right 4-7 s, left 7-10
    s); an intruder 4 km away to the north-east closing at 90 m/s; camera along the body
    x-axis, yawed 10 deg right on its mount; 0.2 mrad noise; no bearing 12-13 s. Returns the
    truth (t, own position, target position)."""
    rng = np.random.default_rng(seed)
    dt_sub, rate = 0.001, 10
    t = np.arange(0, 24.0 + 1e-9, 1.0 / rate)
    speed, heading, p = 60.0, math.pi / 2, np.array([0.0, 0.0, -1000.0])
    tgt0 = np.array([2500.0, 3000.0, -1100.0])
    v_tgt = -90.0 * (tgt0 - p) / np.linalg.norm(tgt0 - p) + np.array([0.0, 15.0, 0.0])
    rows, truth = [], []
    sub = 0
    for k, tk in enumerate(t):
        while sub * dt_sub < tk - 1e-12:  # integrate the own-ship to tk
            ts = sub * dt_sub
            omega = math.radians(5.0) * (1 if 4 <= ts < 7 else -1 if 7 <= ts < 10 else 0)
            p = p + dt_sub * speed * np.array([math.cos(heading), math.sin(heading), 0.0])
            heading += omega * dt_sub
            sub += 1
        omega = math.radians(5.0) * (1 if 4 <= tk < 7 else -1 if 7 <= tk < 10 else 0)
        roll = math.atan(speed * omega / G)
        q = tgt0 + v_tgt * tk
        rel = np.linalg.inv(rotation(roll, 0.0, heading) @ rotation(0, 0, math.radians(10))) @ (
            q - p)
        az = math.atan2(rel[1], rel[0]) + rng.normal(0, 2e-4)
        el = math.atan2(-rel[2], math.hypot(rel[0], rel[1])) + rng.normal(0, 2e-4)
        seen = not 12.0 <= tk < 13.0
        v = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        rows.append([f"{tk:.1f}", f"{az:.9f}" if seen else "", f"{el:.9f}" if seen else "",
                     "true" if seen else "false", *(f"{x:.4f}" for x in p),
                     *(f"{x:.4f}" for x in v), f"{roll:.9f}", "0", f"{heading:.9f}", "0", "0",
                     f"{math.radians(10):.9f}"])
        truth.append((tk, p.copy(), q))
        del k
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "az_rad", "el_rad", "valid", "north_m", "east_m", "down_m", "vn_mps",
                    "ve_mps", "vd_mps", "roll_rad", "pitch_rad", "yaw_rad", "mount_roll_rad",
                    "mount_pitch_rad", "mount_yaw_rad"])
        w.writerows(rows)
    t_true = np.array([a for a, _, _ in truth])
    return t_true, np.array([b for _, b, _ in truth]), np.array([c for _, _, c in truth])


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    d = tmp_path_factory.mktemp("track")
    path = d / "flight.csv"
    truth = hand_written_record(path)
    args = ["track", str(path), "--out", str(d / "out"), "--set", "sensor.sigma_az_mrad=0.2",
            "--set", "sensor.sigma_el_mrad=0.2", "--set", "tracker.sigma_q_mps2=3e-3",
            "--rrd", str(d / "track.rrd")]  # the record's calm world: its intruder flies straight
    assert main(args) == 0
    return path, d, truth, pq.read_table(d / "out" / "track.parquet").to_pydict()


def test_the_estimate_finds_the_truth_that_wrote_the_record(tracked):
    path, d, (t, own, tgt), cols = tracked
    assert cols["t_s"] == pytest.approx(list(t))
    r_true = np.linalg.norm(tgt - own, axis=1)
    live = np.array(cols["live"])
    assert live.all()  # a 1 s gap is coasted through
    rng = np.array(cols["range_est_m"])
    rel_err = np.abs(rng / r_true - 1.0)
    assert rel_err[0] > 0.2  # no guess: the first estimate is the prior's (50-5000 m)
    late = t >= 15
    assert rel_err[late].max() < 0.03, rel_err[late].max()
    est = np.column_stack([cols[f"target_{a}_est_m"] for a in AXES])
    assert np.linalg.norm(est[late] - tgt[late], axis=1).max() < 0.03 * r_true[late].min()
    rdot_true = np.sum((tgt - own)[1:] * np.diff(tgt - own, axis=0), axis=1) / r_true[1:] / 0.1
    rdot = np.array(cols["range_rate_est_mps"])
    assert np.abs(rdot[1:][late[1:]] - rdot_true[late[1:]]).max() < 10
    # Where the record has no bearing, the track only predicts.
    upd = np.array(cols["updated"])
    assert not upd[(t >= 12) & (t < 13)].any() and upd[t < 12].all()
    assert set(cols["track_id"]) == {0}
    summary = json.loads((d / "out" / "summary.json").read_text())
    assert summary["rows"] == len(t) and summary["bearings"] == int(upd.sum())
    assert summary["sensor_sigma_mrad"] == [0.2, 0.2]
    assert summary["start"]["kind"] == "bearings"
    assert summary["start"]["prior_range_m"] == [50.0, 5000.0]
    assert summary["init_range_m"] is None
    lo, hi = summary["nis_band_95"]
    # Every bearing but the one that started the track is an update.
    assert lo < 2 < hi and summary["updates"] == int(upd.sum()) - summary["tracks"]


def test_the_python_api_gives_the_same_numbers(tracked):
    path, _, _, cols = tracked
    sc = resolve_table({}, ["sensor.sigma_az_mrad=0.2", "sensor.sigma_el_mrad=0.2",
                            "tracker.sigma_q_mps2=3e-3"])
    res = track_record(load_record(path), engine.tracker_config(sc))
    for j in range(6):
        np.testing.assert_array_equal(np.array(cols[f"z{j + 1}_est"]), res.z[0, :, j])
        np.testing.assert_array_equal(np.array(cols[f"sigma_z{j + 1}"]),
                                      np.sqrt(res.P[0, :, j, j]))
    np.testing.assert_array_equal(np.array(cols["nis"], float), res.nis[0])


def test_the_recording_has_no_truth(tracked):
    from rerun.chunk import RrdReader

    _, d, _, _ = tracked
    entities = {line.split()[0] for line in
                RrdReader(d / "track.rrd").store().summary().splitlines() if line.strip()}
    for e in ("/world/uav", "/world/uav/camera/bearing", "/world/estimate",
              "/world/estimate/covariance", "/map/uav", "/map/estimate", "/sensor/bearing",
              "/sensor/estimated_direction", "/plots/range", "/plots/nis", "/events"):
        assert e in entities, e
    for e in ("/world/intruder", "/world/line_of_sight", "/plots/nees", "/plots/range_error",
              "/sensor/true_direction", "/map/intruder"):
        assert e not in entities, e


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("t_s,az_rad\n0,1\n", "missing column(s): el_rad"),
    ("t_s,az_rad,el_rad,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,roll_rad,pitch_rad,yaw_rad\n"
     "0.2,0,0,0,0,0,1,0,0,0,0,0\n0.1,0,0,0,0,0,1,0,0,0,0,0\n", "t_s: row 1 is out of time order"),
])
def test_bad_files_one_line_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    assert main(["track", str(path), "--out", str(tmp_path / "o"), "--init-range-m", "3000",
                 "--init-closing-speed-mps", "150"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(path) in err
    assert not (tmp_path / "o").exists()


def test_only_tracking_keys_can_be_set(tmp_path, capsys):
    path = tmp_path / "f.csv"
    hand_written_record(path)
    assert main(["track", str(path), "--out", str(tmp_path / "o"), "--init-range-m", "3000",
                 "--init-closing-speed-mps", "150", "--set", "geometry.range_m=5"]) == 2
    assert "geometry.range_m: not a tracking key" in capsys.readouterr().err
    assert main(["track", str(path), "--out", str(tmp_path / "o"), "--init-range-m", "3000",
                 "--init-closing-speed-mps", "150", "--set", "tracker.omega_max_dps=400"]) == 2
    assert "tracker.omega_max_dps" in capsys.readouterr().err


def test_a_guess_narrows_the_prior(tracked, tmp_path):
    """--init-range-m 3500 (sigma 300 m): the first estimate is near the guess, not the
    prior's; the summary says what the start was."""
    path, _, (t, own, tgt), _ = tracked
    assert main(["track", str(path), "--out", str(tmp_path / "g"), "--init-range-m", "3500",
                 "--set", "sensor.sigma_az_mrad=0.2", "--set", "sensor.sigma_el_mrad=0.2"]) == 0
    cols = pq.read_table(tmp_path / "g" / "track.parquet").to_pydict()
    assert cols["range_est_m"][0] == pytest.approx(3500.0, rel=0.03)
    summary = json.loads((tmp_path / "g" / "summary.json").read_text())
    assert summary["start"]["narrowed_by_range_m"] == [3500.0, 300.0]


def test_a_truth_start_is_refused_for_a_record(tracked, tmp_path, capsys):
    path = tracked[0]
    assert main(["track", str(path), "--out", str(tmp_path / "o"), "--set",
                 'tracker.initial_guess="truth"']) == 2
    assert "a record does not have" in capsys.readouterr().err
    assert main(["track", str(path), "--out", str(tmp_path / "o"), "--set",
                 'tracker.initial_guess="head-on"']) == 2
    assert "--init-range-m" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("scenario, seed, sets", [
    ("thesis-B", 3, []), ("daa-crossing", 5, ["--set", 'daa.avoid="off"']),
    ("daa-crossing", 5, [])])
def test_a_runs_own_record_tracked_with_its_scenario_gives_its_estimates(tmp_path, scenario,
                                                                        seed, sets):
    """cosim run writes what its tracker was given (record.parquet); cosim track of it with
    the run's scenario gives the run's estimates and DAA outputs bit for bit: the simulator's
    start uses nothing a real system lacks. A run that avoids (daa-crossing's default) tracked
    its bearings a frame at a time in the loop, whose level-frame conversion of one frame's row
    rounds in the last bit unlike the record's all rows at once: equal to 1e-12 of each
    column's scale there."""
    d, e = tmp_path / "D", tmp_path / "E"
    assert main(["run", scenario, "--seed", str(seed), "--out", str(d), *sets]) == 0
    assert main(["track", str(d / "record.parquet"), "--scenario", scenario,
                 "--out", str(e), *sets]) == 0
    run = pq.read_table(d / "run.parquet").to_pydict()
    trk = pq.read_table(e / "track.parquet").to_pydict()
    closed = scenario.startswith("daa") and not sets
    if closed:
        assert run["avoid_mode"] is not None and max(run["avoid_mode"]) > 0  # it avoided

    def same(a, b):
        a, b = np.array(a, float), np.array(b, float)
        if not closed:
            return np.array_equal(a, b, equal_nan=True)
        scale = np.nanmax(np.abs(a)) if np.isfinite(a).any() else 0.0
        return np.array_equal(np.isnan(a), np.isnan(b)) and np.allclose(
            a, b, rtol=0, atol=1e-12 * scale, equal_nan=True)

    for j in range(1, 7):
        assert same(run[f"z{j}_est"], trk[f"z{j}_est"]), j
        assert same(run[f"sigma_z{j}"], trk[f"sigma_z{j}"]), j
    assert same(run["p_lowc"], trk["p_lowc"])
    assert run["track_id"] == trk["track_id"]
    # (a track of 15 s and more: the avoidance may turn the intruder out of view after it)
    assert np.isfinite(np.array(run["z1_est"], float)).sum() > 150


def test_a_two_camera_runs_record_tracks_to_its_estimates(tmp_path):
    """With a second, rear camera the record carries each row's mounting (the camera that took
    the bearing): cosim track of it gives the run's estimates bit for bit (the intruder
    overtakes from behind, so both cameras take bearings)."""
    d, e = tmp_path / "D", tmp_path / "E"
    run_sets = ["--set", 'daa.avoid="off"', "--set", "geometry.relative_heading_deg=0",
                "--set", "geometry.t_cpa_s=20", "--set", "duration_s=30",
                "--set", "sensor.cameras=[{}, {mount_yaw_deg = 180.0}]"]
    assert main(["run", "daa-head-on", "--seed", "4", "--out", str(d), *run_sets]) == 0
    assert main(["track", str(d / "record.parquet"), "--scenario", "daa-head-on",
                 "--out", str(e), "--set", 'daa.avoid="off"']) == 0
    run = pq.read_table(d / "run.parquet").to_pydict()
    trk = pq.read_table(e / "track.parquet").to_pydict()
    rec = pq.read_table(d / "record.parquet").to_pydict()
    cams = np.array(run["camera_index"])[np.array(run["valid"], bool)]
    assert set(cams) == {0, 1}
    assert len(set(np.round(rec["mount_yaw_rad"], 6))) == 2
    for j in range(1, 7):
        assert np.array_equal(np.array(run[f"z{j}_est"], float),
                              np.array(trk[f"z{j}_est"], float), equal_nan=True), j
    assert np.isfinite(np.array(run["z1_est"], float)).sum() > 100
