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
