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

- a detection range: no bearing beyond it (``sensor.detection_model = "cut"``,
  ``sensor.detection_range_m``, 0 = unlimited), or a chance of detection per frame that falls
  with range (``"logistic"``: 1 / (1 + exp((r - r50) / width)), 50 % at
  ``detection_range_m``, taken as 0 beyond ``detection_reach_m``, where it is below 1e-3);
- a detection probability per frame within range and view (``sensor.detection_probability``,
  times the logistic's), one uniform draw per frame;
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

from ..scenario.schema import CAMERA_KEYS, detection_reach_m
from . import camera_compiled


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
    detection_width_m: float = 0.0  # > 0: the logistic's scale; 0: the cut at the range
    detection_reach_m: float = 0.0  # the farthest detection (0: unlimited)

    @classmethod
    def from_sensor(cls, sensor):
        """The camera of a scenario's ``sensor`` table."""
        logistic = sensor["detection_model"] == "logistic"
        return cls(tuple(float(a) for a in np.deg2rad([
            sensor["mount_roll_deg"], sensor["mount_pitch_deg"], sensor["mount_yaw_deg"]])),
            float(np.deg2rad(sensor["fov_az_deg"])), float(np.deg2rad(sensor["fov_el_deg"])),
            sensor["sigma_az_mrad"] * 1e-3, sensor["sigma_el_mrad"] * 1e-3,
            sensor["detection_range_m"], sensor["detection_probability"],
            sensor["timestamp_bias_s"], sensor["timestamp_jitter_s"],
            sensor["misalignment_sigma_mrad"],
            float(sensor["detection_width_m"]) if logistic else 0.0,
            float(detection_reach_m(sensor)))

    @property
    def detection_modelled(self):
        """Whether detection can fail in view (a range limit or a probability below 1)."""
        return self.detection_range_m > 0 or self.detection_probability < 1

    def detection_chance(self, range_m):
        """The chance of a detection per frame in view at ``range_m`` (m, any shape)."""
        return detection_chance(range_m, self.detection_probability, self.detection_range_m,
                                self.detection_width_m, self.detection_reach_m)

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
                     self.detection_modelled, self.detection_width_m, self.detection_reach_m)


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
        self.det_width = np.array([c.detection_width_m for c in cameras])
        self.det_reach = np.array([c.detection_reach_m for c in cameras])
        self.noise_az = np.stack([d.noise_az for d in draws]) if n else None
        self.noise_el = np.stack([d.noise_el for d in draws]) if n else None
        self.detect_u = np.stack([d.detect_u for d in draws]) if n else None

    def image(self, k, relative_position, attitude):
        """Frame k's bearings of every row: az, el (N,) (NaN where none), in_view, valid."""
        return image(relative_position, attitude, self.to_body, self.fov_az, self.fov_el,
                     self.noise_az[:, k], self.noise_el[:, k], self.detect_u[:, k],
                     self.det_p, self.det_range, self.modelled, self.det_width,
                     self.det_reach)


def detection_chance(range_m, detection_probability, detection_range_m, detection_width_m=0.0,
                     detection_reach_m=0.0):
    """The chance of a detection per frame in view at ``range_m``: ``detection_probability``
    within the cut at ``detection_range_m`` (width 0; range 0: unlimited), or times the
    logistic 1 / (1 + exp((r - r50) / width)) with r50 = ``detection_range_m``, 0 beyond
    ``detection_reach_m``. Parameters per row or one for all."""
    range_m = np.asarray(range_m, float)
    r50 = np.asarray(detection_range_m, float)
    width = np.asarray(detection_width_m, float)
    reach = np.asarray(detection_reach_m, float)
    logistic = width > 0
    with np.errstate(over="ignore"):
        curve = 1.0 / (1.0 + portable.exp((range_m - r50) / np.where(logistic, width, 1.0)))
    within = np.where(logistic, range_m <= reach, range_m <= r50)
    factor = np.where(r50 > 0, np.where(within, np.where(logistic, curve, 1.0), 0.0), 1.0)
    return detection_probability * factor


def image(relative_position, attitude, to_body, fov_az, fov_el, noise_az, noise_el, detect_u,
          detection_probability, detection_range_m, detection_modelled, detection_width_m=0.0,
          detection_reach_m=0.0):
    """The camera model, row by row: the bearing of each row's line of sight (relative
    position (R, 3) NED) in its true camera frame (to_body (R, 3, 3), the camera-to-body
    rotation; attitude (R, 3) body roll, pitch, yaw), in view when the true bearing lies within
    the half-angles fov_az, fov_el, plus the row's noise; detected where the uniform draw lies
    below the chance of detection at the row's range (``detection_chance``). The parameters
    are per row (R,) or one for all. Returns az, el (R,) (NaN where not valid), in_view and
    valid (R,) (valid: in view and, where detection is modelled, detected)."""
    # Compiled (camera_compiled): a closed loop images a row at a time
    return camera_compiled.image(relative_position, attitude, to_body, fov_az, fov_el, noise_az,
                                 noise_el, detect_u, detection_probability, detection_range_m,
                                 detection_modelled, detection_width_m, detection_reach_m)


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
    return draws < detection_chance(range_m, detection_probability, detection_range_m)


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


# ------------------------------------------------------------------ more than one camera


class Cameras:
    """The cameras of a run (``sensor.cameras``; [] is the one camera of the sensor table):
    each with its mounting, field of view and noise, and the sensor table's detection, time
    stamps and misalignment, each drawn on its own. They are triggered together: every camera
    images at camera 0's capture instants. A frame's bearing is one camera's: of the cameras
    that detect the intruder, the one that sees it nearest its boresight (``choose``), so the
    tracker gets one bearing per frame, with the mounting of the camera that took it."""

    def __init__(self, cameras):
        self.cameras = list(cameras)

    @classmethod
    def from_sensor(cls, sensor):
        """The cameras of a scenario's ``sensor`` table."""
        tables = sensor.get("cameras") or [{}]
        return cls(Camera.from_sensor({**sensor, **{k: t[k] for k in CAMERA_KEYS if k in t}})
                   for t in tables)

    def __len__(self):
        return len(self.cameras)

    @property
    def detection_modelled(self):
        return any(c.detection_modelled for c in self.cameras)

    @property
    def timed(self):
        return self.cameras[0].timed

    def draw(self, n, rngs):
        """Each camera's draws (a list of ``CameraDraws``): camera 0's from the run's streams
        as a single camera draws them, camera i's from streams of its own (``camera_streams``),
        so adding a camera changes none of the first one's draws."""
        return [c.draw(n, rngs if i == 0 else camera_streams(rngs, i))
                for i, c in enumerate(self.cameras)]

    @staticmethod
    def facts(draws):
        """The run's facts of what the cameras drew (camera i > 0's prefixed ``camera{i}_``)."""
        out = dict(draws[0].facts)
        for i, d in enumerate(draws[1:], 1):
            out.update({f"camera{i}_{k}": v for k, v in d.facts.items()})
        return out

    def mountings(self):
        """The cameras' nominal mountings (C, 3) (roll, pitch, yaw in the body, rad)."""
        return np.array([c.mounting for c in self.cameras], float)

    def mounting_of(self, index):
        """The mounting the tracker is given: (3,) with one camera, else the rows' (K, 3)."""
        if len(self.cameras) == 1:
            return np.asarray(self.cameras[0].mounting, float)
        return self.mountings()[index]

    def image(self, relative_position, attitude, draws):
        """A whole run's bearings (``Camera.image``) from all cameras: az, el (K,), in_view (in
        any camera's view), valid (K,) and the index (K,) of the camera each bearing is from."""
        shots = [c.image(relative_position, attitude, d)
                 for c, d in zip(self.cameras, draws, strict=True)]
        return choose(shots, [c.fov_az for c in self.cameras],
                      [c.fov_el for c in self.cameras])


def choose(shots, fov_az, fov_el):
    """One bearing per row of the cameras' ``shots`` (az, el, in_view, valid per camera):
    the valid one nearest its camera's boresight (the largest of |az| / fov_az and
    |el| / fov_el of the measured bearing, the lowest index on a tie). Returns az, el, in_view
    (any camera's), valid (any camera's) and the index of the camera chosen (0 where none)."""
    if len(shots) == 1:
        az, el, in_view, valid = shots[0]
        return az, el, in_view, valid, np.zeros(np.shape(valid), int)
    az = np.stack([s[0] for s in shots])
    el = np.stack([s[1] for s in shots])
    valid = np.stack([s[3] for s in shots])
    fa = np.stack([np.broadcast_to(np.asarray(f, float), az.shape[1:]) for f in fov_az])
    fe = np.stack([np.broadcast_to(np.asarray(f, float), az.shape[1:]) for f in fov_el])
    off = np.where(valid, np.maximum(np.abs(np.nan_to_num(az)) / fa,
                                     np.abs(np.nan_to_num(el)) / fe), np.inf)
    index = np.argmin(off, axis=0)
    pick = index[None]
    return (np.take_along_axis(az, pick, 0)[0], np.take_along_axis(el, pick, 0)[0],
            np.any(np.stack([s[2] for s in shots]), axis=0), np.any(valid, axis=0), index)


def camera_streams(rngs, i):
    """Camera i's (i > 0) streams by the names ``Camera.draw`` uses: children of the run's
    ``cameras`` stream's seed, one set per camera."""
    seq = rngs["cameras"].bit_generator.seed_seq
    names = ("sensor", "detection", "timing", "misalignment")
    return {name: np.random.default_rng(np.random.SeedSequence(
        seq.entropy, spawn_key=(*seq.spawn_key, i, j))) for j, name in enumerate(names)}


class CamerasRows:
    """The cameras of a chunk's runs side by side (the closed loop), one ``CameraRows`` per
    camera index; every run has the same number of cameras."""

    def __init__(self, sets, draws):
        counts = {len(s) for s in sets}
        if len(counts) > 1:
            raise ValueError("the runs of a chunk have different numbers of cameras")
        c = counts.pop() if counts else 1
        self.rows = [CameraRows([s.cameras[j] for s in sets], [d[j] for d in draws])
                     for j in range(c)]
        self.nominals = np.stack([r.nominal for r in self.rows]) if sets else None

    def image(self, k, relative_position, attitude):
        """Frame k's bearings of every row: az, el (N,), in_view, valid, the camera index (N,)
        and the chosen cameras' nominal camera-to-body rotations (N, 3, 3)."""
        shots = [r.image(k, relative_position, attitude) for r in self.rows]
        az, el, in_view, valid, index = choose(shots, [r.fov_az for r in self.rows],
                                               [r.fov_el for r in self.rows])
        nominal = self.nominals[index, np.arange(len(index))]
        return az, el, in_view, valid, index, nominal
