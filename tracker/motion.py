"""Relative motion models in the Cartesian level frame: target CV or CT at a known turn rate,
with the own-ship's motion as a known input.

The thesis's appendix B assumes the own-ship flies a CV or CT and rotates the frame with it.
We generalise it to any own-ship motion by working in a non-rotating level frame (NED axes)
and taking the own-ship's *actual* displacement ``dp`` and velocity change ``dv`` over the step
from its navigation data. With the target obeying ``p_t' = p_t + F v_t``, ``v_t' = G v_t``
and the relative state ``x = [p_t - p_o, v_t - v_o]``:

    x' = A x + u,   A = [[I, F], [0, G]],   u = [F v_o - dp, (G - I) v_o - dv]

For CV, F = T I and G = I. For a coordinated turn at rate omega (positive: a right turn, NED
yaw, so about the down axis) the horizontal block rotates; the vertical motion stays CV.
Everything is vectorised: ``omega`` and ``dt`` broadcast against the leading axes.
"""

from __future__ import annotations

import numpy as np


def turn_blocks(omega, dt, fn=np):
    """F and G of a target coordinated turn, each (..., 3, 3); omega = 0 gives CV. ``fn``:
    numpy, or ``tracker.portable`` (the simulated truth: the same bits on every machine)."""
    omega, dt = np.broadcast_arrays(np.asarray(omega, float), np.asarray(dt, float))
    wt = omega * dt
    small = np.abs(wt) < 1e-9
    safe = np.where(small, 1.0, omega)
    sw, cw = (np.sin(wt), np.cos(wt)) if fn is np else fn.sincos(wt)
    s = np.where(small, dt, sw / safe)  # sin(wT)/w -> T
    c = np.where(small, 0.5 * omega * dt**2, (1.0 - cw) / safe)  # (1-cos wT)/w -> w T^2/2
    F = np.zeros(omega.shape + (3, 3))
    G = np.zeros(omega.shape + (3, 3))
    F[..., 0, 0], F[..., 0, 1] = s, -c
    F[..., 1, 0], F[..., 1, 1] = c, s
    F[..., 2, 2] = dt
    G[..., 0, 0], G[..., 0, 1] = cw, -sw
    G[..., 1, 0], G[..., 1, 1] = sw, cw
    G[..., 2, 2] = 1.0
    return F, G


class StepModel:
    """A, Q and the input map of one step for target turn rate(s) omega, built once per dt
    (filters on a regular grid reuse it every step)."""

    def __init__(self, omega, dt, sigma_q=0.0):
        self.omega, self.dt = np.asarray(omega, float), float(dt)
        self.F, self.G = turn_blocks(self.omega, self.dt)
        self.A = np.zeros(self.F.shape[:-2] + (6, 6))
        self.A[..., :3, :3] = np.eye(3)
        self.A[..., :3, 3:] = self.F
        self.A[..., 3:, 3:] = self.G
        self.Q = process_noise(self.dt, sigma_q)

    def input(self, own_velocity, own_displacement, own_velocity_change):
        """Known input u (..., 6) from the own-ship's velocity at the step's start and its
        actual displacement and velocity change over the step (all NED, (..., 3))."""
        v_o = np.asarray(own_velocity, float)[..., None]
        u = np.empty(np.broadcast_shapes(v_o.shape[:-2], self.F.shape[:-2]) + (6,))
        u[..., :3] = (self.F @ v_o)[..., 0] - own_displacement
        u[..., 3:] = (self.G @ v_o)[..., 0] - v_o[..., 0] - own_velocity_change
        return u


def transition(omega, dt):
    """State transition A (..., 6, 6) of the relative state for a target turning at omega."""
    return StepModel(omega, dt).A


def own_ship_input(omega, dt, own_velocity, own_displacement, own_velocity_change):
    """Known input u (..., 6) of one step (see ``StepModel.input``)."""
    return StepModel(omega, dt).input(own_velocity, own_displacement, own_velocity_change)


def process_noise(dt, sigma_q):
    """Cartesian white-acceleration CV covariance Q (..., 6, 6) for state [p(3), v(3)]:
    sigma_q^2 [[T^3/3 I, T^2/2 I], [T^2/2 I, T I]]; dt and sigma_q broadcast.

    The closed form is filterpy's Q_continuous_white_noise(dim=2, block_size=3,
    order_by_dim=False) (its default ordering [x, vx, y, vy, ...] is not ours); a test holds the
    two equal. Written out here, vectorised over dt, to spare every worker process the import.
    """
    dt, q = np.broadcast_arrays(np.asarray(dt, float), np.asarray(sigma_q, float) ** 2)
    Q = np.zeros(dt.shape + (6, 6))
    i3 = np.eye(3)
    Q[..., :3, :3] = (q * dt**3 / 3.0)[..., None, None] * i3
    Q[..., :3, 3:] = (q * dt**2 / 2.0)[..., None, None] * i3
    Q[..., 3:, :3] = Q[..., :3, 3:]
    Q[..., 3:, 3:] = (q * dt)[..., None, None] * i3
    return Q
