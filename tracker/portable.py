"""Elementary functions whose bits do not depend on the machine: ``sin``, ``cos``, ``arctan2``,
``exp``, ``hypot`` of float64 arrays, built from IEEE-754 additions, multiplications, divisions and
square roots only (each correctly rounded on every machine, in every SIMD width).

numpy's own ``sin``, ``cos``, ``arctan2`` dispatch on the CPU: on AVX-512 machines (x86-64-v4)
they run Intel's SVML kernels, elsewhere the C library's ``sin``, whose x86-64 builds choose
an FMA variant on CPUs that have it; each choice rounds some last bits differently (about 1 in
1000 values, by 1 ulp). What goes through this module (the kinematic truth, the camera's
bearings and detection chance, the true MSC state) is bit for bit the same on any machine; the
rest (the tracker's filters, BLAS, JSBSim) is the same to rounding.

Accuracy: ``sin``, ``cos``, ``exp`` within 1 ulp, ``arctan2`` within 2 ulp of the C library's
(tested against ``math`` on random and special arguments). Arguments: finite, and for
``sin``/``cos`` of magnitude below 2**26 rad (larger ones are refused: no angle of a run comes
near).
"""

from __future__ import annotations

from fractions import Fraction
from math import factorial

import numpy as np

# pi/2 in four parts: C1, C2, C3 of 27 bits, so n * C1 .. n * C3 are exact for |n| < 2**26
# (tests/tracker/test_portable.py recomputes every constant to 60 digits)
_C1 = float.fromhex("0x1.921fb54000000p+0")
_C2 = float.fromhex("0x1.10b4610000000p-30")
_C3 = float.fromhex("0x1.a626330000000p-58")
_C4 = float.fromhex("0x1.45c06e0e68948p-86")
_PIO2_HI, _PIO2_LO = float.fromhex("0x1.921fb54442d18p+0"), float.fromhex("0x1.1a62633145c07p-54")
_PI_HI, _PI_LO = float.fromhex("0x1.921fb54442d18p+1"), float.fromhex("0x1.1a62633145c07p-53")
_TWO_OVER_PI = float.fromhex("0x1.45f306dc9c883p-1")
MAX_ANGLE = 2.0 ** 26

# atan(j / 16), j = 0 .. 16, as hi + lo
_ATAN_HI = np.array([float.fromhex(h) for h in (
    "0x0.0p+0", "0x1.ff55bb72cfdeap-5", "0x1.fd5ba9aac2f6ep-4", "0x1.7b97b4bce5b02p-3",
    "0x1.f5b75f92c80ddp-3", "0x1.362773707ebccp-2", "0x1.6f61941e4def1p-2",
    "0x1.a64eec3cc23fdp-2", "0x1.dac670561bb4fp-2", "0x1.0657e94db30d0p-1",
    "0x1.1e00babdefeb4p-1", "0x1.345f01cce37bbp-1", "0x1.4978fa3269ee1p-1",
    "0x1.5d58987169b18p-1", "0x1.700a7c5784634p-1", "0x1.819d0b7158a4dp-1",
    "0x1.921fb54442d18p-1")])
_ATAN_LO = np.array([float.fromhex(h) for h in (
    "0x0.0p+0", "-0x1.c934d86d23f1dp-60", "-0x1.cd37686760c17p-59", "0x1.347b0b4f881cap-58",
    "0x1.8ab6e3cf7afbdp-57", "-0x1.963a544b672d8p-57", "-0x1.c63aae6f6e918p-56",
    "-0x1.24dec1b50b7ffp-56", "0x1.a2b7f222f65e2p-56", "-0x1.d5b495f6349e6p-56",
    "-0x1.928df287a668fp-58", "0x1.1021137c71102p-55", "0x1.2419a87f2a458p-56",
    "0x1.0028e4bc5e7cap-57", "-0x1.8c34d25aadef6p-56", "-0x1.bf76229d3b917p-56",
    "0x1.1a62633145c07p-55")])

# Taylor coefficients, correctly rounded: on |r| <= pi/4 (sin, cos) and |u| <= 1/32 (atan) the
# first omitted term is below 2**-60 of the value
_SIN = [float(Fraction((-1) ** k, factorial(2 * k + 1))) for k in range(1, 10)]  # r^3 .. r^19
_COS = [float(Fraction((-1) ** k, factorial(2 * k))) for k in range(2, 11)]  # r^4 .. r^20
_ATAN = [float(Fraction((-1) ** k, 2 * k + 1)) for k in range(1, 7)]  # u^3 .. u^13
_SPLIT = 134217729.0  # 2**27 + 1: Veltkamp's split of a double into two 26-bit halves


def _horner(coefficients, x):
    acc = coefficients[-1] * x + coefficients[-2]
    for c in coefficients[-3::-1]:
        acc = acc * x + c
    return acc


def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_square(a):
    """a * a as hi + lo, exactly (Dekker's product without FMA)."""
    p = a * a
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    return p, ((ah * ah - p) + 2.0 * ah * al) + al * al


def _reduce(x):
    """x = n pi/2 + (hi + lo), |hi + lo| <= about pi/4; n (float) and the quadrant n mod 4."""
    x = np.asarray(x, float)
    if not (np.abs(x) < MAX_ANGLE).all():  # NaN fails the comparison too
        raise ValueError(f"portable sin/cos: arguments must be finite and below {MAX_ANGLE:g} "
                         "in magnitude")
    n = np.rint(x * _TWO_OVER_PI)
    t = x - n * _C1  # exact: n * C1 is exact and within a factor 2 of x (or n = 0)
    s, e = _two_sum(t, -(n * _C2))
    s, e2 = _two_sum(s, -(n * _C3))
    s, e3 = _two_sum(s, -(n * _C4))
    hi, lo = _two_sum(s, (e + e2) + e3)
    return hi, lo, np.remainder(n, 4.0)


def _sin_kernel(hi, lo):
    r2 = hi * hi
    return hi + (hi * r2 * _horner(_SIN, r2) + lo * (1.0 - 0.5 * r2))


def _cos_kernel(hi, lo):
    p, e = _two_square(hi)
    w, werr = _two_sum(1.0, -0.5 * p)
    r2 = p
    return w + ((werr - 0.5 * e) + (r2 * r2 * _horner(_COS, r2) - lo * hi))


def sincos(x):
    """(sin x, cos x), from one argument reduction."""
    hi, lo, q = _reduce(x)
    s, c = _sin_kernel(hi, lo), _cos_kernel(hi, lo)
    odd = (q == 1.0) | (q == 3.0)
    sn, cs = np.where(odd, c, s), np.where(odd, s, c)
    sn = np.where(q >= 2.0, -sn, sn)
    cs = np.where((q == 1.0) | (q == 2.0), -cs, cs)
    return (sn[()], cs[()]) if sn.ndim == 0 else (sn, cs)


def sin(x):
    return sincos(x)[0]


def cos(x):
    return sincos(x)[1]


def _atan_unit(t):
    """atan(t) for t in [0, 1], as hi + lo: atan(j/16) + atan(u), u = (t - j/16)/(1 + t j/16),
    |u| <= 1/32."""
    j = np.rint(16.0 * t)
    c = j * 0.0625
    u = (t - c) / (1.0 + t * c)  # t - c exact (Sterbenz) for j >= 1; u = t for j = 0
    ji = j.astype(np.intp)
    hi = _ATAN_HI[ji]
    tail = _ATAN_LO[ji] + u * (u * u) * _horner(_ATAN, u * u)
    return _two_sum(hi, u), tail


def arctan2(y, x):
    """The angle of (x, y) in [-pi, pi], as numpy's ``arctan2`` (0 for (0, 0); finite
    arguments)."""
    y, x = np.broadcast_arrays(np.asarray(y, float), np.asarray(x, float))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("portable arctan2: arguments must be finite")
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    num, den = np.where(swap, ax, ay), np.where(swap, ay, ax)
    t = np.divide(num, np.where(den > 0.0, den, 1.0))  # (0, 0): t = 0
    (hi, lo), tail = _atan_unit(t)
    lo = lo + tail
    # swap: pi/2 - a;  x < 0: pi - a (on the swapped or unswapped angle)
    hi_s, lo_s = _two_sum(_PIO2_HI, -hi)
    hi = np.where(swap, hi_s, hi)
    lo = np.where(swap, lo_s + (_PIO2_LO - lo), lo)
    hi_n, lo_n = _two_sum(_PI_HI, -hi)
    neg = np.signbit(x)
    hi = np.where(neg, hi_n, hi)
    lo = np.where(neg, lo_n + (_PI_LO - lo), lo)
    out = hi + lo
    out = np.where((ax == 0.0) & (ay == 0.0), np.where(neg, np.pi, 0.0), out)
    out = np.copysign(out, y)
    return out[()] if out.ndim == 0 else out


def hypot(x, y):
    """sqrt(x^2 + y^2) (no scaling: for lengths well inside float64's range)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return np.sqrt(x * x + y * y)


# ln 2 in two parts: _LN2_HI has 32 bits, so k * _LN2_HI is exact for |k| < 2**20
_LN2_HI = float.fromhex("0x1.62e42fee00000p-1")
_LN2_LO = float.fromhex("0x1.a39ef35793c76p-33")
_INV_LN2 = float.fromhex("0x1.71547652b82fep+0")
_EXP = [float(Fraction(1, factorial(k))) for k in range(0, 15)]  # r^0 .. r^14


def exp(x):
    """e^x: x = k ln 2 + r with |r| <= ln 2 / 2 (Cody and Waite), e^r by its Taylor series to
    r^14 (the first omitted term below 2**-60 of the value), times 2^k exactly. Within 2 ulp
    of the C library's; arguments above 709 give inf, below -745 give 0."""
    x = np.asarray(x, float)
    xc = np.clip(x, -745.0, 709.0)
    k = np.floor(xc * _INV_LN2 + 0.5)
    r = (xc - k * _LN2_HI) - k * _LN2_LO
    out = np.ldexp(_horner(_EXP, r), k.astype(np.int64))
    out = np.where(x > 709.0, np.inf, np.where(x < -745.0, 0.0, out))
    return out[()] if out.ndim == 0 else out
