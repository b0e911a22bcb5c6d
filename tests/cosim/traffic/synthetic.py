"""A synthetic encounter model of the uncorrelated models' structure (their variables, graphs,
cardinalities and bin edges) with counts of our own: the test data of cosim/traffic, small and
with its own edge cases (MIT LL's real file, which the package ships, is for the figures).

The counts are drawn from a fixed seed: the initial network's concentrated where the real
model's are (level, unaccelerated flight, 60-165 kt), the transition network's on staying in
the bin (a change every ~100-200 s) with a few configurations never observed (empty columns).
"""

from __future__ import annotations

import numpy as np

from cosim.traffic.model import EncounterModel, Network, write_model, zero_bin

LABELS = ("G", "A", "L", "v", "\\dot v", "\\dot h", "\\dot \\psi")
CARD = np.array([4, 4, 4, 8, 5, 7, 7])
BOUNDARIES = (None, None, np.array([500.0, 1200, 3000, 5000, 12500]),
              np.array([0.0, 30, 60, 90, 120, 140, 165, 250, 300]),
              np.array([-2.0, -1, -0.25, 0.25, 1, 2]),
              np.array([-2000.0, -1250, -750, -250, 250, 750, 1250, 2000]),
              np.array([-8.0, -6, -4.5, -1.5, 1.5, 4.5, 6, 8]))
RATES = np.array([0.0, 0.0, 0.0, 0.01, 0.015, 0.04, 0.08])
# Where each initial variable's counts lean (a bin weight profile), by variable
PROFILE = {0: [20, 1, 2, 1], 1: [1, 1, 3, 30], 2: [3, 6, 3, 2],
           3: [0.2, 1, 6, 12, 6, 4, 2, 0.3], 4: [0.2, 3, 40, 3, 0.1],
           5: [0.2, 0.8, 5, 40, 5, 0.8, 0.2], 6: [0.3, 0.4, 4, 40, 3, 0.3, 0.3]}


def initial_graph():
    g = np.zeros((7, 7), bool)
    for j in range(7):
        g[:j, j] = True
    return g


def transition_graph():
    g = np.zeros((10, 10), bool)
    g[1, 8] = True  # A -> hdot(t+1)
    g[2, 7:10] = True  # L -> all
    g[3, [7, 9]] = True  # v -> vdot(t+1), psidot(t+1)
    g[4, 7:10] = True  # vdot(t) -> all
    g[5, 7:9] = True  # hdot(t) -> vdot(t+1), hdot(t+1)
    g[6, 7:10] = True  # psidot(t) -> all
    return g


def synthetic_model(seed=20250101, empty_share=0.003) -> EncounterModel:
    rng = np.random.default_rng(seed)
    gi = initial_graph()
    counts_i = []
    for i in range(7):
        q = int(np.prod(CARD[gi[:, i]]))
        base = np.asarray(PROFILE[i], float)
        c = rng.gamma(2.0, 1.0, (q, CARD[i])) * base * 50.0
        counts_i.append(np.floor(c).T)
    initial = Network(LABELS, gi, CARD.copy(), tuple(counts_i))
    labels_t = LABELS[:4] + tuple(f"{x}(t)" for x in LABELS[4:]) + \
        tuple(f"{x}(t+1)" for x in LABELS[4:])
    gt = transition_graph()
    card_t = np.concatenate([CARD, CARD[4:]])
    counts_t = [None] * 10
    for b, a in ((7, 4), (8, 5), (9, 6)):
        parents = np.flatnonzero(gt[:, b])
        q = int(np.prod(card_t[parents]))
        r = card_t[b]
        # the parent at t's bin in each column (the first parent varies fastest)
        strides = np.concatenate([[1], np.cumprod(card_t[parents][:-1])])
        pos = list(parents).index(a)
        cur = (np.arange(q) // strides[pos]) % card_t[a]
        c = np.floor(rng.gamma(1.0, 1.0, (r, q)) * 0.8)
        c[cur, np.arange(q)] += np.floor(rng.uniform(300.0, 900.0, q))
        c[:, rng.random(q) < empty_share] = 0.0
        counts_t[b] = c
    transition = Network(labels_t, gt, card_t, tuple(counts_t))
    return EncounterModel(initial, transition, BOUNDARIES, RATES.copy(),
                          ((4, 7), (5, 8), (6, 9)), tuple(zero_bin(x) for x in BOUNDARIES),
                          "synthetic")


def write_synthetic(path, **kw):
    write_model(synthetic_model(**kw), path)
    return path
