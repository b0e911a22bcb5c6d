import numpy as np

from cosim.sensing.camera import camera_bearings


def test_field_of_view_applies_in_the_camera_frame():
    """A target 20 deg right of north at el 0: in view when the nose points north, out of the
    15 deg elevation limit when the UAV rolls 90 deg (its camera's elevation axis is then
    horizontal, the target's 20 deg show as elevation), and centred again for a camera
    pitched 20 deg on the body (with the wings vertical, body pitch swings the boresight
    horizontally)."""
    los = np.array([[np.cos(np.radians(20)), np.sin(np.radians(20)), 0.0]]) * 1000.0
    fov = (np.radians(110), np.radians(15))
    az, el, ok = camera_bearings(los, [[0, 0, 0]], [0, 0, 0], 0, 0, *fov)
    assert ok[0] and np.isclose(az[0], np.radians(20)) and np.isclose(el[0], 0.0)
    az, el, ok = camera_bearings(los, [[np.pi / 2, 0, 0]], [0, 0, 0], 0, 0, *fov)
    assert not ok[0] and np.isnan(az[0])
    az, el, ok = camera_bearings(los, [[np.pi / 2, 0, 0]], [0, np.radians(20), 0], 0, 0, *fov)
    assert ok[0] and np.isclose(az[0], 0.0, atol=1e-12) and np.isclose(el[0], 0.0, atol=1e-12)


def test_noise_statistics_and_signs():
    rng = np.random.default_rng(3)
    los = np.tile([1000.0, 50.0, -30.0], (20000, 1))  # right and above
    az, el, ok = camera_bearings(los, np.zeros((20000, 3)), [0, 0, 0], 1e-4, 2e-4,
                                 np.radians(110), np.radians(15), rng)
    assert ok.all()
    assert np.isclose(az.mean(), np.arctan2(50, 1000), atol=3e-6)
    assert np.isclose(el.mean(), np.arctan2(30, np.hypot(1000, 50)), atol=5e-6)
    np.testing.assert_allclose([az.std(), el.std()], [1e-4, 2e-4], rtol=0.03)


# ------------------------------------------------------------------ the DAA camera, end to end

import pytest  # noqa: E402

from cosim.run import batch, engine  # noqa: E402
from cosim.scenario import resolve  # noqa: E402
from cosim.sensing import camera  # noqa: E402
from tracker.msc import bearing_of  # noqa: E402

QUIET = ["sensor.sigma_az_mrad=0", "sensor.sigma_el_mrad=0"]


def encounter(name, *overrides, run=0, seed=1):
    return engine.simulate(resolve(name, list(overrides)), batch.run_seed(seed, run))


def test_no_bearing_beyond_the_detection_range():
    e = encounter("thesis-A", "sensor.detection_range_m=2000")
    rng = np.linalg.norm(e.target_position - e.uav_position, axis=1)
    assert not e.valid[rng > 2000.0].any() and np.isnan(e.az[rng > 2000.0]).all()
    assert e.valid[(rng <= 2000.0) & (e.t < 18.0)].all()
    free = encounter("thesis-A")
    assert free.valid[rng > 2000.0].all()
    # the noise of the frames that remain is the unlimited camera's (streams are separate)
    np.testing.assert_array_equal(e.az[e.valid], free.az[e.valid])


def test_the_detected_fraction_matches_the_detection_probability():
    """Pd 0.8 per frame: over 20 runs' frames in view the detected fraction is 0.8 within
    4 binomial sigmas, and misses are not bunched (runs of misses as for independent frames)."""
    hits = []
    for run in range(20):
        e = encounter("thesis-C", "sensor.detection_probability=0.8", "uav.maneuvers=[]",
                      run=run)
        in_view = encounter("thesis-C", "uav.maneuvers=[]", run=run).valid
        hits.append(e.valid[in_view])
    hits = np.concatenate(hits)
    n = hits.size
    assert abs(hits.mean() - 0.8) < 4 * np.sqrt(0.8 * 0.2 / n)
    both_missed = np.mean(~hits[1:] & ~hits[:-1])
    assert both_missed == pytest.approx(0.04, abs=0.015)


def test_detection_draws_are_made_for_every_frame():
    rng1, rng2 = np.random.default_rng(4), np.random.default_rng(4)
    a = camera.detected(np.full(100, 10.0), 0.0, 0.5, rng1)
    b = camera.detected(np.full(100, 10.0), 5.0, 0.5, rng2)
    assert not b.any() and a.any()
    assert rng1.uniform() == rng2.uniform()  # the same number of draws


@pytest.mark.parametrize("name", ["thesis-B", "jsbsim-B"])
def test_a_time_stamp_bias_of_one_frame_reports_the_next_frames_line_of_sight(name):
    """The image stamped t_k taken at t_k + 0.1 s sees what the camera sees at t_(k+1): the
    bearings of a quiet camera are the next frame's, with the attitude of that instant (the UAV
    banks through its S-turn). Half a frame falls between them."""
    e0 = encounter(name, *QUIET)
    e1 = encounter(name, *QUIET, "sensor.timestamp_bias_s=0.1")
    ok = e0.valid[1:] & e1.valid[:-1]
    np.testing.assert_allclose(e1.az[:-1][ok], e0.az[1:][ok], atol=1e-9)
    np.testing.assert_allclose(e1.el[:-1][ok], e0.el[1:][ok], atol=1e-9)
    half = encounter(name, *QUIET, "sensor.timestamp_bias_s=0.05")
    ok = e0.valid[1:] & e0.valid[:-1] & half.valid[:-1]
    mid, step = 0.5 * (e0.az[1:] + e0.az[:-1]), np.abs(np.diff(e0.az))
    assert (np.abs(half.az[:-1] - mid)[ok] <= 0.5 * step[ok] + 5e-5).all()
    assert np.abs(half.az[:-1][ok] - e0.az[:-1][ok]).max() > 1e-4


def test_jitter_is_per_frame_and_has_its_sigma():
    rng = np.random.default_rng(1)
    off = camera.capture_offsets(20000, 0.001, 0.005, rng)
    assert off.mean() == pytest.approx(0.001, abs=1e-4)
    assert off.std() == pytest.approx(0.005, rel=0.03)


def test_misalignment_turns_the_camera_and_is_unknown_to_the_tracker():
    """A per-run misalignment: the bearings the tracker converts with the nominal mounting are
    off the true line of sight by the drawn angles (yaw -> azimuth, straight and level), the
    same for every frame of a run, different between runs; the draws are in the run's facts."""
    offsets = []
    for run in range(2):
        e = encounter("thesis-A", *QUIET, "sensor.misalignment_sigma_mrad=1.0",
                      "uav.maneuvers=[]", run=run)
        y, _ = e.record().level_bearings(1e-4, 1e-4)
        az, _ = bearing_of(e.target_position - e.uav_position)
        err = (y[e.valid, 0] - az[e.valid]) * 1e3
        f = engine.geometry_facts(e)
        assert err.std() < 0.05 * max(1.0, abs(err.mean()))
        # the true camera is turned by +yaw: a fixed target appears yaw to the left
        assert err.mean() == pytest.approx(-f["misalignment_yaw_mrad"], abs=0.1)
        offsets.append(err.mean())
    assert offsets[0] != pytest.approx(offsets[1], abs=0.05)


def test_per_frame_draws_are_in_the_run_table():
    e = encounter("thesis-A", "sensor.detection_probability=0.7", "sensor.timestamp_jitter_s=0.01")
    sc = e.scenario
    res = engine.track(sc, [e])
    cols = engine.run_table_columns(e, res, 0, np.zeros(len(e.t)))
    assert cols["capture_offset_s"].std() == pytest.approx(0.01, rel=0.3)
    assert (cols["valid"] <= cols["in_fov"]).all() and (cols["valid"] != cols["in_fov"]).any()
    plain = encounter("thesis-A")
    cols = engine.run_table_columns(plain, engine.track(sc, [plain]), 0, np.zeros(len(e.t)))
    assert "capture_offset_s" not in cols and "in_fov" not in cols


# ------------------------------------------------------------------ one camera model


def _cameras():
    """Three runs' cameras unlike each other: mountings, fields of view, noise, detection and
    misalignment all differ."""
    return [camera.Camera(mounting=(0.0, 0.0, 0.0), fov_az=np.radians(110), fov_el=np.radians(15),
                          sigma_az=1e-3, sigma_el=2e-3),
            camera.Camera(mounting=(0.1, -0.2, 0.3), fov_az=np.radians(30), fov_el=np.radians(30),
                          sigma_az=5e-4, sigma_el=5e-4, detection_range_m=2500.0,
                          detection_probability=0.7, misalignment_sigma_mrad=2.0),
            camera.Camera(mounting=(0.0, 0.05, -0.5), fov_az=np.radians(60),
                          fov_el=np.radians(10), sigma_az=0.0, sigma_el=0.0,
                          detection_probability=0.9, timestamp_jitter_s=0.01,
                          misalignment_sigma_mrad=0.5)]


def test_a_chunks_frames_are_each_runs_whole_run_bit_for_bit():
    """One model: a chunk's cameras imaged a frame at a time over the runs' rows (the closed
    loop's CameraRows) give, for every run, exactly what its camera gives for the whole run
    (the open loop), with the same draws; and the rows depend on nothing but themselves."""
    rng = np.random.default_rng(5)
    n_k = 200
    cams = _cameras()
    rel = rng.normal(0.0, 1500.0, (3, n_k, 3)) + [2000.0, 0.0, 0.0]
    att = rng.normal(0.0, 0.2, (3, n_k, 3))
    draws = [c.draw(n_k, {s: np.random.default_rng([7, i, j]) for j, s in enumerate(
        ("timing", "misalignment", "sensor", "detection"))}) for i, c in enumerate(cams)]
    whole = [c.image(rel[i], att[i], d) for i, (c, d) in enumerate(zip(cams, draws, strict=True))]
    rows = camera.CameraRows(cams, draws)
    for k in range(n_k):
        az, el, in_view, valid = rows.image(k, rel[:, k], att[:, k])
        for i in range(3):
            got = (az[i], el[i], in_view[i], valid[i])
            want = tuple(w[k] for w in whole[i])
            assert np.array_equal(np.array(got, float), np.array(want, float), equal_nan=True)
    for i in range(3):  # every part of the model acted
        az, el, in_view, valid = whole[i]
        assert in_view.any() and not in_view.all()
        if cams[i].detection_modelled:
            assert (valid != in_view).any()
    assert draws[1].misalignment is not None and draws[0].misalignment is None


def test_the_draws_are_the_streams_own():
    """A camera draws from each stream what the open loop always drew: the capture offsets
    (timing), three misalignment draws whatever the sigma, the noise of each angle in turn
    (sensor), one uniform per frame (detection)."""
    cam = camera.Camera(sigma_az=1e-3, sigma_el=2e-3, detection_probability=0.8,
                        timestamp_bias_s=0.002, timestamp_jitter_s=0.01,
                        misalignment_sigma_mrad=1.0)
    streams = ("timing", "misalignment", "sensor", "detection")
    d = cam.draw(50, {s: np.random.default_rng(i) for i, s in enumerate(streams)})
    ref = {s: np.random.default_rng(i) for i, s in enumerate(streams)}
    np.testing.assert_array_equal(d.offsets, cam.timestamp_bias_s
                                  + ref["timing"].normal(0.0, 1.0, 50) * cam.timestamp_jitter_s)
    np.testing.assert_array_equal(d.misalignment, ref["misalignment"].normal(0.0, 1.0, 3)
                                  * cam.misalignment_sigma_mrad * 1e-3)
    np.testing.assert_array_equal(d.noise_az, ref["sensor"].normal(0.0, cam.sigma_az, 50))
    np.testing.assert_array_equal(d.noise_el, ref["sensor"].normal(0.0, cam.sigma_el, 50))
    np.testing.assert_array_equal(d.detect_u, ref["detection"].uniform(size=50))


def test_the_open_and_the_closed_loop_see_through_one_camera():
    """A run flown unmitigated in the closed loop has the open loop's bearings, validity and
    track bit for bit (one camera model, one level-frame conversion, one attitude), kinematic
    and JSBSim truth, with a misaligned camera that misses detections."""
    from cosim.run import closed_loop

    for name in ("thesis-A", "jsbsim-A"):
        sc = resolve(name, ["duration_s=6", "sensor.misalignment_sigma_mrad=0.5",
                            "sensor.detection_probability=0.8", "sensor.mount_yaw_deg=5"])
        lr = closed_loop.fly_chunk(sc, [batch.run_seed(3, r) for r in (0, 1)], [0, 1],
                                   "unmitigated")
        encs = [engine.simulate(sc, batch.run_seed(3, r)) for r in (0, 1)]
        for got, want in zip(lr.encounters, encs, strict=True):
            assert np.array_equal(got.az, want.az, equal_nan=True), name
            assert np.array_equal(got.el, want.el, equal_nan=True), name
            assert np.array_equal(got.valid, want.valid) and not got.valid.all()
        res = engine.track(sc, encs)
        assert np.array_equal(lr.track.z, res.z, equal_nan=True)
        assert np.array_equal(lr.track.P, res.P, equal_nan=True)
