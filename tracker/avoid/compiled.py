"""The bands' kernel compiled with numba: ``tracker.avoid.bands._block_probability``'s intervals
and their union per sample, written as loops.

The numpy kernel builds (states x samples x changes x grid times) arrays; for a closed loop's
one run a frame (the return's band of a mixture's tens of components) that is tens of
milliseconds of temporaries. Here each sample's grid is swept in place: the z1 interval at each
grid time (the vertical one first, the horizontal one only where it is not empty, in the same
stable root forms), each run of violating grid times merged into one interval as it goes, and
a sort and sweep only for a sample with several runs. The normal
CDF is ``0.5 erfc(-x / sqrt 2)`` (scipy's ``ndtr`` to rounding). Results equal the numpy
kernel's to rounding (``tests/tracker/test_avoid.py``). Imported only where numba is
installed; compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_SQRT_HALF = math.sqrt(0.5)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _phi(x):
    return 0.5 * math.erfc(-x * _SQRT_HALF)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def band_kernel(cond_mu, cond_sd, px, py, bx, by, q0, wq, paths, path_of, t, dthr, zthr):
    """p (S, J): for S Gaussians' samples (S, M) (conditional mean and sigma of z1, the
    unit-range trajectories' horizontal position and rate, vertical position and rate), the
    own-ship offsets paths[path_of[s]] ((J, G, 3) north, east, up on the grid t (G,)) and the
    cylinder DTHR, ZTHR."""
    n_s, n_m = cond_mu.shape
    n_j, n_g = paths.shape[1], paths.shape[2]
    out = np.zeros((n_s, n_j))
    lo = np.empty(n_g)
    hi = np.empty(n_g)
    d2 = dthr * dthr
    inf = np.inf
    for s in range(n_s):
        sd = cond_sd[s]
        ps = path_of[s]
        for j in range(n_j):
            acc = 0.0
            for m in range(n_m):
                n_run = 0
                in_run = False
                run_lo = inf
                run_hi = inf
                pxm, pym, bxm, bym = px[s, m], py[s, m], bx[s, m], by[s, m]
                q0m, wqm = q0[s, m], wq[s, m]
                for g in range(n_g + 1):
                    valid = False
                    if g < n_g:
                        tg = t[g]
                        # Vertical: dz - zthr <= q / z1 <= dz + zthr
                        q = q0m + wqm * tg
                        dz = paths[ps, j, g, 2]
                        va = dz - zthr
                        vb = dz + zthr
                        v_ok = True
                        if q > 0.0:
                            if vb <= 0.0:
                                v_ok = False
                            else:
                                low = q / vb
                                high = q / va if va > 0.0 else inf
                        elif q < 0.0:
                            if va >= 0.0:
                                v_ok = False
                            else:
                                low = q / va
                                high = q / vb if vb < 0.0 else inf
                        else:
                            if va > 0.0 or vb < 0.0:
                                v_ok = False
                            else:
                                low = 0.0
                                high = inf
                        if v_ok:
                            ax = pxm + bxm * tg
                            ay = pym + bym * tg
                            a = ax * ax + ay * ay
                            dx = paths[ps, j, g, 0]
                            dy = paths[ps, j, g, 1]
                            b = ax * dx + ay * dy
                            c = dx * dx + dy * dy - d2
                            disc = b * b - a * c
                            h_ok = True
                            if c < 0.0:  # a ray: every z1 beyond the positive root
                                root = math.sqrt(max(disc, 0.0))
                                h_low = a / (b + root) if b >= 0.0 else (b - root) / c
                                h_high = inf
                            elif disc >= 0.0 and b > 0.0:  # a finite interval
                                root = math.sqrt(disc)
                                h_low = a / (b + root)
                                h_high = (b + root) / c if c > 0.0 else inf
                            else:
                                h_ok = False
                            if h_ok:
                                if h_low > low:
                                    low = h_low
                                if h_high < high:
                                    high = h_high
                                valid = low <= high and math.isfinite(low)
                    if valid:  # a grid time in violation: its run's interval grows
                        if in_run:
                            if low < run_lo:
                                run_lo = low
                            if high > run_hi:
                                run_hi = high
                        else:
                            in_run = True
                            run_lo, run_hi = low, high
                    elif in_run:  # a run of violating times ends: one interval of z1
                        lo[n_run] = run_lo
                        hi[n_run] = run_hi
                        n_run += 1
                        in_run = False
                if n_run == 0:
                    continue
                mu = cond_mu[s, m]
                if n_run == 1:
                    top = 1.0 if hi[0] == inf else _phi((hi[0] - mu) / sd)
                    acc += top - _phi((lo[0] - mu) / sd)
                    continue
                # Several runs (a violation, a gap, another): sort by lower end and sweep
                for i in range(1, n_run):
                    a_lo, a_hi = lo[i], hi[i]
                    k = i - 1
                    while k >= 0 and lo[k] > a_lo:
                        lo[k + 1], hi[k + 1] = lo[k], hi[k]
                        k -= 1
                    lo[k + 1], hi[k + 1] = a_lo, a_hi
                covered = -inf
                mass = 0.0
                for i in range(n_run):
                    start = lo[i] if lo[i] > covered else covered
                    if hi[i] > start:
                        top = 1.0 if hi[i] == inf else _phi((hi[i] - mu) / sd)
                        mass += top - _phi((start - mu) / sd)
                    if hi[i] > covered:
                        covered = hi[i]
                acc += mass
            out[s, j] = acc / n_m
    return out
