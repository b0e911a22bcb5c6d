"""One encounter run as a Rerun recording (.rrd) that opens on a useful layout.

``write_run_recording(path, enc, res, i, recording_id=..., properties=...)`` writes run ``i``
of a ``TrackResult`` together with its ``Encounter`` to one ``.rrd`` file: the truth, the
bearings, the estimate with its covariance, the filter's own signals and, for JSBSim truth,
the autopilots; a top-down map, the camera's view and the run's events; the DAA's outputs and
the avoidance where the run has them; plus the run's recording properties and a default
blueprint. Open it with ``rerun FILE``. docs/recording.md lists every entity path. A
``RecordScene`` (a user's record, no truth) is logged the same way without the parts that
need the truth.

What each part draws lives in its own module: ``trajectories`` (the aircraft, the camera, the
bearings, the trails, the map), ``estimates`` (the estimate and its ellipsoid, the IMM's
models, the camera's view), ``events`` and ``plots`` (the text log and the time series),
``risk_recording`` (the DAA) and ``avoid_recording``, ``blueprint`` (the layout, with ``legends``);
``rerun_sends`` is how all of them send, ``rrd_file`` how the file is written and checked.

Everything is logged once per run from the arrays the simulator already holds, with column
sends (``send_columns``); there is no Rerun call in any physics or filter loop. The recording is
encoded in memory (a memory sink, not ``RecordingStream.save``: a file sink writes from a
background thread, and under a file-size limit its flush and disconnect hung, raising nothing,
over a truncated file), then written and verified by ``rrd_file.write_verified``. A Rerun
stream is not fork-safe: worker processes that log should be started with ``spawn``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import rerun as rr

from . import estimates, trajectories
from .avoid_recording import log_avoid
from .blueprint import default_blueprint
from .events import log_events
from .plots import log_time_series
from .rerun_sends import TIMELINE
from .risk_recording import log_daa
from .rrd_file import RecordingError, write_verified
from .scene import RecordScene, initial_range

APPLICATION_ID = "uav-cosim"

__all__ = ["APPLICATION_ID", "TIMELINE", "RecordingError", "RecordScene", "log_run",
           "recording_id", "write_run_recording"]


def write_run_recording(path, enc, res, i=0, *, recording_id, properties=None, name=None,
                        application_id=APPLICATION_ID, fsync=False) -> Path:
    """Write run ``i`` of ``res`` (a ``TrackResult``) with its ``Encounter`` ``enc`` to ``path``.

    ``recording_id``: the recording's id (give each run its own, e.g. "<batch>-run0007");
    ``properties``: values (str, int, float, bool) attached as the recording property "run",
    on top of the scenario name, truth and filter taken from the run (and ``run_index`` = i
    unless ``properties`` names the run as "run" or "run_index");
    ``name``: the recording name shown in the viewer (default: scenario, run and seed).
    Returns the path. Raises ``RecordingError`` (the target untouched, no temporary file left)
    if the file cannot be written or read back complete.
    """
    path = Path(path)
    props = _properties(enc, i, properties)
    if name is None:
        name = f"{props['scenario']} run {props.get('run', props.get('run_index'))}"
        if "seed" in props:
            name += f" seed {props['seed']}"
    rec = rr.RecordingStream(application_id, recording_id=str(recording_id),
                             send_properties=False)
    if not rec.is_enabled():
        raise RecordingError(path, "Rerun logging is disabled (is the RERUN environment "
                                   "variable set to off?)")
    try:
        memory = rec.memory_recording()
        rec.send_recording_name(str(name))
        rec.send_property("run", rr.AnyValues(**props))
        entities = log_run(rec, enc, res, i)
        entities += log_daa(rec, enc, getattr(res, "daa", None), i)  # where the run has them
        loop = getattr(res, "loop", None)  # a closed loop's avoidance, where it flew one
        if loop is not None:
            entities += log_avoid(rec, enc, loop.facts[i], loop.columns[i], enc.scenario)
        rec.send_blueprint(default_blueprint(enc, res, i), make_active=True, make_default=True)
        data = memory.drain_as_bytes()
    finally:
        rec.disconnect()
    write_verified(path, data, str(recording_id), entities, fsync)
    return path


def _properties(enc, i, properties):
    """The recording property "run": the scenario's name, truth and filter, the caller's
    ``properties`` over them, and ``run_index`` = i unless the caller names the run ("run" or
    "run_index"). Values other than str, bool, int, float are stored as their str()."""
    sc = enc.scenario
    props = {"scenario": str(sc.get("name", "")), "truth": str(sc.get("truth", "")),
             "filter": str(sc.get("tracker", {}).get("filter", ""))}
    for key, value in (properties or {}).items():
        if value is None:
            continue
        if isinstance(value, np.generic):
            value = value.item()
        props[str(key)] = value if isinstance(value, str | bool | int | float) else str(value)
    if "run" not in props and "run_index" not in props:
        props["run_index"] = int(i)
    return props


def recording_id(scenario, seed, run):
    """The id of run ``run`` of a batch: scenario name, a digest of the resolved scenario (so
    that runs of one scenario and seed with other settings, e.g. EKF and IMM, never merge in
    the viewer), seed and run."""
    digest = hashlib.sha256(json.dumps(scenario, sort_keys=True, default=str).encode())
    return f"{scenario['name']}-{digest.hexdigest()[:12]}-seed{seed}-run{run:06d}"


def log_run(rec, enc, res, i=0, *, fov_radius=None, marker_size=None):
    """Log run ``i`` of ``res`` and its encounter ``enc`` (an ``Encounter``, or a
    ``RecordScene`` without truth) to ``rec``: the 3D scene, the top-down map, the camera's
    view, the events and the time series. Returns the entity paths logged. ``fov_radius`` (m):
    the sphere the field-of-view outline is drawn on (default a fifth of the initial range);
    ``marker_size`` (m): the aircraft markers' length (default 3 % of the initial range: true
    size would be a pixel)."""
    scale = initial_range(enc)
    fov_radius = 0.2 * scale if fov_radius is None else float(fov_radius)
    marker_size = 0.03 * scale if marker_size is None else float(marker_size)
    ok = estimates.estimate_mask(res, i)
    bearing = trajectories.bearing_rows(enc)
    r_ray = trajectories.ray_lengths(enc, res, i, ok)
    p_est = estimates.estimate_positions(enc, res, i, ok)
    entities = trajectories.log_trajectories(rec, enc, bearing, r_ray, fov_radius, marker_size)
    entities += estimates.log_estimate(rec, enc, res, i, ok, p_est)
    entities += trajectories.log_map(rec, enc, p_est, ok, bearing, r_ray)
    entities += estimates.log_sensor_view(rec, enc, res, i, ok, bearing)
    entities += log_events(rec, enc, res, i)
    m = res.model_probabilities.shape[2]
    if m > 1:
        entities += estimates.log_model_key(rec, enc, m)
    return entities + log_time_series(rec, enc, res, i)
