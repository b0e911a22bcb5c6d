"""tracker.portable: the same bits on every machine, within an ulp or two of the C library."""

import math
from decimal import Decimal, getcontext

import numpy as np
import pytest

from tracker import portable


def _atan(x):
    """atan to 60 digits: halve the argument below 0.05, then its Taylor series."""
    getcontext().prec = 60
    x, doublings = Decimal(x), 0
    while abs(x) > Decimal("0.05"):
        x = x / (1 + (1 + x * x).sqrt())
        doublings += 1
    total, term, n = Decimal(0), x, 1
    while abs(term) > Decimal(10) ** -58:
        total += term / n
        term *= -x * x
        n += 2
    return total * 2 ** doublings


def _split(value):
    hi = float(value)
    return hi, float(value - Decimal(hi))


def test_the_constants_are_pi_and_the_arctangents_to_their_last_bit():
    getcontext().prec = 60
    pio2 = 2 * _atan(1)
    assert (portable._PIO2_HI, portable._PIO2_LO) == _split(pio2)
    assert (portable._PI_HI, portable._PI_LO) == _split(2 * pio2)
    parts = (portable._C1, portable._C2, portable._C3)
    for part in parts:  # 27 significant bits: n * part is exact for |n| < 2**26
        assert (math.frexp(part)[0] * 2 ** 27).is_integer()
    assert portable._C4 == float(pio2 - sum(Decimal(p) for p in parts))
    for j in range(17):
        assert (portable._ATAN_HI[j], portable._ATAN_LO[j]) == _split(_atan(Decimal(j) / 16))


def _ulps(got, ref):
    return np.max(np.abs(got - ref) / np.spacing(np.abs(ref)))


@pytest.mark.parametrize("scale", [1e-6, 1.0, 10.0, 1e4, 1e7])
def test_sin_and_cos_are_within_an_ulp(scale):
    x = np.random.default_rng(1).uniform(-scale, scale, 20000)
    x = np.concatenate([x, [k * math.pi / 2 + d for k in range(-40, 40) for d in (0, 1e-9)]])
    assert _ulps(portable.sin(x), np.array([math.sin(v) for v in x])) <= 1.0
    assert _ulps(portable.cos(x), np.array([math.cos(v) for v in x])) <= 1.0


@pytest.mark.parametrize("scale", [1e-6, 1.0, 30.0, 700.0])
def test_exp_is_within_an_ulp_and_saturates(scale):
    x = np.random.default_rng(3).uniform(-scale, min(scale, 709.0), 20000)
    x = np.concatenate([x, [0.0, math.log(2.0), -math.log(2.0), 0.5 * math.log(2.0)]])
    assert _ulps(portable.exp(x), np.array([math.exp(v) for v in x])) <= 1.0
    assert portable.exp(0.0) == 1.0 and portable.exp(1000.0) == np.inf
    assert portable.exp(-1000.0) == 0.0


@pytest.mark.parametrize("scale", [1e-8, 1.0, 1e6])
def test_arctan2_is_within_two_ulps_and_keeps_numpys_quadrants(scale):
    rng = np.random.default_rng(2)
    y, x = rng.normal(0, scale, 20000), rng.normal(0, scale, 20000)
    assert _ulps(portable.arctan2(y, x), np.array([math.atan2(a, b) for a, b in
                                                    zip(y, x, strict=True)])) <= 2.0
    special = [(0.0, 0.0), (0.0, -0.0), (-0.0, -1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0),
               (1.0, 1.0), (-1.0, -1.0), (1e-300, 1.0), (1.0, 1e-300), (3.0, -4.0)]
    for a, b in special:
        assert portable.arctan2(a, b) == np.arctan2(a, b), (a, b)


def test_what_it_cannot_compute_is_refused_not_guessed():
    for bad in (np.nan, np.inf, 2.0 ** 26):
        with pytest.raises(ValueError, match="finite"):
            portable.sin(np.array([0.0, bad]))
    with pytest.raises(ValueError, match="finite"):
        portable.arctan2(np.array([1.0]), np.array([np.nan]))


def test_scalars_stay_scalars():
    assert isinstance(portable.sin(0.5), float) and isinstance(portable.arctan2(1.0, 2.0), float)
    assert portable.hypot(3.0, 4.0) == 5.0


def test_the_compiled_functions_of_one_float_are_the_same_bits():
    """tracker.portable_compiled (the closed loop's camera) against the numpy versions on a
    million arguments: every bit equal (a fused multiply-add or a reordered sum would move
    about one in a thousand by an ulp)."""
    from tracker import portable_compiled as pc

    rng = np.random.default_rng(3)
    special = [0.0, -0.0, np.pi / 4, -np.pi / 4, np.pi / 2, np.pi, 3 * np.pi / 4, 1e-300, 5e-324]
    x = np.concatenate([rng.uniform(-7, 7, 300_000), rng.uniform(-1e5, 1e5, 100_000),
                        rng.normal(0, 1e-3, 100_000), special])
    s, c = portable.sincos(x)
    got = np.array([pc.sincos(v) for v in x])
    assert np.array_equal(s.view(np.int64), got[:, 0].view(np.int64))
    assert np.array_equal(c.view(np.int64), got[:, 1].view(np.int64))
    y = np.concatenate([rng.normal(0, 1, 200_000), rng.normal(0, 1e4, 100_000),
                        [0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 0.0, 1e-310]])
    xx = np.concatenate([rng.normal(0, 1, 200_000), rng.normal(0, 1e4, 100_000),
                         [0.0, 0.0, -0.0, -0.0, 1.0, -1.0, -1e-310, 0.0]])
    a = portable.arctan2(y, xx)
    assert np.array_equal(a.view(np.int64),
                          np.array([pc.arctan2(u, v) for u, v in zip(y, xx, strict=True)])
                          .view(np.int64))
    e = np.concatenate([rng.uniform(-750, 712, 200_000), rng.normal(0, 1, 100_000),
                        [0.0, -0.0, 709.0, 709.5, -745.0, -745.5, -744.9]])
    with np.errstate(over="ignore"):
        want = portable.exp(e)
    assert np.array_equal(want.view(np.int64), np.array([pc.exp(v) for v in e]).view(np.int64))
