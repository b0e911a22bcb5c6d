"""The trajectories of a run's recording: both aircraft (their poses and markers), the camera
on the UAV with its field of view, the bearings and the line of sight, the trails, and the
top-down map.

World frame: the scenario's local North-East-Down frame, declared to the viewer as
``ViewCoordinates.FRD`` (x north = "forward", y east = "right", z down: right-handed, up is -z).
The aircraft poses use the 120 Hz JSBSim states where the run has them
(``Encounter.full_rate``), with the sample-time rows replaced by the run's own sample values so
that the two agree exactly; everything else is on the sample grid.

Trails: each row of a trail entity is the whole path so far (a line strip), so a trail is right
at any time cursor in any view, without depending on a blueprint's visible-time-range override
(which a view the user adds would not have). Its cost is bounded by ``trail_strips``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import rerun as rr
from scipy.spatial.transform import Rotation

from tracker.msc import los_basis

from .palette import (
    BEARING_COLOR,
    ESTIMATE_COLOR,
    FOV_COLOR,
    LOS_COLOR,
    TARGET_COLOR,
    UAV_COLOR,
)
from .rerun_sends import rgba, send, send_strips, static
from .scene import has_truth, initial_range

TRAIL_MAX_POINTS = 100  # about this many points per trail strip at most
TRAIL_MAX_ROWS = 1000  # trail strips per run (every sample up to this many samples)

# Entity paths.
WORLD = "world"
UAV = "world/uav"
CAMERA = "world/uav/camera"
BEARING = "world/uav/camera/bearing"
TARGET = "world/intruder"
LOS = "world/line_of_sight"
TRAIL_UAV = "world/trails/uav"
TRAIL_TARGET = "world/trails/intruder"
MAP = "map"  # top-down map: x east, y north up (2D: (east, -north) m)
MAP_UAV, MAP_TARGET, MAP_ESTIMATE = "map/uav", "map/intruder", "map/estimate"
MAP_TRAIL_UAV, MAP_TRAIL_TARGET = "map/trails/uav", "map/trails/intruder"
MAP_TRAIL_ESTIMATE, MAP_BEARING = "map/trails/estimate", "map/bearing"


def bearing_rows(enc):
    """The rows with a bearing: valid, both angles finite."""
    return np.asarray(enc.valid, bool) & np.isfinite(enc.az) & np.isfinite(enc.el)


def ray_lengths(enc, res, i, ok):
    """How far each row's bearing is drawn (m): to the true range; without truth to the
    estimated range (``ok``: the rows with an estimate), or the initial guess before the track
    starts."""
    if has_truth(enc):
        return np.linalg.norm(enc.target_position - enc.uav_position, axis=1)
    with np.errstate(divide="ignore"):
        return np.where(ok, 1.0 / np.where(ok, res.z[i][:, 0], 1.0), initial_range(enc))


def log_trajectories(rec, enc, bearing, r_ray, fov_radius, marker_size):
    """The 3D scene of the aircraft: the world frame, both aircraft (the own-ship alone without
    truth) with their trails, the camera with its field of view, the bearings (``bearing``: the
    rows with one, drawn ``r_ray`` long) and, with truth, the line of sight where there is no
    bearing. Returns the entity paths logged."""
    t = np.asarray(enc.t, float)
    truth = has_truth(enc)
    entities = [WORLD, UAV, CAMERA, BEARING, TRAIL_UAV]
    static(rec, WORLD, rr.ViewCoordinates.FRD)  # NED: x north, y east, z down
    # Aircraft: pose (the entity's Transform3D) and a body-frame marker.
    sides = [("uav", UAV, UAV_COLOR, "UAV")]
    if truth:
        sides.append(("target", TARGET, TARGET_COLOR, "intruder"))
        entities += [TARGET, LOS, TRAIL_TARGET]
    for side, entity, color, label in sides:
        tp, p, a = aircraft_pose(enc, side)
        send(rec, entity, tp,
             rr.Transform3D.columns(translation=p, quaternion=euler_quaternions(a)))
        static(rec, entity, _aircraft_marker(marker_size, color, label))
    # The camera, mounted in the body, with its field-of-view outline; the measured bearings in
    # the camera frame, drawn ``r_ray`` long (ray_lengths).
    sen = enc.scenario["sensor"]
    fov_az, fov_el = math.radians(sen["fov_az_deg"]), math.radians(sen["fov_el_deg"])
    mounting = np.asarray(enc.mounting, float)
    if mounting.ndim == 1 or np.all(mounting == mounting[0]):
        m0 = mounting if mounting.ndim == 1 else mounting[0]
        static(rec, CAMERA, *_camera(tuple(float(x) for x in m0), fov_az, fov_el, fov_radius))
    else:  # a gimbal: the mounting per row
        send(rec, CAMERA, t, rr.Transform3D.columns(quaternion=euler_quaternions(mounting)))
        static(rec, CAMERA, _camera((0.0, 0.0, 0.0), fov_az, fov_el, fov_radius)[1])
    rays = np.zeros((int(bearing.sum()), 2, 3))
    rays[:, 1] = los_basis(enc.az[bearing], enc.el[bearing])[0] * r_ray[bearing, None]
    send_strips(rec, BEARING, t, rays.reshape(-1, 3), np.full(len(rays), 2), bearing,
                BEARING_COLOR, 2.0)
    if truth:  # the true line of sight where there is no bearing (out of view), in grey
        none = ~bearing
        los = np.stack([enc.uav_position[none], enc.target_position[none]], axis=1)
        send_strips(rec, LOS, t, los.reshape(-1, 3), np.full(len(los), 2), none, LOS_COLOR)
    # Trails up to the time cursor: each row is the path so far.
    paths = [(TRAIL_UAV, enc.uav_position, UAV_COLOR)]
    if truth:
        paths.append((TRAIL_TARGET, enc.target_position, TARGET_COLOR))
    for entity, points, color in paths:
        rows, pts, lengths = trail_strips(np.asarray(points, float))
        send_strips(rec, entity, t[rows], pts, lengths, np.ones(len(rows), int), color, 2.5)
    return entities


def euler_quaternions(euler_rpy):
    """Body-to-NED rotations of Z-Y-X roll, pitch, yaw (n, 3) as unit quaternions xyzw (n, 4):
    q = q_z(yaw) q_y(pitch) q_x(roll), as scipy's ``Rotation.from_euler("ZYX", ...)`` (in
    closed form: scipy's is slow on short arrays)."""
    e = 0.5 * np.atleast_2d(np.asarray(euler_rpy, float))
    cr, sr = np.cos(e[:, 0]), np.sin(e[:, 0])
    cp, sp = np.cos(e[:, 1]), np.sin(e[:, 1])
    cy, sy = np.cos(e[:, 2]), np.sin(e[:, 2])
    return np.column_stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def velocity_attitude(velocity):
    """Roll 0, pitch and yaw of the velocity direction: the attitude shown where none is known
    (kinematic truth)."""
    v = np.asarray(velocity, float)
    yaw = np.arctan2(v[:, 1], v[:, 0])
    pitch = np.arctan2(-v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    return np.column_stack([np.zeros(len(v)), pitch, yaw])


def aircraft_pose(enc, side):
    """Times, NED positions and roll/pitch/yaw of one aircraft ("uav" or "target") to log: the
    120 Hz JSBSim states where the run has them, with the sample-time rows set to the run's own
    (origin-frame) values; else the sample grid. Kinematic truth has no target attitude: the
    target is shown along its velocity."""
    pos = getattr(enc, f"{side}_position")
    if side == "uav":
        att = enc.uav_attitude
    elif enc.target_attitude is not None:
        att = enc.target_attitude
    else:
        att = velocity_attitude(enc.target_velocity)
    fr = enc.full_rate
    if not fr or f"{side}_north_m" not in fr:
        return enc.t, pos, att
    t = np.asarray(fr["t"], float)
    p = np.column_stack([fr[f"{side}_north_m"], fr[f"{side}_east_m"], fr[f"{side}_down_m"]])
    a = np.column_stack([fr[f"{side}_roll_rad"], fr[f"{side}_pitch_rad"], fr[f"{side}_yaw_rad"]])
    k = np.clip(np.searchsorted(t, enc.t), 0, len(t) - 1)
    hit = np.abs(t[k] - enc.t) < 1e-9
    p[k[hit]] = pos[hit]
    a[k[hit]] = att[hit]
    return t, p, a


def aircraft_model(size):
    """Line strips of a small aircraft in its body frame (x forward, y right, z down)."""
    s = float(size)
    return [
        np.array([[-0.5, 0, 0], [0.6, 0, 0]]) * s,  # fuselage
        np.array([[0.05, -0.6, 0], [0.2, 0, 0], [0.05, 0.6, 0]]) * s,  # swept wing
        np.array([[-0.5, -0.22, 0], [-0.4, 0, 0], [-0.5, 0.22, 0]]) * s,  # tailplane
        np.array([[-0.4, 0, 0], [-0.5, 0, -0.25]]) * s,  # fin (up is -z)
    ]


def fov_outline(fov_az, fov_el, radius, step=0.035):
    """The camera's angular limits |az| <= fov_az, |el| <= fov_el as line strips on a sphere of
    ``radius`` in the camera frame: the outline, and the boresight meridian (az = 0)."""
    n_az = max(2, math.ceil(2 * fov_az / step) + 1)
    n_el = max(2, math.ceil(2 * fov_el / step) + 1)
    az = np.linspace(-fov_az, fov_az, n_az)
    el = np.linspace(-fov_el, fov_el, n_el)
    az_path = np.concatenate([az, np.full(n_el, fov_az), az[::-1], np.full(n_el, -fov_az)])
    el_path = np.concatenate([np.full(n_az, fov_el), el[::-1], np.full(n_az, -fov_el), el])
    u, _, _ = los_basis(az_path, el_path)
    mid, _, _ = los_basis(np.zeros(n_el), el)
    return [radius * u, radius * mid]


def trail_strips(points, max_points=TRAIL_MAX_POINTS, max_rows=TRAIL_MAX_ROWS):
    """Trail rows of a path ``points`` (n, 3): the row indices k, and the strips (one per row)
    as one concatenated point array with the strip lengths. Row k's strip is the path so far:
    every ``step``-th point of points[0..k] and the current point k, with one fixed
    ``step = ceil(n / max_points)`` per path (a fixed subset, so the trail does not shimmer as
    it grows). At most ``max_rows`` rows (every ``ceil(n / max_rows)``-th sample), always the
    last."""
    n = len(points)
    if n == 0:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros(0, int)
    step = max(1, math.ceil(n / max_points))
    rows = np.arange(0, n, max(1, math.ceil(n / max_rows)))
    if rows[-1] != n - 1:
        rows = np.append(rows, n - 1)
    counts = rows // step + 1 + (rows % step != 0)
    starts = np.cumsum(counts) - counts
    idx = (np.arange(int(counts.sum())) - np.repeat(starts, counts)) * step
    idx[starts + counts - 1] = rows  # each strip ends at its own sample
    return rows, points[idx], counts


@functools.lru_cache(maxsize=32)
def _aircraft_marker(size, color, label):
    model = aircraft_model(size)
    return rr.LineStrips3D(model, colors=color, radii=rr.Radius.ui_points(2.5),
                           labels=[label] + [""] * (len(model) - 1), show_labels=True)


@functools.lru_cache(maxsize=32)
def _camera(mounting, fov_az, fov_el, radius):
    return (rr.Transform3D(quaternion=euler_quaternions(mounting)[0]),
            rr.LineStrips3D(fov_outline(fov_az, fov_el, radius), colors=FOV_COLOR,
                            radii=rr.Radius.ui_points(1.0)))


def camera_rotations(attitude, mounting):
    """Camera-to-NED rotations (scipy) of body attitudes (K, 3) and mountings ((3,) or (K, 3))."""
    body = Rotation.from_euler("ZYX", np.asarray(attitude, float)[:, ::-1])
    mount = np.broadcast_to(np.asarray(mounting, float), np.shape(attitude))
    return body * Rotation.from_euler("ZYX", mount[:, ::-1])


def camera_direction(rotations, vectors):
    """Azimuth and elevation (rad) of NED vectors (K, 3) in the camera frame."""
    u = rotations.inv().apply(np.asarray(vectors, float))
    return np.arctan2(u[:, 1], u[:, 0]), np.arctan2(-u[:, 2], np.hypot(u[:, 0], u[:, 1]))


def map_xy(ned):
    """NED positions (n, 3) as map points (east, -north): north up in a 2D view."""
    ned = np.asarray(ned, float)
    return np.column_stack([ned[:, 1], -ned[:, 0]])


def log_map(rec, enc, p_est, ok, bearing, r_ray):
    """The top-down map: both aircraft (or the own-ship alone), their trails, the estimate
    and the bearing line."""
    t = np.asarray(enc.t, float)
    out = []
    items = [(MAP_UAV, MAP_TRAIL_UAV, enc.uav_position, UAV_COLOR, "UAV")]
    if has_truth(enc):
        items.append((MAP_TARGET, MAP_TRAIL_TARGET, enc.target_position, TARGET_COLOR,
                      "intruder"))
    for entity, trail, points, color, label in items:
        xy = map_xy(points)
        send(rec, entity, t, rr.Points2D.columns(
            positions=xy, colors=np.full(len(t), rgba(color)),
            radii=np.full(len(t), rr.Radius.ui_points(5.0), np.float32),
            labels=[label] * len(t)))
        rows, pts, lengths = trail_strips(xy)
        send_strips(rec, trail, t[rows], pts, lengths, np.ones(len(rows), int), color, 1.5)
        out += [entity, trail]
    if ok.any():
        xy = map_xy(p_est[ok])
        send(rec, MAP_ESTIMATE, t, rr.Points2D.columns(
            positions=xy, colors=np.full(len(xy), rgba(ESTIMATE_COLOR)),
            radii=np.full(len(xy), rr.Radius.ui_points(4.0), np.float32)).partition(
            ok.astype(int)))
        out.append(MAP_ESTIMATE)
    if bearing.any():
        rot = camera_rotations(enc.uav_attitude, enc.mounting)
        u_cam = los_basis(np.where(bearing, enc.az, 0.0), np.where(bearing, enc.el, 0.0))[0]
        end = enc.uav_position + rot.apply(u_cam) * r_ray[:, None]
        seg = np.stack([map_xy(enc.uav_position[bearing]), map_xy(end[bearing])], axis=1)
        send_strips(rec, MAP_BEARING, t, seg.reshape(-1, 2), np.full(len(seg), 2), bearing,
                     BEARING_COLOR, 1.0)
        out.append(MAP_BEARING)
    return out
