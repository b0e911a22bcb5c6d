"""Encounters as MIT LL's encounter generation tool forms them (em-pairing-uncor-
importancesampling: ``generateDAAEncounterSet.m``, ``initializeUncorrelatedEncounter.m``,
``Example_Inputs/UncorVsUncor.ini``), with the scenario's ``[traffic]`` keys.

One encounter is drawn in trials; a trial:

1. takes the next intruder track from the model (``sampler``) that passes its filters: the
   geographic domain and airspace class fixed (the tool's 1 and 4), the initial altitude
   uniform within its layer (``altitude_layers_ft``), the airspeed above the vertical rate at
   the start, airspeed and altitude within ``intruder_speed_kt`` and ``intruder_altitude_ft``
   over the whole encounter; and the own-ship: our UAV on its plan (``ownship = "plan"``:
   ``geometry.uav_speed_mps`` level at ``geometry.altitude_m``, heading
   ``geometry.uav_heading_deg`` turning as planned), or the next model track that stays within
   the UAV's envelope (``ownship = "model"``: ``ownship_speed_kt``, ``ownship_altitude_ft``);
2. keeps the pair's vertical miss distance (the intruder's altitude minus the own-ship's at
   ``t_cpa_s``) by rejection: with probability ``vmd_proportions`` / their largest in its bin
   of ``vmd_edges_ft``, never outside them;
3. draws the intruder's heading relative to the own-ship's at the closest approach with
   probability proportional to their relative speed there, and the horizontal miss distance
   from the piecewise-uniform proposal (``hmd_edges_ft``, bin shares ``hmd_proportions``);
4. turns the intruder's track about its point at ``t_cpa_s`` to that heading and moves it so
   that it passes the own-ship there at that miss distance, perpendicular to the relative
   velocity (so the horizontal range is at a minimum there);
5. refuses the pair where the aircraft start within ``min_initial_horizontal_nm`` and
   ``min_initial_vertical_ft`` of each other, or where the closest approach flown is not the
   drawn one (more than ``cpa_tolerance_hmd_ft`` off horizontally or ``cpa_tolerance_vmd_ft``
   vertically; the tool's 500 ft and 20 ft).

The importance weight of the miss distances is the nominal density over the proposal's: for
the horizontal miss, uniform over the proposal's range (the tool's nominal) over the
proposal's density; for the vertical miss, the share of the pair's bin among the pairs the
model gives (no rejection), over the rejection's share, ``nominal_vmd_bin_shares``. The
relative-speed factor is the relative speed at the closest approach averaged over the
relative heading (the normalizer of step 3): encounters happen at a rate proportional to the
relative speed. See docs/traffic.md for where this differs from the tool's code.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import ellipe

from ..scenario import ScenarioError
from ..scenario.sampling import piecewise_uniform, piecewise_uniform_density
from . import sampler
from .model import EncounterModel, read_model
from .tracks import Track, horizontal_speed, integrate, wrap

FT = 0.3048
KT = 1852.0 / 3600.0
NM = 1852.0
FPM = FT / 60.0
DEG = math.pi / 180.0

# Candidate tracks are drawn this many at a time; an encounter gives up after MAX_TRIALS.
BLOCK = 8
MAX_TRIALS = 20000
# The labels of the uncorrelated models' initial variables
LABELS = {"G": "G", "A": "A", "L": "L", "v": "v", "vdot": "\\dot v", "hdot": "\\dot h",
          "psidot": "\\dot \\psi"}
# The pairs behind the nominal vertical-miss shares: a fixed draw of its own
REFERENCE_ENTROPY = 0x7AFF1C_2025
REFERENCE_TRACKS = 2048  # per aircraft and altitude layer
AEM_DIR_VARIABLE = "AEM_DIR_BAYES"
# MIT LL's uncorrelated model for 1200-code aircraft, shipped unchanged with its license
# (BSD 2-Clause, distribution unlimited: data/LICENSE-em-model-manned-bayes.txt)
SHIPPED_MODEL = Path(__file__).with_name("data") / "uncor_1200code_v2p1.txt"


class EncounterError(RuntimeError):
    """No encounter within MAX_TRIALS: the filters or bins leave (almost) no pair."""


@dataclass(frozen=True)
class TrafficConfig:
    """The ``[traffic]`` keys of a scenario, and what the plan own-ship needs."""

    model_file: str
    prior: float
    ownship: str
    t_cpa_s: int
    duration_s: int
    geographic_domain: int
    airspace_class: int
    altitude_layers_ft: tuple
    hmd_edges_ft: tuple
    hmd_proportions: tuple
    vmd_edges_ft: tuple
    vmd_proportions: tuple
    min_initial_vertical_ft: float
    min_initial_horizontal_nm: float
    cpa_tolerance_hmd_ft: float
    cpa_tolerance_vmd_ft: float
    ownship_speed_kt: tuple
    ownship_altitude_ft: tuple
    intruder_speed_kt: tuple
    intruder_altitude_ft: tuple
    uav_speed_mps: float
    uav_heading_deg: float
    uav_altitude_m: float

    @classmethod
    def of(cls, scenario):
        tr, g = scenario["traffic"], scenario["geometry"]
        return cls(
            model_file=model_path(tr["model_file"]), prior=tr["prior"], ownship=tr["ownship"],
            t_cpa_s=int(tr["t_cpa_s"]), duration_s=int(tr["duration_s"]),
            geographic_domain=tr["geographic_domain"], airspace_class=tr["airspace_class"],
            **{k: tuple(tr[k]) for k in (
                "altitude_layers_ft", "hmd_edges_ft", "hmd_proportions", "vmd_edges_ft",
                "vmd_proportions", "ownship_speed_kt", "ownship_altitude_ft",
                "intruder_speed_kt", "intruder_altitude_ft")},
            min_initial_vertical_ft=tr["min_initial_vertical_ft"],
            min_initial_horizontal_nm=tr["min_initial_horizontal_nm"],
            cpa_tolerance_hmd_ft=tr["cpa_tolerance_hmd_ft"],
            cpa_tolerance_vmd_ft=tr["cpa_tolerance_vmd_ft"],
            uav_speed_mps=g["uav_speed_mps"], uav_heading_deg=g["uav_heading_deg"],
            uav_altitude_m=g["altitude_m"])


def model_path(value, key="traffic.model_file"):
    """``traffic.model_file`` (or the ``key`` that names one): a path, or "auto": the parameter
    file in the em-model-manned-bayes folder named by $AEM_DIR_BAYES (MIT LL's own convention,
    model/uncor_1200code_v2p1.txt) where that is set, otherwise the copy this package ships
    (``SHIPPED_MODEL``, the same file, with its license). ScenarioError where the path or the
    variable names no file."""
    if value != "auto":
        path = Path(value).expanduser()
        if not path.is_file():
            raise ScenarioError(f"{key}: {value!r} is not a file; allowed: the path "
                                "of an encounter model parameter file (uncor_1200code_v2p1.txt "
                                "from MIT LL's em-model-manned-bayes, model/), or \"auto\"")
        return str(path.resolve())
    root = os.environ.get(AEM_DIR_VARIABLE)
    if not root:
        return str(SHIPPED_MODEL)
    path = Path(root).expanduser() / "model" / "uncor_1200code_v2p1.txt"
    if not path.is_file():
        raise ScenarioError(f"{key}: \"auto\" found no {path} ($AEM_DIR_BAYES = "
                            f"{root}); allowed: an em-model-manned-bayes folder, $AEM_DIR_BAYES "
                            f"unset (the model this package ships), or --set {key}=\"PATH\"")
    return str(path.resolve())


@functools.lru_cache(maxsize=8)
def _load(path, mtime_ns, prior):
    model = read_model(path)
    for label in LABELS.values():
        model.index(label)  # the uncorrelated models' variables, or ModelFileError
    return model, sampler.tables(model, prior)


def load(config: TrafficConfig):
    """(model, sampling tables) of the configuration's parameter file (cached per process)."""
    path = config.model_file
    return _load(path, os.stat(path).st_mtime_ns, config.prior)


@dataclass
class Candidate:
    """A model track in its own frame (start at north = east = 0, heading 0), integrated when
    first asked for (most candidates are refused on their altitude alone), and the model's
    initial values (its units: kt, kt/s, ft/min, deg/s; G, A, L as their bin numbers from 1)."""

    commands: tuple  # airspeed0 m/s, altitude0 m, acceleration, vertical rate, turn rate (T,)
    altitude_m: np.ndarray  # (T + 1,), as the track has it
    initial: dict
    _track: Track | None = None

    @property
    def track(self) -> Track:
        if self._track is None:
            v0, h0, a, hdot, w = self.commands
            self._track = integrate(v0, 0.0, 0.0, 0.0, h0, a, hdot, w)
        return self._track


def fixed_categories(config, idx):
    """The initial variables the tool fixes: the geographic domain and the airspace class
    (0: drawn from the model)."""
    return {idx[key]: value - 1 for key, value in (("G", config.geographic_domain),
                                                   ("A", config.airspace_class)) if value > 0}


def _candidates(config, model, tab, n, rng, speed_kt, altitude_ft):
    """n drawn candidates (a block) and which pass the filters (see the module)."""
    idx = {k: model.index(v) for k, v in LABELS.items()}
    d = sampler.draw(tab, n, config.duration_s, rng, fixed_categories(config, idx))
    slot = {int(i): j for j, i in enumerate(tab.dyn_t)}
    layers = np.asarray(config.altitude_layers_ft)
    L = d.initial_bins[:, idx["L"]]
    h0_ft = layers[L] + d.altitude_u * (layers[L + 1] - layers[L])
    v0_kt = d.initial_values[:, idx["v"]]
    vdot = d.values[:, :, slot[idx["vdot"]]]
    hdot = d.values[:, :, slot[idx["hdot"]]]
    psidot = d.values[:, :, slot[idx["psidot"]]]
    v_kt = v0_kt[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(vdot, axis=1)], axis=1)
    h_ft = h0_ft[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(hdot / 60.0, axis=1)],
                                           axis=1)
    hdot_held = np.concatenate([hdot, hdot[:, -1:]], axis=1)
    ok = v0_kt * KT > np.abs(hdot[:, 0]) * FPM  # the tool's airspeed above the climb rate
    ok &= np.all(v_kt * KT > np.abs(hdot_held) * FPM, axis=1)  # a flight path angle exists
    ok &= np.all((v_kt >= speed_kt[0]) & (v_kt <= speed_kt[1]), axis=1)
    ok &= np.all((h_ft >= altitude_ft[0]) & (h_ft <= altitude_ft[1]), axis=1)
    out = []
    for s in range(n):
        if not ok[s]:
            out.append(None)
            continue
        climb = hdot[s] * FPM
        commands = (v0_kt[s] * KT, h0_ft[s] * FT, vdot[s] * KT, climb, psidot[s] * DEG)
        altitude = commands[1] + np.concatenate([[0.0], np.cumsum(climb)])  # as integrate's
        initial = {"G": int(d.initial_bins[s, idx["G"]]) + 1,
                   "A": int(d.initial_bins[s, idx["A"]]) + 1, "L": int(L[s]) + 1,
                   "v_kt": float(v0_kt[s]), "vdot_kt_s": float(vdot[s, 0]),
                   "hdot_ft_min": float(hdot[s, 0]), "psidot_deg_s": float(psidot[s, 0]),
                   "altitude_ft": float(h0_ft[s])}
        out.append(Candidate(commands, altitude, initial))
    return out


class _Queue:
    """Candidates passing their filters, drawn BLOCK at a time from ``rng``."""

    def __init__(self, config, model, tab, rng, speed_kt, altitude_ft, who):
        self.args = (config, model, tab, BLOCK, rng, speed_kt, altitude_ft)
        self.items, self.drawn, self.refused, self.who = [], 0, 0, who

    def next(self):
        in_a_row = 0
        while not self.items:
            block = _candidates(*self.args)
            self.drawn += len(block)
            self.refused += sum(c is None for c in block)
            self.items = [c for c in block if c is not None][::-1]
            in_a_row += len(block)
            if not self.items and in_a_row >= MAX_TRIALS:
                raise EncounterError(
                    f"no {self.who} track in {in_a_row} of the model's passes its filters; "
                    f"allowed: traffic.{self.who}_speed_kt and {self.who}_altitude_ft that "
                    "the model's tracks can keep")
        return self.items.pop()


def plan_track(config: TrafficConfig, turn_rate_dps=None) -> Track:
    """Our UAV on its plan: its speed, level at its altitude, its heading turning at the plan's
    turn rate per second (``turn_rate_dps`` (T,), the mean over each second; None: straight)."""
    T = config.duration_s
    w = np.zeros(T) if turn_rate_dps is None else np.asarray(turn_rate_dps, float) * DEG
    if w.shape != (T,):
        raise ValueError(f"plan_track: {w.shape[0]} turn rates for {T} seconds")
    return integrate(config.uav_speed_mps, config.uav_heading_deg * DEG, 0.0, 0.0,
                     config.uav_altitude_m, np.zeros(T), np.zeros(T), w)


# ------------------------------------------------------------------------------- the geometry

def mean_relative_speed(v1, v2, dh1, dh2):
    """The relative speed |V2 - V1| of two aircraft (horizontal speeds v1, v2, vertical rates
    dh1, dh2) averaged over their relative heading: (2 / pi) sqrt(A) E(m), A = (v1 + v2)^2 +
    (dh2 - dh1)^2, m = 4 v1 v2 / A (E: the complete elliptic integral of the second kind)."""
    a = (v1 + v2) ** 2 + (dh2 - dh1) ** 2
    if a <= 0:
        return 0.0
    return float(2.0 / math.pi * math.sqrt(a) * ellipe(4.0 * v1 * v2 / a))


def draw_relative_heading(v1, v2, dh1, dh2, rng):
    """The intruder's heading relative to the own-ship's (rad, in [-pi, pi)), drawn with
    probability proportional to the relative speed (the tool's rejection)."""
    top = math.sqrt((v1 + v2) ** 2 + (dh2 - dh1) ** 2)
    while True:
        u1, u2 = rng.random(2)
        psi = (u1 - 0.5) * 2.0 * math.pi
        speed = math.sqrt((math.cos(psi) * v2 - v1) ** 2 + (math.sin(psi) * v2) ** 2
                          + (dh2 - dh1) ** 2)
        if u2 * top <= speed:
            return psi


def miss_axis(heading, v_rel):
    """The horizontal unit vector (north, east) across the relative velocity along which a
    positive miss distance lies: towards the own-ship's right (cosim.truth.cpa's sign)."""
    speed = math.hypot(v_rel[0], v_rel[1])
    n = np.array([-v_rel[1], v_rel[0]]) / speed
    right = np.array([-math.sin(heading), math.cos(heading)])
    fwd = np.array([math.cos(heading), math.sin(heading)])
    side = float(n @ right)
    if side < -1e-12 or (abs(side) <= 1e-12 and float(n @ fwd) < 0):
        n = -n
    return n


def closest_approach(own: Track, intruder: Track):
    """The horizontal closest approach flown: (time s, horizontal miss m, vertical miss m
    (intruder above)), refined between the seconds with the relative velocity there."""
    dn = intruder.north_m - own.north_m
    de = intruder.east_m - own.east_m
    k = int(np.argmin(np.hypot(dn, de)))
    v = intruder.horizontal_velocity(k) - own.horizontal_velocity(k)
    r = np.array([dn[k], de[k]])
    dt = -float(r @ v) / float(v @ v) if v @ v > 0 else 0.0
    dt = float(np.clip(dt, -1.0 if k > 0 else 0.0, 1.0 if k < len(dn) - 1 else 0.0))
    if dt < 0:  # before t_k: the relative velocity of the second before
        v = intruder.horizontal_velocity(k - 1) - own.horizontal_velocity(k - 1)
    t = own.t_s[k] + dt
    dh = np.interp(t, own.t_s, intruder.altitude_m - own.altitude_m)
    return float(t), float(np.hypot(*(r + v * dt))), float(dh)


@dataclass
class Encounter:
    """One encounter: both tracks on the encounter's grid, the drawn geometry at ``t_cpa_s``
    (``hmd_m`` signed: positive with the intruder on the own-ship's right; ``vmd_m``: the
    intruder above), the weights and how it was drawn."""

    ownship: Track
    intruder: Track
    t_cpa_s: float
    hmd_m: float
    vmd_m: float
    relative_heading_deg: float
    weight_hmd: float
    weight_vmd: float
    relative_speed_mps: float
    flown_t_cpa_s: float
    flown_hmd_m: float
    flown_vmd_m: float
    initial_horizontal_m: float
    initial_vertical_m: float
    intruder_initial: dict
    ownship_initial: dict | None
    trials: int
    refused: dict = field(default_factory=dict)
    # the trials refused after their miss distances were drawn (a start too close, a closest
    # approach off the drawn one): (reason, hmd_ft, vmd_ft, weight_hmd, weight_vmd) each
    refused_draws: list = field(default_factory=list)

    @property
    def weight_miss(self):
        """The importance weight of the miss distances (nominal over proposal)."""
        return self.weight_hmd * self.weight_vmd

    def weight(self, relative_speed=True):
        """The run's importance weight: that of the miss distances, times the relative-speed
        factor with ``weight.relative_speed``."""
        return self.weight_miss * (self.relative_speed_mps if relative_speed else 1.0)


def _vmd_acceptance(config):
    p = np.asarray(config.vmd_proportions, float)
    return p / p.max()


def sample_encounter(config: TrafficConfig, rng, plan_turn_rate_dps=None) -> Encounter:
    """One encounter from ``rng`` (the run's traffic stream); see the module."""
    model, tab = load(config)
    k = config.t_cpa_s
    intruders = _Queue(config, model, tab, rng, config.intruder_speed_kt,
                       config.intruder_altitude_ft, "intruder")
    owns = None if config.ownship == "plan" else _Queue(
        config, model, tab, rng, config.ownship_speed_kt, config.ownship_altitude_ft,
        "ownship")
    plan = plan_track(config, plan_turn_rate_dps) if owns is None else None
    edges_v = np.asarray(config.vmd_edges_ft, float)
    accept_v = _vmd_acceptance(config)
    refused = {"vmd_outside": 0, "vmd_rejected": 0, "initial_separation": 0,
               "closest_approach": 0}
    refused_draws = []
    for trial in range(1, MAX_TRIALS + 1):
        intr = intruders.next()
        own_c = None if owns is None else owns.next()
        own_alt = plan.altitude_m if own_c is None else own_c.altitude_m
        dh_ft = (intr.altitude_m[k] - own_alt[k]) / FT
        j = int(np.searchsorted(edges_v, dh_ft, side="right")) - 1
        if not 0 <= j < len(accept_v):
            refused["vmd_outside"] += 1
            continue
        if rng.random() >= accept_v[j]:
            refused["vmd_rejected"] += 1
            continue
        own = plan if own_c is None else own_c.track
        if own_c is not None:  # the sampled own-ship flies the UAV's heading at the CPA
            own = own.moved(config.uav_heading_deg * DEG - own.heading_rad[k], 0, (0.0, 0.0))
        v1 = float(horizontal_speed(own.airspeed_mps[k], own.vertical_rate_mps[k]))
        v2 = float(horizontal_speed(intr.track.airspeed_mps[k], intr.track.vertical_rate_mps[k]))
        dh1, dh2 = float(own.vertical_rate_mps[k]), float(intr.track.vertical_rate_mps[k])
        psi_rel = draw_relative_heading(v1, v2, dh1, dh2, rng)
        hmd_ft = piecewise_uniform(config.hmd_edges_ft, config.hmd_proportions, rng)
        psi_own = float(own.heading_rad[k])
        v_rel = v2 * np.array([math.cos(psi_own + psi_rel), math.sin(psi_own + psi_rel)]) - \
            v1 * np.array([math.cos(psi_own), math.sin(psi_own)])
        if math.hypot(*v_rel) < 1e-9:
            refused["closest_approach"] += 1
            continue
        lo, hi = config.hmd_edges_ft[0], config.hmd_edges_ft[-1]
        w_h = (1.0 / (hi - lo)) / float(piecewise_uniform_density(
            config.hmd_edges_ft, config.hmd_proportions, hmd_ft))
        w_v = vmd_normalizer(config) / accept_v[j]
        at = own.position(k)[:2] + hmd_ft * FT * miss_axis(psi_own, v_rel)
        intruder = intr.track.moved(psi_own + psi_rel - float(intr.track.heading_rad[k]), k, at)
        r0 = math.hypot(intruder.north_m[0] - own.north_m[0], intruder.east_m[0] - own.east_m[0])
        h0 = abs(intruder.altitude_m[0] - own.altitude_m[0])
        if h0 < config.min_initial_vertical_ft * FT and \
                r0 < config.min_initial_horizontal_nm * NM:
            refused["initial_separation"] += 1
            refused_draws.append(("initial_separation", hmd_ft, dh_ft, w_h, w_v))
            continue
        t_f, hmd_f, vmd_f = closest_approach(own, intruder)
        if abs(hmd_f - abs(hmd_ft) * FT) >= config.cpa_tolerance_hmd_ft * FT or \
                abs(abs(vmd_f) - abs(dh_ft) * FT) >= config.cpa_tolerance_vmd_ft * FT:
            refused["closest_approach"] += 1
            refused_draws.append(("closest_approach", hmd_ft, dh_ft, w_h, w_v))
            continue
        refused.update(intruder_filtered=intruders.refused,
                       ownship_filtered=0 if owns is None else owns.refused)
        return Encounter(
            own, intruder, float(k), hmd_ft * FT, dh_ft * FT,
            math.degrees((psi_rel + math.pi) % (2 * math.pi) - math.pi), w_h, w_v,
            mean_relative_speed(v1, v2, dh1, dh2), t_f, hmd_f, vmd_f, r0, h0,
            intr.initial, None if own_c is None else own_c.initial, trial, refused,
            refused_draws)
    raise EncounterError(f"no encounter in {MAX_TRIALS} trials ({refused}); allowed: filters "
                         "and bins that leave pairs (traffic.*_speed_kt, *_altitude_ft, "
                         "vmd_edges_ft)")


# --------------------------------------------------------------- the nominal vertical misses

def _stratum(config, model, tab, rng, n, layer, speed_kt, altitude_ft):
    """n model tracks that start in altitude layer ``layer`` (the tool's fixed categories too):
    per track that passes the speed filters and can keep within ``altitude_ft``, the interval
    of its altitudes at t_cpa_s over the initial altitudes that keep it there (ft), and the
    share of its layer that does."""
    idx = {k: model.index(v) for k, v in LABELS.items()}
    start = {**fixed_categories(config, idx), idx["L"]: layer}
    d = sampler.draw(tab, n, config.duration_s, rng, start)
    slot = {int(i): j for j, i in enumerate(tab.dyn_t)}
    lo, hi = config.altitude_layers_ft[layer], config.altitude_layers_ft[layer + 1]
    v0 = d.initial_values[:, idx["v"]]
    vdot, hdot = d.values[:, :, slot[idx["vdot"]]], d.values[:, :, slot[idx["hdot"]]]
    v = v0[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(vdot, axis=1)], axis=1)
    climb = np.concatenate([np.zeros((n, 1)), np.cumsum(hdot / 60.0, axis=1)], axis=1)
    held = np.concatenate([hdot, hdot[:, -1:]], axis=1)
    ok = v0 * KT > np.abs(hdot[:, 0]) * FPM
    ok &= np.all(v * KT > np.abs(held) * FPM, axis=1)
    ok &= np.all((v >= speed_kt[0]) & (v <= speed_kt[1]), axis=1)
    f_lo = np.maximum(lo, altitude_ft[0] - climb.min(axis=1))
    f_hi = np.minimum(hi, altitude_ft[1] - climb.max(axis=1))
    keep = ok & (f_hi > f_lo)
    c = climb[keep, config.t_cpa_s]
    return f_lo[keep] + c, f_hi[keep] + c, (f_hi - f_lo)[keep] / (hi - lo)


class UniformMixture:
    """A weighted sum of uniform distributions on intervals [lo_i, hi_i] (weights need not
    sum to 1): its CDF F and the integral of its CDF G, exactly, from prefix sums over the
    intervals' ends (O(log n) a point)."""

    def __init__(self, lo, hi, weight):
        lo, hi, weight = (np.asarray(x, float) for x in (lo, hi, weight))
        slope = weight / (hi - lo)
        t = np.concatenate([lo, hi])
        c = np.concatenate([slope, -slope])
        order = np.argsort(t, kind="stable")
        self.t, c = t[order], c[order]
        self.s = [np.concatenate([[0.0], np.cumsum(c * self.t ** k)]) for k in range(3)]

    def _sums(self, x):
        i = np.searchsorted(self.t, x, side="left")
        return (s[i] for s in self.s)

    def cdf(self, x):
        x = np.asarray(x, float)
        s0, s1, _ = self._sums(x)
        return x * s0 - s1

    def cdf_integral(self, x):
        x = np.asarray(x, float)
        s0, s1, s2 = self._sums(x)
        return 0.5 * (x * x * s0 - 2.0 * x * s1 + s2)


def _altitudes_at_cpa(config, model, tab, rng, speed_kt, altitude_ft):
    """The altitude at t_cpa_s of the model's tracks that pass the filters, as a
    UniformMixture over layers stratified with the model's exact layer probabilities (so that
    the draw's layer counts add no noise), each layer REFERENCE_TRACKS tracks."""
    idx = {k: model.index(v) for k, v in LABELS.items()}
    p_layer = sampler.initial_marginals(model, tab.prior, fixed_categories(config, idx))[
        idx["L"]]
    parts = []
    for layer, p in enumerate(p_layer):
        if p <= 0:
            continue
        lo, hi, share = _stratum(config, model, tab, rng, REFERENCE_TRACKS, layer, speed_kt,
                                 altitude_ft)
        parts.append((lo, hi, share * p / REFERENCE_TRACKS))
    lo, hi, w = (np.concatenate([x[i] for x in parts]) for i in range(3))
    return UniformMixture(lo, hi, w), (lo, hi, w)


@functools.lru_cache(maxsize=32)
def nominal_vmd_bin_shares(config: TrafficConfig):
    """The share of each ``vmd_edges_ft`` bin among the vertical misses of pairs as the model
    gives them (the filters applied, no rejection on the miss), given that the miss lies
    within the edges: over a fixed draw of tracks per aircraft and altitude layer, each track
    counted with its uniform initial altitude exactly (UniformMixture), the pairs of the two
    draws all counted."""
    model, tab = load(config)
    rng = np.random.default_rng(np.random.SeedSequence(REFERENCE_ENTROPY))
    edges = np.asarray(config.vmd_edges_ft, float)
    intruder, _ = _altitudes_at_cpa(config, model, tab, rng, config.intruder_speed_kt,
                                    config.intruder_altitude_ft)
    if config.ownship == "plan":  # the own-ship at its level altitude: P(A - h in the bin)
        h = config.uav_altitude_m / FT
        cdf = intruder.cdf(h + edges)
    else:  # P(A - B in [e1, e2]) = E_B[F_A(B + e2) - F_A(B + e1)], B a mixture of uniforms
        _, (b_lo, b_hi, b_w) = _altitudes_at_cpa(config, model, tab, rng,
                                                 config.ownship_speed_kt,
                                                 config.ownship_altitude_ft)
        g = intruder.cdf_integral
        cdf = np.array([np.sum(b_w * (g(b_hi + e) - g(b_lo + e)) / (b_hi - b_lo))
                        for e in edges])
    shares = np.diff(cdf)
    if not shares.sum() > 0:
        raise EncounterError("no pair of the model's tracks passes within the vmd_edges_ft")
    return tuple(shares / shares.sum())


def vmd_normalizer(config: TrafficConfig):
    """The rejection's acceptance of a pair within the edges, sum_j nominal_j * accept_j: the
    vertical-miss weight of bin j is this over accept_j (their mean over the encounters is 1)."""
    return float(np.dot(nominal_vmd_bin_shares(config), _vmd_acceptance(config)))


def draw_encounters(config: TrafficConfig, rngs, plan_turn_rate_dps=None):
    """Encounters of several runs (one Generator each), for studies; see sample_encounter."""
    return [sample_encounter(config, r, plan_turn_rate_dps) for r in rngs]


def model_of(config: TrafficConfig) -> EncounterModel:
    return load(config)[0]


__all__ = ["Encounter", "EncounterError", "TrafficConfig", "closest_approach",
           "UniformMixture", "draw_relative_heading", "mean_relative_speed",
           "model_path", "nominal_vmd_bin_shares", "plan_track", "sample_encounter",
           "vmd_normalizer", "wrap"]
