"""The DAA probability kernel compiled with numba: ``tracker.daa._kernel`` written as loops
over states and samples.

Why: the numpy kernel is some ninety array operations whatever the number of states, so for a
closed loop's frame (one run, a mixture of a few to a few tens of components) it costs about
0.3-0.5 ms in their per-call overhead alone; here a state costs its arithmetic, a few us.
Every DAA output goes through this kernel where numba is installed (``daa.assess`` after a run
and ``daa.lowc_probability`` at a frame alike), so a step's probabilities are the same bits
whichever path computes them.

The same computation as the numpy kernel, state by state: the Cholesky factor of P in z1-last
order (its eigenvalues floored where P is not numerically positive definite, for that state
alone), the fixed samples of z2..z6, their unit-range trajectories, G* in closed form
(``daa._g_star``'s candidates), z1 integrated exactly through the normal CDF
(``0.5 erfc(-x / sqrt 2)``), the first half of the samples first and the second only where the
first leaves the answer open, and p_nmac only where p_lowc exceeds ``DECIDED``. Sums run in
another order and the trigonometry is double precision (the numpy kernel's is single), so
the two agree to rounding: 1e-6 or better in the probabilities (``tests/tracker/test_daa.py``).
Imported only where numba is installed; compiled code is cached on disk.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

_SQRT_HALF = math.sqrt(0.5)
_ORDER = (1, 2, 3, 4, 5, 0)


def _jit(fn):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _phi(x):
    return 0.5 * math.erfc(-x * _SQRT_HALF)


@_jit
def _cholesky(C, L):
    """Lower Cholesky factor of C (6, 6) into L; False where a pivot is not positive."""
    for j in range(6):
        s = C[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, 6):
            t = C[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@_jit
def _conditional_factor(P, L):
    """``daa._conditional_factor`` of one P (6, 6) into L."""
    C = np.empty((6, 6))
    d = np.empty(6)
    for i in range(6):
        d[i] = math.sqrt(max(P[_ORDER[i], _ORDER[i]], 1e-300))
    for i in range(6):
        for j in range(6):
            C[i, j] = 0.5 * (P[_ORDER[i], _ORDER[j]] + P[_ORDER[j], _ORDER[i]]) / (d[i] * d[j])
    if not _cholesky(C, L):
        w, V = np.linalg.eigh(C)
        floor = 1e-12 * max(w[5], 1e-300)
        for k in range(6):
            w[k] = max(w[k], floor)
        for i in range(6):
            for j in range(6):
                s = 0.0
                for k in range(6):
                    s += V[i, k] * w[k] * V[j, k]
                C[i, j] = s + (1e-15 if i == j else 0.0)
        _cholesky(C, L)
    for i in range(6):
        for j in range(6):
            L[i, j] *= d[i]


@_jit
def _f2(t, ts, m2d, bbd, q0, wq, iZ2, TT):
    tau = ts - t
    if TT > 0.0:
        if tau <= 0.0:
            phi = tau * tau
        elif tau >= TT:
            phi = tau * (tau - TT)
        else:
            phi = 0.0
    else:
        phi = tau * tau
    qv = q0 + wq * t
    return max(m2d + bbd * phi, qv * qv * iZ2)


@_jit
def _clamped(c, T):
    """np.fmax(np.fmin(c, T), 0): NaN becomes T."""
    if not c < T:
        return T
    return c if c > 0.0 else 0.0


@_jit
def _g_star(ts, bb, m2, q0, wq, D, Z, TT, T):
    """``daa._g_star`` of one unit-range trajectory."""
    iD2, iZ2 = 1.0 / (D * D), 1.0 / (Z * Z)
    m2d = m2 * iD2
    bbd = bb * iD2
    best = min(max(m2d + bbd * ts * ts, q0 * q0 * iZ2), _f2(T, ts, m2d, bbd, q0, wq, iZ2, TT))
    best = min(best, _f2(_clamped(ts, T), ts, m2d, bbd, q0, wq, iZ2, TT))
    nz = wq != 0.0
    inv_wq = 1.0 / wq if nz else 1.0
    c = -q0 * inv_wq if nz else 0.0
    best = min(best, _f2(_clamped(c, T), ts, m2d, bbd, q0, wq, iZ2, TT))
    c2 = bbd - wq * wq * iZ2
    n_pieces = 2 if TT > 0.0 else 1
    for piece in range(n_pieces):
        tt = 0.0 if piece == 0 else TT
        c1 = -bbd * (2.0 * ts - tt) - 2.0 * iZ2 * q0 * wq
        c0 = bbd * ts * (ts - tt) + m2d - iZ2 * q0 * q0
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc >= 0.0:
            q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
            best = min(best, _f2(_clamped(q / c2, T), ts, m2d, bbd, q0, wq, iZ2, TT))
            best = min(best, _f2(_clamped(c0 / q, T), ts, m2d, bbd, q0, wq, iZ2, TT))
        # (no real root: the numpy kernel's NaN candidates become T, already counted)
    if TT > 0.0:
        best = min(best, _f2(_clamped(ts - TT, T), ts, m2d, bbd, q0, wq, iZ2, TT))
        level = Z * math.sqrt(m2d)
        c = (level - q0) * inv_wq if nz else 0.0
        best = min(best, _f2(_clamped(c, T), ts, m2d, bbd, q0, wq, iZ2, TT))
        c = (-level - q0) * inv_wq if nz else 0.0
        best = min(best, _f2(_clamped(c, T), ts, m2d, bbd, q0, wq, iZ2, TT))
    return math.sqrt(best)


@_jit
def _mean_probability(cond_mu, cond_sd, ts, bb, m2, q0, wq, a, b, D, Z, TT, T):
    """mean over samples a..b-1 of P(z1 >= G*) for one state's samples."""
    s = 0.0
    for m in range(a, b):
        g = _g_star(ts[m], bb[m], m2[m], q0[m], wq[m], D, Z, TT, T)
        mu = cond_mu[m]
        if cond_sd > 0.0:
            s += _phi((mu - g) / cond_sd)
        elif mu >= g:
            s += 1.0
    return s / (b - a)


@_jit
def _refined(cond_mu, cond_sd, ts, bb, m2, q0, wq, D, Z, TT, T, decided):
    """The first half of the samples, and the second too where the first leaves it open."""
    m = cond_mu.shape[0]
    half = m // 2
    p = _mean_probability(cond_mu, cond_sd, ts, bb, m2, q0, wq, 0, half, D, Z, TT, T)
    if p > decided and p < 1.0 - decided:
        p = 0.5 * (p + _mean_probability(cond_mu, cond_sd, ts, bb, m2, q0, wq, half, m, D, Z,
                                         TT, T))
    return p


_Work = namedtuple("_Work", "L mu zs cond_mu z1s px py bx by q0 wq ts bb m2")


@_jit
def _work(n_m):
    return _Work(np.zeros((6, 6)), np.empty(6), np.empty(6), np.empty(n_m), np.empty(n_m),
                 np.empty(n_m), np.empty(n_m), np.empty(n_m), np.empty(n_m), np.empty(n_m),
                 np.empty(n_m), np.empty(n_m), np.empty(n_m), np.empty(n_m))


@_jit
def _state(z, P, xi, n_m, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac, lowc_only, decided,
           w, tc_out, hmd_out, vmd_out):
    """p_nmac, p_lowc of one Gaussian z (6,), P (6, 6) over the first n_m samples of xi; with
    ``lowc_only`` p_nmac is NaN and no sample is written, else the samples' CPA time and
    misses go to tc_out, hmd_out, vmd_out (n_m,)."""
    L, mu, zs = w.L, w.mu, w.zs
    cond_mu, z1s, px, py, bx, by = w.cond_mu, w.z1s, w.px, w.py, w.bx, w.by
    q0, wq, ts, bb, m2 = w.q0, w.wq, w.ts, w.bb, w.m2
    _conditional_factor(P, L)
    for i in range(6):
        mu[i] = z[_ORDER[i]]
    sd = L[5, 5]
    for m in range(n_m):
        for i in range(6):
            acc = mu[i]
            for c in range(i + 1):
                acc += L[i, c] * xi[m, c]
            zs[i] = acc
        z1s[m] = zs[5]
        cond_mu[m] = zs[5] - sd * xi[m, 5]
        az, el, z4, z5, z6 = zs[0], zs[1], zs[2], zs[3], zs[4]
        ca, sa = math.cos(az), math.sin(az)
        ce, se = math.cos(el), math.sin(el)
        x, y = ce * ca, ce * sa
        vx = z4 * x - z5 * sa - z6 * se * ca
        vy = z4 * y + z5 * ca - z6 * se * sa
        px[m], py[m], bx[m], by[m] = x, y, vx, vy
        q0[m] = se
        wq[m] = z4 * se + z6 * ce
        b2 = vx * vx + vy * vy
        pb = x * vx + y * vy
        t_star = -pb / b2 if b2 > 0.0 else 0.0
        bb[m] = b2
        ts[m] = t_star
        m2[m] = max(x * x + y * y + pb * t_star, 0.0)
    p = _refined(cond_mu[:n_m], sd, ts, bb, m2, q0, wq, D, Z, TT, T, decided)
    if lowc_only:
        return np.nan, p
    if volume_is_nmac:
        p_nmac = p
    elif p > decided:
        p_nmac = _refined(cond_mu[:n_m], sd, ts, bb, m2, q0, wq, nmac_D, nmac_Z, 0.0, T,
                          decided)
    else:
        p_nmac = 0.0
    for m in range(n_m):
        tc = min(max(ts[m], 0.0), T)
        z1 = z1s[m]
        r = 1.0 / z1 if z1 > 0.0 else np.inf
        hmd_out[m] = r * math.hypot(px[m] + bx[m] * tc, py[m] + by[m] * tc)
        qv = q0[m] + wq[m] * tc
        vmd_out[m] = qv * r if z1 > 0.0 else math.copysign(np.inf, qv)
        tc_out[m] = tc
    return p_nmac, p


@_jit
def kernel(z, P, xi, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac, lowc_only, decided):
    """p_nmac, p_lowc (S,) and, unless ``lowc_only``, the samples' CPA time, horizontal and
    vertical miss (S, M) of S Gaussians z (S, 6), P (S, 6, 6) over the samples xi (M, 6)
    (``daa.standard_normal_points`` or a prefix of them) for the volume D, Z, TT within the
    look-ahead T."""
    n_s = z.shape[0]
    n_m = xi.shape[0]
    p_lowc = np.empty(n_s)
    p_nmac = np.empty(n_s)
    n_out = 0 if lowc_only else n_s
    tc_out = np.empty((n_out, n_m))
    hmd_out = np.empty((n_out, n_m))
    vmd_out = np.empty((n_out, n_m))
    dummy = np.empty(0)
    w = _work(n_m)
    for s in range(n_s):
        if lowc_only:
            p_nmac[s], p_lowc[s] = _state(z[s], P[s], xi, n_m, D, Z, TT, T, nmac_D, nmac_Z,
                                          volume_is_nmac, True, decided, w, dummy, dummy,
                                          dummy)
        else:
            p_nmac[s], p_lowc[s] = _state(z[s], P[s], xi, n_m, D, Z, TT, T, nmac_D, nmac_Z,
                                          volume_is_nmac, False, decided, w, tc_out[s],
                                          hmd_out[s], vmd_out[s])
    return p_nmac, p_lowc, tc_out, hmd_out, vmd_out


@_jit
def sample_counts(w, m, min_samples):
    """``daa._sample_counts``: 2^j nearest w m, at least min(min_samples, m), at most m."""
    out = np.empty(w.shape[0], np.int64)
    lo = min(min_samples, m)
    for j in range(w.shape[0]):
        c = 2.0 ** np.rint(math.log2(max(w[j] * m, 1e-300)))
        out[j] = int(min(max(c, lo), m))
    return out


@_jit
def mixture_kernel(step, logw, cz, cP, n_steps, xi, D, Z, TT, T, nmac_D, nmac_Z,
                   volume_is_nmac, lowc_only, decided, min_samples):
    """A mixture's steps: components (R rows, in slot order within their step ``step``) with
    log-weights logw, states cz (R, 6), cP (R, 6, 6), each with its share of the samples
    (``sample_counts``). Returns the weights w (R,), counts (R,), the steps' weighted p_nmac
    and p_lowc (n_steps,) (0 where a step's weights sum to 0, NaN at steps without rows) and,
    unless ``lowc_only``, the components' samples (3, sum of counts), row after row."""
    n_r = step.shape[0]
    n_m = xi.shape[0]
    w = np.empty(n_r)
    for j in range(n_r):
        w[j] = math.exp(logw[j])
    counts = sample_counts(w, n_m, min_samples)
    total = 0
    for j in range(n_r):
        total += counts[j]
    samples = np.empty((3, 0 if lowc_only else total))
    acc_l = np.zeros(n_steps)
    acc_n = np.zeros(n_steps)
    tot = np.zeros(n_steps)
    seen = np.zeros(n_steps, np.bool_)
    work = _work(n_m)
    dummy = np.empty(0)
    at = 0
    for j in range(n_r):
        mc = counts[j]
        if lowc_only:
            pn, pl = _state(cz[j], cP[j], xi, mc, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac,
                            True, decided, work, dummy, dummy, dummy)
        else:
            pn, pl = _state(cz[j], cP[j], xi, mc, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac,
                            False, decided, work, samples[0, at:at + mc],
                            samples[1, at:at + mc], samples[2, at:at + mc])
        at += mc
        s = step[j]
        seen[s] = True
        tot[s] += w[j]
        acc_l[s] += w[j] * pl
        acc_n[s] += w[j] * pn
    p_lowc = np.full(n_steps, np.nan)
    p_nmac = np.full(n_steps, np.nan)
    for s in range(n_steps):
        if seen[s]:
            p_lowc[s] = acc_l[s] / tot[s] if tot[s] > 0.0 else 0.0
            p_nmac[s] = acc_n[s] / tot[s] if tot[s] > 0.0 else 0.0
    return w, counts, p_nmac, p_lowc, samples


@_jit
def _finite_state(z, P):
    for i in range(6):
        if not math.isfinite(z[i]):
            return False
        for j in range(6):
            if not math.isfinite(P[i, j]):
                return False
    return z[0] > 0.0


@_jit
def defined_rows(z, P, live):
    """``daa.lowc_defined``: live (N,) with a finite estimate z (N, 6), P (N, 6, 6) at a
    positive 1/r."""
    n = z.shape[0]
    out = np.empty(n, np.bool_)
    for i in range(n):
        out[i] = live[i] and _finite_state(z[i], P[i])
    return out


@_jit
def frame_lowc(z, P, want, run, logw, cz, cP, xi, D, Z, TT, T, nmac_D, nmac_Z,
               volume_is_nmac, decided, min_samples):
    """``daa.lowc_probability`` of one frame's tracks at the runs ``want`` (N,) (NaN
    elsewhere), the same bits: a run with mixture rows (run (R,), logw, cz, cP in slot
    order) is their weighted p_lowc (each component with its share of the samples, as
    ``mixture_kernel``), any other the p_lowc of its Gaussian z, P."""
    n = z.shape[0]
    n_m = xi.shape[0]
    out = np.full(n, np.nan)
    ok = np.empty(n, np.bool_)
    mixed = np.zeros(n, np.bool_)
    for i in range(n):
        ok[i] = want[i] and _finite_state(z[i], P[i])
    for j in range(run.shape[0]):
        mixed[run[j]] = ok[run[j]]
    work = _work(n_m)
    dummy = np.empty(0)
    acc = np.zeros(n)
    tot = np.zeros(n)
    one = np.empty(1)
    for j in range(run.shape[0]):
        i = run[j]
        if not mixed[i] or not _finite_state(cz[j], cP[j]):
            continue
        one[0] = math.exp(logw[j])
        mc = sample_counts(one, n_m, min_samples)[0]
        _, pl = _state(cz[j], cP[j], xi, mc, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac, True,
                       decided, work, dummy, dummy, dummy)
        tot[i] += one[0]
        acc[i] += one[0] * pl
    for i in range(n):
        if mixed[i]:
            out[i] = acc[i] / tot[i] if tot[i] > 0.0 else 0.0
        elif ok[i]:
            out[i] = _state(z[i], P[i], xi, n_m, D, Z, TT, T, nmac_D, nmac_Z, volume_is_nmac,
                            True, decided, work, dummy, dummy, dummy)[1]
    return out


@_jit
def step_percentiles(samples, counts, w, steps_of_rows, q):
    """``daa._weighted_percentiles`` of mixture steps: components' samples (3, sum of counts)
    row after row (counts (R,) each, weights w (R,), a step's rows consecutive, their steps
    steps_of_rows (R,)), each sample weighted by its component's weight over its count.
    Returns the steps in order of appearance (S,) and the percentiles (len(q), 3, S): the
    first sample in stable order whose cumulative weight reaches q / 100 of the step's."""
    n_r = counts.shape[0]
    # the steps' row ranges
    n_s = 0
    for r in range(n_r):
        if r == 0 or steps_of_rows[r] != steps_of_rows[r - 1]:
            n_s += 1
    steps = np.empty(n_s, np.int64)
    first = np.empty(n_s + 1, np.int64)
    s = -1
    for r in range(n_r):
        if r == 0 or steps_of_rows[r] != steps_of_rows[r - 1]:
            s += 1
            steps[s] = steps_of_rows[r]
            first[s] = r
    first[n_s] = n_r
    out = np.full((q.shape[0], 3, n_s), np.nan)
    offset = np.empty(n_r + 1, np.int64)
    offset[0] = 0
    for r in range(n_r):
        offset[r + 1] = offset[r] + counts[r]
    for s in range(n_s):
        a, b = offset[first[s]], offset[first[s + 1]]
        m = b - a
        if m == 0:
            continue
        wts = np.empty(m)
        at = 0
        total = 0.0
        for r in range(first[s], first[s + 1]):
            for _ in range(counts[r]):
                wts[at] = w[r] / counts[r]
                total += wts[at]
                at += 1
        for j in range(3):
            v = samples[j, a:b]
            order = np.argsort(v, kind="mergesort")
            for qi in range(q.shape[0]):
                target = q[qi] / 100.0 * total * (1 - 1e-12)
                cum = 0.0
                pick = v[order[m - 1]]
                for i in range(m):
                    cum += wts[order[i]]
                    if cum >= target:
                        pick = v[order[i]]
                        break
                out[qi, j, s] = pick
    return steps, out
