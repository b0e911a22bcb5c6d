"""The sampler against the model's own numbers: the initial network's marginals and the chain's
marginals and bin changes computed exactly from the counts, the within-bin resampling against
the resample rates, the values uniform within their bins. Bounds match the sample sizes (the
report and docs/traffic.md give the 10^6-draw figures on the real model)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.traffic import sampler
from cosim.traffic.model import read_model


@pytest.fixture(scope="module")
def model(model_file):
    return read_model(model_file)


@pytest.fixture(scope="module")
def tab(model):
    return sampler.tables(model, 0.0)


def within(emp, p, n, k=5.0):
    """|emp - p| per bin within k binomial sigmas (and a floor of one draw)."""
    return np.abs(emp - p) <= k * np.sqrt(p * (1 - p) / n) + 1.0 / n


@pytest.mark.parametrize("start", [None, {0: 0, 1: 3}], ids=["free", "G=1,A=4"])
def test_initial_marginals_match_the_counts(model, tab, start):
    n = 40_000
    bins = sampler.draw_initial(tab, n, np.random.default_rng(11), start)
    exact = sampler.initial_marginals(model, 0.0, start)
    for i, p in enumerate(exact):
        emp = np.bincount(bins[:, i], minlength=len(p)) / n
        assert within(emp, p, n).all(), (model.initial.labels[i], emp, p)
    if start:
        assert (bins[:, 0] == 0).all() and (bins[:, 1] == 3).all()


def test_the_prior_is_added_to_every_count(model, tab):
    """With a large prior every bin tends to the uniform share: the sampler and the exact
    marginal agree on it, and differ from the prior-free marginal."""
    big = sampler.tables(model, 1e6)
    n = 20_000
    bins = sampler.draw_initial(big, n, np.random.default_rng(3))
    exact = sampler.initial_marginals(model, 1e6)
    plain = sampler.initial_marginals(model, 0.0)
    for i in range(model.initial.n):
        emp = np.bincount(bins[:, i], minlength=len(exact[i])) / n
        assert within(emp, exact[i], n).all()
        assert np.abs(exact[i] - 1 / len(exact[i])).max() < 0.05
    assert np.abs(plain[3] - exact[3]).max() > 0.1


def test_the_chain_matches_the_transition_counts(model, tab):
    """The dynamic bins at 1, 2 and 8 s, and the number of bin changes over 8 s, against the
    chain computed exactly from the counts (a chain that conditioned every second on the
    initial bins, as dbn_sample.m's fast branch does, fails the later seconds)."""
    n, steps = 40_000, 8
    d = sampler.draw(tab, n, steps + 1, np.random.default_rng(5))
    marginals, change = sampler.dynamic_marginals(model, steps)
    for t in (1, 2, steps):
        for j in range(3):
            p = marginals[t][j]
            emp = np.bincount(d.bins[:, t, j], minlength=len(p)) / n
            assert within(emp, p, n).all(), (t, j, emp, p)
    changes = (d.bins[:, 1:] != d.bins[:, :-1]).sum(axis=(0, 1))
    expected = n * np.sum(change, axis=0)
    assert np.all(np.abs(changes - expected) <= 5 * np.sqrt(expected)), (changes, expected)


def test_values_are_held_within_their_bins_and_resampled_at_their_rates(model, tab):
    """Within a bin (not the zero bin), a value changes at the variable's resample rate per
    second: the mean time between changes is 1 / rate (to 4 sigma of the count of changes);
    values are uniform within their bins and exactly 0 in the zero bin."""
    n, T = 4_000, 181
    d = sampler.draw(tab, n, T, np.random.default_rng(9))
    for j, i in enumerate(tab.dyn_t):
        b, v = d.bins[:, :, j], d.values[:, :, j]
        zero = model.zero_bins[i]
        same = (b[:, 1:] == b[:, :-1]) & (b[:, 1:] != zero)
        events = int(np.sum(same & (v[:, 1:] != v[:, :-1])))
        mean_time = same.sum() / events
        rate = model.resample_rates[i]
        assert abs(mean_time * rate - 1) < 4 / np.sqrt(events), (i, mean_time, 1 / rate)
        edges = model.boundaries[i]
        assert np.all(v[b == zero] == 0.0)
        for k in range(len(edges) - 1):
            if k == zero or not np.any(b == k):
                continue
            x = v[(b == k) & d.drawn[:, :, j]]  # each draw once
            lo, hi = edges[k], edges[k + 1]
            assert np.all((x >= lo) & (x <= hi))
            if x.size > 400:
                assert abs(np.mean(x < (lo + hi) / 2) - 0.5) < 4 * 0.5 / np.sqrt(x.size)


def test_a_track_takes_a_fixed_block_of_uniforms(tab):
    """The draws of a track never depend on its outcome: n tracks take n blocks, and the same
    generator state gives the same tracks whether drawn together or one by one."""
    a = sampler.draw(tab, 3, 20, np.random.default_rng(1))
    rng = np.random.default_rng(1)
    ones = [sampler.draw(tab, 1, 20, rng) for _ in range(3)]
    assert np.array_equal(a.bins, np.concatenate([o.bins for o in ones]))
    assert np.array_equal(a.values, np.concatenate([o.values for o in ones]))
    rng, ref = np.random.default_rng(1), np.random.default_rng(1)
    sampler.draw(tab, 2, 20, rng)
    ref.random(2 * sampler.uniforms_per_track(tab, 20))
    assert rng.random() == ref.random()


def test_an_empty_column_gives_the_first_bin_as_select_random_does():
    cum = np.array([0.0, 0.0, 0.0])
    assert sampler._select(cum, 0, 3, 0, 0.5) == (0, True)
    cum = np.array([0.0, 2.0, 2.0, 5.0])  # bin 0 has no weight: never drawn, even at u = 0
    assert sampler._select(cum, 0, 4, 0, 0.0)[0] == 3
    assert sampler._select(cum, 0, 4, 0, 0.999999)[0] == 1
