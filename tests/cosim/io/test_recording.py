"""Rerun recordings of real runs: written, read back with rerun's own chunk reader, checked
against the run's arrays, verified by the `rerun` CLI; and the failures (no folder, an
unwritable folder, a full disk) that must leave nothing behind."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from cosim.io import blueprint, estimates, legends, palette, recording, rerun_sends, trajectories
from cosim.io.recording import RecordingError, write_run_recording
from cosim.run import batch, engine
from cosim.scenario import resolve
from tracker import metrics
from tracker.msc import jacobian_msc_to_cartesian, los_basis, msc_to_cartesian

ROOT = Path(__file__).resolve().parents[3]
F32 = dict(rtol=1e-6, atol=2e-3)  # positions are stored as float32 (m, at a few km)


# ----------------------------------------------------------------------------------------------
# Reading a recording back


class Rec:
    """A recording read back: per entity its static values and its time-sorted rows."""

    def __init__(self, path):
        self.path = path
        reader = RrdReader(path)
        self.stores = reader.recordings()
        self.blueprints = reader.blueprints()
        self.static, parts = {}, {}
        for chunk in reader.stream():
            batch_ = chunk.to_record_batch()
            cols = {n: batch_.column(n) for n in batch_.schema.names
                    if n != "rerun.controls.RowId"}
            if chunk.is_static:
                self.static.setdefault(chunk.entity_path, {}).update(
                    {n: c[0].as_py() for n, c in cols.items()})
            else:
                parts.setdefault(chunk.entity_path, []).append(pa.table(cols))
        self.rows = {}
        for entity, tables in parts.items():
            table = pa.concat_tables(tables, promote_options="default")
            self.rows[entity] = table.sort_by("time")
        self.blueprint_chunks = []
        for store in self.blueprints:
            for chunk in reader.stream(store=store):
                b = chunk.to_record_batch()
                self.blueprint_chunks.append((chunk.entity_path, {
                    n: b.column(n).to_pylist() for n in b.schema.names
                    if pa.types.is_list(b.schema.field(n).type)}))  # components, not times

    @property
    def entities(self):
        return set(self.static) | set(self.rows)

    def times(self, entity):
        return self.rows[entity].column("time").cast(pa.int64()).to_numpy()

    def column(self, entity, component):
        return self.rows[entity].column(component).to_pylist()

    def one_per_row(self, entity, component):
        """(n, ...) array of a component with exactly one instance in every row."""
        values = self.column(entity, component)
        assert all(v is not None and len(v) == 1 for v in values), component
        return np.array([v[0] for v in values], float)


def rerun_verify(path):
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "verified without error" in out.stdout + out.stderr


def write_and_read(tmp_path, name, overrides=(), seed=1, run=0):
    sc = resolve(name, list(overrides))
    enc = engine.simulate(sc, batch.run_seed(seed, run))
    res = engine.track(sc, [enc])
    path = tmp_path / f"{name}.rrd"
    rid = f"{name}-seed{seed}-run{run}"
    assert write_run_recording(path, enc, res, 0, recording_id=rid,
                               properties={"seed": seed, "run": run}) == path
    rerun_verify(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left
    return enc, res, Rec(path), rid


# P2 (the thesis's wide prior) so that the early ellipsoids are clipped for display.
WIDE_PRIOR = ['tracker.p_init="P2"', 'tracker.initial_guess="thesis"', "tracker.health=false"]


@pytest.fixture(scope="module")
def kinematic(tmp_path_factory):
    return write_and_read(tmp_path_factory.mktemp("kin"), "thesis-A", WIDE_PRIOR)


@pytest.fixture(scope="module")
def jsbsim(tmp_path_factory):
    return write_and_read(tmp_path_factory.mktemp("jsb"), "jsbsim-A", WIDE_PRIOR)


@pytest.fixture(scope="module")
def imm(tmp_path_factory):
    return write_and_read(tmp_path_factory.mktemp("imm"), "thesis-A", ['tracker.filter="imm"'])


@pytest.fixture(params=["kinematic", "jsbsim"])
def run(request):
    return request.getfixturevalue(request.param)


def ns(t):
    return np.round(np.asarray(t) * 1e9).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# What is in a recording


WORLD_ENTITIES = {"/world", "/world/uav", "/world/intruder", "/world/uav/camera",
                  "/world/uav/camera/bearing", "/world/line_of_sight", "/world/trails/uav",
                  "/world/trails/intruder", "/world/trails/estimate", "/world/estimate",
                  "/world/estimate/covariance"}
PLOT_ENTITIES = {"/plots/range", "/plots/range_sigma", "/plots/range_error",
                 "/plots/time_to_go", "/plots/nees", "/plots/nis"}
AUTOPILOT = {"/plots/autopilot/uav", "/plots/autopilot/target"}
MAP_ENTITIES = {"/map/uav", "/map/intruder", "/map/estimate", "/map/bearing", "/map/trails/uav",
                "/map/trails/intruder"}
SENSOR_ENTITIES = {"/sensor/field_of_view", "/sensor/bearing", "/sensor/recent_bearings",
                   "/sensor/true_direction", "/sensor/estimated_direction"}
VIEWS = MAP_ENTITIES | SENSOR_ENTITIES | {"/events"}


def test_entity_paths(kinematic, jsbsim, imm):
    props = {"/__properties", "/__properties/run"}
    assert kinematic[2].entities == WORLD_ENTITIES | PLOT_ENTITIES | VIEWS | props
    assert jsbsim[2].entities == WORLD_ENTITIES | PLOT_ENTITIES | AUTOPILOT | VIEWS | props
    assert imm[2].entities == (WORLD_ENTITIES | PLOT_ENTITIES | VIEWS | props
                               | {"/plots/model_probability", "/plots/range_models",
                                  "/world/estimate/models", "/legend/models"})


def test_one_row_per_sample_on_a_nanosecond_duration_timeline(run):
    enc, res, rec, _ = run
    k = len(enc.t)
    live = res.live[0]
    per_sample = ["/world/uav/camera/bearing", "/world/line_of_sight", "/world/trails/uav",
                  "/world/trails/intruder", "/world/estimate", "/world/estimate/covariance",
                  "/plots/range", "/plots/time_to_go", "/plots/nees", "/plots/nis"]
    for entity in per_sample:
        assert rec.rows[entity].column("time").type == pa.duration("ns")
        np.testing.assert_array_equal(rec.times(entity), ns(enc.t), err_msg=entity)
    np.testing.assert_array_equal(rec.times("/plots/range_error"), ns(enc.t[live]))
    np.testing.assert_array_equal(rec.times("/plots/range_sigma"), ns(enc.t[live]))
    # The estimate's trail only where its range is known (the ellipsoid not clipped).
    _, _, clipped, _ = estimates.covariance_ellipsoids(res.z[0][live], res.P[0][live])
    np.testing.assert_array_equal(rec.times("/world/trails/estimate"),
                                  ns(enc.t[live][~clipped]))
    assert clipped[:10].all() and not clipped[-10:].any()
    # Aircraft poses: at 120 Hz where JSBSim flew the run, else at the samples.
    t_pose = enc.full_rate["t"] if enc.full_rate else enc.t
    for entity in ("/world/uav", "/world/intruder"):
        np.testing.assert_array_equal(rec.times(entity), ns(t_pose))
    assert rec.rows["/world/uav"].num_rows == (3001 if enc.full_rate else k)


def test_the_world_is_declared_ned(run):
    xyz = run[2].static["/world"]["ViewCoordinates:xyz"]
    frd = rr.ViewCoordinates.FRD  # x "forward" = north, y "right" = east, z down: NED
    assert "Forward: 5" in repr(frd) and "Right: 3" in repr(frd) and "Down: 2" in repr(frd)
    assert xyz == [[5, 3, 2]] == frd.as_component_batches()[0].as_arrow_array().to_pylist()


def test_aircraft_poses_are_the_truth(run):
    enc, _, rec, _ = run
    for entity, pos, att in (("/world/uav", enc.uav_position, enc.uav_attitude),
                             ("/world/intruder", enc.target_position, enc.target_attitude)):
        t = rec.times(entity)
        at = np.searchsorted(t, ns(enc.t))
        p = rec.one_per_row(entity, "Transform3D:translation")[at]
        np.testing.assert_allclose(p, pos, **F32)
        q = rec.one_per_row(entity, "Transform3D:quaternion")[at]
        if att is None:  # kinematic truth: the target is shown along its velocity
            att = trajectories.velocity_attitude(enc.target_velocity)
        want = Rotation.from_euler("ZYX", att[:, ::-1])
        angle = (Rotation.from_quat(q) * want.inv()).magnitude()
        assert angle.max() < 1e-5
    if enc.full_rate:  # between samples, the 120 Hz states
        p = rec.one_per_row("/world/uav", "Transform3D:translation")
        fr = enc.full_rate
        np.testing.assert_allclose(
            p, np.column_stack([fr["uav_north_m"], fr["uav_east_m"], fr["uav_down_m"]]), **F32)


def test_bearings_in_the_camera_frame_and_the_line_of_sight_without_them(run):
    enc, _, rec, _ = run
    strips = rec.column("/world/uav/camera/bearing", "LineStrips3D:strips")
    has = np.array([len(s) for s in strips])
    np.testing.assert_array_equal(has, enc.valid.astype(int))
    v = np.flatnonzero(enc.valid)
    end = np.array([strips[k][0][1] for k in v])
    np.testing.assert_allclose([strips[k][0][0] for k in v], 0.0)
    r = np.linalg.norm(enc.target_position - enc.uav_position, axis=1)[v]
    u, _, _ = los_basis(enc.az[v], enc.el[v])
    np.testing.assert_allclose(end, u * r[:, None], rtol=1e-6, atol=1e-3)
    los = rec.column("/world/line_of_sight", "LineStrips3D:strips")
    np.testing.assert_array_equal([len(s) for s in los], (~enc.valid).astype(int))
    for k in np.flatnonzero(~enc.valid)[:5]:
        np.testing.assert_allclose(los[k][0], [enc.uav_position[k], enc.target_position[k]],
                                   **F32)
    assert (~enc.valid).any() and enc.valid.any()  # scenario A leaves the view at 18.5 s


def test_trails_are_the_path_so_far(run):
    enc, _, rec, _ = run
    strips = rec.column("/world/trails/uav", "LineStrips3D:strips")
    for k in (0, 1, 50, len(enc.t) - 1):
        (strip,) = strips[k]
        step = max(1, -(-len(enc.t) // trajectories.TRAIL_MAX_POINTS))  # ceil
        want = list(range(0, k + 1, step)) + ([k] if k % step else [])
        np.testing.assert_allclose(strip, enc.uav_position[want], **F32)
    last = rec.column("/world/trails/intruder", "LineStrips3D:strips")[-1][0]
    np.testing.assert_allclose(last[-1], enc.target_position[-1], **F32)
    np.testing.assert_allclose(last[0], enc.target_position[0], **F32)


def test_estimate_and_its_bounded_ellipsoid(run):
    enc, res, rec, _ = run
    z, P, live = res.z[0], res.P[0], res.live[0]
    pts = rec.column("/world/estimate", "Points3D:positions")
    np.testing.assert_array_equal([len(p) for p in pts], live.astype(int))
    want = enc.uav_position[live] + msc_to_cartesian(z[live])[:, :3]
    np.testing.assert_allclose([p[0] for p in pts if p], want, **F32)
    ell = rec.rows["/world/estimate/covariance"]
    got = {c: [v[0] for v in ell.column(f"Ellipsoids3D:{c}").to_pylist() if v]
           for c in ("centers", "half_sizes", "quaternions", "colors")}
    np.testing.assert_allclose(got["centers"], want, **F32)
    half = np.array(got["half_sizes"])
    r_est = 1.0 / z[live, 0]
    assert np.all(half <= np.minimum(r_est, estimates.ELLIPSOID_MAX_SEMI_AXIS_M)[:, None] + 1e-3)
    # Where not clipped: the 3-sigma axes of J P J^T, along its eigenvectors.
    J = jacobian_msc_to_cartesian(z[live])[:, :3]
    C = J @ P[live] @ np.swapaxes(J, 1, 2)
    w, V = np.linalg.eigh(C)
    semi = 3.0 * np.sqrt(np.clip(w, 0, None))
    clipped = np.any(semi > r_est[:, None], axis=1)
    assert clipped.any() and (~clipped).any()  # the early range is poorly known
    colors = np.array(got["colors"])
    np.testing.assert_array_equal(colors == rerun_sends.rgba(palette.CLIPPED_COLOR), clipped)
    np.testing.assert_allclose(half[~clipped], semi[~clipped], rtol=1e-5, atol=1e-3)
    rot = Rotation.from_quat(np.array(got["quaternions"])[~clipped]).as_matrix()
    long_axis = rot[:, :, 2]  # the largest eigenvalue is the last
    dots = np.abs(np.sum(long_axis * V[~clipped][:, :, 2], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-5)
    trail = rec.column("/world/trails/estimate", "LineStrips3D:strips")[-1][0]
    np.testing.assert_allclose(trail[-1], want[-1], **F32)


def scalars(rec, entity):
    return np.array([v for v in rec.column(entity, "Scalars:scalars")], float)


def test_time_series_equal_the_runs_arrays(run):
    enc, res, rec, _ = run
    z, live = res.z[0], res.live[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rng = scalars(rec, "/plots/range")
        np.testing.assert_allclose(rng[:, 0], 1.0 / enc.z_true[:, 0], rtol=1e-12)
        np.testing.assert_allclose(rng[live, 1], 1.0 / z[live, 0], rtol=1e-12)
        assert np.all(np.isnan(rng[~live, 1]))
        np.testing.assert_allclose(scalars(rec, "/plots/range_error")[:, 0],
                                   metrics.relative_range_error(z[live], enc.z_true[live]))
        ttg = scalars(rec, "/plots/time_to_go")
        np.testing.assert_allclose(ttg[:, 0], metrics.time_to_go(enc.z_true))
        np.testing.assert_allclose(ttg[live, 1], metrics.time_to_go(z[live]))
    err = metrics.state_error(np.where(live[:, None], z, np.nan), enc.z_true)
    nees = scalars(rec, "/plots/nees")
    np.testing.assert_allclose(nees[:, 0], metrics.nees(err[None], res.P[:1])[0])
    np.testing.assert_allclose(nees[:, 1:], np.broadcast_to(metrics.chi2_band(1, 6), (len(z), 2)))
    nis = scalars(rec, "/plots/nis")
    np.testing.assert_allclose(nis[:, 0], res.nis[0])
    np.testing.assert_allclose(nis[:, 1:], np.broadcast_to(metrics.chi2_band(1, 2), (len(z), 2)))
    assert np.isfinite(nis[:, 0]).sum() == res.updated[0].sum()
    names = rec.static["/plots/nees"]["SeriesLines:names"]
    assert names == ["NEES", "chi2(6) 2.5 %", "chi2(6) 97.5 %"]


def test_autopilot_series(jsbsim, kinematic):
    enc, _, rec, _ = jsbsim
    for side in ("uav", "target"):
        got = scalars(rec, f"/plots/autopilot/{side}")
        keys = ["turn_rate_cmd_rad_s", "turn_rate_rad_s", "bank_cmd_rad", "roll_rad"]
        want = np.rad2deg(np.column_stack([enc.columns[f"{side}_{k}"] for k in keys]))
        np.testing.assert_allclose(got, want)
    assert np.abs(scalars(rec, "/plots/autopilot/uav")[:, 0]).max() == pytest.approx(4.0)
    assert not any(e.startswith("/plots/autopilot") for e in kinematic[2].entities)


def test_imm_model_probabilities(imm):
    enc, res, rec, _ = imm
    mu = scalars(rec, "/plots/model_probability")
    live = res.live[0]
    np.testing.assert_array_equal(rec.times("/plots/model_probability"), ns(enc.t[live]))
    np.testing.assert_allclose(mu, res.model_probabilities[0][live])
    np.testing.assert_allclose(mu.sum(axis=1), 1.0)
    rates = enc.scenario["tracker"]["imm_models"]
    assert rec.static["/plots/model_probability"]["SeriesLines:names"] == [
        "CV" if w == 0 else f"CT {w:+g} deg/s" for w in rates]
    assert len(rates) == mu.shape[1] > 3


def test_properties_name_and_ids(run):
    enc, _, rec, rid = run
    assert [s.recording_id for s in rec.stores] == [rid]
    assert rec.stores[0].application_id == recording.APPLICATION_ID
    props = rec.static["/__properties/run"]
    name = enc.scenario["name"]
    assert props == {"scenario": [name], "truth": [enc.scenario["truth"]],
                     "filter": ["msc-ekf"], "seed": [1], "run": [0]}
    assert rec.static["/__properties"]["RecordingInfo:name"] == [f"{name} run 0 seed 1"]


def plot_windows(path):
    """{view id: (kind, start ns, kind, end ns)} of each view's time axis as stored, and the
    ids of the time-series views (kinds: rerun's TimeRangeBoundary union codes, 2 absolute)."""
    reader = RrdReader(path)
    axes, series = {}, set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            b = chunk.to_record_batch()
            view = chunk.entity_path.strip("/").split("/")
            if "TimeAxis:view_range" in b.schema.names:
                r = b.column("TimeAxis:view_range").values
                start, end = r.field("start"), r.field("end")
                axes[view[1]] = (start.type_codes[0].as_py(), start[0].as_py(),
                                 end.type_codes[0].as_py(), end[0].as_py())
            if "ViewBlueprint:class_identifier" in b.schema.names and b.column(
                    "ViewBlueprint:class_identifier").to_pylist()[0] == ["TimeSeries"]:
                series.add(view[1])
    return axes, series


ABSOLUTE = 2  # rerun's TimeRangeBoundary.absolute, in the stored union


def assert_one_window(path, t):
    """Every time-series view of the recording at ``path`` opens on the run's window, from its
    first sample to its last, as absolute times: none on a window of its own, none in negative
    time."""
    axes, series = plot_windows(path)
    assert series and set(axes) == series
    assert set(axes.values()) == {(ABSOLUTE, int(ns(t[0])), ABSOLUTE, int(ns(t[-1])))}


def test_every_plot_opens_on_the_runs_window(run, imm):
    for enc, _, rec, _ in (run, imm):
        assert_one_window(rec.path, enc.t)


def test_default_blueprint_is_embedded(run):
    enc, _, rec, _ = run
    assert len(rec.blueprints) == 1
    views = [cols for path, cols in rec.blueprint_chunks
             if "ViewBlueprint:class_identifier" in cols]
    kinds = sorted((c["ViewBlueprint:class_identifier"][0][0],
                    c["ViewBlueprint:space_origin"][0][0]) for c in views)
    plots = [("TimeSeries", p[1:]) for p in sorted(PLOT_ENTITIES)]
    if enc.full_rate:
        plots += [("TimeSeries", p[1:]) for p in sorted(AUTOPILOT)]
    assert kinds == sorted([("3D", "world"), ("3D", "world"), ("2D", "map"), ("2D", "sensor"),
                            ("TextLog", "events")] + plots)
    # The close-up and the autopilots share a tab container (JSBSim truth); else the close-up
    # stands alone.
    tabs = [cols for _, cols in rec.blueprint_chunks
            if cols.get("ContainerBlueprint:container_kind") == [[1]]]  # ContainerKind.Tabs
    assert len(tabs) == (1 if enc.full_rate else 0)
    if tabs:
        assert len(tabs[0]["ContainerBlueprint:contents"][0]) == 3
    # The main 3D view frames the encounter (it follows nothing); the close-up follows the
    # intruder.
    eyes = [cols for path, cols in rec.blueprint_chunks
            if "EyeControls3D:tracking_entity" in cols]
    assert sorted(e["EyeControls3D:tracking_entity"][0][0] for e in eyes) == ["world/intruder"]


def test_map_is_north_up_and_shows_both_aircraft(run):
    enc, res, rec, _ = run
    for entity, pos in (("/map/uav", enc.uav_position), ("/map/intruder", enc.target_position)):
        xy = rec.one_per_row(entity, "Points2D:positions")
        np.testing.assert_allclose(xy, np.column_stack([pos[:, 1], -pos[:, 0]]), **F32)
    # Both aircraft inside the map's bounds and the 3D eye's view of the box of both paths.
    bounds = [cols["VisualBounds2D:range"][0][0] for _, cols in rec.blueprint_chunks
              if "VisualBounds2D:range" in cols]
    (b,) = [b for b in bounds if b["x_range"][1] > 1000]  # the map's (the camera's is in deg)
    (x0, x1), (y0, y1) = b["x_range"], b["y_range"]
    for pos in (enc.uav_position, enc.target_position):
        assert x0 < pos[:, 1].min() and pos[:, 1].max() < x1
        assert y0 < -pos[:, 0].max() and -pos[:, 0].min() < y1


def test_camera_view_bearings_truth_and_estimate(run):
    enc, res, rec, _ = run
    v = np.flatnonzero(enc.valid)
    pts = rec.column("/sensor/bearing", "Points2D:positions")
    np.testing.assert_array_equal([len(p) for p in pts], enc.valid.astype(int))
    got = np.array([p[0] for p in pts if p])
    np.testing.assert_allclose(got, np.column_stack([np.rad2deg(enc.az[v]),
                                                     -np.rad2deg(enc.el[v])]), rtol=1e-6)
    # The true direction in the camera frame, computed independently through the body and
    # mounting rotations, is where the noisy bearings are (0.1 mrad noise).
    true = rec.one_per_row("/sensor/true_direction", "Points2D:positions")
    rot = (Rotation.from_euler("ZYX", enc.uav_attitude[:, ::-1])
           * Rotation.from_euler("ZYX", enc.mounting[::-1]))
    u = rot.inv().apply(enc.target_position - enc.uav_position)
    np.testing.assert_allclose(true[:, 0], np.rad2deg(np.arctan2(u[:, 1], u[:, 0])), atol=1e-4)
    assert np.abs(np.deg2rad(true[v] - got) * [1, 1]).max() < 6e-4  # < 6 sigma
    # The estimate's direction is close to the truth once the track has settled.
    est = rec.column("/sensor/estimated_direction", "Points2D:positions")
    live = np.flatnonzero(res.live[0])
    late = [k for k in live if enc.t[k] > 12 and enc.valid[k]]
    err = np.array([np.asarray(est[k][0]) - true[k] for k in late])
    assert np.abs(np.deg2rad(err)).max() < 1e-3
    fov = rec.static["/sensor/field_of_view"]["LineStrips2D:strips"][0]
    a, e = enc.scenario["sensor"]["fov_az_deg"], enc.scenario["sensor"]["fov_el_deg"]
    np.testing.assert_allclose(np.abs(np.array(fov)), np.broadcast_to([a, e], (5, 2)))


def event_rows(rec, entity="/events"):
    """[(time_ns, text without its time, time written in the text)] of a TextLog entity."""
    out = []
    for t, (text,) in zip(rec.times(entity), rec.column(entity, "TextLog:text"), strict=True):
        shown, unit, body = text.lstrip().split(" ", 2)
        assert unit == "s" and body.startswith(" "), text  # "  5.0 s  UAV maneuver ..."
        out.append((int(t), body.lstrip(), float(shown)))
    return out


def test_events(run):
    enc, res, rec, _ = run
    rows = event_rows(rec)
    texts, times = [r[1] for r in rows], rec.times("/events")
    ev = dict(zip(texts, times, strict=True))
    # Each text starts with its row's time (the viewer's own time column is hidden: cut).
    np.testing.assert_allclose([r[2] for r in rows], times / 1e9, atol=0.05 + 1e-9)
    width = {len(rec.column("/events", "TextLog:text")[k][0].split(" s  ")[0])
             for k in range(len(rows))}
    assert len(width) == 1  # aligned
    assert ev["UAV maneuver: s-turn right 4 deg/s (5-9 s)"] == ns(5.0)
    assert ev["UAV maneuver ends: s-turn right 4 deg/s"] == ns(9.0)
    assert ev["target left the view"] == ns(enc.t[np.flatnonzero(~enc.valid)[0]])
    assert ev["track 0 ended: no-measurement"] == ns(res.end_time[0])
    d = np.linalg.norm(enc.target_position - enc.uav_position, axis=1)
    assert ev[f"closest approach: {d.min():.0f} m"] == ns(enc.t[np.argmin(d)])
    assert ev["track 0 started"] == 0
    assert list(times) == sorted(times)


def test_nees_axis_shows_its_band(run):
    enc, res, rec, _ = run
    axes = [cols["ScalarAxis:range"][0] for _, cols in rec.blueprint_chunks
            if "ScalarAxis:range" in cols]
    lo6, hi6 = metrics.chi2_band(1, 6)[0]
    err = metrics.state_error(np.where(res.live[0][:, None], res.z[0], np.nan), enc.z_true)
    nees = metrics.nees(err[None], res.P[:1])[0]
    want = (0.0, max(1.5 * hi6, 1.15 * float(np.nanquantile(nees, 0.95))))
    assert any(np.allclose(r, want) for r in axes), axes
    assert want[1] > hi6


def test_recording_ids_carry_the_scenario():
    ekf, imm = resolve("thesis-A"), resolve("thesis-A", ['tracker.filter="imm"'])
    a, b = recording.recording_id(ekf, 1, 3), recording.recording_id(imm, 1, 3)
    assert a != b and a.startswith("thesis-A-") and a.endswith("-seed1-run000003")
    assert a == recording.recording_id(resolve("thesis-A"), 1, 3)


def test_imm_per_model_estimates(imm):
    """The IMM's per-model estimates (TrackResult.model_z) as one point per model."""
    enc, res, rec, _ = imm
    m = res.model_probabilities.shape[2]
    live = res.live[0]
    pts = rec.column("/world/estimate/models", "Points3D:positions")
    np.testing.assert_array_equal([len(p) for p in pts], live.astype(int) * m)
    k = int(np.flatnonzero(live)[-1])
    spread = np.ptp(1.0 / res.model_z[0, live, :, 0], axis=1)
    assert np.max(spread) > 1.0  # the models' ranges differ: the points are the models' own
    for j in range(m):
        np.testing.assert_allclose(
            pts[k][j], enc.uav_position[k] + msc_to_cartesian(res.model_z[0, k, j])[:3], **F32)
    rng = scalars(rec, "/plots/range_models")
    np.testing.assert_allclose(rng[np.flatnonzero(live).size - 1],
                               1.0 / res.model_z[0, k, :, 0], rtol=1e-9)


# ----------------------------------------------------------------------------------------------
# Helpers against scipy and by construction


def test_quaternions_against_scipy():
    rng = np.random.default_rng(3)
    e = rng.uniform(-np.pi, np.pi, (500, 3))
    e[:, 1] /= 2.0
    q = trajectories.euler_quaternions(e)
    want = Rotation.from_euler("ZYX", e[:, ::-1])
    assert (Rotation.from_quat(q) * want.inv()).magnitude().max() < 1e-12
    m = np.concatenate([Rotation.random(500, random_state=4).as_matrix(),
                        Rotation.from_rotvec(np.pi * np.eye(3)).as_matrix(), np.eye(3)[None]])
    q = estimates.matrix_quaternions(m)
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), m, atol=1e-12)


def test_fov_outline_is_the_angular_limits_on_a_sphere():
    fov_az, fov_el, radius = np.deg2rad(110), np.deg2rad(15), 500.0
    outline, meridian = trajectories.fov_outline(fov_az, fov_el, radius)
    for strip in (outline, meridian):
        np.testing.assert_allclose(np.linalg.norm(strip, axis=1), radius)
    az = np.arctan2(outline[:, 1], outline[:, 0])
    el = np.arctan2(-outline[:, 2], np.hypot(outline[:, 0], outline[:, 1]))
    assert az.min() == pytest.approx(-fov_az) and az.max() == pytest.approx(fov_az)
    assert el.min() == pytest.approx(-fov_el) and el.max() == pytest.approx(fov_el)
    np.testing.assert_allclose(outline[0], outline[-1], atol=1e-9)  # closed
    on_edge = (np.isclose(np.abs(az), fov_az) | np.isclose(np.abs(el), fov_el))
    assert on_edge.all()


def test_trail_strips_bounded():
    pts = np.arange(5000.0)[:, None] * np.ones(3)
    rows, flat, counts = trajectories.trail_strips(pts, max_points=100, max_rows=1000)
    assert len(rows) <= 1001 and rows[-1] == 4999 and counts.max() <= 101
    assert counts.sum() == len(flat)
    last = flat[-counts[-1]:, 0]
    assert last[0] == 0 and last[-1] == 4999 and np.all(np.diff(last) > 0)


def test_ellipsoid_clip_bounds():
    z = np.array([[1 / 2000.0, 0.1, 0.0, -0.05, 0.0, 0.0]])
    P = np.diag([(1 / 2000.0) ** 2, 1e-8, 1e-8, 1e-4, 1e-6, 1e-6])[None]  # 100 % in 1/r
    half, _, clipped, semi = estimates.covariance_ellipsoids(z, P)
    assert clipped[0] and semi[0].max() == pytest.approx(6000.0, rel=1e-6)
    assert half[0].max() == pytest.approx(2000.0)
    half, _, clipped, _ = estimates.covariance_ellipsoids(z, P / 1e4)
    assert not clipped[0] and half[0].max() == pytest.approx(60.0, rel=1e-6)


def test_no_rerun_in_the_tracker():
    for f in (ROOT / "tracker").glob("*.py"):
        assert "rerun" not in f.read_text(), f


# ----------------------------------------------------------------------------------------------
# Failures: a clear RecordingError naming the path and the cause, and nothing left behind


@pytest.fixture(scope="module")
def small_run():
    sc = resolve("thesis-A")
    enc = engine.simulate(sc, batch.run_seed(1, 0))
    return enc, engine.track(sc, [enc])


def test_missing_folder(tmp_path, small_run):
    path = tmp_path / "nope" / "run.rrd"
    with pytest.raises(RecordingError, match="No such file or directory") as e:
        write_run_recording(path, *small_run, recording_id="x")
    assert str(path) in str(e.value) and e.value.path == path
    assert list(tmp_path.iterdir()) == []


def test_target_is_a_folder(tmp_path, small_run):
    path = tmp_path / "run.rrd"
    path.mkdir()
    with pytest.raises(RecordingError, match=str(path)):
        write_run_recording(path, *small_run, recording_id="x")
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"] and path.is_dir()


def test_overwrites_in_place(tmp_path, small_run):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"old")
    write_run_recording(path, *small_run, recording_id="new")
    assert [s.recording_id for s in RrdReader(path).recordings()] == ["new"]
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]
    rerun_verify(path)


def unwritable_folder(tmp_path):
    """A folder this process cannot create files in: a read-only one, or (as root, whom file
    modes do not stop) sysfs."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        (d / "probe").touch()
    except PermissionError:
        return d
    (d / "probe").unlink()
    d.chmod(0o700)
    try:
        (Path("/sys") / "probe.rrd").touch()
    except PermissionError:
        return Path("/sys")
    pytest.skip("no folder here refuses this user")


def test_unwritable_folder(tmp_path, small_run):
    d = unwritable_folder(tmp_path)
    path = d / "run.rrd"
    try:
        with pytest.raises(RecordingError, match="Permission denied") as e:
            write_run_recording(path, *small_run, recording_id="x")
        assert str(path) in str(e.value)
        assert not path.exists() and not list(d.glob(".run.rrd.*"))
    finally:
        if d != Path("/sys"):
            d.chmod(0o700)


CHILD = textwrap.dedent("""
    import resource, signal, sys
    from cosim.run import batch, engine
    from cosim.io.recording import RecordingError, write_run_recording
    from cosim.scenario import resolve
    sc = resolve("thesis-A")
    enc = engine.simulate(sc, batch.run_seed(1, 0))
    res = engine.track(sc, [enc])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails (EFBIG), no kill
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
    try:
        write_run_recording(sys.argv[1], enc, res, 0, recording_id="full-disk")
    except RecordingError as exc:
        print(exc, file=sys.stderr)
        sys.exit(3)
    print("written")
""")


def test_disk_full_leaves_nothing(tmp_path):
    """A file-size limit (as a full disk would) makes the write fail part way."""
    path = tmp_path / "run.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1")
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), "50000"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 3, out.stdout + out.stderr
    assert f"cannot write Rerun recording {path}: File too large" in out.stderr
    assert list(tmp_path.iterdir()) == []
    # The same child with room to write succeeds: the limit is what failed it.
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(50 * 2**20)], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "written" in out.stdout, out.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]
    rerun_verify(path)


# ----------------------------------------------------------------------------------------------
# What a user needs to see: the range's sigma, the IMM's models, legends off the data, events
# with their times


def test_range_sigma_is_the_first_order_sigma_of_P(run):
    """plots/range_sigma is sqrt(P11) / z1^2 of the run's covariance where the track is live
    (and |r_est - r| with truth); plots/range carries estimate -+ that sigma."""
    enc, res, rec, _ = run
    z, P, live = res.z[0], res.P[0], res.live[0]
    sig = scalars(rec, "/plots/range_sigma")  # rows where live
    np.testing.assert_array_equal(rec.times("/plots/range_sigma"), ns(enc.t[live]))
    want = np.sqrt(P[live, 0, 0]) / z[live, 0] ** 2
    np.testing.assert_allclose(sig[:, 0], want, rtol=1e-12)
    r_true = np.linalg.norm(enc.target_position - enc.uav_position, axis=1)
    np.testing.assert_allclose(sig[:, 1], np.abs(1.0 / z[live, 0] - r_true[live]),
                               rtol=1e-6, atol=1e-3)
    rng = scalars(rec, "/plots/range")
    np.testing.assert_allclose(rng[live, 2], 1.0 / z[live, 0] - want, rtol=1e-12)
    np.testing.assert_allclose(rng[live, 3], 1.0 / z[live, 0] + want, rtol=1e-12)
    # The filter's own sigma is what it is: wide at the start, metres once the range is known.
    assert want[0] > 100.0 and want[-1] < 0.02 * r_true[live][-1]
    assert rec.static["/plots/range_sigma"]["SeriesLines:names"] == [
        "sigma_range (first order)", "|r_est - r|"]


def views(rec):
    """{view id: {class, origin, name, legend (visible, corner), y_range, contents}}."""
    out = {}
    for path, cols in rec.blueprint_chunks:
        parts = path.strip("/").split("/")
        if parts[0] != "view":
            continue
        v = out.setdefault(parts[1], {})
        if len(parts) == 2 and "ViewBlueprint:class_identifier" in cols:
            v.update(cls=cols["ViewBlueprint:class_identifier"][0][0],
                     origin=cols["ViewBlueprint:space_origin"][0][0],
                     name=cols["ViewBlueprint:display_name"][0][0])
        elif parts[-1] == "PlotLegend":
            v["legend"] = (cols["PlotLegend:visible"][0][0],
                           (cols.get("PlotLegend:corner") or [[None]])[0][0])
        elif parts[-1] == "ScalarAxis":
            v["y_range"] = tuple(cols["ScalarAxis:range"][0][0])
        elif parts[-1] == "ViewContents":
            v["contents"] = cols["ViewContents:query"][0]
        elif parts[-1] in ("TextLogColumns", "TextLogFormat"):
            v.update(cols)
    return out


def view_entities(v):
    if v["contents"] == ["$origin/**"]:
        return ["/" + v["origin"]]
    return ["/" + q.removeprefix("+ ") for q in v["contents"]]


def view_data(rec, entities):
    """Times (s) and values (n, m) of the plot entities of one view, on a common grid."""
    times = sorted(set().union(*(set(rec.times(e)) for e in entities)))
    at = {t: k for k, t in enumerate(times)}
    cols = []
    for e in entities:
        v = scalars(rec, e)
        block = np.full((len(times), v.shape[1]), np.nan)
        block[[at[t] for t in rec.times(e)]] = v
        cols.append(block)
    return np.array(times) / 1e9, np.concatenate(cols, axis=1)


CORNERS = {1: "LeftTop", 2: "RightTop", 3: "LeftBottom", 4: "RightBottom"}


@pytest.mark.parametrize("which", ["kinematic", "jsbsim", "imm"])
def test_no_legend_covers_data(which, request):
    """Every time-series view either hides its legend (its title names the series and their
    colours) or shows it in a corner whose box, sized for the layout on a 1920 x 1080 screen,
    holds none of the view's data as recorded."""
    enc, res, rec, _ = request.getfixturevalue(which)
    plots = [v for v in views(rec).values() if v.get("cls") == "TimeSeries"]
    assert len(plots) >= 6
    shown = 0
    for v in plots:
        visible, corner = v["legend"]
        if not visible:
            assert "grey" in v["name"] or "key" in v["name"] or "IMM" in v["name"] \
                or "error" in v["name"], v["name"]
            continue
        shown += 1
        entities = view_entities(v)
        t, values = view_data(rec, entities)
        names = [n for e in entities for n in rec.static[e]["SeriesLines:names"]]
        # The autopilots sit in the tab area under the camera view: their plot size.
        px = plot_px_of(enc, res, v)
        covered = legends.legend_covers(t, values, (enc.t[0], enc.t[-1]), v["y_range"],
                                          names, px, CORNERS[corner])
        assert covered == 0, (v["name"], CORNERS[corner])
    assert shown == (2 if enc.full_rate else 0)  # the two autopilots' legends


def plot_px_of(enc, res, v):
    """The plot size default_blueprint placed the view's legend for."""
    r = blueprint
    height = r.SCREEN_PX[1] - r.SCREEN_CHROME_PX
    left_w = r.SCREEN_PX[0] * r.COLUMN_SHARES[0] / sum(r.COLUMN_SHARES)
    assert "autopilot" in v["origin"]
    return (left_w / 2 - r.PLOT_CHROME_PX[0],
            height * r.LEFT_ROW_SHARES[1] / sum(r.LEFT_ROW_SHARES) * r.SIDE_ROW_SHARES[1]
            / sum(r.SIDE_ROW_SHARES) - r.TAB_BAR_PX - r.PLOT_CHROME_PX[1])


def test_the_events_view_shows_the_time(run):
    """The viewer draws its own time column 32 px wide (times past 9 s cut): the Events view
    hides it and shows the level and the text, which starts with the time, in monospace."""
    _, _, rec, _ = run
    (ev,) = [v for v in views(rec).values() if v.get("cls") == "TextLog"]
    assert ev["origin"] == "events" and ev["contents"] == ["$origin/**"]  # events/daa too
    assert ev["TextLogColumns:timeline_columns"] == [[{"visible": False, "timeline": "time"}]]
    kinds = [(c["kind"], c["visible"]) for c in ev["TextLogColumns:text_log_columns"][0]]
    assert kinds == [(2, True), (3, True)]  # LogLevel, Body; no entity path
    assert ev["TextLogFormat:monospace_body"] == [[True]]


def lab(rgb):
    """CIE L*a*b* (D65) of 8-bit sRGB colours (n, 3)."""
    c = np.asarray(rgb, float)[..., :3] / 255.0
    c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                  [0.0193, 0.1192, 0.9505]])
    xyz = c @ m.T / np.array([0.9505, 1.0, 1.089])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]),
                     200 * (f[..., 1] - f[..., 2])], axis=-1)


def min_delta_e(rgb):
    L = lab(rgb)
    d = np.linalg.norm(L[:, None] - L[None], axis=-1)
    return d[np.triu_indices(len(L), 1)].min()


def unpack(colors):
    return [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in colors]


def test_imm_models_have_distinct_colours_shared_by_every_view(imm):
    """The 7 default models: no two colours alike (CIE76 delta E >= 30), and each model the
    same colour in the probability plot, the per-model range plot, the 3D points and the key;
    the key's labels in rate order; the 3D points unlabelled (names on hover)."""
    enc, res, rec, _ = imm
    m = res.model_probabilities.shape[2]
    assert m == 7
    prob = rec.static["/plots/model_probability"]["SeriesLines:colors"]
    assert rec.static["/plots/range_models"]["SeriesLines:colors"] == prob
    key = rec.static["/legend/models"]
    assert key["Points2D:colors"] == prob and key["Points2D:show_labels"] == [True]
    assert key["Points2D:labels"] == rec.static["/plots/model_probability"]["SeriesLines:names"]
    points = rec.column("/world/estimate/models", "Points3D:colors")
    assert all(row == prob for row in points if row)
    assert rec.static["/world/estimate/models"]["Points3D:show_labels"] == [False]
    assert min_delta_e(unpack(prob)) >= 30.0
    # The key: one row, left turns on the left, by rate.
    rates = enc.scenario["tracker"]["imm_models"]
    x = np.array(key["Points2D:positions"])[:, 0]
    assert list(np.argsort(x)) == list(np.argsort(rates))
    assert np.all(np.array(key["Points2D:positions"])[:, 1] == 0)
