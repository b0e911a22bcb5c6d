"""The bearings-only prior: its sampler, its moments and its Gaussian mixture agree."""

import numpy as np
import pytest

from tracker.msc import cartesian_to_msc
from tracker.prior import BearingsPrior, MixtureCells

Y = np.array([0.3, 0.05])
R = np.diag([1e-6, 4e-6])
V_OWN = np.array([50.0, 5.0, -1.0])


@pytest.fixture(scope="module")
def samples():
    return BearingsPrior().sample(np.random.default_rng(1), 1_000_000, Y, R, V_OWN)


def test_samples_have_the_stated_distribution(samples):
    p = BearingsPrior()
    r = np.linalg.norm(samples[:, :3], axis=1)
    v_t = samples[:, 3:] + V_OWN
    s = np.hypot(v_t[:, 0], v_t[:, 1])
    lo, hi = p.range_m
    assert (lo, hi) == (50.0, 5000.0)  # every range a first bearing can come at
    assert r.min() >= lo * (1 - 1e-6) and r.max() <= hi * (1 + 1e-6)
    assert s.min() >= 20 and s.max() <= 90
    # uniform range and speed: quartiles where a uniform has them
    assert np.allclose(np.quantile(r, [0.25, 0.5, 0.75]), lo + (hi - lo) * np.array(
        [0.25, 0.5, 0.75]), rtol=0.01)
    assert np.allclose(np.quantile(s, [0.25, 0.5, 0.75]), [37.5, 55, 72.5], rtol=0.01)
    heading = np.arctan2(v_t[:, 1], v_t[:, 0])
    counts = np.histogram(heading, bins=12, range=(-np.pi, np.pi))[0]
    assert counts.min() > 0.98 * counts.mean() and counts.max() < 1.02 * counts.mean()
    assert np.std(-v_t[:, 2]) == pytest.approx(p.climb_sigma_mps, rel=0.01)


def test_moments_match_sampling(samples):
    mean, P = BearingsPrior().moments(Y, R, V_OWN)
    assert np.allclose(samples.mean(axis=0), mean, atol=0.02 * np.sqrt(np.diag(P)))
    sd = np.sqrt(np.diag(P))
    assert np.allclose(samples.std(axis=0), sd, rtol=0.01)
    corr_s = np.corrcoef(samples.T)
    assert np.abs(corr_s - P / np.outer(sd, sd)).max() < 0.01


@pytest.mark.parametrize("cells", [MixtureCells(8, 8, 1), MixtureCells(5, 12, 2),
                                   MixtureCells(1, 1, 1)])
def test_mixture_moments_are_the_priors_in_msc(samples, cells):
    """The mixture's mean and covariance (with its spread of means) are the prior's in MSC:
    each cell carries its own exact moments, so any cut gives the same totals."""
    zs = cartesian_to_msc(samples)
    logw, z, P = BearingsPrior().mixture(Y[None], R[None], V_OWN[None], cells)
    assert z.shape == (1, cells.components, 6)
    w = np.exp(logw[0])
    w /= w.sum()
    zm = w @ z[0]
    d = z[0] - zm
    Pm = np.einsum("c,cij->ij", w, P[0]) + np.einsum("c,ci,cj->ij", w, d, d)
    sd_s = zs.std(axis=0)
    assert np.allclose(zm, zs.mean(axis=0), atol=0.01 * sd_s)
    assert np.allclose(np.sqrt(np.diag(Pm)), sd_s, rtol=0.01)
    corr_m = Pm / np.outer(np.sqrt(np.diag(Pm)), np.sqrt(np.diag(Pm)))
    assert np.abs(corr_m - np.corrcoef(zs.T)).max() < 0.01


def test_mixture_components_are_positive_definite():
    _, _, P = BearingsPrior().mixture(Y[None], R[None], V_OWN[None], MixtureCells(8, 8, 2))
    assert np.linalg.eigvalsh(P).min() > 0


def test_a_guess_narrows_the_prior_to_its_range():
    """A range guess of 1200 +- 100 m: the mixture's mass moves to the cells near 1200 m,
    against importance weights of the exact prior's samples."""
    prior = BearingsPrior().narrowed(range_m=1200.0, range_sigma_m=100.0)
    logw, z, P = prior.mixture(Y[None], R[None], V_OWN[None], MixtureCells(16, 4, 1))
    w = np.exp(logw[0])
    w /= w.sum()
    r_mix = w @ (1.0 / z[0, :, 0])
    x = BearingsPrior().sample(np.random.default_rng(2), 400_000, Y, R, V_OWN)
    r = np.linalg.norm(x[:, :3], axis=1)
    lw = np.exp(-0.5 * ((1.0 / r - 1 / 1200.0) / (100.0 / 1200.0**2)) ** 2)
    r_is = np.sum(lw * r) / lw.sum()
    assert r_mix == pytest.approx(r_is, rel=0.02)
    assert r_mix == pytest.approx(1200.0, rel=0.05)


@pytest.mark.parametrize("bad", [dict(range_m=(0, 10)), dict(range_m=(5, 4)),
                                 dict(speed_mps=(50, 40)), dict(climb_sigma_mps=0.0)])
def test_bad_priors_are_refused(bad):
    with pytest.raises(ValueError):
        BearingsPrior(**bad)


def test_the_auto_range_covers_every_range_a_first_bearing_can_come_at():
    """From the nearest first detection to the detection model's largest range (a camera whose
    detection fades calls it with the farthest range it declares at)."""
    from tracker.prior import NEAREST_FIRST_DETECTION_M, detection_range_prior

    assert detection_range_prior(4630.0) == (NEAREST_FIRST_DETECTION_M, 4630.0) == (50.0, 4630.0)
    assert detection_range_prior() == detection_range_prior(0.0) == (50.0, 5000.0)
    with pytest.raises(ValueError, match="exceed 50 m"):
        detection_range_prior(40.0)


@pytest.mark.parametrize("range_m, cells, why", [
    ((10.0, 1e6), 16, "leaves"), ((10.0, 5e4), 16, "at least 22 range cells"),
    ((50.0, 5000.0), 11, "at least 12 range cells")])
def test_a_prior_range_the_mixture_cannot_hold_is_refused(range_m, cells, why):
    """Cells wider than 1.5 (hi / lo), or a range outside the range rule's [1 m, 100 km]: the
    config and the scenario refuse it, saying what would hold it; 16 cells over 50 m - 2.5 NM
    (1.33 each) and [10, 5e4] over 22 cells are held."""
    from cosim.scenario import ScenarioError, resolve
    from tracker.prior import check_range_cells
    from tracker.track import TrackerConfig

    assert why in check_range_cells(range_m, cells)
    with pytest.raises(ValueError, match="prior_range_m"):
        TrackerConfig(prior_range_m=range_m, mixture_ranges=cells)
    with pytest.raises(ScenarioError, match=why):
        resolve("thesis-A", [f"tracker.prior_range_m=[{range_m[0]!r}, {range_m[1]!r}]",
                             f"tracker.mixture_ranges={cells}"])
    assert check_range_cells((50.0, 4630.0), 16) is None
    assert check_range_cells((10.0, 5e4), 22) is None
