"""One run's filter steps in compiled 6x6 algebra: the MSC-EKF and an IMM of any M MSC-EKFs.

``track_batch`` keeps the track rules (starts, ends, health, restarts) in its one loop for any
number of runs; what it asks of its filter each step (predict, the NIS of the prediction,
update) is, for the batched ``filters.MscEkf`` / ``filters.Imm``, numpy on (N, M, 6, 6) arrays,
a fixed number of calls whatever N. For one run (a replayed flight log, an online tracker)
their per-call overhead is nearly all the cost (260-400 us a step). ``SingleRunMscEkf`` and
``SingleRunImm`` are the same filters (subclasses, built from a batched filter by
``single_run_filter``) whose steps are functions compiled with numba: ``ekf.predict`` /
``ekf.update``, ``filters.Imm``'s mixing, M-model prediction and update with log-domain mode
probabilities and the combination, the 6x6 products written out as loops. Results equal the
batched path's to rounding (sums are taken in another order): ``tests/tracker/test_single.py``.

Why numba (measured, docs/benchmarks.md): plain Python floats spend about 40 us on one 6x6
``Phi P Phi^T`` alone, and numpy for one run is bound by its per-call overhead (about 1 us a
call); compiled, the predict of a seven-model IMM (mixing, seven predictions, the combination)
takes 9 us, an MSC-EKF predict 1 us. This module is imported (and numba with it) only when one
run is tracked, never by ``import tracker`` or by batches of several runs, so worker start-up
does not pay for it; compiled code is cached on disk (``cache=True``) so a process after the
first loads it instead of compiling it.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from . import ekf
from .filters import INNOVATION_LIKELIHOOD_EPS, Imm, MscEkf, _step_model

_TWO_PI = 2.0 * math.pi
# The range rule's bounds on 1/r, ekf.update's defaults.
_Z1_LO, _Z1_HI = 1.0 / ekf.R_MAX_M, 1.0 / ekf.R_MIN_M


def _jit(fn):
    # error_model="numpy": a division by zero gives inf/NaN as numpy's does (the track rules
    # then see a non-finite estimate) instead of raising.
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


# ---------------------------------------------------------------------------- 6x6 algebra


@_jit
def _wrap(a):
    return (a + math.pi) % _TWO_PI - math.pi


@_jit
def _msc_to_cartesian(z, x):
    ca, sa, ce, se = math.cos(z[1]), math.sin(z[1]), math.cos(z[2]), math.sin(z[2])
    r = 1.0 / z[0]
    u0, u1, u2 = ce * ca, ce * sa, -se
    a0, a1 = -sa, ca
    e0, e1, e2 = -se * ca, -se * sa, -ce
    x[0], x[1], x[2] = r * u0, r * u1, r * u2
    x[3] = r * (z[3] * u0 + z[4] * a0 + z[5] * e0)
    x[4] = r * (z[3] * u1 + z[4] * a1 + z[5] * e1)
    x[5] = r * (z[3] * u2 + z[5] * e2)


@_jit
def _jacobian_msc_to_cartesian(z, J):
    z1, az, el, z4, z5, z6 = z[0], z[1], z[2], z[3], z[4], z[5]
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    u = (ce * ca, ce * sa, -se)
    ea = (-sa, ca, 0.0)
    ee = (-se * ca, -se * sa, -ce)
    dea = (-ca, -sa, 0.0)
    r = 1.0 / z1
    r2 = r * r
    for i in range(3):
        w = z4 * u[i] + z5 * ea[i] + z6 * ee[i]
        J[i, 0] = -u[i] * r2
        J[i, 1] = ce * ea[i] * r
        J[i, 2] = ee[i] * r
        J[i, 3] = 0.0
        J[i, 4] = 0.0
        J[i, 5] = 0.0
        J[3 + i, 0] = -w * r2
        J[3 + i, 1] = (z4 * ce * ea[i] + z5 * dea[i] - z6 * se * ea[i]) * r
        J[3 + i, 2] = (z4 * ee[i] - z6 * u[i]) * r
        J[3 + i, 3] = u[i] * r
        J[3 + i, 4] = ea[i] * r
        J[3 + i, 5] = ee[i] * r


@_jit
def _cartesian_to_msc(x, z):
    r = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    az = math.atan2(x[1], x[0])
    el = math.atan2(-x[2], math.hypot(x[0], x[1]))
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    z[0] = 1.0 / r
    z[1] = az
    z[2] = el
    z[3] = (ce * ca * x[3] + ce * sa * x[4] - se * x[5]) / r
    z[4] = (-sa * x[3] + ca * x[4]) / r
    z[5] = (-se * ca * x[3] - se * sa * x[4] - ce * x[5]) / r


@_jit
def _jacobian_cartesian_to_msc(x, J):
    r = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    az = math.atan2(x[1], x[0])
    el = math.atan2(-x[2], math.hypot(x[0], x[1]))
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    te = math.tan(el)
    u = (ce * ca, ce * sa, -se)
    ea = (-sa, ca, 0.0)
    ee = (-se * ca, -se * sa, -ce)
    dea = (-ca, -sa, 0.0)
    v = (x[3], x[4], x[5])
    vu = v[0] * u[0] + v[1] * u[1] + v[2] * u[2]
    vaz = v[0] * ea[0] + v[1] * ea[1] + v[2] * ea[2]
    vel = v[0] * ee[0] + v[1] * ee[1] + v[2] * ee[2]
    vd = v[0] * dea[0] + v[1] * dea[1] + v[2] * dea[2]
    r2 = r * r
    for i in range(3):
        J[0, i] = -u[i] / r2
        J[1, i] = ea[i] / (r * ce)
        J[2, i] = ee[i] / r
        J[3, i] = (v[i] - 2.0 * vu * u[i]) / r2
        J[4, i] = (vd * ea[i] / ce - vaz * u[i]) / r2
        J[5, i] = (-te * vaz * ea[i] - vu * ee[i] - vel * u[i]) / r2
        J[0, 3 + i] = 0.0
        J[1, 3 + i] = 0.0
        J[2, 3 + i] = 0.0
        J[3, 3 + i] = u[i] / r
        J[4, 3 + i] = ea[i] / r
        J[5, 3 + i] = ee[i] / r


@_jit
def _matmul(A, B, out):
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@_jit
def _abat(A, B, tmp, out):
    """out = A B A^T (6x6) for a symmetric B: the upper triangle computed, the lower its
    mirror. Every P here is symmetric (the starts' priors are, every step symmetrises); an
    asymmetric P0 would part from the batched path by its asymmetry."""
    _matmul(A, B, tmp)
    for i in range(6):
        for j in range(i, 6):
            s = 0.0
            for k in range(6):
                s += tmp[i, k] * A[j, k]
            out[i, j] = s
            out[j, i] = s


@_jit
def _input(A, v_o, dp, dv, u):
    """motion.StepModel.input: u = [F v_o - dp, (G v_o - v_o) - dv] with F = A[:3, 3:],
    G = A[3:, 3:]."""
    for i in range(3):
        fv = A[i, 3] * v_o[0] + A[i, 4] * v_o[1] + A[i, 5] * v_o[2]
        gv = A[3 + i, 3] * v_o[0] + A[3 + i, 4] * v_o[1] + A[3 + i, 5] * v_o[2]
        u[i] = fv - dp[i]
        u[3 + i] = gv - v_o[i] - dv[i]


# Work arrays of one step (a namedtuple: numba compiles its attribute reads away).
_Work = namedtuple("_Work", "x xp Jx Jz T1 T2 Phi K u")


@_jit
def _work():
    return _Work(np.empty(6), np.empty(6), np.empty((6, 6)), np.empty((6, 6)),
                 np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 2)),
                 np.empty(6))


@_jit
def _predict(z, P, A, u, Q, w, qs=1.0):
    """ekf.predict in place on z (6,), P (6, 6); the process noise qs^2 Q."""
    x, xp, Jx, Jz, T1, T2, Phi = w.x, w.xp, w.Jx, w.Jz, w.T1, w.T2, w.Phi
    _msc_to_cartesian(z, x)
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += A[i, k] * x[k]
        xp[i] = s + u[i]
    _jacobian_msc_to_cartesian(z, Jx)
    _jacobian_cartesian_to_msc(xp, Jz)
    _matmul(Jz, A, T1)  # Phi = (Jz A) Jx, in ekf.predict's order
    _matmul(T1, Jx, Phi)
    _abat(Phi, P, T1, T2)
    _abat(Jz, Q, T1, Phi)
    q2 = qs * qs
    for i in range(6):
        for j in range(6):
            T1[i, j] = T2[i, j] + q2 * Phi[i, j]
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (T1[i, j] + T1[j, i])
    _cartesian_to_msc(xp, z)


@_jit
def _innovation(z, P, y, R):
    """(eps0, eps1, Sinv00, Sinv01, Sinv10, Sinv11, det S) as ekf.innovation."""
    e0 = _wrap(y[0] - z[1])
    e1 = y[1] - z[2]
    a, b = P[1, 1] + R[0, 0], P[1, 2] + R[0, 1]
    c, d = P[2, 1] + R[1, 0], P[2, 2] + R[1, 1]
    det = a * d - b * c
    return e0, e1, d / det, -b / det, -c / det, a / det, det


@_jit
def _nis(e0, e1, i00, i01, i10, i11):
    return e0 * (i00 * e0 + i01 * e1) + e1 * (i10 * e0 + i11 * e1)


@_jit
def _update(z, P, y, R, joseph, reflect, w):
    """ekf.update in place; returns (nis, log det(2 pi S), |eps|, range rule fired)."""
    e0, e1, i00, i01, i10, i11, det = _innovation(z, P, y, R)
    K, T1, T2 = w.K, w.T1, w.T2
    for i in range(6):
        K[i, 0] = P[i, 1] * i00 + P[i, 2] * i10
        K[i, 1] = P[i, 1] * i01 + P[i, 2] * i11
    for i in range(6):
        z[i] += K[i, 0] * e0 + K[i, 1] * e1
    if joseph:  # (I - K C) P (I - K C)^T + K R K^T
        for i in range(6):
            for j in range(6):
                T2[i, j] = 1.0 if i == j else 0.0
            T2[i, 1] -= K[i, 0]
            T2[i, 2] -= K[i, 1]
        _abat(T2, P, T1, w.Phi)
        for i in range(6):
            kr0 = K[i, 0] * R[0, 0] + K[i, 1] * R[1, 0]
            kr1 = K[i, 0] * R[0, 1] + K[i, 1] * R[1, 1]
            for j in range(6):
                T1[i, j] = w.Phi[i, j] + (kr0 * K[j, 0] + kr1 * K[j, 1])
    else:
        for i in range(6):
            for j in range(6):
                T1[i, j] = P[i, j] - (K[i, 0] * P[1, j] + K[i, 1] * P[2, j])
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (T1[i, j] + T1[j, i])
    z1 = z[0]
    clipped = z1 < _Z1_LO or z1 > _Z1_HI
    if reflect:
        z1 = abs(z1)
    z[0] = min(max(z1, _Z1_LO), _Z1_HI)
    z[1] = _wrap(z[1])
    nis = _nis(e0, e1, i00, i01, i10, i11)
    return nis, math.log(_TWO_PI * _TWO_PI * det), math.sqrt(e0 * e0 + e1 * e1), clipped


@_jit
def _mix(weights, zm, Pm, z_out, P_out, zu, T):
    """filters.mix_msc for weights (M_in, M_out): z_out (M_out, 6), P_out (M_out, 6, 6);
    zu (M_in, 6) and T (M_in, 6) are work arrays. z_out must not be zm. P is symmetric: the
    upper triangle is computed, the lower is its mirror."""
    m_in, m_out = weights.shape
    ref = zm[0, 1]
    for i in range(m_in):
        for c in range(6):
            zu[i, c] = zm[i, c]
        zu[i, 1] = ref + _wrap(zm[i, 1] - ref)
    for o in range(m_out):
        for c in range(6):
            s = 0.0
            for i in range(m_in):
                s += weights[i, o] * zu[i, c]
            z_out[o, c] = s
        for i in range(m_in):  # the spread of the means: d_i = zu_i - z_o
            for c in range(6):
                T[i, c] = zu[i, c] - z_out[o, c]
        for a in range(6):
            for b in range(a, 6):
                s = 0.0
                t = 0.0
                for i in range(m_in):
                    s += weights[i, o] * Pm[i, a, b]
                    t += T[i, a] * weights[i, o] * T[i, b]
                P_out[o, a, b] = s + t
                P_out[o, b, a] = s + t
        z_out[o, 1] = _wrap(z_out[o, 1])


# ---------------------------------------------------------------------------- one-run steps
# Arrays are one run's: z (6,), P (6, 6), the IMM's mu (M,), zm (M, 6), Pm (M, 6, 6);
# y (2,), R (2, 2); the own-ship's velocity, displacement and velocity change (3,).


@_jit
def _ekf_predict(z, P, A, Q, v_o, dp, dv):
    w = _work()
    _input(A, v_o, dp, dv, w.u)
    _predict(z, P, A, w.u, Q, w)


@_jit
def _ekf_update(z, P, y, R, joseph, reflect):
    """Returns whether the range rule fired."""
    return _update(z, P, y, R, joseph, reflect, _work())[3]


@_jit
def _prediction_nis(z, P, y, R, eps):
    """ekf.normalised_innovation_squared; the innovation into eps (2,)."""
    e0, e1, i00, i01, i10, i11, _ = _innovation(z, P, y, R)
    eps[0], eps[1] = e0, e1
    return _nis(e0, e1, i00, i01, i10, i11)


@_jit
def _imm_combine(mu, zm, Pm, z, P):
    m = mu.shape[0]
    zc = np.empty((1, 6))
    Pc = np.empty((1, 6, 6))
    _mix(mu.reshape((m, 1)), zm, Pm, zc, Pc, np.empty((m, 6)), np.empty((m, 6)))
    z[:] = zc[0]
    P[:, :] = Pc[0]


@_jit
def _imm_predict(mu, zm, Pm, Pi, A, Q, v_o, dp, dv, z, P, qs=1.0):
    """filters.Imm.predict: mixing with mu_{k-1} (c_j = sum_i p(j|i) mu_i, weights
    p(j|i) mu_i / c_j), each model's prediction from its mixed start (process noise qs^2 Q),
    mu = c, the combination."""
    m = mu.shape[0]
    c = np.empty(m)
    weights = np.empty((m, m))
    for j in range(m):
        s = 0.0
        for i in range(m):
            s += mu[i] * Pi[i, j]
        c[j] = s
    for i in range(m):
        for j in range(m):
            weights[i, j] = Pi[i, j] * mu[i] / c[j]
    z0 = np.empty((m, 6))
    P0 = np.empty((m, 6, 6))
    w = _work()
    _mix(weights, zm, Pm, z0, P0, np.empty((m, 6)), np.empty((m, 6)))
    for j in range(m):
        _input(A[j], v_o, dp, dv, w.u)
        _predict(z0[j], P0[j], A[j], w.u, Q[j], w, qs)
    zm[:, :] = z0
    Pm[:, :, :] = P0
    mu[:] = c
    _imm_combine(mu, zm, Pm, z, P)


@_jit
def _imm_update(mu, zm, Pm, y, R, gaussian, joseph, reflect, eps_floor, z, P):
    """filters.Imm.update: every model updated, mu_j proportional to mu_j exp(l_j) in the log
    domain (filters.mode_probability_update), the combination. Returns whether the range rule
    fired in any model."""
    m = mu.shape[0]
    logw = np.empty(m)
    w = _work()
    fired = False
    for j in range(m):
        nis, log_det, norm_eps, clipped = _update(zm[j], Pm[j], y, R, joseph, reflect, w)
        loglik = -0.5 * (nis + log_det) if gaussian else -math.log(norm_eps + eps_floor)
        logw[j] = math.log(mu[j]) + loglik
        fired = fired or clipped
    top = logw.max()
    total = 0.0
    for j in range(m):
        logw[j] = math.exp(logw[j] - top)
        total += logw[j]
    for j in range(m):
        mu[j] = logw[j] / total
    _imm_combine(mu, zm, Pm, z, P)
    return fired


# ---------------------------------------------------------------------------- filters


def _one_run_q(Q, step):
    """The step model's Q, for a run whose process noise is scaled (StepInput.noise_scale)."""
    if step.noise_scale is None:
        return Q
    s = float(step.noise_scale[0])
    return np.ascontiguousarray(Q * (s * s))


class _UpdateFlags:
    """What ``track_batch`` reads of an ``ekf.UpdateResult``: ``range_clipped`` (1,)."""

    __slots__ = ("range_clipped",)

    def __init__(self, fired):
        self.range_clipped = np.array([fired])


_NOT_UPDATED = _UpdateFlags(False)


def _one_run(a, shape):
    a = np.asarray(a, float)
    if a.shape[:1] != (1,) and a.ndim == len(shape) + 1:
        raise ValueError(f"a single-run filter holds one run, got {a.shape[0]}")
    return np.broadcast_to(a, (1,) + shape)


class SingleRunMscEkf(MscEkf):
    """``filters.MscEkf`` for one run (N = 1), its steps compiled. Same interface and state
    arrays (``z`` (1, 6), ``P`` (1, 6, 6)), updated in place."""

    def initialise(self, z0, P0, where=None):
        if where is not None and self.z is not None and not where[0]:
            return
        z0 = _one_run(np.atleast_2d(z0), (6,))
        P0 = _one_run(P0, (6, 6))
        if self.z is None:
            self.z, self.P = np.empty((1, 6)), np.empty((1, 6, 6))
            self._z, self._P = self.z[0], self.P[0]
            self._mu = np.ones((1, 1))
        self.z[:] = z0
        self.P[:] = P0
        self._eps = np.empty((1, 2))

    def predict(self, step, active=None):
        if active is not None and not active[0]:
            return
        model = self._model = _step_model(getattr(self, "_model", None), self.omega, step.dt,
                                          self.sigma_q)
        _ekf_predict(self._z, self._P, model.A, _one_run_q(model.Q, step), step.own_velocity[0],
                     step.own_displacement[0], step.own_velocity_change[0])

    def prediction_nis(self, y, R):
        """(innovation (1, 2), NIS (1,)) of the prediction: ekf.normalised_innovation_squared
        on z, P."""
        nis = _prediction_nis(self._z, self._P, y[0], R[0], self._eps[0])
        return self._eps, np.array([nis])

    def update(self, y, R, mask):
        if not mask[0]:
            return _NOT_UPDATED
        return _UpdateFlags(_ekf_update(self._z, self._P, y[0], R[0], self.joseph,
                                        self.range_rule == "reflect"))

    @property
    def model_probabilities(self):
        return self._mu


class SingleRunImm(Imm):
    """``filters.Imm`` for one run (N = 1), its steps compiled: any M models, per-model process
    noise, a fixed transition matrix or one that follows dt. State arrays as the batched IMM's
    (``zm`` (1, M, 6), ``Pm`` (1, M, 6, 6), ``mu`` (1, M), ``z``, ``P``), updated in place."""

    def initialise(self, z0, P0, where=None):
        if where is not None and self.z is not None and not where[0]:
            return
        z0 = _one_run(np.atleast_2d(z0), (6,))
        P0 = _one_run(P0, (6, 6))
        m = self.n_models
        if self.z is None:
            self.z, self.P = np.empty((1, 6)), np.empty((1, 6, 6))
            self.zm, self.Pm = np.empty((1, m, 6)), np.empty((1, m, 6, 6))
            self.mu = np.empty((1, m))
            self._z, self._P, self._zm, self._Pm, self._mu = (
                self.z[0], self.P[0], self.zm[0], self.Pm[0], self.mu[0])
            self._eps = np.empty((1, 2))
        self.zm[:] = z0[:, None]
        self.Pm[:] = P0[:, None]
        self.mu[:] = self.mu0
        _imm_combine(self._mu, self._zm, self._Pm, self._z, self._P)

    def predict(self, step, active=None):
        if active is not None and not active[0]:
            return
        Pi = np.ascontiguousarray(self.transition(step.dt), float)
        model = self._model = _step_model(getattr(self, "_model", None), self.omegas, step.dt,
                                          self.sigma_q)
        _imm_predict(self._mu, self._zm, self._Pm, Pi, model.A, _one_run_q(model.Q, step),
                     step.own_velocity[0], step.own_displacement[0],
                     step.own_velocity_change[0], self._z, self._P)

    def prediction_nis(self, y, R):
        """(innovation (1, 2), NIS (1,)) of the combined prediction."""
        nis = _prediction_nis(self._z, self._P, y[0], R[0], self._eps[0])
        return self._eps, np.array([nis])

    def update(self, y, R, mask):
        if not mask[0]:
            return _NOT_UPDATED
        return _UpdateFlags(_imm_update(
            self._mu, self._zm, self._Pm, y[0], R[0], self.likelihood == "gaussian",
            self.joseph, self.range_rule == "reflect", INNOVATION_LIKELIHOOD_EPS, self._z,
            self._P))


def single_run_filter(filt):
    """The single-run counterpart of a batched ``MscEkf`` or ``Imm`` (same parameters, its
    state not yet initialised), or None for any other filter (a subclass included: its own
    methods would be lost)."""
    from .mixture import MixtureBank

    if type(filt) is MixtureBank and type(filt.inner) in (MscEkf, Imm):
        return SingleRunBank(filt)
    kind = {MscEkf: SingleRunMscEkf, Imm: SingleRunImm}.get(type(filt))
    if kind is None:
        return None
    out = kind.__new__(kind)
    out.__dict__.update(filt.__dict__)
    out.z = out.P = None
    if kind is SingleRunImm:
        out.zm = out.Pm = out.mu = None
    out.__dict__.pop("_model", None)
    return out


# ---------------------------------------------------------------------------- a mixture bank
# One run's bank (tracker.mixture.MixtureBank): C component slots, the live ones first
# (``n`` of them); per slot an MSC-EKF (zc (C, 6), Pc (C, 6, 6)) or an IMM (muc (C, M),
# zmc (C, M, 6), Pmc (C, M, 6, 6), and its combined zc, Pc); log-weights logw (C,).


@_jit
def _bank_moments(logw, zc, Pc, n, z, P, zu, T):
    """The mixture's mean and covariance with the spread of the means (MixtureBank._moments,
    the sums in slot order)."""
    if n == 1:
        z[:] = zc[0]
        P[:, :] = Pc[0]
        return
    ref = zc[0, 1]
    for c in range(6):
        z[c] = 0.0
    for i in range(n):
        for c in range(6):
            zu[i, c] = zc[i, c]
        zu[i, 1] = ref + _wrap(zc[i, 1] - ref)
        w = math.exp(logw[i])
        for c in range(6):
            z[c] += w * zu[i, c]
    for i in range(n):
        for c in range(6):
            T[i, c] = zu[i, c] - z[c]
    for a in range(6):
        for b in range(a, 6):
            s = 0.0
            for i in range(n):
                s += math.exp(logw[i]) * (Pc[i, a, b] + T[i, a] * T[i, b])
            P[a, b] = s
            P[b, a] = s
    z[1] = _wrap(z[1])


@_jit
def _bank_weigh(logw, loglik, n, prune):
    """w <- w L normalised, pruned below ``prune`` (the heaviest kept); the survivors moved
    to the front in their order. Returns (survivors, their order as old slots (C,))."""
    top = -np.inf
    for i in range(n):
        v = loglik[i]
        logw[i] = logw[i] + (v if math.isfinite(v) else -np.inf)
        if logw[i] > top:
            top = logw[i]
    s = 0.0
    for i in range(n):
        s += math.exp(logw[i] - top) if math.isfinite(top) else 0.0
    lse = top + math.log(s) if s > 0 else -np.inf
    best = 0
    for i in range(n):
        logw[i] = logw[i] - lse
        if logw[i] > logw[best]:
            best = i
    order = np.empty(n, np.int64)
    m = 0
    log_prune = math.log(prune) if prune > 0 else -np.inf
    for i in range(n):
        if not logw[i] < log_prune or i == best:
            order[m] = i
            m += 1
    # renormalise the survivors
    top = -np.inf
    for j in range(m):
        if logw[order[j]] > top:
            top = logw[order[j]]
    s = 0.0
    for j in range(m):
        s += math.exp(logw[order[j]] - top)
    lse = top + math.log(s)
    for j in range(m):
        logw[order[j]] = logw[order[j]] - lse
    return m, order


@_jit
def _bank_ekf_predict(zc, Pc, n, A, Q, v_o, dp, dv, qs):
    """Every live component predicted, component i with the process noise qs[i]^2 Q."""
    w = _work()
    _input(A, v_o, dp, dv, w.u)
    for i in range(n):
        _predict(zc[i], Pc[i], A, w.u, Q, w, qs[i])


@_jit
def _bank_ekf_update(logw, zc, Pc, n, y, R, joseph, reflect, prune):
    """Every live component updated and weighed by its own predictive likelihood, pruned,
    compacted. Returns (live components, whether the range rule fired in every one)."""
    w = _work()
    loglik = np.empty(n)
    all_fired = True
    for i in range(n):
        nis, log_det, _, clipped = _update(zc[i], Pc[i], y, R, joseph, reflect, w)
        loglik[i] = -0.5 * (nis + log_det)
        all_fired = all_fired and clipped
    m, order = _bank_weigh(logw, loglik, n, prune)
    for j in range(m):
        i = order[j]
        if i != j:
            logw[j] = logw[i]
            zc[j, :] = zc[i]
            Pc[j, :, :] = Pc[i]
    return m, all_fired


@_jit
def _bank_imm_predict(muc, zmc, Pmc, zc, Pc, n, Pi, A, Q, v_o, dp, dv, qs):
    for i in range(n):
        _imm_predict(muc[i], zmc[i], Pmc[i], Pi, A, Q, v_o, dp, dv, zc[i], Pc[i], qs[i])


@_jit
def _bank_imm_update(logw, muc, zmc, Pmc, zc, Pc, n, y, R, gaussian, joseph, reflect,
                     eps_floor, prune):
    """The bank of IMMs' update: each component's IMM updated and weighed by its own total
    predictive likelihood log sum_j c_j exp(l_j) (filters.Imm.last_log_likelihood)."""
    m_models = muc.shape[1]
    w = _work()
    loglik = np.empty(n)
    lw = np.empty(m_models)
    all_fired = True
    for i in range(n):
        fired = False
        for j in range(m_models):
            nis, log_det, norm_eps, clipped = _update(zmc[i, j], Pmc[i, j], y, R, joseph,
                                                      reflect, w)
            lw[j] = -0.5 * (nis + log_det) if gaussian else -math.log(norm_eps + eps_floor)
            fired = fired or clipped
        top = lw.max()
        s = 0.0
        for j in range(m_models):
            s += muc[i, j] * math.exp(lw[j] - top)
        loglik[i] = top + math.log(s) if s > 0 else -np.inf
        # mu_j proportional to mu_j exp(l_j), as _imm_update
        tot = 0.0
        for j in range(m_models):
            lw[j] = math.log(muc[i, j]) + lw[j]
        top2 = lw.max()
        for j in range(m_models):
            lw[j] = math.exp(lw[j] - top2)
            tot += lw[j]
        for j in range(m_models):
            muc[i, j] = lw[j] / tot
        _imm_combine(muc[i], zmc[i], Pmc[i], zc[i], Pc[i])
        all_fired = all_fired and fired
    m, order = _bank_weigh(logw, loglik, n, prune)
    for j in range(m):
        i = order[j]
        if i != j:
            logw[j] = logw[i]
            muc[j, :] = muc[i]
            zmc[j, :, :] = zmc[i]
            Pmc[j, :, :, :] = Pmc[i]
            zc[j, :] = zc[i]
            Pc[j, :, :] = Pc[i]
    return m, all_fired


@_jit
def _bank_mixed_models(logw, muc, zmc, n, mu, zm):
    m_models = muc.shape[1]
    for j in range(m_models):
        mu[j] = 0.0
        for c in range(6):
            zm[j, c] = 0.0
    for i in range(n):
        w = math.exp(logw[i]) if n > 1 else 1.0
        for j in range(m_models):
            mu[j] += w * muc[i, j]
            for c in range(6):
                zm[j, c] += w * zmc[i, j, c]


class SingleRunBank:
    """``tracker.mixture.MixtureBank`` for one run, its steps compiled (MSC-EKF or IMM
    components). The same interface the track loop reads: ``z`` (1, 6), ``P`` (1, 6, 6),
    ``alive`` and ``logw`` (1, width), ``components()``, the IMM's mixed mode probabilities.
    Equal to the batched bank to rounding (its sums run in another order)."""

    def __init__(self, bank):
        from .mixture import Mixture

        self._Mixture = Mixture
        self.inner = bank.inner
        self.imm = isinstance(bank.inner, Imm)
        self.n_models = bank.n_models
        self.prune_weight = bank.prune_weight
        self.shared_noise = bank.shared_noise
        self.range_rule = bank.range_rule
        self.n = 1
        self.capacity = 0
        self.count = 0
        self.z, self.P = np.zeros((1, 6)), np.zeros((1, 6, 6))
        self._eps = np.empty((1, 2))
        self._mu = np.ones((1, max(self.n_models, 1)))
        self._zm = np.zeros((1, max(self.n_models, 1), 6))

    def _alloc(self, c):
        m = self.n_models
        self.capacity = c
        self.logw_all = np.full(c, -np.inf)
        self.zc, self.Pc = np.zeros((c, 6)), np.zeros((c, 6, 6))
        self._zu, self._T = np.empty((c, 6)), np.empty((c, 6))
        if self.imm:
            self.muc, self.zmc, self.Pmc = np.zeros((c, m)), np.zeros((c, m, 6)), \
                np.zeros((c, m, 6, 6))

    def initialise(self, z0, P0, where=None, logw=None):
        if where is not None and self.count and not where[0]:
            return
        z0 = np.asarray(z0, float)
        P0 = np.asarray(P0, float)
        if z0.ndim == 2:
            z0, P0 = z0[:, None], P0[..., None, :, :] if P0.ndim == 3 else P0
        c = z0.shape[1]
        P0 = np.broadcast_to(P0, (1, c, 6, 6))
        lw = np.zeros(c) if logw is None else np.asarray(logw, float)[0]
        if c > self.capacity:
            self._alloc(c)
        top = lw.max()
        self.logw_all[:c] = lw - (top + math.log(np.sum(np.exp(lw - top))))
        self.logw_all[c:] = -np.inf
        self.zc[:c], self.Pc[:c] = z0[0], P0[0]
        if self.imm:
            self.zmc[:c] = z0[0][:, None]
            self.Pmc[:c] = P0[0][:, None]
            self.muc[:c] = self.inner.mu0
            for i in range(c):
                _imm_combine(self.muc[i], self.zmc[i], self.Pmc[i], self.zc[i], self.Pc[i])
        self.count = c
        self._moments()

    def _moments(self):
        n = self.count
        _bank_moments(self.logw_all, self.zc, self.Pc, n, self.z[0], self.P[0], self._zu,
                      self._T)
        if self.imm:
            _bank_mixed_models(self.logw_all, self.muc, self.zmc, n, self._mu[0], self._zm[0])
        else:
            self._zm[0, 0] = self.z[0]

    def predict(self, step, active=None):
        if active is not None and not active[0]:
            return
        f = self.inner
        n = self.count
        # The components' process noise: the same angular noise for all (MixtureBank.predict)
        qs = self.z[0, 0] / self.zc[:n, 0] if self.shared_noise and n > 1 else np.ones(n)
        if self.imm:
            Pi = np.ascontiguousarray(f.transition(step.dt), float)
            model = self._model = _step_model(getattr(self, "_model", None), f.omegas, step.dt,
                                              f.sigma_q)
            _bank_imm_predict(self.muc, self.zmc, self.Pmc, self.zc, self.Pc, n, Pi,
                              model.A, _one_run_q(model.Q, step), step.own_velocity[0],
                              step.own_displacement[0], step.own_velocity_change[0], qs)
        else:
            model = self._model = _step_model(getattr(self, "_model", None), f.omega, step.dt,
                                              f.sigma_q)
            _bank_ekf_predict(self.zc, self.Pc, n, model.A, _one_run_q(model.Q, step),
                              step.own_velocity[0], step.own_displacement[0],
                              step.own_velocity_change[0], qs)
        self._moments()

    def prediction_nis(self, y, R):
        nis = _prediction_nis(self.z[0], self.P[0], y[0], R[0], self._eps[0])
        return self._eps, np.array([nis])

    def update(self, y, R, mask):
        if not mask[0]:
            return _NOT_UPDATED
        f = self.inner
        reflect = f.range_rule == "reflect"
        if self.imm:
            n, fired = _bank_imm_update(
                self.logw_all, self.muc, self.zmc, self.Pmc, self.zc, self.Pc, self.count,
                y[0], R[0], f.likelihood == "gaussian", f.joseph, reflect,
                INNOVATION_LIKELIHOOD_EPS, self.prune_weight)
        else:
            n, fired = _bank_ekf_update(self.logw_all, self.zc, self.Pc, self.count, y[0],
                                        R[0], f.joseph, reflect, self.prune_weight)
        self.logw_all[n:self.count] = -np.inf
        self.count = n
        self._moments()
        return _UpdateFlags(fired)

    def widen(self, where, factor):
        if not where[0]:
            return
        n = self.count
        self.Pc[:n] *= factor
        if self.imm:
            self.Pmc[:n] *= factor
            for i in range(n):
                _imm_combine(self.muc[i], self.zmc[i], self.Pmc[i], self.zc[i], self.Pc[i])
        self._moments()

    @property
    def width(self):
        return self.count

    @property
    def alive(self):
        return np.ones((1, self.count), bool)

    @property
    def logw(self):
        return self.logw_all[None, :self.count]

    @property
    def live_components(self):
        return np.array([self.count])

    def live_rows(self):
        """The live components as rows (run, logw, z, P), copied (``MixtureBank``'s live slots
        of this one run, in slot order)."""
        n = self.count
        return (np.zeros(n, np.int64), self.logw_all[:n].copy(), self.zc[:n].copy(),
                self.Pc[:n].copy())

    def components(self):
        n = self.count
        return self._Mixture(self.logw_all[None, :n].copy(), self.zc[None, :n].copy(),
                             self.Pc[None, :n].copy())

    @property
    def model_probabilities(self):
        return self._mu

    @property
    def model_states(self):
        return self._zm
