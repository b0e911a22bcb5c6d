"""Random streams: new ones come last, so existing scenarios draw exactly what they drew."""

import hashlib

import numpy as np
import pyarrow.parquet as pq

from cosim.cli import main
from cosim.run import engine

# The streams before the realism streams were added; children of a run's SeedSequence are
# positional.
ORIGINAL_STREAMS = ("uav", "target", "sensor", "initial_errors", "sampling", "navigation")


# The hashed columns under the names they had when the hash was taken (the run table's
# vocabulary changed since; docs/tables.md).
HASHED_AS = {**{f"z{j}_true": f"true_z{j}" for j in range(1, 7)},
             **{f"{who}_{axis}_m": f"{who}_{axis[0]}_m" for who in ("uav", "target")
                for axis in ("north", "east", "down")},
             "az_rad": "az_cam_rad", "el_rad": "el_cam_rad", "valid": "in_view"}


def truth_and_bearing_hash(path):
    """sha256 over the run table's truth and camera columns (the tracker's are left out: its
    defaults may change without changing what the runs draw)."""
    table = pq.read_table(path)
    cols = [c for c in table.column_names if c in ("run", "t_s") or c in HASHED_AS
            or c.startswith(("uav_", "target_"))]
    h = hashlib.sha256()
    for c in cols:
        h.update(HASHED_AS.get(c, c).encode())
        h.update(np.ascontiguousarray(table.column(c).to_numpy()).tobytes())
    return h.hexdigest()


def test_existing_streams_keep_their_places():
    assert engine.STREAMS[:len(ORIGINAL_STREAMS)] == ORIGINAL_STREAMS
    assert len(set(engine.STREAMS)) == len(engine.STREAMS)


def test_an_existing_scenarios_runs_draw_what_they_drew_before(tmp_path):
    """thesis-A with process noise, random initial errors and navigation attitude noise, 4 runs
    of seed 7: the truth and bearings are bit for bit those of the code before the realism
    models (hash taken from main at 56a6db6 with the same command)."""
    assert main(["batch", "thesis-A", "--runs", "4", "--seed", "7", "--out", str(tmp_path),
                 "--workers", "1", "--set", "uav.nav_attitude_noise_mrad=0.1",
                 "--set", "tracker.random_initial_errors=true"]) == 0
    assert truth_and_bearing_hash(tmp_path / "runs.parquet") == \
        "1fb7df425ade76484e1a4f1e5fe93189312b9d442dc00a751fddfd52c76d43c5"
