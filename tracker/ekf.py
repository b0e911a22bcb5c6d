"""The MSC-EKF (thesis algorithm 3): Cartesian time update, MSC measurement update.

The state and covariance live in MSC; the time update goes through Cartesian coordinates where
the motion is linear, and the measurement update is linear in MSC because the measurement
picks out (az, el). Every function is vectorised over leading axes, so one call steps many runs
(and, in the IMM, many models) at once: z (..., 6), P (..., 6, 6).

Range-positivity rule: a measurement update may push 1/r (z1) through zero when P is large
(the thesis's P2 does, at the start of the platform maneuver). After every update z1 is
clipped to [1/r_max, 1/r_min] (defaults 100 km and 1 m), or with ``range_rule="reflect"``
first mirrored (z1 -> |z1|) and then clipped; P is left as it is, so the filter keeps its
uncertainty and the next bearings pull z1 back. Either is counted in
``UpdateResult.range_clipped``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .msc import (
    cartesian_to_msc,
    jacobian_cartesian_to_msc,
    jacobian_msc_to_cartesian,
    msc_to_cartesian,
    wrap_angle,
)

R_MIN_M = 1.0
R_MAX_M = 100_000.0


def symmetrise(P):
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def predict(z, P, A, u, Q):
    """Time update. A (..., 6, 6), u (..., 6), Q (..., 6, 6) Cartesian. Returns z, P predicted.

    Phi = J_Z(x_k|k-1) A J_X(z_k-1|k-1);  P = Phi P Phi^T + J_Z Q J_Z^T  (Q mapped at the
    predicted point: the thesis prints x_k|k, a typo, as J_Z must be taken where z is).
    """
    x = msc_to_cartesian(z)
    xp = np.matmul(A, x[..., None])[..., 0] + u
    Jx = jacobian_msc_to_cartesian(z)
    Jz = jacobian_cartesian_to_msc(xp)
    Phi = Jz @ A @ Jx
    Pp = Phi @ P @ np.swapaxes(Phi, -1, -2) + Jz @ Q @ np.swapaxes(Jz, -1, -2)
    return cartesian_to_msc(xp), symmetrise(Pp)


@dataclass
class UpdateResult:
    z: np.ndarray
    P: np.ndarray
    innovation: np.ndarray  # (..., 2), azimuth wrapped
    S: np.ndarray  # (..., 2, 2)
    nis: np.ndarray  # (...,) innovation^T S^-1 innovation
    log_det_2pi_S: np.ndarray  # (...,) log det(2 pi S)
    range_clipped: np.ndarray  # (...,) bool


def inverse_2x2(S):
    a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * d - b * c
    inv = np.empty_like(S)
    inv[..., 0, 0] = d / det
    inv[..., 0, 1] = -b / det
    inv[..., 1, 0] = -c / det
    inv[..., 1, 1] = a / det
    return inv, det


def innovation(z, P, y, R):
    """Innovation (azimuth wrapped), its covariance S, S^-1 and det S of the bearing y."""
    eps = np.empty(np.broadcast_shapes(z.shape[:-1], y.shape[:-1]) + (2,))
    eps[..., 0] = wrap_angle(y[..., 0] - z[..., 1])
    eps[..., 1] = y[..., 1] - z[..., 2]
    S = P[..., 1:3, 1:3] + R
    S_inv, det = inverse_2x2(S)
    return eps, S, S_inv, det


def normalised_innovation_squared(z, P, y, R):
    eps, _, S_inv, _ = innovation(z, P, y, R)
    # Written out, not einsum: einsum's sum for a batch of one can differ in the last bit from
    # the same row's in a larger batch, and a run's NIS must not depend on its batch-mates.
    e0, e1 = eps[..., 0], eps[..., 1]
    nis = e0 * (S_inv[..., 0, 0] * e0 + S_inv[..., 0, 1] * e1) \
        + e1 * (S_inv[..., 1, 0] * e0 + S_inv[..., 1, 1] * e1)
    return eps, nis


RANGE_RULES = ("clip", "reflect")


def update(z, P, y, R, mask=None, joseph=False, r_min=R_MIN_M, r_max=R_MAX_M,
           range_rule="clip"):
    """Measurement update with y = (az, el) (..., 2) and noise R (..., 2, 2) in the level frame.

    ``mask`` (...,) bool selects where a measurement exists; elsewhere z and P pass unchanged
    (innovation statistics are still computed, from the prediction, but mean nothing there).
    """
    eps, S, S_inv, det = innovation(z, P, y, R)
    K = P[..., :, 1:3] @ S_inv  # (..., 6, 2)
    z_new = z + np.matmul(K, eps[..., None])[..., 0]
    if joseph:
        IKC = np.broadcast_to(np.eye(6), P.shape).copy()
        IKC[..., :, 1:3] -= K
        P_new = IKC @ P @ np.swapaxes(IKC, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    else:
        P_new = P - K @ P[..., 1:3, :]
    P_new = symmetrise(P_new)
    if r_min is None:  # range rule off: the plain linear update (used by the tests)
        clipped = np.zeros(z_new.shape[:-1], bool)
    else:
        z1 = z_new[..., 0]
        clipped = (z1 < 1.0 / r_max) | (z1 > 1.0 / r_min)
        if range_rule == "reflect":
            z1 = np.abs(z1)
        z_new[..., 0] = np.clip(z1, 1.0 / r_max, 1.0 / r_min)
    z_new[..., 1] = wrap_angle(z_new[..., 1])
    nis = np.einsum("...i,...ij,...j->...", eps, S_inv, eps)
    log_det = np.log((2.0 * np.pi) ** 2 * det)
    if mask is not None:
        m = np.asarray(mask, bool)
        z_new = np.where(m[..., None], z_new, z)
        P_new = np.where(m[..., None, None], P_new, P)
        clipped = clipped & m
    return UpdateResult(z_new, P_new, eps, S, nis, log_det, clipped)
