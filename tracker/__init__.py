"""Angle-only tracking in modified spherical coordinates (thesis: Erlandsson 2007).

Depends on numpy, scipy and filterpy only; runs on a user's recorded bearings:

    from tracker import TrackerConfig, load_record, track_record
    result = track_record(load_record("flight.csv"), TrackerConfig(), 3000.0, 150.0)
"""

from .filters import Imm, MscEkf, StepInput
from .initialisation import P2_THESIS, initial_state, p1_covariance
from .msc import (
    cartesian_to_msc,
    jacobian_cartesian_to_msc,
    jacobian_msc_to_cartesian,
    msc_to_cartesian,
    wrap_angle,
)
from .records import BearingRecord, RecordError, load_record, record_from_columns, save_record
from .track import TrackerConfig, TrackResult, track_batch, track_record

__all__ = [
    "BearingRecord", "Imm", "MscEkf", "P2_THESIS", "RecordError", "StepInput", "TrackResult",
    "TrackerConfig", "cartesian_to_msc", "initial_state", "jacobian_cartesian_to_msc",
    "jacobian_msc_to_cartesian", "load_record", "msc_to_cartesian", "p1_covariance",
    "record_from_columns", "save_record", "track_batch", "track_record", "wrap_angle",
]
