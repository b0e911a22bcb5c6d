"""The electro-optical camera: bearings of the intruder in the camera frame.

Noise is Gaussian in azimuth and elevation; the field of view (half-angles) is applied in the
camera frame to the *true* bearing, and a sample out of view is reported invalid (NaN).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.msc import bearing_of


def camera_bearings(relative_position, attitude, mounting, sigma_az, sigma_el, fov_az, fov_el,
                    rng=None):
    """relative_position (K, 3) NED target minus own-ship; attitude (K, 3) roll, pitch, yaw;
    mounting (3,) camera-to-body roll, pitch, yaw. Returns az, el (K,) and valid (K,)."""
    att = np.asarray(attitude, float)
    body_to_ned = Rotation.from_euler("ZYX", att[:, ::-1])
    cam_to_body = Rotation.from_euler("ZYX", np.asarray(mounting, float)[::-1])
    los_cam = (body_to_ned * cam_to_body).inv().apply(np.asarray(relative_position, float))
    az, el = bearing_of(los_cam)
    valid = (np.abs(az) < fov_az) & (np.abs(el) < fov_el)
    if rng is not None:
        az = az + rng.normal(0.0, sigma_az, az.shape)
        el = el + rng.normal(0.0, sigma_el, el.shape)
    az = np.where(valid, az, np.nan)
    el = np.where(valid, el, np.nan)
    return az, el, valid
