"""The closed loop: at every camera frame bearings, tracker, DAA, guidance, then the UAV's
autopilot, for a chunk of runs at once.

Per frame k, for every run of the chunk: the camera's image of frame k (taken at t_k plus its
capture offset) gives the bearing; the tracker (``tracker.track.TrackLoop``, all runs together)
updates; the DAA assesses the track; the avoidance logic (``tracker.avoid.Avoidance``) turns
the alert into a turn-rate command; the command reaches the UAV's autopilot one frame later
(from t_k+1: the image has to be processed first, which is also what makes the camera's capture
offsets honest: when image k is processed the UAV has been flown to t_k+1 and no further).
JSBSim truth flies each run's UAV in its own FDM between frames, the command through our
autopilot's turn-rate input; kinematic truth turns at the command with a first-order roll-in
(``cosim.truth.kinematic.CommandedTurnFlight``). The intruder is non-cooperative: it flies its
own plan and is flown ahead.

Arms (``ARMS``): ``unmitigated`` runs the same loop with the guidance off (the nominal flights
of a risk ratio); ``tracker`` acts on the product's track; ``oracle`` acts on the true relative
state taken as the estimate (a near-zero covariance): what this guidance does with perfect
knowledge (an oracle study: its arm says so in every output); ``sensor-oracle`` acts on the true
state only from the camera's first detection and only while the camera sees the intruder,
coasting straight on the last one seen otherwise (``SensorOracle``: what the camera's coverage
allows, an oracle study too). The mitigated arms avoid
as the scenario's ``daa.avoid`` says ("off": they fly as the unmitigated one). Every arm draws
from the run's streams exactly as ``engine.simulate`` does, so the arms fly the same turbulence
and see the same camera and navigation noise; until its first command a run's flight is the
same in every arm, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracker import daa
from tracker.avoid import Avoidance, AvoidConfig
from tracker.msc import cartesian_to_msc
from tracker.track import TrackLoop

from ..scenario import sampling
from ..scenario.sampling import draw
from ..sensing import camera
from ..truth import cpa, environment
from ..truth import jsbsim as jsbsim_truth
from ..truth.kinematic import CommandedTurnFlight, fly, target_start, unbanked_attitude
from ..truth.maneuvers import planned_heading_offset, schedule
from . import engine, risk
from .errors import exception_text

ARMS = ("unmitigated", "tracker", "sensor-oracle", "oracle")
ORACLE_ARMS = ("sensor-oracle", "oracle")  # arms that act on the truth, not on the track
# The oracle's covariance: relative standard deviations of 1/r and range rate, and angle and
# angle-rate sigmas, small enough that its probabilities are the truth's indicators.
ORACLE_SIGMAS = (1e-4, 1e-7, 1e-7, 1e-4, 1e-8, 1e-8)


def avoid_config(scenario) -> AvoidConfig:
    """The guidance's settings from the scenario's ``daa`` keys; what the own-ship knows of
    its own airframe (its bank limit, the escalation's turn rate unless a key sets it, and its
    altitude law's gain) from its aircraft type."""
    from ..truth.aircraft import AIRCRAFT_TYPES, FT

    d = scenario["daa"]
    gains = AIRCRAFT_TYPES[scenario["uav"]["aircraft"]].gains
    max_rate = d["avoid_max_turn_rate_dps"]
    return AvoidConfig(turn_rate_dps=d["avoid_turn_rate_dps"],
                       max_turn_rate_dps=None if max_rate == "airframe" else max_rate,
                       bank_limit_deg=math.degrees(gains.bank_limit_rad),
                       escalate_probability=d["escalate_probability"],
                       alert_probability=d["alert_probability"],
                       # at most what the airframe's climb-rate limit lets it fly
                       vertical_speed_mps=min(d["avoid_vertical_speed_mps"],
                                              gains.climb_rate_limit_fps * FT),
                       altitude_change_m=d["avoid_altitude_change_m"],
                       altitude_gain=gains.altitude_k,
                       recovery_factor=d["recovery_factor"],
                       clear_probability=d["clear_probability"],
                       clear_confirm_s=d["clear_confirm_s"], lost_track=d["lost_track"],
                       well_clear=d["well_clear"], lookahead_s=d["lookahead_s"],
                       samples=d["samples"])


def oracle_estimate(x_true):
    """The true relative states (N, 6) as MSC estimates with the oracle's covariance."""
    z = cartesian_to_msc(x_true)
    scale = np.abs(z) * np.array([1, 0, 0, 1, 0, 0]) + np.array([0, 1, 1, 0, 1, 1])
    s = np.asarray(ORACLE_SIGMAS) * np.where(scale > 0, scale, 1e-12)
    P = np.zeros(z.shape + (6,))
    P[:, _DIAGONAL, _DIAGONAL] = s * s
    return z, P


_DIAGONAL = np.arange(6)


class SensorOracle:
    """The sensor-oracle's knowledge of the intruder, frame by frame: nothing before the
    camera's first detection; the true relative state at each frame with a bearing; between
    them, the last one seen coasted on a straight line (its relative velocity held)."""

    def __init__(self, n):
        self.x = np.full((n, 6), np.nan)  # the last true state seen
        self.t = np.full(n, np.nan)  # when

    def frame(self, t_k, x_true_k, seen_k):
        """The estimate (N, 6) of frame k (NaN where nothing was seen yet) and its live (N,)."""
        self.x[seen_k], self.t[seen_k] = x_true_k[seen_k], t_k
        x = self.x.copy()
        x[:, :3] += (t_k - self.t)[:, None] * self.x[:, 3:]
        return x, np.isfinite(self.t)


# ------------------------------------------------------------------ one run's draws


@dataclass
class RunDraws:
    """What ``engine.simulate`` draws for a run, drawn the same way, used frame by frame."""

    scenario: dict
    drawn: dict
    draws: dict
    turbulence_seeds: tuple | None
    camera: camera.Cameras  # the run's cameras
    shots: list  # and what each drew (camera.CameraDraws)
    errors: np.ndarray  # (MAX_TRACKS, 4)
    nav_att_noise: np.ndarray | float
    nav_bias_att: np.ndarray
    unit_bias: np.ndarray
    unit_position: np.ndarray
    unit_velocity: np.ndarray
    uav_noise: np.ndarray | None  # kinematic truth: the process noise's standard draws
    target_noise: np.ndarray | None
    history: object = None  # an encounter-model intruder's airframe and clipped track


def run_draws(base, seed_sequence, n):
    rngs = dict(zip(engine.STREAMS, (np.random.default_rng(s) for s in
                                     seed_sequence.spawn(len(engine.STREAMS))), strict=True))
    scenario, drawn = draw(base, base["sample"], rngs["sampling"])
    scenario = cpa.with_start_geometry(scenario)
    sen, uav = scenario["sensor"], scenario["uav"]
    draws = {}
    scenario, flown = engine.intruder_history(scenario, rngs)
    if flown is not None:
        draws.update(flown.facts)
    if sampling.weighted(base):
        draws["weight"] = engine.run_weight(base, scenario, drawn,
                                            None if flown is None else flown.encounter)
    seeds, noise = None, {}
    if scenario["truth"] == "jsbsim":
        seeds = environment.turbulence_seeds(scenario["environment"], rngs["turbulence"])
        if seeds is not None:
            draws.update(turbulence_seed_uav=seeds[0], turbulence_seed_target=seeds[1])
    else:
        for side in ("uav", "target"):  # as kinematic.fly draws them
            noise[side] = (rngs[side].standard_normal((n - 1, 2, 3))
                           if scenario[side]["process_noise_mps2"] > 0 and n > 1 else None)
    cam = camera.Cameras.from_sensor(sen)
    shots = cam.draw(n, rngs)
    draws.update(cam.facts(shots))
    errors = engine.initial_errors(scenario["tracker"], rngs["initial_errors"])
    sigma_att = 1e-3 * uav["nav_attitude_noise_mrad"]
    att_noise = rngs["navigation"].normal(0.0, sigma_att, (n, 3)) if sigma_att > 0 else 0.0
    bias_att = 1e-3 * np.array([uav["nav_roll_bias_mrad"], uav["nav_pitch_bias_mrad"],
                                uav["nav_yaw_bias_mrad"]])
    unit_bias = rngs["nav_position"].standard_normal(3)
    unit_position = rngs["nav_position"].standard_normal((n, 3))
    unit_velocity = rngs["nav_velocity"].standard_normal((n, 3))
    if uav["nav_position_bias_sigma_m"] > 0:
        draws.update({f"nav_bias_{a}_m": float(b) for a, b in zip(
            "ned", uav["nav_position_bias_sigma_m"] * unit_bias, strict=True)})
    return RunDraws(scenario, drawn, draws, seeds, cam, shots, errors, att_noise, bias_att,
                    unit_bias, unit_position, unit_velocity, noise.get("uav"),
                    noise.get("target"), None if flown is None else flown.clipped)


# ------------------------------------------------------------------ truth, flown frame by frame


class _KinematicRun:
    """Kinematic truth of one run in the loop: the intruder and the process noise's walks
    computed ahead, the UAV through the air by ``CommandedTurnFlight``."""

    def __init__(self, d: RunDraws, t):
        sc = d.scenario
        g = sc["geometry"]
        heading = np.deg2rad(g["uav_heading_deg"])
        self.wind = environment.wind_ned(sc["environment"])
        p_uav0 = np.array([0.0, 0.0, -g["altitude_m"]])
        v_uav0 = g["uav_speed_mps"] * np.array([np.cos(heading), np.sin(heading), 0.0])
        rel_p0, v_tgt0 = target_start(g["range_m"], np.deg2rad(g["az0_deg"]),
                                      np.deg2rad(g["el0_deg"]), np.deg2rad(g["alpha_deg"]),
                                      np.deg2rad(g["beta_deg"]), g["target_speed_mps"], heading)
        self.t = t
        self.sched = {s: schedule(sc[s]["maneuvers"]) for s in ("uav", "target")}
        from ..truth.aircraft import AIRCRAFT_TYPES

        self.uav = CommandedTurnFlight(t, p_uav0, v_uav0, self.sched["uav"],
                                       AIRCRAFT_TYPES[sc["uav"]["aircraft"]].gains.altitude_k)
        # The same walks as kinematic.fly adds (the same draws)
        self.walk = {}
        for side, units in (("uav", d.uav_noise), ("target", d.target_noise)):
            self.walk[side] = _noise_walk(t, sc[side]["process_noise_mps2"], units)
        pt, vt = fly(t, p_uav0 + rel_p0, v_tgt0, self.sched["target"])
        self.target_p0, self.target_v0 = p_uav0 + rel_p0, v_tgt0
        self.pt = pt + self.walk["target"][0] + self.wind * t[:, None]
        self.vt = vt + self.walk["target"][1] + self.wind
        self.noise_sigma = {s: sc[s]["process_noise_mps2"] for s in ("uav", "target")}
        self.k_flown = 0
        # The plan's samples, all at once (a sample on the plan is the same bits row by row)
        pn, vn = self.walk["uav"]
        v_air = self.uav.plan_v + vn
        self.plan = (self.uav.plan_p + pn + self.wind * t[:, None], v_air + self.wind,
                     unbanked_attitude(v_air))

    def advance(self, k, rate, vertical=None):
        """Fly the UAV's interval [t_k, t_k+1] at ``rate`` (None: its plan) and ``vertical``
        ((speed, height above the plan's altitude), None: its plan)."""
        self.uav.advance(k, np.nan if rate is None else rate, vertical)

    def uav_at(self, k):
        if self.uav.switch is None or k <= self.uav.switch:
            return self.plan[0][k], self.plan[1][k], self.plan[2][k]
        p, v = self.uav.sample(k)
        pn, vn = self.walk["uav"]
        v_air = v + vn[k]
        return (p + pn[k] + self.wind * self.t[k], v_air + self.wind,
                unbanked_attitude(v_air[None])[0])

    def relative_at(self, times, k):
        """As ``engine.kinematic_truth``'s truth_at: exact flight, the walks interpolated."""
        times = np.asarray(times, float)
        p, v = self.uav.at(times)
        if self.noise_sigma["uav"] > 0:
            pn, vn = self.walk["uav"]
            p = p + np.column_stack([np.interp(times, self.t, pn[:, j]) for j in range(3)])
            v = v + np.column_stack([np.interp(times, self.t, vn[:, j]) for j in range(3)])
        q = np.concatenate([[self.t[0]], np.sort(times)])
        order = np.argsort(times)
        ptq, _ = fly(q, self.target_p0, self.target_v0, self.sched["target"])
        ptq = ptq[1:]
        if self.noise_sigma["target"] > 0:
            wp = self.walk["target"][0]
            ptq = ptq + np.column_stack([np.interp(q[1:], self.t, wp[:, j]) for j in range(3)])
        back = np.empty_like(order)
        back[order] = np.arange(len(order))
        rel = ptq[back] - p  # the wind moves both alike
        return rel, unbanked_attitude(v)


def _noise_walk(t, sigma, units):
    """The white-acceleration walk (positions, velocities (K, 3)) of ``kinematic.fly``."""
    zero = np.zeros((len(t), 3))
    if sigma <= 0.0 or units is None:
        return zero, zero
    from tracker.motion import process_noise

    dt = t[1] - t[0]
    chol = np.linalg.cholesky(process_noise(dt, sigma)[[0, 3]][:, [0, 3]])
    draws = np.einsum("ij,kjl->kil", chol, units)
    vn = np.concatenate([np.zeros((1, 3)), np.cumsum(draws[:, 1], axis=0)])
    pn = np.concatenate([np.zeros((1, 3)), np.cumsum(dt * vn[:-1] + draws[:, 0], axis=0)])
    return pn, vn


class _JsbsimRun:
    def __init__(self, d: RunDraws, t):
        self.flight = jsbsim_truth.ClosedLoopFlight(d.scenario, d.turbulence_seeds, d.history)
        self.pt, self.vt = self.flight.target_at_samples()

    def advance(self, k, rate, vertical=None):
        self.flight.advance(k + 1, rate, vertical)

    def uav_at(self, k):
        return self.flight.uav_at(k)

    def relative_at(self, times, k):
        return self.flight.relative_at(times, k)


# ------------------------------------------------------------------ the loop


class _LoopStart(engine.TruthStart):
    """The simulator's start (``engine.TruthStart``) reading the truth the loop has flown."""

    def __init__(self, x_true, v_target, errors, cfg, head_on=False):
        self.cfg, self.head_on = cfg, head_on
        self.x_true, self.v_target, self.errors = x_true, v_target, errors
        self.count = np.zeros(len(errors), int)


@dataclass
class LoopResult:
    runs: list
    encounters: list
    track: object  # TrackResult
    acted_p_lowc: np.ndarray | None  # (N, K) the p_lowc the loop evaluated (NaN where no
    # alert depended on it: daa.FrameAlerts); None without guidance (nothing acted on it)
    alert: np.ndarray | None  # (N, K) its confirmed alerts (None without guidance)
    estimate: tuple  # (z, P, live, components) the DAA read: the track's, or the oracle's
    facts: list  # per run: avoidance facts
    columns: list  # per run: per-sample avoidance columns
    failed: dict
    defined: np.ndarray | None = None  # (N, K) where p_lowc is defined (the guidance's live)
    config: object = None  # the daa.DaaConfig

    @property
    def p_lowc(self):
        """(N, K) p_lowc of every frame of ``estimate`` (``daa.assess``, computed on first use),
        the values the loop evaluated at its frames."""
        if not hasattr(self, "_p_lowc"):
            z, P, live, comps = self.estimate
            t = self.encounters[0].t
            self._p_lowc = daa.assess(t, z, P, live, self.config, comps).p_lowc
        return self._p_lowc

    def check_daa(self, assessed):
        """The outputs' DAA (``daa.assess`` of ``estimate``, every frame at once) is the one the
        loop acted on: the same alerts, p_lowc defined at the same frames, and at every frame
        the loop evaluated the same p_lowc bits (the kernel depends only on each state). A
        loop without guidance acted on none."""
        if self.acted_p_lowc is None:
            return
        acted = np.isfinite(self.acted_p_lowc)
        if not (np.array_equal(assessed.alert, self.alert)
                and np.array_equal(np.isfinite(assessed.p_lowc), self.defined)
                and np.array_equal(assessed.p_lowc[acted], self.acted_p_lowc[acted])):
            raise RuntimeError("the DAA of the whole run differs from the frames' (a kernel "
                               "that depends on its batch)")


def fly_chunk(scenario, seeds, runs, arm="tracker", heartbeat=None):
    """The closed loop for runs (their SeedSequences ``seeds``) of ``scenario``; returns a
    ``LoopResult`` (runs that failed are in ``failed``, run -> reason).
    ``heartbeat()`` is called after each run's start and each frame (a hung worker's test).

    A run that fails fails alone: at its start (its draws, its aircraft's trim) it is left out;
    an exception in the frame loop, which steps every run together, sends each run through the
    loop alone to find the ones that raise it, and the others are flown together again. The
    tracker steps a chunk's runs on its batch path however many of them are left (a chunk of
    one planned run on its compiled path), so the others' numbers are bit for bit those they
    have in the chunk."""
    beat = heartbeat or _no_beat
    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}, not {arm!r}")
    # A SeedSequence spawns its children once: every flight of a run draws from its own copy
    keys = [(s.entropy, s.spawn_key, s.pool_size) for s in seeds]

    def fresh(j):
        entropy, spawn_key, pool_size = keys[j]
        return np.random.SeedSequence(entropy, spawn_key=spawn_key, pool_size=pool_size)

    batched = len(runs) > 1
    failed, pending = {}, list(range(len(runs)))
    while True:
        try:
            result = _fly(scenario, [runs[j] for j in pending], [fresh(j) for j in pending],
                          arm, beat, batched)
            result.failed = dict(sorted({**failed, **result.failed}.items()))
            return result
        except Exception as exc:  # noqa: BLE001 - find the runs whose failure it is
            if len(pending) == 1:
                failed[runs[pending[0]]] = exception_text(exc)
                return LoopResult([], [], None, None, None, None, [], [],
                                  dict(sorted(failed.items())))
            survivors = []
            for j in pending:
                try:
                    alone = _fly(scenario, [runs[j]], [fresh(j)], arm, beat, batched)
                except Exception as why:  # noqa: BLE001 - a run's failure is data
                    failed[runs[j]] = exception_text(why)
                    continue
                if alone.failed:
                    failed.update(alone.failed)
                else:
                    survivors.append(j)
            if len(survivors) == len(pending):
                raise  # every run flies alone: the chunk fails only together
            pending = survivors
            if not pending:
                return LoopResult([], [], None, None, None, None, [], [],
                                  dict(sorted(failed.items())))


def _fly(scenario, runs, seeds, arm, beat, batched):
    """The runs' starts, then the loop of those that started."""
    t = engine.sample_times(scenario)
    n_k = len(t)
    failed, ok, draws_, truths = {}, [], [], []
    try:
        for r, seq in zip(runs, seeds, strict=True):
            try:
                d = run_draws(scenario, seq, n_k)
                truth = (_JsbsimRun(d, t) if d.scenario["truth"] == "jsbsim"
                         else _KinematicRun(d, t))
            except Exception as exc:  # noqa: BLE001 - a run's failure is data
                failed[r] = exception_text(exc)
                continue
            ok.append(r)
            draws_.append(d)
            truths.append(truth)
            beat()
        if not ok:
            return LoopResult([], [], None, None, None, None, [], [], failed)
        return _loop(scenario, t, ok, draws_, truths, arm, failed, beat, batched)
    finally:
        for tr in truths:
            if isinstance(tr, _JsbsimRun):
                tr.flight.close()


def _no_beat():
    pass




def level_rows(az, el, valid, attitude, cam_to_body, sigma_az, sigma_el):
    """``tracker.records.level_bearings`` of one frame's rows (a run each), the nominal
    camera-to-body rotations (N, 3, 3) given as matrices (the same bits as a whole record's
    rows)."""
    from tracker.frames_compiled import level_rows as rows

    return rows(az, el, valid, attitude, cam_to_body, float(sigma_az), float(sigma_el))


def _loop(scenario, t, runs, draws_, truths, arm, failed, beat, batched=False):
    n, n_k = len(runs), len(t)
    cfg = engine.tracker_config(scenario)
    cam = camera.CamerasRows([d.camera for d in draws_], [d.shots for d in draws_])
    pu, vu, att = np.zeros((n, n_k, 3)), np.zeros((n, n_k, 3)), np.zeros((n, n_k, 3))
    pt = np.stack([tr.pt for tr in truths])
    vt = np.stack([tr.vt for tr in truths])
    x_true = np.full((n, n_k, 6), np.nan)
    oracle_z = np.full((n, n_k, 6), np.nan) if arm in ORACLE_ARMS else None
    oracle_P = np.full((n, n_k, 6, 6), np.nan) if arm in ORACLE_ARMS else None
    oracle_live = np.ones((n, n_k), bool)
    sensed = SensorOracle(n) if arm == "sensor-oracle" else None
    az, el = np.full((n, n_k), np.nan), np.full((n, n_k), np.nan)
    valid, in_fov = np.zeros((n, n_k), bool), np.zeros((n, n_k), bool)
    which = np.zeros((n, n_k), int)  # the camera each bearing is from
    nav = _Navigation(draws_, n_k)
    nav_att = np.zeros((n, n_k, 3))
    nav_pos, nav_vel = np.zeros((n, n_k, 3)), np.zeros((n, n_k, 3))
    errors = np.stack([d.errors for d in draws_])
    trk = scenario["tracker"]
    if trk["initial_guess"] in ("truth", "head-on"):  # the oracle starts of studies
        start = _LoopStart(x_true, vt, errors, cfg, head_on=trk["initial_guess"] == "head-on")
    else:  # the bearings alone (the product's), or the thesis's guess
        start = engine.track_start(scenario, [_GuessRun(d) for d in draws_], cfg)
    loop = TrackLoop(t, cfg, n, start, single_run=False if batched else None)
    dcfg = risk.config(scenario)
    # A mitigated arm avoids as its scenario says (daa.avoid "off": it flies unmitigated)
    avoids = arm != "unmitigated" and scenario["daa"]["avoid"] == "turn"
    av = Avoidance(n, avoid_config(scenario)) if avoids else None
    planned_offset = np.stack([planned_heading_offset(d.scenario, t) for d in draws_])
    timed = [i for i, d in enumerate(draws_) if d.camera.timed]
    offsets_s = [d.shots[0].offsets.tolist() for d in draws_]
    t_s = t.tolist()
    # The alert rule, p_lowc where an alert needs it: only where a guidance acts on alerts
    # (unmitigated, the outputs' DAA after the run is all there is)
    rule = daa.FrameAlerts(n, dcfg) if av is not None else None
    defined = np.zeros((n, n_k), bool)
    alert = np.zeros((n, n_k), bool)
    commands = np.full((n, n_k), np.nan)
    vertical_cmd = np.full((n, n_k, 2), np.nan)  # the guidance's vertical speed and height
    modes = np.zeros((n, n_k), int)
    ret_band = np.full((n, n_k), np.nan)
    psi0 = None
    no_weights = np.zeros((n, 1))
    if n_k > 1:
        for tr in truths:
            tr.advance(0, None)  # [t0, t1] on the plan: frame 0's command comes at t1
    for k in range(n_k):
        beat()
        for i, tr in enumerate(truths):
            pu[i, k], vu[i, k], att[i, k] = tr.uav_at(k)
        x_true[:, k, :3] = pt[:, k] - pu[:, k]
        x_true[:, k, 3:] = vt[:, k] - vu[:, k]
        rel_seen, att_seen = x_true[:, k, :3].copy(), att[:, k].copy()
        for i in timed:  # the image was taken at t_k + offset: the truth flown to t_k+1
            last = min(k + 1, n_k - 1)
            when = min(max(t_s[k] + offsets_s[i][k], t_s[0]), t_s[last])
            r_i, a_i = truths[i].relative_at(np.array([when]), last)
            rel_seen[i], att_seen[i] = r_i[0], a_i[0]
        az[:, k], el[:, k], in_fov[:, k], valid[:, k], which[:, k], nominal = cam.image(
            k, rel_seen, att_seen)
        nav_att[:, k], nav_pos[:, k], nav_vel[:, k] = nav.frame(k, att[:, k], pu[:, k],
                                                                vu[:, k])
        y_k, R_k = level_rows(az[:, k], el[:, k], valid[:, k], nav_att[:, k], nominal,
                              cfg.sigma_az_rad, cfg.sigma_el_rad)
        loop.step(y_k, R_k, nav_pos[:, k], nav_vel[:, k])
        rows = None
        if arm in ORACLE_ARMS:
            x_k, live_k = (x_true[:, k], np.ones(n, bool)) if sensed is None else \
                sensed.frame(t[k], x_true[:, k], valid[:, k])
            with np.errstate(invalid="ignore"):
                z_k, P_k = oracle_estimate(x_k)
            oracle_z[:, k], oracle_P[:, k], oracle_live[:, k] = z_k, P_k, live_k
            logw_k, zc_k, Pc_k = no_weights, z_k[:, None], P_k[:, None]
        else:
            z_k, P_k, live_k = loop.z, loop.P, loop.live
            logw_k, zc_k, Pc_k = no_weights, z_k[:, None], P_k[:, None]
            if hasattr(loop.filt, "components"):  # a mixture track: its components
                rows = loop.components  # the live ones, as the track records them
                if av is not None:  # the guidance reads the bank's slots
                    mix = loop.filt.components()
                    logw_k, zc_k, Pc_k = mix.logw, mix.z, mix.P
        if rule is not None:
            alert[:, k], defined[:, k] = rule.step(z_k.copy(), P_k.copy(), live_k, rows)
        if psi0 is None:
            psi0 = np.arctan2(nav_vel[:, 0, 1], nav_vel[:, 0, 0])
            alt0 = -nav_pos[:, 0, 2]  # the plan's altitude (the UAV's plans are level)
        if av is not None:
            ok = live_k & defined[:, k]  # where p_lowc is finite
            cmd = av.step(t[k], ok, logw_k, zc_k, Pc_k, alert[:, k], nav_vel[:, k],
                          psi0 + planned_offset[:, k], nav_pos[:, k], alt0)
            commands[:, k] = cmd
            vertical_cmd[:, k, 0], vertical_cmd[:, k, 1] = av.vertical_speed_cmd, av.altitude_cmd
            modes[:, k] = av.mode
            ret_band[:, k] = av.return_band[-1]
        if k + 2 < n_k:  # the command flies [t_k+1, t_k+2]
            for i, tr in enumerate(truths):
                vs, height = vertical_cmd[i, k]
                tr.advance(k + 1, None if np.isnan(commands[i, k]) else float(commands[i, k]),
                           None if np.isnan(vs) else (float(vs), float(height)))
    result = loop.result()
    if arm in ORACLE_ARMS:  # the estimate it acted on, frame by frame
        estimate = (oracle_z, oracle_P, oracle_live, None)
    else:
        estimate = (result.z, result.P, result.live, result.components)
    encounters, facts, columns = [], [], []
    for i, (d, tr) in enumerate(zip(draws_, truths, strict=True)):
        enc = _encounter(d, tr, t, i, pu, vu, att, pt, vt, az, el, valid, in_fov, nav_att,
                         nav_pos, nav_vel, which)
        encounters.append(enc)
        f, c = _avoid_outputs(av, i, t, enc, commands[i], modes[i], ret_band[i],
                              vertical_cmd[i])
        facts.append(f)
        columns.append(c)
    if rule is None:  # nothing acted on alerts
        acted, alert, defined = None, None, None
    else:
        acted = rule.values()
    return LoopResult(list(runs), encounters, result, acted, alert, estimate, facts, columns,
                      failed, defined, dcfg)


class _Navigation:
    """The chunk's navigation errors frame by frame (``navigation.navigation_attitude`` and
    ``navigation_position_velocity`` on one frame's rows, the same draws)."""

    def __init__(self, draws_, n_k):
        n = len(draws_)
        uav = [d.scenario["uav"] for d in draws_]
        self.att_bias = np.stack([d.nav_bias_att for d in draws_])
        self.att_noise = np.stack([d.nav_att_noise if isinstance(d.nav_att_noise, np.ndarray)
                                   else np.zeros((n_k, 3)) for d in draws_])
        self.noisy_att = np.array([isinstance(d.nav_att_noise, np.ndarray) for d in draws_])
        self.bias = np.stack([u["nav_position_bias_sigma_m"] * d.unit_bias
                              for u, d in zip(uav, draws_, strict=True)])
        self.has_bias = np.array([u["nav_position_bias_sigma_m"] > 0 for u in uav])
        self.sig_p = np.array([u["nav_position_sigma_m"] for u in uav])
        self.sig_v = np.array([u["nav_velocity_sigma_mps"] for u in uav])
        self.unit_p = np.stack([d.unit_position for d in draws_])
        self.unit_v = np.stack([d.unit_velocity for d in draws_])
        self.n = n

    def frame(self, k, att, pos, vel):
        a = att + self.att_bias
        a = np.where(self.noisy_att[:, None], a + self.att_noise[:, k], a)
        p = np.where(self.has_bias[:, None], pos + self.bias, pos)
        p = np.where((self.sig_p > 0)[:, None], p + self.sig_p[:, None] * self.unit_p[:, k], p)
        v = np.where((self.sig_v > 0)[:, None], vel + self.sig_v[:, None] * self.unit_v[:, k],
                     vel)
        return a, p, v


_DAA_FIELDS = ("t_cpa", "hmd", "vmd", "t_cpa_lo", "t_cpa_hi", "hmd_lo", "hmd_hi", "vmd_lo",
               "vmd_hi", "p_nmac", "p_lowc")




class _GuessRun:
    """What ``engine.track_start``'s thesis start reads of a run."""

    def __init__(self, d: RunDraws):
        self.scenario, self.range_error_m = d.scenario, float(d.errors[0, 0])
        self.speed_error_mps = float(d.errors[0, 1])


def _encounter(d, tr, t, i, pu, vu, att, pt, vt, az, el, valid, in_fov, nav_att, nav_pos,
               nav_vel, which):
    """The run's ``engine.Encounter``: JSBSim runs take the finished flight's arrays (the
    values the loop used, from the same rows)."""
    sc = d.scenario
    extra = {}
    if isinstance(tr, _JsbsimRun):
        flight = tr.flight.finish()
        extra = dict(target_attitude=flight.target_attitude, columns=flight.columns,
                     full_rate=flight.full_rate)
        pu_i, vu_i, att_i = flight.uav_position, flight.uav_velocity, flight.uav_attitude
    else:
        pu_i, vu_i, att_i = pu[i], vu[i], att[i]
    realism = {}
    if d.camera.timed:
        realism["capture_offset_s"] = d.shots[0].offsets
    if d.camera.detection_modelled:
        realism["in_fov"] = in_fov[i]
    if len(d.camera) > 1:
        realism["camera_index"] = which[i]
    nav = {}
    uav = sc["uav"]
    if any(uav[key] > 0 for key in ("nav_position_sigma_m", "nav_velocity_sigma_mps",
                                    "nav_position_bias_sigma_m")):
        nav = dict(nav_position=nav_pos[i], nav_velocity=nav_vel[i])
        for j, axis in enumerate(("north", "east", "down")):
            realism[f"nav_{axis}_m"] = nav_pos[i][:, j]
        for j, axis in enumerate(("north", "east", "down")):
            realism[f"nav_v_{axis}_mps"] = nav_vel[i][:, j]
    z_true = cartesian_to_msc(np.concatenate([pt[i] - pu_i, vt[i] - vu_i], axis=1))
    return engine.Encounter(t, pu_i, vu_i, att_i, pt[i], vt[i], az[i], el[i], valid[i], z_true,
                            float(d.errors[0, 0]), float(d.errors[0, 1]), sc, d.drawn,
                            d.camera.mounting_of(which[i]), nav_att[i],
                            initial_errors=d.errors, **extra, **nav, draws=d.draws,
                            realism_columns=realism or None)


def _avoid_outputs(av, i, t, enc, commands, modes, ret_band, vertical_cmd):
    """The run's avoidance facts and per-sample columns."""
    facts = {"avoid_start_s": None, "avoid_end_s": None,
             "max_heading_change_deg": 0.0, "max_altitude_change_m": 0.0,
             "avoid_decisions": []}
    columns = {"avoid_mode": modes, "avoid_turn_rate_cmd_rad_s": commands,
               "avoid_vertical_speed_cmd_mps": vertical_cmd[:, 0],
               "avoid_altitude_cmd_m": vertical_cmd[:, 1], "avoid_return_p_lowc": ret_band}
    if av is None:
        return facts, columns
    start, end = av.start_time[i], av.end_time[i]
    if np.isfinite(start):
        facts["avoid_start_s"] = float(start)
        facts["avoid_end_s"] = None if np.isnan(end) else float(end)
        v = enc.uav_velocity
        track = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        k0 = int(np.searchsorted(t, start - 1e-9))
        during = np.flatnonzero((t >= start - 1e-9) & (modes != 0))
        if during.size:
            k1 = during[-1]
            change = np.abs(track[k0:k1 + 1] - track[k0])
            facts["max_heading_change_deg"] = float(math.degrees(change.max()))
            height = -enc.uav_position[k0:k1 + 1, 2]
            facts["max_altitude_change_m"] = float(np.max(np.abs(height - height[0])))
    facts["avoid_decisions"] = [dict(d) for d in av.decisions[i]]
    return facts, columns


__all__ = ["ARMS", "ORACLE_ARMS", "LoopResult", "SensorOracle", "fly_chunk", "oracle_estimate"]
