"""Track initialisation (thesis section 5.1.1) and the initial covariances P1 and P2.

The initial state takes the angles from the first bearing, a guessed range and a guessed
closing speed, and assumes zero line-of-sight rate (the target flies straight at the UAV):

    z0 = [1/r_guess, az_meas, el_meas, -v_closing/r_guess, 0, 0]

P1 propagates the uncertainties of that guess to first order (thesis appendix C, Gauss's
approximation): range sigma_r, target speed sigma_v, target velocity direction sigma_dir (both
angles), angles equal to the measurement noise. The thesis's P1 put the *target* speed, 100 m/s,
in the range-rate term; the quantity there is the closing speed (UAV + target, 150 m/s for the
thesis's geometry), which turns the fourth entry from 2.2e-5 into 3.6e-5. ``p1_covariance``
takes both speeds separately: pass closing_speed = target_speed to reproduce the thesis.
"""

from __future__ import annotations

import numpy as np

# Thesis section 5.1.2, typed as printed (its formula with a 5 deg angle sigma does not give
# these values). Its 1/r variance allows z1 < 0: see the range rule in ``ekf``.
P2_THESIS = np.diag([2.5e-7, 0.12, 0.12, 3.6e-3, 4.9, 4.9])


def initial_state(az, el, range_m, closing_speed_mps):
    """z0 (..., 6) from the first bearing (level frame), guessed range and closing speed."""
    az, el, r, vc = np.broadcast_arrays(*(np.asarray(a, float) for a in (az, el, range_m,
                                                                          closing_speed_mps)))
    if np.any(r <= 0):
        raise ValueError("range_m must be positive")
    zero = np.zeros_like(r)
    return np.stack([1.0 / r, az, el, -vc / r, zero, zero], axis=-1)


def p1_covariance(
    range_m,
    closing_speed_mps,
    target_speed_mps,
    sigma_range_m=300.0,
    sigma_speed_mps=10.0,
    sigma_direction_rad=0.04,
    sigma_az_rad=1e-4,
    sigma_el_rad=1e-4,
    full=False,
):
    """P1 by propagation of the initial uncertainties, evaluated at the nominal geometry.

    Parameters are the nominal (true) range, the closing speed, the target speed and the
    sigmas. At the nominal point (velocity straight at the UAV, alpha = beta = 0) the
    first-order terms are

        var z1 = s_r^2 / r^4
        var z4 = s_v^2 / r^2 + s_r^2 v_c^2 / r^4,   cov(z1, z4) = -s_r^2 v_c / r^4
        var z5 = var z6 = s_dir^2 v_t^2 / r^2

    The thesis keeps only the diagonal; ``full=True`` keeps the z1-z4 correlation as well.
    """
    r, vc, vt = float(range_m), float(closing_speed_mps), float(target_speed_mps)
    var_r = sigma_range_m**2
    P = np.diag(
        [
            var_r / r**4,
            sigma_az_rad**2,
            sigma_el_rad**2,
            sigma_speed_mps**2 / r**2 + var_r * vc**2 / r**4,
            sigma_direction_rad**2 * vt**2 / r**2,
            sigma_direction_rad**2 * vt**2 / r**2,
        ]
    )
    if full:
        P[0, 3] = P[3, 0] = -var_r * vc / r**4
    return P


# ------------------------------------------------------------------ priors at any guess


def cartesian_prior(position, target_velocity, sigma_range_m, sigma_speed_mps,
                    sigma_direction_rad, sigma_cross_range_m):
    """Cartesian prior (..., 6, 6) of the relative state [p, v]: range sigma along the line of
    sight, ``sigma_cross_range_m`` across it, speed sigma along the target's velocity and
    speed * direction sigma across it (the own-ship velocity is known)."""
    p = np.asarray(position, float)
    u = p / np.linalg.norm(p, axis=-1, keepdims=True)
    v = np.asarray(target_velocity, float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    w = v / np.where(speed > 0, speed, 1.0)
    eye = np.eye(3)
    uu = u[..., :, None] * u[..., None, :]
    ww = w[..., :, None] * w[..., None, :]
    P = np.zeros(p.shape[:-1] + (6, 6))
    P[..., :3, :3] = (np.asarray(sigma_cross_range_m, float)[..., None, None] ** 2 * (eye - uu)
                      + np.asarray(sigma_range_m, float)[..., None, None] ** 2 * uu)
    across = (speed[..., None] * sigma_direction_rad) ** 2
    P[..., 3:, 3:] = across * (eye - ww) + np.asarray(sigma_speed_mps, float)[..., None,
                                                                               None] ** 2 * ww
    return P


def velocity_frame(velocity, fallback):
    """Speed (...,) and an orthonormal frame of a velocity (..., 3): its direction w (``fallback``
    where the speed is zero) and two unit vectors e1, e2 across it."""
    v = np.asarray(velocity, float)
    speed = np.linalg.norm(v, axis=-1)
    w = np.where(speed[..., None] > 0, v / np.where(speed > 0, speed, 1.0)[..., None], fallback)
    helper = np.where(np.abs(w[..., 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]),
                      np.array([1.0, 0.0, 0.0]))
    e1 = np.cross(w, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return speed, w, e1, np.cross(w, e1)


def prior_at_guess(x_guess, own_velocity, R, sigma_range_m, sigma_speed_mps,
                   sigma_direction_rad):
    """P1 in MSC at any guess, with its full covariance: the guess's uncertainty (range sigma,
    the bearing's own noise R (..., 2, 2) in the angles, target speed sigma along the guessed
    target velocity, velocity-direction sigma across it) carried to first order through the
    exact map to MSC.

    x_guess (..., 6) is the guessed relative state [p, v] (NED, target minus own-ship),
    own_velocity (..., 3) the own-ship's. With the thesis's geometry (target flying straight at
    the UAV) this is the closed form of ``p1_covariance(..., full=True)`` (tested).
    """
    from .msc import jacobian_cartesian_to_msc, los_basis

    x = np.asarray(x_guess, float)
    p, v_rel = x[..., :3], x[..., 3:]
    r = np.linalg.norm(p, axis=-1)
    az = np.arctan2(p[..., 1], p[..., 0])
    el = np.arctan2(-p[..., 2], np.hypot(p[..., 0], p[..., 1]))
    u, e_az, e_el = los_basis(az, el)
    v_t = v_rel + np.asarray(own_velocity, float)
    speed, w, e1, e2 = velocity_frame(v_t, -u)
    # d x / d theta, theta = (r, az, el, speed, dir1, dir2)
    D = np.zeros(x.shape[:-1] + (6, 6))
    D[..., :3, 0] = u
    D[..., :3, 1] = (r * np.cos(el))[..., None] * e_az
    D[..., :3, 2] = r[..., None] * e_el
    D[..., 3:, 3] = w
    D[..., 3:, 4] = speed[..., None] * e1
    D[..., 3:, 5] = speed[..., None] * e2
    S = np.zeros(x.shape[:-1] + (6, 6))
    S[..., 0, 0] = np.asarray(sigma_range_m, float) ** 2
    S[..., 1:3, 1:3] = R
    S[..., 3, 3] = np.asarray(sigma_speed_mps, float) ** 2
    S[..., 4, 4] = S[..., 5, 5] = sigma_direction_rad**2
    J = jacobian_cartesian_to_msc(x) @ D
    P = J @ S @ np.swapaxes(J, -1, -2)
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def head_on_guess(az, el, range_m, closing_speed_mps, own_velocity):
    """The relative state (..., 6) of a target at the bearing (az, el) and ``range_m``,
    flying straight at the UAV so that the range closes at ``closing_speed_mps``: its line-of-
    sight rates come from the own-ship's motion alone. (The thesis's z0 sets them to zero,
    which is right only when the own-ship also flies along the line of sight.)"""
    from .msc import los_basis

    u, _, _ = los_basis(np.asarray(az, float), np.asarray(el, float))
    r = np.asarray(range_m, float)[..., None]
    vo = np.asarray(own_velocity, float)
    target_speed = np.asarray(closing_speed_mps, float)[..., None] - np.sum(u * vo, -1,
                                                                            keepdims=True)
    v_rel = -target_speed * u - vo
    return np.concatenate([r * u, v_rel], axis=-1)
