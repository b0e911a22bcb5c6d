"""What a stock JSBSim aircraft can fly in steady flight, measured by JSBSim's own trim: at
each altitude of a grid, the range of true airspeeds it trims level at (throttle within its
travel, straight, gear up where :data:`cosim.truth.aircraft.AIRCRAFT_TYPES` retracts it), and
at each airspeed the steepest steady climb and descent it trims (the flight-path angle found
by bisection: full throttle bounds the climb, idle the descent). The tables of
``AIRCRAFT_TYPES[...].envelope`` were made with this (``scripts/airframe_envelopes.py``);
``cosim.truth.histories`` clips the encounter model's histories to them.
"""

from __future__ import annotations

import math

import jsbsim
import numpy as np

from .aircraft import AIRCRAFT_TYPES, FT
from .aircraft_folder import jsbsim_log_captured

KT = 1852.0 / 3600.0
BISECTIONS = 8  # of the flight-path angle in [0, 0.35] rad: 0.0014 rad


class Trimmer:
    """A stock model trimmed at steady, straight conditions, each trim in a freshly loaded FDM
    (a trim started from the last one's engine and propeller state can end elsewhere)."""

    def __init__(self, model):
        self.model = model
        self.retract = AIRCRAFT_TYPES[model].retract_gear

    def trims(self, altitude_m, airspeed_mps, gamma_rad=0.0):
        """The throttle of a steady straight flight at the condition, or None where JSBSim's
        full trim finds none (or trims at another speed)."""
        with jsbsim_log_captured():
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            if not fdm.load_model(self.model):
                raise RuntimeError(f"JSBSim could not load {self.model}")
            fdm["ic/h-sl-ft"] = altitude_m / FT
            fdm["ic/vt-fps"] = airspeed_mps / FT
            fdm["ic/gamma-rad"] = gamma_rad
            fdm["ic/psi-true-rad"] = 0.0
            for name in ("ic/phi-rad", "ic/beta-rad", "ic/p-rad_sec", "ic/q-rad_sec",
                         "ic/r-rad_sec"):
                fdm[name] = 0.0
            if self.retract:
                fdm["gear/gear-cmd-norm"] = 0.0
                fdm["gear/gear-pos-norm"] = 0.0
            if not fdm.run_ic():
                return None
            fdm["propulsion/set-running"] = -1
            try:
                fdm.do_trim(1)
            except jsbsim.TrimFailureError:
                return None
        if abs(fdm["velocities/vtrue-fps"] * FT - airspeed_mps) > 0.1:
            return None
        return float(fdm["fcs/throttle-cmd-norm"])

    def steepest(self, altitude_m, airspeed_mps, sign):
        """The steepest flight-path angle (rad, sign +1 climbing, -1 descending) of a steady
        straight flight at the condition; None where it does not trim level."""
        if self.trims(altitude_m, airspeed_mps) is None:
            return None
        lo, hi = 0.0, 0.35
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self.trims(altitude_m, airspeed_mps, sign * mid) is not None:
                lo = mid
            else:
                hi = mid
        return sign * lo


def measure(model, altitudes_m, speeds_kt):
    """(climb, descent) vertical rates (m/s) of the steepest steady flights, arrays
    (altitudes, speeds), NaN where the aircraft does not trim level."""
    t = Trimmer(model)
    climb = np.full((len(altitudes_m), len(speeds_kt)), np.nan)
    descent = np.full_like(climb, np.nan)
    for i, h in enumerate(altitudes_m):
        for j, kt in enumerate(speeds_kt):
            v = kt * KT
            up = t.steepest(h, v, 1.0)
            if up is None:
                continue
            climb[i, j] = v * math.sin(up)
            descent[i, j] = v * math.sin(t.steepest(h, v, -1.0))
    return climb, descent
