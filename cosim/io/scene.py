"""What a recording draws a run of: a simulated ``Encounter`` (with the truth) or a
``RecordScene``, a user's record (the own-ship and its bearings, no truth)."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np


def initial_range(enc):
    """The scene's scale (m): the scenario's initial range (for a record, the initial guess)."""
    return float(enc.scenario.get("geometry", {}).get("range_m", 3000.0))


def has_truth(enc):
    """Whether ``enc`` carries the truth (a simulated ``Encounter``) or only what a tracker is
    given (a ``RecordScene`` of a user's record)."""
    return getattr(enc, "z_true", None) is not None


@dataclass
class RecordScene:
    """A recorded file's own-ship and bearings in the shape ``log_run`` reads, without truth:
    the intruder, the true state and everything that needs them are left out."""

    t: np.ndarray
    uav_position: np.ndarray
    uav_velocity: np.ndarray
    uav_attitude: np.ndarray
    mounting: np.ndarray  # (K, 3) per row
    az: np.ndarray
    el: np.ndarray
    valid: np.ndarray
    scenario: dict  # the tracker and sensor settings; geometry.range_m = the initial guess
    target_position: None = None
    target_velocity: None = None
    target_attitude: None = None
    z_true: None = None
    full_rate: None = None
    columns: None = None

    @classmethod
    def of(cls, record, scenario):
        sc = copy.deepcopy(scenario)
        sc["truth"] = "none (recorded bearings)"
        for side in ("uav", "target"):  # a record's events are its own, not a scenario's
            sc.setdefault(side, {})["maneuvers"] = []
        return cls(record.t, record.position, record.velocity, record.attitude,
                   record.mounting, record.az, record.el, record.valid, sc)
