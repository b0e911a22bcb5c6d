import numpy as np

from tests.tracker.conftest import finite_difference, random_cartesian
from tracker.msc import (
    bearing_of,
    cartesian_to_msc,
    jacobian_cartesian_to_msc,
    jacobian_msc_to_cartesian,
    los_basis,
    msc_to_cartesian,
    wrap_angle,
)


def test_round_trip_both_ways(rng):
    x = random_cartesian(rng, 500)
    z = cartesian_to_msc(x)
    np.testing.assert_allclose(msc_to_cartesian(z), x, rtol=0, atol=1e-9 * np.abs(x).max())
    z_back = cartesian_to_msc(msc_to_cartesian(z))
    np.testing.assert_allclose(z_back, z, rtol=1e-11, atol=1e-15)


def test_conventions_match_design():
    # 1 km ahead (north), 10 m/s closing: az 0, el 0, z4 = rdot/r = -0.01.
    z = cartesian_to_msc(np.array([1000.0, 0, 0, -10.0, 0, 0]))
    np.testing.assert_allclose(z, [1e-3, 0, 0, -0.01, 0, 0], atol=1e-15)
    # Right of the nose is positive azimuth; above the horizon (NED z negative) positive elevation.
    az, el = bearing_of(np.array([[0.0, 5.0, 0.0], [5.0, 0.0, -5.0]]))
    np.testing.assert_allclose(az, [np.pi / 2, 0.0])
    np.testing.assert_allclose(el, [0.0, np.pi / 4])
    # Target moving right across the line of sight: positive az rate; moving up: positive el rate.
    z = cartesian_to_msc(np.array([1000.0, 0, 0, 0, 10.0, -20.0]))
    np.testing.assert_allclose(z[4:], [0.01, 0.02])


def test_basis_is_orthonormal(rng):
    az, el = rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.5, 1.5, 50)
    B = np.stack(los_basis(az, el), axis=-2)
    np.testing.assert_allclose(B @ np.swapaxes(B, -1, -2), np.broadcast_to(np.eye(3), B.shape),
                               atol=1e-15)


def test_jacobian_msc_to_cartesian_against_finite_differences(rng):
    z = cartesian_to_msc(random_cartesian(rng, 300))
    steps = np.maximum(np.abs(z), 1e-3) * 1e-6
    num = finite_difference(msc_to_cartesian, z, steps)
    ana = jacobian_msc_to_cartesian(z)
    scale = np.abs(ana).max(axis=(1, 2), keepdims=True)
    assert np.abs(num - ana).max() / 1.0 < 1e-6 * scale.max()
    np.testing.assert_allclose(num / scale, ana / scale, atol=1e-6)


def test_jacobian_cartesian_to_msc_against_finite_differences(rng):
    x = random_cartesian(rng, 300)
    steps = np.maximum(np.abs(x), 1.0) * 1e-6
    num = finite_difference(cartesian_to_msc, x, steps)
    ana = jacobian_cartesian_to_msc(x)
    scale = np.abs(ana).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(num / scale, ana / scale, atol=1e-6)


def test_jacobians_are_inverse(rng):
    x = random_cartesian(rng, 300)
    z = cartesian_to_msc(x)
    eye = np.broadcast_to(np.eye(6), (300, 6, 6))
    np.testing.assert_allclose(jacobian_msc_to_cartesian(z) @ jacobian_cartesian_to_msc(x), eye,
                               atol=1e-9)
    np.testing.assert_allclose(jacobian_cartesian_to_msc(x) @ jacobian_msc_to_cartesian(z), eye,
                               atol=1e-9)


def test_vectorised_over_leading_axes(rng):
    x = random_cartesian(rng, 12).reshape(3, 4, 6)
    z = cartesian_to_msc(x)
    assert z.shape == (3, 4, 6)
    assert jacobian_msc_to_cartesian(z).shape == (3, 4, 6, 6)
    np.testing.assert_allclose(jacobian_cartesian_to_msc(x)[1, 2],
                               jacobian_cartesian_to_msc(x[1, 2]))


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle([np.pi + 0.1, -np.pi - 0.1, 0.3, 7.0]),
                               [-np.pi + 0.1, np.pi - 0.1, 0.3, 7.0 - 2 * np.pi])
