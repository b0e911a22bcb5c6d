"""Sampled encounters: scenario keys drawn per run from a distribution.

A scenario's ``[sample]`` table maps a key path to a distribution, e.g.

    [sample]
    "target.maneuvers[0].rate_dps" = {dist = "normal", mean = 10.0, sigma = 5.0}
    "geometry.az0_deg" = {dist = "uniform", low = -30.0, high = 30.0}
    "geometry.hmd_m" = {dist = "piecewise-uniform", edges = [-2000.0, -600.0, 600.0, 2000.0],
                        weights = [0.15, 0.7, 0.15], nominal = {dist = "uniform",
                                                                low = -2000.0, high = 2000.0}}

A piecewise-uniform distribution draws a bin with probability proportional to its weight, then
a value uniformly within it. An entry with a ``nominal`` distribution is importance-sampled:
the draws come from the entry's distribution (the proposal) and each run's weight carries the
ratio of the nominal density to the proposal's at its draw (``likelihood_ratio``), so weighted
averages over the runs are averages under the nominal distribution.

Each run draws its values from its own random stream (so the draws do not depend on the batch's
split), puts them into its copy of the scenario, and validates that copy. A distribution whose
draws can leave the key's range is refused up front (``schema.check_samples``: a uniform's
ends, a normal's mean +- 4 sigma); a draw that breaks a rule between keys (the target below the
ground, say), or a normal's rare draw beyond 4 sigma, fails that run with the reason, and the
batch goes on.
Only keys that describe one encounter can be sampled (geometry, the aircraft's maneuvers and
noise, the field of view, the initial errors); keys that the runs of a batch share (the grid,
the filter) cannot.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from .schema import SCHEMA, check_combinations, check_samples, validate


def _set(node, path, value):
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def draw(scenario, samples, rng):
    """This run's scenario and the values drawn for it (in the table's key order)."""
    if not samples:
        return scenario, {}
    run = copy.deepcopy(scenario)
    drawn = {}
    for key, path, spec in check_samples(scenario, samples):
        if spec["dist"] == "normal":
            value = float(rng.normal(spec["mean"], spec["sigma"]))
        elif spec["dist"] == "piecewise-uniform":
            value = piecewise_uniform(spec["edges"], spec["weights"], rng)
        else:
            value = float(rng.uniform(spec["low"], spec["high"]))
        _set(run, path, value)
        drawn[key] = value
    run = validate(run, SCHEMA)
    check_combinations(run)
    return run, drawn


def piecewise_uniform(edges, weights, rng):
    """One draw: bin i with probability weights[i] / sum(weights), then uniform within it
    (two uniforms from ``rng``, so a draw takes the same stream positions whatever the bins)."""
    edges = np.asarray(edges, float)
    p = np.asarray(weights, float)
    cdf = np.cumsum(p) / p.sum()
    u_bin, u_pos = rng.random(2)
    i = min(int(np.searchsorted(cdf, u_bin, side="right")), len(p) - 1)
    while p[i] == 0:  # a zero-weight bin is never drawn (u_bin at its cdf step)
        i += 1
    return float(edges[i] + u_pos * (edges[i + 1] - edges[i]))


def piecewise_uniform_density(edges, weights, x):
    """The density of ``piecewise_uniform`` at x (0 outside the edges)."""
    edges = np.asarray(edges, float)
    p = np.asarray(weights, float) / np.sum(weights)
    x = np.asarray(x, float)
    i = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(p) - 1)
    inside = (x >= edges[0]) & (x <= edges[-1])
    return np.where(inside, p[i] / np.diff(edges)[i], 0.0)


def density(spec, x):
    """The probability density of a distribution table at x (0 outside its support)."""
    if spec["dist"] == "normal":
        s = spec["sigma"]
        if s == 0:
            return math.inf if x == spec["mean"] else 0.0
        return math.exp(-0.5 * ((x - spec["mean"]) / s) ** 2) / (s * math.sqrt(2 * math.pi))
    if spec["dist"] == "uniform":
        lo, hi = spec["low"], spec["high"]
        return 1.0 / (hi - lo) if lo <= x <= hi and hi > lo else 0.0
    return float(piecewise_uniform_density(spec["edges"], spec["weights"], x))


def likelihood_ratio(scenario, drawn):
    """The product over the [sample] entries with a ``nominal`` of nominal / proposal density
    at this run's draws (1 without any)."""
    ratio = 1.0
    for key, _path, spec in check_samples(scenario, scenario["sample"]):
        if "nominal" in spec:
            ratio *= density(spec["nominal"], drawn[key]) / density(spec, drawn[key])
    return ratio


def weighted(scenario):
    """Whether the scenario's runs carry an importance weight (run_facts.weight): always for
    the encounter model's (``geometry.kind = "uncor"``)."""
    return scenario["weight"]["relative_speed"] or scenario["geometry"]["kind"] == "uncor" or any(
        "nominal" in spec for spec in scenario["sample"].values())
