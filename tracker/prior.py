"""What a real system knows of an intruder at its first bearing: the bearings-only prior.

At first detection an electro-optical detect-and-avoid system has the bearing, its camera's
detection range and the speeds intruders fly; it does not know the intruder's heading. The
prior states exactly that, for the relative state [p, v] (NED, target minus own-ship):

- line of sight: the first bearing (level frame) with its noise R, a flat prior on the angles;
- range: uniform over ``range_m`` = [lo, hi] along that line of sight;
- the intruder's horizontal ground speed: uniform over ``speed_mps`` = [lo, hi];
- its heading: uniform over 360 deg, independent of everything else;
- its vertical speed: N(0, ``climb_sigma_mps``^2);
- the own-ship's velocity: known (navigation), so v = v_target - v_own.

``sample`` draws it exactly (the particle reference starts there); ``moments`` gives its
Cartesian mean and covariance (the posterior Cramér-Rao bound's prior information);
``mixture`` approximates it by a Gaussian mixture in modified spherical coordinates, one
component per cell of range x heading x speed (the tracker's bank starts there). A user's
guess of range or closing speed narrows it as a Gaussian pseudo-measurement of the range or the
range rate (``narrowed``), applied to every component with its own likelihood.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .msc import los_basis

# An intruder can enter the camera's field of regard at any range (one overtaking from
# behind, one climbing into the view): on daa-risk 14 of 180 runs had their first bearing
# within 500 m, the nearest at 83 m. The prior reaches down to this (a third of DO-365's NMAC
# radius, 500 ft) whatever the camera; without a stated detection range it reaches out to the
# second.
NEAREST_FIRST_DETECTION_M = 50.0
FARTHEST_FIRST_DETECTION_M = 5000.0


def detection_range_prior(max_detection_range_m=None):
    """The range interval [lo, hi] (m) of the bearings prior for a camera whose detections
    reach out to ``max_detection_range_m`` (None or 0: not stated): every range at which a
    first bearing can come, from ``NEAREST_FIRST_DETECTION_M`` to the detection model's largest
    range. A detection model (a hard cut, a declaration curve) calls it with the farthest range
    at which it can declare a detection."""
    hi = FARTHEST_FIRST_DETECTION_M if not max_detection_range_m else \
        float(max_detection_range_m)
    if not hi > NEAREST_FIRST_DETECTION_M:
        raise ValueError(f"a largest detection range of {hi:g} m leaves no prior range: it must "
                         f"exceed {NEAREST_FIRST_DETECTION_M:g} m")
    return (NEAREST_FIRST_DETECTION_M, hi)


DEFAULT_RANGE_M = detection_range_prior()

# The widest range cell (hi / lo of one geometric cell) whose Gaussian in 1/r an MSC-EKF holds:
# the default 16 cells over 50 m - 2.5 NM are 1.33 wide; on thesis-A, 200 runs (seed 2), cells
# of 1.47 keep every track, 1.78 and wider lose tracks to divergence (docs/design.md).
MAX_RANGE_CELL_RATIO = 1.5
# The range rule keeps 1/r within [1/100 km, 1/1 m] (tracker.ekf): the prior lies inside.
PRIOR_RANGE_LIMITS_M = (1.0, 100_000.0)


def check_range_cells(range_m, cells):
    """Why a prior range over ``cells`` geometric range cells cannot be held (a message), or
    None: it lies within ``PRIOR_RANGE_LIMITS_M`` and each cell is at most
    ``MAX_RANGE_CELL_RATIO`` wide."""
    lo, hi = (float(v) for v in range_m)
    if lo < PRIOR_RANGE_LIMITS_M[0] or hi > PRIOR_RANGE_LIMITS_M[1]:
        return (f"[{lo:g}, {hi:g}] m leaves [{PRIOR_RANGE_LIMITS_M[0]:g}, "
                f"{PRIOR_RANGE_LIMITS_M[1]:g}] m, where the filter keeps the range")
    ratio = (hi / lo) ** (1.0 / int(cells))
    if ratio > MAX_RANGE_CELL_RATIO:
        need = int(np.ceil(np.log(hi / lo) / np.log(MAX_RANGE_CELL_RATIO)))
        return (f"[{lo:g}, {hi:g}] m over {int(cells)} range cells is {ratio:.2f} per cell, "
                f"wider than a cell's filter holds ({MAX_RANGE_CELL_RATIO:g}); allowed: at "
                f"least {need} range cells (mixture_ranges) for it, or a narrower range")
    return None
DEFAULT_SPEED_MPS = (20.0, 90.0)  # DO-365's non-cooperative intruders fly up to 170 kt
DEFAULT_CLIMB_SIGMA_MPS = 3.0


@dataclass(frozen=True)
class Guess:
    """A user's guess that narrows the prior: a value and its sigma (a Gaussian
    pseudo-measurement); None where not given."""

    range_m: float | None = None
    range_sigma_m: float = 300.0
    closing_speed_mps: float | None = None
    closing_sigma_mps: float = 10.0


@dataclass(frozen=True)
class BearingsPrior:
    range_m: tuple = DEFAULT_RANGE_M
    speed_mps: tuple = DEFAULT_SPEED_MPS
    climb_sigma_mps: float = DEFAULT_CLIMB_SIGMA_MPS
    guess: Guess = Guess()

    def __post_init__(self):
        lo, hi = (float(v) for v in self.range_m)
        if not 0.0 < lo < hi:
            raise ValueError(f"range_m must be [lo, hi] with 0 < lo < hi, not {self.range_m!r}")
        s_lo, s_hi = (float(v) for v in self.speed_mps)
        if not 0.0 <= s_lo < s_hi:
            raise ValueError(f"speed_mps must be [lo, hi] with 0 <= lo < hi, not "
                             f"{self.speed_mps!r}")
        if not self.climb_sigma_mps > 0:
            raise ValueError("climb_sigma_mps must be positive")
        object.__setattr__(self, "range_m", (lo, hi))
        object.__setattr__(self, "speed_mps", (s_lo, s_hi))

    def narrowed(self, range_m=None, closing_speed_mps=None, range_sigma_m=None,
                 closing_sigma_mps=None):
        """The prior with a user's guess of range and/or closing speed (see ``Guess``)."""
        g = self.guess
        return BearingsPrior(self.range_m, self.speed_mps, self.climb_sigma_mps, Guess(
            range_m if range_m is not None else g.range_m,
            g.range_sigma_m if range_sigma_m is None else float(range_sigma_m),
            closing_speed_mps if closing_speed_mps is not None else g.closing_speed_mps,
            g.closing_sigma_mps if closing_sigma_mps is None else float(closing_sigma_mps)))

    # ------------------------------------------------------------------ exact moments

    def range_moments(self):
        """E[r], E[r^2] of the uniform range."""
        a, b = self.range_m
        return 0.5 * (a + b), (a * a + a * b + b * b) / 3.0

    def speed_moments(self):
        """E[s], E[s^2] of the uniform horizontal speed."""
        a, b = self.speed_mps
        return 0.5 * (a + b), (a * a + a * b + b * b) / 3.0

    def sample(self, rng, n, y, R, own_velocity):
        """n Cartesian relative states (n, 6) drawn from the prior (without a guess: a guess is
        a likelihood, which the caller weighs). y (2,) the first bearing, R (2, 2) its noise,
        own_velocity (3,)."""
        ang = rng.multivariate_normal(np.asarray(y, float), np.asarray(R, float), size=n)
        u, _, _ = los_basis(ang[:, 0], ang[:, 1])
        r = rng.uniform(*self.range_m, size=n)
        s = rng.uniform(*self.speed_mps, size=n)
        psi = rng.uniform(0.0, 2.0 * np.pi, size=n)
        climb = rng.standard_normal(n) * self.climb_sigma_mps
        v_t = np.stack([s * np.cos(psi), s * np.sin(psi), -climb], axis=1)
        return np.concatenate([r[:, None] * u, v_t - np.asarray(own_velocity, float)], axis=1)

    def moments(self, y, R, own_velocity):
        """Cartesian mean (6,) and covariance (6, 6) of the prior (without a guess), to first
        order in the bearing noise (exact in range, speed, heading and climb)."""
        y = np.asarray(y, float)
        u, e_az, e_el = los_basis(y[0], y[1])
        er, er2 = self.range_moments()
        _, es2 = self.speed_moments()
        # p = r u(angles): across the line of sight the bearing noise times r, with E[r^2].
        D = np.stack([np.cos(y[1]) * e_az, e_el], axis=1)  # du / d(az, el)
        P = np.zeros((6, 6))
        P[:3, :3] = (er2 - er * er) * np.outer(u, u) + er2 * (D @ np.asarray(R, float) @ D.T)
        P[3:, 3:] = np.diag([0.5 * es2, 0.5 * es2, self.climb_sigma_mps ** 2])
        mean = np.concatenate([er * u, -np.asarray(own_velocity, float)])
        return mean, P

    # ------------------------------------------------------------------ the mixture

    def mixture(self, y, R, own_velocity, cells: MixtureCells):
        """The prior as a Gaussian mixture in MSC at the first bearings of n starts.

        y (n, 2), R (n, 2, 2), own_velocity (n, 3). One component per cell of ``cells``:
        range cells spaced geometrically over ``range_m`` (each a Gaussian in 1/r with the
        moments of 1/r for a range uniform over the cell), heading sectors (the first pointing
        straight back along the line of sight) and speed bins, each a Gaussian in the target's
        velocity with the exact moments of its sector of the speed-heading annulus; weights are
        the cells' prior masses. A guess multiplies each weight by its own likelihood and
        updates the component (Kalman, exact: range and range rate are linear in the Cartesian
        state along the known line of sight). Returns log weights (n, C), z (n, C, 6),
        P (n, C, 6, 6)."""
        y = np.asarray(y, float).reshape(-1, 2)
        n = y.shape[0]
        R = np.broadcast_to(np.asarray(R, float), (n, 2, 2))
        v_o = np.broadcast_to(np.asarray(own_velocity, float), (n, 3))
        u, e_az, e_el = los_basis(y[:, 0], y[:, 1])

        # Range cells: moments of r (mean, E r^2) and of 1/r under a uniform r on each cell.
        edges = np.geomspace(*self.range_m, cells.ranges + 1)
        a, b = edges[:-1], edges[1:]
        w_r = (b - a) / (self.range_m[1] - self.range_m[0])
        inv_mean = np.log(b / a) / (b - a)
        inv_var = 1.0 / (a * b) - inv_mean ** 2

        # Heading sectors and speed bins: moments of v_h = s (cos psi, sin psi).
        half = np.pi / cells.headings
        centres = np.arctan2(-u[:, 1], -u[:, 0])[:, None] \
            + 2.0 * half * np.arange(cells.headings)[None, :]  # (n, H)
        s_edges = np.linspace(*self.speed_mps, cells.speeds + 1)
        sa, sb = s_edges[:-1], s_edges[1:]
        w_s = (sb - sa) / (self.speed_mps[1] - self.speed_mps[0])
        es = 0.5 * (sa + sb)
        es2 = (sa * sa + sa * sb + sb * sb) / 3.0
        sinc = np.sin(half) / half  # E[cos(psi - centre)] over the sector
        c2 = np.sin(2 * half) / (2 * half)  # E[cos 2(psi - centre)]

        C = cells.ranges * cells.headings * cells.speeds
        ir, ih, is_ = (g.reshape(-1) for g in np.meshgrid(
            np.arange(cells.ranges), np.arange(cells.headings), np.arange(cells.speeds),
            indexing="ij"))
        psi = centres[:, ih]  # (n, C)
        cp, sp = np.cos(psi), np.sin(psi)
        mean_h = (es[is_] * sinc)[None, :, None] * np.stack([cp, sp], axis=-1)  # (n, C, 2)
        # E[vv^T] of the sector: E[s^2] (I/2 + c2/2 [[cos 2c, sin 2c], [sin 2c, -cos 2c]])
        c2p, s2p = np.cos(2 * psi), np.sin(2 * psi)
        m2 = 0.5 * es2[is_][None, :, None, None] * (
            np.eye(2) + c2 * np.stack([np.stack([c2p, s2p], -1), np.stack([s2p, -c2p], -1)],
                                      -2))
        cov_h = m2 - mean_h[..., :, None] * mean_h[..., None, :]

        # MSC components, exact second moments (first order in the bearing noise): z1 from
        # the range cell, the angles N(y, R), and z4..z6 = z1 M^T v with M = [u, e_az, e_el]
        # and v = v_target - v_own, z1 and v independent.
        v_mean = np.zeros((n, C, 3))
        v_mean[..., :2] = mean_h - v_o[:, None, :2]
        v_mean[..., 2] = -v_o[:, None, 2]
        v_cov = np.zeros((n, C, 3, 3))
        v_cov[..., :2, :2] = cov_h
        v_cov[..., 2, 2] = self.climb_sigma_mps ** 2
        M = np.stack([u, e_az, e_el], axis=-1)  # (n, 3, 3), columns u, e_az, e_el
        Mt = np.swapaxes(M, -1, -2)[:, None]  # (n, 1, 3, 3)
        q = (Mt @ v_mean[..., None])[..., 0]  # M^T E[v] (n, C, 3)
        m1, var1 = inv_mean[ir][None, :], inv_var[ir][None, :]
        m2 = (var1 + m1 * m1)[..., None, None]
        z = np.empty((n, C, 6))
        P = np.zeros((n, C, 6, 6))
        z[..., 0] = m1
        z[..., 1], z[..., 2] = y[:, None, 0], y[:, None, 1]
        z[..., 3:] = m1[..., None] * q
        P[..., 0, 0] = var1
        P[..., 0, 3:] = P[..., 3:, 0] = var1[..., None] * q
        P[..., 3:, 3:] = m2 * (Mt @ v_cov @ np.swapaxes(Mt, -1, -2)) \
            + var1[..., None, None] * q[..., :, None] * q[..., None, :]
        # The angles and their first-order coupling into z4..z6 (the basis turns with them).
        ce, se = np.cos(y[:, 1])[:, None], np.sin(y[:, 1])[:, None]
        d_eaz = np.stack([-np.cos(y[:, 0]), -np.sin(y[:, 0]), np.zeros(n)], axis=-1)
        dot = lambda a: np.sum(a[:, None] * v_mean, axis=-1)  # noqa: E731  (n, C)
        G = np.zeros((n, C, 3, 2))
        G[..., 0, 0], G[..., 0, 1] = ce * dot(e_az), dot(e_el)
        G[..., 1, 0] = dot(d_eaz)
        G[..., 2, 0], G[..., 2, 1] = -se * dot(e_az), -dot(u)
        G = m1[..., None, None] * G
        Rn = R[:, None]
        P[..., 1:3, 1:3] = Rn
        P[..., 3:, 1:3] = G @ Rn
        P[..., 1:3, 3:] = np.swapaxes(P[..., 3:, 1:3], -1, -2)
        P[..., 3:, 3:] += G @ Rn @ np.swapaxes(G, -1, -2)
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        logw = np.broadcast_to(np.log(w_r[ir] * w_s[is_] / cells.headings), (n, C)).copy()
        if self.guess.range_m is not None or self.guess.closing_speed_mps is not None:
            logw, z, P = self._apply_guess(logw, z, P)
        return logw, z, P

    def _apply_guess(self, logw, z, P):
        """Weigh and update each component with the guess, as pseudo-measurements of 1/r and
        of the range rate over range (z1 and z4 / z1), linearised at the component."""
        g = self.guess
        for which in ("range", "closing"):
            if which == "range" and g.range_m is not None:
                # range r = 1/z1: h = z1, measured 1/r_guess with sigma s_r / r^2
                h = np.zeros(6)
                h[0] = 1.0
                meas = 1.0 / g.range_m
                var = (g.range_sigma_m / g.range_m ** 2) ** 2
                pred = z[..., 0]
                H = np.broadcast_to(h, z.shape)
            elif which == "closing" and g.closing_speed_mps is not None:
                # closing speed -z4 / z1: H = [z4 / z1^2, 0, 0, -1 / z1, 0, 0]
                pred = -z[..., 3] / z[..., 0]
                H = np.zeros(z.shape)
                H[..., 0] = z[..., 3] / z[..., 0] ** 2
                H[..., 3] = -1.0 / z[..., 0]
                meas, var = g.closing_speed_mps, g.closing_sigma_mps ** 2
            else:
                continue
            PH = np.einsum("...ij,...j->...i", P, H)
            S = np.einsum("...i,...i->...", H, PH) + var
            innov = meas - pred
            logw = logw - 0.5 * (innov ** 2 / S + np.log(2 * np.pi * S))
            K = PH / S[..., None]
            z = z + K * innov[..., None]
            P = P - K[..., :, None] * PH[..., None, :]
            P = 0.5 * (P + np.swapaxes(P, -1, -2))
        return logw - np.max(logw, axis=-1, keepdims=True), z, P


@dataclass(frozen=True)
class MixtureCells:
    """How finely the mixture cuts the prior: range cells (geometric), heading sectors and
    speed bins."""

    ranges: int = 8
    headings: int = 8
    speeds: int = 1

    def __post_init__(self):
        if min(self.ranges, self.headings, self.speeds) < 1:
            raise ValueError("mixture cells: at least one range, heading and speed cell")

    @property
    def components(self):
        return self.ranges * self.headings * self.speeds
