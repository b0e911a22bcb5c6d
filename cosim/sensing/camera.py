"""The electro-optical camera: bearings of the intruder in the camera frame.

Noise is Gaussian in azimuth and elevation; the field of view (half-angles) is applied in the
camera frame to the *true* bearing, and a sample out of view is reported invalid (NaN).

What a DAA camera adds (all off by default, each drawn from its own stream of the run):

- a detection range: no bearing beyond it (``sensor.detection_range_m``, 0 = unlimited);
- a detection probability per frame within range and view (``sensor.detection_probability``),
  one uniform draw per frame;
- time-stamp errors: the image is taken at ``t + bias + jitter`` (jitter Gaussian, per frame)
  and stamped ``t``, so the bearing is the line of sight of that instant, seen with the
  camera's attitude of that instant (the truth supplies both; see ``cosim.run.engine``);
- a misalignment: the true camera frame is the nominal mounting turned by small roll, pitch
  and yaw angles drawn once per run from N(0, sigma), which the tracker does not know (it is
  given the nominal mounting).
"""

from __future__ import annotations

import numpy as np

from tracker import portable
from tracker.msc import bearing_of


def body_to_ned(attitude):
    """The rotation matrices (..., 3, 3) of roll, pitch, yaw angles (..., 3) (yaw, then pitch,
    then roll: scipy's ``from_euler("ZYX", [yaw, pitch, roll])``), through
    ``tracker.portable``: the same bits on every machine."""
    att = np.asarray(attitude, float)
    sines, cosines = portable.sincos(att)
    sr, sp, sy = (sines[..., i] for i in range(3))
    cr, cp, cy = (cosines[..., i] for i in range(3))
    m = np.empty(att.shape[:-1] + (3, 3))
    m[..., 0, 0], m[..., 1, 0], m[..., 2, 0] = cp * cy, cp * sy, -sp
    m[..., 0, 1] = sr * sp * cy - cr * sy
    m[..., 1, 1] = sr * sp * sy + cr * cy
    m[..., 2, 1] = sr * cp
    m[..., 0, 2] = cr * sp * cy + sr * sy
    m[..., 1, 2] = cr * sp * sy - sr * cy
    m[..., 2, 2] = cr * cp
    return m


def _times(a, b):
    """a @ b for (..., 3, 3) stacks, term by term (no BLAS: the same bits anywhere)."""
    return np.stack([np.stack([a[..., i, 0] * b[..., 0, j] + a[..., i, 1] * b[..., 1, j]
                               + a[..., i, 2] * b[..., 2, j] for j in range(3)], axis=-1)
                     for i in range(3)], axis=-2)


def _transposed_times(m, v):
    """m^T v for (..., 3, 3) and (..., 3), term by term."""
    return np.stack([m[..., 0, j] * v[..., 0] + m[..., 1, j] * v[..., 1] + m[..., 2, j] * v[..., 2]
                     for j in range(3)], axis=-1)


def camera_bearings(relative_position, attitude, mounting, sigma_az, sigma_el, fov_az, fov_el,
                    rng=None, misalignment=None):
    """relative_position (K, 3) NED target minus own-ship; attitude (K, 3) roll, pitch, yaw;
    mounting (3,) camera-to-body roll, pitch, yaw; misalignment (3,) roll, pitch, yaw of the
    true camera frame in the nominal one (rad). Returns az, el (K,) and valid (K,)."""
    cam_to_body = body_to_ned(mounting)
    if misalignment is not None:
        cam_to_body = _times(cam_to_body, body_to_ned(misalignment))
    los_body = _transposed_times(body_to_ned(attitude), np.asarray(relative_position, float))
    los_cam = _transposed_times(cam_to_body, los_body)
    az, el = bearing_of(los_cam, portable)
    valid = (np.abs(az) < fov_az) & (np.abs(el) < fov_el)
    if rng is not None:
        az = az + rng.normal(0.0, sigma_az, az.shape)
        el = el + rng.normal(0.0, sigma_el, el.shape)
    az = np.where(valid, az, np.nan)
    el = np.where(valid, el, np.nan)
    return az, el, valid


def detected(range_m, detection_range_m, detection_probability, rng):
    """Frames (K,) on which the camera detects the intruder: within ``detection_range_m``
    (0 = unlimited) and, independently per frame, with ``detection_probability``. The
    uniform draws are made for every frame whatever the settings, so the stream's use does not
    depend on them."""
    range_m = np.asarray(range_m, float)
    draws = rng.uniform(size=range_m.shape)
    ok = draws < detection_probability
    if detection_range_m > 0.0:
        ok &= range_m <= detection_range_m
    return ok


def capture_offsets(n, bias_s, jitter_s, rng):
    """The time (s) at which each of ``n`` frames is really taken, relative to its stamp."""
    return bias_s + rng.normal(0.0, 1.0, n) * jitter_s


def misalignment(sigma_rad, rng):
    """This run's camera misalignment (3,): roll, pitch, yaw from N(0, sigma) each."""
    return rng.normal(0.0, 1.0, 3) * sigma_rad


def run_misalignment(sigma_mrad, rng):
    """A run's camera misalignment (rad, (3,)) and its facts (``misalignment_roll_mrad``, ...),
    or (None, {}) without one; its three draws are taken from ``rng`` either way, so the
    run's other streams do not depend on the setting."""
    unit = misalignment(1.0, rng)
    if sigma_mrad <= 0:
        return None, {}
    mis = unit * sigma_mrad * 1e-3
    return mis, {f"misalignment_{a}_mrad": float(m * 1e3)
                 for a, m in zip(("roll", "pitch", "yaw"), mis, strict=True)}
