"""The tracker's input: a record of bearings and own-ship navigation, one row per sample time.

Columns (SI units, radians; see docs/record-format.md for the full specification and a worked
example):

    t_s                              sample time, strictly increasing (irregular spacing allowed)
    az_rad, el_rad                   bearing in the camera frame; NaN = no measurement
    valid                            optional, default true; false = no measurement
    north_m, east_m, down_m          own-ship position in a local NED frame
    vn_mps, ve_mps, vd_mps           own-ship velocity, NED
    roll_rad, pitch_rad, yaw_rad     own-ship attitude, body (FRD) to NED, Z-Y-X Euler angles
    mount_roll_rad, mount_pitch_rad, mount_yaw_rad
                                     optional, default 0: camera-to-body rotation (Z-Y-X), per
                                     row so that a gimballed camera can be described too

Rules: navigation must be finite on every row (the own-ship motion is the filter's known
input); a bearing is used only where ``valid`` is true and both angles are finite; a row whose
time is not greater than the previous row's is refused with an error naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .msc import bearing_of, los_basis

NAV_COLUMNS = (
    "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps",
    "roll_rad", "pitch_rad", "yaw_rad",
)
MOUNT_COLUMNS = ("mount_roll_rad", "mount_pitch_rad", "mount_yaw_rad")
REQUIRED_COLUMNS = ("t_s", "az_rad", "el_rad") + NAV_COLUMNS


class RecordError(ValueError):
    """A record that cannot be tracked; the message names the column and row."""


@dataclass
class BearingRecord:
    t: np.ndarray  # (K,)
    az: np.ndarray  # (K,) camera frame
    el: np.ndarray  # (K,)
    valid: np.ndarray  # (K,) bool, already combined with finiteness of az and el
    position: np.ndarray  # (K, 3) NED
    velocity: np.ndarray  # (K, 3) NED
    attitude: np.ndarray  # (K, 3) roll, pitch, yaw
    mounting: np.ndarray  # (K, 3) roll, pitch, yaw of the camera in the body

    def __post_init__(self):
        self.t = np.asarray(self.t, float)
        k = self.t.shape[0]
        self.az = np.asarray(self.az, float)
        self.el = np.asarray(self.el, float)
        self.position = np.asarray(self.position, float).reshape(k, 3)
        self.velocity = np.asarray(self.velocity, float).reshape(k, 3)
        self.attitude = np.asarray(self.attitude, float).reshape(k, 3)
        self.mounting = np.broadcast_to(np.asarray(self.mounting, float), (k, 3)).copy()
        valid = np.broadcast_to(np.asarray(self.valid, bool), (k,))
        self.valid = valid & np.isfinite(self.az) & np.isfinite(self.el)
        validate(self)

    def __len__(self):
        return self.t.shape[0]

    def camera_to_ned(self) -> Rotation:
        """Rotation from the camera frame to NED at every row."""
        body_to_ned = Rotation.from_euler("ZYX", self.attitude[:, ::-1])
        cam_to_body = Rotation.from_euler("ZYX", self.mounting[:, ::-1])
        return body_to_ned * cam_to_body

    def level_bearings(self, sigma_az, sigma_el):
        """Bearings and their noise covariance converted to the level (NED) frame
        (``level_bearings``): y (K, 2) with NaN where there is no measurement, and R (K, 2, 2).
        """
        return level_bearings(self.az, self.el, self.valid, self.attitude, self.mounting,
                              sigma_az, sigma_el)


def _frames():
    """``tracker.frames_compiled`` where numba is installed, else None."""
    import importlib.util

    if importlib.util.find_spec("numba") is None:
        return None
    from . import frames_compiled

    return frames_compiled


def euler_matrices(rpy):
    """Rotation matrices (K, 3, 3) of roll, pitch, yaw rows (K, 3), Z-Y-X (body to frame, as
    scipy's ``Rotation.from_euler("ZYX", [yaw, pitch, roll])``), row by row: a row's matrix
    is the same bits whatever rows it is computed with (compiled where numba is installed,
    ``tracker.frames_compiled``)."""
    rpy = np.ascontiguousarray(rpy, float).reshape(-1, 3)
    frames = _frames()
    if frames is not None:
        return frames.euler_rows(rpy)
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    out = np.empty((rpy.shape[0], 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, \
        cy * sp * cr + sy * sr
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, \
        sy * sp * cr - cy * sr
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = -sp, cp * sr, cp * cr
    return out


def rotate_rows(M, v):
    """M (K, 3, 3) applied to the vectors v (K, 3), row by row."""
    return (M @ v[:, :, None])[:, :, 0]


def level_bearings(az, el, valid, attitude, mounting, sigma_az, sigma_el):
    """Camera bearings (rows: az, el (K,), valid (K,)) converted to the level (NED) frame, with
    the body attitude and the camera mounting as roll, pitch, yaw rows (K, 3): y (K, 2) with NaN
    where there is no measurement, and R (K, 2, 2) (``level_through``). Row by row (the
    simulator converts a closed loop's frames with it, one frame's rows at a time, and a
    whole run's record at once: the same bits)."""
    frames = _frames()
    if frames is not None:  # the same conversion, row by row in compiled loops
        return frames.level_rows(np.ascontiguousarray(az, float), np.ascontiguousarray(el, float),
                                 np.ascontiguousarray(valid, bool),
                                 np.ascontiguousarray(attitude, float).reshape(-1, 3),
                                 euler_matrices(mounting), float(sigma_az), float(sigma_el))
    rot = euler_matrices(attitude) @ euler_matrices(mounting)
    return level_through(az, el, valid, lambda v: rotate_rows(rot, v), sigma_az, sigma_el)


def level_through(az, el, valid, rotate, sigma_az, sigma_el):
    """Camera bearings through the camera-to-NED rotation ``rotate`` (vectors (K, 3) -> (K, 3),
    one rotation per row). The camera-frame noise diag(sigma_az^2, sigma_el^2) is carried
    through the rotation by its exact first-order Jacobian, so roll and pitch mix the two
    errors as they should. Returns y (K, 2) with NaN where there is no measurement, and
    R (K, 2, 2)."""
    valid = np.asarray(valid, bool)
    az_c = np.where(valid, az, 0.0)
    el_c = np.where(valid, el, 0.0)
    u_c, eaz_c, eel_c = los_basis(az_c, el_c)
    u_n = rotate(u_c)
    az_n, el_n = bearing_of(u_n)
    _, eaz_n, eel_n = los_basis(az_n, el_n)
    d_az = np.cos(el_c)[:, None] * rotate(eaz_c)  # du_n per radian of camera azimuth
    d_el = rotate(eel_c)
    J = np.empty((len(valid), 2, 2))
    J[:, 0, 0] = np.sum(eaz_n * d_az, axis=1) / np.cos(el_n)
    J[:, 0, 1] = np.sum(eaz_n * d_el, axis=1) / np.cos(el_n)
    J[:, 1, 0] = np.sum(eel_n * d_az, axis=1)
    J[:, 1, 1] = np.sum(eel_n * d_el, axis=1)
    Rc = np.diag([sigma_az**2, sigma_el**2])
    R = J @ Rc @ np.swapaxes(J, 1, 2)
    y = np.stack([az_n, el_n], axis=1)
    y[~valid] = np.nan
    return y, R


def validate(rec: BearingRecord):
    t = rec.t
    if t.ndim != 1 or len(t) == 0:
        raise RecordError("t_s: the record needs at least one row")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RecordError(f"t_s: row {bad[0]} is not a finite time ({t[bad[0]]})")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = back[0] + 1
        raise RecordError(
            f"t_s: row {i} is out of time order (t = {t[i]} s after t = {t[i - 1]} s in row "
            f"{i - 1}); times must be strictly increasing"
        )
    arrays = {"position": rec.position, "velocity": rec.velocity, "attitude": rec.attitude,
              "mounting": rec.mounting}
    names = {"position": NAV_COLUMNS[0:3], "velocity": NAV_COLUMNS[3:6],
             "attitude": NAV_COLUMNS[6:9], "mounting": MOUNT_COLUMNS}
    for key, arr in arrays.items():
        bad_rows, bad_cols = np.nonzero(~np.isfinite(arr))
        if bad_rows.size:
            raise RecordError(
                f"{names[key][bad_cols[0]]}: row {bad_rows[0]} is not finite; navigation and "
                "mounting must be known on every row"
            )


def _as_bool(col):
    if col.dtype == bool:
        return col
    if col.dtype.kind in "iuf":
        if np.any(~np.isin(col, (0, 1))):
            row = int(np.flatnonzero(~np.isin(col, (0, 1)))[0])
            raise RecordError(f"valid: row {row} is {col[row]!r}; allowed: true/false or 1/0")
        return col.astype(bool)
    lowered = np.char.lower(col.astype(str))
    ok = np.isin(lowered, ("true", "false", "1", "0"))
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        raise RecordError(f"valid: row {row} is {col[row]!r}; allowed: true/false or 1/0")
    return np.isin(lowered, ("true", "1"))


# The largest magnitude an angle column can have in radians: elevations and pitch within a
# quarter turn, the others within a full turn (either (-pi, pi] or [0, 2 pi) is accepted).
# A column in degrees exceeds these as soon as its angles pass 6.3 (or 1.6) degrees.
ANGLE_LIMITS = {"az_rad": 2 * np.pi, "el_rad": np.pi / 2, "roll_rad": 2 * np.pi,
                "pitch_rad": np.pi / 2, "yaw_rad": 2 * np.pi, "mount_roll_rad": 2 * np.pi,
                "mount_pitch_rad": np.pi / 2, "mount_yaw_rad": 2 * np.pi}
ANGLE_SLACK = 1e-6  # rounding at the limits
# How far the own-ship moved from the first row over how far its velocity says it flew (the
# least-squares scale between its displacements from row 0 and its velocity integrated over
# the rows' times): 1 when times are seconds and velocity and position agree in their units.
# Position noise enters a displacement that keeps growing, so a realistic navigation solution
# stays within a few per cent of 1 (tested); knots give 0.51, feet 3.3, milliseconds 1e-3.
MOTION_RATIO = (0.8, 1.25)
MIN_PATH_M = 200.0  # below this much flight the check says nothing (hovering, a short record)


def motion_ratio(t, position, velocity):
    """(ratio, path): the scale s that best fits the own-ship's displacement from the first
    row, p_k - p_0 = s * (velocity integrated from t_0 to t_k, trapezoidal), and the length
    of that integrated path; (None, path) where the path is shorter than ``MIN_PATH_M`` or
    the columns are not finite (the row checks name those)."""
    t, pos, vel = (np.asarray(a, float) for a in (t, position, velocity))
    if len(t) < 2 or not (np.all(np.isfinite(t)) and np.all(np.isfinite(pos))
                          and np.all(np.isfinite(vel))):
        return None, 0.0
    step = 0.5 * (vel[1:] + vel[:-1]) * np.diff(t)[:, None]
    path = float(np.sum(np.linalg.norm(step, axis=1)))
    if not path >= MIN_PATH_M:
        return None, path
    flown = np.cumsum(step, axis=0)
    moved = pos[1:] - pos[0]
    return float(np.sum(moved * flown) / np.sum(flown * flown)), path


def check_units(num):
    """The units check of loaded columns (docs/record-format.md): angles whose magnitude cannot
    be radians, and times, velocities and positions that cannot be seconds, m/s and m (the
    own-ship's displacement disagrees with its velocity integrated over the times). Raises
    RecordError naming the column."""
    for name, limit in ANGLE_LIMITS.items():
        col = num.get(name)
        if col is None:
            continue
        with np.errstate(invalid="ignore"):  # a non-finite bearing is no measurement; a
            # non-finite navigation or mounting cell is refused by name in validate()
            bad = np.flatnonzero(np.isfinite(col) & (np.abs(col) > limit + ANGLE_SLACK))
        if bad.size:
            row = int(bad[0])
            raise RecordError(
                f"{name}: row {row} is {col[row]:g}, and {bad.size} row(s) exceed "
                f"{limit:.4g} in magnitude: not an angle in radians (degrees? convert with "
                "numpy.deg2rad)")
    t = num["t_s"]
    pos = np.stack([num[c] for c in NAV_COLUMNS[0:3]], axis=1)
    vel = np.stack([num[c] for c in NAV_COLUMNS[3:6]], axis=1)
    with np.errstate(all="ignore"):
        ratio, path = motion_ratio(t, pos, vel)
    if ratio is None or MOTION_RATIO[0] <= ratio <= MOTION_RATIO[1]:
        return
    hints = ((5e-4, 2e-3, "times in milliseconds?"), (0.45, 0.58, "velocity in knots?"),
             (0.25, 0.33, "velocity in km/h or ft/s?"), (2.9, 3.7, "position in feet?"))
    hint = next((h for lo, hi, h in hints if lo <= ratio <= hi), "another unit?")
    raise RecordError(
        f"t_s: the own-ship moves {ratio:.3g} times as far as its velocity (vn_mps, ve_mps, "
        f"vd_mps) says over the rows' times ({path:.4g} m of flight from t = {t[0]:g} to "
        f"{t[-1]:g}); allowed: {MOTION_RATIO[0]:g} to {MOTION_RATIO[1]:g} ({hint} times "
        "must be seconds, velocity m/s and position m)")


def _numeric(name, values):
    """A column as float64; refuses a time or date column (its unit would be lost)."""
    arr = np.asarray(values)
    if arr.dtype.kind in "mM":
        raise RecordError(f"{name}: a {arr.dtype} column; allowed: seconds as plain numbers "
                          "(float64)" if name == "t_s" else
                          f"{name}: a {arr.dtype} column; allowed: plain numbers")
    try:
        return np.asarray(arr, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"{name}: not numeric ({exc})") from None


def record_from_columns(columns: dict) -> BearingRecord:
    """Build a record from a mapping of column name to array (e.g. a pyarrow table's), with
    the units check (``check_units``)."""
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise RecordError(f"missing column(s): {', '.join(missing)}; required: "
                          f"{', '.join(REQUIRED_COLUMNS)}")
    num = {name: _numeric(name, columns[name]) for name in REQUIRED_COLUMNS + MOUNT_COLUMNS
           if name in columns}
    check_units(num)
    k = num["t_s"].shape[0]
    valid = _as_bool(np.asarray(columns["valid"])) if "valid" in columns else True
    mount = np.stack([num.get(c, np.zeros(k)) for c in MOUNT_COLUMNS], axis=1)
    return BearingRecord(
        t=num["t_s"], az=num["az_rad"], el=num["el_rad"], valid=valid,
        position=np.stack([num[c] for c in NAV_COLUMNS[0:3]], axis=1),
        velocity=np.stack([num[c] for c in NAV_COLUMNS[3:6]], axis=1),
        attitude=np.stack([num[c] for c in NAV_COLUMNS[6:9]], axis=1),
        mounting=mount,
    )


def _not_a_regular_file(path):
    """What an existing ``path`` is when it is not a regular file (a FIFO, a device, a
    folder), else None: reading a FIFO or a device would wait, so it is refused unopened."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError:
        return None  # missing or unreadable: opening it says so
    if stat.S_ISREG(mode):
        return None
    for test, what in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def load_record(path) -> BearingRecord:
    """Load a record from CSV (.csv) or Parquet (.parquet); empty CSV cells read as NaN."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    path = Path(path)
    suffix = path.suffix.lower()
    kind = _not_a_regular_file(path)
    if kind:
        raise RecordError(f"{path}: is {kind}, not a regular file; allowed: a .csv or .parquet "
                          "file")
    if suffix == ".csv":
        with open(path, "rb") as fh:
            head = fh.read(4096)
        if head.startswith(b"PAR1"):
            raise RecordError(f"{path}: is a Parquet file (it starts with PAR1), not CSV; "
                              "allowed: name it .parquet")
        if b"\0" in head:
            raise RecordError(f"{path}: is binary (it holds NUL bytes), not CSV text; allowed: "
                              "a CSV text file or a .parquet file")
        table = pacsv.read_csv(path)
    elif suffix in (".parquet", ".pq"):
        table = pq.read_table(path)
    else:
        raise RecordError(f"{path}: unknown record format {suffix!r}; use .csv or .parquet")
    import pyarrow as pa

    columns = {}
    for name in table.column_names:
        col = table.column(name)
        kind = col.type
        if pa.types.is_temporal(kind):  # timestamp, duration, date, time: not plain seconds
            raise RecordError(f"{name}: a {kind} column in {path.name}; allowed: "
                              + ("seconds as plain numbers (float64)" if name == "t_s"
                                 else "plain numbers"))
        if pa.types.is_null(kind):  # a CSV column with every cell empty: no values at all
            columns[name] = np.full(len(col), np.nan)
            continue
        columns[name] = col.to_numpy(zero_copy_only=False)
        if col.null_count and name != "valid":
            columns[name] = np.where(col.is_null().to_numpy(zero_copy_only=False), np.nan,
                                     col.fill_null(0).to_numpy(zero_copy_only=False))
    return record_from_columns(columns)


def record_columns(rec: BearingRecord) -> dict:
    """The record's columns in the documented layout (name -> (K,) array)."""
    cols = {"t_s": rec.t, "az_rad": rec.az, "el_rad": rec.el, "valid": rec.valid}
    for i, c in enumerate(NAV_COLUMNS[0:3]):
        cols[c] = rec.position[:, i]
    for i, c in enumerate(NAV_COLUMNS[3:6]):
        cols[c] = rec.velocity[:, i]
    for i, c in enumerate(NAV_COLUMNS[6:9]):
        cols[c] = rec.attitude[:, i]
    for i, c in enumerate(MOUNT_COLUMNS):
        cols[c] = rec.mounting[:, i]
    return cols


def save_record(rec: BearingRecord, path):
    """Write a record as CSV or Parquet (by suffix), in the documented column layout."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    table = pa.table(record_columns(rec))
    path = Path(path)
    if path.suffix.lower() == ".csv":
        pacsv.write_csv(table, path)
    else:
        pq.write_table(table, path)
