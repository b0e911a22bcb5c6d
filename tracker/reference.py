"""The same filters built from filterpy's objects, one run at a time.

They exist to cross-check ours (tests: same estimates on the same bearings) and as the
baseline of ``scripts/bench.py tracker``. They share our models (transforms, Jacobians,
motion); what differs is the filter machinery: filterpy's ``ExtendedKalmanFilter`` and
``KalmanFilter`` steps and its ``IMMEstimator`` mixing and probability update. They inherit
filterpy's defects (linear likelihoods, ``update(None)``), so use them only where those do
not bite: a bearing at every step, likelihoods far from underflow.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, IMMEstimator, KalmanFilter

from .filters import OMEGA_MAX_DEFAULT, THESIS_INITIAL_PROBABILITIES, THESIS_TRANSITION
from .motion import StepModel
from .msc import (
    cartesian_to_msc,
    jacobian_cartesian_to_msc,
    jacobian_msc_to_cartesian,
    msc_to_cartesian,
    wrap_angle,
)

C = np.zeros((2, 6))
C[0, 1] = C[1, 2] = 1.0


def _msc_time_update(f, omega, sigma_q, dt, own_v, own_dp, own_dv):
    """Set f.F = Phi and f.Q = J_Z Q J_Z^T and return the propagated MSC state. The motion
    model (A, Q, the input map) is built once per step, as a lean assembly would."""
    model = StepModel(omega, dt, sigma_q)
    A = model.A
    xp = A @ msc_to_cartesian(f.x) + model.input(own_v, own_dp, own_dv)
    Jz = jacobian_cartesian_to_msc(xp)
    f.F = Jz @ A @ jacobian_msc_to_cartesian(f.x)
    f.Q = Jz @ model.Q @ Jz.T
    return cartesian_to_msc(xp)


def _residual(a, b):
    d = a - b
    d[0] = wrap_angle(d[0])
    return d


class FilterpyMscEkf:
    """The MSC-EKF on filterpy's ExtendedKalmanFilter."""

    def __init__(self, z0, P0, sigma_q=1e-4, omega=0.0):
        self.f = ExtendedKalmanFilter(dim_x=6, dim_z=2)
        self.f.x, self.f.P = np.array(z0, float), np.array(P0, float)
        self.omega, self.sigma_q = omega, sigma_q

    def step(self, dt, own_v, own_dp, own_dv, y, R):
        x_pred = _msc_time_update(self.f, self.omega, self.sigma_q, dt, own_v, own_dp, own_dv)
        self.f.predict()  # P = F P F^T + Q (and x = F x, overwritten next)
        self.f.x = x_pred
        self.f.update(y, HJacobian=lambda x: C, Hx=lambda x: C @ x, R=R, residual=_residual)
        self.f.P = 0.5 * (self.f.P + self.f.P.T)
        return self.f.x


class _MscKalmanFilter(KalmanFilter):
    """A KalmanFilter whose predict() is the MSC time update: the measurement is linear in
    MSC, so filterpy's KalmanFilter.update (which IMMEstimator calls) is the right update."""

    def __init__(self, omega, sigma_q):
        super().__init__(dim_x=6, dim_z=2)
        self.H = C
        self.omega, self.sigma_q = omega, sigma_q
        self.step_input = None

    def predict(self, u=None, B=None, F=None, Q=None):
        x_pred = _msc_time_update(self, self.omega, self.sigma_q, *self.step_input)
        super().predict()
        self.x = x_pred


class FilterpyImm:
    """An IMM on filterpy's IMMEstimator with MSC Kalman filters: the thesis's three models
    by default, or any model set (turn rates, per-model process noise, a fixed transition
    matrix and initial probabilities; ``from_imm`` takes them from one of ours)."""

    def __init__(self, z0, P0, sigma_q=1e-4, omega_max=OMEGA_MAX_DEFAULT, omegas=None,
                 transition=THESIS_TRANSITION, initial_probabilities=None):
        omegas = (0.0, omega_max, -omega_max) if omegas is None else tuple(omegas)
        sigma_q = np.broadcast_to(np.asarray(sigma_q, float), (len(omegas),))
        if initial_probabilities is None:
            initial_probabilities = THESIS_INITIAL_PROBABILITIES
        self.filters = []
        for omega, q in zip(omegas, sigma_q, strict=True):
            f = _MscKalmanFilter(float(omega), float(q))
            f.x, f.P = np.array(z0, float), np.array(P0, float)
            self.filters.append(f)
        self.imm = IMMEstimator(self.filters, np.array(initial_probabilities, float),
                                np.asarray(transition, float))

    @classmethod
    def from_imm(cls, imm, z0, P0, dt):
        """The model set of our ``filters.Imm`` (its transition matrix at the step dt)."""
        return cls(z0, P0, imm.sigma_q, omegas=imm.omegas, transition=imm.transition(dt),
                   initial_probabilities=imm.mu0)

    def step(self, dt, own_v, own_dp, own_dv, y, R):
        for f in self.filters:
            f.step_input = (dt, own_v, own_dp, own_dv)
            f.R = R
        self.imm.predict()
        self.imm.update(y)
        return self.imm.x
