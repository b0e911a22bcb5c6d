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
