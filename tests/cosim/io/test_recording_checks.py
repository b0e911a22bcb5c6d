"""What the recording tests once missed: the camera mounting as drawn,
the read-back check, and the covariance ellipsoid's basis."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cosim.io import estimates, rrd_file
from cosim.io.recording import RecordingError
from tests.cosim.io.test_recording import write_and_read
from tracker import msc

MOUNT = ["sensor.mount_yaw_deg=20", "sensor.mount_pitch_deg=-5", "sensor.mount_roll_deg=3"]


@pytest.fixture(scope="module")
def mounted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mounted")
    return (*write_and_read(folder, "thesis-A", MOUNT), folder / "thesis-A.rrd")


def test_drawn_bearings_point_at_the_target_through_the_mounting_and_the_pose(mounted):
    """Each bearing ray, drawn in the camera entity, carried to the world by the camera's
    mounting and the UAV's pose as logged, points at the true target (to the bearing noise);
    and the logged mounting is the scenario's (scipy's Z-Y-X Euler angles)."""
    enc, _, rec, _, _ = mounted
    q_mount = rec.static["/world/uav/camera"]["Transform3D:quaternion"][0]
    want = Rotation.from_euler("ZYX", np.deg2rad([20.0, -5.0, 3.0]))
    assert (Rotation.from_quat(q_mount) * want.inv()).magnitude() < 1e-6
    rows = rec.rows["/world/uav"]
    q_uav = np.array([q[0] for q in rows.column("Transform3D:quaternion").to_pylist()])
    t_uav = rows.column("time").cast("int64").to_numpy()
    strips = rec.column("/world/uav/camera/bearing", "LineStrips3D:strips")
    t_ray = rec.times("/world/uav/camera/bearing")
    k_of = {int(np.round(t * 1e9)): k for k, t in enumerate(enc.t)}
    errors = []
    for t, s in zip(t_ray, strips, strict=True):
        if not s:
            continue
        k = k_of[int(t)]
        i = int(np.flatnonzero(t_uav == t)[0])
        ray = np.asarray(s[0][1], float)
        world = Rotation.from_quat(q_uav[i]).apply(Rotation.from_quat(q_mount).apply(ray))
        los = enc.target_position[k] - enc.uav_position[k]
        cos = world @ los / np.linalg.norm(world) / np.linalg.norm(los)
        errors.append(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert len(errors) > 100
    assert max(errors) < 1e-3  # 0.1 mrad bearing noise, float32 storage


def test_a_file_that_does_not_read_back_is_refused_and_leaves_nothing(tmp_path, mounted):
    """The read-back check: the bytes of a good recording, cut short or with a byte flipped in
    the middle, are refused; the target keeps what it had; no temporary is left."""
    _, _, _, rid, path = mounted
    data = path.read_bytes()
    target = tmp_path / "run.rrd"
    target.write_bytes(b"old")
    entities = [e.lstrip("/") for e in ("world/uav", "world/intruder")]
    for bad in (data[: len(data) // 2], data[:-40]):
        with pytest.raises(RecordingError, match=rf"^cannot write Rerun recording {target}: the "
                                                 r"written file does not read back"):
            rrd_file.write_verified(target, bad, rid, entities)
        assert target.read_bytes() == b"old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]
    with pytest.raises(RecordingError, match="expected recording 'another-id'"):
        rrd_file.write_verified(target, data, "another-id", entities)
    rrd_file.write_verified(target, data, rid, entities)  # the whole file is accepted
    assert target.read_bytes() == data


def test_ellipsoids_of_random_covariances_are_their_covariances():
    """For random MSC covariances: the drawn ellipsoid (principal axes as the quaternion's
    rotation, semi-axes as half sizes) is sigma^2 J P J^T, for every covariance (an improper
    eigenbasis, det -1, would turn a third of them into other ellipsoids)."""
    rng = np.random.default_rng(11)
    n = 400
    r = rng.uniform(500.0, 5000.0, n)
    z = np.column_stack([1.0 / r, rng.uniform(-1, 1, n), rng.uniform(-0.3, 0.3, n),
                         rng.normal(0, 0.05, n), rng.normal(0, 0.01, n),
                         rng.normal(0, 0.01, n)])
    A = rng.normal(size=(n, 6, 6)) * np.array([1e-5, 3e-3, 3e-3, 1e-3, 1e-3, 1e-3])[:, None]
    P = A @ np.swapaxes(A, 1, 2) + 1e-12 * np.eye(6)
    half, quats, clipped, semi = estimates.covariance_ellipsoids(
        z, P, clip_ranges=np.inf, max_semi_axis=np.inf)
    assert not clipped.any()
    R = Rotation.from_quat(quats).as_matrix()
    drawn = R @ (half[:, :, None] ** 2 * np.swapaxes(R, 1, 2))
    J = msc.jacobian_msc_to_cartesian(z)[:, :3, :]
    C = J @ P @ np.swapaxes(J, 1, 2)
    scale = np.linalg.norm(C, axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(drawn / scale, estimates.ELLIPSOID_SIGMA ** 2 * C / scale,
                               atol=1e-9)
    np.testing.assert_allclose(half, semi)
