"""Scenarios: TOML files over the thesis's chapter-6 defaults, ``--set`` overrides, validation.

A scenario is resolved in three layers, each replacing what it names (lists whole):

    DEFAULTS  <-  the built-in or user TOML file  <-  --set KEY=VALUE ...

where a file may start from another scenario with ``base = "NAME"`` (a built-in or a file;
see ``read_layers``), and then validated against ``SCHEMA``: an unknown key, a wrong type or a
value out of range raises ``ScenarioError`` with one line naming the key and what is allowed.
Integers are accepted where a float is expected. Built-in scenarios live in
``cosim/scenario/builtin/*.toml``.
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from tracker.avoid import AvoidConfig
from tracker.daa import VOLUMES, DaaConfig
from tracker.prior import NEAREST_FIRST_DETECTION_M, check_range_cells, detection_range_prior
from tracker.track import TrackerConfig

BUILTIN_DIR = Path(__file__).parent / "builtin"
# JSBSim models our autopilot has gains for (cosim.aircraft.AIRCRAFT_TYPES; kept literal here
# so that reading a scenario does not import JSBSim)
AIRCRAFT_MODELS = ("c172x", "t6texan2")
# MIL-F-8785C turbulence intensities (cosim.truth.environment maps them to JSBSim's settings)
TURBULENCE = ("none", "light", "moderate", "severe")


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the key and what is allowed."""


def did_you_mean(word, choices, prefix=""):
    """"; did you mean X?" for the choice closest to ``word`` (a case-insensitive match first,
    then difflib's closest), or "" when none is close."""
    import difflib

    choices = [str(c) for c in choices]
    same = [c for c in choices if c.lower() == str(word).lower()]
    close = same or difflib.get_close_matches(str(word), choices, n=1, cutoff=0.6)
    return f"; did you mean {prefix}{close[0]}?" if close else ""


def _tracker_defaults():
    """The ``tracker.*`` defaults, in scenario units, from ``tracker.TrackerConfig``'s: one
    source for the API and the scenarios. No default reads a key of the simulated world
    (truth, target, environment): a real tracker does not know them."""
    cfg = TrackerConfig()
    return {
        "filter": cfg.filter,
        "initial_guess": "bearings",
        # The bearings-only prior: "auto" is [50 m, sensor.detection_range_m] (or
        # [50, 5000] m without a detection range): every range a first bearing can come at
        "prior_range_m": "auto",
        "prior_speed_mps": list(cfg.prior_speed_mps),
        "prior_climb_mps": cfg.prior_climb_sigma_mps,
        # "stated": the intruder's speed and climb as prior_speed_mps and prior_climb_mps say;
        # "uncor": from the encounter model in prior_model_file (cosim.traffic.motion_prior:
        # its airspeeds' 0.5-99.5 % interval and its vertical rates' RMS), those two ignored
        "prior": "stated",
        "prior_model_file": "auto",
        "mixture_ranges": cfg.mixture_ranges,
        "mixture_headings": cfg.mixture_headings,
        "mixture_speeds": cfg.mixture_speeds,
        "mixture_prune_weight": cfg.mixture_prune_weight,
        # every component of a mixture track with the same angular process noise (the
        # mixture's range); false: each with the white acceleration sigma_q_mps2 itself
        "mixture_shared_noise": cfg.mixture_shared_noise,
        # a track that diverged restarts from the bearings of the last this many seconds
        "restart_buffer_s": cfg.restart_buffer_s,
        "p_init": cfg.p_init,
        "likelihood": cfg.likelihood,
        "imm_models": [round(math.degrees(w), 12) for w in cfg.imm_models],
        "imm_sojourn_s": float(cfg.imm_sojourn_s),
        "imm_cv_sojourn_s": float(cfg.imm_cv_sojourn_s),
        "imm_turn_noise_mps2": ("auto" if cfg.imm_turn_sigma_q is None
                                else cfg.imm_turn_sigma_q),
        "omega_max_dps": round(math.degrees(cfg.omega_max_rad_s), 12),
        # The run's initial errors: their sigmas (random_initial_errors) or their values; the
        # same as P1's sigmas, so that the prior states the errors' own distribution.
        "range_error_m": cfg.sigma_range_m,
        "speed_error_mps": cfg.sigma_speed_mps,
        "random_initial_errors": True,
        "sigma_q_mps2": cfg.sigma_q,
        # the bearing noise the filter assumes, per angle; 0 = the camera's sigma_az/el_mrad
        "sigma_bearing_mrad": 0.0,
        # the bearings' calibration error the track's covariance carries (a boresight
        # misalignment: constant, per angle, 1 sigma)
        "bearing_bias_mrad": 0.0,
        "joseph": cfg.joseph,
        "range_rule": cfg.range_rule,
        "p1_geometry": "guess",
        "p1_speed_term": "closing",
        "p1_sigma_range_m": cfg.sigma_range_m,
        "p1_sigma_speed_mps": cfg.sigma_speed_mps,
        "p1_sigma_direction_deg": round(math.degrees(cfg.sigma_direction_rad), 12),
        "health": cfg.health,
        "health_nis_window": cfg.health_nis_window,
        "health_nis_probability": cfg.health_nis_probability,
        "health_range_clips": cfg.health_range_clips,
    }


# The thesis's chapter-6 set-up in scenario units; the tracker's are the product's own.
DEFAULTS = {
    "name": "custom",
    "description": "",
    "duration_s": 25.0,
    "truth": "kinematic",
    "geometry": {
        # "start": the thesis's start geometry below; "cpa": defined at the closest approach
        # (t_cpa_s, hmd_m, vmd_m, relative_heading_deg; the start keys are then derived);
        # "uncor": the intruder from the encounter model ([traffic]), the UAV's speed,
        # heading and altitude below
        "kind": "start",
        "range_m": 3000.0,
        "az0_deg": 0.0,
        "el0_deg": 0.0,
        "alpha_deg": 2.0,
        "beta_deg": -2.0,
        "uav_speed_mps": 50.0,
        "target_speed_mps": 100.0,
        "uav_heading_deg": 0.0,
        "altitude_m": 1500.0,
        # Geodetic origin of the NED frame (JSBSim truth): Linkoping, the thesis's home
        "origin_lat_deg": 58.41,
        "origin_lon_deg": 15.62,
        "t_cpa_s": 20.0,  # kind = "cpa": time of the horizontal closest approach
        "hmd_m": 0.0,  # signed horizontal miss distance: positive = intruder on the UAV's right
        "vmd_m": 0.0,  # vertical miss distance: positive = intruder above
        "relative_heading_deg": 180.0,  # intruder heading minus UAV heading; 180 = head-on
    },
    # The air mass (JSBSim's atmosphere; kinematic truth: the steady wind only)
    "environment": {
        "wind_speed_mps": 0.0,
        "wind_from_deg": 0.0,  # meteorological: the direction it blows from
        "turbulence": "none",  # MIL-F-8785C Dryden intensity: none | light | moderate | severe
    },
    "uav": {
        "maneuvers": [
            {"kind": "s-turn", "start_s": 5.0, "duration_s": 4.0, "direction": "right",
             "rate_dps": 4.0}
        ],
        "process_noise_mps2": 1e-4,  # kinematic truth
        "aircraft": "c172x",  # JSBSim truth
        "nav_roll_bias_mrad": 0.0,  # navigation errors the tracker's attitude carries
        "nav_pitch_bias_mrad": 0.0,
        "nav_yaw_bias_mrad": 0.0,
        "nav_attitude_noise_mrad": 0.0,
        "nav_position_sigma_m": 0.0,  # white, per axis and sample
        "nav_velocity_sigma_mps": 0.0,  # white, per axis and sample
        "nav_position_bias_sigma_m": 0.0,  # a per-run constant, per axis
    },
    "target": {"maneuvers": [], "process_noise_mps2": 1e-4, "aircraft": "t6texan2"},
    "sensor": {
        "rate_hz": 10.0,
        "sigma_az_mrad": 0.1,
        "sigma_el_mrad": 0.1,
        "fov_az_deg": 110.0,
        "fov_el_deg": 15.0,
        "mount_roll_deg": 0.0,  # camera-to-body rotation; zero: along the body x-axis
        "mount_pitch_deg": 0.0,
        "mount_yaw_deg": 0.0,
        # "cut": no bearing beyond detection_range_m (0 = unlimited); "logistic": the chance of
        # a detection per frame falls with range, 50 % at detection_range_m, over a scale of
        # detection_width_m (docs/realism.md)
        "detection_model": "cut",
        "detection_range_m": 0.0,
        "detection_width_m": 250.0,  # the logistic's scale (10 % to 90 %: 4.39 of it)
        "detection_probability": 1.0,  # per frame within range and view (times the logistic's)
        "timestamp_bias_s": 0.0,  # the bearing is taken at t + bias + jitter, stamped t
        "timestamp_jitter_s": 0.0,  # standard deviation, drawn per frame
        "misalignment_sigma_mrad": 0.0,  # per-run camera misalignment, per axis, unknown
        # More than one camera: a table each, with any of CAMERA_KEYS (the rest are this
        # table's); [] is the one camera this table describes
        "cameras": [],
    },
    "tracker": _tracker_defaults(),
    # The intruders of geometry.kind = "uncor": MIT LL's uncorrelated encounter model, paired
    # as its encounter generation tool pairs tracks (cosim/traffic, docs/traffic.md); in the
    # tool's units (ft, NM, kt) and with its defaults (Example_Inputs/UncorVsUncor.ini).
    "traffic": {
        # the parameter file; "auto": $AEM_DIR_BAYES/model/uncor_1200code_v2p1.txt where the
        # variable is set, otherwise the same file as this package ships it
        "model_file": "auto",
        "prior": 0.0,  # Dirichlet pseudo-count added to every count (the tools add 0)
        "ownship": "plan",  # "plan": our UAV on its plan; "model": sampled within envelope
        "t_cpa_s": 150.0,  # the closest approach, s after the encounter's start
        "duration_s": 180.0,  # the encounter's length (its tracks, 1 s apart)
        "geographic_domain": 1,  # G fixed as the tool fixes it (1: CONUS); 0: drawn
        "airspace_class": 4,  # A fixed (4: other than B, C, D); 0: drawn
        "altitude_layers_ft": [500.0, 1200.0, 3000.0, 5000.0, 18000.0],  # L's edges, AGL
        "hmd_edges_ft": [-18240.0, -1500.0, -500.0, 0.0, 500.0, 1500.0, 18240.0],
        "hmd_proportions": [1 / 1.5, 1 / 1.25, 1.0, 1.0, 1 / 1.25, 1 / 1.5],
        "vmd_edges_ft": [-1500.0, -500.0, -100.0, 0.0, 100.0, 500.0, 1500.0],
        "vmd_proportions": [1 / 2, 1 / 1.5, 1.0, 1.0, 1 / 1.5, 1 / 2],
        "min_initial_vertical_ft": 800.0,  # a start closer than both is refused
        "min_initial_horizontal_nm": 1.5,
        # a pair whose closest approach flown is farther from the drawn miss is refused
        "cpa_tolerance_hmd_ft": 500.0,
        "cpa_tolerance_vmd_ft": 20.0,
        # the envelope a sampled own-ship stays within (the c172x our UAV flies: 1.3 stall
        # speeds to its cruise, the model's floor to its ceiling), the intruders' filters
        "ownship_speed_kt": [60.0, 120.0],
        "ownship_altitude_ft": [500.0, 13000.0],
        "intruder_speed_kt": [30.0, 300.0],
        "intruder_altitude_ft": [0.0, 60000.0],
    },
    "sample": {},  # per-run distributions of keys: see cosim/sampling.py
    # Each run's importance weight (run_facts.weight): the product of its draws' nominal /
    # proposal densities (the [sample] entries with a nominal), times the encounter's relative
    # speed when relative_speed is on (encounters happen at a rate proportional to it).
    "weight": {"relative_speed": False},
    # Detect and avoid (tracker/daa.py): predicted CPA, NMAC and well-clear probabilities,
    # alerts. A camera-only intruder is non-cooperative: DO-365's non-cooperative volume.
    "daa": {"enabled": True, **{k: getattr(DaaConfig(), k) for k in (
        "well_clear", "lookahead_s", "alert_probability", "alert_confirm_steps", "samples")},
            # Avoidance on the track (tracker/avoid.py): "turn" acts on an alert, "off" only
            # reports; the daa-* built-ins turn. Defaults: tracker.AvoidConfig's.
            "avoid": "off",
            "avoid_turn_rate_dps": AvoidConfig().turn_rate_dps,
            # The escalation's turn rate: "airframe" is g tan(bank limit) / V of uav.aircraft
            "avoid_max_turn_rate_dps": "airframe",
            "escalate_probability": AvoidConfig().escalate_probability,
            "avoid_vertical_speed_mps": AvoidConfig().vertical_speed_mps,
            "avoid_altitude_change_m": AvoidConfig().altitude_change_m,
            "recovery_factor": AvoidConfig().recovery_factor,
            "clear_probability": AvoidConfig().clear_probability,
            "clear_confirm_s": AvoidConfig().clear_confirm_s,
            "lost_track": AvoidConfig().lost_track},
}


@dataclass(frozen=True)
class Num:
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def allowed(self):
        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        kind = "an integer" if self.integer else "a number"
        return f"{kind} in {lo}{_fmt(self.lo)}, {_fmt(self.hi)}{hi}"

    def check(self, key, v):
        if isinstance(v, bool) or not isinstance(v, int | float) or (
                self.integer and not isinstance(v, int)):
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        v = v if self.integer else float(v)
        if not math.isfinite(v) or v < self.lo or v > self.hi or (self.lo_open and v == self.lo) \
                or (self.hi_open and v == self.hi):
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        return v


@dataclass(frozen=True)
class Choice:
    options: tuple

    def allowed(self):
        return " | ".join(repr(o) for o in self.options)

    def check(self, key, v):
        if v not in self.options:
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        return v


@dataclass(frozen=True)
class Bool:
    def allowed(self):
        return "true | false"

    def check(self, key, v):
        if not isinstance(v, bool):
            raise ScenarioError(f"{key}: got {v!r}; allowed: true | false")
        return v


@dataclass(frozen=True)
class Text:
    def allowed(self):
        return "a string"

    def check(self, key, v):
        if not isinstance(v, str):
            raise ScenarioError(f"{key}: got {v!r}; allowed: a string")
        return v


@dataclass(frozen=True)
class NumOr:
    """A number under ``num``'s rule, or the word ``word``."""

    num: Num
    word: str

    def allowed(self):
        return f"{self.num.allowed()} or {self.word!r}"

    def check(self, key, v):
        if v == self.word:
            return v
        try:
            return self.num.check(key, v)
        except ScenarioError:
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}") from None


@dataclass(frozen=True)
class NumOrList:
    """A number, or a list of numbers, under ``num``'s rule."""

    num: Num

    def allowed(self):
        return f"{self.num.allowed()}, or a list of them"

    def check(self, key, v):
        if isinstance(v, list):
            if not v:
                raise ScenarioError(f"{key}: got []; allowed: {self.allowed()}")
            return [self.num.check(f"{key}[{i}]", x) for i, x in enumerate(v)]
        return self.num.check(key, v)


@dataclass(frozen=True)
class ImmModels:
    """The IMM's model set: turn rates in deg/s (0 = CV, positive right), or "thesis"."""

    def allowed(self):
        return ('a list of turn rates in deg/s within [-180, 180] (0 = CV), or "thesis" (CV and '
                "CT at +-omega_max_dps with the thesis's transition matrix)")

    def check(self, key, v):
        if v == "thesis":
            return v
        if not isinstance(v, list) or not v:
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        return [Num(-180.0, 180.0).check(f"{key}[{i}]", x) for i, x in enumerate(v)]


@dataclass(frozen=True)
class Interval:
    """[lo, hi] with lo < hi, both under ``num``'s rule (or the word ``word``)."""

    num: Num
    word: str | None = None

    def allowed(self):
        text = f"[lo, hi] with lo < hi, each {self.num.allowed()}"
        return text if self.word is None else f"{text}, or {self.word!r}"

    def check(self, key, v):
        if self.word is not None and v == self.word:
            return v
        if not isinstance(v, list) or len(v) != 2:
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        lo, hi = (self.num.check(f"{key}[{i}]", x) for i, x in enumerate(v))
        if not lo < hi:
            raise ScenarioError(f"{key}: got {v!r}; allowed: {self.allowed()}")
        return [lo, hi]


def _fmt(x):
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


TIME = Num(0.0)
DURATION = Num(0.0, lo_open=True)
RATE = Num(-180.0, 180.0)  # deg/s; negative turns the other way ("sign as drawn")
SIDE = Choice(("left", "right"))

SEGMENTS = {
    "cv": {"start_s": TIME, "duration_s": DURATION},
    "ct": {"start_s": TIME, "duration_s": DURATION, "direction": SIDE, "rate_dps": RATE},
    "s-turn": {"start_s": TIME, "duration_s": DURATION, "direction": SIDE, "rate_dps": RATE},
    "ss-turn": {"start_s": TIME, "duration_s": DURATION, "direction": SIDE, "rate_dps": RATE},
    # Rates (signed: positive right) held from times_s[i] to times_s[i+1].
    "rate-table": {"times_s": "times", "rates_dps": "rates"},
}

SCHEMA = {
    "name": Text(),
    "description": Text(),
    "duration_s": Num(0.0, 3600.0, lo_open=True),
    "truth": Choice(("kinematic", "jsbsim")),
    "geometry": {
        "kind": Choice(("start", "cpa", "uncor")),
        "range_m": Num(0.0, 1e6, lo_open=True),
        "az0_deg": Num(-180.0, 180.0),
        "el0_deg": Num(-90.0, 90.0, lo_open=True, hi_open=True),
        "alpha_deg": Num(-180.0, 180.0),
        "beta_deg": Num(-90.0, 90.0),
        "uav_speed_mps": Num(0.0, 1000.0, lo_open=True),
        "target_speed_mps": Num(0.0, 1000.0),
        "uav_heading_deg": Num(-360.0, 360.0),
        "altitude_m": Num(0.0, 20000.0),
        "origin_lat_deg": Num(-89.0, 89.0),
        "origin_lon_deg": Num(-180.0, 180.0),
        "t_cpa_s": Num(0.0, 3600.0, lo_open=True),
        "hmd_m": Num(-1e5, 1e5),
        "vmd_m": Num(-1e4, 1e4),
        "relative_heading_deg": Num(-360.0, 360.0),
    },
    "environment": {
        "wind_speed_mps": Num(0.0, 50.0),
        "wind_from_deg": Num(0.0, 360.0, hi_open=True),
        "turbulence": Choice(TURBULENCE),
    },
    "uav": {"maneuvers": "segments", "process_noise_mps2": Num(0.0, 100.0),
            "aircraft": Choice(AIRCRAFT_MODELS),
            "nav_roll_bias_mrad": Num(-1000.0, 1000.0),
            "nav_pitch_bias_mrad": Num(-1000.0, 1000.0),
            "nav_yaw_bias_mrad": Num(-1000.0, 1000.0),
            "nav_attitude_noise_mrad": Num(0.0, 1000.0),
            "nav_position_sigma_m": Num(0.0, 1000.0),
            "nav_velocity_sigma_mps": Num(0.0, 100.0),
            "nav_position_bias_sigma_m": Num(0.0, 1000.0)},
    "target": {"maneuvers": "segments", "process_noise_mps2": Num(0.0, 100.0),
               "aircraft": Choice(AIRCRAFT_MODELS)},
    "sensor": {
        "rate_hz": Num(0.0, 1000.0, lo_open=True),
        # 0 simulates exact bearings (the bound's nominal encounter); tracking needs > 0
        "sigma_az_mrad": Num(0.0, 1000.0),
        "sigma_el_mrad": Num(0.0, 1000.0),
        "fov_az_deg": Num(0.0, 180.0, lo_open=True),
        "fov_el_deg": Num(0.0, 90.0, lo_open=True),
        "mount_roll_deg": Num(-180.0, 180.0),
        "mount_pitch_deg": Num(-90.0, 90.0),
        "mount_yaw_deg": Num(-180.0, 180.0),
        "detection_model": Choice(("cut", "logistic")),
        "detection_range_m": Num(0.0, 1e6),
        "detection_width_m": Num(0.0, 1e5, lo_open=True),
        "detection_probability": Num(0.0, 1.0, lo_open=True),
        "timestamp_bias_s": Num(-1.0, 1.0),
        "timestamp_jitter_s": Num(0.0, 1.0),
        "misalignment_sigma_mrad": Num(0.0, 1000.0),
        "cameras": "cameras",
    },
    "tracker": {
        "filter": Choice(("msc-ekf", "imm")),
        "initial_guess": Choice(("bearings", "truth", "head-on", "thesis")),
        "prior_range_m": Interval(Num(0.0, 1e6, lo_open=True), "auto"),
        "prior_speed_mps": Interval(Num(0.0, 1000.0)),
        "prior_climb_mps": Num(0.0, 100.0, lo_open=True),
        "prior": Choice(("stated", "uncor")),
        "prior_model_file": Text(),
        "mixture_ranges": Num(1, 256, integer=True),
        "mixture_headings": Num(1, 256, integer=True),
        "mixture_speeds": Num(1, 64, integer=True),
        "mixture_prune_weight": Num(0.0, 0.5),
        "mixture_shared_noise": Bool(),
        "restart_buffer_s": Num(0.0, 600.0),
        "p_init": Choice(("P1", "P2")),
        "likelihood": Choice(("gaussian", "innovation")),
        "imm_models": ImmModels(),
        "imm_sojourn_s": NumOrList(Num(0.0, 1e6, lo_open=True)),
        "imm_cv_sojourn_s": Num(0.0, 1e6, lo_open=True),
        "imm_turn_noise_mps2": NumOr(Num(0.0, 100.0, lo_open=True), "auto"),
        "omega_max_dps": Num(0.0, 180.0),
        "range_error_m": Num(-1e6, 1e6),
        "speed_error_mps": Num(-1000.0, 1000.0),
        "random_initial_errors": Bool(),
        "sigma_q_mps2": Num(0.0, 100.0, lo_open=True),
        "sigma_bearing_mrad": Num(0.0, 1000.0),
        "bearing_bias_mrad": Num(0.0, 1000.0),
        "joseph": Bool(),
        "range_rule": Choice(("clip", "reflect")),
        "p1_geometry": Choice(("truth", "guess")),
        "p1_speed_term": Choice(("closing", "target")),
        "p1_sigma_range_m": Num(0.0, 1e6, lo_open=True),
        "p1_sigma_speed_mps": Num(0.0, 1000.0, lo_open=True),
        "p1_sigma_direction_deg": Num(0.0, 180.0, lo_open=True),
        "health": Bool(),
        "health_nis_window": Num(1, 10000, integer=True),
        "health_nis_probability": Num(0.0, 0.5, lo_open=True),
        "health_range_clips": Num(1, 10000, integer=True),
    },
    "traffic": {
        "model_file": Text(),
        "prior": Num(0.0, 1e9),
        "ownship": Choice(("plan", "model")),
        "t_cpa_s": Num(1.0, 3600.0),
        "duration_s": Num(1.0, 3600.0),
        "geographic_domain": Num(0, 64, integer=True),
        "airspace_class": Num(0, 64, integer=True),
        "altitude_layers_ft": "edges",
        "hmd_edges_ft": "edges",
        "hmd_proportions": "proportions",
        "vmd_edges_ft": "edges",
        "vmd_proportions": "proportions",
        "min_initial_vertical_ft": Num(0.0, 1e5),
        "min_initial_horizontal_nm": Num(0.0, 1e3),
        "cpa_tolerance_hmd_ft": Num(0.0, 1e9, lo_open=True),
        "cpa_tolerance_vmd_ft": Num(0.0, 1e9, lo_open=True),
        "ownship_speed_kt": Interval(Num(0.0, 2000.0, lo_open=True)),
        "ownship_altitude_ft": Interval(Num(-2000.0, 1e5)),
        "intruder_speed_kt": Interval(Num(0.0, 2000.0, lo_open=True)),
        "intruder_altitude_ft": Interval(Num(-2000.0, 1e5)),
    },
    "sample": "samples",
    "weight": {"relative_speed": Bool()},
    "daa": {
        "enabled": Bool(),
        "well_clear": Choice(tuple(VOLUMES)),
        "lookahead_s": Num(0.0, 600.0, lo_open=True),
        "alert_probability": Num(0.0, 1.0),
        "alert_confirm_steps": Num(1, 1000, integer=True),
        "samples": Num(2, 65536, integer=True),
        "avoid": Choice(("off", "turn")),
        "avoid_turn_rate_dps": Num(0.0, 30.0, lo_open=True),
        "avoid_max_turn_rate_dps": NumOr(Num(0.0, 30.0, lo_open=True), "airframe"),
        "escalate_probability": Num(0.0, 1.0),
        "avoid_vertical_speed_mps": Num(0.0, 30.0),
        "avoid_altitude_change_m": Num(0.0, 3000.0),
        "recovery_factor": Num(0.0, 1.0, lo_open=True, hi_open=True),
        "clear_probability": Num(0.0, 1.0),
        "clear_confirm_s": Num(0.0, 600.0),
        "lost_track": Choice(("propagate", "hold")),
    },
}


def imm_model_rates_dps(scenario):
    """The turn rates (deg/s, 0 = CV) of the models the scenario's tracker runs: the IMM's set
    (the thesis's CV, +-omega_max for "thesis"), or the MSC-EKF's one CV model."""
    trk = scenario["tracker"]
    if trk["filter"] != "imm":
        return [0.0]
    if trk["imm_models"] == "thesis":
        return [0.0, trk["omega_max_dps"], -trk["omega_max_dps"]]
    return list(trk["imm_models"])


def deep_merge(base, over, prefix=""):
    """base with over's values; dicts merge key by key, everything else (lists) is replaced,
    and so is a ``[sample]`` entry: a redefined distribution replaces the base's whole."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and prefix != "sample.":
            out[k] = deep_merge(out[k], v, f"{prefix}{k}.")
        else:
            out[k] = copy.deepcopy(v)
    return out


def _check_segments(key, segs):
    if not isinstance(segs, list):
        raise ScenarioError(f"{key}: got {segs!r}; allowed: a list of maneuver tables")
    out = []
    for i, seg in enumerate(segs):
        k = f"{key}[{i}]"
        if not isinstance(seg, dict):
            raise ScenarioError(f"{k}: got {seg!r}; allowed: a table with a 'kind'")
        kind = seg.get("kind")
        if kind not in SEGMENTS:
            raise ScenarioError(f"{k}.kind: got {kind!r}; allowed: "
                                + " | ".join(repr(s) for s in SEGMENTS))
        fields = SEGMENTS[kind]
        for f in seg:
            if f != "kind" and f not in fields:
                raise ScenarioError(f"{k}.{f}: unknown key for kind {kind!r}"
                                    + did_you_mean(f, fields, f"{k}.") + "; allowed: "
                                    + ", ".join(fields))
        clean = {"kind": kind}
        for f, rule in fields.items():
            if f not in seg:
                what = rule.allowed() if hasattr(rule, "allowed") else "a list of numbers"
                raise ScenarioError(f"{k}.{f}: missing; allowed: {what} (a {kind!r} maneuver "
                                    "needs " + ", ".join(fields) + ")")
            if rule == "times":
                clean[f] = _check_list(f"{k}.{f}", seg[f], TIME, increasing=True, min_len=2)
            elif rule == "rates":
                clean[f] = _check_list(f"{k}.{f}", seg[f], Num(-180.0, 180.0))
            else:
                clean[f] = rule.check(f"{k}.{f}", seg[f])
        if kind == "rate-table" and len(clean["rates_dps"]) != len(clean["times_s"]) - 1:
            raise ScenarioError(f"{k}.rates_dps: got {len(clean['rates_dps'])} rates for "
                                f"{len(clean['times_s'])} times; allowed: one rate per interval "
                                f"({len(clean['times_s']) - 1})")
        out.append(clean)
    spans = sorted((_span(s), i) for i, s in enumerate(out))
    for (a, i), (b, j) in zip(spans, spans[1:], strict=False):
        if b[0] < a[1] - 1e-9:
            raise ScenarioError(f"{key}[{j}]: starts at {b[0]:g} s, inside {key}[{i}] "
                                f"({a[0]:g}-{a[1]:g} s); allowed: maneuvers that do not overlap")
    return out


def _span(seg):
    if seg["kind"] == "rate-table":
        return seg["times_s"][0], seg["times_s"][-1]
    return seg["start_s"], seg["start_s"] + seg["duration_s"]


def _check_list(key, values, rule, increasing=False, min_len=1):
    if not isinstance(values, list) or len(values) < min_len:
        raise ScenarioError(f"{key}: got {values!r}; allowed: a list of at least {min_len} "
                            "numbers")
    out = [rule.check(f"{key}[{i}]", v) for i, v in enumerate(values)]
    if increasing and any(b <= a for a, b in zip(out, out[1:], strict=False)):
        raise ScenarioError(f"{key}: got {values!r}; allowed: strictly increasing times")
    return out


# The keys a camera of sensor.cameras may set (mounting, field of view, noise); detection, time
# stamps and misalignment are the sensor table's, drawn for each camera on its own.
CAMERA_KEYS = ("mount_roll_deg", "mount_pitch_deg", "mount_yaw_deg", "fov_az_deg", "fov_el_deg",
               "sigma_az_mrad", "sigma_el_mrad")


def _check_cameras(key, values, sensor_rules):
    if not isinstance(values, list) or not all(isinstance(c, dict) for c in values):
        raise ScenarioError(f"{key}: got {values!r}; allowed: a list of tables, each with any "
                            "of " + ", ".join(CAMERA_KEYS) + " ([]: one camera, this table's)")
    rules = {k: sensor_rules[k] for k in CAMERA_KEYS}
    out = []
    for i, cam in enumerate(values):
        for k in cam:
            if k not in rules:
                raise ScenarioError(f"{key}[{i}].{k}: unknown key; allowed here: "
                                    + ", ".join(CAMERA_KEYS))
        out.append({k: rules[k].check(f"{key}[{i}].{k}", v) for k, v in cam.items()})
    return out


def validate(raw, schema=SCHEMA, prefix=""):
    """Check every key of ``raw`` against the schema; returns a cleaned copy (floats as float)."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{prefix.rstrip('.') or 'scenario'}: allowed: a table")
    out = {}
    for k, v in raw.items():
        key = prefix + k
        if k not in schema:
            raise ScenarioError(f"{key}: unknown key" + did_you_mean(k, schema, prefix)
                                + "; allowed here: " + ", ".join(schema))
        rule = schema[k]
        if isinstance(rule, dict):
            out[k] = validate(v, rule, key + ".")
        elif rule == "segments":
            out[k] = _check_segments(key, v)
        elif rule == "samples":
            out[k] = copy.deepcopy(v)  # checked against the whole scenario in resolve()
        elif rule == "edges":
            out[k] = _check_list(key, v, Num(-1e6, 1e6), min_len=2)
            if any(b <= a for a, b in zip(out[k], out[k][1:], strict=False)):
                raise ScenarioError(f"{key}: got {v!r}; allowed: strictly increasing bin edges")
        elif rule == "proportions":
            out[k] = _check_list(key, v, Num(0.0, 1e6))
        elif rule == "cameras":
            out[k] = _check_cameras(key, v, schema)
        else:
            out[k] = rule.check(key, v)
    for k, rule in schema.items():
        if k not in out:
            what = rule.allowed() if hasattr(rule, "allowed") else "a table"
            raise ScenarioError(f"{prefix}{k}: missing; allowed: {what}")
    return out


def parse_override(text):
    """'a.b.c=VALUE' -> (['a', 'b', 'c'], value). VALUE is TOML; a bare word (the shell ate
    its quotes) is taken as a string."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: allowed: KEY=VALUE, e.g. tracker.filter=\"imm\"")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ScenarioError(f"--set {text}: the key is empty; allowed: KEY=VALUE")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        if value.strip() and all(c.isalnum() or c in "-_" for c in value.strip()):
            parsed = value.strip()
        else:
            raise ScenarioError(f"--set {key}: {value!r} is not a TOML value (strings in "
                                "quotes, lists in [ ], tables in { })") from None
    return key.split("."), parsed


def apply_override(scenario, path, value):
    node = scenario
    for i, part in enumerate(path[:-1]):
        if not isinstance(node.get(part), dict):
            tables = [k for k, v in node.items() if isinstance(v, dict)]
            raise ScenarioError(f"{'.'.join(path[:i + 1])}: unknown table"
                                + did_you_mean(part, tables, ".".join([*path[:i], ""]))
                                + "; --set can only reach keys the scenario has")
        node = node[part]
    if path[-1] not in node:
        raise ScenarioError(f"{'.'.join(path)}: unknown key"
                            + did_you_mean(path[-1], node, ".".join([*path[:-1], ""]))
                            + "; allowed here: " + ", ".join(node))
    node[path[-1]] = value


def builtin_names():
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def read_source(name_or_file):
    """The raw table of a built-in scenario name or a TOML file."""
    return _read(name_or_file)[1]


UTF8_BOM = b"\xef\xbb\xbf"


def load_toml(path):
    """A TOML file's table. A leading UTF-8 byte-order mark (some Windows editors write one;
    TOML does not allow it) is skipped, so such a file reads as the text it shows."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data.startswith(UTF8_BOM):
        data = data[len(UTF8_BOM):]
    return tomllib.loads(data.decode("utf-8"))


def not_a_regular_file(path):
    """What ``path`` is when it exists and is not a regular file ("a FIFO", "a character
    device", ...), else None: reading a FIFO or a device would wait or never end, so such
    paths are refused before they are opened."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # missing or unreadable: opening it says so
    for test, what in ((stat.S_ISREG, None), (stat.S_ISDIR, "a directory"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def _read(name_or_file, relative_to=None):
    """(path, raw table) of a built-in name or a file (a relative file name is taken relative
    to ``relative_to``, the folder of the file that names it, when given)."""
    path = BUILTIN_DIR / f"{name_or_file}.toml"
    if not path.exists():
        path = Path(name_or_file)
        if relative_to is not None and not path.is_absolute():
            path = Path(relative_to) / path
        if not path.exists():
            raise ScenarioError(f"scenario {name_or_file!r}: neither a built-in nor a file"
                                + did_you_mean(name_or_file, builtin_names())
                                + "; built-ins: " + ", ".join(builtin_names()))
    if path.is_dir():
        raise ScenarioError(f"scenario {name_or_file}: is a directory; allowed: a built-in "
                            "name or a TOML file")
    kind = not_a_regular_file(path)
    if kind:
        raise ScenarioError(f"scenario {name_or_file}: is {kind}, not a regular file; allowed: "
                            "a built-in name or a TOML file")
    try:
        table = load_toml(path)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); "
                            "allowed: a TOML file in UTF-8") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(table, dict):
        raise ScenarioError(f"{name_or_file}: allowed: a TOML table")
    return path, table


def read_layers(name_or_file, _chain=(), _relative_to=None):
    """The raw table of a scenario with its ``base`` resolved: ``base = "NAME"`` (a built-in or
    another file, relative to this one) is read first (its own base before it), and this
    file's keys go over it (tables key by key, lists whole). A loop of bases is refused."""
    try:
        path, table = _read(name_or_file, _relative_to)
    except ScenarioError as exc:
        if not _chain:
            raise
        why = str(exc)
        for named in (f"scenario {name_or_file!r}: ", f"scenario {name_or_file}: "):
            why = why.removeprefix(named)
        raise ScenarioError(f"{_chain[-1]}: base = {name_or_file!r}: {why}") from None
    here = path.resolve()
    if here in _chain:
        loop = " -> ".join(str(p) for p in (*_chain, here))
        raise ScenarioError(f"base: {path} is its own base ({loop}); allowed: a chain of "
                            "bases that ends")
    base = table.pop("base", None)
    if base is None:
        return table
    if not isinstance(base, str) or not base:
        raise ScenarioError(f"{path}: base: got {base!r}; allowed: a built-in scenario name ("
                            + ", ".join(builtin_names()) + ") or a TOML file")
    under = read_layers(base, (*_chain, here), path.parent)
    merged = deep_merge(under, table)
    if "name" not in table:
        merged.pop("name", None)  # named after this file, not its base (resolve() does)
    if "description" not in table and under.get("description"):
        merged["description"] = f"based on {base}: {under['description']}"
    return merged


def resolve(name_or_file, overrides=()):
    """The validated scenario: defaults <- source (after its bases) <- overrides."""
    source = read_layers(name_or_file)
    name = source.get("name", Path(str(name_or_file)).stem)
    return resolve_table(source, overrides, name)


def resolve_table(source, overrides=(), name="custom"):
    """The validated scenario of a raw table: defaults <- source <- overrides."""
    # Unknown keys in the file are reported by validate() after the merge.
    scenario = deep_merge(DEFAULTS, source)
    scenario["name"] = source.get("name", name)
    for text in overrides:
        path, value = parse_override(text)
        apply_override(scenario, path, value)
    out = validate(scenario)
    check_samples(out, out["sample"])
    check_combinations(out)
    return out


def check_combinations(scenario):
    """Rules between keys (also checked on every run's sampled scenario)."""
    rate = scenario["sensor"]["rate_hz"]
    if scenario["truth"] == "jsbsim" and abs(120.0 / rate - round(120.0 / rate)) > 1e-9:
        raise ScenarioError(f"sensor.rate_hz: got {rate:g}; allowed with truth = \"jsbsim\": a "
                            "divisor of the 120 Hz simulation rate (e.g. 10, 20, 30, 60, 120)")
    turb = scenario["environment"]["turbulence"]
    if scenario["truth"] == "kinematic" and turb != "none":
        raise ScenarioError(f"environment.turbulence: got {turb!r}; allowed with truth = "
                            "\"kinematic\": 'none' (turbulence needs truth = \"jsbsim\")")
    g = scenario["geometry"]
    if g["kind"] == "cpa":
        h = math.radians(g["relative_heading_deg"])
        closing = math.hypot(g["target_speed_mps"] * math.cos(h) - g["uav_speed_mps"],
                             g["target_speed_mps"] * math.sin(h))
        if closing < 1e-6:
            raise ScenarioError(
                f"geometry.relative_heading_deg: got {g['relative_heading_deg']:g} with equal "
                "speeds; allowed with kind = \"cpa\": a geometry with relative motion (the "
                "aircraft never close)")
        if g["t_cpa_s"] > scenario["duration_s"]:
            raise ScenarioError(
                f"geometry.t_cpa_s: got {g['t_cpa_s']:g} with duration_s "
                f"{scenario['duration_s']:g}; allowed with kind = \"cpa\": a closest approach "
                "within the run (t_cpa_s <= duration_s)")
    _check_traffic(scenario)
    _check_above_ground(scenario)
    _check_imm_sojourn(scenario)
    _check_initial_guess(scenario)
    _check_prior(scenario)
    _check_avoidance(scenario)


def _check_traffic(sc):
    """The [traffic] keys between themselves, and the run within the encounter (kind =
    "uncor"): whole seconds (the tracks' grid), one proportion per bin (not all 0), the
    closest approach inside the encounter, the run no longer than the encounter."""
    tr = sc["traffic"]
    for key in ("t_cpa_s", "duration_s"):
        if tr[key] != round(tr[key]):
            raise ScenarioError(f"traffic.{key}: got {tr[key]:g}; allowed: whole seconds (the "
                                "tracks are 1 s apart)")
    if not tr["t_cpa_s"] < tr["duration_s"]:
        raise ScenarioError(f"traffic.t_cpa_s: got {tr['t_cpa_s']:g} with duration_s "
                            f"{tr['duration_s']:g}; allowed: a closest approach before the "
                            "encounter ends")
    for name in ("hmd", "vmd"):
        edges, props = tr[f"{name}_edges_ft"], tr[f"{name}_proportions"]
        if len(props) != len(edges) - 1 or not any(p > 0 for p in props):
            raise ScenarioError(f"traffic.{name}_proportions: got {len(props)} for "
                                f"{len(edges) - 1} bins of {name}_edges_ft; allowed: one per "
                                "bin, >= 0, not all 0")
    if sc["geometry"]["kind"] == "uncor" and sc["duration_s"] > tr["duration_s"]:
        raise ScenarioError(f"duration_s: got {sc['duration_s']:g} with traffic.duration_s "
                            f"{tr['duration_s']:g}; allowed with geometry.kind = \"uncor\": a "
                            "run within the encounter (duration_s <= traffic.duration_s)")


def _check_avoidance(sc):
    """What the closed loop needs: the DAA on, a cylinder volume (the bands predict a curved
    path), and capture times within the one frame the loop flies ahead."""
    d = sc["daa"]
    if d["avoid"] == "off":
        return
    if not d["enabled"]:
        raise ScenarioError("daa.avoid: got 'turn' with daa.enabled = false; allowed: 'off', or "
                            "daa.enabled = true (the avoidance acts on the DAA's alerts)")
    vol = VOLUMES[d["well_clear"]]
    if vol.tthr_s > 0:
        raise ScenarioError(f"daa.well_clear: got {d['well_clear']!r} with daa.avoid = 'turn'; "
                            "allowed: " + " | ".join(repr(k) for k, v in VOLUMES.items()
                                                     if v.tthr_s == 0)
                            + " (the bands predict a turning path, where modified tau is not "
                            "defined)")
    sen = sc["sensor"]
    frame = 1.0 / sen["rate_hz"]
    late = sen["timestamp_bias_s"] + 5.0 * sen["timestamp_jitter_s"]
    if late > frame + 1e-12:
        raise ScenarioError(f"sensor.timestamp_bias_s: got {sen['timestamp_bias_s']:g} with "
                            f"timestamp_jitter_s {sen['timestamp_jitter_s']:g} and daa.avoid = "
                            f"'turn'; allowed: bias + 5 jitter <= one frame ({frame:g} s): the "
                            "closed loop has flown one frame ahead when it takes an image")


def prior_range_m(scenario):
    """The bearings-only prior's range interval: ``tracker.prior_range_m``, or with "auto"
    every range a first bearing can come at (``tracker.prior.detection_range_prior``: 50 m to
    the camera's farthest detection, ``detection_reach_m``, from sensor keys a real system
    knows; 50-5000 m without a detection range)."""
    v = scenario["tracker"]["prior_range_m"]
    if v != "auto":
        return tuple(v)
    return detection_range_prior(detection_reach_m(scenario["sensor"]))


# The logistic's detection chance per frame is taken as 0 where it falls below this: its reach.
DETECTION_FLOOR = 1e-3


def detection_reach_m(sensor):
    """The farthest range at which the camera can detect (0: unlimited): the cut's
    ``detection_range_m``, or where the logistic's chance per frame falls to
    ``DETECTION_FLOOR``: r50 + width ln(1 / floor - 1) (r50 + 6.91 widths)."""
    r50 = sensor["detection_range_m"]
    if sensor["detection_model"] == "cut" or r50 <= 0:
        return r50
    return r50 + sensor["detection_width_m"] * math.log(1.0 / DETECTION_FLOOR - 1.0)


def _check_prior(sc):
    det = sc["sensor"]["detection_range_m"]
    if sc["sensor"]["detection_model"] == "logistic" and det <= 0:
        raise ScenarioError("sensor.detection_range_m: got 0 with detection_model = 'logistic'; "
                            "allowed: the range (m, > 0) of a 50 % detection chance per frame")
    if sc["tracker"]["prior_range_m"] == "auto" and 0 < det <= NEAREST_FIRST_DETECTION_M:
        raise ScenarioError(f"tracker.prior_range_m: \"auto\" is "
                            f"[{NEAREST_FIRST_DETECTION_M:g}, sensor.detection_range_m] but "
                            f"detection_range_m is {det:g}; allowed: a detection range above "
                            f"{NEAREST_FIRST_DETECTION_M:g} m, or an explicit [lo, hi]")
    lo, hi = prior_range_m(sc)
    why = check_range_cells((lo, hi), sc["tracker"]["mixture_ranges"]) if lo < hi else None
    if why is not None:
        raise ScenarioError(f"tracker.prior_range_m: {why}")


def _check_above_ground(sc):
    """Both aircraft stay above the ground (altitude 0) for the whole run. The UAV flies level
    at geometry.altitude_m (>= 0). In both truths turns are horizontal and vertical speeds
    constant: a "start" target begins range_m * sin(el0) above the UAV and climbs at
    target_speed_mps * sin(beta), so it is lowest at the start or the end; a "cpa" target
    flies level, vmd_m above the UAV."""
    g = sc["geometry"]
    if g["kind"] == "uncor":
        return  # the traffic stage keeps its tracks within traffic.*_altitude_ft
    if g["kind"] == "cpa":
        lowest, when = g["altitude_m"] + g["vmd_m"], 0.0
        key = "geometry.vmd_m"
    else:
        h0 = g["altitude_m"] + g["range_m"] * math.sin(math.radians(g["el0_deg"]))
        climb = g["target_speed_mps"] * math.sin(math.radians(g["beta_deg"]))
        lowest, when = min((h0, 0.0), (h0 + climb * sc["duration_s"], sc["duration_s"]))
        key = "geometry.el0_deg" if climb >= 0 or h0 < 0 else "geometry.beta_deg"
    if lowest < 0.0:
        raise ScenarioError(
            f"{key}: the target would fly at {lowest:.0f} m, below the ground, at t = {when:g} s "
            f"(the UAV at geometry.altitude_m {g['altitude_m']:g} m); allowed: a geometry that "
            "keeps both aircraft above altitude 0 for the whole run")


def _check_imm_sojourn(sc):
    trk = sc["tracker"]
    sojourn, models = trk["imm_sojourn_s"], trk["imm_models"]
    if isinstance(sojourn, list) and models != "thesis" and len(sojourn) != len(models):
        raise ScenarioError(f"tracker.imm_sojourn_s: got {len(sojourn)} values for "
                            f"{len(models)} models (tracker.imm_models); allowed: one number "
                            "(the turn models') or one per model")


def check_trackable(sc):
    """Values a simulation accepts but the tracker cannot use: a zero bearing noise makes the
    filter's measurement covariance singular, unless the filter assumes its own
    (``tracker.sigma_bearing_mrad``). Checked where runs are tracked."""
    if sc["tracker"]["sigma_bearing_mrad"] > 0:
        return
    for key in ("sigma_az_mrad", "sigma_el_mrad"):
        v = sc["sensor"][key]
        if v <= 0:
            raise ScenarioError(f"sensor.{key}: got {v:g}; allowed for tracking: a number in "
                                "(0, 1000] (the filter inverts the bearing noise covariance; "
                                "0 only simulates exact bearings)")


def _check_initial_guess(sc):
    """With the thesis's start (a guess of range plus error), a fixed initial range error must
    leave a positive range guess (every run would fail otherwise); with random initial errors
    or a sampled range the draws decide, run by run. (The truth starts keep the guess above a
    tenth of the true range themselves.)"""
    trk, sampled = sc["tracker"], set(sc["sample"])
    if trk.get("initial_guess", "thesis") != "thesis" or trk["random_initial_errors"] or \
            sampled & {"geometry.range_m", "tracker.range_error_m"}:
        return
    r = sc["geometry"]["range_m"] + trk["range_error_m"]
    if r <= 0:
        raise ScenarioError(f"tracker.range_error_m: got {trk['range_error_m']:g} with "
                            f"geometry.range_m {sc['geometry']['range_m']:g}: the initial range "
                            f"guess would be {r:g} m; allowed: > {-sc['geometry']['range_m']:g}")


def builtin_descriptions():
    """[(name, truth, description)] of the built-in scenarios."""
    out = []
    for name in builtin_names():
        table = read_layers(name)
        out.append((name, table.get("truth", DEFAULTS["truth"]), table.get("description", "")))
    return out


# ---------------------------------------------------------------- sampled keys ([sample])

SAMPLEABLE_PREFIXES = ("geometry.", "uav.", "target.", "sensor.fov_", "environment.wind_",
                       "tracker.range_error_m", "tracker.speed_error_mps")
DISTRIBUTIONS = {"normal": ("mean", "sigma"), "uniform": ("low", "high"),
                 # uniform within each bin [edges[i], edges[i+1]), bin i drawn with
                 # probability weights[i] / sum(weights)
                 "piecewise-uniform": ("edges", "weights")}
_PART = re.compile(r"^([A-Za-z_][\w-]*)((?:\[\d+\])*)$")


def parse_path(key):
    """'target.maneuvers[0].rate_dps' -> ['target', 'maneuvers', 0, 'rate_dps']."""
    out = []
    for part in key.split("."):
        m = _PART.match(part)
        if not m:
            raise ScenarioError(f"sample.{key}: not a key path; allowed: e.g. "
                                "\"target.maneuvers[0].rate_dps\"")
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def _get(node, path, key):
    for p in path:
        try:
            node = node[p]
        except (KeyError, IndexError, TypeError):
            raise ScenarioError(f"sample.{key}: the scenario has no such key") from None
    return node


def check_samples(scenario, samples):
    """Validate the [sample] table against the resolved scenario; returns [(key, path, spec)].

    An entry may carry a ``nominal`` distribution (importance sampling: the run's weight is
    the nominal's density over the entry's); both must cover the same range."""
    if not isinstance(samples, dict):
        raise ScenarioError("sample: allowed: a table of key = {dist = ..., ...}")
    out = []
    for key, spec in samples.items():
        if not key.startswith(SAMPLEABLE_PREFIXES):
            raise ScenarioError(f"sample.{key}: cannot be sampled per run; allowed: keys under "
                                + ", ".join(SAMPLEABLE_PREFIXES))
        path = parse_path(key)
        value = _get(scenario, path, key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"sample.{key}: is {value!r}; allowed: a numeric key")
        nominal = spec.get("nominal") if isinstance(spec, dict) else None
        core = {k: v for k, v in spec.items() if k != "nominal"} if isinstance(spec, dict) \
            else spec
        core = _check_distribution(f"sample.{key}", core)
        _check_sample_range(scenario, key, path, core)
        if nominal is not None:
            if isinstance(nominal, dict) and "nominal" in nominal:
                raise ScenarioError(f"sample.{key}.nominal: has a nominal of its own; allowed: "
                                    "a distribution table")
            nominal = _check_distribution(f"sample.{key}.nominal", nominal)
            if _support(nominal) != _support(core):
                lo, hi = _support(core)
                n_lo, n_hi = _support(nominal)
                raise ScenarioError(f"sample.{key}.nominal: covers [{_fmt(n_lo)}, {_fmt(n_hi)}]"
                                    f", the entry [{_fmt(lo)}, {_fmt(hi)}]; allowed: the same "
                                    "range (the weights are their densities' ratio)")
            core = dict(core, nominal=nominal)
        out.append((key, path, core))
    return out


# A normal's draws must lie in the key's range out to this many sigmas: a draw beyond (odds
# below 6.4e-5) fails its own run, with the key named, and the batch goes on.
NORMAL_SIGMAS = 4.0


def key_range(scenario, key):
    """(lo, hi, sampled): the values a numeric key takes in a scenario's runs: its value, or
    over its ``[sample]`` entry's draws (a normal's to mean +- NORMAL_SIGMAS sigma)."""
    spec = scenario.get("sample", {}).get(key)
    if spec is None:
        value = float(_get(scenario, parse_path(key), key))
        return value, value, False
    if spec["dist"] == "normal":
        reach = NORMAL_SIGMAS * spec["sigma"]
        return spec["mean"] - reach, spec["mean"] + reach, True
    if spec["dist"] == "piecewise-uniform":
        return spec["edges"][0], spec["edges"][-1], True
    return spec["low"], spec["high"], True


def _support(spec):
    if spec["dist"] == "normal":
        return -math.inf, math.inf
    return spec["low"], spec["high"]


def _check_distribution(where, spec):
    """One distribution table, checked; a piecewise-uniform gets its range as low, high."""
    if not isinstance(spec, dict) or spec.get("dist") not in DISTRIBUTIONS:
        raise ScenarioError(f"{where}: allowed: {{dist = \"normal\", mean, sigma}}, "
                            "{dist = \"uniform\", low, high} or {dist = "
                            "\"piecewise-uniform\", edges, weights}")
    params = DISTRIBUTIONS[spec["dist"]]
    if spec["dist"] == "piecewise-uniform":
        _check_piecewise(where, spec)
        return dict(spec, low=spec["edges"][0], high=spec["edges"][-1])
    extra = set(spec) - {"dist", *params}
    if extra or any(not isinstance(spec.get(p), int | float) or isinstance(spec.get(p), bool)
                    for p in params):
        raise ScenarioError(f"{where}: a {spec['dist']!r} needs numbers "
                            + ", ".join(params) + (f"; unknown: {', '.join(sorted(extra))}"
                                                   if extra else ""))
    for p in params:
        if not math.isfinite(spec[p]):
            raise ScenarioError(f"{where}.{p}: got {spec[p]!r}; allowed: a finite number")
    if spec["dist"] == "normal" and spec["sigma"] < 0:
        raise ScenarioError(f"{where}.sigma: got {spec['sigma']}; allowed: >= 0")
    if spec["dist"] == "uniform" and spec["high"] < spec["low"]:
        raise ScenarioError(f"{where}: high < low; allowed: low <= high")
    return dict(spec)


def _check_piecewise(where, spec):
    extra = set(spec) - {"dist", "edges", "weights"}
    edges, weights = spec.get("edges"), spec.get("weights")
    ok = (not extra and isinstance(edges, list) and isinstance(weights, list)
          and len(edges) >= 2 and len(weights) == len(edges) - 1
          and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                  for v in edges + weights))
    if not ok or any(b <= a for a, b in zip(edges, edges[1:], strict=False)) or \
            any(w < 0 for w in weights) or not sum(weights) > 0:
        raise ScenarioError(f"{where}: a 'piecewise-uniform' needs edges = [e0, .., en] "
                            "increasing and weights = [w1, .., wn] (one per bin, >= 0, not all 0)"
                            + (f"; unknown: {', '.join(sorted(extra))}" if extra else ""))


def _check_sample_range(scenario, key, path, spec):
    """Where the key's range is known, a distribution's draws lie in it: a uniform's (or
    piecewise-uniform's) [low, high], a normal's mean +- NORMAL_SIGMAS sigma (so that not every
    run, nor a noticeable share, fails on its draw)."""
    rule = _rule_at(scenario, path)
    if not isinstance(rule, Num):
        return
    ends = (("low", spec["low"]), ("high", spec["high"])) if spec["dist"] != "normal" \
        else (("mean", spec["mean"]),)
    for name, v in ends:
        if name == "high" and rule.hi_open and v == rule.hi and spec["low"] < v:
            continue  # a uniform's draws stay below its high: [0, 360) is fine
        try:
            rule.check(key, float(v))
        except ScenarioError:
            raise ScenarioError(f"sample.{key}.{name}: got {v!r}; allowed: "
                                f"{rule.allowed()} (the range of {key})") from None
    if spec["dist"] != "normal" or spec["sigma"] == 0:
        return
    mean, sigma = float(spec["mean"]), float(spec["sigma"])
    reach = NORMAL_SIGMAS * sigma
    for side, v in (("below", mean - reach), ("above", mean + reach)):
        try:
            rule.check(key, v)
        except ScenarioError:
            bound = rule.lo if side == "below" else rule.hi
            odds = 0.5 * math.erfc(abs(bound - mean) / (sigma * math.sqrt(2.0)))
            raise ScenarioError(
                f"sample.{key}.sigma: got {sigma:g} with mean {mean:g}: a draw {side} "
                f"{_fmt(bound)} has probability {odds:.2g} and would fail its run; allowed: "
                f"mean +- {NORMAL_SIGMAS:g} sigma within {rule.allowed()} (the range of "
                f"{key})") from None


def _rule_at(scenario, path):
    """The schema rule of a key path (a Num, Choice, ...; a rate-table's entries: its rates'
    and times' rules), or None where it is not a plain rule."""
    rule, node = SCHEMA, scenario
    for p in path:
        if isinstance(rule, dict):
            rule = rule.get(p)
        elif rule == "segments" and isinstance(p, int):
            rule = SEGMENTS.get(node[p].get("kind"), {}) if isinstance(node[p], dict) else None
        elif rule in ("rates", "times") and isinstance(p, int):  # a rate-table's entries
            rule = RATE if rule == "rates" else TIME
        else:
            return None
        try:
            node = node[p]
        except (KeyError, IndexError, TypeError):
            return None
    return rule if isinstance(rule, Num | Choice | Bool | Text) else None


def to_toml(scenario) -> str:
    import tomli_w

    return tomli_w.dumps(scenario)
