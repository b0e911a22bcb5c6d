"""Running a tracker over bearings: track starts, the track rules, track health, and the
per-step record.

Track rules:
- a track starts at the first usable bearing, from a *start* (``HeadOnStart``,
  ``ThesisStart``, or a simulator's own): the initial state and its covariance P0 at that
  bearing. The thesis's start also uses that bearing as its first update (it counts the bearing
  twice: once in z0's angles, once in the update); the others take it as the initial angles
  only;
- a step without a usable bearing (out of view, invalid, NaN) only predicts;
- a track ends when no bearing has come for more than ``coast_limit_s`` (checked by time at
  every row, before the row's bearing is used: a hole in the record ends it as rows without
  bearings do), when the estimated |el| exceeds ``max_abs_el_rad``, or, with ``health`` on,
  when it has diverged: its estimate stops being finite, its innovations are persistently
  inconsistent (the sum of the last ``health_nis_window`` NIS values beyond the chi-square
  quantile of false-alarm probability ``health_nis_probability``), its 1/r keeps hitting the
  range rule (``health_range_clips`` updates in a row), or its relative speed exceeds
  ``max_relative_speed_mps``;
- after any end a new track starts on the next usable bearing, numbered from 0 per run
  (``TrackResult.track_id``). A track that ended without diverging is still predicted in the
  background, so the next one can start from its prediction (``HeadOnStart``, ``ThesisStart``).

Many runs sharing one time grid are tracked at once (``track_batch``); a single recorded
encounter is a batch of one (``track_record``), whose filter steps are compiled
(``tracker.single``) while the rules above stay in the same loop.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from .ekf import normalised_innovation_squared
from .filters import Imm, MscEkf, SojournTransition, StepInput
from .initialisation import (
    P2_THESIS,
    head_on_guess,
    initial_state,
    p1_covariance,
    prior_at_guess,
)
from .mixture import Mixture, MixtureBank
from .msc import cartesian_to_msc
from .prior import (
    DEFAULT_CLIMB_SIGMA_MPS,
    DEFAULT_RANGE_M,
    DEFAULT_SPEED_MPS,
    BearingsPrior,
    MixtureCells,
    check_range_cells,
)
from .records import BearingRecord

END_NONE, END_COAST, END_ELEVATION, END_DIVERGED = "", "no-measurement", "elevation", "diverged"
# A mixture track after a coast or elevation end restarts from its own prediction, its
# covariances times this; a track after a diverged one assumes at least this process noise
# (m/s^2: a maneuvering target's, the IMM's turn models'), doubled again for each further
# divergence in its run.
RESTART_WIDENING = 4.0
DIVERGED_SIGMA_Q_MPS2 = 3.0
# ... but only within this long (s) of its end: a prediction over a longer gap (an intruder
# that left the view and came back 40 s later) has lost what its bearings told, and the new
# track starts from the prior at its first bearing.
RESTART_PREDICTION_MAX_S = 10.0

# Filter process noise (m/s^2): aircraft in moderate turbulence, as the DAA built-ins measure
# it (docs/realism.md). One default for every world: in calm air it is underconfident and
# costs range accuracy, where a smaller one in turbulence is overconfident by orders of
# magnitude (docs/design.md); a calm world states its own (the thesis's 1e-4; 3e-3 for
# JSBSim's aircraft in calm air).
DEFAULT_SIGMA_Q_MPS2 = 0.7
# The IMM's default model set (turn rates, deg/s; 0 = CV) and mean sojourn times (s), chosen
# by measurement on the thesis's chapter-7 encounters (see docs/design.md).
DEFAULT_IMM_RATES_DPS = (0.0, 5.0, -5.0, 10.0, -10.0, 15.0, -15.0)
DEFAULT_IMM_SOJOURN_S = 5.0  # the turn models'
DEFAULT_IMM_CV_SOJOURN_S = 40.0
DEFAULT_IMM_TURN_SIGMA_Q_MPS2 = 3.0


@dataclass
class TrackerConfig:
    filter: str = "msc-ekf"  # "msc-ekf" | "imm"
    sigma_az_rad: float = 1e-4  # camera-frame bearing noise
    sigma_el_rad: float = 1e-4
    sigma_q: float = DEFAULT_SIGMA_Q_MPS2  # white-acceleration sigma, m/s^2
    p_init: str = "P1"  # "P1" (propagated from the start's sigmas) | "P2" (the thesis's)
    # P1's inputs: sigmas of the initial guess.
    sigma_range_m: float = 300.0
    sigma_speed_mps: float = 10.0
    sigma_direction_rad: float = 0.04
    # IMM: "thesis" (CV, CT(+-omega_max), the thesis's matrix) or turn rates (rad/s, 0 = CV)
    # with mean sojourn times (s, one or one per model).
    imm_models: tuple | str = tuple(float(np.deg2rad(w)) for w in DEFAULT_IMM_RATES_DPS)
    imm_sojourn_s: float | tuple = DEFAULT_IMM_SOJOURN_S  # mean time in a turn model (s), or
    # one per model
    imm_cv_sojourn_s: float = DEFAULT_IMM_CV_SOJOURN_S  # mean time in the CV model (s)
    imm_turn_sigma_q: float | None = DEFAULT_IMM_TURN_SIGMA_Q_MPS2  # the turn models' process
    # noise (m/s^2); None: sigma_q
    omega_max_rad_s: float = float(np.deg2rad(20.0))  # the thesis's IMM
    likelihood: str = "gaussian"  # "gaussian" | "innovation"
    joseph: bool = False
    range_rule: str = "clip"  # "clip" | "reflect": how 1/r is kept positive (see ekf)
    coast_limit_s: float = 2.0
    max_abs_el_rad: float = float(np.deg2rad(80.0))
    health: bool = True  # end diverged tracks (see the module docstring)
    health_nis_window: int = 30  # updates
    health_nis_probability: float = 1e-9  # false-alarm probability of one window's test
    health_range_clips: int = 10  # range-rule hits in a row
    max_relative_speed_mps: float = 1500.0
    # The bearings-only prior of a track's start (tracker.prior) and the mixture that holds it:
    # range cells (geometric) x heading sectors x speed bins, pruned below a weight.
    prior_range_m: tuple = DEFAULT_RANGE_M
    prior_speed_mps: tuple = DEFAULT_SPEED_MPS
    prior_climb_sigma_mps: float = DEFAULT_CLIMB_SIGMA_MPS
    mixture_ranges: int = 16
    mixture_headings: int = 8
    mixture_speeds: int = 1
    mixture_prune_weight: float = 1e-3
    mixture_shared_noise: bool = True  # see MixtureBank
    # A track that diverged restarts from the bearings of the last this many seconds (the
    # bearings prior at the first of them, the mixture re-run over the rest); 0: from the
    # prior at the next bearing alone.
    restart_buffer_s: float = 10.0
    # The bearings' calibration error (rad, 1 sigma per angle: a camera's boresight
    # misalignment): constant over a run, so no number of bearings averages it away; the track's
    # covariance adds it to the angles' variances (``reported_covariance``).
    bearing_bias_sigma_rad: float = 0.0

    def __post_init__(self):
        if self.filter not in ("msc-ekf", "imm"):
            raise ValueError(f"filter must be 'msc-ekf' or 'imm', not {self.filter!r}")
        if self.p_init not in ("P1", "P2"):
            raise ValueError(f"p_init must be 'P1' or 'P2', not {self.p_init!r}")
        if isinstance(self.imm_models, str):
            if self.imm_models != "thesis":
                raise ValueError("imm_models must be 'thesis' or turn rates, not "
                                 f"{self.imm_models!r}")
        else:
            self.imm_models = tuple(float(w) for w in self.imm_models)
            if not self.imm_models:
                raise ValueError("imm_models: at least one model")
            if not np.isscalar(self.imm_sojourn_s) and len(self.imm_sojourn_s) != len(
                    self.imm_models):
                raise ValueError(f"imm_sojourn_s: {len(self.imm_sojourn_s)} values for "
                                 f"{len(self.imm_models)} models; allowed: one number (the "
                                 "turn models') or one per model")
        if self.health_nis_window < 1 or self.health_range_clips < 1:
            raise ValueError("health_nis_window and health_range_clips must be >= 1")
        self.prior_range_m = tuple(float(v) for v in self.prior_range_m)
        self.prior_speed_mps = tuple(float(v) for v in self.prior_speed_mps)
        self.bearings_prior()  # checks the prior's values
        self.mixture_cells()
        why = check_range_cells(self.prior_range_m, self.mixture_ranges)
        if why is not None:
            raise ValueError(f"prior_range_m: {why}")
        if not 0.0 <= self.mixture_prune_weight < 1.0:
            raise ValueError("mixture_prune_weight must lie in [0, 1)")
        if not 0.0 <= self.restart_buffer_s < np.inf:
            raise ValueError("restart_buffer_s must be a number of seconds >= 0")
        if not 0.0 <= self.bearing_bias_sigma_rad < np.inf:
            raise ValueError("bearing_bias_sigma_rad must be >= 0")

    def bearings_prior(self, init_range_m=None, init_closing_speed_mps=None) -> BearingsPrior:
        """The bearings-only prior of a start; a guess of range or closing speed (sigmas
        ``sigma_range_m``, ``sigma_speed_mps``) narrows it."""
        p = BearingsPrior(self.prior_range_m, self.prior_speed_mps, self.prior_climb_sigma_mps)
        if init_range_m is None and init_closing_speed_mps is None:
            return p
        return p.narrowed(init_range_m, init_closing_speed_mps, self.sigma_range_m,
                          self.sigma_speed_mps)

    def mixture_cells(self) -> MixtureCells:
        return MixtureCells(self.mixture_ranges, self.mixture_headings, self.mixture_speeds)

    def make_bank(self, filt=None) -> MixtureBank:
        """A mixture bank of this config's filter (or of ``filt``)."""
        return MixtureBank(self.make_filter() if filt is None else filt,
                           prune_weight=self.mixture_prune_weight,
                           shared_noise=self.mixture_shared_noise)

    def make_filter(self):
        if self.filter == "msc-ekf":
            return MscEkf(self.sigma_q, joseph=self.joseph, range_rule=self.range_rule)
        kw = dict(likelihood=self.likelihood, joseph=self.joseph, range_rule=self.range_rule)
        if self.imm_models == "thesis":
            w = self.omega_max_rad_s
            return Imm(self.sigma_q, (0.0, w, -w), **kw)
        omegas = np.asarray(self.imm_models, float)
        if np.isscalar(self.imm_sojourn_s):
            sojourn = np.where(omegas == 0.0, self.imm_cv_sojourn_s, self.imm_sojourn_s)
        else:
            sojourn = np.asarray(self.imm_sojourn_s, float)
        turn_q = self.sigma_q if self.imm_turn_sigma_q is None else self.imm_turn_sigma_q
        sigma_q = np.where(omegas == 0.0, self.sigma_q, turn_q)
        return Imm(sigma_q, omegas, SojournTransition(sojourn), **kw)

    def initial_covariance(self, range_m, closing_speed_mps, target_speed_mps, full=False):
        """The thesis's P1 (closed form at a head-on geometry, see ``p1_covariance``) or P2."""
        if self.p_init == "P2":
            return P2_THESIS.copy()
        return p1_covariance(
            range_m, closing_speed_mps, target_speed_mps, self.sigma_range_m,
            self.sigma_speed_mps, self.sigma_direction_rad, self.sigma_az_rad, self.sigma_el_rad,
            full=full,
        )

    def prior(self, x_guess, own_velocity, R):
        """P0 (n, 6, 6) of a start at the relative-state guess: P1 at the guess with its full
        covariance (``prior_at_guess``), or the thesis's P2."""
        n = np.asarray(x_guess).shape[0]
        if self.p_init == "P2":
            return np.broadcast_to(P2_THESIS, (n, 6, 6)).copy()
        return prior_at_guess(x_guess, own_velocity, R, self.sigma_range_m,
                              self.sigma_speed_mps, self.sigma_direction_rad)


# ---------------------------------------------------------------------------- track starts


def _per_run(values, sel):
    """values (N,) or (1,) for every run, taken at the runs ``sel``."""
    return np.broadcast_to(values, (len(sel),)) if values.shape[0] == 1 else values[sel]


def _previous_guess(previous, range_m, closing):
    """Range and closing speed of a new track: the previous track's prediction where there is
    one (finite), else the given guesses."""
    ok = np.all(np.isfinite(previous), axis=-1) & (previous[:, 0] > 0)
    with np.errstate(all="ignore"):
        r_prev = 1.0 / previous[:, 0]
        vc_prev = -previous[:, 3] / previous[:, 0]
    return np.where(ok, r_prev, range_m), np.where(ok, vc_prev, closing)


class ThesisStart:
    """The thesis's start (section 5.1.1): z0 = [1/r, az, el, -v_c/r, 0, 0] with the guessed
    range and closing speed and zero line-of-sight rates, a given P0, and the first bearing
    used once more as the first update."""

    update_first_bearing = True

    def __init__(self, range_m, closing_speed_mps, P0):
        self.range_m = np.atleast_1d(np.asarray(range_m, float))
        self.closing = np.atleast_1d(np.asarray(closing_speed_mps, float))
        self.P0 = np.asarray(P0, float)

    def __call__(self, sel, k, y, R, own_velocity, previous):
        r, vc = _previous_guess(previous, _per_run(self.range_m, sel),
                                _per_run(self.closing, sel))
        P0 = self.P0 if self.P0.ndim == 2 else self.P0[sel]
        return initial_state(y[:, 0], y[:, 1], r, vc), np.broadcast_to(P0, (len(sel), 6, 6))


class HeadOnStart:
    """A start for recorded bearings: the target at the bearing and the guessed range, flying
    straight at the UAV so that the range closes at the guessed speed (its line-of-sight rates
    from the own-ship's motion, ``head_on_guess``), with P1 at that guess (``prior_at_guess``).
    A later track starts from the previous track's predicted range and closing speed."""

    update_first_bearing = False

    def __init__(self, range_m, closing_speed_mps, config: TrackerConfig):
        self.range_m = np.atleast_1d(np.asarray(range_m, float))
        self.closing = np.atleast_1d(np.asarray(closing_speed_mps, float))
        self.config = config

    def __call__(self, sel, k, y, R, own_velocity, previous):
        r, vc = _previous_guess(previous, _per_run(self.range_m, sel),
                                _per_run(self.closing, sel))
        x = head_on_guess(y[:, 0], y[:, 1], r, vc, own_velocity)
        return start_state(x, y), self.config.prior(x, own_velocity, R)


class BearingsStart:
    """A start from the bearing alone (what a real system has): the prior of an intruder seen
    first at this bearing (``tracker.prior.BearingsPrior``: a range interval, a speed interval,
    any heading, a climb sigma) as a Gaussian mixture over range x heading x speed cells; the
    filter is then a ``MixtureBank``. The bearing gives the angles only (it is not used again
    as an update)."""

    update_first_bearing = False
    mixture = True

    def __init__(self, prior: BearingsPrior, cells: MixtureCells | None = None):
        self.prior, self.cells = prior, cells or MixtureCells()

    def __call__(self, sel, k, y, R, own_velocity, previous):
        return Mixture(*self.prior.mixture(y, R, own_velocity, self.cells))


def start_state(x_guess, y):
    """The MSC state of a relative-state guess, its angles exactly the bearing's."""
    z0 = cartesian_to_msc(x_guess)
    z0[:, 1:3] = y
    return z0


# ---------------------------------------------------------------------------- results


@dataclass
class TrackResult:
    """Per-step output, runs first: (N, K, ...). Values where ``live`` is false mean nothing."""

    t: np.ndarray  # (K,)
    z: np.ndarray  # (N, K, 6) estimate (posterior if updated, else prediction)
    P: np.ndarray  # (N, K, 6, 6)
    live: np.ndarray  # (N, K) bool
    updated: np.ndarray  # (N, K) bool
    innovation: np.ndarray  # (N, K, 2), NaN where not updated
    nis: np.ndarray  # (N, K), NaN where not updated
    model_probabilities: np.ndarray  # (N, K, M)
    end_reason: list = field(default_factory=list)  # per run, its first track's: "" if it
    # lived to the end
    end_time: np.ndarray = None  # (N,) its first track's end, NaN if it lived to the end
    range_clips: np.ndarray = None  # (N,) how often the range rule fired
    track_id: np.ndarray = None  # (N, K) int: the live track's number in its run, -1 if none
    tracks: list = None  # per run: [{"track_id", "start_s", "end_s", "end_reason"}, ...]
    model_z: np.ndarray = None  # (N, K, M, 6) the models' own estimates (the IMM's)
    components: MixtureSteps | None = None  # a mixture filter's components at live steps

    def track_counts(self):
        """Per run: (tracks started, tracks that diverged)."""
        started = np.array([len(tr) for tr in self.tracks], int)
        diverged = np.array([sum(x["end_reason"] == END_DIVERGED for x in tr)
                             for tr in self.tracks], int)
        return started, diverged


@dataclass
class MixtureSteps:
    """The components of a mixture track at its live steps, one row per component:
    ``index`` (S,) the flat step (run * K + k), ``logw`` (S,) its normalised log-weight,
    ``z`` (S, 6), ``P`` (S, 6, 6). Rows of a step are in the bank's slot order."""

    index: np.ndarray
    logw: np.ndarray
    z: np.ndarray
    P: np.ndarray

    @classmethod
    def empty(cls):
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6, 6)))

    def for_run(self, i, k_steps):
        """The rows of run i, their index re-based to that run alone (0..K-1)."""
        sel = (self.index >= i * k_steps) & (self.index < (i + 1) * k_steps)
        return MixtureSteps(self.index[sel] - i * k_steps, self.logw[sel], self.z[sel],
                            self.P[sel])

    @classmethod
    def concatenate(cls, parts, runs, k_steps):
        """One table of the parts of several results, runs[j] runs each (None: a result
        without components), their indices shifted to the concatenated runs."""
        if all(p is None for p in parts):
            return None
        out, offset = [], 0
        for part, n in zip(parts, runs, strict=True):
            if part is not None:
                out.append(cls(part.index + offset * k_steps, part.logw, part.z, part.P))
            offset += n
        return cls(*(np.concatenate(x) for x in zip(*((p.index, p.logw, p.z, p.P)
                                                        for p in out), strict=True)))

    def counts(self, n, k_steps):
        """(n, K) how many components each live step holds."""
        return np.bincount(self.index, minlength=n * k_steps).reshape(n, k_steps)


def reported_covariance(z, P, bias_sigma_rad):
    """The track's covariance (N, 6, 6): the filter's P plus what the bearings' calibration
    error (``bias_sigma_rad`` per angle, constant over the run) leaves in the estimated angles:
    the estimate follows the biased bearings, so its azimuth and elevation errors carry the
    bias (sigma / cos(el) in azimuth), while the rates and the range, which come from how the
    bearings change, do not (the first-order consider covariance of an unestimated constant
    bearing bias)."""
    if not bias_sigma_rad:
        return P
    out = np.array(P, float)
    var = bias_sigma_rad * bias_sigma_rad
    with np.errstate(all="ignore"):
        out[:, 1, 1] += var / np.cos(np.asarray(z)[:, 2]) ** 2
    out[:, 2, 2] += var
    return out


def nis_window_threshold(window, probability):
    """Chi-square(2 window) quantile exceeded with ``probability`` by a consistent track's sum
    of ``window`` NIS values."""
    from scipy.special import chdtri  # cheaper to import than scipy.stats

    return float(chdtri(2.0 * window, probability))


def track_batch(t, y, R, own_position, own_velocity, config: TrackerConfig, init_range_m=None,
                init_closing_speed_mps=None, P0=None, filt=None, start=None, single_run=None):
    """Track N runs on a shared grid.

    t (K,); y (N, K, 2) level-frame bearings, NaN where none; R (N, K, 2, 2) or (K, 2, 2);
    own_position, own_velocity (N, K, 3) NED. ``start`` makes each track's initial state and
    covariance (``HeadOnStart``, ``ThesisStart`` or the caller's own, called as
    ``start(runs, k, y_k, R_k, own_velocity_k, previous)``); without it the thesis's start with
    ``init_range_m``, ``init_closing_speed_mps`` (N,) and ``P0`` (6, 6) or (N, 6, 6).
    ``filt`` replaces the filter the config makes (e.g. an ``MscEkf`` with a CT model).

    ``single_run``: one run (N = 1) steps an ``MscEkf`` or ``Imm`` through its compiled
    counterpart (``tracker.single``: a copy with the same parameters; ``filt`` itself is then
    not stepped), equal to the batched filter to rounding; None (default) does so when numba is
    installed, False keeps the batched filter, True requires the compiled one (a ValueError
    if there is none: several runs, no numba, another filter class).

    This is ``TrackLoop`` fed the whole grid: the same rules, step by step.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n = y.shape[0]
    if start is None:
        start = ThesisStart(np.broadcast_to(np.asarray(init_range_m, float), (n,)),
                            np.broadcast_to(np.asarray(init_closing_speed_mps, float), (n,)),
                            P0)
    loop = TrackLoop(t, config, n, start, filt=filt, single_run=single_run)
    loop.run(y, R, own_position, own_velocity)
    return loop.result()


class TrackLoop:
    """The track rules for N runs on the grid t (K,), one camera frame at a time.

    ``step(y_k, R_k, own_position_k, own_velocity_k)`` takes frame k's level-frame bearings
    (N, 2) (NaN where none), their noise (N, 2, 2) and the own-ship's navigation (N, 3) NED;
    after it, ``live`` (N,), ``z`` (N, 6) and ``P`` (N, 6, 6) are that frame's tracks and
    estimates (values where not live mean nothing). ``run`` feeds a whole grid at once (what
    ``track_batch`` does), ``result()`` gives the ``TrackResult`` of the frames stepped so
    far. A closed loop (the own-ship acting on the track) steps it frame by frame; both paths
    run the same code, so they give the same bits.
    """

    def __init__(self, t, config: TrackerConfig, n, start, filt=None, single_run=None):
        self.t = np.asarray(t, float)
        self.config = config
        self.n = n
        filt = config.make_filter() if filt is None else filt
        if getattr(start, "mixture", False) and not isinstance(filt, MixtureBank):
            filt = config.make_bank(filt)
        self.single = n == 1 and single_run is not False
        if self.single:
            filt = _single_run(filt, required=bool(single_run))
        elif single_run:
            raise ValueError(f"single_run=True needs one run, got {n}")
        self.filt = filt
        self.k = 0
        self._prev = None  # the previous frame's own-ship position and velocity
        self._steps = _track_steps(self.t, config, n, filt, start)
        next(self._steps)  # to its first yield
        self._out = None

    def _prepare(self, y, R, vel):
        R = np.broadcast_to(R, y.shape[:-1] + (2, 2))
        if self.single:
            # One array type for the compiled steps: read-only (broadcast) or strided inputs
            # would each compile a version of their own.
            R, vel = np.array(R), np.array(vel)
        return R, vel

    def run(self, y, R, own_position, own_velocity):
        """Feed frames k.. of the whole grid: y (N, K', 2), R (N, K', 2, 2) or (K', 2, 2),
        own_position, own_velocity (N, K', 3)."""
        y = np.asarray(y, float)
        k_steps = y.shape[1]
        R, vel = self._prepare(y, np.broadcast_to(R, (self.n, k_steps, 2, 2)),
                               np.asarray(own_velocity, float))
        pos = np.asarray(own_position, float)
        usable = np.all(np.isfinite(y), axis=-1)
        # A track starts only where its estimate may live (MSC is singular at the zenith).
        startable = usable & (np.abs(y[..., 1]) < self.config.max_abs_el_rad)
        y_safe = np.where(np.isfinite(y), y, 0.0)
        # The step inputs of every step at once (the same subtractions as step by step).
        own_displacement = pos[:, 1:] - pos[:, :-1]
        own_velocity_change = vel[:, 1:] - vel[:, :-1]
        send = self._steps.send
        for j in range(k_steps):
            if j == 0:
                step = self._first_step_input(pos[:, 0], vel[:, 0])
            else:
                step = (vel[:, j - 1], own_displacement[:, j - 1], own_velocity_change[:, j - 1])
            self._out = send((y_safe[:, j], usable[:, j], startable[:, j], R[:, j], vel[:, j],
                              step))
        self._prev = (pos[:, -1], vel[:, -1])
        self.k += k_steps

    def _first_step_input(self, pos0, vel0):
        if self._prev is None:
            return None
        p, v = self._prev
        return (v, pos0 - p, vel0 - v)

    def step(self, y_k, R_k, own_position_k, own_velocity_k):
        """Feed one frame (see the class docstring)."""
        y_k = np.asarray(y_k, float).reshape(self.n, 2)
        R_k, vel = self._prepare(y_k, np.asarray(R_k, float), np.asarray(own_velocity_k,
                                                                         float).reshape(self.n, 3))
        pos = np.asarray(own_position_k, float).reshape(self.n, 3)
        usable = np.all(np.isfinite(y_k), axis=-1)
        startable = usable & (np.abs(y_k[:, 1]) < self.config.max_abs_el_rad)
        y_safe = np.where(np.isfinite(y_k), y_k, 0.0)
        step = self._first_step_input(pos, vel)
        self._out = self._steps.send((y_safe, usable, startable, np.ascontiguousarray(R_k), vel,
                                      step))
        self._prev = (pos, vel)
        self.k += 1

    @property
    def live(self):
        return self._out[0]

    @property
    def components(self):
        """A mixture track's components at the last frame, where live: (run (R,), logw (R,),
        z (R, 6), P (R, 6, 6)) in the bank's slot order (``TrackResult.components``' rows of
        that frame); None for a track of single Gaussians or without a live one."""
        return self._out[1]

    @property
    def z(self):
        return self.filt.z

    @property
    def P(self):
        return reported_covariance(self.filt.z, self.filt.P, self.config.bearing_bias_sigma_rad)

    def result(self) -> TrackResult:
        """The TrackResult of the frames stepped so far."""
        return self._steps.send(None)


class _Restart:
    """How a track that diverged starts again: the run's bearings of the last
    ``config.restart_buffer_s`` seconds re-run through a mixture from the bearings prior (the
    start's own prior where the start is ``BearingsStart``, else the config's) at the first of
    them, with the run's process noise; that mixture (its components, or its mean and
    covariance for a filter that is not a bank) becomes the new track. Nothing but bearings
    and the own-ship's navigation goes in."""

    def __init__(self, config: TrackerConfig, start):
        self.buffer_s = float(config.restart_buffer_s)
        # The re-run's own divergences restart from the bare prior (no re-run in a re-run).
        self.config = dataclasses.replace(config, restart_buffer_s=0.0)
        if isinstance(start, BearingsStart):
            self.start = start
        else:
            self.start = BearingsStart(config.bearings_prior(), config.mixture_cells())

    def replay(self, t, frames, i, q_before, failed_from, q_after):
        """Run i's buffered frames [(k, frame), ...] (the last one this frame) tracked from
        the bearings prior: the filter after them (a bank, one run), or, if its track did not
        live to this frame, the prior at this frame's bearing alone (which the track rules
        then judge as any start). The process noise is
        scaled by ``q_before`` up to ``failed_from`` (s: where the updates that ended the
        track as diverged began) and by ``q_after`` from there on."""
        for part in (frames, [frames[-1]]):
            filt = _single_run(self.config.make_bank(), required=False)
            k0 = part[0][0]
            tp = t[k0:part[-1][0] + 1]
            switch = int(np.searchsorted(tp, failed_from - 1e-9))
            steps = _track_steps(tp, self.config, 1, filt, self.start,
                                 q_scale0=np.array([q_before]),
                                 q_switch=(switch, np.array([q_after])))
            next(steps)
            for j, (_, frame) in enumerate(part):
                y_k, usable_k, startable_k, R_k, vel_k, step_in = frame
                one = [np.array(a[i:i + 1]) for a in (y_k, usable_k, startable_k, R_k, vel_k)]
                step = None if j == 0 else tuple(np.array(a[i:i + 1]) for a in step_in)
                live = steps.send((*one, step))[0]
            if live[0]:
                break
        return filt

    @staticmethod
    def insert(filt, n, i, sub):
        """Run i of the track loop's filter starts from the re-run's filter ``sub``."""
        where = np.zeros(n, bool)
        where[i] = True
        if hasattr(filt, "components"):
            mix = sub.components()
            c = mix.z.shape[1]
            z_all = np.zeros((n, c, 6))
            P_all = np.broadcast_to(np.eye(6), (n, c, 6, 6)).copy()
            lw_all = np.zeros((n, c))
            z_all[i], P_all[i], lw_all[i] = mix.z[0], mix.P[0], mix.logw[0]
            filt.initialise(z_all, P_all, where=where, logw=lw_all)
        else:
            z_all = np.zeros((n, 6))
            P_all = np.broadcast_to(np.eye(6), (n, 6, 6)).copy()
            z_all[i], P_all[i] = sub.z[0], sub.P[0]
            filt.initialise(z_all, P_all, where=where)


def _track_steps(t, config: TrackerConfig, n, filt, start, q_scale0=None, q_switch=None):
    """The track loop as a generator (its state stays in local variables, which is what makes
    one run's step cheap): sent (y_safe_k, usable_k, startable_k, R_k, own_velocity_k, step)
    for each frame, where step is None at the first frame and otherwise (own velocity at the
    previous frame, displacement, velocity change); yields (live_k, rows_k) after each (rows_k:
    a bank's live components, or None); sent None, it returns the TrackResult (as the value of
    that send). ``q_scale0`` (n,): the runs' process noise scales to begin with, and
    ``q_switch`` (k, scales): their scales from frame k on (a restart's re-run)."""
    k_steps = len(t)
    m = filt.n_models
    prediction_nis = getattr(filt, "prediction_nis", None) or (
        lambda y_k, R_k: normalised_innovation_squared(filt.z, filt.P, y_k, R_k))
    # Placeholder state for runs not yet started, replaced at their first bearing.
    filt.initialise(initial_state(np.zeros(n), np.zeros(n), np.full(n, 3000.0),
                                  np.zeros(n)), np.eye(6))

    # Per-step outputs are written for every run (plain slices, cheap for any N) and blanked
    # where no track was live after the loop.
    out_z = np.empty((n, k_steps, 6))
    out_P = np.empty((n, k_steps, 6, 6))
    out_mu = np.empty((n, k_steps, m))
    out_zm = np.empty((n, k_steps, m, 6))
    live = np.zeros((n, k_steps), bool)
    updated = np.zeros((n, k_steps), bool)
    scored = np.zeros((n, k_steps), bool)  # updated with this step's innovation and NIS
    innov = np.full((n, k_steps, 2), np.nan)
    nis = np.full((n, k_steps), np.nan)
    numbers = np.empty((n, k_steps), np.int64)

    alive = np.zeros(n, bool)  # a track is live
    predicting = np.zeros(n, bool)  # the filter holds a usable state (live or coasting)
    # The same as Python flags: one run's loop then skips what cannot happen.
    any_alive = all_alive = any_predicting = False
    number = np.full(n, -1, np.int64)  # the current (or last) track's number
    last_meas = np.full(n, np.inf)  # the live track's last bearing (inf: no live track)
    clip_flags = np.zeros((n, k_steps), bool)  # the range rule fired at an update
    clip_streak = np.zeros(n, int)
    window = config.health_nis_window
    nis_buf = np.zeros((n, window))  # the last NIS values, a ring per run
    nis_ring = nis_buf.reshape(-1)  # the same memory, flat: cheaper to index
    ring_start = np.arange(n) * window
    nis_count = np.zeros(n, int)
    nis_time = np.zeros((n, window))  # when each of them was taken
    time_ring = nis_time.reshape(-1)
    nis_limit = nis_window_threshold(window, config.health_nis_probability)
    tracks = [[] for _ in range(n)]
    t_s = t.tolist()
    dt_s = np.diff(t).tolist()
    # Limits as 0-d arrays: numpy compares arrays with them faster than with Python numbers
    # (the same values, the same results).
    coast_limit = np.array(config.coast_limit_s, float)
    max_el = np.array(config.max_abs_el_rad, float)
    max_speed = np.array(config.max_relative_speed_mps, float)
    range_clips = np.array(config.health_range_clips)
    full_window = np.array(window)
    nis_limit = np.array(nis_limit, float)
    update_first = start.update_first_bearing
    bias_sigma = config.bearing_bias_sigma_rad
    finite_rows = np.logical_and.reduce
    bank = hasattr(filt, "components")  # a mixture bank (batched or compiled)
    stored = []  # a bank's components at live steps: (index, logw, z, P) per step
    rows_k = None  # this step's: (run, logw, z, P)
    live_rows = getattr(filt, "live_rows", None) if bank else None

    # After a diverged track the next one of its run assumes more process noise (at least the
    # maneuvering level, and twice as much again for each further divergence), so a restart
    # never repeats the track that failed: the model it had could not follow this target.
    q_scale = np.ones(n) if q_scale0 is None else np.array(q_scale0, float)
    q_restart = DIVERGED_SIGMA_Q_MPS2 / max(float(np.max(np.atleast_1d(
        getattr(filt, "sigma_q", None) if not bank else filt.inner.sigma_q))), 1e-300)
    inflated = bool(np.any(q_scale != 1.0))
    widen_restarts = bank and getattr(start, "mixture", False)
    # A track that diverged restarts from the bearings so far, never from its start again (an
    # oracle's truth, a guess): the bearings prior at the first bearing of the last
    # ``restart_buffer_s`` seconds, the mixture re-run over the rest (``replay``). Its process
    # noise grows only when the track that diverged was itself such a mixture: the model
    # failed, not the start.
    replay_after = np.zeros(n, bool)  # the run's next track re-runs its buffered bearings
    failed_from = np.zeros(n)  # when the window of updates that ended it as diverged began
    q_before = np.ones(n)  # its process noise scale before that
    from_prior = np.zeros(n, bool)  # the run's current track started from the bearings prior
    restart = _Restart(config, start)
    frames = collections.deque()  # (k, frame) of the last restart_buffer_s seconds
    ended_at = np.full(n, -np.inf)  # when the run's last track ended
    restart_gap = np.array(RESTART_PREDICTION_MAX_S)

    def end(hit, why, when):
        nonlocal alive, predicting, any_alive, all_alive, any_predicting, inflated
        for i in np.flatnonzero(hit):
            tracks[i][-1]["end_s"] = float(when)
            tracks[i][-1]["end_reason"] = why
        alive = alive & ~hit
        last_meas[hit] = np.inf
        ended_at[hit] = when
        any_alive, all_alive = bool(np.count_nonzero(alive)), False
        if why == END_DIVERGED:
            predicting = predicting & ~hit
            any_predicting = bool(np.count_nonzero(predicting))
            for i in np.flatnonzero(hit):
                held = min(int(nis_count[i]), window)
                failed_from[i] = (np.min(nis_time[i, np.arange(nis_count[i] - held,
                                                               nis_count[i]) % window])
                                  if held else when)
            q_before[hit] = q_scale[hit]
            grow = hit & from_prior
            if np.count_nonzero(grow):
                q_scale[grow] = np.maximum(2.0 * q_scale[grow], q_restart)
                inflated = True
            replay_after[hit] = True

    k = 0
    with np.errstate(all="ignore"):
        while True:
            frame = yield (live[:, k - 1] if k else alive, rows_k)
            if frame is None or k >= k_steps:
                break
            y_safe_k, usable_k, startable_k, R_k, vel_k, step_in = frame
            tk = t_s[k]
            frames.append((k, frame))
            while t_s[frames[0][0]] < tk - restart.buffer_s - 1e-9:
                frames.popleft()
            if q_switch is not None and k == q_switch[0]:
                q_scale[:] = q_switch[1]
                inflated = True
            if k > 0 and any_predicting:
                step = StepInput(dt=dt_s[k - 1], own_velocity=step_in[0],
                                 own_displacement=step_in[1], own_velocity_change=step_in[2],
                                 noise_scale=q_scale if inflated else None)
                filt.predict(step, active=predicting)
            # The coast rule, by time, before this row's bearing is used.
            if any_alive:
                coast = tk - last_meas > coast_limit
                if np.count_nonzero(coast):
                    end(coast, END_COAST, tk)
            start_now = None
            if not all_alive:
                start_now = ~alive & startable_k
                if not np.count_nonzero(start_now):
                    start_now = None
            fresh = start_now
            if start_now is not None and widen_restarts:
                # A mixture track that ended without diverging is still predicted: the next
                # one starts from that prediction, widened, and takes this bearing as an update
                again = start_now & predicting & ~(tk - ended_at > restart_gap)
                if np.count_nonzero(again):
                    filt.widen(again, RESTART_WIDENING)
                fresh = start_now & ~again
            replayed = None
            if fresh is not None and np.count_nonzero(fresh & replay_after):
                replayed = fresh & replay_after
                fresh = fresh & ~replayed
                for i in np.flatnonzero(replayed):
                    restart.insert(filt, n, i, restart.replay(
                        t, frames, i, q_before[i], failed_from[i], q_scale[i]))
                replay_after[replayed] = False
                from_prior[replayed] = True
            if fresh is not None and np.count_nonzero(fresh):
                sel = np.flatnonzero(fresh)
                from_prior[sel] = getattr(start, "mixture", False)
                previous = np.where(predicting[sel, None], filt.z[sel], np.nan)
                init = start(sel, k, y_safe_k[sel], np.ascontiguousarray(R_k[sel]),
                             vel_k[sel], previous)
                if isinstance(init, Mixture):
                    c = init.components
                    z_all = np.zeros((n, c, 6))
                    P_all = np.broadcast_to(np.eye(6), (n, c, 6, 6)).copy()
                    lw_all = np.zeros((n, c))
                    z_all[sel], P_all[sel], lw_all[sel] = init.z, init.P, init.logw
                    filt.initialise(z_all, P_all, where=fresh, logw=lw_all)
                else:
                    z0, P0_new = init
                    z_all = np.zeros((n, 6))
                    P_all = np.broadcast_to(np.eye(6), (n, 6, 6)).copy()
                    z_all[sel], P_all[sel] = z0, P0_new
                    filt.initialise(z_all, P_all, where=fresh)
            if start_now is not None:
                sel = np.flatnonzero(start_now)
                number[sel] += 1
                for i in sel:
                    tracks[i].append({"track_id": int(number[i]), "start_s": tk,
                                      "end_s": None, "end_reason": END_NONE})
                alive |= start_now
                predicting |= start_now
                any_alive = any_predicting = True
                all_alive = bool(alive.all())
                last_meas[start_now] = tk
                clip_streak[start_now] = 0
                nis_count[start_now] = 0
                nis_buf[start_now] = 0.0
                if not update_first and fresh is not None:
                    updated[fresh, k] = True
                if replayed is not None:  # the re-run took this bearing
                    updated[replayed, k] = True
            if not any_alive:
                upd = None
            elif all_alive and start_now is None:
                upd = usable_k
            else:
                upd = alive & usable_k
                if fresh is not None and not update_first:
                    upd &= ~fresh
                if replayed is not None:
                    upd &= ~replayed
            if upd is not None and np.count_nonzero(upd):
                y_k = y_safe_k
                R_k = np.ascontiguousarray(R_k)
                # NIS of the (combined, for the IMM) prediction against this bearing.
                eps, nis_k = prediction_nis(y_k, R_k)
                res = filt.update(y_k, R_k, upd)
                innov[:, k] = eps
                nis[:, k] = nis_k
                scored[:, k] = upd
                updated[:, k] |= upd
                clipped = res.range_clipped  # (N,) or per model (N, M)
                if clipped.ndim > 1:
                    clipped = np.logical_or.reduce(clipped.reshape(n, -1), axis=1)
                clipped = clipped & upd
                clip_flags[:, k] = clipped
                clip_streak = np.where(upd, (clip_streak + 1) * clipped, clip_streak)
                slot = ring_start + nis_count % full_window
                nis_ring[slot] = np.where(upd, nis_k, nis_ring[slot])
                time_ring[slot] = np.where(upd, tk, time_ring[slot])
                nis_count += upd
                np.copyto(last_meas, tk, where=upd)
            if any_alive:
                # Track rules, applied to the estimate at this step.
                z_k, P_k = filt.z, filt.P
                diverged = ~(finite_rows(np.isfinite(z_k), axis=1)
                             & finite_rows(np.isfinite(P_k), axis=(1, 2)))
                if config.health:
                    v = z_k[:, 3:]
                    speed = np.sqrt(np.add.reduce(v * v, axis=1)) / z_k[:, 0]  # = linalg.norm
                    diverged |= ((nis_count >= full_window)
                                 & (np.add.reduce(nis_buf, axis=1) > nis_limit)) \
                        | (clip_streak >= range_clips) | ~(speed <= max_speed)
                hit = alive & diverged
                if np.count_nonzero(hit):
                    end(hit, END_DIVERGED, tk)
                steep = alive & (np.abs(filt.z[:, 2]) > max_el)
                if np.count_nonzero(steep):
                    end(steep, END_ELEVATION, tk)
            live[:, k] = alive
            numbers[:, k] = number
            out_z[:, k] = filt.z
            out_P[:, k] = reported_covariance(filt.z, filt.P, bias_sigma)
            out_mu[:, k] = filt.model_probabilities
            out_zm[:, k] = filt.model_states
            rows_k = None
            if bank and any_alive:
                if live_rows is not None:  # one run's bank: its live slots, copied
                    rows_k = live_rows() if alive[0] else None
                else:
                    keep = filt.alive & alive[:, None]
                    if np.count_nonzero(keep):
                        mix = filt.components()
                        runs, slots = np.nonzero(keep)
                        rows_k = (runs, mix.logw[runs, slots], mix.z[runs, slots],
                                  mix.P[runs, slots])
                if rows_k is not None:
                    stored.append((rows_k[0] * k_steps + k,) + rows_k[1:])
            k += 1
    # The frames stepped so far (all K in a whole-grid run).
    live, updated, scored = live[:, :k], updated[:, :k], scored[:, :k]
    nis, innov, numbers = nis[:, :k], innov[:, :k], numbers[:, :k]
    out_z, out_P, out_mu, out_zm = out_z[:, :k], out_P[:, :k], out_mu[:, :k], out_zm[:, :k]
    updated &= live  # a track that ended at a step reports nothing there
    scored &= live
    nis[~scored] = np.nan
    innov[~scored] = np.nan
    dead = ~live
    out_z[dead] = out_P[dead] = out_mu[dead] = out_zm[dead] = np.nan
    track_id = np.where(live, numbers, -1)
    clips = clip_flags[:, :k].sum(axis=1)

    first_reason = [tr[0]["end_reason"] if tr else END_NONE for tr in tracks]
    first_end = np.array([tr[0]["end_s"] if tr and tr[0]["end_s"] is not None else np.nan
                          for tr in tracks])
    components = None
    if bank:
        components = MixtureSteps.empty() if not stored else MixtureSteps(
            *(np.concatenate(parts) for parts in zip(*stored, strict=True)))
        if k < k_steps:  # re-based to the frames stepped so far
            run, step = np.divmod(components.index, k_steps)
            components.index = run * k + step
    result = TrackResult(t[:k], out_z, out_P, live, updated, innov, nis, out_mu, first_reason,
                         first_end, clips, track_id, tracks, out_zm, components)
    while True:  # result() may be asked again
        yield result


@functools.lru_cache(maxsize=1)
def numba_available():
    """Whether numba is installed (found without importing it)."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def _single_run(filt, required):
    """The compiled one-run counterpart of filt where there is one (see ``track_batch``)."""
    if not numba_available():
        if required:
            raise ValueError("single_run=True needs numba, which is not installed")
        return filt
    from .single import single_run_filter

    fast = single_run_filter(filt)
    if fast is None and required:
        raise ValueError(f"single_run=True: no compiled counterpart of {type(filt).__name__}")
    return filt if fast is None else fast


def track_record(record: BearingRecord, config: TrackerConfig | None = None, init_range_m=None,
                 init_closing_speed_mps=None, start="bearings"):
    """Track one recorded encounter (``config``: the defaults when not given).

    ``start = "bearings"`` (default): from the bearings alone, the prior
    ``config.bearings_prior()`` as a Gaussian mixture (``BearingsStart``); a guessed range
    and/or closing speed, where given, narrows it (sigmas ``config.sigma_range_m``,
    ``sigma_speed_mps``). ``"head-on"``: the target flies straight at the UAV from the guess
    (``HeadOnStart``, P1 at that guess; both guesses needed); ``"thesis"``: the thesis's start
    (zero line-of-sight rates, the closed-form P1 at the guess, the first bearing used twice)."""
    config = TrackerConfig() if config is None else config
    y, R = record.level_bearings(config.sigma_az_rad, config.sigma_el_rad)
    if start == "bearings":
        begin = BearingsStart(config.bearings_prior(init_range_m, init_closing_speed_mps),
                              config.mixture_cells())
    elif start in ("head-on", "thesis"):
        if init_range_m is None or init_closing_speed_mps is None:
            raise ValueError(f"start {start!r} needs init_range_m and init_closing_speed_mps")
        if start == "head-on":
            begin = HeadOnStart([init_range_m], [init_closing_speed_mps], config)
        else:
            begin = ThesisStart([init_range_m], [init_closing_speed_mps],
                                config.initial_covariance(init_range_m, init_closing_speed_mps,
                                                          init_closing_speed_mps))
    else:
        raise ValueError(f"start must be 'bearings', 'head-on' or 'thesis', not {start!r}")
    return track_batch(record.t, y[None], R[None], record.position[None],
                       record.velocity[None], config, start=begin)
