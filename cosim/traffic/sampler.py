"""Sampling an encounter model as its authors define it (em-model-manned-bayes ``bn_sample.m``,
``dbn_sample.m``, ``resample_events.m``, ``dediscretize.m``).

- **The initial network**, by ancestral sampling: each variable in topological order, its bin
  drawn with probability proportional to its counts plus the prior (a constant added to every
  count; the tools add 0) in the column of its parents' bins. A column without counts gives
  the first bin, as ``select_random`` does. Variables may be fixed (``start``).
- **The dynamic network**, at 1 s steps: at every second after the first, each dynamic
  variable's bin at t+1 is drawn from the transition counts given its parents' bins at t (the
  initial variables and the dynamic ones at t), then becomes the bin at t. This is the chain
  as the model defines it (``dbn_sample.m``'s loop for networks with dependent dynamic
  variables, and its earlier releases; its fast branch since release 1.4.0 conditions every
  second on the initial bins instead, see docs/traffic.md).
- **Within a bin**: a value is drawn uniformly within the bin's edges when the bin is entered
  (and at the start), and drawn anew within the same bin at each later second with the
  variable's resample probability; otherwise it is held. A bin that straddles 0 gives exactly
  0. Categories (edges ``*``) stay bins.

Randomness: one ``numpy.random.Generator``; each candidate track takes a fixed block of
uniforms (``uniforms_per_track``), so the draws of a track never depend on its outcome. The
discrete chain runs in a compiled kernel (numba) on those uniforms; the values are numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .model import EncounterModel, Network


def _flat_tables(net: Network, variables, prior):
    """Per variable (in ``variables``' order): parents, strides, cardinality and the cumulative
    counts plus prior (r, q) flattened column by column, with offsets."""
    m = len(variables)
    maxp = max([len(net.parents(i)) for i in variables] + [1])
    parents = -np.ones((m, maxp), np.int64)
    strides = np.zeros((m, maxp), np.int64)
    card = np.zeros(m, np.int64)
    offsets = np.zeros(m + 1, np.int64)
    blocks = []
    for k, i in enumerate(variables):
        p = net.parents(i)
        parents[k, :len(p)] = p
        strides[k, :len(p)] = net.strides(i)
        card[k] = net.cardinality[i]
        cum = np.cumsum(net.counts[i] + prior, axis=0)  # (r, q)
        blocks.append(cum.T.ravel())  # column j at [j * r, (j + 1) * r)
        offsets[k + 1] = offsets[k] + cum.size
    return parents, strides, card, np.concatenate(blocks).astype(np.float64), offsets


@dataclass(frozen=True)
class Tables:
    """A model prepared for sampling with a prior (``tables(model, prior)``)."""

    model: EncounterModel
    prior: float
    init_order: np.ndarray
    init: tuple
    dyn_order: np.ndarray  # transition indices of the variables at t+1, topological order
    dyn: tuple
    dyn_t: np.ndarray  # per dynamic variable (temporal map order): its index at t
    dyn_next: np.ndarray  # and at t+1
    dyn_slot: np.ndarray  # per variable of dyn_order: its temporal-map slot


def tables(model: EncounterModel, prior=0.0) -> Tables:
    order = np.array(model.initial.order(), np.int64)
    init = _flat_tables(model.initial, list(order), prior)
    dyn_t = np.array([a for a, _ in model.temporal_map], np.int64)
    dyn_next = np.array([b for _, b in model.temporal_map], np.int64)
    dyn_order = np.array([i for i in model.transition.order() if i in set(dyn_next.tolist())],
                         np.int64)
    dyn = _flat_tables(model.transition, list(dyn_order), prior)
    slot = np.array([int(np.flatnonzero(dyn_next == i)[0]) for i in dyn_order], np.int64)
    return Tables(model, float(prior), order, init, dyn_order, dyn, dyn_t, dyn_next, slot)


@numba.njit(cache=True, nogil=True)
def _select(cum, offset, r, col, u):
    """The bin of ``select_random``: the first whose cumulative weight reaches total * (1 - u)
    (u in [0, 1), so the threshold is positive and a bin without weight is never chosen); the
    first bin where the column has no weight at all. Returns (bin, empty column)."""
    base = offset + col * r
    total = cum[base + r - 1]
    if total <= 0.0:
        return 0, True
    thr = total * (1.0 - u)
    lo, hi = 0, r - 1
    while lo < hi:  # the first k with cum[k] >= thr
        mid = (lo + hi) // 2
        if cum[base + mid] >= thr:
            hi = mid
        else:
            lo = mid + 1
    return lo, False


@numba.njit(cache=True, nogil=True)
def _column(x, parents, strides, k):
    col = 0
    for p in range(parents.shape[1]):
        if parents[k, p] < 0:
            break
        col += x[parents[k, p]] * strides[k, p]
    return col


@numba.njit(cache=True, nogil=True)
def _chain(init_order, ip, is_, ic, icum, ioff, start, u_init,
           dyn_order, dp, ds, dc, dcum, doff, dyn_t, dyn_next, dyn_slot, n_trans, u_dyn):
    """Bins of n tracks: initial (n, n_initial) and the dynamic variables per second
    (n, T, m: temporal-map order); counts of empty columns met (n,)."""
    n, n_init = u_init.shape
    T, m = u_dyn.shape[1], u_dyn.shape[2]
    init_bins = np.zeros((n, n_init), np.int64)
    dyn_bins = np.zeros((n, T, m), np.int64)
    empty = np.zeros(n, np.int64)
    x = np.zeros(n_trans, np.int64)
    for s in range(n):
        x[:] = 0
        for k in range(init_order.shape[0]):
            i = init_order[k]
            if start[i] >= 0:
                x[i] = start[i]
                continue
            b, e = _select(icum, ioff[k], ic[k], _column(x, ip, is_, k), u_init[s, i])
            x[i] = b
            empty[s] += e
        for i in range(n_init):
            init_bins[s, i] = x[i]
        for j in range(m):
            dyn_bins[s, 0, j] = x[dyn_t[j]]
        for t in range(1, T):
            for k in range(dyn_order.shape[0]):
                b, e = _select(dcum, doff[k], dc[k], _column(x, dp, ds, k),
                               u_dyn[s, t, dyn_slot[k]])
                x[dyn_order[k]] = b
                empty[s] += e
            for j in range(m):
                x[dyn_t[j]] = x[dyn_next[j]]
                dyn_bins[s, t, j] = x[dyn_t[j]]
    return init_bins, dyn_bins, empty


def uniforms_per_track(tab: Tables, seconds):
    """The uniforms one candidate track takes: the initial bins and values (2 per initial
    variable), one for its altitude within the layer, and per second and dynamic variable one
    for its bin, one for the resample check and one for its value."""
    return 2 * tab.model.initial.n + 1 + 3 * seconds * len(tab.dyn_t)


@dataclass
class Draws:
    """Candidate tracks in the model's bins and units (n tracks, T seconds).

    ``initial_bins`` (n, n_initial); ``initial_values`` (n, n_initial): dediscretized (a
    category's value is its bin number, from 1 as in the model's files); ``altitude_u`` (n,):
    the uniform that places the altitude within its layer; ``bins`` and ``values`` (n, T, m):
    each dynamic variable (temporal-map order) per second, held over [t, t + 1);
    ``drawn`` (n, T, m): its value was drawn at that second (the start, a new bin, or a
    within-bin resample); ``resampled``: drawn anew within the same bin; ``empty_columns`` (n,):
    draws from a column without counts (the first bin taken)."""

    initial_bins: np.ndarray
    initial_values: np.ndarray
    altitude_u: np.ndarray
    bins: np.ndarray
    values: np.ndarray
    drawn: np.ndarray
    resampled: np.ndarray
    empty_columns: np.ndarray


def _dediscretize(edges, zero, bins, u):
    """``dediscretize.m``: uniform within the bin's edges; 0 in the zero bin; a category
    (no edges) keeps its bin number (from 1)."""
    if edges is None:
        return bins.astype(float) + 1.0
    lo, width = edges[:-1][bins], np.diff(edges)[bins]
    out = lo + width * u
    if zero is not None:
        out = np.where(bins == zero, 0.0, out)
    return out


def draw(tab: Tables, n, seconds, rng, start=None) -> Draws:
    """n candidate tracks of ``seconds`` seconds from ``rng`` (a numpy Generator).
    ``start``: {initial index: bin (0-based)} fixed, as bn_sample's start."""
    model = tab.model
    n_init, m = model.initial.n, len(tab.dyn_t)
    u = rng.random((n, uniforms_per_track(tab, seconds)))
    u_bins, u_vals = u[:, :n_init], u[:, n_init:2 * n_init]
    alt_u = u[:, 2 * n_init]
    rest = u[:, 2 * n_init + 1:].reshape(n, seconds, 3, m)
    u_dyn, u_res, u_val = rest[:, :, 0], rest[:, :, 1], rest[:, :, 2]
    fixed = -np.ones(n_init, np.int64)
    for i, b in (start or {}).items():
        fixed[i] = b
    ip, is_, ic, icum, ioff = tab.init
    dp, ds, dc, dcum, doff = tab.dyn
    init_bins, bins, empty = _chain(
        tab.init_order, ip, is_, ic, icum, ioff, fixed, np.ascontiguousarray(u_bins),
        tab.dyn_order, dp, ds, dc, dcum, doff, tab.dyn_t, tab.dyn_next, tab.dyn_slot,
        model.transition.n, np.ascontiguousarray(u_dyn))
    init_vals = np.column_stack([
        _dediscretize(model.boundaries[i], model.zero_bins[i], init_bins[:, i], u_vals[:, i])
        for i in range(n_init)])
    values = np.empty((n, seconds, m))
    drawn = np.empty((n, seconds, m), bool)
    resampled = np.zeros((n, seconds, m), bool)
    t = np.arange(seconds)
    for j, i in enumerate(tab.dyn_t):
        b = bins[:, :, j]
        changed = np.zeros_like(b, bool)
        changed[:, 0] = True
        changed[:, 1:] = b[:, 1:] != b[:, :-1]
        again = np.zeros_like(changed)
        again[:, 1:] = (u_res[:, 1:, j] < model.resample_rates[i]) & ~changed[:, 1:]
        new = changed | again
        last = np.maximum.accumulate(np.where(new, t, 0), axis=1)  # the second it was drawn
        uj = u_val[:, :, j].copy()
        uj[:, 0] = u_vals[:, i]  # at the start: the initial network's own value
        uv = np.take_along_axis(uj, last, axis=1)
        values[:, :, j] = _dediscretize(model.boundaries[i], model.zero_bins[i], b, uv)
        drawn[:, :, j], resampled[:, :, j] = new, again
    return Draws(init_bins, init_vals, alt_u, bins, values, drawn, resampled, empty)


def draw_initial(tab: Tables, n, rng, start=None):
    """n samples of the initial network alone: bins (n, n_initial)."""
    return draw(tab, n, 1, rng, start).initial_bins


# -------------------------------------------------------------------- the model's own numbers

def _probabilities(counts, prior):
    """(r, q) bin probabilities per column, as sampled: counts plus prior over their sum; a
    column without weight gives the first bin."""
    w = counts + prior
    total = w.sum(axis=0)
    out = np.zeros_like(w, float)
    ok = total > 0
    out[:, ok] = w[:, ok] / total[ok]
    out[0, ~ok] = 1.0
    return out


def initial_joint(model: EncounterModel, prior=0.0, start=None):
    """The initial network's joint distribution, exactly from the counts: an array with one
    axis per variable (bins), given the fixed variables of ``start`` (as ``draw`` samples)."""
    net = model.initial
    shape = tuple(int(r) for r in net.cardinality)
    grid = np.indices(shape).reshape(net.n, -1)
    p = np.ones(grid.shape[1])
    start = start or {}
    for i in range(net.n):
        if i in start:
            p *= grid[i] == start[i]
            continue
        col = np.zeros(grid.shape[1], np.int64)
        for parent, stride in zip(net.parents(i), net.strides(i), strict=True):
            col += grid[parent] * stride
        p *= _probabilities(net.counts[i], prior)[grid[i], col]
    return p.reshape(shape)


def initial_marginals(model: EncounterModel, prior=0.0, start=None):
    """Per initial variable, its marginal bin probabilities computed exactly from the counts."""
    joint = initial_joint(model, prior, start)
    return [joint.sum(axis=tuple(a for a in range(joint.ndim) if a != i))
            for i in range(joint.ndim)]


def transition_probabilities(model: EncounterModel, prior=0.0):
    """Per dynamic variable (temporal-map order): (r, q) probabilities of its next bin given its
    parents' column in the transition network."""
    return [_probabilities(model.transition.counts[b], prior) for _, b in model.temporal_map]


def first_step_marginals(model: EncounterModel, prior=0.0, start=None):
    """Per dynamic variable, the exact marginal of its bin one second after the start: the
    initial joint times the transition probabilities, summed (for networks whose variables at
    t+1 have no parents at t+1, as the uncorrelated models)."""
    net, tr = model.initial, model.transition
    joint = initial_joint(model, prior, start)
    grid = np.indices(joint.shape).reshape(net.n, -1)
    p = joint.ravel()
    out = []
    for probs, (_, b) in zip(transition_probabilities(model, prior), model.temporal_map,
                             strict=True):
        parents = tr.parents(b)
        if np.any(parents >= net.n):
            raise ValueError("first_step_marginals: a variable at t+1 has a parent at t+1")
        col = np.zeros(grid.shape[1], np.int64)
        for parent, stride in zip(parents, tr.strides(b), strict=True):
            col += grid[parent] * stride
        out.append(probs[:, col] @ p)
    return out


def dynamic_marginals(model: EncounterModel, steps, prior=0.0, start=None):
    """The chain's own numbers, exactly from the counts, for networks whose variables at t+1
    have parents at t only (the uncorrelated models): per second t = 0..steps, per dynamic
    variable, its bin marginal, and the probability that its bin changes from t to t + 1.
    Returns (marginals [t][j] (r_j,), change [t][j]) (change at t = steps not computed)."""
    net, tr = model.initial, model.transition
    dyn = [a for a, _ in model.temporal_map]
    static = [i for i in range(net.n) if i not in dyn]
    joint = initial_joint(model, prior, start)
    order = static + dyn
    P = np.transpose(joint, order)
    s_shape, d_shape = P.shape[:len(static)], P.shape[len(static):]
    S, D = int(np.prod(s_shape)), int(np.prod(d_shape))
    P = P.reshape(S, D)
    grid = np.indices(s_shape + d_shape).reshape(net.n, S, D)  # in ``order``'s axes
    axis_of = {v: a for a, v in enumerate(order)}
    conds, stay = [], []
    for j, (probs, (a, b)) in enumerate(zip(transition_probabilities(model, prior),
                                            model.temporal_map, strict=True)):
        parents = tr.parents(b)
        if np.any(parents >= net.n):
            raise ValueError("dynamic_marginals: a variable at t+1 has a parent at t+1")
        col = np.zeros((S, D), np.int64)
        for parent, stride in zip(parents, tr.strides(b), strict=True):
            col += grid[axis_of[parent]] * stride
        c = probs[:, col]  # (r_j, S, D)
        conds.append(c)
        cur = grid[axis_of[a]]
        stay.append(np.take_along_axis(c, cur[None], axis=0)[0])  # P(same bin next)
        del j
    letters = "abcdefgh"[:len(dyn)]
    spec = "sd," + ",".join(f"{x}sd" for x in letters) + "->s" + letters
    marginals, change = [], []
    for t in range(steps + 1):
        full = P.reshape(S, *d_shape)
        marginals.append([full.sum(axis=tuple(a for a in range(full.ndim) if a != 1 + j))
                          for j in range(len(dyn))])
        if t == steps:
            break
        change.append([float(np.sum(P * (1.0 - st))) for st in stay])
        P = np.einsum(spec, P, *conds, optimize=True).reshape(S, D)
    return marginals, change
