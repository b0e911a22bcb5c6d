"""The intruder-motion prior of an encounter model (``tracker.prior = "uncor"``): what the
model says of the speeds and climbs of the aircraft it describes, as the bearings-only prior
states them (``tracker.prior.BearingsPrior``: a uniform horizontal speed over [lo, hi], a
vertical speed N(0, sigma^2)).

Both come exactly from the counts of the model's initial network (``sampler.initial_marginals``,
every category of the model, none fixed), each variable's values uniform within its bins as
``dediscretize`` samples them (exactly 0 in the zero bin of the vertical rate):

- the speed interval: the ``SPEED_QUANTILES`` of the airspeed (kt, to m/s) (the model's
  airspeeds are true airspeeds; the climb's share of them is below 1 % at 2000 ft/min and
  100 kt, and the wind's is not the model's to state);
- the climb sigma: the root mean square of the vertical rate (ft/min, to m/s), the Gaussian of
  the model's second moment.

A prior a real system can state: a published model of the traffic, no run's truth. Nothing is
fitted to the tracker's results.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from . import sampler
from .model import read_model

KT = 1852.0 / 3600.0  # m/s per knot
FPM = 0.3048 / 60.0  # m/s per ft/min
SPEED_QUANTILES = (0.005, 0.995)
AIRSPEED, VERTICAL_RATE = "v", "\\dot h"


def _piecewise_uniform_quantile(edges, p, q):
    """The q-quantile of bins with edges (B + 1,) and probabilities p (B,), uniform within each."""
    cdf = np.concatenate([[0.0], np.cumsum(p)])
    j = int(np.clip(np.searchsorted(cdf, q, side="right") - 1, 0, len(p) - 1))
    while p[j] <= 0.0 and j < len(p) - 1:
        j += 1
    frac = (q - cdf[j]) / p[j] if p[j] > 0 else 0.0
    return float(edges[j] + np.clip(frac, 0.0, 1.0) * (edges[j + 1] - edges[j]))


def motion_prior(model, prior=0.0):
    """(speed_lo_mps, speed_hi_mps, climb_sigma_mps) of the model (``EncounterModel``)."""
    marginals = sampler.initial_marginals(model, prior)
    iv, ih = model.index(AIRSPEED), model.index(VERTICAL_RATE)
    v_edges = np.asarray(model.boundaries[iv], float)
    lo, hi = (_piecewise_uniform_quantile(v_edges, marginals[iv], q) * KT
              for q in SPEED_QUANTILES)
    h_edges, ph = np.asarray(model.boundaries[ih], float), marginals[ih]
    a, b = h_edges[:-1], h_edges[1:]
    second = (a * a + a * b + b * b) / 3.0  # E[x^2] of a uniform bin
    if model.zero_bins[ih] is not None:
        second[model.zero_bins[ih]] = 0.0
    return lo, hi, float(np.sqrt(np.sum(ph * second))) * FPM


@functools.lru_cache(maxsize=4)
def _of_file(path, mtime_ns):
    return motion_prior(read_model(path))


def motion_prior_of_file(path):
    """``motion_prior`` of a parameter file (read once per process and file version)."""
    return _of_file(path, os.stat(path).st_mtime_ns)
