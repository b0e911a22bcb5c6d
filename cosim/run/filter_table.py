"""The filter table: every start the tracker can make, the particle reference and the bound, on
the same runs.

One scenario's runs are simulated once, chunk by chunk as a batch plans them
(``chunks.chunk_plan``, each run from ``SeedSequence(seed, spawn_key=(run,))``), and each
chunk's runs are then tracked by every row's tracker set-up (``ROWS``: the scenario's
``tracker.*`` keys changed, nothing else), given to the particle reference (``tracker.particle``
from the same bearings-only prior, the same records, the run's own reference stream as
``cosim.run.particle`` seeds it) and to the posterior Cramér-Rao bound with that prior
(``tracker.crlb.pcrlb_with_prior`` at the prior's moments, along the run's true trajectory).
So every row sees the same runs (common random numbers), and the scenario's own row is what
``cosim batch`` gives on them. In a scenario whose UAV avoids (``daa.avoid``), the runs fly the
closed loop on the scenario's own tracker, as a batch flies them, and every row is given the
records flown. Truth only scores: ``z_true`` for the errors, the true
trajectory for the bound's Jacobians; the "oracle: truth start" row is an oracle study and its
label says so.

Per row: the relative range error's RMSE at the report times (over the live tracks; the
bound's as the RMSE of its per-run sigma), its ratio to the reference's, the time-mean ANEES
(the mean over the steps with live tracks of the per-step ANEES, as ``metrics.json``'s
``anees_verdict``) and the diverged tracks (the track rules; the reference and the bound have
none).
"""

from __future__ import annotations

import time

import numpy as np

from tracker import metrics
from tracker.crlb import pcrlb_with_prior, relative_range_sigma
from tracker.msc import msc_to_cartesian
from tracker.particle import particle_reference

from ..scenario import resolve
from . import batch, engine
from .chunks import chunk_plan, loop_arm
from .particle import (
    DEFAULT_PARTICLES,
    REPORT_TIMES_S,
    _map,
    default_workers,
    reference_seed,
    tracker_inputs,
)

REFERENCE, BOUND, OURS = "pf", "bound", "ours"

# name -> (label, the row's tracker overrides); the scenario's own set-up is "ours".
ROWS = {
    OURS: (None, ()),
    REFERENCE: ("reference particle filter", ()),
    BOUND: ("posterior bound with the prior", ()),
    "16x1": ("Peach's range bank (16 x 1)", ("tracker.mixture_ranges=16",
                                             "tracker.mixture_headings=1",
                                             "tracker.mixture_speeds=1")),
    "8x1": ("Peach's range bank (8 x 1)", ("tracker.mixture_ranges=8",
                                           "tracker.mixture_headings=1",
                                           "tracker.mixture_speeds=1")),
    "8x8": ("8 x 8 mixture", ("tracker.mixture_ranges=8", "tracker.mixture_headings=8",
                              "tracker.mixture_speeds=1")),
    "24x8": ("24 x 8 mixture", ("tracker.mixture_ranges=24", "tracker.mixture_headings=8",
                                "tracker.mixture_speeds=1")),
    "16x8x2": ("16 x 8 mixture, 2 speed bins", ("tracker.mixture_ranges=16",
                                                "tracker.mixture_headings=8",
                                                "tracker.mixture_speeds=2")),
    "imm": ("bank of IMMs (16 x 8)", ('tracker.filter="imm"', "tracker.mixture_ranges=16",
                                      "tracker.mixture_headings=8",
                                      "tracker.mixture_speeds=1")),
    "oracle": ("oracle: truth start", ('tracker.initial_guess="truth"',)),
}
QUICK_ROWS = (OURS, REFERENCE, BOUND, "8x1")
QUICK_RUNS, QUICK_PARTICLES = 3, 200


def ours_label(scenario):
    """What the scenario's own tracker is, in the table's words."""
    trk = scenario["tracker"]
    kind = "MSC-EKFs" if trk["filter"] == "msc-ekf" else "IMMs"
    if trk["initial_guess"] != "bearings":
        return f"ours (start: {trk['initial_guess']})"
    speeds = f" x {trk['mixture_speeds']} speeds" if trk["mixture_speeds"] > 1 else ""
    return (f"ours ({trk['mixture_ranges']} x {trk['mixture_headings']}{speeds} mixture of "
            f"{kind})")


def row_scenarios(name, overrides, rows):
    """{row: its resolved scenario} for the tracked rows (the reference and the bound use the
    scenario's own); a bad key or value raises ScenarioError naming it."""
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise ValueError(f"--rows: unknown {', '.join(unknown)}; allowed: {', '.join(ROWS)}")
    return {r: resolve(name, [*overrides, *ROWS[r][1]]) for r in rows
            if r not in (REFERENCE, BOUND)}


def prior_bound_sigma(t, y, R, own_velocity, x_true, prior, sigma_q):
    """The posterior bound's standard deviation of the relative range error per step (K,) for
    one run given a bearings-only prior: the prior's moments at the run's first bearing as its
    information (``BearingsPrior.moments``), the bearings' noise R, a bearing's information
    where there is one (finite y), process noise ``sigma_q``, H along the true trajectory
    x_true (K, 6). NaN before the first bearing."""
    measured = np.all(np.isfinite(y), axis=1)
    out = np.full(len(t), np.nan)
    if not measured.any():
        return out
    k0 = int(np.flatnonzero(measured)[0])
    R = np.broadcast_to(np.asarray(R, float), (len(t), 2, 2))
    _, P0 = prior.moments(y[k0], R[k0], own_velocity[k0])
    R_all = np.where(measured[:, None, None], R, R[k0])  # R where there is no bearing: unused
    C = pcrlb_with_prior(t, x_true, P0, R_all, sigma_q, measured)
    return relative_range_sigma(x_true, C)


def bound_sq(scenario, enc):
    """``prior_bound_sigma`` squared for one run, with the tracker's prior, inputs and process
    noise (what the reference and our tracker are given)."""
    t, y, R, _, vel, sigma_q = tracker_inputs(scenario, enc)
    prior = engine.tracker_config(scenario).bearings_prior()
    return prior_bound_sigma(t, y, R, vel, msc_to_cartesian(enc.z_true), prior, sigma_q) ** 2


def _scores(z, P, live, z_true):
    """Per run and step: the relative range error and the NEES, NaN where not live."""
    rrel = np.where(live, metrics.relative_range_error(z, z_true), np.nan)
    err = metrics.state_error(z, z_true)
    nees = metrics.nees(np.where(live[..., None], err, np.nan), P)
    return rrel, np.where(live, nees, np.nan)


def _chunk(task):
    """One chunk's runs, simulated once, through every row: per-run arrays."""
    scenario, seed, runs, tracked, n_particles, want_reference, want_bound = task
    encs, ok, failed = [], [], {}
    if loop_arm(scenario) is not None:  # the UAV avoids on the scenario's own track
        from .closed_loop import fly_chunk

        try:
            loop = fly_chunk(scenario, [batch.run_seed(seed, r) for r in runs], runs)
            encs, ok, failed = list(loop.encounters), list(loop.runs), dict(loop.failed)
        except Exception as exc:  # noqa: BLE001 - the loop's failure fails its runs
            failed = dict.fromkeys(runs, f"{type(exc).__name__}: {exc}")
    else:
        for r in runs:
            try:
                encs.append(engine.simulate(scenario, batch.run_seed(seed, r)))
                ok.append(r)
            except Exception as exc:  # noqa: BLE001 - a run's failure is data: named
                failed[r] = f"{type(exc).__name__}: {exc}"
    out = {"runs": ok, "failed": failed, "rows": {}, "reference_seconds": []}
    if not encs:
        return out
    try:
        return _rows(out, scenario, seed, ok, encs, tracked, n_particles, want_reference,
                     want_bound)
    except Exception as exc:  # noqa: BLE001 - the chunk's runs leave every row (common runs)
        why = f"{type(exc).__name__}: {exc}"
        return {"runs": [], "failed": dict(failed, **{r: why for r in ok}), "rows": {},
                "reference_seconds": []}


def _rows(out, scenario, seed, ok, encs, tracked, n_particles, want_reference, want_bound):
    z_true = np.stack([e.z_true for e in encs])
    out["t"] = encs[0].t
    for row, sc in tracked.items():
        res = engine.track(sc, encs)
        rrel, nees = _scores(res.z, res.P, res.live, z_true)
        out["rows"][row] = {"rrel": rrel, "nees": nees, "diverged": res.track_counts()[1]}
    if want_reference:
        prior = engine.tracker_config(scenario).bearings_prior()
        zs, Ps, lives = [], [], []
        for r, enc in zip(ok, encs, strict=True):
            t, y, R, pos, vel, sigma_q = tracker_inputs(scenario, enc)
            c0 = time.process_time()
            ref = particle_reference(t, y, R, pos, vel, prior, sigma_q, n_particles,
                                     reference_seed(seed, r))
            out["reference_seconds"].append(time.process_time() - c0)
            zs.append(ref.z_mean)
            Ps.append(ref.P)
            lives.append(ref.live)
        rrel, nees = _scores(np.stack(zs), np.stack(Ps), np.stack(lives), z_true)
        out["rows"][REFERENCE] = {"rrel": rrel, "nees": nees, "diverged": None}
    if want_bound:
        out["rows"][BOUND] = {"sq": np.stack([bound_sq(scenario, e) for e in encs])}
    return out


def _at(t, times):
    """Indices of the report times on the grid (the times beyond the run left out)."""
    return [(x, int(np.argmin(np.abs(t - x)))) for x in times if x <= t[-1] + 1e-9]


def _nanmean0(v):
    n = np.sum(np.isfinite(v), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.nansum(v, axis=0) / np.maximum(n, 1), np.nan)


def filter_table(name, overrides, runs, seed, rows=None, n_particles=DEFAULT_PARTICLES,
                 workers=None, times=REPORT_TIMES_S):
    """The table (see the module docstring) on ``runs`` runs of scenario ``name`` with
    ``overrides`` (``--set`` texts), seed ``seed``: a JSON-ready dict with ``times_s``,
    ``rows`` (in ``rows``' order: name, label, ``rmse_rrel`` at the times, ``ratio_to_reference``,
    ``anees_time_mean``, ``diverged_tracks``, ``rmse_rrel_per_step``), ``t``, ``runs``,
    ``failed``, ``reference_cpu_seconds_per_run``."""
    rows = list(ROWS if rows is None else rows)
    scenario = resolve(name, overrides)
    tracked = row_scenarios(name, overrides, rows)
    plan = chunk_plan(scenario, runs)
    tasks = [(scenario, seed, chunk, tracked, int(n_particles), REFERENCE in rows,
              BOUND in rows) for chunk in plan]
    results = _map(tasks, default_workers() if workers is None else int(workers), _chunk)
    done = [c for c in results if c["runs"]]
    failed = {r: why for c in results for r, why in c["failed"].items()}
    doc = {"scenario": scenario["name"], "overrides": list(overrides), "seed": seed,
           "runs": runs, "runs_ok": sum(len(c["runs"]) for c in done),
           "failed": [{"run": r, "reason": why} for r, why in sorted(failed.items())],
           "n_particles": int(n_particles) if REFERENCE in rows else None, "rows": []}
    if not done:
        doc.update(times_s=[], t=[], reference_cpu_seconds_per_run=None)
        return doc
    t = done[0]["t"]
    at = _at(t, times)
    doc["times_s"] = [x for x, _ in at]
    doc["t"] = t.tolist()
    secs = [s for c in done for s in c["reference_seconds"]]
    doc["reference_cpu_seconds_per_run"] = float(np.mean(secs)) if secs else None

    def cat(row, key):
        return np.concatenate([c["rows"][row][key] for c in done])

    series, scored = {}, {}
    for row in rows:
        if row == BOUND:
            rmse = np.sqrt(_nanmean0(cat(row, "sq")))
            anees, diverged = None, None
        else:
            rrel, nees = cat(row, "rrel"), cat(row, "nees")
            scored[row] = rrel
            rmse = np.sqrt(_nanmean0(rrel * rrel))
            per_step = _nanmean0(nees)
            anees = float(np.nanmean(per_step)) if np.isfinite(per_step).any() else None
            diverged = (None if row == REFERENCE else
                        int(sum(int(np.sum(c["rows"][row]["diverged"])) for c in done)))
        series[row] = rmse
        label = ours_label(scenario) if row == OURS else ROWS[row][0]
        doc["rows"].append({"name": row, "label": label,
                            "rmse_rrel": [_num(rmse[k]) for _, k in at],
                            "anees_time_mean": anees, "diverged_tracks": diverged,
                            "rmse_rrel_per_step": [_num(v) for v in rmse]})
    ref_err = scored.get(REFERENCE)
    for entry in doc["rows"]:
        ref = series.get(REFERENCE)
        entry["ratio_to_reference"] = (None if ref is None else
                                       [_num(series[entry["name"]][k] / ref[k]) for _, k in at])
        err = scored.get(entry["name"])
        entry["n_scored"] = None if err is None else [
            int(np.isfinite(err[:, k]).sum()) for _, k in at]
        # The ratio where both this row and the reference have an estimate: the reference is
        # live from the first bearing to the end, a track ends after 2 s without bearings.
        if err is not None and ref_err is not None:
            both = np.isfinite(err) & np.isfinite(ref_err)
            a = np.sqrt(_nanmean0(np.where(both, err, np.nan) ** 2))
            b = np.sqrt(_nanmean0(np.where(both, ref_err, np.nan) ** 2))
            entry["ratio_to_reference_both_live"] = [_num(a[k] / b[k]) for _, k in at]
            entry["n_both_live"] = [int(both[:, k].sum()) for _, k in at]
    return doc


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else None


def markdown(doc):
    """The table in Markdown: per row the RMSE at each time (with its ratio to the reference's
    in brackets), the time-mean ANEES and the diverged tracks."""
    times = doc["times_s"]
    head = ("| filter | " + " | ".join(f"rrel RMSE {x:g} s" for x in times)
            + " | ANEES (time mean) | diverged tracks |")
    lines = [head, "|---" * (len(times) + 3) + "|"]
    for row in doc["rows"]:
        cells = []
        for i, v in enumerate(row["rmse_rrel"]):
            ratio = row["ratio_to_reference"]
            text = "n/a" if v is None else f"{v:.4f}"
            if ratio is not None and row["name"] != REFERENCE and v is not None \
                    and ratio[i] is not None:
                text += f" ({ratio[i]:.2f})"
            cells.append(text)
        anees = "n/a" if row["anees_time_mean"] is None else f"{row['anees_time_mean']:.2f}"
        div = "n/a" if row["diverged_tracks"] is None else str(row["diverged_tracks"])
        lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {anees} | {div} |")
    return "\n".join(lines) + "\n"
