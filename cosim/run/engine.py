"""One encounter end to end: truth, camera, tracker, on the scenario's sample grid.

Randomness: each run has its own ``SeedSequence`` (a batch spawns one child per run from its
root seed; ``cosim run --seed S`` is run 0 of a batch with seed S). The run's sequence spawns
independent streams for the UAV's process noise, the target's, the camera noise and the
initial errors, so adding draws to one never shifts the others. Streams added later come last
in ``STREAMS`` (children are positional): JSBSim's turbulence seeds, the camera's detections,
its time-stamp errors and misalignment, the navigation position and velocity errors, and the
encounter model's traffic (``geometry.kind = "uncor"``, cosim/traffic).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from tracker import metrics, portable
from tracker.initialisation import head_on_guess, velocity_frame
from tracker.msc import cartesian_to_msc
from tracker.records import BearingRecord
from tracker.track import (
    BearingsStart,
    ThesisStart,
    TrackerConfig,
    TrackResult,
    start_state,
    track_batch,
)

from ..scenario import sampling
from ..scenario.sampling import draw
from ..scenario.schema import prior_range_m
from ..sensing import camera, navigation
from ..truth import cpa, environment
from ..truth import jsbsim as jsbsim_truth
from ..truth.kinematic import fly, target_start, unbanked_attitude
from ..truth.maneuvers import schedule
from .folders import file_sha256

STREAMS = ("uav", "target", "sensor", "initial_errors", "sampling", "navigation",
           "turbulence", "detection", "timing", "misalignment", "nav_position", "nav_velocity",
           "traffic", "cameras")


def run_streams(seed_sequence):
    """The run's random streams by name: the children of its (fresh) SeedSequence, in the
    order of STREAMS."""
    return dict(zip(STREAMS, (np.random.default_rng(s) for s in
                              seed_sequence.spawn(len(STREAMS))), strict=True))


def sample_times(scenario):
    rate = scenario["sensor"]["rate_hz"]
    n = int(np.floor(scenario["duration_s"] * rate + 1e-9)) + 1
    return np.arange(n) / rate


@dataclass
class Encounter:
    """One run's truth and measurements on the sample grid (K samples)."""

    t: np.ndarray
    uav_position: np.ndarray  # (K, 3) NED
    uav_velocity: np.ndarray
    uav_attitude: np.ndarray  # (K, 3) roll, pitch, yaw
    target_position: np.ndarray
    target_velocity: np.ndarray
    az: np.ndarray  # camera-frame bearings, NaN where none
    el: np.ndarray
    valid: np.ndarray  # in view
    z_true: np.ndarray  # (K, 6) true MSC state, level frame
    range_error_m: float  # the first track's initial errors (range, target speed)
    speed_error_mps: float
    scenario: dict  # this run's scenario (with its sampled values)
    drawn: dict  # the sampled values, by key
    mounting: np.ndarray  # (3,) camera-to-body roll, pitch, yaw; (K, 3) with cameras: the
    # mounting of the camera each row's bearing is from
    nav_attitude: np.ndarray  # (K, 3) the attitude the tracker is given (with nav errors)
    initial_errors: np.ndarray | None = None  # (MAX_TRACKS, 4) per track: range, speed and
    # two velocity-direction errors (m, m/s, rad), drawn or fixed
    target_attitude: np.ndarray | None = None  # (K, 3), JSBSim truth only
    columns: dict | None = None  # extra per-sample columns (JSBSim: both aircraft's states)
    full_rate: dict | None = None  # JSBSim: both aircraft at 120 Hz
    nav_position: np.ndarray | None = None  # (K, 3) what the tracker is told; None: the truth
    nav_velocity: np.ndarray | None = None
    draws: dict | None = None  # per-run draws of the realism models (misalignment, nav bias,
    # turbulence seeds), by fact name
    realism_columns: dict | None = None  # per-sample values of the camera and navigation
    # error models that are on (capture offsets, in_fov, the navigation the tracker is given)

    def navigation(self):
        """Own-ship position and velocity (K, 3) as the tracker receives them."""
        return (self.uav_position if self.nav_position is None else self.nav_position,
                self.uav_velocity if self.nav_velocity is None else self.nav_velocity)

    def record(self) -> BearingRecord:
        """What the tracker is given: bearings and the own-ship's navigation."""
        pos, vel = self.navigation()
        return BearingRecord(self.t, self.az, self.el, self.valid, pos, vel,
                             self.nav_attitude, self.mounting)


def simulate(scenario, seed_sequence) -> Encounter:
    """Truth (kinematic or JSBSim), camera bearings and navigation of one run."""
    rngs = run_streams(seed_sequence)
    base = scenario
    scenario, drawn = draw(scenario, scenario["sample"], rngs["sampling"])
    scenario = cpa.with_start_geometry(scenario)
    sen, trk = scenario["sensor"], scenario["tracker"]
    t = sample_times(scenario)
    extra, draws = {}, {}
    scenario, flown = intruder_history(scenario, rngs)
    if flown is not None:
        draws.update(flown.facts)
    if sampling.weighted(base):
        draws["weight"] = run_weight(base, scenario, drawn,
                                     None if flown is None else flown.encounter)
    if scenario["truth"] == "jsbsim":
        seeds = environment.turbulence_seeds(scenario["environment"], rngs["turbulence"])
        if seeds is not None:
            draws.update(turbulence_seed_uav=seeds[0], turbulence_seed_target=seeds[1])
        flight = jsbsim_truth.fly(scenario, seeds, None if flown is None else flown.clipped)
        pu, vu, att = flight.uav_position, flight.uav_velocity, flight.uav_attitude
        pt, vt = flight.target_position, flight.target_velocity
        extra = dict(target_attitude=flight.target_attitude, columns=flight.columns,
                     full_rate=flight.full_rate)
        truth_at = _jsbsim_truth_at(flight)  # built only when called
    else:
        (pu, vu, pt, vt, vu_air), truth_at = kinematic_truth(scenario, t, rngs)
        att = unbanked_attitude(vu_air)  # the body points through the air, crabbing in wind
    cam = camera.Cameras.from_sensor(sen)
    shots = cam.draw(len(t), rngs)
    # The image of frame k is taken at t_k + offset_k (within the flight), stamped t_k
    if cam.timed:
        rel_seen, att_seen = truth_at(np.clip(t + shots[0].offsets, t[0], t[-1]))
    else:
        rel_seen, att_seen = pt - pu, att
    draws.update(cam.facts(shots))
    az, el, in_view, valid, which = cam.image(rel_seen, att_seen, shots)
    realism = {}
    if cam.timed:
        realism["capture_offset_s"] = shots[0].offsets
    if cam.detection_modelled:
        realism["in_fov"] = in_view  # in the field of view; valid: and detected
    if len(cam) > 1:
        realism["camera_index"] = which  # the camera each bearing is from
    errors = initial_errors(trk, rngs["initial_errors"])
    nav_attitude = navigation.navigation_attitude(scenario["uav"], att, rngs["navigation"])
    nav_pos, nav_vel, bias = navigation.navigation_position_velocity(
        scenario["uav"], pu, vu, rngs["nav_position"], rngs["nav_velocity"])
    if bias is not None:
        draws.update({f"nav_bias_{a}_m": float(b) for a, b in zip("ned", bias, strict=True)})
    nav = {}
    if any(scenario["uav"][k] > 0 for k in ("nav_position_sigma_m", "nav_velocity_sigma_mps",
                                            "nav_position_bias_sigma_m")):
        nav = dict(nav_position=nav_pos, nav_velocity=nav_vel)
        for j, axis in enumerate(("north", "east", "down")):
            realism[f"nav_{axis}_m"] = nav_pos[:, j]
        for j, axis in enumerate(("north", "east", "down")):
            realism[f"nav_v_{axis}_mps"] = nav_vel[:, j]
    z_true = cartesian_to_msc(np.concatenate([pt - pu, vt - vu], axis=1), portable)
    return Encounter(t, pu, vu, att, pt, vt, az, el, valid, z_true, float(errors[0, 0]),
                     float(errors[0, 1]), scenario, drawn, cam.mounting_of(which), nav_attitude,
                     initial_errors=errors, **extra, **nav, draws=draws,
                     realism_columns=realism or None)


def intruder_history(scenario, rngs):
    """(the run's scenario, its ``intruder_history.FlownIntruder``) for an encounter-model
    run (``geometry.kind = "uncor"``: its encounter from the run's "traffic" stream, the
    intruder's airframe and clipped track); (scenario, None) otherwise."""
    if scenario["geometry"]["kind"] != "uncor":
        return scenario, None
    from .intruder_history import flown_intruder

    return flown_intruder(scenario, rngs["traffic"])


def run_weight(base, scenario, drawn, encounter=None):
    """The run's importance weight: its draws' nominal / proposal density ratio, times the
    encounter's relative speed with ``weight.relative_speed`` (MIT LL's uncorrelated encounter
    weights: encounters happen at a rate proportional to the relative speed). With an
    encounter from the traffic stage (``geometry.kind = "uncor"``): times its miss distances'
    weight and, with ``weight.relative_speed``, its relative speed averaged over the relative
    heading it was drawn with (``cosim.traffic.pairing.Encounter.weight``)."""
    w = sampling.likelihood_ratio(base, drawn)
    if encounter is not None:
        return float(w * encounter.weight(base["weight"]["relative_speed"]))
    if base["weight"]["relative_speed"]:
        w *= cpa.relative_speed(scenario["geometry"])
    return float(w)


# A run draws the errors of this many tracks' starts; a run with more tracks reuses them.
MAX_TRACKS = 32


def initial_errors(trk, rng):
    """Per track start: the errors (range m, target speed m/s, two velocity-direction angles
    rad) of its initial guess. Drawn (``random_initial_errors``) from N(0, sigma) with the
    sigmas ``range_error_m``, ``speed_error_mps`` and P1's ``p1_sigma_direction_deg``, or fixed
    (range and speed; no direction error). The first two draws are the range and speed errors
    of the first track, as the thesis's Monte Carlo draws them."""
    if not trk["random_initial_errors"]:
        out = np.zeros((MAX_TRACKS, 4))
        out[:, 0], out[:, 1] = trk["range_error_m"], trk["speed_error_mps"]
        return out
    sigma = np.array([trk["range_error_m"], trk["speed_error_mps"],
                      np.deg2rad(trk["p1_sigma_direction_deg"]),
                      np.deg2rad(trk["p1_sigma_direction_deg"])])
    return rng.standard_normal((MAX_TRACKS, 4)) * sigma


def kinematic_truth(scenario, t, rngs):
    """Both aircraft the thesis's way: CV/CT kinematics through the air with white-acceleration
    noise, carried by the steady wind. Returns (pu, vu, pt, vt, vu_air) on the grid (ground
    positions and velocities, the UAV's air velocity) and ``truth_at(times)`` -> (relative
    position, UAV attitude) at any times in the flight, exact for the flight through the air
    and the wind, the process noise's (smooth) random walk interpolated."""
    g = scenario["geometry"]
    heading = np.deg2rad(g["uav_heading_deg"])
    wind = environment.wind_ned(scenario["environment"])
    p_uav0 = np.array([0.0, 0.0, -g["altitude_m"]])
    sh, ch = portable.sincos(heading)
    v_uav0 = g["uav_speed_mps"] * np.array([ch, sh, 0.0])
    rel_p0, v_tgt0 = target_start(g["range_m"], np.deg2rad(g["az0_deg"]),
                                  np.deg2rad(g["el0_deg"]), np.deg2rad(g["alpha_deg"]),
                                  np.deg2rad(g["beta_deg"]), g["target_speed_mps"], heading)
    sides = {"uav": (p_uav0, v_uav0), "target": (p_uav0 + rel_p0, v_tgt0)}
    sched = {side: schedule(scenario[side]["maneuvers"]) for side in sides}
    out = {}
    for side, (p0, v0) in sides.items():
        p, v = fly(t, p0, v0, sched[side], scenario[side]["process_noise_mps2"], rngs[side])
        out[side] = (p + wind * t[:, None], v + wind, v)

    def truth_at(times):
        q = np.concatenate([[t[0]], np.sort(times)])
        order = np.argsort(times)
        at = {}
        for side, (p0, v0) in sides.items():
            p, v = fly(q, p0, v0, sched[side])
            p, v = p[1:], v[1:]
            if scenario[side]["process_noise_mps2"] > 0:  # the noise's walk, interpolated
                clean_p, clean_v = fly(t, p0, v0, sched[side])
                noisy_p, noisy_v = out[side][0] - wind * t[:, None], out[side][2]
                p = p + np.column_stack([np.interp(q[1:], t, (noisy_p - clean_p)[:, j])
                                         for j in range(3)])
                v = v + np.column_stack([np.interp(q[1:], t, (noisy_v - clean_v)[:, j])
                                         for j in range(3)])
            back = np.empty_like(order)
            back[order] = np.arange(len(order))
            at[side] = (p[back] + wind * np.asarray(times)[:, None], v[back])
        return at["target"][0] - at["uav"][0], unbanked_attitude(at["uav"][1])

    (pu, vu, vu_air), (pt, vt, _) = out["uav"], out["target"]
    return (pu, vu, pt, vt, vu_air), truth_at


def _jsbsim_truth_at(flight):
    """``truth_at(times)`` -> (relative position, UAV body attitude) between the 120 Hz frames
    of a JSBSim flight: positions by cubic-spline interpolation, the
    attitude by slerp of JSBSim's local-level attitude, turned into the origin's frame with the
    (slowly changing) local-to-origin tilt of the nearest sample."""

    def truth_at(times):
        fr = flight.full_rate
        tf = fr["t"]

        def spline(side):  # 120 Hz frames: a cubic spline is exact to micrometres here
            pos = np.column_stack([fr[f"{side}_{k}_m"] for k in ("north", "east", "down")])
            return CubicSpline(tf, pos, axis=0)

        local = Rotation.from_euler("ZYX", np.column_stack(
            [fr["uav_yaw_rad"], fr["uav_pitch_rad"], fr["uav_roll_rad"]]))
        every = (len(tf) - 1) // max(len(flight.t) - 1, 1)  # frames per sample
        at_samples = Rotation.from_euler("ZYX", flight.uav_attitude[:, ::-1])
        tilt = at_samples * local[::every].inv()  # local level -> origin frame, per sample
        times = np.asarray(times, float)
        k = np.clip(np.rint(times / tf[every]).astype(int), 0, len(flight.t) - 1)
        att = (tilt[k] * Slerp(tf, local)(times)).as_euler("ZYX")[:, ::-1]
        return spline("target")(times) - spline("uav")(times), att

    return truth_at


def process_noise(scenario):
    """The filter's white-acceleration sigma (m/s^2): ``tracker.sigma_q_mps2``, a tracker key
    (default ``tracker.track.DEFAULT_SIGMA_Q_MPS2``). It never follows the simulated world's
    keys (truth, target noise, turbulence): a real tracker is not told them, and a record
    tracked with its scenario must not depend on them."""
    return scenario["tracker"]["sigma_q_mps2"]


def motion_prior(trk):
    """The prior's intruder speed interval (m/s) and climb sigma (m/s) of the tracker keys
    ``trk``: as stated, or (``prior = "uncor"``) from the encounter model's parameter file."""
    if trk["prior"] == "uncor":
        from ..traffic.motion_prior import motion_prior_of_file
        from ..traffic.pairing import model_path

        lo, hi, climb = motion_prior_of_file(model_path(trk["prior_model_file"],
                                                        "tracker.prior_model_file"))
        return (lo, hi), climb
    return tuple(trk["prior_speed_mps"]), trk["prior_climb_mps"]


def input_files(scenario):
    """{key: path} of the files a scenario's runs read beside the scenario itself (the
    encounter model of ``geometry.kind = "uncor"`` and of ``tracker.prior = "uncor"``);
    ScenarioError naming the key where one is not found."""
    from ..traffic.pairing import model_path

    files = {}
    if scenario["geometry"]["kind"] == "uncor":
        files["traffic.model_file"] = model_path(scenario["traffic"]["model_file"])
    if scenario["tracker"]["prior"] == "uncor":
        key = "tracker.prior_model_file"
        files[key] = model_path(scenario["tracker"]["prior_model_file"], key)
    return files


def input_digests(scenario):
    """{key: SHA-256} of ``input_files``: what a batch's identity and its workers check."""
    return {key: file_sha256(path) for key, path in input_files(scenario).items()}


def check_inputs(scenario):
    """The files a scenario's runs read, found before any run flies: ScenarioError naming the
    key (``input_files``)."""
    input_files(scenario)
    tracker_config(scenario)


def tracker_config(scenario) -> TrackerConfig:
    trk, sen = scenario["tracker"], scenario["sensor"]
    models = trk["imm_models"]
    # The filter's bearing noise: the camera's, or a larger one that covers the errors it is
    # not told about (misalignment, time stamps, navigation)
    sigma_az = trk["sigma_bearing_mrad"] or sen["sigma_az_mrad"]
    sigma_el = trk["sigma_bearing_mrad"] or sen["sigma_el_mrad"]
    speeds, climb = motion_prior(trk)
    return TrackerConfig(
        filter=trk["filter"], sigma_az_rad=sigma_az * 1e-3,
        sigma_el_rad=sigma_el * 1e-3, sigma_q=process_noise(scenario),
        p_init=trk["p_init"], sigma_range_m=trk["p1_sigma_range_m"],
        sigma_speed_mps=trk["p1_sigma_speed_mps"],
        sigma_direction_rad=float(np.deg2rad(trk["p1_sigma_direction_deg"])),
        imm_models=models if models == "thesis" else tuple(np.deg2rad(models)),
        imm_sojourn_s=(trk["imm_sojourn_s"] if np.isscalar(trk["imm_sojourn_s"])
                       else tuple(trk["imm_sojourn_s"])),
        imm_cv_sojourn_s=trk["imm_cv_sojourn_s"],
        imm_turn_sigma_q=(None if trk["imm_turn_noise_mps2"] == "auto"
                          else trk["imm_turn_noise_mps2"]),
        omega_max_rad_s=float(np.deg2rad(trk["omega_max_dps"])), likelihood=trk["likelihood"],
        joseph=trk["joseph"], range_rule=trk["range_rule"], health=trk["health"],
        health_nis_window=trk["health_nis_window"],
        health_nis_probability=trk["health_nis_probability"],
        health_range_clips=trk["health_range_clips"],
        prior_range_m=prior_range_m(scenario), prior_speed_mps=speeds,
        prior_climb_sigma_mps=climb, mixture_ranges=trk["mixture_ranges"],
        mixture_headings=trk["mixture_headings"], mixture_speeds=trk["mixture_speeds"],
        mixture_prune_weight=trk["mixture_prune_weight"],
        mixture_shared_noise=trk["mixture_shared_noise"],
        restart_buffer_s=trk["restart_buffer_s"],
        bearing_bias_sigma_rad=trk["bearing_bias_mrad"] * 1e-3,
    )


def initial_guess(enc: Encounter):
    """The thesis's guessed range and closing speed (section 5.1.1): the initial range plus
    this run's error, and the head-on closing speed (UAV + target speeds) plus its error."""
    g = enc.scenario["geometry"]
    r = g["range_m"] + enc.range_error_m
    if r <= 0:
        raise ValueError(f"initial range guess {r:g} m is not positive "
                         f"(range_m {g['range_m']:g} + error {enc.range_error_m:g})")
    return r, g["uav_speed_mps"] + g["target_speed_mps"] + enc.speed_error_mps


class TruthStart:
    """The simulator's track starts: at each start the true relative state plus that track's
    errors (``Encounter.initial_errors``): range along the line of sight, target speed along
    its velocity, two velocity-direction angles across it; the angles are the bearing's. With
    ``head_on`` the target is guessed flying straight at the UAV instead (its true speed plus
    the speed error), as a real start would. P0 is P1 at the guess (or P2).

    The guessed range is kept above a tenth of the true one (a range error drawn for a 3 km
    detection can exceed the range of a target re-acquired close in)."""

    update_first_bearing = False

    def __init__(self, encounters, cfg: TrackerConfig, head_on=False):
        self.cfg, self.head_on = cfg, head_on
        self.x_true = np.stack([np.concatenate([e.target_position - e.uav_position,
                                                e.target_velocity - e.uav_velocity], axis=1)
                                for e in encounters])
        self.v_target = np.stack([e.target_velocity for e in encounters])
        self.errors = np.stack([e.initial_errors for e in encounters])
        self.count = np.zeros(len(encounters), int)

    def __call__(self, sel, k, y, R, own_velocity, previous):
        from tracker.msc import los_basis

        err = self.errors[sel, self.count[sel] % MAX_TRACKS]
        self.count[sel] += 1
        x = self.x_true[sel, k]
        r_true = np.linalg.norm(x[:, :3], axis=1)
        u = x[:, :3] / r_true[:, None]
        r = np.maximum(r_true + err[:, 0], 0.1 * r_true)
        vt = self.v_target[sel, k]
        speed = np.linalg.norm(vt, axis=1)
        if self.head_on:
            u_meas, _, _ = los_basis(y[:, 0], y[:, 1])
            closing = speed + err[:, 1] + np.sum(u_meas * own_velocity, axis=1)
            guess = head_on_guess(y[:, 0], y[:, 1], r, closing, own_velocity)
        else:
            _, w, e1, e2 = velocity_frame(vt, -u)
            vt_guess = vt + err[:, 1:2] * w + speed[:, None] * (err[:, 2:3] * e1
                                                               + err[:, 3:4] * e2)
            guess = np.concatenate([r[:, None] * u, vt_guess - own_velocity], axis=1)
        return start_state(guess, y), self.cfg.prior(guess, own_velocity, R)


def track_start(scenario, encounters, cfg: TrackerConfig):
    """The start of ``tracker.initial_guess``: "bearings" (the default: from the bearing alone,
    the bearings-only prior as a Gaussian mixture, no truth), or an oracle start for studies:
    "truth" (the true state plus the run's errors), "head-on" (a target flying straight at the
    UAV from the true range and speed plus errors) or "thesis" (section 5.1.1: the scenario's
    initial range and head-on closing speed, zero line-of-sight rates, P1 in closed form at the
    truth or the guess, the first bearing used twice)."""
    trk = scenario["tracker"]
    if trk["initial_guess"] == "bearings":
        return BearingsStart(cfg.bearings_prior(), cfg.mixture_cells())
    if trk["initial_guess"] in ("truth", "head-on"):
        return TruthStart(encounters, cfg, head_on=trk["initial_guess"] == "head-on")
    n = len(encounters)
    ranges, closing, P0 = np.empty(n), np.empty(n), np.empty((n, 6, 6))
    for i, enc in enumerate(encounters):
        g = enc.scenario["geometry"]
        truth_speed = g["uav_speed_mps"] + g["target_speed_mps"]
        ranges[i], closing[i] = initial_guess(enc)
        # P1 at the nominal (true) geometry as the thesis does, or at this run's guess; its
        # range-rate term with the closing speed (right) or the target speed (the thesis's).
        at_truth = trk["p1_geometry"] == "truth"
        vc = truth_speed if at_truth else closing[i]
        if trk["p1_speed_term"] == "target":
            vc = g["target_speed_mps"]
        P0[i] = cfg.initial_covariance(g["range_m"] if at_truth else ranges[i], vc,
                                       g["target_speed_mps"])
    return ThesisStart(ranges, closing, P0)


def track(scenario, encounters) -> TrackResult:
    """Track a list of encounters on the scenario's grid together (one tracker set-up; each
    run's starts are its own)."""
    cfg = tracker_config(scenario)
    n = len(encounters)
    t = encounters[0].t
    y = np.empty((n, len(t), 2))
    R = np.empty((n, len(t), 2, 2))
    for i, enc in enumerate(encounters):
        y[i], R[i] = enc.record().level_bearings(cfg.sigma_az_rad, cfg.sigma_el_rad)
    nav = [e.navigation() for e in encounters]  # with navigation errors
    pos = np.stack([p for p, _ in nav])
    vel = np.stack([v for _, v in nav])
    return track_batch(t, y, R, pos, vel, cfg, start=track_start(scenario, encounters, cfg))


def geometry_facts(enc: Encounter):
    """Closest approach, miss vector in the UAV's heading frame, the horizontal closest
    approach flown (and designed, for ``geometry.kind = "cpa"``), view exits, and this run's
    draws of the realism models."""
    rel = enc.target_position - enc.uav_position
    d = np.linalg.norm(rel, axis=1)
    k = int(np.argmin(d))
    h = np.arctan2(enc.uav_velocity[k, 1], enc.uav_velocity[k, 0])
    fwd = rel[k, 0] * np.cos(h) + rel[k, 1] * np.sin(h)
    right = -rel[k, 0] * np.sin(h) + rel[k, 1] * np.cos(h)
    exits = np.flatnonzero(enc.valid[:-1] & ~enc.valid[1:]) + 1
    return {
        "closest_approach_s": float(enc.t[k]),
        "miss_distance_m": float(d[k]),
        "miss_forward_m": float(fwd),
        "miss_right_m": float(right),
        "miss_down_m": float(rel[k, 2]),
        "leaves_view_s": float(enc.t[exits[0]]) if exits.size else None,
        "bearings": int(enc.valid.sum()),
        **_cpa_facts(enc),
        **(enc.draws or {}),
    }


def _cpa_facts(enc):
    flown = cpa.achieved(enc.t, enc.uav_position, enc.uav_velocity, enc.target_position,
                         enc.target_velocity)
    out = dict(flown)
    g = enc.scenario["geometry"]
    if g["kind"] == "cpa":
        out.update(design_t_cpa_s=g["t_cpa_s"], design_hmd_m=g["hmd_m"],
                   design_vmd_m=g["vmd_m"])
    return out


AXES = ("north", "east", "down")
# The navigation the tracker was given, under record.parquet's names (its own-ship columns).
RECORD_NAMES = {**{f"nav_{a}_m": f"{a}_m" for a in AXES},
                **{f"nav_v_{a}_mps": f"v{a[0]}_mps" for a in AXES}}


def run_table_columns(enc: Encounter, res: TrackResult, i: int, nees_row):
    """Per-sample columns of run i: truth, bearing, estimate, sigma, model probabilities, in
    the run tables' vocabulary (docs/tables.md): a tracker's estimate ends ``_est`` before its
    unit and the truth of a quantity only ever estimated ``_true`` (``z1_est``, ``z1_true``);
    the aircraft's flown states are ``uav_*`` and ``target_*``; the bearings and the own-ship
    navigation the tracker was given carry record.parquet's names (``az_rad``, ``valid``,
    ``north_m``, ``vn_mps``)."""
    cols = {"t_s": enc.t}
    for j in range(6):
        cols[f"z{j + 1}_true"] = enc.z_true[:, j]
    for j, axis in enumerate(AXES):
        cols[f"uav_{axis}_m"] = enc.uav_position[:, j]
        cols[f"target_{axis}_m"] = enc.target_position[:, j]
    if not enc.columns:  # JSBSim truth brings its own attitude columns
        cols["uav_yaw_rad"] = enc.uav_attitude[:, 2]
    cols["az_rad"], cols["el_rad"], cols["valid"] = enc.az, enc.el, enc.valid
    if enc.realism_columns:
        cols.update({RECORD_NAMES.get(k, k): v for k, v in enc.realism_columns.items()})
    cols["live"], cols["updated"] = res.live[i], res.updated[i]
    cols["track_id"] = res.track_id[i]
    for j in range(6):
        cols[f"z{j + 1}_est"] = res.z[i, :, j]
    for j in range(6):
        cols[f"sigma_z{j + 1}"] = np.sqrt(res.P[i, :, j, j])
    cols["rrel"] = metrics.relative_range_error(res.z[i], enc.z_true)
    cols["ttg_true_s"] = metrics.time_to_go(enc.z_true)
    cols["ttg_est_s"] = metrics.time_to_go(res.z[i])
    cols["nees"], cols["nis"] = nees_row, res.nis[i]
    for j in range(res.model_probabilities.shape[2]):
        cols[f"mu{j + 1}"] = res.model_probabilities[i, :, j]
    if enc.columns:
        cols.update(enc.columns)
        # Attitude in the origin's NED frame, as the recording and the tracker use it; JSBSim's
        # own Euler angles (relative to the local level where each aircraft is, up to 0.5 mrad
        # apart 3 km away: what the autopilot flies) keep their values as *_local_level_rad.
        for side, att in (("uav", enc.uav_attitude), ("target", enc.target_attitude)):
            for j, angle in enumerate(("roll", "pitch", "yaw")):
                key = f"{side}_{angle}_rad"
                if key in cols and att is not None:
                    cols[f"{side}_{angle}_local_level_rad"] = cols[key]
                    cols[key] = att[:, j]
    return cols
