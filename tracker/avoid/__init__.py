"""Avoidance from an angle-only track: the own-ship's predicted paths (``paths``), the
probabilistic bands of its maneuvers (``bands``, compiled in ``compiled`` where numba is) and
the guidance that chooses, reviews, escalates, recovers and clears (``guidance``)."""

from .bands import band_probabilities, leading_components, path_probabilities, time_grid
from .guidance import (
    AVOIDING,
    HEADING_CHANGES_DEG,
    NOMINAL,
    RETURNING,
    Avoidance,
    AvoidConfig,
    choose,
    maneuver_set,
    recovery_volumes,
)
from .paths import airframe_turn_rate, capture_rate, own_offsets, vertical_offsets, wrap_pi

__all__ = ["AVOIDING", "HEADING_CHANGES_DEG", "NOMINAL", "RETURNING", "AvoidConfig",
           "Avoidance", "airframe_turn_rate", "band_probabilities", "capture_rate", "choose",
           "leading_components", "maneuver_set", "own_offsets", "path_probabilities",
           "recovery_volumes", "time_grid", "vertical_offsets", "wrap_pi"]
