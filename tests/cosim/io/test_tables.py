"""One vocabulary for the tables the commands write (docs/tables.md, docs/record-format.md):
every column a run, a batch or a track writes is documented with its unit, every documented
column is written, a name's unit suffix is its unit, and a quantity two tables hold has one
name in both, with the same values."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[3]
# A kinematic head-on the UAV avoids (fast), with the camera's realism (a detection range,
# time-stamp jitter, a second camera) and navigation errors on: every optional kinematic column
# is written.
REALISM = ['geometry.kind="cpa"', "geometry.t_cpa_s=28", "geometry.hmd_m=60",
           "geometry.vmd_m=-10", "geometry.relative_heading_deg=180", "duration_s=40",
           "sensor.sigma_az_mrad=1", "sensor.sigma_el_mrad=1", 'daa.avoid="turn"',
           "sensor.detection_range_m=6000", "sensor.timestamp_jitter_s=0.002",
           "uav.nav_position_sigma_m=0.5", "uav.nav_velocity_sigma_mps=0.05",
           "sensor.cameras=[{}, {mount_yaw_deg = 180.0}]"]
SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_mps", "m/s"), ("_norm", "normalised"), ("_rad", "rad"),
                ("_deg", "deg"), ("_m", "m"), ("_s", "s"))
NO_UNIT = {"-", "flag", "count", "probability", "ratio"}


def quiet(argv):
    with contextlib.redirect_stdout(io.StringIO()):
        return main(argv)


def sets(items):
    return sum((["--set", s] for s in items), [])


def names_of(cell):
    """The column names of a table cell: `a`, `b`; `z1_x` .. `z6_x` (a numbered range);
    `mu1`, `mu2`, .. (any number)."""
    out = []
    for m in re.finditer(r"`([a-z0-9_*]+)` \.\. `([a-z0-9_]+)`|`([a-z0-9_*]+)`(, \.\.)?", cell):
        if m.group(1):
            a, b = m.group(1), m.group(2)
            lo, hi = int(re.search(r"\d", a).group()), int(re.search(r"\d", b).group())
            out += [re.sub(r"\d", str(k), a, count=1) for k in range(lo, hi + 1)]
        elif m.group(4):  # "`mu2`, .." : the rest of a numbered family
            out.append(re.sub(r"\d+", "N", m.group(3)))
        else:
            out.append(m.group(3))
    return out


def documented(path, heading):
    """[(names, unit cell)] of the table under ``heading`` in ``path``."""
    text = path.read_text()
    section = text[text.index(heading):]
    section = section[:section.find("\n## ", 1)] if "\n## " in section[1:] else section
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) >= 2:
            rows.append((names_of(cells[0]), cells[1]))
    return rows


def column_set(rows):
    """The documented names, ``target_*`` expanded from the UAV's JSBSim columns."""
    names = {n for ns, _ in rows for n in ns}
    if "target_*" in names:
        names.discard("target_*")
        jsbsim = {n for ns, unit in rows for n in ns if n.startswith("uav_")
                  and not n.endswith(("_north_m", "_east_m", "_down_m"))}
        names |= {"target_" + n[len("uav_"):] for n in jsbsim}
    return names


def matches(names, column):
    return column in names or any(n.endswith("N") and re.fullmatch(n[:-1] + r"\d+", column)
                                  for n in names)


RUN_DOC = documented(ROOT / "docs" / "tables.md", "## `run.parquet`")
TRACK_DOC = documented(ROOT / "docs" / "tables.md", "## `track.parquet`")
RECORD_DOC = documented(ROOT / "docs" / "record-format.md", "| column |")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A mitigated kinematic run with every realism column, a track of its record with its
    own scenario, and a one-run JSBSim batch (its autopilot and attitude columns)."""
    d = tmp_path_factory.mktemp("tables")
    assert quiet(["run", "thesis-C", "--seed", "2", "--out", str(d / "run"), *sets(REALISM)]) == 0
    scenario = d / "scenario.toml"
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert main(["show", "thesis-C", *sets(REALISM)]) == 0
    scenario.write_text(out.getvalue())
    assert quiet(["track", str(d / "run" / "record.parquet"), "--scenario", str(scenario),
                  "--out", str(d / "track")]) == 0
    assert quiet(["batch", "jsbsim-A", "--runs", "1", "--seed", "1", "--workers", "1",
                  "--set", "duration_s=6", "--out", str(d / "batch")]) == 0
    read = {name: pq.read_table(path).to_pydict() for name, path in (
        ("run", d / "run" / "run.parquet"), ("record", d / "run" / "record.parquet"),
        ("track", d / "track" / "track.parquet"), ("runs", d / "batch" / "runs.parquet"))}
    return read


def test_every_run_table_column_is_documented_and_every_documented_one_written(written):
    names = column_set(RUN_DOC)
    have = set(written["run"]) | set(written["runs"])
    assert sorted(c for c in have if not matches(names, c)) == []
    assert sorted(n for n in names if not any(matches({n}, c) for c in have)) == []
    assert list(written["runs"])[:2] == ["run", "t_s"]


def test_the_track_table_and_the_record_are_documented(written):
    track = column_set(TRACK_DOC)
    assert sorted(c for c in written["track"] if not matches(track, c)) == []
    assert sorted(n for n in track if not any(matches({n}, c) for c in written["track"])) == []
    assert set(written["record"]) == column_set(RECORD_DOC)


@pytest.mark.parametrize("rows", [RUN_DOC, TRACK_DOC], ids=["run", "track"])
def test_a_names_unit_suffix_is_its_documented_unit(rows):
    for names, unit in rows:
        units = [u.strip() for u in unit.split(",")]
        for k, name in enumerate(names):
            u = units[k] if len(units) == len(names) else unit
            if u.startswith("as ") or name == "target_*":
                continue
            suffix = next((s for s, _ in SUFFIX_UNITS if name.endswith(s)), None)
            if suffix is None:
                assert u in NO_UNIT or name.startswith("z"), (name, u)
            else:
                assert u == dict(SUFFIX_UNITS)[suffix], (name, u)


def same(a, b):
    a, b = np.array(a, float), np.array(b, float)
    scale = np.nanmax(np.abs(a)) if np.isfinite(a).any() else 0.0
    return np.array_equal(np.isnan(a), np.isnan(b)) and np.allclose(
        a, b, rtol=1e-9, atol=1e-12 * scale, equal_nan=True)


def test_a_quantity_two_tables_hold_has_one_name_and_the_same_values(written):
    """The run and the record it wrote: the bearings and the navigation the tracker was given
    under one name, bit for bit. The run and its record's track: the estimates under one name,
    the same to 1e-12 of scale (a closed loop's frames round differently in their last bits;
    the time to go -1/z4 near the closest approach, where z4 -> 0, to 1e-9 of itself)."""
    run, record, track = written["run"], written["record"], written["track"]
    given = set(run) & set(record)
    assert given == {"t_s", "az_rad", "el_rad", "valid", "north_m", "east_m", "down_m",
                     "vn_mps", "ve_mps", "vd_mps"}
    for c in sorted(given):
        np.testing.assert_array_equal(np.array(run[c], float), np.array(record[c], float), c)
    estimated = set(run) & set(track)
    assert {f"z{j}_est" for j in range(1, 7)} <= estimated
    assert {"t_cpa_est_s", "hmd_est_m", "p_lowc", "nis", "mu1"} <= estimated
    for c in sorted(estimated):
        assert same(run[c], track[c]), c
    # the truth and the estimate of the intruder's position have two names, and agree once
    # the track has found the range
    late = np.array(run["t_s"]) > 20.0
    est = np.column_stack([track[f"target_{a}_est_m"] for a in ("north", "east", "down")])
    true = np.column_stack([run[f"target_{a}_m"] for a in ("north", "east", "down")])
    r = np.linalg.norm(true - np.column_stack([run[f"uav_{a}_m"] for a in ("north", "east",
                                                                           "down")]), axis=1)
    live = late & np.all(np.isfinite(est), axis=1)
    assert live.sum() > 20
    assert np.all(np.linalg.norm(est[live] - true[live], axis=1) < 0.05 * r[live])
