import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tracker.msc import bearing_of
from tracker.records import BearingRecord, RecordError, load_record, save_record


def make_record(k=6, **over):
    t = np.arange(k) * 0.1
    args = dict(
        t=t, az=np.linspace(-0.1, 0.1, k), el=np.linspace(0.02, -0.02, k), valid=True,
        position=np.column_stack([50 * t, np.zeros(k), np.full(k, -1500.0)]),
        velocity=np.tile([50.0, 0, 0], (k, 1)), attitude=np.tile([0.1, 0.05, 0.3], (k, 1)),
        mounting=[0.0, 0.0, 0.0],
    )
    args.update(over)
    return BearingRecord(**args)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_through_files(tmp_path, suffix):
    az = np.linspace(-0.1, 0.1, 6)
    az[2] = np.nan
    valid = np.array([1, 1, 1, 0, 1, 1], bool)
    rec = make_record(az=az, valid=valid, mounting=[0.0, -0.1, 0.2])
    save_record(rec, tmp_path / f"r{suffix}")
    back = load_record(tmp_path / f"r{suffix}")
    np.testing.assert_array_equal(back.valid, [1, 1, 0, 0, 1, 1])
    for name in ("t", "el", "position", "velocity", "attitude", "mounting"):
        np.testing.assert_allclose(getattr(back, name), getattr(rec, name), rtol=1e-15)


def test_out_of_order_rows_are_refused_naming_the_first(tmp_path):
    t = np.array([0.0, 0.1, 0.2, 0.15, 0.3, 0.1])
    with pytest.raises(RecordError, match=r"row 3 is out of time order"):
        make_record(t=t)
    with pytest.raises(RecordError, match=r"row 2"):
        make_record(t=np.array([0.0, 0.1, 0.1, 0.3, 0.4, 0.5]))


def test_csv_errors_name_the_column(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("t_s,az_rad,el_rad\n0,0,0\n")
    with pytest.raises(RecordError, match="missing column.*north_m"):
        load_record(p)
    rec = make_record()
    save_record(rec, p)
    text = p.read_text().splitlines()
    header = text[0].split(",")
    cells = text[2].split(",")
    cells[header.index('"valid"') if '"valid"' in header else header.index("valid")] = "maybe"
    text[2] = ",".join(cells)
    p.write_text("\n".join(text) + "\n")
    with pytest.raises(RecordError, match="valid: row 1"):
        load_record(p)
    with pytest.raises(RecordError, match="unknown record format"):
        load_record(tmp_path / "r.txt")


def test_navigation_must_be_finite():
    pos = np.zeros((6, 3))
    pos[4, 1] = np.nan
    with pytest.raises(RecordError, match="east_m: row 4"):
        make_record(position=pos)


def test_empty_csv_cells_mean_no_measurement(tmp_path):
    rec = make_record()
    p = tmp_path / "r.csv"
    save_record(rec, p)
    lines = p.read_text().splitlines()
    cells = lines[3].split(",")
    cells[1] = ""  # az of row 2
    lines[3] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    back = load_record(p)
    assert not back.valid[2] and back.valid.sum() == 5


def test_level_bearings_undo_attitude_and_mounting(rng):
    """Camera-frame bearings of known NED lines of sight, with the UAV banked, pitched and
    yawed and the camera mounted off-axis, convert back to the NED bearings."""
    k = 50
    att = np.column_stack([rng.uniform(-0.6, 0.6, k), rng.uniform(-0.2, 0.2, k),
                           rng.uniform(-3, 3, k)])
    mount = np.array([0.05, -0.1, 0.3])
    los_ned = rng.normal(size=(k, 3))
    cam_to_ned = Rotation.from_euler("ZYX", att[:, ::-1]) * Rotation.from_euler("ZYX", mount[::-1])
    az_c, el_c = bearing_of(cam_to_ned.inv().apply(los_ned))
    rec = make_record(k=k, az=az_c, el=el_c, attitude=att, mounting=mount)
    y, R = rec.level_bearings(1e-4, 2e-4)
    az_n, el_n = bearing_of(los_ned)
    np.testing.assert_allclose(y[:, 0], az_n, atol=1e-12)
    np.testing.assert_allclose(y[:, 1], el_n, atol=1e-12)
    # R is the camera noise carried through the conversion's Jacobian (finite differences).
    for i in range(5):
        h = 1e-7
        J = np.empty((2, 2))
        for j, (da, de) in enumerate(((h, 0.0), (0.0, h))):
            plus = make_record(k=1, t=[0.0], az=[az_c[i] + da], el=[el_c[i] + de],
                               attitude=att[i:i + 1], mounting=mount).level_bearings(1, 1)[0][0]
            minus = make_record(k=1, t=[0.0], az=[az_c[i] - da], el=[el_c[i] - de],
                                attitude=att[i:i + 1], mounting=mount).level_bearings(1, 1)[0][0]
            diff = plus - minus
            diff[0] = (diff[0] + np.pi) % (2 * np.pi) - np.pi
            J[:, j] = diff / (2 * h)
        R_num = J @ np.diag([1e-8, 4e-8]) @ J.T
        np.testing.assert_allclose(R[i], R_num, rtol=1e-5, atol=1e-14)


def test_invalid_rows_give_nan_bearings():
    rec = make_record(valid=np.array([1, 0, 1, 1, 1, 1], bool))
    y, _ = rec.level_bearings(1e-4, 1e-4)
    assert np.isnan(y[1]).all() and np.isfinite(y[[0, 2]]).all()
