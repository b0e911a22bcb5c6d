"""The adaptive proposal of a risk study: cross-entropy importance sampling on the miss
distances and the relative heading, fitted to the encounters flown so far.

A study with ``--proposal adaptive`` flies its first block (the pilot) from the scenario's own
proposal. Each later block draws the keys of ``ADAPTED_KEYS`` that the scenario samples from a
uniform or piecewise-uniform distribution from a piecewise-uniform on a grid of bins (``grid``:
the scenario's own bins cut at the NMAC and well-clear thresholds, so that the NMAC cylinder is
whole bins; the relative heading in ``HEADING_BINS`` equal bins), whose bin probabilities are
the cross-entropy update from every encounter flown before the block:

- the target is the nominal measure times the score s = |m - R n| of each encounter (m: an NMAC
  on our tracker's flight, n: on the unmitigated one, R their weighted ratio so far, at least
  ``RATIO_FLOOR`` and at most 1 - ``RATIO_FLOOR``): the proposal that minimises the variance of
  the ratio estimate sum(w m) / sum(w n) is proportional to the nominal density times
  |m - R n| (the delta method on the ratio); the bounds keep every NMAC in the target while the
  first blocks are too few to place them (a ratio estimated at 0 would give the prevented ones
  no share, at 1 the ones the mitigation did not change). Without a nominal
  NMAC yet the score is an NMAC on our tracker's flight, without one a loss of well clear
  (|l_m - R_l l_n|, the same way), and without any event the scenario's proposal is kept;
- within the family of independent piecewise-uniform keys the cross-entropy optimum is the
  product of the target's marginals: bin j of key d gets sum(w s [x_d in j]) / sum(w s) over
  the encounters so far, each with its weight w (nominal over the density of the proposal it
  was drawn from, times the relative speed);
- mixed with the scenario's proposal (``DEFENSIVE`` of each key's probability: 0.3 for the miss
  distances, 0.6 for the heading), so that every bin keeps a share and no weight exceeds the
  scenario's own by more than 1 / DEFENSIVE per key (18 times in all).

Each encounter's weight is the nominal density over the density of the proposal its block was
drawn from (the block's own scenario, kept in its arms' ``batch.json``), so the weighted
estimates stay unbiased however the proposal moves; the fit reads only the flown encounters'
outcomes in run order, so it is the same for the same seed on any workers or backend. The
pilot block fits the proposal and is left out of the study's ratios (``risk_study``): drawn
from the scenario's proposal, its encounters weigh several times more than the adapted blocks'
(on the daa-risk analog of ``scripts/risk_proposals.py``, NMAC weights 1.39 against 0.28)
and held 72 % of the estimate's variance after 600 encounters. Each later block's sums are
unbiased given the blocks before it, so the estimate without the pilot is too.
"""

from __future__ import annotations

import copy

import numpy as np

from tracker import daa

ADAPTED_KEYS = ("geometry.hmd_m", "geometry.vmd_m", "geometry.relative_heading_deg")
HEADING_BINS = 8  # the relative heading's bins (45 deg over a full turn)
# The share of each key's probability kept on the scenario's proposal. The heading keeps more:
# its bins are fitted to the NMACs the tracker fails to prevent, but an induced NMAC can come at
# any heading, and there a thin heading bin multiplies its weight
DEFENSIVE = {"geometry.hmd_m": 0.3, "geometry.vmd_m": 0.3, "geometry.relative_heading_deg": 0.6}
RATIO_FLOOR = 0.1  # the score's ratio lies in [RATIO_FLOOR, 1 - RATIO_FLOOR] (see the module)
# The columns of an arm's run facts the fit reads (besides drawn values)
FACT_COLUMNS = ("nmac", "lowc")


def adaptable(scenario):
    """The [sample] entries the adaptive proposal draws anew: {key: (edges, base probabilities
    on the grid, nominal table)} for the keys of ADAPTED_KEYS sampled from a uniform or a
    piecewise-uniform (an entry without a nominal is its own nominal)."""
    out = {}
    for key in ADAPTED_KEYS:
        spec = scenario["sample"].get(key)
        if not isinstance(spec, dict) or spec.get("dist") not in ("uniform",
                                                                   "piecewise-uniform"):
            continue
        if spec["dist"] == "uniform" and not spec["high"] > spec["low"]:
            continue
        edges, base = grid(scenario, key, spec)
        nominal = spec.get("nominal") or {k: v for k, v in spec.items() if k != "nominal"}
        out[key] = (edges, base, nominal)
    return out


def grid(scenario, key, spec):
    """The bins of an adapted key and the scenario's proposal's probability of each: its own
    bins (a uniform: one) cut at +- the NMAC and the scenario's well-clear thresholds (the
    horizontal ones for the horizontal miss, the vertical ones for the vertical), the relative
    heading in HEADING_BINS equal bins."""
    if spec["dist"] == "uniform":
        coarse, p = np.array([spec["low"], spec["high"]], float), np.ones(1)
    else:
        coarse, p = np.asarray(spec["edges"], float), np.asarray(spec["weights"], float)
    p = p / p.sum()
    lo, hi = coarse[0], coarse[-1]
    if key == "geometry.relative_heading_deg":
        cuts = np.linspace(lo, hi, HEADING_BINS + 1)
    else:
        axis = "dthr_m" if key == "geometry.hmd_m" else "zthr_m"
        volumes = (daa.VOLUMES["nmac"], daa.VOLUMES[scenario["daa"]["well_clear"]])
        cuts = [s * getattr(v, axis) for v in volumes for s in (-1.0, 1.0)]
    edges = np.unique(np.concatenate([coarse, [c for c in cuts if lo < c < hi]]))
    # each new bin's share of the coarse bin it lies in
    i = np.clip(np.searchsorted(coarse, edges[:-1], side="right") - 1, 0, len(p) - 1)
    base = p[i] * np.diff(edges) / np.diff(coarse)[i]
    return edges, base / base.sum()


def scores(m, n, lm, ln, w):
    """Each encounter's cross-entropy score (see the module), and which events it reads."""
    m, n, lm, ln = (np.asarray(x, bool).astype(float) for x in (m, n, lm, ln))
    w = np.asarray(w, float)
    if np.sum(w * n) > 0:
        r = np.clip(np.sum(w * m) / np.sum(w * n), RATIO_FLOOR, 1.0 - RATIO_FLOOR)
        return np.abs(m - r * n), "nmac"
    if np.any(m):
        return m, "nmac"
    if np.sum(w * ln) > 0:
        r = np.clip(np.sum(w * lm) / np.sum(w * ln), RATIO_FLOOR, 1.0 - RATIO_FLOOR)
        return np.abs(lm - r * ln), "lowc"
    if np.any(lm):
        return lm, "lowc"
    return np.zeros_like(w), None


def fit(scenario, drawn, m, n, lm, ln, w):
    """The block scenario of the adapted proposal from the encounters flown so far (``drawn``
    {key: values}, their tracker and unmitigated NMACs m, n and losses of well clear lm, ln,
    and weights w); returns (scenario, description). The scenario is ``scenario`` itself when
    there is nothing to adapt or no event to adapt to."""
    keys = adaptable(scenario)
    if not keys:
        return scenario, {"adapted": False, "why": "no sampled key among "
                          + ", ".join(ADAPTED_KEYS) + " with a uniform or piecewise-uniform"}
    s, event = scores(m, n, lm, ln, w)
    target = np.asarray(w, float) * s
    if event is None or not target.sum() > 0:
        return scenario, {"adapted": False, "why": "no NMAC and no loss of well clear yet"}
    out = copy.deepcopy(scenario)
    doc = {"adapted": True, "score": event, "keys": {}}
    for key, (edges, base, nominal) in keys.items():
        x = np.asarray(drawn[key], float)
        j = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(base) - 1)
        mass = np.bincount(j, weights=target, minlength=len(base)) / target.sum()
        p = (1.0 - DEFENSIVE[key]) * mass + DEFENSIVE[key] * base
        spec = {"dist": "piecewise-uniform", "edges": [float(e) for e in edges],
                "weights": [float(v) for v in p], "nominal": copy.deepcopy(nominal)}
        out["sample"][key] = spec
        doc["keys"][key] = {"edges": spec["edges"], "weights": spec["weights"]}
    return out, doc
