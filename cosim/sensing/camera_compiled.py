"""The camera model's rows (``camera.image``), compiled with numba: each row's attitude to a
rotation, its line of sight into the true camera frame, the bearing, the field of view, the
noise and the detection draw, with ``tracker.portable``'s functions of one float
(``tracker.portable_compiled``), so the bearings are the same bits on every machine.

Why compiled: a closed loop images one frame of one run at a time, where numpy's per-call
overhead on rows of one is nearly all the cost (0.70 ms a frame, 27 % of a risk study's arm,
profiled on daa-risk; compiled, 0.08 ms); here a row costs its arithmetic. The operations and
their order are those of the numpy formulation written out in
``tests/cosim/sensing/test_camera_compiled.py``, which holds the two equal bit for bit.
Compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tracker.portable import MAX_ANGLE
from tracker.portable_compiled import arctan2, exp, sincos


def _jit(fn):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _rows(rel, att, to_body, fov_az, fov_el, noise_az, noise_el, detect_u, det_p, det_range,
          modelled, det_width, det_reach, az_out, el_out, in_view_out, valid_out):
    for i in range(rel.shape[0]):
        a0, a1, a2 = att[i, 0], att[i, 1], att[i, 2]
        if not (abs(a0) < MAX_ANGLE and abs(a1) < MAX_ANGLE and abs(a2) < MAX_ANGLE):
            raise ValueError("camera: attitude angles must be finite")
        r0, r1, r2 = rel[i, 0], rel[i, 1], rel[i, 2]
        if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2)):
            raise ValueError("camera: the relative position must be finite")
        sr, cr = sincos(a0)
        sp, cp = sincos(a1)
        sy, cy = sincos(a2)
        # body to NED (yaw, then pitch, then roll), the columns of camera.body_to_ned
        m00, m10, m20 = cp * cy, cp * sy, -sp
        m01 = sr * sp * cy - cr * sy
        m11 = sr * sp * sy + cr * cy
        m21 = sr * cp
        m02 = cr * sp * cy + sr * sy
        m12 = cr * sp * sy - sr * cy
        m22 = cr * cp
        b0 = m00 * r0 + m10 * r1 + m20 * r2  # M^T rel: the line of sight in the body frame
        b1 = m01 * r0 + m11 * r1 + m21 * r2
        b2 = m02 * r0 + m12 * r1 + m22 * r2
        t = to_body[i]
        c0 = t[0, 0] * b0 + t[1, 0] * b1 + t[2, 0] * b2  # ... and in the camera frame
        c1 = t[0, 1] * b0 + t[1, 1] * b1 + t[2, 1] * b2
        c2 = t[0, 2] * b0 + t[1, 2] * b1 + t[2, 2] * b2
        az = arctan2(c1, c0)
        el = arctan2(-c2, math.sqrt(c0 * c0 + c1 * c1))
        range_m = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        in_view = abs(az) < fov_az[i] and abs(el) < fov_el[i]
        az = az + noise_az[i]
        el = el + noise_el[i]
        valid = in_view
        if modelled[i]:
            r50, width = det_range[i], det_width[i]
            if r50 > 0.0:
                if width > 0.0:
                    factor = 1.0 / (1.0 + exp((range_m - r50) / width)) \
                        if range_m <= det_reach[i] else 0.0
                else:
                    factor = 1.0 if range_m <= r50 else 0.0
            else:
                factor = 1.0
            valid = in_view and detect_u[i] < det_p[i] * factor
        az_out[i] = az if valid else np.nan
        el_out[i] = el if valid else np.nan
        in_view_out[i] = in_view
        valid_out[i] = valid


def _per_row(v, n, dtype=float):
    """A parameter (one for all, or per row) as n rows (numba takes any strides)."""
    a = np.asarray(v, dtype)
    if a.shape == (n,):
        return a
    if a.ndim == 0:
        return np.full(n, a)
    return np.broadcast_to(a.reshape(-1), (n,)).copy()


def image(relative_position, attitude, to_body, fov_az, fov_el, noise_az, noise_el, detect_u,
          detection_probability, detection_range_m, detection_modelled, detection_width_m=0.0,
          detection_reach_m=0.0):
    """``camera.image``'s rows, compiled (its arguments and returns)."""
    rel = np.asarray(relative_position, float)
    shape = rel.shape[:-1]
    rel = rel.reshape(-1, 3)
    n = rel.shape[0]
    to_body = np.asarray(to_body, float)
    if to_body.shape != (n, 3, 3):
        to_body = np.broadcast_to(to_body.reshape(-1, 3, 3), (n, 3, 3)).copy()
    az, el = np.empty(n), np.empty(n)
    in_view, valid = np.empty(n, bool), np.empty(n, bool)
    _rows(rel, np.asarray(attitude, float).reshape(n, 3), to_body, _per_row(fov_az, n),
          _per_row(fov_el, n), _per_row(noise_az, n), _per_row(noise_el, n),
          _per_row(detect_u, n), _per_row(detection_probability, n),
          _per_row(detection_range_m, n), _per_row(detection_modelled, n, bool),
          _per_row(detection_width_m, n), _per_row(detection_reach_m, n), az, el, in_view, valid)
    return az.reshape(shape), el.reshape(shape), in_view.reshape(shape), valid.reshape(shape)
