"""The estimates of a run's recording: the track's estimate with its bounded covariance
ellipsoid and its trail, the IMM's per-model estimates with the models' colours, names and key,
and the camera's view (the bearings as the camera sees them, with the true and the estimated
direction).

The 3-sigma position ellipsoid of the estimate comes from the Cartesian position covariance
``C = J P J^T`` (``J`` the position rows of the MSC-to-Cartesian Jacobian at the estimate). With
angle-only measurements the range is poorly known early on: ``C`` is a linearisation at the
estimated range and its range axis can be many kilometres long (even reach behind the
own-ship). For display each semi-axis is clipped at ``ELLIPSOID_CLIP_RANGES`` times the
estimated range and at ``ELLIPSOID_MAX_SEMI_AXIS_M``; a row where any axis was clipped is drawn
in ``CLIPPED_COLOR`` instead of ``ELLIPSOID_COLOR``, so a bounded ellipsoid never passes for a
covariance.
"""

from __future__ import annotations

import colorsys

import numpy as np
import rerun as rr

from tracker.filters import model_label
from tracker.msc import jacobian_msc_to_cartesian, los_basis, msc_to_cartesian

from ..scenario.schema import imm_model_rates_dps
from .palette import (
    BEARING_COLOR,
    CLIPPED_COLOR,
    CV_MODEL_COLOR,
    ELLIPSOID_COLOR,
    ESTIMATE_COLOR,
    FOV_COLOR,
    LEFT_TURN_COLORS,
    MORE_MODEL_COLORS,
    RIGHT_TURN_COLORS,
    TARGET_COLOR,
)
from .rerun_sends import rgba, send, send_strips, static
from .scene import has_truth
from .trajectories import camera_direction, camera_rotations, trail_strips

# Display bounds (see the module docstring and docs/recording.md).
ELLIPSOID_SIGMA = 3.0
ELLIPSOID_CLIP_RANGES = 1.0  # semi-axes at most this many estimated ranges
ELLIPSOID_MAX_SEMI_AXIS_M = 10_000.0

# Entity paths.
ESTIMATE = "world/estimate"
ELLIPSOID = "world/estimate/covariance"
TRAIL_ESTIMATE = "world/trails/estimate"
MODEL_ESTIMATES = "world/estimate/models"
SENSOR = "sensor"  # what the camera sees: (az, -el) in degrees, camera frame
SENSOR_FOV, SENSOR_BEARING = "sensor/field_of_view", "sensor/bearing"
SENSOR_RECENT, SENSOR_TRUE, SENSOR_ESTIMATE = ("sensor/recent_bearings", "sensor/true_direction",
                                               "sensor/estimated_direction")
SENSOR_RECENT_S = 2.0  # the recent bearings drawn behind the current one
MODEL_KEY = "legend/models"  # the IMM models' colour key (2D)


def estimate_positions(enc, res, i, ok):
    """NED positions (K, 3) of run ``i``'s estimate (the own-ship's plus the estimated relative
    position) on the rows ``ok``, NaN elsewhere."""
    p_est = np.full((len(enc.t), 3), np.nan)
    if ok.any():
        p_est[ok] = enc.uav_position[ok] + msc_to_cartesian(res.z[i][ok])[:, :3]
    return p_est


def log_estimate(rec, enc, res, i, ok, p_est):
    """The estimate, its bounded 3-sigma ellipsoid and its trajectory where the track is live
    (``ok``); the trail only where the range is known, its 3-sigma within the range: the early
    estimate can run out many kilometres along the line of sight. With the IMM, its models'
    estimates. Returns the entity paths logged."""
    if not ok.any():
        return []
    t = np.asarray(enc.t, float)
    z, P = res.z[i][ok], res.P[i][ok]
    n = len(z)
    half, quats, clipped, _ = covariance_ellipsoids(z, P)
    per_row = ok.astype(int)
    send(rec, ESTIMATE, t, rr.Points3D.columns(
        positions=p_est[ok], colors=np.full(n, rgba(ESTIMATE_COLOR)),
        radii=np.full(n, rr.Radius.ui_points(6.0), np.float32)).partition(per_row))
    send(rec, ELLIPSOID, t, rr.Ellipsoids3D.columns(
        centers=p_est[ok], half_sizes=half, quaternions=quats,
        colors=np.where(clipped, rgba(CLIPPED_COLOR), rgba(ELLIPSOID_COLOR)),
        line_radii=np.full(n, rr.Radius.ui_points(1.0), np.float32),
        fill_mode=[rr.components.FillMode.MajorWireframe] * n).partition(per_row))
    entities = [ESTIMATE, ELLIPSOID]
    known = np.zeros(len(t), bool)
    known[np.flatnonzero(ok)[~clipped]] = True
    if known.any():
        rows, pts, lengths = trail_strips(p_est[known])
        send_strips(rec, TRAIL_ESTIMATE, t[known][rows], pts, lengths,
                    np.ones(len(rows), int), ESTIMATE_COLOR, 1.0)
        entities.append(TRAIL_ESTIMATE)
    return entities + log_model_estimates(rec, enc, res, i, ok)


def covariance_ellipsoids(z, P, sigma=ELLIPSOID_SIGMA, clip_ranges=ELLIPSOID_CLIP_RANGES,
                          max_semi_axis=ELLIPSOID_MAX_SEMI_AXIS_M):
    """Display ellipsoids of MSC estimates z (n, 6) with covariances P (n, 6, 6).

    Returns half_sizes (n, 3), quaternions xyzw (n, 4) of the principal axes (ellipsoid to
    world), a clipped mask (n,), and the unclipped semi-axes. The covariance is the Cartesian
    position covariance J P J^T (J the position rows of the MSC-to-Cartesian Jacobian); each
    ``sigma``-semi-axis is clipped at ``clip_ranges`` times the estimated range 1/z1 and at
    ``max_semi_axis`` metres.
    """
    J = jacobian_msc_to_cartesian(z)[:, :3, :]
    C = J @ P @ np.swapaxes(J, 1, 2)
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    w, V = np.linalg.eigh(C)
    V[np.linalg.det(V) < 0, :, 2] *= -1.0  # a proper rotation
    semi = sigma * np.sqrt(np.clip(w, 0.0, None))
    bound = np.minimum(clip_ranges / z[:, 0], max_semi_axis)[:, None]
    half = np.minimum(semi, bound)
    clipped = np.any(semi > bound, axis=1)
    quats = matrix_quaternions(V)
    return half, quats, clipped, semi


def matrix_quaternions(R):
    """Rotation matrices (n, 3, 3) as unit quaternions xyzw (n, 4) (Shepperd's method, branch
    by the largest of w, x, y, z; closed form as scipy's ``Rotation.from_matrix`` is slow on
    short arrays)."""
    R = np.asarray(R, float)
    tr = np.trace(R, axis1=1, axis2=2)
    d = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(d, axis=1)
    q = np.empty((len(R), 4))
    for case in range(4):
        m = k == case
        if not m.any():
            continue
        r = R[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.column_stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                                    (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s])
            continue
        i = case - 1
        j, h = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, h, h])
        v = np.empty((len(r), 4))
        v[:, i] = 0.25 * s
        v[:, j] = (r[:, j, i] + r[:, i, j]) / s
        v[:, h] = (r[:, h, i] + r[:, i, h]) / s
        v[:, 3] = (r[:, h, j] - r[:, j, h]) / s
        q[m] = v
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def estimate_mask(res, i):
    """Samples of run i with an estimate to show: live, finite, positive 1/r."""
    z, P = res.z[i], res.P[i]
    return (np.asarray(res.live[i], bool) & np.all(np.isfinite(z), axis=1)
            & np.all(np.isfinite(P), axis=(1, 2)) & (z[:, 0] > 0))


def log_model_estimates(rec, enc, res, i, ok):
    """The IMM's per-model estimates (``res.model_z`` (N, K, M, 6), where the tracker gives
    them): one point per model, coloured as in its plots and the models' key (``model_colors``),
    named on hover."""
    model_z = getattr(res, "model_z", None)
    if model_z is None or np.shape(model_z)[2] < 2:
        return []
    mz = np.asarray(model_z[i], float)  # (K, M, 6)
    m = mz.shape[1]
    good = ok & np.all(np.isfinite(mz), axis=(1, 2)) & np.all(mz[:, :, 0] > 0, axis=1)
    if not good.any():
        return []
    pos = (enc.uav_position[good][:, None, :]
           + msc_to_cartesian(mz[good].reshape(-1, 6))[:, :3].reshape(-1, m, 3))
    colors = np.tile([rgba(c) for c in model_colors(enc.scenario, m)], int(good.sum()))
    labels = np.tile(model_display_names(enc.scenario, m), int(good.sum()))
    # The names are shown on hover only: seven labels on points a few metres apart overlap.
    static(rec, MODEL_ESTIMATES, rr.Points3D.from_fields(show_labels=False))
    send(rec, MODEL_ESTIMATES, enc.t, rr.Points3D.columns(
        positions=pos.reshape(-1, 3), colors=colors, labels=labels,
        radii=np.full(len(colors), rr.Radius.ui_points(4.0), np.float32)).partition(
        good.astype(int) * m))
    return [MODEL_ESTIMATES]


def log_sensor_view(rec, enc, res, i, ok, bearing):
    """What the camera sees, in its own frame: the field of view as a box in (az, -el)
    degrees, the current bearing and the last ``SENSOR_RECENT_S`` of them, the true direction
    of the intruder (with truth) and the estimate's direction."""
    t = np.asarray(enc.t, float)
    sen = enc.scenario["sensor"]
    a, e = float(sen["fov_az_deg"]), float(sen["fov_el_deg"])
    box = np.array([[-a, -e], [a, -e], [a, e], [-a, e], [-a, -e]])
    static(rec, SENSOR_FOV, rr.LineStrips2D([box], colors=FOV_COLOR,
                                             radii=rr.Radius.ui_points(1.0)))
    out = [SENSOR_FOV]
    xy = np.column_stack([np.rad2deg(enc.az), -np.rad2deg(enc.el)])
    if bearing.any():
        send(rec, SENSOR_BEARING, t, rr.Points2D.columns(
            positions=xy[bearing], colors=np.full(int(bearing.sum()), rgba(BEARING_COLOR)),
            radii=np.full(int(bearing.sum()), rr.Radius.ui_points(5.0), np.float32)).partition(
            bearing.astype(int)))
        # Row k: the bearings of the last SENSOR_RECENT_S up to k, as one strip (the gaps out
        # of view are skipped).
        k_back = max(1, int(round(SENSOR_RECENT_S / max(np.median(np.diff(t)), 1e-9))))
        idx = np.flatnonzero(bearing)
        strips, counts, rows = [], [], []
        for k in idx:
            recent = idx[(idx <= k) & (idx > k - k_back)]
            if len(recent) >= 2:
                strips.append(xy[recent])
                counts.append(len(recent))
                rows.append(k)
        if rows:
            send_strips(rec, SENSOR_RECENT, t[rows], np.concatenate(strips), counts,
                         np.ones(len(rows), int), BEARING_COLOR, 1.0)
            out.append(SENSOR_RECENT)
        out.append(SENSOR_BEARING)
    rot = camera_rotations(enc.uav_attitude, enc.mounting)
    if has_truth(enc):
        az_t, el_t = camera_direction(rot, enc.target_position - enc.uav_position)
        n = len(t)
        send(rec, SENSOR_TRUE, t, rr.Points2D.columns(
            positions=np.column_stack([np.rad2deg(az_t), -np.rad2deg(el_t)]),
            colors=np.full(n, rgba(TARGET_COLOR)),
            radii=np.full(n, rr.Radius.ui_points(3.0), np.float32)))
        out.append(SENSOR_TRUE)
    if ok.any():
        u = los_basis(res.z[i][ok, 1], res.z[i][ok, 2])[0]  # level-frame (NED) direction
        az_e, el_e = camera_direction(rot[np.flatnonzero(ok)], u)
        n = int(ok.sum())
        send(rec, SENSOR_ESTIMATE, t, rr.Points2D.columns(
            positions=np.column_stack([np.rad2deg(az_e), -np.rad2deg(el_e)]),
            colors=np.full(n, rgba(ESTIMATE_COLOR)),
            radii=np.full(n, rr.Radius.ui_points(3.0), np.float32)).partition(ok.astype(int)))
        out.append(SENSOR_ESTIMATE)
    return out


def model_display_names(scenario, m):
    """"CV", "CT +5 deg/s", ... for the scenario's IMM models."""
    rates = imm_model_rates_dps(scenario) if scenario else []
    if len(rates) != m:
        return [f"model {j + 1}" for j in range(m)]
    return ["CV" if model_label(np.deg2rad(w)) == "cv" else f"CT {w:+g} deg/s" for w in rates]


def model_colors(scenario, m):
    """One colour per IMM model, no two alike and the same in every view: the CV model light
    grey, right turns (positive rates) warm and left turns cool, each side by rising rate;
    models the palette has no colour for take ``MORE_MODEL_COLORS``, then hues a golden angle
    apart."""
    rates = imm_model_rates_dps(scenario) if scenario else []
    if len(rates) != m:
        rates = [None] * m
    out = [None] * m
    cv = [j for j, w in enumerate(rates) if w is not None and model_label(np.deg2rad(w)) == "cv"]
    if cv:
        out[cv[0]] = CV_MODEL_COLOR
    for sign, palette in ((1.0, RIGHT_TURN_COLORS), (-1.0, LEFT_TURN_COLORS)):
        side = sorted((j for j, w in enumerate(rates)
                       if w is not None and j not in cv and sign * w > 0),
                      key=lambda j: abs(rates[j]))
        for n, j in enumerate(side[:len(palette)]):
            out[j] = palette[n]
    spare = list(MORE_MODEL_COLORS)
    for j in range(m):
        if out[j] is None:
            if spare:
                out[j] = spare.pop(0)
            else:
                h = (0.61803398875 * j) % 1.0
                out[j] = tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(h, 0.6, 0.95))
    return out


def range_sigma(z, P):
    """First-order sigma of the range 1/z1: sqrt(P11) / z1^2 (m)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(np.asarray(P, float)[..., 0, 0]) / np.asarray(z, float)[..., 0] ** 2


def log_model_key(rec, enc, m):
    """The IMM models' colour key (``MODEL_KEY``), a 2D view of one labelled dot per model in
    the colours of every per-model series, left to right by turn rate (left turns on the left).
    A plot legend of seven names would cover its plot; this key covers nothing."""
    static(rec, MODEL_KEY, rr.Points2D(
        model_key_positions(enc.scenario, m), colors=model_colors(enc.scenario, m),
        labels=model_display_names(enc.scenario, m), show_labels=True,
        radii=rr.Radius.ui_points(6.0)))
    return [MODEL_KEY]


MODEL_KEY_SPACING = 10.0  # between the key's dots; its row is 1 high (a 2D view keeps 1:1)


def model_key_positions(scenario, m):
    """(m, 2) positions of the models' dots in the key: one row, by turn rate (the scenario's
    order where it names no rates)."""
    rates = imm_model_rates_dps(scenario) if scenario else []
    order = np.argsort(rates, kind="stable") if len(rates) == m else np.arange(m)
    xy = np.zeros((m, 2))
    xy[order, 0] = MODEL_KEY_SPACING * np.arange(m)
    return xy
