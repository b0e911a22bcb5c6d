"""``tracker.portable``'s functions of one float, compiled with numba: the same operations in the
same order, so the same bits (``tests/tracker/test_portable.py`` holds them equal to the numpy
versions on a million arguments). numba leaves IEEE-754 arithmetic as written: without
``fastmath`` it neither reassociates nor fuses a multiply and an add, so these are as portable
as the numpy versions.

Why: a closed loop images one frame of one run at a time, where the numpy versions' per-call
overhead on arrays of one element is nearly all their cost (about 130 us for an ``arctan2``).
Arguments are checked by the callers (finite; ``sincos`` below ``portable.MAX_ANGLE``).
Compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import portable as _p


def _jit(fn):
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


_SIN = np.array(_p._SIN)
_COS = np.array(_p._COS)
_ATAN = np.array(_p._ATAN)
_EXP = np.array(_p._EXP)
_ATAN_HI, _ATAN_LO = _p._ATAN_HI.copy(), _p._ATAN_LO.copy()
_C1, _C2, _C3, _C4 = _p._C1, _p._C2, _p._C3, _p._C4
_PIO2_HI, _PIO2_LO, _PI_HI, _PI_LO = _p._PIO2_HI, _p._PIO2_LO, _p._PI_HI, _p._PI_LO
_TWO_OVER_PI, _SPLIT = _p._TWO_OVER_PI, _p._SPLIT
_LN2_HI, _LN2_LO, _INV_LN2 = _p._LN2_HI, _p._LN2_LO, _p._INV_LN2


@_jit
def _horner(c, x):
    n = c.size
    acc = c[n - 1] * x + c[n - 2]
    for i in range(n - 3, -1, -1):
        acc = acc * x + c[i]
    return acc


@_jit
def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@_jit
def sincos(x):
    """(sin x, cos x) of one float (|x| < portable.MAX_ANGLE)."""
    n = np.rint(x * _TWO_OVER_PI)
    t = x - n * _C1
    s, e = _two_sum(t, -(n * _C2))
    s, e2 = _two_sum(s, -(n * _C3))
    s, e3 = _two_sum(s, -(n * _C4))
    hi, lo = _two_sum(s, (e + e2) + e3)
    q = n % 4.0  # numpy's remainder: the divisor's sign
    r2 = hi * hi
    sn = hi + (hi * r2 * _horner(_SIN, r2) + lo * (1.0 - 0.5 * r2))
    p = hi * hi  # Dekker's exact square, as portable._two_square
    t2 = _SPLIT * hi
    ah = t2 - (t2 - hi)
    al = hi - ah
    e_sq = ((ah * ah - p) + 2.0 * ah * al) + al * al
    w, werr = _two_sum(1.0, -0.5 * p)
    cs = w + ((werr - 0.5 * e_sq) + (p * p * _horner(_COS, p) - lo * hi))
    if q == 1.0 or q == 3.0:
        sn, cs = cs, sn
    if q >= 2.0:
        sn = -sn
    if q == 1.0 or q == 2.0:
        cs = -cs
    return sn, cs


@_jit
def arctan2(y, x):
    """The angle of (x, y) in [-pi, pi] (finite arguments), as ``portable.arctan2``."""
    ax, ay = abs(x), abs(y)
    swap = ay > ax
    num, den = (ax, ay) if swap else (ay, ax)
    t = num / (den if den > 0.0 else 1.0)
    j = np.rint(16.0 * t)
    c = j * 0.0625
    u = (t - c) / (1.0 + t * c)
    ji = int(j)
    hi, lo = _two_sum(_ATAN_HI[ji], u)
    lo = lo + (_ATAN_LO[ji] + u * (u * u) * _horner(_ATAN, u * u))
    if swap:
        hi_s, lo_s = _two_sum(_PIO2_HI, -hi)
        hi, lo = hi_s, lo_s + (_PIO2_LO - lo)
    neg = math.copysign(1.0, x) < 0.0
    if neg:
        hi_n, lo_n = _two_sum(_PI_HI, -hi)
        hi, lo = hi_n, lo_n + (_PI_LO - lo)
    out = hi + lo
    if ax == 0.0 and ay == 0.0:
        out = np.pi if neg else 0.0
    return math.copysign(out, y)


@_jit
def exp(x):
    """e^x of one float, as ``portable.exp`` (inf above 709, 0 below -745)."""
    if x > 709.0:
        return np.inf
    if x < -745.0:
        return 0.0
    k = math.floor(x * _INV_LN2 + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    return math.ldexp(_horner(_EXP, r), int(k))
