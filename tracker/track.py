"""Running a tracker over bearings: initialisation, the track rules, and the per-step record.

Track rules (docs/design.md):
- the track starts at the first usable bearing: the initial state (``initialisation``) is the
  prior z_0|-1 and that bearing is its first update, as in the thesis;
- a step without a usable bearing (out of view, invalid, NaN) only predicts;
- the track ends when no bearing has come for more than ``coast_limit_s`` (2 s), when the
  estimated |el| exceeds ``max_abs_el_rad`` (80 deg), or when the estimate stops being finite;
  from that step on it is not live.

Many runs sharing one time grid are tracked at once (``track_batch``); a single recorded
encounter is a batch of one (``track_record``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .ekf import normalised_innovation_squared
from .filters import Imm, MscEkf, StepInput
from .initialisation import P2_THESIS, initial_state, p1_covariance
from .records import BearingRecord

END_NONE, END_COAST, END_ELEVATION, END_DIVERGED = "", "no-measurement", "elevation", "diverged"


@dataclass
class TrackerConfig:
    filter: str = "msc-ekf"  # "msc-ekf" | "imm"
    sigma_az_rad: float = 1e-4  # camera-frame bearing noise
    sigma_el_rad: float = 1e-4
    sigma_q: float = 1e-4  # white-acceleration sigma, m/s^2
    p_init: str = "P1"  # "P1" | "P2"
    # P1's propagation inputs (docs/design.md): sigmas of the initial guess.
    sigma_range_m: float = 300.0
    sigma_speed_mps: float = 10.0
    sigma_direction_rad: float = 0.04
    omega_max_rad_s: float = float(np.deg2rad(20.0))
    likelihood: str = "gaussian"  # "gaussian" | "innovation"
    joseph: bool = False
    range_rule: str = "clip"  # "clip" | "reflect": how 1/r is kept positive (see ekf)
    coast_limit_s: float = 2.0
    max_abs_el_rad: float = float(np.deg2rad(80.0))

    def __post_init__(self):
        if self.filter not in ("msc-ekf", "imm"):
            raise ValueError(f"filter must be 'msc-ekf' or 'imm', not {self.filter!r}")
        if self.p_init not in ("P1", "P2"):
            raise ValueError(f"p_init must be 'P1' or 'P2', not {self.p_init!r}")

    def make_filter(self):
        if self.filter == "imm":
            return Imm(self.sigma_q, self.omega_max_rad_s, likelihood=self.likelihood,
                       joseph=self.joseph, range_rule=self.range_rule)
        return MscEkf(self.sigma_q, joseph=self.joseph, range_rule=self.range_rule)

    def initial_covariance(self, range_m, closing_speed_mps, target_speed_mps):
        """P1 at the given nominal geometry, or the thesis's P2."""
        if self.p_init == "P2":
            return P2_THESIS.copy()
        return p1_covariance(
            range_m, closing_speed_mps, target_speed_mps, self.sigma_range_m,
            self.sigma_speed_mps, self.sigma_direction_rad, self.sigma_az_rad, self.sigma_el_rad,
        )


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
    end_reason: list = field(default_factory=list)  # per run: "" if it lived to the end
    end_time: np.ndarray = None  # (N,) NaN if it lived to the end
    range_clips: np.ndarray = None  # (N,) how often the range rule fired


def track_batch(t, y, R, own_position, own_velocity, config: TrackerConfig, init_range_m,
                init_closing_speed_mps, P0, filt=None):
    """Track N runs on a shared grid.

    t (K,); y (N, K, 2) level-frame bearings, NaN where none; R (N, K, 2, 2) or (K, 2, 2);
    own_position, own_velocity (N, K, 3) NED; init_range_m, init_closing_speed_mps (N,) the
    initial guesses; P0 (6, 6) or (N, 6, 6). ``filt`` replaces the filter the config makes
    (e.g. an ``MscEkf`` with a CT model).
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n, k_steps = y.shape[:2]
    R = np.broadcast_to(R, (n, k_steps, 2, 2))
    pos = np.asarray(own_position, float)
    vel = np.asarray(own_velocity, float)
    init_range = np.broadcast_to(np.asarray(init_range_m, float), (n,))
    init_vc = np.broadcast_to(np.asarray(init_closing_speed_mps, float), (n,))
    P0 = np.broadcast_to(np.asarray(P0, float), (n, 6, 6))
    usable = np.all(np.isfinite(y), axis=-1)

    filt = config.make_filter() if filt is None else filt
    m = filt.n_models
    # Placeholder state for runs not yet started, replaced at their first bearing.
    filt.initialise(initial_state(np.zeros(n), np.zeros(n), init_range, init_vc), P0)

    out_z = np.full((n, k_steps, 6), np.nan)
    out_P = np.full((n, k_steps, 6, 6), np.nan)
    out_mu = np.full((n, k_steps, m), np.nan)
    live = np.zeros((n, k_steps), bool)
    updated = np.zeros((n, k_steps), bool)
    innov = np.full((n, k_steps, 2), np.nan)
    nis = np.full((n, k_steps), np.nan)
    started = np.zeros(n, bool)
    ended = np.zeros(n, bool)
    reason = np.array([END_NONE] * n, dtype=object)
    end_time = np.full(n, np.nan)
    last_meas = np.full(n, -np.inf)
    clips = np.zeros(n, int)
    y_safe = np.where(np.isfinite(y), y, 0.0)

    with np.errstate(all="ignore"):
        for k in range(k_steps):
            alive = started & ~ended
            if k > 0 and alive.any():
                step = StepInput(
                    dt=t[k] - t[k - 1],
                    own_velocity=vel[:, k - 1],
                    own_displacement=pos[:, k] - pos[:, k - 1],
                    own_velocity_change=vel[:, k] - vel[:, k - 1],
                )
                filt.predict(step, active=alive)
            start_now = ~started & usable[:, k]
            if start_now.any():
                z0 = initial_state(y_safe[:, k, 0], y_safe[:, k, 1], init_range, init_vc)
                filt.initialise(z0, P0, where=start_now)
                started |= start_now
            alive = started & ~ended
            upd = alive & usable[:, k]
            if upd.any():
                # NIS of the (combined, for the IMM) prediction against this bearing.
                eps, nis_k = normalised_innovation_squared(filt.z, filt.P, y_safe[:, k], R[:, k])
                res = filt.update(y_safe[:, k], np.ascontiguousarray(R[:, k]), upd)
                innov[upd, k] = eps[upd]
                nis[upd, k] = nis_k[upd]
                clips += res.range_clipped.reshape(n, -1).any(axis=1)
                last_meas[upd] = t[k]
                updated[upd, k] = True
            # Track rules, applied to the estimate at this step.
            finite = np.all(np.isfinite(filt.z), axis=1) & np.all(np.isfinite(filt.P), axis=(1, 2))
            coast = t[k] - last_meas > config.coast_limit_s
            steep = np.abs(filt.z[:, 2]) > config.max_abs_el_rad
            for cond, why in ((~finite, END_DIVERGED), (coast, END_COAST), (steep, END_ELEVATION)):
                hit = alive & cond & ~ended
                if hit.any():
                    ended |= hit
                    reason[hit] = why
                    end_time[hit] = t[k]
            alive = started & ~ended
            live[:, k] = alive
            out_z[alive, k] = filt.z[alive]
            out_P[alive, k] = filt.P[alive]
            out_mu[alive, k] = filt.model_probabilities[alive]

    return TrackResult(t, out_z, out_P, live, updated, innov, nis, out_mu, list(reason),
                       end_time, clips)


def track_record(record: BearingRecord, config: TrackerConfig, init_range_m,
                 init_closing_speed_mps, target_speed_mps=None):
    """Track one recorded encounter. P1 is evaluated at the initial guesses (the closing speed
    for the range-rate term, ``target_speed_mps`` (default: the closing speed) for the
    line-of-sight-rate terms)."""
    y, R = record.level_bearings(config.sigma_az_rad, config.sigma_el_rad)
    vt = init_closing_speed_mps if target_speed_mps is None else target_speed_mps
    P0 = config.initial_covariance(init_range_m, init_closing_speed_mps, vt)
    return track_batch(
        record.t, y[None], R[None], record.position[None], record.velocity[None], config,
        [init_range_m], [init_closing_speed_mps], P0,
    )
