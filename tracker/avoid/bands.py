"""Probabilistic bands: the probability of a loss of well clear within the look-ahead under a
track's distribution, with the own-ship on a maneuver's path.

A track is a Gaussian mixture in modified spherical coordinates, batch-first: log-weights
(N, C), z (N, C, 6), P (N, C, 6, 6) (a single Gaussian is C = 1 with weight 0). The intruder
keeps its estimated straight line (it does not react); the own-ship flies a path given as its
offsets D(t) = (north, east, up) from its own straight line (``tracker.avoid.paths``).

With the own-ship's offsets the relative position of a sample is p(t) = r u(t) - D(t),
u(t) = u0 + w t its unit-range trajectory (line of sight and relative velocity over range, from
z2..z6), r = 1/z1. The straight-line kernel of :mod:`tracker.daa` integrates z1 exactly because
there every condition reads "r <= threshold"; with D(t) != 0 both conditions of the cylinder
still give an interval of z1 at each time:

- horizontally |r u_h(t) - D_h(t)| <= DTHR is a quadratic in 1/r: a ray while |D_h| < DTHR, a
  finite interval once the own-ship is more than DTHR off its straight path;
- vertically |r q(t) - D_z(t)| <= ZTHR reads D_z - ZTHR <= q / z1 <= D_z + ZTHR: a ray or a
  finite interval of z1 by the signs of q and the two bounds (the ray z1 >= |q| / ZTHR when
  D_z = 0, the straight-line kernel's condition).

So the kernel keeps z1 exact and puts time on a grid (``time_step_s``, 0.1 s):

- at every grid time the violating z1 form the intersection of the two intervals;
- a sample of z2..z6 loses well clear within the look-ahead exactly when z1 falls in the union
  of those intervals over time. The violating z1 vary continuously with time, so over a run of
  consecutive violating grid times their union is one interval, [min lo, max hi] over the run;
  z1 given z2..z6 is Gaussian (the Cholesky factor of :mod:`tracker.daa`), so the union's
  probability is exact: the runs (one, mostly) sorted by lower end, each adds the Gaussian mass
  that the ones before it did not cover;
- the samples of z2..z6 are :mod:`tracker.daa`'s fixed Sobol points, so a band depends on the
  state only.

The only approximation is the grid: a violation shorter than a step can be missed, an entry
moves by at most a step, and a run's interval reads its ends at the grid's times. Where numba
is installed the kernel runs compiled (``tracker.avoid.compiled``: the same intervals swept in
place, equal to rounding). Only
cylinders (TTHR = 0) are supported: on a curved path the modified-tau condition is not a
condition on a point.

**Components and samples.** A mixture's bands read its largest components holding
``mixture_mass`` (99.9 %) of its weight: the components left out move a band by at most 0.001.
Of those, the largest holding ``sample_mass`` (90 %) are read with ``samples`` points (32) and
the others with the first ``light_samples`` (8) of the same points: a band is the weighted sum
of its components' bands, each in [0, 1], so this moves it by exactly
sum over the light components of w_c (p_c,8 - p_c,32), at most their weight (1 - sample_mass):
``tests/tracker/test_avoid.py`` checks the identity and measures the difference on tracks.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ..daa import _ORDER, Volume, _conditional_factor, _unit_trajectories, standard_normal_points
from .paths import own_offsets

# State-samples per kernel block (the grid multiplies it: keeps the temporaries small).
BLOCK_SAMPLE_TIMES = 1 << 20


def time_grid(lookahead_s, step_s, start_s=0.0):
    """The kernel's grid: start_s + [0, step, 2 step, ..., lookahead] (the end included)."""
    t = np.arange(int(np.floor(lookahead_s / step_s + 1e-9)) + 1) * step_s
    t = np.append(t, lookahead_s) if t[-1] < lookahead_s - 1e-9 else t
    return start_s + t


# ------------------------------------------------------------------ the kernel


def _union_mass(lo, hi, mu, sd):
    """Gaussian N(mu, sd) mass of the union over the last axis of the intervals [lo, hi]
    (empty ones are lo = hi = inf). lo, hi (..., G); mu, sd broadcast to (...).

    Where every interval is a ray [lo, inf) the union is [min lo, inf); only the rows with a
    finite interval are sorted."""
    shape = lo.shape[:-1]
    mu = np.broadcast_to(mu, shape)
    sd = np.broadcast_to(sd, shape)
    bounded = np.any(np.isfinite(hi), axis=-1)
    with np.errstate(invalid="ignore"):
        first = np.min(lo, axis=-1)
        out = np.where(np.isfinite(first), ndtr((mu - first) / sd), 0.0)
    if bounded.any():
        out[bounded] = _sorted_union_mass(lo[bounded], hi[bounded], mu[bounded], sd[bounded])
    return out


def _sorted_union_mass(lo, hi, mu, sd):
    """``_union_mass`` by sorting the intervals (R, G): each adds the mass the ones before it
    (by lower end) did not cover."""
    order = np.argsort(lo, axis=-1, kind="stable")
    lo = np.take_along_axis(lo, order, axis=-1)
    hi = np.take_along_axis(hi, order, axis=-1)
    covered = np.maximum.accumulate(hi, axis=-1)
    start = np.maximum(lo, np.concatenate([np.full(lo.shape[:-1] + (1,), -np.inf),
                                           covered[..., :-1]], axis=-1))
    mu, sd = mu[..., None], sd[..., None]
    with np.errstate(invalid="ignore"):
        a = ndtr((start - mu) / sd)
        b = ndtr((hi - mu) / sd)
        mass = np.where(hi > start, b - a, 0.0)
    return mass.sum(axis=-1)


def _samples(z, P, xi):
    """The kernel's samples of S Gaussians: z1's conditional mean (S, M) and sigma (S,), and
    the unit-range trajectories px, py, bx, by, q0, wq (S, M) (``tracker.daa``'s)."""
    L = _conditional_factor(P)
    mu = z[:, _ORDER]
    dev = np.matmul(L, xi.T).transpose(1, 0, 2)  # (6, S, M), one product per state
    zs = mu.T[:, :, None] + dev
    cond_mu = zs[5] - L[:, 5, 5, None] * xi[None, :, 5]  # (S, M)
    return cond_mu, np.ascontiguousarray(L[:, 5, 5]), _unit_trajectories(zs[:5])


@functools.lru_cache(maxsize=1)
def _compiled():
    """The compiled kernel (``tracker.avoid.compiled``) where numba is installed, else None."""
    import importlib.util

    if importlib.util.find_spec("numba") is None:
        return None
    from .compiled import band_kernel

    return band_kernel


def _block_probability(z, P, paths, path_of, volume: Volume, t, xi, compiled=True):
    """p_lowc (S, J) for S Gaussians z (S, 6), P (S, 6, 6), state s with the own-ship offsets
    paths[path_of[s]] ((J, G, 3) north, east, up on the grid t (G,)): compiled where numba is
    (``compiled``), else numpy."""
    return _sampled_block(*_samples(z, P, xi), paths, path_of, volume, t, compiled)


def _sampled_block(cond_mu, sd, traj, paths, path_of, volume: Volume, t, compiled=True):
    """``_block_probability`` of Gaussians already sampled (``_samples``)."""
    kernel = _compiled() if compiled else None
    if kernel is not None:
        return kernel(cond_mu, sd, *(np.ascontiguousarray(a) for a in traj),
                      np.ascontiguousarray(paths), np.ascontiguousarray(path_of),
                      np.ascontiguousarray(t), volume.dthr_m, volume.zthr_m)
    return _sampled_block_numpy(cond_mu, sd, traj, paths[path_of], volume, t)


def vertical_interval(q, dz, zthr):
    """The z1 > 0 with |q / z1 - dz| <= zthr: [lo, hi] (lo = inf where none), elementwise."""
    a, b = dz - zthr, dz + zthr
    with np.errstate(invalid="ignore", divide="ignore"):
        up = q > 0.0
        down = q < 0.0
        lo = np.where(up, np.where(b > 0.0, q / b, np.inf),
                      np.where(down, np.where(a < 0.0, q / a, np.inf),
                               np.where((a <= 0.0) & (b >= 0.0), 0.0, np.inf)))
        hi = np.where(up, np.where(a > 0.0, q / a, np.inf),
                      np.where(down, np.where(b < 0.0, q / b, np.inf), np.inf))
    return lo, hi


def _block_probability_numpy(z, P, offsets, volume: Volume, t, xi):
    """``_block_probability`` in numpy arrays (states x samples x paths x times)."""
    return _sampled_block_numpy(*_samples(z, P, xi), offsets, volume, t)


def _sampled_block_numpy(cond_mu, sd, traj, offsets, volume: Volume, t):
    px, py, bx, by, q0, wq = traj
    cond_sd = np.broadcast_to(sd[:, None], cond_mu.shape)
    tt = t[None, None, :]
    ax = px[..., None] + bx[..., None] * tt  # (S, M, G)
    ay = py[..., None] + by[..., None] * tt
    A = ax * ax + ay * ay
    q = (q0[..., None] + wq[..., None] * tt)[:, :, None]  # (S, M, 1, G)
    Dx, Dy, Dz = (offsets[..., i][:, None] for i in range(3))  # (S, 1, J, G)
    B = ax[:, :, None] * Dx + ay[:, :, None] * Dy  # (S, M, J, G)
    C = Dx * Dx + Dy * Dy - volume.dthr_m ** 2  # (S, 1, J, G)
    A = A[:, :, None]
    lo_v, hi_v = vertical_interval(q, Dz, volume.zthr_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = B * B - A * C
        s = np.sqrt(np.maximum(disc, 0.0))
        # |z1 u_h - ... |: the roots of C z^2 - 2 B z + A in z = z1, in their stable forms.
        ray = C < 0.0  # |D| < DTHR: every z1 beyond the positive root violates
        lo_ray = np.where(B >= 0.0, A / (B + s), (B - s) / C)
        band = (~ray) & (disc >= 0.0) & (B > 0.0)  # both roots positive: a finite interval
        lo_band = A / (B + s)
        hi_band = np.where(C > 0.0, (B + s) / C, np.inf)
        lo = np.where(ray, lo_ray, lo_band)
        hi = np.where(ray, np.inf, hi_band)
        lo = np.maximum(lo, lo_v)
        hi = np.minimum(hi, hi_v)
        ok = (ray | band) & (lo <= hi) & np.isfinite(lo)
    lo, hi = _run_intervals(lo, hi, ok)
    mass = _union_mass(lo, hi, cond_mu[:, :, None], cond_sd[:, :, None])  # (S, M, J)
    return mass.mean(axis=1)


def _run_intervals(lo, hi, ok):
    """Each run of consecutive violating grid times (``ok``, the last axis) as one interval
    [min lo, max hi] over the run, in the run's first slot (the others empty: lo = hi = inf).
    The violating z1 vary continuously with time, and the union of a continuous family of
    intervals over a connected set of times is an interval: the grid's times stand for the
    continuous ones between them."""
    shape = lo.shape
    g = shape[-1]
    ok = ok.reshape(-1, g)
    lo, hi = lo.reshape(-1, g), hi.reshape(-1, g)
    start = ok & ~np.concatenate([np.zeros((ok.shape[0], 1), bool), ok[:, :-1]], axis=1)
    run = np.cumsum(start, axis=1) - 1
    rows = np.broadcast_to(np.arange(ok.shape[0])[:, None], ok.shape)
    run_lo = np.full(ok.shape, np.inf)
    run_hi = np.full(ok.shape, -np.inf)
    np.minimum.at(run_lo, (rows[ok], run[ok]), lo[ok])
    np.maximum.at(run_hi, (rows[ok], run[ok]), hi[ok])
    run_hi = np.where(np.isfinite(run_lo), run_hi, np.inf)
    return run_lo.reshape(shape), run_hi.reshape(shape)


# ------------------------------------------------------------------ mixtures


def normalised_weights(log_weights, z, P, live=None):
    """Weights (N, C) normalised per run over its finite components, and the runs (indices)
    with a live track that has some."""
    log_w = np.asarray(log_weights, float)
    n = log_w.shape[0]
    live = np.ones(n, bool) if live is None else np.asarray(live, bool)
    finite = np.all(np.isfinite(z), axis=-1) & np.all(np.isfinite(P), axis=(-1, -2)) \
        & (z[..., 0] > 0)
    with np.errstate(invalid="ignore", over="ignore"):
        w = np.exp(log_w - np.max(log_w, axis=1, keepdims=True))
        w = np.where(finite, w, 0.0)
        w = w / w.sum(axis=1, keepdims=True)
    runs = np.flatnonzero(live & np.all(np.isfinite(w), axis=1) & (w.sum(axis=1) > 0))
    return w, runs


def leading_components(w, mass):
    """Normalised weights (N, C) with each row's smallest components dropped, as many as
    together hold at most 1 - ``mass``, the rest renormalised."""
    return _split_components(w, mass)[0]


def _split_components(w, mass, heavy_mass=1.0):
    """``leading_components``' weights, and a mask (N, C) of the kept components that come
    after the largest ones holding ``heavy_mass`` of the weight (the light ones)."""
    order = np.argsort(-w, axis=1, kind="stable")
    sw = np.take_along_axis(w, order, axis=1)
    before = np.cumsum(sw, axis=1) - sw  # the mass of the larger ones
    keep_sorted = before < mass
    light_sorted = keep_sorted & (before >= heavy_mass)
    keep = np.zeros_like(keep_sorted)
    light = np.zeros_like(keep_sorted)
    np.put_along_axis(keep, order, keep_sorted, axis=1)
    np.put_along_axis(light, order, light_sorted, axis=1)
    w = np.where(keep, w, 0.0)
    with np.errstate(invalid="ignore"):
        return w / w.sum(axis=1, keepdims=True), light


@dataclass
class TrackSamples:
    """Tracks read as the kernel's samples, for any number of paths: per tier (the largest
    components holding ``sample_mass`` of a mixture's weight, the others), each component's
    run (0..n-1), weight and samples (``_samples``)."""

    n: int
    runs: np.ndarray  # the runs with a live, finite track
    tiers: list  # (run (S,), weight (S,), cond_mu (S, M), sd (S,), traj: 6 arrays (S, M))

    @staticmethod
    def concat(parts):
        """The tracks of ``parts`` (each TrackSamples) as one batch, in their order."""
        n = 0
        runs, tiers = [], {}
        for part in parts:
            runs.append(part.runs + n)
            for k, (r, w, mu, sd, traj) in enumerate(part.tiers):
                tiers.setdefault(k, []).append((r + n, w, mu, sd, traj))
            n += part.n
        out = []
        for k in sorted(tiers):
            items = tiers[k]
            out.append((np.concatenate([x[0] for x in items]),
                        np.concatenate([x[1] for x in items]),
                        np.concatenate([x[2] for x in items]),
                        np.concatenate([x[3] for x in items]),
                        tuple(np.concatenate([x[4][i] for x in items]) for i in range(6))))
        return TrackSamples(n, np.concatenate(runs) if runs else np.zeros(0, int), out)


def track_samples(log_weights, z, P, samples=32, mixture_mass=1.0 - 1e-3, sample_mass=0.9,
                  light_samples=8, live=None) -> TrackSamples:
    """N tracks (mixtures) as ``TrackSamples``: the largest components holding
    ``sample_mass`` of a mixture's weight with ``samples`` points, the others (up to
    ``mixture_mass``) with the first ``light_samples`` of them."""
    z = np.asarray(z, float)
    P = np.asarray(P, float)
    n = z.shape[0]
    w, runs = normalised_weights(log_weights, z, P, live)
    tiers = []
    if runs.size:
        light_n = min(light_samples, samples)
        w, light = _split_components(w, mixture_mass, sample_mass if light_n < samples else 1.0)
        for is_light, m in ((False, samples), (True, light_n)):
            comp_run, comp = np.nonzero((w[runs] > 0) & (light[runs] == is_light))
            if not comp_run.size:
                continue
            comp_run = runs[comp_run]
            xi = standard_normal_points(samples)[:m]
            cond_mu, sd, traj = _samples(z[comp_run, comp], P[comp_run, comp], xi)
            tiers.append((comp_run, w[comp_run, comp], cond_mu, sd,
                          tuple(np.ascontiguousarray(a) for a in traj)))
    return TrackSamples(n, runs, tiers)


def sampled_probabilities(ts: TrackSamples, paths, t, volume: Volume, compiled=True):
    """p_lowc (N, J) of ``TrackSamples`` with the own-ship on each of its run's paths
    (N, J, G, 3) (offsets north, east, up on the grid t (G,)); NaN where a run has no live,
    finite track."""
    paths = np.asarray(paths, float)
    n, n_j = paths.shape[0], paths.shape[1]
    out = np.full((n, n_j), np.nan)
    if not ts.runs.size:
        return out
    total = np.zeros((n, n_j))
    for comp_run, w, cond_mu, sd, traj in ts.tiers:
        m = cond_mu.shape[1]
        p = np.empty((comp_run.size, n_j))
        # (the numpy kernel's temporaries grow with the block; the compiled one has none)
        block = comp_run.size if compiled and _compiled() is not None else \
            max(1, BLOCK_SAMPLE_TIMES // (m * n_j * t.size))
        for a in range(0, comp_run.size, block):
            sl = slice(a, a + block)
            p[sl] = _sampled_block(cond_mu[sl], sd[sl], tuple(x[sl] for x in traj), paths,
                                   comp_run[sl], volume, t, compiled)
        np.add.at(total, comp_run, w[:, None] * p)
    out[ts.runs] = total[ts.runs]
    return out


def path_probabilities(log_weights, z, P, paths, t, volume: Volume, samples=32,
                       mixture_mass=1.0 - 1e-3, sample_mass=0.9, light_samples=8, live=None,
                       compiled=True):
    """p_lowc (N, J) of N tracks (mixtures) with the own-ship on each of its run's paths
    (N, J, G, 3) (offsets north, east, up on the grid t (G,)); NaN where a run has no live,
    finite track. The largest components holding ``sample_mass`` of a mixture's weight are
    read with ``samples`` points, the others (up to ``mixture_mass``) with ``light_samples``."""
    ts = track_samples(log_weights, z, P, samples, mixture_mass, sample_mass, light_samples,
                       live)
    return sampled_probabilities(ts, paths, t, volume, compiled)


def band_probabilities(log_weights, z, P, own_velocity, changes_rad, config, live=None,
                       compiled=True):
    """The level heading bands: p_lowc (N, J) of each heading change (J,), or of each run's
    own (N, J), turning at ``config.turn_rate_rad_s``, for N tracks and the own-ship's
    velocity (N, 3) NED. NaN where a run has no live, finite track (``live`` (N,))."""
    z = np.asarray(z, float)
    n = z.shape[0]
    changes = np.asarray(changes_rad, float)
    changes = np.broadcast_to(changes if changes.ndim == 2 else np.atleast_1d(changes)[None],
                              (n, np.atleast_1d(changes).shape[-1]))
    v = np.asarray(own_velocity, float)
    t = time_grid(config.lookahead_s, config.time_step_s)
    horizontal = own_offsets(np.hypot(v[:, 0], v[:, 1]), np.arctan2(v[:, 1], v[:, 0]), changes,
                             config.turn_rate_rad_s, t)
    paths = np.concatenate([horizontal, np.zeros(horizontal.shape[:-1] + (1,))], axis=-1)
    return path_probabilities(log_weights, z, P, paths, t, config.volume, config.samples,
                              config.mixture_mass, config.sample_mass, config.light_samples,
                              live, compiled)
