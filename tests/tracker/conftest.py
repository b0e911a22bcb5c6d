import numpy as np
import pytest


def random_cartesian(rng, n):
    """Relative states spanning every azimuth, |el| < 80 deg, ranges 50 m .. 8 km."""
    r = rng.uniform(50.0, 8000.0, n)
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(-1.4, 1.4, n)
    p = r[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], 1)
    v = rng.normal(0.0, 120.0, (n, 3))
    return np.concatenate([p, v], axis=1)


def finite_difference(f, a, steps):
    """Central-difference Jacobian of f: (..., 6) -> (..., 6) at a, per-coordinate steps."""
    cols = []
    for i in range(a.shape[-1]):
        d = np.zeros_like(a)
        d[..., i] = steps[..., i]
        cols.append((f(a + d) - f(a - d)) / (2.0 * steps[..., i : i + 1]))
    return np.stack(cols, axis=-1)


@pytest.fixture
def rng():
    return np.random.default_rng(20070101)
