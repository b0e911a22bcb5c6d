"""The compiled camera (cosim.sensing.camera_compiled) against the camera model written in
numpy with tracker.portable: every bearing, view and detection the same bits, on rows with and
without the declaration curve, the hard cut and no detection model."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.sensing import camera
from tracker import portable
from tracker.msc import bearing_of


def _transposed_times(m, v):
    """m^T v for (..., 3, 3) and (..., 3), term by term."""
    return np.stack([m[..., 0, j] * v[..., 0] + m[..., 1, j] * v[..., 1] + m[..., 2, j] * v[..., 2]
                     for j in range(3)], axis=-1)


def numpy_image(rel, attitude, to_body, fov_az, fov_el, noise_az, noise_el, detect_u, det_p,
                det_range, modelled, det_width, det_reach):
    """The camera model in numpy, row-vectorised (what camera.image computed before it was
    compiled)."""
    los_body = _transposed_times(camera.body_to_ned(attitude), rel)
    az, el = bearing_of(_transposed_times(to_body, los_body), portable)
    range_m = np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
                      + rel[..., 2] * rel[..., 2])
    in_view = (np.abs(az) < fov_az) & (np.abs(el) < fov_el)
    az, el = az + noise_az, el + noise_el
    seen = detect_u < camera.detection_chance(range_m, det_p, det_range, det_width, det_reach)
    valid = in_view & np.where(modelled, seen, True)
    return np.where(valid, az, np.nan), np.where(valid, el, np.nan), in_view, valid


@pytest.mark.parametrize("per_row", [False, True])
def test_the_compiled_camera_is_the_numpy_model_bit_for_bit(per_row):
    rng = np.random.default_rng(5)
    n = 20_000
    rel = rng.normal(0, 3000, (n, 3))
    rel[:50] = rng.normal(0, 1, (50, 3))  # a few lines of sight near the own-ship
    att = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.5, 0.5, n),
                           rng.uniform(-np.pi, np.pi, n)])
    mount = np.column_stack([rng.normal(0, 0.02, n), rng.normal(0, 0.05, n),
                             rng.choice([0.0, np.pi], n)])
    to_body = camera.body_to_ned(mount)
    args = [np.deg2rad(110.0), np.deg2rad(30.0), rng.normal(0, 1e-3, n), rng.normal(0, 1e-3, n),
            rng.uniform(size=n), 0.95, 4000.0, True, 600.0, 6000.0]
    if per_row:  # each row its own camera: the curve, the hard cut, unlimited, no model
        kind = rng.integers(0, 4, n)
        args[0] = rng.uniform(0.3, 2.0, n)
        args[1] = rng.uniform(0.2, 0.8, n)
        args[5] = rng.uniform(0.5, 1.0, n)
        args[6] = np.where(kind == 2, 0.0, rng.uniform(1000, 6000, n))
        args[7] = kind != 3
        args[8] = np.where(kind == 1, 0.0, rng.uniform(100, 900, n))
        args[9] = args[6] + 4 * args[8]
    want = numpy_image(rel, att, to_body, *args)
    got = camera.image(rel, att, to_body, *args)
    for w, g in zip(want, got, strict=True):
        assert w.shape == g.shape and w.dtype == g.dtype
        assert np.array_equal(w, g, equal_nan=True)
        if w.dtype == float:
            assert np.array_equal(w.view(np.int64), g.view(np.int64))
    assert 0 < got[3].sum() < n  # some rows seen, some not


def test_a_non_finite_row_is_refused():
    ok = dict(to_body=np.eye(3)[None], fov_az=1.0, fov_el=1.0, noise_az=0.0, noise_el=0.0,
              detect_u=0.0, detection_probability=1.0, detection_range_m=0.0,
              detection_modelled=False)
    with pytest.raises(ValueError, match="relative position"):
        camera.image(np.array([[np.nan, 0.0, 0.0]]), np.zeros((1, 3)), **ok)
    with pytest.raises(ValueError, match="attitude"):
        camera.image(np.array([[1.0, 0.0, 0.0]]), np.array([[np.inf, 0.0, 0.0]]), **ok)
