"""The electro-optical camera: bearings of the intruder in the camera frame.

One model (``Camera``), for the open loop's whole runs and the closed loop's frames alike: a
camera has a mounting (its nominal frame in the body), a field of view, noise and detection,
and a run draws what the camera adds once (``Camera.draw``). ``image`` turns rows of truth
(relative position, body attitude) into the bearings of those rows: a whole run's samples, or
one frame's rows of a chunk's runs (``CameraRows``); a row's bearing is the same bits either
way.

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

from dataclasses import dataclass

import numpy as np

from tracker import portable
from tracker.msc import bearing_of


@dataclass(frozen=True)
class Camera:
    """One camera: mounting (nominal camera-to-body roll, pitch, yaw, rad), field of view
    (half-angles, rad), noise (rad), detection (range, 0 = unlimited; probability per frame)
    and what is drawn per run (time-stamp bias and jitter, s; misalignment sigma, mrad)."""

    mounting: tuple = (0.0, 0.0, 0.0)
    fov_az: float = np.pi
    fov_el: float = np.pi / 2
    sigma_az: float = 0.0
    sigma_el: float = 0.0
    detection_range_m: float = 0.0
    detection_probability: float = 1.0
    timestamp_bias_s: float = 0.0
    timestamp_jitter_s: float = 0.0
    misalignment_sigma_mrad: float = 0.0

    @classmethod
    def from_sensor(cls, sensor):
        """The camera of a scenario's ``sensor`` table."""
        return cls(tuple(float(a) for a in np.deg2rad([
            sensor["mount_roll_deg"], sensor["mount_pitch_deg"], sensor["mount_yaw_deg"]])),
            float(np.deg2rad(sensor["fov_az_deg"])), float(np.deg2rad(sensor["fov_el_deg"])),
            sensor["sigma_az_mrad"] * 1e-3, sensor["sigma_el_mrad"] * 1e-3,
            sensor["detection_range_m"], sensor["detection_probability"],
            sensor["timestamp_bias_s"], sensor["timestamp_jitter_s"],
            sensor["misalignment_sigma_mrad"])

    @property
    def detection_modelled(self):
        """Whether detection can fail in view (a range limit or a probability below 1)."""
        return self.detection_range_m > 0 or self.detection_probability < 1

    @property
    def timed(self):
        """Whether images are taken off their stamps (a time-stamp bias or jitter)."""
        return bool(self.timestamp_bias_s or self.timestamp_jitter_s)

    def nominal_to_body(self):
        """The nominal camera frame in the body (3, 3): what the tracker is told."""
        return body_to_ned(np.asarray(self.mounting, float))

    def draw(self, n, rngs):
        """What this camera draws for a run of n frames, each from its stream of ``rngs``
        (``engine.STREAMS``), whatever the settings (a setting never shifts another draw)."""
        offsets = capture_offsets(n, self.timestamp_bias_s, self.timestamp_jitter_s,
                                  rngs["timing"])
        mis, facts = run_misalignment(self.misalignment_sigma_mrad, rngs["misalignment"])
        noise_az = rngs["sensor"].normal(0.0, self.sigma_az, n)
        noise_el = rngs["sensor"].normal(0.0, self.sigma_el, n)
        detect_u = rngs["detection"].uniform(size=n)
        return CameraDraws(offsets, mis, facts, noise_az, noise_el, detect_u)

    def true_to_body(self, draws):
        """The run's true camera frame in the body (3, 3): the nominal one, misaligned."""
        nominal = self.nominal_to_body()
        if draws.misalignment is None:
            return nominal
        return _times(nominal, body_to_ned(draws.misalignment))

    def image(self, relative_position, attitude, draws):
        """A whole run's bearings: az, el (K,) (NaN where none), in_view and valid (K,) of its
        samples' truth (relative position (K, 3) NED, body attitude (K, 3)) and ``draws``."""
        k = len(relative_position)
        return image(relative_position, attitude, np.broadcast_to(self.true_to_body(draws),
                                                                  (k, 3, 3)),
                     self.fov_az, self.fov_el, draws.noise_az, draws.noise_el, draws.detect_u,
                     self.detection_probability, self.detection_range_m,
                     self.detection_modelled)


@dataclass
class CameraDraws:
    """What a run's camera drew: capture offsets (K,) (s, the time each image is taken at
    relative to its stamp), the misalignment (3,) (None without one) and its facts, the noise
    (K,) of each angle and a uniform (K,) per frame for the detection."""

    offsets: np.ndarray
    misalignment: np.ndarray | None
    facts: dict
    noise_az: np.ndarray
    noise_el: np.ndarray
    detect_u: np.ndarray


class CameraRows:
    """The cameras of a chunk's runs side by side, imaged a frame at a time (the closed loop):
    row i is run i's camera with its draws."""

    def __init__(self, cameras, draws):
        self.cameras = list(cameras)
        n = len(self.cameras)
        self.to_body = np.stack([c.true_to_body(d) for c, d in zip(cameras, draws,
                                                                      strict=True)])
        self.nominal = np.stack([c.nominal_to_body() for c in cameras])
        self.fov_az = np.array([c.fov_az for c in cameras])
        self.fov_el = np.array([c.fov_el for c in cameras])
        self.det_p = np.array([c.detection_probability for c in cameras])
        self.det_range = np.array([c.detection_range_m for c in cameras])
        self.modelled = np.array([c.detection_modelled for c in cameras])
        self.noise_az = np.stack([d.noise_az for d in draws]) if n else None
        self.noise_el = np.stack([d.noise_el for d in draws]) if n else None
        self.detect_u = np.stack([d.detect_u for d in draws]) if n else None

    def image(self, k, relative_position, attitude):
        """Frame k's bearings of every row: az, el (N,) (NaN where none), in_view, valid."""
        return image(relative_position, attitude, self.to_body, self.fov_az, self.fov_el,
                     self.noise_az[:, k], self.noise_el[:, k], self.detect_u[:, k],
                     self.det_p, self.det_range, self.modelled)


def image(relative_position, attitude, to_body, fov_az, fov_el, noise_az, noise_el, detect_u,
          detection_probability, detection_range_m, detection_modelled):
    """The camera model, row by row: the bearing of each row's line of sight (relative
    position (R, 3) NED) in its true camera frame (to_body (R, 3, 3), the camera-to-body
    rotation; attitude (R, 3) body roll, pitch, yaw), in view when the true bearing lies within
    the half-angles fov_az, fov_el, plus the row's noise; detected where the uniform draw lies
    below the detection probability and the range within the detection range (0: unlimited).
    The parameters are per row (R,) or one for all. Returns az, el (R,) (NaN where not valid),
    in_view and valid (R,) (valid: in view and, where detection is modelled, detected)."""
    rel = np.asarray(relative_position, float)
    los_body = _transposed_times(body_to_ned(attitude), rel)
    az, el = bearing_of(_transposed_times(np.asarray(to_body, float), los_body), portable)
    range_m = np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
                      + rel[..., 2] * rel[..., 2])
    in_view = (np.abs(az) < fov_az) & (np.abs(el) < fov_el)
    az = az + noise_az
    el = el + noise_el
    seen = detect_u < detection_probability
    seen &= np.where(np.asarray(detection_range_m) > 0, range_m <= detection_range_m, True)
    valid = in_view & np.where(detection_modelled, seen, True)
    return np.where(valid, az, np.nan), np.where(valid, el, np.nan), in_view, valid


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
    """The model (``image``) with a camera given by its parts, no detection model:
    relative_position (K, 3) NED target minus own-ship; attitude (K, 3) roll, pitch, yaw;
    mounting (3,) camera-to-body roll, pitch, yaw; misalignment (3,) roll, pitch, yaw of the
    true camera frame in the nominal one (rad); noise from ``rng`` (none without one).
    Returns az, el (K,) and valid (K,)."""
    rel = np.asarray(relative_position, float)
    k = len(rel)
    to_body = body_to_ned(np.asarray(mounting, float))
    if misalignment is not None:
        to_body = _times(to_body, body_to_ned(np.asarray(misalignment, float)))
    noise_az = rng.normal(0.0, sigma_az, k) if rng is not None else 0.0
    noise_el = rng.normal(0.0, sigma_el, k) if rng is not None else 0.0
    az, el, _, valid = image(rel, np.asarray(attitude, float).reshape(k, 3),
                             np.broadcast_to(to_body, (k, 3, 3)), fov_az, fov_el, noise_az,
                             noise_el, np.zeros(k), 1.0, 0.0, False)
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
