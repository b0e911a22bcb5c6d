"""One run's tracker in compiled 6x6 algebra: the MSC-EKF and an IMM of any M MSC-EKFs.

``track_batch`` steps N runs as arrays, about a hundred numpy calls per step whatever N; for a
single run (a replayed flight log, an online tracker) those calls are nearly all the cost. This
module runs the same loop for one run (``track_batch``'s start, predict, update and end rules,
``ekf.predict`` / ``ekf.update``, ``filters.Imm``'s mixing and log-domain mode probabilities,
``motion.StepModel`` reused while dt stays within 1e-9 of itself) as one function compiled with
numba, the 6x6 products written out as loops over preallocated work arrays. Results equal the
batched path's to rounding (sums are taken in another order): ``tests/tracker/test_single.py``.

Why numba (measured, docs/benchmarks.md): plain Python floats spend about 40 us on one 6x6
``Phi P Phi^T`` alone, and numpy for one run is bound by its per-call overhead (about 1 us a
call, ~100 calls a step); compiled, a whole IMM step of 3 models takes a few microseconds.
numba is imported only when a single run is tracked, never by ``import tracker`` or by batches
of several runs, so worker start-up does not pay for it; compiled code is cached on disk
(``cache=True``) so a process after the first loads it instead of compiling it. Without numba
(``AVAILABLE`` false) single runs take the batched path.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the tracker usable
    numba = None

AVAILABLE = numba is not None

_TWO_PI = 2.0 * math.pi
_END_CODES = ("", "diverged", "no-measurement", "elevation")  # indices used by the kernel


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if AVAILABLE else fn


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
    """f_Z of x into z; returns (r, az, el) for the Jacobian."""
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
    """out = A B A^T (6x6), symmetrised later by the caller."""
    _matmul(A, B, tmp)
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += tmp[i, k] * A[j, k]
            out[i, j] = s


@_jit
def _step_model(omega, dt, sigma_q, A, Q):
    """motion.StepModel's A (6x6) and Q (6x6); returns the F and G blocks as tuples."""
    wt = omega * dt
    if abs(wt) < 1e-9:
        s, c = dt, 0.5 * omega * dt**2
    else:
        s, c = math.sin(wt) / omega, (1.0 - math.cos(wt)) / omega
    cw, sw = math.cos(wt), math.sin(wt)
    A[:, :] = 0.0
    for i in range(3):
        A[i, i] = 1.0
    A[0, 3], A[0, 4], A[1, 3], A[1, 4], A[2, 5] = s, -c, c, s, dt
    A[3, 3], A[3, 4], A[4, 3], A[4, 4], A[5, 5] = cw, -sw, sw, cw, 1.0
    q = sigma_q**2
    Q[:, :] = 0.0
    for i in range(3):
        Q[i, i] = q * dt**3 / 3.0
        Q[i, 3 + i] = Q[3 + i, i] = q * dt**2 / 2.0
        Q[3 + i, 3 + i] = q * dt


@_jit
def _predict(z, P, A, u, Q, w):
    """ekf.predict in place on z (6,), P (6, 6); w: work arrays."""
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
    for i in range(6):
        for j in range(6):
            T1[i, j] = T2[i, j] + Phi[i, j]
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (T1[i, j] + T1[j, i])
    _cartesian_to_msc(xp, z)


@_jit
def _innovation(z, P, y0, y1, R):
    """(eps0, eps1, Sinv00, Sinv01, Sinv10, Sinv11, det) as ekf.innovation."""
    e0 = _wrap(y0 - z[1])
    e1 = y1 - z[2]
    a, b = P[1, 1] + R[0, 0], P[1, 2] + R[0, 1]
    c, d = P[2, 1] + R[1, 0], P[2, 2] + R[1, 1]
    det = a * d - b * c
    return e0, e1, d / det, -b / det, -c / det, a / det, det


@_jit
def _nis(e0, e1, i00, i01, i10, i11):
    return e0 * (i00 * e0 + i01 * e1) + e1 * (i10 * e0 + i11 * e1)


@_jit
def _update(z, P, y0, y1, R, joseph, reflect, w):
    """ekf.update in place; returns (nis, log det(2 pi S), |eps|, range clipped)."""
    e0, e1, i00, i01, i10, i11, det = _innovation(z, P, y0, y1, R)
    K, T1, T2 = w.K, w.T1, w.T2
    for i in range(6):
        K[i, 0] = P[i, 1] * i00 + P[i, 2] * i10
        K[i, 1] = P[i, 1] * i01 + P[i, 2] * i11
    for i in range(6):
        z[i] += K[i, 0] * e0 + K[i, 1] * e1
    if joseph:
        for i in range(6):
            for j in range(6):
                T2[i, j] = (1.0 if i == j else 0.0)
            T2[i, 1] -= K[i, 0]
            T2[i, 2] -= K[i, 1]
        _abat(T2, P, T1, w.Phi)
        for i in range(6):
            for j in range(6):
                kr0 = K[i, 0] * R[0, 0] + K[i, 1] * R[1, 0]
                kr1 = K[i, 0] * R[0, 1] + K[i, 1] * R[1, 1]
                T1[i, j] = w.Phi[i, j] + kr0 * K[j, 0] + kr1 * K[j, 1]
    else:
        for i in range(6):
            for j in range(6):
                T1[i, j] = P[i, j] - (K[i, 0] * P[1, j] + K[i, 1] * P[2, j])
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (T1[i, j] + T1[j, i])
    z1 = z[0]
    lo, hi = 1.0 / 100_000.0, 1.0 / 1.0  # ekf.R_MAX_M, ekf.R_MIN_M
    clipped = z1 < lo or z1 > hi
    if reflect:
        z1 = abs(z1)
    z[0] = min(max(z1, lo), hi)
    z[1] = _wrap(z[1])
    nis = _nis(e0, e1, i00, i01, i10, i11)
    return nis, math.log((2.0 * math.pi) ** 2 * det), math.hypot(e0, e1), clipped


@_jit
def _mix(weights, zm, Pm, z_out, P_out, w):
    """filters.mix_msc for weights (M_in, M_out): z_out (M_out, 6), P_out (M_out, 6, 6)."""
    m_in, m_out = weights.shape
    zu = w.zu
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
        for a in range(6):
            for b in range(6):
                s = 0.0
                for i in range(m_in):
                    s += weights[i, o] * Pm[i, a, b]
                t = 0.0
                for i in range(m_in):
                    t += weights[i, o] * (zu[i, a] - z_out[o, a]) * (zu[i, b] - z_out[o, b])
                w.T1[a, b] = s + t
        for a in range(6):
            for b in range(6):
                P_out[o, a, b] = 0.5 * (w.T1[a, b] + w.T1[b, a])
        z_out[o, 1] = _wrap(z_out[o, 1])


# Work arrays of one run's loop, allocated once per run (a namedtuple: numba compiles its
# attribute reads away).
_Work = namedtuple("_Work", "x xp Jx Jz T1 T2 Phi K zu")


@_jit
def _track(t, y, R, pos, vel, init_range, init_vc, P0, omegas, Pi, mu0, sigma_q, imm,
           gaussian, joseph, reflect, coast_limit, max_abs_el, out_z, out_P, out_mu, live,
           updated, innov, nis_out):
    """track_batch for one run; fills the output arrays, returns (end code, end time, clips)."""
    k_steps = t.shape[0]
    m = omegas.shape[0]
    w = _Work(np.empty(6), np.empty(6), np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)),
              np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 2)), np.empty((m, 6)))
    zm = np.empty((m, 6))
    Pm = np.empty((m, 6, 6))
    z0m = np.empty((m, 6))
    P0m = np.empty((m, 6, 6))
    mu = mu0.copy()
    mix_w = np.empty((m, m))
    comb_w = np.empty((m, 1))
    z = np.empty((1, 6))
    P = np.empty((1, 6, 6))
    A = np.empty((m, 6, 6))
    Q = np.empty((6, 6))
    u = np.empty(6)
    loglik = np.empty(m)
    model_dt = -1.0
    started = False
    ended = False
    end_code = 0
    end_time = np.nan
    last_meas = -np.inf
    clips = 0
    for k in range(k_steps):
        alive = started and not ended
        if k > 0 and alive:
            dt = t[k] - t[k - 1]
            if not (model_dt >= 0.0 and abs(model_dt - dt) <= 1e-9 * dt):
                model_dt = dt
                for j in range(m):
                    _step_model(omegas[j], dt, sigma_q, A[j], Q)
            if imm:  # mixing with mu_{k-1}
                for j in range(m):
                    c = 0.0
                    for i in range(m):
                        c += mu[i] * Pi[i, j]
                    for i in range(m):
                        mix_w[i, j] = Pi[i, j] * mu[i] / c
                    loglik[j] = c  # the predicted probabilities, kept here
                _mix(mix_w, zm, Pm, z0m, P0m, w)
                for j in range(m):
                    mu[j] = loglik[j]
            else:
                z0m[0, :] = zm[0, :]
                P0m[0, :, :] = Pm[0, :, :]
            for j in range(m):
                _input(A[j], vel[k - 1], pos[k] - pos[k - 1], vel[k] - vel[k - 1], u)
                _predict(z0m[j], P0m[j], A[j], u, Q, w)
                zm[j, :] = z0m[j, :]
                Pm[j, :, :] = P0m[j, :, :]
            _combine(imm, mu, comb_w, zm, Pm, z, P, w)
        usable = math.isfinite(y[k, 0]) and math.isfinite(y[k, 1])
        if not started and usable:
            r, vc = init_range, init_vc
            for j in range(m):
                zm[j, 0], zm[j, 1], zm[j, 2] = 1.0 / r, y[k, 0], y[k, 1]
                zm[j, 3], zm[j, 4], zm[j, 5] = -vc / r, 0.0, 0.0
                Pm[j, :, :] = P0
                mu[j] = mu0[j]
            _combine(imm, mu, comb_w, zm, Pm, z, P, w)
            started = True
        alive = started and not ended
        if alive and usable:
            e0, e1, i00, i01, i10, i11, _ = _innovation(z[0], P[0], y[k, 0], y[k, 1], R[k])
            innov[k, 0], innov[k, 1] = e0, e1
            nis_out[k] = _nis(e0, e1, i00, i01, i10, i11)
            any_clip = False
            for j in range(m):
                nis_j, logdet, norm_eps, clipped = _update(zm[j], Pm[j], y[k, 0], y[k, 1],
                                                           R[k], joseph, reflect, w)
                loglik[j] = (-0.5 * (nis_j + logdet) if gaussian
                             else -math.log(norm_eps + 1e-7))
                any_clip = any_clip or clipped
            if imm:  # filters.mode_probability_update, in the log domain
                top = -np.inf
                for j in range(m):
                    loglik[j] += math.log(mu[j])
                    top = max(top, loglik[j])
                total = 0.0
                for j in range(m):
                    loglik[j] = math.exp(loglik[j] - top)
                    total += loglik[j]
                for j in range(m):
                    mu[j] = loglik[j] / total
            _combine(imm, mu, comb_w, zm, Pm, z, P, w)
            clips += any_clip
            last_meas = t[k]
            updated[k] = True
        if alive:
            finite = True
            for a in range(6):
                finite = finite and math.isfinite(z[0, a])
                for b in range(6):
                    finite = finite and math.isfinite(P[0, a, b])
            if not finite:
                end_code = 1
            elif t[k] - last_meas > coast_limit:
                end_code = 2
            elif abs(z[0, 2]) > max_abs_el:
                end_code = 3
            if end_code:
                ended = True
                end_time = t[k]
        if started and not ended:
            live[k] = True
            out_z[k, :] = z[0, :]
            out_P[k, :, :] = P[0, :, :]
            for j in range(m):
                out_mu[k, j] = mu[j] if imm else 1.0
    return end_code, end_time, clips


@_jit
def _input(A, v_o, dp, dv, u):
    """motion.StepModel.input: u = [F v_o - dp, (G v_o - v_o) - dv] with F = A[:3, 3:],
    G = A[3:, 3:]."""
    for i in range(3):
        fv = A[i, 3] * v_o[0] + A[i, 4] * v_o[1] + A[i, 5] * v_o[2]
        gv = A[3 + i, 3] * v_o[0] + A[3 + i, 4] * v_o[1] + A[3 + i, 5] * v_o[2]
        u[i] = fv - dp[i]
        u[3 + i] = gv - v_o[i] - dv[i]


@_jit
def _combine(imm, mu, comb_w, zm, Pm, z, P, w):
    if imm:
        for j in range(mu.shape[0]):
            comb_w[j, 0] = mu[j]
        _mix(comb_w, zm, Pm, z, P, w)
    else:
        z[0, :] = zm[0, :]
        P[0, :, :] = Pm[0, :, :]


def track_one(t, y, R, own_position, own_velocity, config, init_range_m,
              init_closing_speed_mps, P0, filt):
    """One run (y (K, 2), R (K, 2, 2), own position and velocity (K, 3)) with the filter
    ``filt`` (an ``MscEkf`` or an ``Imm``) as configured; returns the fields of a TrackResult
    for N = 1: z, P, live, updated, innovation, nis, model probabilities, end reason, end
    time, range clips."""
    imm = hasattr(filt, "omegas")
    omegas = np.asarray(filt.omegas if imm else [filt.omega], float)
    m = omegas.shape[0]
    Pi = np.asarray(filt.Pi if imm else np.ones((1, 1)), float)
    mu0 = np.asarray(filt.mu0 if imm else np.ones(1), float)
    k = t.shape[0]
    out_z = np.full((k, 6), np.nan)
    out_P = np.full((k, 6, 6), np.nan)
    out_mu = np.full((k, m), np.nan)
    live = np.zeros(k, bool)
    updated = np.zeros(k, bool)
    innov = np.full((k, 2), np.nan)
    nis = np.full(k, np.nan)
    gaussian = getattr(filt, "likelihood", "gaussian") == "gaussian"
    with np.errstate(all="ignore"):
        code, end_time, clips = _track(
            np.ascontiguousarray(t, float), np.ascontiguousarray(y, float),
            np.ascontiguousarray(R, float), np.ascontiguousarray(own_position, float),
            np.ascontiguousarray(own_velocity, float), float(init_range_m),
            float(init_closing_speed_mps), np.ascontiguousarray(P0, float), omegas,
            np.ascontiguousarray(Pi), np.ascontiguousarray(mu0), filt.sigma_q, imm, gaussian,
            filt.joseph, filt.range_rule == "reflect", float(config.coast_limit_s),
            float(config.max_abs_el_rad), out_z, out_P, out_mu, live, updated, innov, nis)
    return (out_z, out_P, live, updated, innov, nis, out_mu, _END_CODES[code], end_time,
            clips)
