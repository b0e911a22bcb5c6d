"""From track to decision: predicted closest approach, NMAC and well-clear probabilities, alerts.

Everything here needs only a track's estimate (and, for the scores, the truth), batch-first:
``z`` (N, K, 6) and ``P`` (N, K, 6, 6) in modified spherical coordinates, the relative state
target minus own-ship in a local-level NED frame (the own-ship's velocity is already in the
relative velocity). Relative motion is predicted on a straight line over a look-ahead.

**Volumes.** A well-clear volume is DAIDALUS's ``WCV_TAUMOD`` with TCOA = 0 (RTCA DO-365): with
horizontal relative position s and velocity v, tau_mod = (DTHR^2 - s.s) / (s.v) for s.v < 0;
the horizontal volume is violated when |s| <= DTHR, or when the horizontal miss distance on the
line is <= DTHR and 0 <= tau_mod <= TTHR; the vertical one when |dh| <= ZTHR; well clear is lost
when both hold. NMAC is the cylinder 500 ft / 100 ft (TTHR 0). ``VOLUMES`` has the presets.

**Exact in time.** On a straight line the horizontal violation is one interval of time,
[t* - (TTHR + sqrt(TTHR^2 + 4 D^2)) / 2, t* + D] with t* the horizontal CPA and D the half-width
of the disc crossing (DAIDALUS's ``horizontal_WCV_interval``), and the vertical one another;
"loss within the look-ahead" is their intersection with [0, T], with no time grid.

**Probabilities.** ``p_lowc`` is the probability of the indicator "well clear is lost within
the look-ahead" under the track's MSC Gaussian. An indicator's probability is not a moment, so
sigma points (which carry a mean and covariance through a map) cannot give it; sampling from
the Gaussian can. The samples are made cheap and exact in the weakly observable direction:

- Every MSC sample is a unit-range trajectory ``a(t) = u + w t`` (line of sight u, relative
  velocity over range w, both from z2..z6) scaled by the range r = 1/z1. Each condition of a
  volume at a time t reads "r <= a threshold", so a sample of z2..z6 violates the volume within
  [0, T] exactly when z1 >= G*, G* = min over t in [0, T] of max(g_h(t), g_v(t)) (``_g_star``,
  closed form: the minimum sits at an end, a piece boundary or a crossing of g_h and g_v).
- z1 given z2..z6 is Gaussian (a Cholesky factor with z1 ordered last gives its conditional
  mean and sigma), so the 1/r direction is integrated exactly: P = mean_j Phi((mu_j - G*_j) /
  sigma_j) over a fixed set of samples of z2..z6. Samples with z1 <= 0 (the Gaussian's mass
  "beyond infinite range") count as no conflict, which is the limit z1 -> 0+.
- The samples are fixed standard-normal points (Sobol points under one constant digital
  shift), so results depend on nothing but the state: not on the run, the chunk or the worker.
  Half of them are used first; the other half only where the first half leaves the answer
  between ``DECIDED`` and 1 - ``DECIDED`` (most states of an encounter are decided).

The predicted CPA (horizontal time of closest approach within [0, T], horizontal and signed
vertical miss, positive = intruder above) is reported at the mean, with its 16th and 84th
percentiles over the samples as the spread: with z1 Gaussian, 1/z1 has no mean, so the miss
distances have no standard deviation to report (another reason sigma points do not fit).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr, ndtri

from .msc import msc_to_cartesian

FT = 0.3048  # m


@dataclass(frozen=True)
class Volume:
    """A DAIDALUS WCV_TAUMOD volume with TCOA = 0 (a cylinder when tthr_s = 0)."""

    name: str
    dthr_m: float
    zthr_m: float
    tthr_s: float = 0.0


VOLUMES = {
    # DO-365A/B non-cooperative (DAIDALUS DWC_Non_Coop): 2200 ft, 450 ft, TTHR 0.
    "do365-noncoop": Volume("do365-noncoop", 2200 * FT, 450 * FT, 0.0),
    # DO-365 Phase I cooperative: DMOD = HMD* 4000 ft, modified tau 35 s, 450 ft.
    "do365": Volume("do365", 4000 * FT, 450 * FT, 35.0),
    # Small UAS (ASTM F3442): a 2000 ft / 250 ft cylinder.
    "suas": Volume("suas", 2000 * FT, 250 * FT, 0.0),
    "nmac": Volume("nmac", 500 * FT, 100 * FT, 0.0),
}
NMAC = VOLUMES["nmac"]
SPREAD_PERCENTILES = (16.0, 84.0)
RELIABILITY_BINS = 10
DEFAULT_SAMPLES = 32
# A probability within DECIDED of 0 or 1 on the first half of the samples is not refined.
DECIDED = 1e-6


@dataclass(frozen=True)
class DaaConfig:
    well_clear: str = "do365-noncoop"
    lookahead_s: float = 60.0
    # An alert: p_lowc at or above 0.3 for 10 steps (1 s at 10 Hz). Chosen on daa-random from
    # the bearings alone (docs/daa.md: the operating points measured): a lower threshold buys
    # lead time, the confirmation holds off the first second's transients (a few bearings can
    # make a close crossing likely for a few tenths of a second, the exact posterior too).
    alert_probability: float = 0.3
    alert_confirm_steps: int = 10
    samples: int = DEFAULT_SAMPLES

    def __post_init__(self):
        if self.well_clear not in VOLUMES:
            raise ValueError(f"well_clear must be one of {tuple(VOLUMES)}, not "
                             f"{self.well_clear!r}")
        if not self.lookahead_s > 0:
            raise ValueError(f"lookahead_s must be positive, not {self.lookahead_s!r}")
        if not 0.0 <= self.alert_probability <= 1.0:
            raise ValueError("alert_probability must lie in [0, 1]")
        if self.alert_confirm_steps < 1 or self.samples < 2:
            raise ValueError("alert_confirm_steps must be >= 1 and samples >= 2")

    @property
    def volume(self) -> Volume:
        return VOLUMES[self.well_clear]


@dataclass
class DaaResult:
    """Per-step DAA outputs, runs first (N, K); NaN (False for ``alert``) where not live."""

    t_cpa: np.ndarray  # s from now, in [0, lookahead], at the mean estimate
    hmd: np.ndarray  # m
    vmd: np.ndarray  # m, positive = intruder above
    t_cpa_lo: np.ndarray  # 16th / 84th percentiles over the track's distribution
    t_cpa_hi: np.ndarray
    hmd_lo: np.ndarray
    hmd_hi: np.ndarray
    vmd_lo: np.ndarray
    vmd_hi: np.ndarray
    p_nmac: np.ndarray
    p_lowc: np.ndarray
    alert: np.ndarray  # (N, K) bool: p_lowc confirmed at or above the alert probability
    alert_time: np.ndarray  # (N,) first alert, NaN if none
    config: DaaConfig = field(default_factory=DaaConfig)


# ------------------------------------------------------------------ deterministic geometry


def _split(x):
    """Cartesian relative states (..., 6) NED -> horizontal s, v (..., 2), height h, rate hz
    (positive up)."""
    x = np.asarray(x, float)
    return x[..., 0:2], x[..., 3:5], -x[..., 2], -x[..., 5]


def _t_star(s, v):
    """Unclamped horizontal time of closest approach -s.v/|v|^2 (0 without horizontal motion),
    |v|^2 and the squared miss distance of the line, (s x v)^2 / |v|^2: |s|^2 - (s.v)^2 / |v|^2
    cancels to a few digits far from a near-tangent line (a 35 s do365 interval flipped on its
    last bits), the cross product does not."""
    vv = np.sum(v * v, axis=-1)
    sv = np.sum(s * v, axis=-1)
    moving = vv > 0.0
    safe = np.where(moving, vv, 1.0)
    ts = np.where(moving, -sv / safe, 0.0)
    cross = s[..., 0] * v[..., 1] - s[..., 1] * v[..., 0]
    m2 = np.where(moving, cross * cross / safe, np.sum(s * s, axis=-1))
    return ts, vv, m2


def closest_approach(x, lookahead_s):
    """Predicted CPA of Cartesian relative states (..., 6) on a straight line: the horizontal
    time of closest approach clamped to [0, lookahead] (s), the horizontal miss distance there
    and the vertical miss (m, positive = intruder above)."""
    s, v, h, hz = _split(x)
    ts, _, _ = _t_star(s, v)
    tc = np.clip(ts, 0.0, lookahead_s)
    hmd = np.linalg.norm(s + v * tc[..., None], axis=-1)
    return tc, hmd, h + hz * tc


def loss_interval(x, volume: Volume, horizon_s):
    """When a straight-line relative state (..., 6) violates ``volume`` within [0, horizon]:
    (t_in, t_out), NaN where it does not. Exact: DAIDALUS's intervals, no time grid."""
    s, v, h, hz = _split(x)
    D, Z, TT = volume.dthr_m, volume.zthr_m, volume.tthr_s
    ts, vv, m2 = _t_star(s, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        half = np.sqrt(np.maximum(D * D - m2, 0.0) / np.where(vv > 0, vv, 1.0))
        h_in = ts - 0.5 * (TT + np.sqrt(TT * TT + 4.0 * half * half))
        h_out = ts + half
        crosses = m2 <= D * D
        still = vv == 0.0  # no horizontal motion: inside the disc always or never
        h_in = np.where(still, -np.inf, h_in)
        h_out = np.where(still, np.inf, h_out)
        h_ok = np.where(still, np.sum(s * s, axis=-1) <= D * D, crosses)
        moving_v = hz != 0.0
        a = np.where(moving_v, (-Z - h) / np.where(moving_v, hz, 1.0), -np.inf)
        b = np.where(moving_v, (Z - h) / np.where(moving_v, hz, 1.0), np.inf)
        v_in, v_out = np.minimum(a, b), np.maximum(a, b)
        v_ok = moving_v | (np.abs(h) <= Z)
        lo = np.maximum(np.maximum(h_in, v_in), 0.0)
        hi = np.minimum(np.minimum(h_out, v_out), horizon_s)
        ok = h_ok & v_ok & (lo <= hi)
    return np.where(ok, lo, np.nan), np.where(ok, hi, np.nan)


# ------------------------------------------------------------------ the probability kernel


def _quadratic_roots(c2, c1, c0):
    """Both real roots of c2 t^2 + c1 t + c0 (the stable form; a root at infinity or a complex
    pair gives NaN or inf there)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = c1 * c1 - 4.0 * c2 * c0
        q = -0.5 * (c1 + np.copysign(np.sqrt(disc), c1))
        return q / c2, c0 / q


def _g_star(ts, bb, m2, q0, wq, volume: Volume, horizon_s):
    """G* per unit-range trajectory: the smallest 1/r at which the trajectory r (p0 + b t,
    q0 + wq t) (horizontal, vertical; given by its horizontal CPA time ts, |b|^2 = bb and squared
    line miss m2) violates ``volume`` within [0, horizon].

    With tau = ts - t, the horizontal condition at range r reads r g_h(t) <= 1 with
    g_h^2 D^2 = m2 + bb phi(tau), phi = tau^2 (tau <= 0), 0 (0 <= tau <= TTHR),
    tau (tau - TTHR) (tau >= TTHR): DAIDALUS's disc and modified-tau conditions in one. The
    vertical one is r g_v(t) <= 1, g_v = |q0 + wq t| / Z. g_h falls to a floor and rises, g_v
    is a V, so the minimum of max(g_h, g_v) over [0, T] lies at an end, a piece boundary, a
    minimum of either, or where they cross; F is evaluated exactly at each candidate, so a
    spurious candidate can only raise the minimum it is compared with, never lower it.
    """
    D, Z, TT, T = volume.dthr_m, volume.zthr_m, volume.tthr_s, horizon_s
    iD2, iZ2 = 1.0 / (D * D), 1.0 / (Z * Z)
    m2d = m2 * iD2
    bbd = bb * iD2

    def f2(t):
        tau = ts - t
        if TT > 0.0:
            phi = np.where(tau <= 0.0, tau * tau,
                           np.where(tau >= TT, tau * (tau - TT), 0.0))
        else:
            phi = tau * tau
        qv = q0 + wq * t
        return np.maximum(m2d + bbd * phi, qv * qv * iZ2)

    nz = wq != 0.0
    inv_wq = 1.0 / np.where(nz, wq, 1.0)
    cands = [ts, np.where(nz, -q0 * inv_wq, 0.0)]
    # Crossings on the rising piece (tau <= 0) and, with a tau threshold, the falling one.
    c2 = bbd - wq * wq * iZ2
    for tt in ((0.0, TT) if TT > 0.0 else (0.0,)):
        c1 = -bbd * (2.0 * ts - tt) - 2.0 * iZ2 * q0 * wq
        c0 = bbd * ts * (ts - tt) + m2d - iZ2 * q0 * q0
        cands.extend(_quadratic_roots(c2, c1, c0))
    if TT > 0.0:
        cands.append(ts - TT)
        level = Z * np.sqrt(m2d)  # g_v = the floor of g_h
        cands.extend((np.where(nz, (level - q0) * inv_wq, 0.0),
                      np.where(nz, (-level - q0) * inv_wq, 0.0)))
    best = np.minimum(np.maximum(m2d + bbd * ts * ts, q0 * q0 * iZ2), f2(T))  # t = 0, T
    for c in cands:
        # fmin/fmax drop NaN (no root): the candidate becomes T, which is harmless
        best = np.minimum(best, f2(np.fmax(np.fmin(c, T), 0.0)))
    return np.sqrt(best)


# Sobol direction numbers for dimensions 2..6 (Joe and Kuo, new-joe-kuo-6.21201): (a, m_1..m_s).
_SOBOL_DIRECTIONS = ((0, (1,)), (1, (1, 3)), (1, (1, 3, 1)), (2, (1, 1, 1)), (1, (1, 1, 3, 3)))
_SOBOL_BITS = 30
_SOBOL_SHIFT_SEED = 20070101  # the one constant behind the sample set


def sobol_integers(n, dims=6):
    """The first n points of the (unscrambled) Sobol sequence in ``dims`` <= 6 dimensions, as
    integers of ``_SOBOL_BITS`` bits, in Gray-code order (scipy.stats.qmc.Sobol's points)."""
    bits = _SOBOL_BITS
    V = np.zeros((dims, bits), dtype=np.int64)
    V[0] = [1 << (bits - 1 - i) for i in range(bits)]
    for d in range(1, dims):
        a, m = _SOBOL_DIRECTIONS[d - 1]
        s = len(m)
        v = [m[i] << (bits - 1 - i) for i in range(s)]
        for i in range(s, bits):
            x = v[i - s] ^ (v[i - s] >> s)
            for k in range(1, s):
                if (a >> (s - 1 - k)) & 1:
                    x ^= v[i - k]
            v.append(x)
        V[d] = v
    X = np.zeros((n, dims), dtype=np.int64)
    for i in range(1, n):
        c = (~(i - 1) & i).bit_length() - 1  # the lowest zero bit of i - 1
        X[i] = X[i - 1] ^ V[:, c]
    return X


_POINTS = {}


def standard_normal_points(m):
    """The fixed (m, 6) standard-normal sample set: Sobol points with one constant digital
    shift (an XOR, which keeps their net structure and moves no point onto 0), through the
    normal quantile. Columns 0..4 drive az, el, z4, z5, z6 and column 5 drives z1."""
    if m not in _POINTS:
        shift = np.random.default_rng(_SOBOL_SHIFT_SEED).integers(0, 1 << _SOBOL_BITS, 6)
        u = ((sobol_integers(m) ^ shift) + 0.5) / float(1 << _SOBOL_BITS)
        _POINTS[m] = ndtri(u)
    return _POINTS[m]


# MSC order with z1 last: a Cholesky factor of P in this order gives z1's conditional law.
_ORDER = np.array([1, 2, 3, 4, 5, 0])


def _conditional_factor(P):
    """Lower Cholesky factor (S, 6, 6) of P in ``_ORDER``; matrices that are not numerically
    positive definite get their eigenvalues floored (rare: the filter symmetrises P)."""
    Pp = P[:, _ORDER][:, :, _ORDER]
    Pp = 0.5 * (Pp + np.swapaxes(Pp, -1, -2))
    d = np.sqrt(np.maximum(np.diagonal(Pp, axis1=-2, axis2=-1), 1e-300))
    C = Pp / (d[:, :, None] * d[:, None, :])
    try:
        Lc = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(C)
        w = np.maximum(w, 1e-12 * np.maximum(w[:, -1:], 1e-300))
        Lc = np.linalg.cholesky((V * w[:, None, :]) @ np.swapaxes(V, -1, -2)
                                + 1e-15 * np.eye(6))
    return d[:, :, None] * Lc


def _unit_trajectories(zr):
    """Samples of (az, el, z4, z5, z6) (5, ...) -> unit-range trajectories, by component:
    horizontal line of sight (px, py) and rate (bx, by), vertical q0, wq (positive up)."""
    az, el, z4, z5, z6 = zr
    # Single-precision trig (vectorised where double is not): angle errors of 1e-7 rad, well
    # below any bearing's noise; everything after it is double.
    az32, el32 = az.astype(np.float32), el.astype(np.float32)
    ca, sa = np.cos(az32).astype(float), np.sin(az32).astype(float)
    ce, se = np.cos(el32).astype(float), np.sin(el32).astype(float)
    px, py = ce * ca, ce * sa
    # w = z4 u + z5 e_az + z6 e_el (tracker.msc's line-of-sight basis), by component
    bx = z4 * px - z5 * sa - z6 * se * ca
    by = z4 * py + z5 * ca - z6 * se * sa
    return px, py, bx, by, se, z4 * se + z6 * ce


def _percentiles(x, q):
    """Percentiles along the last axis as order statistics (numpy's "inverted_cdf": no
    interpolation, so infinite misses (z1 <= 0) stay well defined), for stacked quantities
    (..., M) in one partition."""
    m = x.shape[-1]
    ks = [max(int(np.ceil(p / 100.0 * m)) - 1, 0) for p in q]
    part = np.partition(x, ks, axis=-1)
    return [part[..., k] for k in ks]


def _assess_block(z, P, cfg: DaaConfig, xi):
    """DAA outputs for S live states z (S, 6), P (S, 6, 6)."""
    p_nmac, p_lowc, tc, hmd, vmd = _kernel(z, P, cfg, xi)
    tc0, hmd0, vmd0 = closest_approach(msc_to_cartesian(z), cfg.lookahead_s)
    (tc_lo, hmd_lo, vmd_lo), (tc_hi, hmd_hi, vmd_hi) = _percentiles(
        np.stack([tc, hmd, vmd]), SPREAD_PERCENTILES)
    return (tc0, hmd0, vmd0, tc_lo, tc_hi, hmd_lo, hmd_hi, vmd_lo, vmd_hi, p_nmac, p_lowc)


def _compiled():
    """The compiled kernels (the module ``tracker.daa_compiled``) where numba is installed,
    else None."""
    global _COMPILED
    if _COMPILED is None:
        import importlib.util

        if importlib.util.find_spec("numba") is None:
            _COMPILED = False
        else:
            from . import daa_compiled

            _COMPILED = daa_compiled
    return _COMPILED or None


_COMPILED = None


def _compiled_mixture():
    """The compiled mixture kernel where numba is installed, else None."""
    compiled = _compiled()
    return None if compiled is None else compiled.mixture_kernel


def _mixture_call(kernel, step, logw, cz, cP, n_steps, xi, cfg, lowc_only):
    """``daa_compiled.mixture_kernel`` of components rows (their steps ``step`` < n_steps)."""
    v, n = cfg.volume, NMAC
    return kernel(np.ascontiguousarray(step, np.int64), np.ascontiguousarray(logw, float),
                  np.ascontiguousarray(cz, float), np.ascontiguousarray(cP, float), n_steps,
                  np.ascontiguousarray(xi, float), v.dthr_m, v.zthr_m, v.tthr_s,
                  float(cfg.lookahead_s), n.dthr_m, n.zthr_m, v == n, lowc_only, DECIDED,
                  MIXTURE_MIN_SAMPLES)


def _kernel(z, P, cfg: DaaConfig, xi, lowc_only=False):
    """p_nmac, p_lowc (S,) and the samples' CPA time, horizontal and vertical miss (S, M) of S
    Gaussians z (S, 6), P (S, 6, 6); with ``lowc_only`` p_lowc alone (the same bits, and
    None for the rest). Compiled where numba is installed (``tracker.daa_compiled``: each
    state's numbers depend on that state alone), else ``_kernel_numpy``."""
    compiled = _compiled()
    if compiled is None:
        return _kernel_numpy(z, P, cfg, xi, lowc_only)
    kernel = compiled.kernel
    v, n = cfg.volume, NMAC
    p_nmac, p_lowc, tc, hmd, vmd = kernel(
        np.ascontiguousarray(z, float), np.ascontiguousarray(P, float),
        np.ascontiguousarray(xi, float), v.dthr_m, v.zthr_m, v.tthr_s, float(cfg.lookahead_s),
        n.dthr_m, n.zthr_m, v == n, lowc_only, DECIDED)
    if lowc_only:
        return p_lowc
    return p_nmac, p_lowc, tc, hmd, vmd


def _kernel_numpy(z, P, cfg: DaaConfig, xi, lowc_only=False):
    """The kernel in numpy (the reference of the compiled one, and where numba is not
    installed): p_nmac, p_lowc (S,) and the samples' CPA time, horizontal and vertical miss
    (S, M) of S Gaussians z (S, 6), P (S, 6, 6); with ``lowc_only`` p_lowc alone (the same
    bits). A block with a matrix that is not numerically positive definite takes the
    eigenvalue floor for all its states (the compiled kernel: for that state alone)."""
    T = cfg.lookahead_s
    L = _conditional_factor(P)
    mu = z[:, _ORDER]
    # Samples in _ORDER, (6, S, M): rows 0..4 are az, el, z4, z5, z6; row 5 is z1.
    # One small product per state (not one big GEMM, whose blocking could depend on S): a
    # state's samples do not depend on which states share its block.
    dev = np.matmul(L, xi.T).transpose(1, 0, 2)
    zs = mu.T[:, :, None] + dev
    cond_mu = zs[5] - L[:, 5, 5, None] * xi[None, :, 5]
    cond_sd = L[:, 5, 5, None]
    px, py, bx, by, q0, wq = _unit_trajectories(zs[:5])
    bb = bx * bx + by * by
    pb = px * bx + py * by
    moving = bb > 0.0
    ts = np.where(moving, -pb / np.where(moving, bb, 1.0), 0.0)
    m2 = np.maximum(px * px + py * py + pb * ts, 0.0)
    half = xi.shape[0] // 2
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        def prob(volume, rows, cols):
            def part(a):
                return a[rows, cols] if isinstance(rows, slice) else a[rows][:, cols]
            g = _g_star(part(ts), part(bb), part(m2), part(q0), part(wq), volume, T)
            mu_r, sd_r = part(cond_mu), cond_sd[rows]
            arg = np.where(sd_r > 0, (mu_r - g) / sd_r, np.where(mu_r >= g, np.inf, -np.inf))
            return ndtr(arg).mean(axis=1)

        def refined(volume, rows):
            """The first half of the sample set everywhere; the second half too where the
            first leaves the answer open (decided states cost half)."""
            p = prob(volume, rows, slice(0, half))
            open_ = np.flatnonzero((p > DECIDED) & (p < 1.0 - DECIDED))
            if open_.size:
                sub = open_ if isinstance(rows, slice) else rows[open_]
                p[open_] = 0.5 * (p[open_] + prob(volume, sub, slice(half, None)))
            return p

        p_lowc = refined(cfg.volume, slice(None))
        if lowc_only:
            return p_lowc
        if cfg.volume == NMAC:
            p_nmac = p_lowc
        else:
            # Every preset contains the NMAC cylinder, so p_nmac <= p_lowc sample by sample:
            # where p_lowc is below DECIDED, p_nmac is taken as 0.
            p_nmac = np.zeros_like(p_lowc)
            rows = np.flatnonzero(p_lowc > DECIDED)
            if rows.size:
                p_nmac[rows] = refined(NMAC, rows)
        tc = np.clip(ts, 0.0, T)
        z1 = zs[5]
        r = np.where(z1 > 0, 1.0 / z1, np.inf)
        hmd = r * np.hypot(px + bx * tc, py + by * tc)
        qv = q0 + wq * tc
        vmd = np.where(z1 > 0, qv * r, np.copysign(np.inf, qv))
    return p_nmac, p_lowc, tc, hmd, vmd


BLOCK_SAMPLES = 8192  # state-samples per kernel call: keeps the temporaries in cache (measured)


def assess(t, z, P, live, config: DaaConfig = DaaConfig(), components=None) -> DaaResult:
    """Predicted CPA with spreads, p_nmac, p_lowc and alerts for every live step.

    t (K,), z (N, K, 6), P (N, K, 6, 6), live (N, K) bool; ``config.lookahead_s`` is the
    straight-line look-ahead. ``components`` (``tracker.track.MixtureSteps``): a mixture
    track's components, where a step is a mixture rather than one Gaussian: its probabilities
    are then the weighted sums of its components' (each computed as for one Gaussian), its
    spreads the weighted percentiles of all its components' samples, and its CPA the one at
    the mixture's mean z.
    """
    z = np.asarray(z, float)
    P = np.asarray(P, float)
    live = np.asarray(live, bool)
    n, k = live.shape
    ok = live & np.all(np.isfinite(z), axis=-1) & np.all(np.isfinite(P), axis=(-1, -2)) \
        & (z[..., 0] > 0)
    xi = standard_normal_points(config.samples)
    cols = [np.full(n * k, np.nan) for _ in range(11)]
    block = max(1, BLOCK_SAMPLES // config.samples)
    mixed = np.zeros(n * k, bool)
    if components is not None and components.index.size:
        mixed[components.index] = True
        mixed &= ok.ravel()
        _assess_mixture(components, mixed, z.reshape(-1, 6), cols, config, xi, block)
    idx = np.flatnonzero(ok.ravel() & ~mixed)
    zf, Pf = z.reshape(-1, 6)[idx], P.reshape(-1, 6, 6)[idx]
    for a in range(0, idx.size, block):
        sl = slice(a, a + block)
        for col, vals in zip(cols, _assess_block(zf[sl], Pf[sl], config, xi), strict=True):
            col[idx[sl]] = vals
    cols = [c.reshape(n, k) for c in cols]
    alert = alerts(cols[10], config.alert_probability, config.alert_confirm_steps)
    return DaaResult(*cols, alert=alert, alert_time=first_time(alert, t), config=config)


def _assess_mixture(components, mixed, z_mean, cols, cfg, xi, block):
    """The DAA outputs of the mixture steps ``mixed`` (flat, (N K,)) into ``cols``."""
    c = components
    good = mixed[c.index] & np.all(np.isfinite(c.z), axis=-1) \
        & np.all(np.isfinite(c.P), axis=(-1, -2)) & (c.z[:, 0] > 0)
    rows = np.flatnonzero(good)
    step = c.index[rows]
    steps = np.flatnonzero(mixed)
    kernel = _compiled_mixture()
    if kernel is not None:  # the compiled kernel: the same bits as lowc_probability's
        w, counts, p_nmac, p_lowc, samples = _mixture_call(
            kernel, step, c.logw[rows], c.z[rows], c.P[rows], mixed.size, xi, cfg, False)
        cols[9][steps] = np.nan_to_num(p_nmac[steps], nan=0.0)
        cols[10][steps] = np.nan_to_num(p_lowc[steps], nan=0.0)
        _mixture_spreads(cols, cfg, z_mean, steps, step, w, counts, samples)
        return
    w = np.exp(c.logw[rows])
    m = xi.shape[0]
    # Samples in proportion to the weight: a component of weight w takes the first 2^j
    # points of the Sobol set nearest w * samples (at least 8, at most all, _sample_counts); a
    # Sobol prefix of 2^j points is itself balanced.
    counts = _sample_counts(w, m)
    p_nmac = np.empty(rows.size)
    p_lowc = np.empty(rows.size)
    # The samples, flat: row r's counts[r] samples from offset[r] on.
    offset = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
    samples = np.empty((3, int(counts.sum())))
    for mc in np.unique(counts):
        sub = np.flatnonzero(counts == mc)
        xs = xi[:mc]
        blk = max(1, BLOCK_SAMPLES // mc)
        for a in range(0, sub.size, blk):
            sl = sub[a:a + blk]
            r = rows[sl]
            p_nmac[sl], p_lowc[sl], tc, hmd, vmd = _kernel(c.z[r], c.P[r], cfg, xs)
            at = (offset[sl][:, None] + np.arange(mc)[None, :]).reshape(-1)
            samples[0, at], samples[1, at], samples[2, at] = (v.reshape(-1) for v in (tc, hmd,
                                                                                       vmd))
    # Weighted sums over each step's components, in row order (a component with no valid
    # state counts as no conflict, as a Gaussian's mass at z1 <= 0 does).
    total = np.bincount(step, weights=w, minlength=mixed.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        for col_i, p in ((9, p_nmac), (10, p_lowc)):
            acc = np.bincount(step, weights=w * p, minlength=mixed.size)
            cols[col_i][steps] = np.where(total[steps] > 0, acc[steps] / total[steps], 0.0)
    _mixture_spreads(cols, cfg, z_mean, steps, step, w, counts, samples)


def _mixture_spreads(cols, cfg, z_mean, steps, step, w, counts, samples):
    """The mixture steps' CPA at their mean and the weighted percentiles of their samples."""
    tc0, hmd0, vmd0 = closest_approach(msc_to_cartesian(z_mean[steps]), cfg.lookahead_s)
    cols[0][steps], cols[1][steps], cols[2][steps] = tc0, hmd0, vmd0
    compiled = _compiled()
    if compiled is not None and step.size and np.count_nonzero(np.diff(step)) + 1 == \
            np.unique(step).size:  # (each step's rows together, as MixtureSteps holds them)
        at, pct = compiled.step_percentiles(np.ascontiguousarray(samples), counts.astype(np.int64),
                                   np.ascontiguousarray(w, float), step.astype(np.int64),
                                   np.array(SPREAD_PERCENTILES, float))
        for j, (col_lo, col_hi) in enumerate(((3, 4), (5, 6), (7, 8))):
            cols[col_lo][at], cols[col_hi][at] = pct[0, j], pct[1, j]
        return
    lo, hi = _weighted_percentiles(samples, np.repeat(step, counts),
                                   np.repeat(w / counts, counts), SPREAD_PERCENTILES, steps)
    for j, (col_lo, col_hi) in enumerate(((3, 4), (5, 6), (7, 8))):
        cols[col_lo][steps], cols[col_hi][steps] = lo[j], hi[j]


def _sample_counts(w, m):
    """Samples per component of weight w (m: the Gaussian's count): 2^j nearest w m, at least
    MIXTURE_MIN_SAMPLES. Measured on 40 daa-random runs against 128 samples per component:
    at least 8 keeps p_lowc within 0.010 rms (max 0.087; 2: 0.021, max 0.22), as one Gaussian
    with 32 samples is (0.016, max 0.086), at a fifth of the cost of 32 per component."""
    return np.clip(2 ** np.round(np.log2(np.maximum(w * m, 1e-300))),
                   min(MIXTURE_MIN_SAMPLES, m), m).astype(int)


MIXTURE_MIN_SAMPLES = 8


def _weighted_percentiles(samples, sid, wts, q, steps):
    """Percentiles ``q`` of each step's pooled samples (the inverted CDF, as
    ``_percentiles``): samples (3, S) flat, sid (S,) each sample's step, wts (S,) its weight
    (its component's weight over its count); returns lo, hi (3, len(steps)) at ``steps``
    (sorted). A step with no sample gets NaN. Each step's samples are sorted in a padded row
    of their own."""
    out = np.full((len(q), 3, steps.size), np.nan)
    if not sid.size:
        return out[0], out[1]
    pos = np.searchsorted(steps, sid)
    order = np.argsort(pos, kind="stable")
    pos_s = pos[order]
    first = np.searchsorted(pos_s, np.arange(steps.size))
    n_in = np.bincount(pos_s, minlength=steps.size)
    width = int(n_in.max())
    col = np.arange(pos_s.size) - first[pos_s]
    W = np.zeros((steps.size, width))
    W[pos_s, col] = wts[order]
    total = W.sum(axis=1)
    has = n_in > 0
    for j in range(3):
        V = np.full((steps.size, width), np.inf)
        V[pos_s, col] = samples[j][order]
        srt = np.argsort(V, axis=1, kind="stable")
        Vs = np.take_along_axis(V, srt, axis=1)
        cum = np.cumsum(np.take_along_axis(W, srt, axis=1), axis=1)
        for qi, pct in enumerate(q):
            # the first sample whose cumulative weight reaches the target (with a relative
            # slack for the sums' rounding)
            reach = cum >= (pct / 100.0 * total * (1 - 1e-12))[:, None]
            at = np.argmax(reach, axis=1)
            out[qi, j] = np.where(has, Vs[np.arange(steps.size), at], np.nan)
    return out[0], out[1]


def lowc_probability(z, P, live, config: DaaConfig = DaaConfig(), mixture=None):
    """p_lowc (N,) of one step's tracks where ``live`` (NaN elsewhere): ``assess``'s p_lowc
    at that step, the same bits, without the rest (a closed loop's alert needs it every
    frame). A Gaussian track is z (N, 6), P (N, 6, 6); a mixture track's step is ``mixture``
    = (run (R,), logw (R,), z (R, 6), P (R, 6, 6)), its components' rows in the bank's slot
    order, as ``assess``'s components give them."""
    z = np.asarray(z, float)
    P = np.asarray(P, float)
    n = z.shape[0]
    xi = standard_normal_points(config.samples)
    compiled = _compiled()
    if compiled is not None:  # one compiled call, the same bits as the steps below
        run, logw, cz, cP = mixture if mixture is not None and len(mixture[0]) else (
            np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6, 6)))
        v, nm = config.volume, NMAC
        return compiled.frame_lowc(
            np.ascontiguousarray(z), np.ascontiguousarray(P), np.ascontiguousarray(live, bool),
            np.ascontiguousarray(run, np.int64), np.ascontiguousarray(logw, float),
            np.ascontiguousarray(cz, float), np.ascontiguousarray(cP, float), xi, v.dthr_m,
            v.zthr_m, v.tthr_s, float(config.lookahead_s), nm.dthr_m, nm.zthr_m, v == nm,
            DECIDED, MIXTURE_MIN_SAMPLES)
    ok = lowc_defined(z, P, live)
    out = np.full(n, np.nan)
    block = max(1, BLOCK_SAMPLES // config.samples)
    mixed = np.zeros(n, bool)
    if mixture is not None and len(mixture[0]):
        run, logw, cz, cP = mixture
        mixed[run] = True
        mixed &= ok
        good = mixed[run] & np.all(np.isfinite(cz), axis=-1) \
            & np.all(np.isfinite(cP), axis=(-1, -2)) & (cz[:, 0] > 0)
        rows = np.flatnonzero(good)
        steps = np.flatnonzero(mixed)
        out[steps] = _mixture_lowc(np.asarray(run)[rows], np.asarray(logw)[rows], cz[rows],
                                   cP[rows], n, xi, config)[steps]
    idx = np.flatnonzero(ok & ~mixed)
    for a in range(0, idx.size, block):
        sel = idx[a:a + block]
        out[sel] = _kernel(z[sel], P[sel], config, xi, lowc_only=True)
    return out


def _mixture_lowc(step, logw, cz, cP, n, xi, config):
    """p_lowc (n,) of mixture steps from their components' rows (their steps ``step``), as
    ``_assess_mixture`` weighs them (0 at a step without rows)."""
    kernel = _compiled_mixture()
    if kernel is not None:
        p = _mixture_call(kernel, step, logw, cz, cP, n, xi, config, True)[3]
        return np.nan_to_num(p, nan=0.0)
    w = np.exp(logw)
    counts = _sample_counts(w, xi.shape[0])
    p = np.empty(step.size)
    for mc in np.unique(counts):
        sub = np.flatnonzero(counts == mc)
        blk = max(1, BLOCK_SAMPLES // mc)
        for a in range(0, sub.size, blk):
            sl = sub[a:a + blk]
            p[sl] = _kernel(cz[sl], cP[sl], config, xi[:mc], lowc_only=True)
    total = np.bincount(step, weights=w, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.bincount(step, weights=w * p, minlength=n)
        return np.where(total > 0, acc / total, 0.0)


def lowc_defined(z, P, live):
    """(N,) where ``lowc_probability`` (and ``assess``) give a p_lowc: a live track with a
    finite estimate at a positive 1/r; elsewhere NaN. (A mixture whose components all fail
    these tests has p_lowc 0: defined.)"""
    compiled = _compiled()
    if compiled is not None:
        return compiled.defined_rows(np.ascontiguousarray(z, float), np.ascontiguousarray(P, float),
                            np.ascontiguousarray(live, bool))
    z = np.asarray(z, float)
    return np.asarray(live, bool) & np.all(np.isfinite(z), axis=-1) \
        & np.all(np.isfinite(P), axis=(-1, -2)) & (z[:, 0] > 0)


# ------------------------------------------------------------------ alerting


class FrameAlerts:
    """The alert rule of N runs frame by frame (``alert_step``'s alerts, exactly), with
    p_lowc evaluated only where it can change an alert.

    An alert at frame k needs the last ``alert_confirm_steps`` (c) frames all at or above the
    threshold, so one frame known below it settles every alert of the c frames from it on, and
    the frames before it never matter again. ``step`` keeps the inputs of the last c frames and
    evaluates them lazily, newest first: nothing while a frame of the window is known below
    the threshold, else the frames not yet evaluated until one is below (a run whose p_lowc
    stays low costs one evaluation every c frames; one at or above the threshold, one a frame).
    An evaluation is ``lowc_probability`` of that frame, the same bits as ``assess`` gives
    it; where p_lowc is defined is known without evaluating (``lowc_defined``).

    ``values()`` (N, K): the p_lowc evaluated, NaN where it was not needed."""

    def __init__(self, n, config: DaaConfig):
        self.n, self.config = n, config
        self.confirm = c = config.alert_confirm_steps
        self.threshold = config.alert_probability
        self.k = 0
        self._inputs = [None] * c  # frame k's inputs in slot k % c: the last c frames
        self._hit = np.zeros((n, c), np.int8)  # 1 at or above, 0 below, -1 not evaluated
        self._values = []  # per frame (N,) the p_lowc evaluated, NaN elsewhere
        self._no_alert = np.zeros(n, bool)

    def step(self, z, P, live, mixture=None):
        """Frame k's tracks (as ``lowc_probability`` takes them) -> (alert (N,), defined
        (N,)) at frame k."""
        k, c = self.k, self.confirm
        defined = lowc_defined(z, P, live)
        slot = k % c
        self._inputs[slot] = (z, P, mixture)
        hit = self._hit
        # undefined is below the threshold (NaN breaks the run), known without evaluating
        hit[:, slot] = np.where(defined, -1, 0)
        self._values.append(np.full(self.n, np.nan))
        self.k += 1
        if k + 1 < c:
            return self._no_alert, defined
        need = ~(hit == 0).any(axis=1)  # no frame of the window known below the threshold
        if not need.any():
            return self._no_alert, defined
        newest_first = [(k - a) % c for a in range(c)]
        while True:
            # each run that may still alert: its newest frame not yet evaluated
            open_ = hit[:, newest_first] == -1
            todo_runs = need & open_.any(axis=1)
            if not todo_runs.any():
                return need, defined
            age = np.argmax(open_, axis=1)
            for a in np.unique(age[todo_runs]):
                todo = todo_runs & (age == a)
                s = newest_first[a]
                p = self._evaluate(k - a, todo)
                self._values[k - a][todo] = p[todo]
                hit[todo, s] = p[todo] >= self.threshold
            need &= ~(hit == 0).any(axis=1)

    def _evaluate(self, j, runs):
        z, P, mixture = self._inputs[j % self.confirm]
        return lowc_probability(z, P, runs, self.config, mixture)

    def values(self):
        return np.stack(self._values, axis=1) if self._values else np.zeros((self.n, 0))


def alerts(p_lowc, threshold, confirm_steps):
    """(N, K) bool: p_lowc has been at or above ``threshold`` for the last ``confirm_steps``
    steps (a step without an estimate, NaN, breaks the run)."""
    p_lowc = np.asarray(p_lowc, float)
    hit = np.nan_to_num(p_lowc, nan=-1.0) >= threshold
    # alert_step's count reaches confirm_steps where the last confirm_steps steps all hit:
    # a window sum of the hits (integers: exact)
    total = np.concatenate([np.zeros((hit.shape[0], 1), np.int64),
                            np.cumsum(hit, axis=1, dtype=np.int64)], axis=1)
    c = int(confirm_steps)
    out = np.zeros(p_lowc.shape, bool)
    if c <= hit.shape[1]:
        out[:, c - 1:] = total[:, c:] - total[:, :-c] == c
    return out


def alert_step(count, p_lowc, threshold, confirm_steps):
    """One step of ``alerts`` (a closed loop's frame): the steps in a row at or above the
    threshold so far (N,) and this step's p_lowc (N,) -> (the new counts, the alerts)."""
    hit = np.nan_to_num(np.asarray(p_lowc, float), nan=-1.0) >= threshold
    count = np.where(hit, count + 1, 0)
    return count, count >= confirm_steps


def first_time(flags, t):
    """(N,) time of the first true flag per run, NaN where none."""
    flags = np.asarray(flags, bool)
    first = np.argmax(flags, axis=1)
    return np.where(flags.any(axis=1), np.asarray(t, float)[first], np.nan)


# ------------------------------------------------------------------ truth and scores


# Steps per sample interval at which truth_losses looks for a loss on the flown path (each the
# exact interval of its straight line: a loss shorter than a step is found too); a start is
# then placed on the path itself (measured against a dense reference: within 3e-7 s with 5,
# 10 or 20 steps on turning paths at 10 Hz; 4 steps cost 5x the one straight line per sample)
TRUTH_SUBSTEPS = 4


def _flown_between(x0, x1, h, u):
    """The relative state at fraction u of a sample interval of h seconds, on the cubic
    Hermite path through both samples' positions and velocities (x0, x1 (..., 6)): the flown
    path to O(h^4) in position and O(h^3) in velocity, a turn's change of direction included."""
    p0, v0, p1, v1 = x0[..., :3], x0[..., 3:] * h, x1[..., :3], x1[..., 3:] * h
    u2, u3 = u * u, u * u * u
    p = ((2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * v0 + (3 * u2 - 2 * u3) * p1
         + (u3 - u2) * v1)
    v = ((6 * u2 - 6 * u) * p0 + (3 * u2 - 4 * u + 1) * v0 + (6 * u - 6 * u2) * p1
         + (3 * u2 - 2 * u) * v1) / h
    return np.concatenate([p, v], axis=-1)


def truth_losses(x_true, t, volume: Volume, substeps=TRUTH_SUBSTEPS):
    """Loss of ``volume`` along true trajectories sampled on a grid: x_true (N, K, 6) Cartesian
    relative states at times t (K,). Between samples the flown path is the cubic Hermite curve
    through the samples' positions and velocities, searched in ``substeps`` steps, each the
    exact straight-line interval of its state over its step (a loss that begins and ends
    between samples is found), and a loss's start is then bisected on the path's own states:
    a modified-tau loss starts where the turning velocity says (holding each sample's velocity
    over its 10 Hz interval moved do365's starts by up to 0.1-0.2 s).

    Returns ``in_loss`` (N, K) (a violation within [t_k, t_k+1]; the last sample: at t_K) and
    ``start`` (N, K) its absolute start time, NaN where none.
    """
    t = np.asarray(t, float)
    x = np.asarray(x_true, float)
    start = np.full(x.shape[:-1], np.nan)
    if len(t) > 1:
        dt = np.diff(t)
        h = np.broadcast_to(dt[:, None], x[:, :-1, :1].shape)
        step = dt / substeps
        frac = np.full(start[:, :-1].shape, np.nan)  # where in the interval it starts (0-1)
        for j in range(substeps):  # earliest step first: the first found is the start
            xj = x[:, :-1] if j == 0 else _flown_between(x[:, :-1], x[:, 1:], h, j / substeps)
            t_in, _ = loss_interval(xj, volume, step)
            found = np.isnan(frac) & np.isfinite(t_in)
            frac = np.where(found, (j + t_in / step) / substeps, frac)
        # In loss at a sample, not in the interval before: the path entered in its last step,
        # which that step's line missed
        late = np.zeros_like(frac, bool)
        late[:, 1:] = (frac[:, 1:] == 0.0) & np.isnan(frac[:, :-1])
        frac[:, :-1] = np.where(late[:, 1:], 1.0, frac[:, :-1])
        _refine_starts(x, h, frac, volume, substeps)
        start[:, :-1] = t[:-1] + frac * dt
    t_in, _ = loss_interval(x[:, -1], volume, 0.0)
    start[:, -1] = np.where(np.isfinite(t_in), t[-1], np.nan)
    return np.isfinite(start), start


def _refine_starts(x, h, frac, volume, substeps, iterations=30):
    """Move each loss that starts within a sample interval (``frac``, in place) to where the
    flown path itself enters the volume: bisection on the instant's predicate over the step in
    which it begins, from outside at its start to inside at its end (the straight line over a
    step is the flown path to a few mm, but modified tau follows the velocity's turn)."""
    at = frac * substeps
    j = np.floor(at)
    # inside step j, or at its start after a step whose line missed what the path met
    inside = np.isfinite(frac) & ((at > j) | (j > 0))
    n, k = np.nonzero(inside)
    if not n.size:
        return
    x0, x1, hh = x[n, k], x[n, k + 1], h[n, k]

    def violated(u):
        return np.isfinite(loss_interval(_flown_between(x0, x1, hh, u[:, None]), volume,
                                         0.0)[0])

    first = j[n, k] - (at[n, k] == j[n, k])  # the step in which it begins
    lo, hi = first / substeps, (first + 1) / substeps
    ok = violated(hi) & ~violated(lo)  # a bracket: else the line's own start is kept
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        hit = violated(mid)
        lo, hi = np.where(hit, lo, mid), np.where(hit, mid, hi)
    frac[n[ok], k[ok]] = hi[ok]


def loss_ahead(start, t, lookahead_s):
    """(N, K) bool: the truth loses the volume within [t_k, t_k + lookahead] (``start`` from
    ``truth_losses``); the run's end truncates the window."""
    nxt = np.where(np.isfinite(start), start, np.inf)
    nxt = np.minimum.accumulate(nxt[:, ::-1], axis=1)[:, ::-1]
    return nxt <= np.asarray(t, float) + lookahead_s


class DaaSums:
    """Per-chunk sums for the batch's scores, added in chunk order like ``MetricSums``:
    reliability bins of p_lowc over all live steps, and the Brier score per step."""

    FIELDS = ("rel_n", "rel_p", "rel_o", "brier_sq", "brier_n")

    def __init__(self, arrays):
        self.arrays = arrays

    @classmethod
    def from_arrays(cls, p_lowc, outcome):
        p = np.asarray(p_lowc, float)
        o = np.asarray(outcome, float)
        ok = np.isfinite(p)
        bins = np.minimum((np.where(ok, p, 0.0) * RELIABILITY_BINS).astype(int),
                          RELIABILITY_BINS - 1)
        a = {}
        for name, w in (("rel_n", ok.astype(float)), ("rel_p", np.where(ok, p, 0.0)),
                        ("rel_o", np.where(ok, o, 0.0))):
            a[name] = np.bincount(bins[ok], weights=w[ok], minlength=RELIABILITY_BINS)
        a["brier_sq"] = np.where(ok, (p - o) ** 2, 0.0).sum(axis=0)
        a["brier_n"] = ok.sum(axis=0).astype(float)
        return cls(a)

    def __add__(self, other):
        return DaaSums({f: self.arrays[f] + other.arrays[f] for f in self.FIELDS})

    def save(self, path):
        np.savez(path, **self.arrays)

    @classmethod
    def load(cls, path):
        with np.load(path) as f:
            return cls({k: f[k] for k in cls.FIELDS})

    def finish(self):
        a = self.arrays
        with np.errstate(invalid="ignore", divide="ignore"):
            n = a["rel_n"]
            return {
                "brier": np.where(a["brier_n"] > 0, a["brier_sq"] / a["brier_n"], np.nan),
                "brier_n": a["brier_n"].astype(int),
                "brier_all_steps": a["brier_sq"].sum() / a["brier_n"].sum()
                if a["brier_n"].sum() > 0 else np.nan,
                "reliability": {
                    "bin_edges": np.linspace(0.0, 1.0, RELIABILITY_BINS + 1),
                    "count": n.astype(int),
                    "mean_predicted": np.where(n > 0, a["rel_p"] / n, np.nan),
                    "observed_frequency": np.where(n > 0, a["rel_o"] / n, np.nan),
                },
            }


def alerting_figures(lowc, lowc_start, alert_time):
    """Per-batch alerting counts from per-run truth (lowc, its start) and alert times (NaN if
    none): a loss is missed when it was never alerted or alerted after it began; an alert is
    false when the run never lost well clear."""
    lowc = np.asarray(lowc, bool)
    start = np.asarray(lowc_start, float)
    at = np.asarray(alert_time, float)
    alerted = np.isfinite(at)
    lead = start - at
    in_time = lowc & alerted & (lead >= 0)
    leads = lead[in_time]
    return {
        "runs": int(lowc.size),
        "lowc_runs": int(lowc.sum()),
        "alerted_runs": int(alerted.sum()),
        "missed_alerts": int((lowc & ~in_time).sum()),
        "false_alerts": int((alerted & ~lowc).sum()),
        "median_alert_lead_s": float(np.median(leads)) if leads.size else None,
    }


def pooled_alerting(sets, threshold, confirm_steps):
    """``alerting_figures`` over several batches at one rule, pooled run by run: ``sets`` holds
    (t (K,), p_lowc (N, K), lowc (N,), lowc_start (N,)) per batch (K may differ)."""
    lowc, start, at = [], [], []
    for t, p, lc, st in sets:
        lowc.append(np.asarray(lc, bool))
        start.append(np.asarray(st, float))
        at.append(first_time(alerts(p, threshold, confirm_steps), t))
    return alerting_figures(np.concatenate(lowc), np.concatenate(start), np.concatenate(at))


def choose_operating_point(sets, thresholds, confirms, max_missed_share=0.02):
    """The alert rule (threshold, confirm_steps) chosen on tuning batches: of the rules whose
    pooled missed share is at most ``max_missed_share``, the one with the fewest false
    alerts; ties go to the longer median lead, then to the lower threshold. A missed loss
    costs safety and a false alert only a nuisance maneuver, so misses bound and false alerts
    rank. None when no rule keeps the misses that low."""
    best, key = None, None
    for thr in thresholds:
        for m in confirms:
            f = pooled_alerting(sets, thr, m)
            if f["missed_alerts"] > max_missed_share * max(f["lowc_runs"], 1):
                continue
            lead = -np.inf if f["median_alert_lead_s"] is None else f["median_alert_lead_s"]
            k = (f["false_alerts"], -lead, thr, m)
            if key is None or k < key:
                best, key = (float(thr), int(m), f), k
    return best


def weighted_reliability(p_lowc, outcome, weights):
    """The reliability bins of ``DaaSums`` with each step weighted: (N, K) p_lowc and outcome,
    (N,) run weights (an importance-sampled set's, which carry it back to the nominal
    encounters). Adds ``effective_steps`` per bin, (sum w)^2 / sum w^2: the steps an unweighted
    bin would need for the same sampling error (steps within a run are not independent, so
    it is an upper bound)."""
    p = np.asarray(p_lowc, float)
    o = np.asarray(outcome, float)
    w = np.broadcast_to(np.asarray(weights, float)[:, None], p.shape)
    ok = np.isfinite(p) & np.isfinite(o)
    bins = np.minimum((p[ok] * RELIABILITY_BINS).astype(int), RELIABILITY_BINS - 1)
    sw = np.bincount(bins, weights=w[ok], minlength=RELIABILITY_BINS)
    sw2 = np.bincount(bins, weights=w[ok] ** 2, minlength=RELIABILITY_BINS)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "bin_edges": np.linspace(0.0, 1.0, RELIABILITY_BINS + 1),
            "count": np.bincount(bins, minlength=RELIABILITY_BINS),
            "mean_predicted": np.where(sw > 0, np.bincount(
                bins, weights=(w * p)[ok], minlength=RELIABILITY_BINS) / sw, np.nan),
            "observed_frequency": np.where(sw > 0, np.bincount(
                bins, weights=(w * o)[ok], minlength=RELIABILITY_BINS) / sw, np.nan),
            "effective_steps": np.where(sw2 > 0, sw ** 2 / sw2, 0.0),
        }
