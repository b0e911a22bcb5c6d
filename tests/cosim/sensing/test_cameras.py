"""The camera's range-dependent detection (sensor.detection_model = "logistic") and more than
one camera (sensor.cameras)."""

import math

import numpy as np
import pytest

from cosim.run import batch, engine
from cosim.scenario import ScenarioError, resolve
from cosim.scenario.schema import detection_reach_m, prior_range_m
from cosim.sensing import camera
from tracker.msc import bearing_of

LOGISTIC = ['sensor.detection_model="logistic"', "sensor.detection_range_m=4630",
            "sensor.detection_width_m=200"]
REAR = 'sensor.cameras=[{}, {mount_yaw_deg = 180.0}]'
OVERTAKEN = "geometry.relative_heading_deg=0"


def _streams(seed):
    return engine.run_streams(np.random.SeedSequence(seed))


def _logistic(r, r50, width):  # written out here, apart from the model's
    return 1.0 / (1.0 + math.exp((r - r50) / width))


def test_the_detected_fraction_per_range_bin_follows_the_logistic():
    """Sampling against the curve: 400,000 frames straight ahead at ranges over 3-7 km, a
    camera of the DAA world with the logistic (50 % at 4630 m, width 200 m); per 100 m bin the
    detected fraction is the bin's mean chance within 4 binomial sigmas, and beyond the reach
    (where the chance falls below 1e-3) no frame is detected."""
    sc = resolve("daa-head-on", LOGISTIC)
    cam = camera.Camera.from_sensor(sc["sensor"])
    reach = detection_reach_m(sc["sensor"])
    assert reach == pytest.approx(4630.0 + 200.0 * math.log(999.0))
    assert _logistic(reach, 4630.0, 200.0) == pytest.approx(1e-3)
    n = 400_000
    r = np.random.default_rng(2).uniform(3000.0, 7000.0, n)
    rel = np.stack([r, np.zeros(n), np.zeros(n)], axis=1)
    draws = cam.draw(n, _streams(4))
    _, _, in_view, valid = cam.image(rel, np.zeros((n, 3)), draws)
    assert in_view.all()
    edges = np.arange(3000.0, 7001.0, 100.0)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        b = (r >= lo) & (r < hi)
        if lo >= reach:
            assert not valid[b].any()
            continue
        grid = np.linspace(lo, min(hi, reach), 201)
        p = np.mean([_logistic(x, 4630.0, 200.0) for x in grid]) * (min(hi, reach) - lo) / 100
        sigma = math.sqrt(max(p * (1 - p), 1e-4) / b.sum())
        assert abs(valid[b].mean() - p) < 4 * sigma + 1e-3, (lo, valid[b].mean(), p)
    assert valid[r < 3500].mean() > 0.98 and valid[(r > 4580) & (r < 4680)].mean() == \
        pytest.approx(0.5, abs=0.03)


def test_the_cut_is_kept_and_is_todays_camera():
    sc = resolve("daa-head-on", ['sensor.detection_model="cut"'])
    assert detection_reach_m(sc["sensor"]) == 4630.0
    cam = camera.Camera.from_sensor(sc["sensor"])
    chance = cam.detection_chance(np.array([4000.0, 4630.0, 4631.0]))
    np.testing.assert_array_equal(chance, [1.0, 1.0, 0.0])


def test_the_prior_covers_every_range_a_detection_can_come_from():
    """The "auto" prior reaches the logistic's reach; a run's detections all lie inside it."""
    sc = resolve("daa-head-on", LOGISTIC)
    lo, hi = prior_range_m(sc)
    assert (lo, hi) == (50.0, pytest.approx(4630.0 + 200.0 * math.log(999.0)))
    assert engine.tracker_config(sc).prior_range_m == (lo, hi)
    e = engine.simulate(resolve("daa-head-on", [*LOGISTIC, "duration_s=40", "geometry.t_cpa_s=40",
                                                "sensor.detection_width_m=600"]),
                        batch.run_seed(1, 0))
    r = np.linalg.norm(e.target_position - e.uav_position, axis=1)
    assert e.valid.any() and r[e.valid].max() <= hi and r[e.valid].max() > 4630.0


def test_the_first_detections_spread_instead_of_piling_at_the_cut():
    """daa-head-on's intruder, from 6 km (closest approach at 40 s): with the cut every
    run's first bearing is within 20 m of 4630 m; with the logistic they spread over more than
    100 m and the detection keeps its streams (the same runs, one draw per frame)."""
    first = {"cut": [], "logistic": []}
    for run in range(5):
        for model in first:
            e = engine.simulate(resolve("daa-head-on", [f'sensor.detection_model="{model}"',
                                                        "duration_s=40", "geometry.t_cpa_s=40"]),
                                batch.run_seed(3, run))
            r = np.linalg.norm(e.target_position - e.uav_position, axis=1)
            first[model].append(r[np.argmax(e.valid)])
    cut, logistic = np.array(first["cut"]), np.array(first["logistic"])
    assert (cut > 4610).all() and (cut <= 4630).all()
    assert np.ptp(logistic) > 100.0 and (logistic > 4630).sum() >= 3


def test_a_logistic_without_a_range_is_refused():
    with pytest.raises(ScenarioError, match="sensor.detection_range_m"):
        resolve("thesis-A", ['sensor.detection_model="logistic"'])


# ------------------------------------------------------------------ more than one camera


@pytest.mark.parametrize("value, message", [
    ("[{fov_az_deg = 200.0}]", r"sensor.cameras\[0\].fov_az_deg"),
    ("[{}, {detection_range_m = 10.0}]", r"sensor.cameras\[1\].detection_range_m: unknown"),
    ("[1]", "a list of tables"),
])
def test_a_bad_camera_is_refused_naming_it(value, message):
    with pytest.raises(ScenarioError, match=message):
        resolve("daa-head-on", [f"sensor.cameras={value}"])


def _ring(n=3600, r=2000.0):
    """Lines of sight all round, level, at range r; the UAV level, nose north."""
    az = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return az, np.stack([r * np.cos(az), r * np.sin(az), np.zeros(n)], axis=1), np.zeros((n, 3))


def test_a_rear_camera_fills_the_coverage_and_each_bearing_has_its_cameras_mounting():
    """Forward and rear cameras (+-110 deg each): every bearing all round is seen; outside
    +-110 deg by the rear one, in the overlap by the one nearer its boresight; converted with
    the mounting of the camera that took it, each is the true NED bearing within the noise.
    The forward camera alone sees nothing beyond +-110 deg."""
    sen = resolve("daa-head-on", [REAR])["sensor"]
    cams = camera.Cameras.from_sensor(sen)
    assert len(cams) == 2 and cams.cameras[1].mounting[2] == pytest.approx(np.pi)
    az_true, rel, att = _ring()
    draws = cams.draw(len(rel), _streams(5))
    az, el, in_view, valid, which = cams.image(rel, att, draws)
    assert valid.all() and in_view.all()
    front = np.abs(az_true) < np.radians(90) - 0.01
    back = np.abs(az_true) > np.radians(90) + 0.01
    assert (which[front] == 0).all() and (which[back] == 1).all()
    mounting = cams.mounting_of(which)
    from tracker.records import level_bearings
    y, _ = level_bearings(az, el, valid, att, mounting, 1e-3, 1e-3)
    err = np.angle(np.exp(1j * (y[:, 0] - az_true)))
    assert np.abs(err).max() < 6e-3 and np.abs(err).std() < 1.5e-3
    one = camera.Cameras.from_sensor(resolve("daa-head-on")["sensor"])
    _, _, _, valid1, _ = one.image(rel, att, one.draw(len(rel), _streams(5)))
    assert not valid1[np.abs(az_true) > np.radians(110.5)].any()


def test_a_second_camera_leaves_the_first_ones_draws():
    """Camera 0 draws what the single camera drew; camera 1 draws from streams of its own."""
    sen = resolve("daa-head-on", [REAR])["sensor"]
    two = camera.Cameras.from_sensor(sen).draw(100, _streams(6))
    one = camera.Cameras.from_sensor(resolve("daa-head-on")["sensor"]).draw(100, _streams(6))
    for f in ("offsets", "noise_az", "noise_el", "detect_u", "misalignment"):
        np.testing.assert_array_equal(getattr(two[0], f), getattr(one[0], f))
    assert not np.array_equal(two[1].noise_az, two[0].noise_az)
    assert not np.array_equal(two[1].misalignment, two[0].misalignment)
    again = camera.Cameras.from_sensor(sen).draw(100, _streams(6))
    np.testing.assert_array_equal(again[1].noise_az, two[1].noise_az)


def test_an_overtaking_intruder_is_seen_by_the_rear_camera_and_tracked():
    """daa-head-on's intruder coming from behind (it overtakes the UAV at 100 m/s to 50):
    the forward camera sees it only as it comes alongside; with the rear camera the bearings
    start at the first frame, the record carries the rear camera's mounting on those rows, and
    its level-frame bearings are the true ones within the noise."""
    sets = ["duration_s=20", "geometry.t_cpa_s=20", "daa.avoid=\"off\"", OVERTAKEN]
    fwd = engine.simulate(resolve("daa-head-on", sets), batch.run_seed(2, 0))
    rear = engine.simulate(resolve("daa-head-on", [*sets, REAR]), batch.run_seed(2, 0))
    assert not fwd.valid[:50].any() and rear.valid[:50].all()
    rec = rear.record()
    assert np.allclose(rec.mounting[:50, 2], np.pi)
    y, _ = rec.level_bearings(1e-3, 1e-3)
    az, _ = bearing_of(rear.target_position - rear.uav_position)
    ok = rear.valid
    assert np.abs(np.angle(np.exp(1j * (y[ok, 0] - az[ok])))).max() < 1e-2
    assert set(np.unique(rear.realism_columns["camera_index"][ok])) <= {0, 1}


def test_the_closed_loop_sees_through_the_same_cameras():
    """Two cameras and the logistic, flown unmitigated in the closed loop: the open loop's
    bearings, mountings and track bit for bit."""
    from cosim.run import closed_loop

    # (time-stamp jitter off: the two loops interpolate a jittered image's truth apart by 1e-9)
    sc = resolve("daa-head-on", ["duration_s=8", "geometry.t_cpa_s=8", OVERTAKEN, REAR,
                                 "sensor.timestamp_jitter_s=0",
                                  'sensor.detection_model="logistic"',
                                  "sensor.detection_range_m=600"])
    lr = closed_loop.fly_chunk(sc, [batch.run_seed(3, r) for r in (0, 1)], [0, 1],
                               "unmitigated")
    encs = [engine.simulate(sc, batch.run_seed(3, r)) for r in (0, 1)]
    for got, want in zip(lr.encounters, encs, strict=True):
        assert np.array_equal(got.az, want.az, equal_nan=True)
        assert np.array_equal(got.valid, want.valid) and not got.valid.all()
        assert np.array_equal(got.mounting, want.mounting) and got.mounting.ndim == 2
        which = want.realism_columns["camera_index"]
        assert np.array_equal(got.realism_columns["camera_index"], which)
        assert set(which[want.valid]) == {0, 1}  # both cameras took bearings
    res = engine.track(sc, encs)
    assert np.array_equal(lr.track.z, res.z, equal_nan=True)
