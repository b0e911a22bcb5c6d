"""The air mass: a steady wind and MIL-F-8785C turbulence, through JSBSim's own atmosphere.

Wind
    ``environment.wind_speed_mps`` blowing from ``environment.wind_from_deg`` (meteorological,
    clockwise from north in the origin's NED frame): the air moves *towards* from + 180 deg.
    JSBSim's ``RunIC`` (and every trim iteration) resets its atmosphere's wind to the initial
    condition's, so the wind goes into the initial condition (``ic/vw-mag-fps``,
    ``ic/vw-dir-deg``) before the airspeed and heading are set and the aircraft is trimmed:
    it is trimmed in the air mass, holds its true airspeed and heading through the air, and its
    ground track drifts with the wind (:class:`cosim.truth.aircraft.Aircraft`'s
    ``wind_ned_mps``). The wind is constant in JSBSim's local NED frame wherever the aircraft is,
    so in the origin's frame it turns by distance / earth radius (0.5 mrad, 5 mm/s of a 10 m/s
    wind, 3 km away). Kinematic truth adds the same wind to both aircraft's ground velocity.

Turbulence
    JSBSim's Dryden model of MIL-F-8785C in its Tustin (bilinear) discretisation
    (``atmosphere/turb-type`` = 4; type 3 is the forward-Euler form of MIL-STD-1797A, whose
    error grows with the step over the shortest time constants). Its intensity
    follows MIL-F-8785C: below 1000 ft above ground the sigma is a tenth of the wind at 20 ft
    (``windspeed_at_20ft_AGL-fps``: light 15 kt, moderate 30 kt, severe 45 kt), above 2000 ft
    it is the probability-of-exceedance curve of Fig. 7 (``severity``: 3 = 10^-2 light,
    4 = 10^-3 moderate, 6 = 10^-5 severe, the levels JSBSim's FGWinds documents), and
    in between JSBSim interpolates. At 1500 m (4921 ft) each component's sigma is then
    2.19 (light), 3.18 (moderate) or 7.07 (severe) m/s. Each aircraft has its own generator
    (``atmosphere/randomseed``, which replaces FGWinds' share of the FDM's generator, itself
    seeded with 0 by default), seeded from the run's ``turbulence`` stream: the same run flies
    the same air, different
    runs different air. The numbers come from the wheel's C++ standard library
    (``std::default_random_engine`` and ``std::normal_distribution``): the same on every
    machine with the same JSBSim wheel. Turbulence is switched on after the trim (JSBSim would
    draw it in every trim iteration; the Tustin form divides by the trim's zero step).
    The Dryden filters start at rest: each turbulent flight is flown ``WARMUP_S`` before its
    t = 0 so that the gusts are nearly stationary by then (the UAV's longest time constant is
    L_u / V = 1750 ft / 50 m/s = 10.7 s: after 20 s the variance is 98 % of its stationary
    value), from a start flown back from the scenario's along its air velocity and the wind.
"""

from __future__ import annotations

import math

import numpy as np

from tracker import portable

FT = 0.3048
KT = 1852.0 / 3600.0

# MIL-F-8785C intensity -> (JSBSim severity = probability-of-exceedance curve, wind at 20 ft)
TURBULENCE_LEVELS = {
    "light": (3, 15.0 * KT),
    "moderate": (4, 30.0 * KT),
    "severe": (6, 45.0 * KT),
}
TURB_TYPE_TUSTIN = 4
# The filter's white-acceleration sigma (m/s^2) for a JSBSim-flown target in each turbulence,
# measured on jsbsim-A (100 runs, the MSC-EKF's time-mean ANEES near 6: light 7.6 at 0.3, 5.2
# at 0.5; moderate 7.0 at 0.5, 4.7 at 1.0; docs/realism.md). Calm air is the tracker's own
# default for aircraft (tracker.track.DEFAULT_SIGMA_Q_MPS2). In severe turbulence no white
# acceleration keeps the filter consistent (ANEES 82 at 4, 156 at 8: the gusts are coloured
# and the autopilots saturate); 4 is the least inconsistent measured.
TURBULENT_SIGMA_Q_MPS2 = {"light": 0.4, "moderate": 0.7, "severe": 4.0}
WARMUP_S = 20.0


def wind_ned(environment) -> np.ndarray:
    """The steady wind (3,) in m/s, NED, from ``environment.wind_speed_mps`` and
    ``wind_from_deg`` (it blows towards from + 180 deg)."""
    to = math.radians(environment["wind_from_deg"] + 180.0)
    v = environment["wind_speed_mps"]
    s, c = portable.sincos(to)
    return np.array([v * c, v * s, 0.0])


def turbulent(environment) -> bool:
    return environment["turbulence"] != "none"


def warmup_s(environment) -> float:
    """Seconds flown before t = 0 so that the turbulence is stationary at the start."""
    return WARMUP_S if turbulent(environment) else 0.0


def turbulence_seeds(environment, rng, n=2):
    """One JSBSim seed per aircraft from the run's turbulence stream (None when calm: a calm
    flight does not depend on the run)."""
    if not turbulent(environment):
        return None
    return tuple(int(s) for s in rng.integers(1, 2**31 - 1, size=n))


def set_turbulence(aircraft, environment, seed) -> None:
    """Switch on JSBSim's turbulence for a trimmed ``Aircraft`` (cosim.truth.aircraft), with
    its own generator seeded ``seed``."""
    if not turbulent(environment):
        aircraft.set("atmosphere/turbulence/milspec/severity", 0)
        return
    severity, w20 = TURBULENCE_LEVELS[environment["turbulence"]]
    aircraft.set("atmosphere/randomseed", seed)
    aircraft.set("atmosphere/turb-type", TURB_TYPE_TUSTIN)
    aircraft.set("atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps", w20 / FT)
    aircraft.set("atmosphere/turbulence/milspec/severity", severity)


def dryden_sigmas(environment, altitude_m):
    """MIL-F-8785C sigma_u, sigma_v (= sigma_u) and sigma_w in m/s at ``altitude_m`` above
    ground, for comparison with the gusts JSBSim produces; JSBSim's Fig. 7 table
    interpolated as it does (linear in altitude)."""
    if not turbulent(environment):
        return 0.0, 0.0, 0.0
    severity, w20 = TURBULENCE_LEVELS[environment["turbulence"]]
    h = max(altitude_m / FT, 10.0)
    sig_low_w = 0.1 * w20
    sig_low_u = sig_low_w / (0.177 + 0.000823 * min(h, 1000.0)) ** 0.4
    sig_high = np.interp(h, POE_ALTITUDES_FT, POE_TABLE_FPS[severity]) * FT
    if h <= 1000.0:
        return sig_low_u, sig_low_u, sig_low_w
    if h <= 2000.0:
        s = sig_low_w + (h - 1000.0) / 1000.0 * (
            np.interp(h, POE_ALTITUDES_FT, POE_TABLE_FPS[severity]) * FT - sig_low_w)
        return s, s, s
    return sig_high, sig_high, sig_high


# MIL-F-8785C Fig. 7 as JSBSim's FGWinds tabulates it (ft/s against altitude in ft)
POE_ALTITUDES_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0,
                    55000.0, 65000.0, 75000.0, 80000.0)
POE_TABLE_FPS = {
    3: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    4: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    6: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
}
