"""A track as a Gaussian mixture: a bank of filters, one per component, weighted by their own
bearing likelihoods (Peach's range-parameterised EKF, generalised to any cut of the prior).

Why: at first detection the prior of an intruder is a 10:1 range interval and an unknown
heading (``tracker.prior``); one Gaussian in MSC cannot hold it (a uniform heading puts the
range rate in two separate intervals, approaching and receding). A mixture can: each component
is narrow enough in range and heading for its EKF to stay linear, and the bearings weigh the
components against each other (w_c <- w_c N(y; y_c, S_c), normalised), so the hypotheses the
bearings rule out lose their weight and are pruned.

The bank holds C components per run as rows of one batched inner filter (``MscEkf`` or
``Imm``: a bank of IMMs, each component its own IMM, weighted by the IMM's total predictive
likelihood). Its estimate is the mixture's: the mean and the covariance with its spread of
means (azimuth wrap-aware), which is what NEES, NIS, ``sigma_z*`` and the track rules see;
``components()`` gives the weighted components, which the DAA probabilities and the recording
use. With one component it is its inner filter, bit for bit.

Batch-first and independent of batch-mates: each run's live components sit in the first slots
of its rows in a fixed (stable) order, the bank's width is the most any run needs, and the
mixture moments are sums over components in that order (a dead slot adds exact zeros), a run
of one component reports that component, and a run's weights are normalised only in a step it
took a bearing: neither the bank's width nor what its batch-mates saw changes a run's bits
(docs/design.md, Determinism).
"""

from __future__ import annotations

import numpy as np

from .ekf import symmetrise
from .filters import Imm, MscEkf, StepInput
from .msc import wrap_angle

# A component whose weight falls below this (normalised over its run's mixture) is dropped.
DEFAULT_PRUNE_WEIGHT = 1e-6


class Mixture:
    """A mixture per run: log-weights (n, C), states z (n, C, 6), covariances (n, C, 6, 6)."""

    def __init__(self, logw, z, P):
        self.logw, self.z, self.P = logw, z, P

    @property
    def components(self):
        return self.z.shape[1]


class MixtureBank:
    """A Gaussian mixture of ``inner`` filters (``MscEkf`` or ``Imm``), C slots per run.

    ``initialise(z0, P0, where, logw=...)`` starts runs from single Gaussians (z0 (n, 6)) or
    from mixtures (z0 (n, C, 6), P0 (n, C, 6, 6), logw (n, C)). ``prune_weight``: components
    below it are dropped after each update. ``shared_noise``: every component of a run
    predicts with the same angular process noise, the inner filter's at the mixture's range
    (``predict``); False: each component the inner filter's own."""

    def __init__(self, inner, prune_weight=DEFAULT_PRUNE_WEIGHT, shared_noise=True):
        if not isinstance(inner, (MscEkf, Imm)):
            raise TypeError(f"a mixture bank holds MscEkf or Imm filters, not {type(inner)}")
        self.inner = inner
        self.n_models = inner.n_models
        self.prune_weight = float(prune_weight)
        self.shared_noise = bool(shared_noise)
        self.n = self.width = 0
        self.logw = self.alive = None
        self.z = self.P = None
        self._mu = self._zm = None
        self.range_rule = inner.range_rule

    # ------------------------------------------------------------------ layout

    def _inner_state(self):
        f = self.inner
        if isinstance(f, Imm):
            return [f.zm, f.Pm, f.mu]
        return [f.z, f.P]

    def _set_inner_state(self, arrays):
        f = self.inner
        if isinstance(f, Imm):
            f.zm, f.Pm, f.mu = arrays
            f._combine()
        else:
            f.z, f.P = arrays

    def _relayout(self, width, order=None):
        """Give every run ``width`` slots; ``order`` (n, width) picks each new slot's old slot
        (-1: an empty slot). Default: keep the slots in place, padding or cutting at the end."""
        n, old = self.n, self.width
        if order is None:
            order = np.full((n, width), -1)
            keep = min(old, width)
            order[:, :keep] = np.arange(keep)
        empty = order < 0
        src = np.where(empty, 0, order) + (np.arange(n) * old)[:, None]
        rows = src.reshape(-1)
        arrays = [a[rows] for a in self._inner_state()]
        self._set_inner_state(arrays)
        self.logw = np.where(empty, -np.inf, np.take_along_axis(self.logw, np.where(
            empty, 0, order), axis=1))
        self.alive = ~empty & np.take_along_axis(self.alive, np.where(empty, 0, order), axis=1)
        self.width = width

    def _compact(self):
        """Live components first, in their order; the width shrinks to the most any run has."""
        counts = self.alive.sum(axis=1)
        need = max(int(counts.max()), 1)
        if need == self.width and np.array_equal(
                self.alive, np.arange(self.width)[None, :] < counts[:, None]):
            return
        # A stable sort of slots by "dead": live slots keep their order at the front.
        order = np.argsort(~self.alive, axis=1, kind="stable")[:, :need]
        order = np.where(np.take_along_axis(self.alive, order, axis=1), order, -1)
        self._relayout(need, order)

    # ------------------------------------------------------------------ the filter interface

    def initialise(self, z0, P0, where=None, logw=None):
        z0 = np.asarray(z0, float)
        P0 = np.asarray(P0, float)
        if z0.ndim == 2:  # one Gaussian per run
            z0 = z0[:, None, :]
            P0 = P0[..., None, :, :] if P0.ndim == 3 else P0
        n, c = z0.shape[:2]
        P0 = np.broadcast_to(P0, (n, c, 6, 6))
        lw = np.zeros((n, c)) if logw is None else np.asarray(logw, float)
        if self.logw is None or where is None:
            self.n, self.width = n, c
            self.inner.initialise(z0.reshape(n * c, 6), P0.reshape(n * c, 6, 6))
            self.logw = _normalised(lw)
            self.alive = np.isfinite(self.logw)
            self._moments()
            return
        where = np.asarray(where, bool)
        if c > self.width:
            self._relayout(c)
        w = self.width
        zf = np.zeros((n, w, 6))
        Pf = np.broadcast_to(np.eye(6), (n, w, 6, 6)).copy()
        zf[:, :c], Pf[:, :c] = z0, P0
        lwf = np.full((n, w), -np.inf)
        lwf[:, :c] = _normalised(lw)
        rows = np.repeat(where, w)
        self.inner.initialise(zf.reshape(n * w, 6), Pf.reshape(n * w, 6, 6), where=rows)
        self.logw = np.where(where[:, None], lwf, self.logw)
        self.alive = np.where(where[:, None], np.isfinite(lwf), self.alive)
        self._compact()
        self._moments()

    def predict(self, step: StepInput, active=None):
        w = self.width
        act = (self.alive if active is None else self.alive & active[:, None]).reshape(-1)
        rows = np.flatnonzero(act)
        run_of = rows // w
        scale = None if step.noise_scale is None else step.noise_scale[run_of]
        if self.shared_noise and w > 1:
            # Each component's white acceleration scaled by its range over the mixture's
            # (r_c / r = z1 / z1_c): its effect on the scale-free states (z4..z6, the angles)
            # is then the same for every component, so how smoothly the bearings move says
            # nothing about range. With one fixed acceleration sigma for all, the components
            # at long range predict smoother bearings than those close in, and an aircraft
            # whose true acceleration is not that white noise (coloured gusts, autopilot
            # wander: smoother at 10 Hz, or rougher) is pulled to the wrong range with a
            # collapsing covariance.
            s = self.z[run_of, 0] / self.inner.z[rows, 0]
            scale = s if scale is None else scale * s
        sub = StepInput(step.dt, step.own_velocity[run_of], step.own_displacement[run_of],
                        step.own_velocity_change[run_of], scale)
        # Only the slots that hold a live component are predicted (each row alone: the same
        # numbers as in the whole array).
        state = self._inner_state()
        self._set_inner_state([a[rows] for a in state])
        self.inner.predict(sub)
        for a, b in zip(state, self._inner_state(), strict=True):
            a[rows] = b
        self._set_inner_state(state)
        self._moments()

    def update(self, y, R, mask):
        n, w = self.n, self.width
        mask = np.asarray(mask, bool)
        rows = (mask[:, None] & self.alive).reshape(-1)
        res = self.inner.update(np.repeat(y, w, axis=0), np.repeat(R, w, axis=0), rows)
        if isinstance(self.inner, Imm):
            loglik = self.inner.last_log_likelihood
        else:
            loglik = -0.5 * (res.nis + res.log_det_2pi_S)
        loglik = loglik.reshape(n, w)
        loglik = np.where(np.isfinite(loglik), loglik, -np.inf)  # a broken component dies
        upd = mask[:, None] & self.alive
        lw = np.where(upd, self.logw + np.where(upd, loglik, 0.0), self.logw)
        lw = np.where(mask[:, None], _normalised(lw), self.logw)
        clipped = res.range_clipped
        if clipped.ndim > 1:  # the IMM's, per model
            clipped = clipped.any(axis=-1)
        clipped = clipped.reshape(n, w) & self.alive
        # Pruned: what the bearings have ruled out (weight below the threshold), in the runs
        # updated here only (a run that took no bearing keeps its components as they are).
        keep = self.alive & ~(mask[:, None] & (lw < np.log(self.prune_weight)))
        # A run keeps its heaviest component whatever happens (a track is never empty).
        best = np.argmax(np.where(self.alive, lw, -np.inf), axis=1)
        keep[np.arange(n), best] |= self.alive[np.arange(n), best]
        # Normalised again only in the runs updated here: a run that took no bearing keeps its
        # weights' bits whether or not a batch-mate took one
        lw = np.where(mask[:, None], _normalised(np.where(keep, lw, -np.inf)), self.logw)
        self.logw = np.where(keep, lw, -np.inf)
        self.alive = keep
        self._compact()
        self._moments()
        # The mixture's range rule fired when it fired in every live component.
        clipped_all = np.all(clipped | ~upd, axis=1) & upd.any(axis=1)
        return _BankUpdate(clipped_all)

    def widen(self, where, factor):
        """Multiply the covariances of the runs ``where`` (n,) by ``factor`` (a restart from a
        track's own prediction)."""
        rows = np.repeat(np.asarray(where, bool), self.width)
        f = self.inner
        if isinstance(f, Imm):
            f.Pm = np.where(rows[:, None, None, None], f.Pm * factor, f.Pm)
            f._combine()
        else:
            f.P = np.where(rows[:, None, None], f.P * factor, f.P)
        self._moments()

    # ------------------------------------------------------------------ the mixture's moments

    def _component_moments(self):
        """Each component's state and covariance (n, W, 6) and (n, W, 6, 6)."""
        f = self.inner
        n, w = self.n, self.width
        return f.z.reshape(n, w, 6), f.P.reshape(n, w, 6, 6)

    def _moments(self):
        zc, Pc = self._component_moments()
        n, w = self.n, self.width
        if w == 1:  # one component: the inner filter's own estimate, exactly
            self.z, self.P = zc[:, 0], Pc[:, 0]
            self._mixed_models()
            return
        alive = self.alive
        wt = np.where(alive, np.exp(self.logw), 0.0)
        first = np.argmax(alive, axis=1)
        ref = zc[np.arange(n), first, 1][:, None]
        zu = np.where(alive[..., None], zc, 0.0)
        zu[..., 1] = np.where(alive, ref + wrap_angle(zu[..., 1] - ref), 0.0)
        z = _sum_slots(wt[..., None] * zu)
        d = np.where(alive[..., None], zu - z[:, None, :], 0.0)
        Pcc = np.where(alive[..., None, None], Pc, 0.0)
        P = _sum_slots(wt[..., None, None] * (Pcc + d[..., :, None] * d[..., None, :]))
        z[:, 1] = wrap_angle(z[:, 1])
        P = symmetrise(P)
        # A run down to one component has that component's own estimate, as in a bank one
        # slot wide: how wide its batch-mates keep the bank does not touch its bits
        one = alive.sum(axis=1) == 1
        if one.any():
            z[one], P[one] = zc[one, first[one]], Pc[one, first[one]]
        self.z, self.P = z, P
        self._mixed_models()

    def _mixed_models(self):
        """The IMM's mode probabilities and per-model states over the mixture (weighted)."""
        f = self.inner
        n, w, m = self.n, self.width, self.n_models
        if not isinstance(f, Imm):
            self._mu, self._zm = np.ones((n, 1)), self.z[:, None, :]
            return
        mu = f.mu.reshape(n, w, m)
        zm = f.zm.reshape(n, w, m, 6)
        if w == 1:
            self._mu, self._zm = mu[:, 0], zm[:, 0]
            return
        alive = self.alive
        wt = np.where(alive, np.exp(self.logw), 0.0)
        self._mu = _sum_slots(wt[..., None] * np.where(alive[..., None], mu, 0.0))
        self._zm = _sum_slots(wt[..., None, None] * np.where(alive[..., None, None], zm, 0.0))

    @property
    def model_probabilities(self):
        return self._mu

    @property
    def model_states(self):
        return self._zm

    def components(self):
        """The mixture of every run: ``Mixture`` with log-weights -inf at dead slots."""
        zc, Pc = self._component_moments()
        return Mixture(np.where(self.alive, self.logw, -np.inf), zc, Pc)

    @property
    def live_components(self):
        """(n,) how many components each run holds."""
        return self.alive.sum(axis=1)


class _BankUpdate:
    def __init__(self, range_clipped):
        self.range_clipped = range_clipped


def _sum_slots(a):
    """The sum over the slot axis (axis 1) of a (n, W, ...), in slot order: 0 + a_0 + a_1 + ...
    (a dead slot adds exact zeros, so the sum does not depend on how wide the bank is)."""
    acc = np.zeros(a.shape[:1] + a.shape[2:])
    for c in range(a.shape[1]):
        acc = acc + a[:, c]
    return acc


def _normalised(logw):
    """Log-weights normalised over the last axis (a run of all -inf stays so)."""
    m = np.max(logw, axis=-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    s = np.zeros(logw.shape[:-1] + (1,))
    for c in range(logw.shape[-1]):  # in slot order, independent of the width's tail
        s = s + np.exp(logw[..., c:c + 1] - m)
    with np.errstate(divide="ignore"):
        return logw - m - np.log(s)
