"""The files a run or a batch writes, and their contract.

Every file is written to a temporary name beside its target and renamed into place, so a
reader never sees half a file. Tables are Parquet with no wall-clock metadata: the same data
gives the same bytes.

A temporary is named ``.<target>.<host>-<pid>-<random>.tmp``: its writer can be told from its
name, so the next write into the folder removes the temporaries of writers on this host that
are no longer alive (a writer killed mid-write leaves one behind; nothing else would remove
it). Every failure to write raises ``OutputError`` naming the target and the cause.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import socket
from importlib import metadata
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tracker import daa, metrics
from tracker.filters import model_label

from ..scenario import to_toml
from ..scenario.schema import imm_model_rates_dps

STATES = [f"z{j + 1}" for j in range(6)]
UNITS = {
    "time_s": "s",
    "rrel": "1 (relative range error (r_est - r)/r)",
    "ttg": "s (time-to-go -1/z4, estimate minus truth)",
    "z1": "1/m", "z2": "rad", "z3": "rad", "z4": "1/s", "z5": "rad/s", "z6": "rad/s",
    "anees": "1 (6 dof)", "anis": "1 (2 dof)",
}
REPORT_TIMES_S = (2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0)
# lz4: about as small as zstd on these float tables here, and faster to write and read
COMPRESSION = "lz4"


class OutputError(Exception):
    """A file or folder that cannot be written; the message names the path and the cause."""

    def __init__(self, path, cause):
        self.path = str(path)
        self.cause = str(cause)
        super().__init__(f"cannot write {self.path}: {self.cause}")

    def __reduce__(self):  # raised in a worker process, reported by its parent
        return (OutputError, (self.path, self.cause))


def os_cause(exc):
    """An OSError's cause in words ("No space left on device"), without the temporary's path
    (pyarrow's errors carry the errno only in their text)."""
    if isinstance(exc, OSError) and exc.errno:
        return os.strerror(exc.errno)
    m = re.search(r"errno (\d+)", str(exc))
    return os.strerror(int(m.group(1))) if m else str(exc)


_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]
_TEMP = re.compile(r"^\..+\.([0-9a-f]{6})-(\d+)-[0-9a-f]{8}\.tmp(\.\w+)?$")


def temp_path(path, suffix=""):
    """A fresh temporary name beside ``path`` that names its writer (host and pid); ``suffix``
    for writers that insist on one (numpy's savez appends .npz)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{_HOST}-{os.getpid()}-{os.urandom(4).hex()}.tmp"
                          f"{suffix}")


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def remove_stale_temporaries(folder):
    """Remove the temporaries in ``folder`` whose writers (on this host) are dead; returns
    their names."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = _TEMP.match(name)
        if m and m.group(1) == _HOST and int(m.group(2)) != os.getpid() \
                and not _alive(int(m.group(2))):
            try:
                os.unlink(os.path.join(folder, name))
                removed.append(name)
            except OSError:
                pass
    return removed


def atomic_write(path: Path, write, suffix=""):
    """Write through ``write(tmp)`` to a temporary file beside ``path``, then rename it into
    place: a reader never sees half a file, and a failed write leaves none. Raises
    ``OutputError`` naming ``path``."""
    path = Path(path)
    remove_stale_temporaries(path.parent)
    tmp = temp_path(path, suffix)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        os.close(fd)
        write(str(tmp))
        os.replace(tmp, path)
    except OSError as exc:
        remove_quietly(tmp)
        raise OutputError(path, os_cause(exc)) from None
    except BaseException:
        remove_quietly(tmp)
        raise


def remove_quietly(p):
    """Remove a file if it is there (best effort: cleaning up after a failed write)."""
    try:
        os.unlink(p)
    except OSError:
        pass


class UnusableFolder(OutputError):
    """An output folder found unusable before any work started (exit status 2)."""

    def __reduce__(self):
        return (UnusableFolder, (self.path, self.cause))


def ensure_folder(path, flag, label=None, create=True):
    """Create ``path`` if needed and prove that files can be made there, before any work
    starts; with ``create=False`` prove only that it could be (a file is made and removed in
    the nearest folder that exists: nothing is left). Raises UnusableFolder naming ``flag``
    and the path (or ``label``)."""
    path = Path(path)
    label = label or (f"{flag} {path}" if flag else str(path))
    existing = path
    for parent in [path, *path.parents]:
        if parent.exists():
            if not parent.is_dir():
                where = "" if parent == path else f" ({parent} is a file)"
                raise UnusableFolder(label, f"not a directory{where}")
            existing = parent
            break
    try:
        if create:
            path.mkdir(parents=True, exist_ok=True)
        probe = temp_path((path if create else existing) / "probe")
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, b"x")
        finally:
            os.close(fd)
            remove_quietly(probe)
    except OSError as exc:
        raise UnusableFolder(label, os_cause(exc)) from None
    return path


def write_text(path, text):
    def w(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    atomic_write(path, w)


def write_json(path, obj):
    write_text(path, json.dumps(_clean(obj), indent=1, allow_nan=False) + "\n")


def _clean(obj):
    """NaN and inf to null, numpy scalars and arrays to Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_table(path, columns: dict):
    table = pa.table({k: pa.array(v if isinstance(v, list) else np.asarray(v))
                      for k, v in columns.items()})
    atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression=COMPRESSION))


def versions():
    out = {"python": platform.python_version()}
    for pkg in ("uav-cosim", "numpy", "scipy", "filterpy", "pyarrow", "jsbsim", "rerun-sdk",
                "tomli_w"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def at_times(t, series, times=REPORT_TIMES_S):
    """Values of a per-step series at chosen times (nearest sample), keyed "t=10s"."""
    out = {}
    for s in times:
        if s <= t[-1] + 1e-9:
            out[f"{s:g}"] = series[int(np.argmin(np.abs(t - s)))]
    return out


TRACK_SCOPE = ("every live track: a run's first track and any that started after one ended "
               "(a diverged track stops counting where it ends)")


def anees_verdict(anees, n_counted):
    """The batch's consistency in one word, from its time-mean ANEES (over the steps with live
    tracks) against the 95 % band of one step's ANEES for the mean number of runs counted per
    step: "consistent" inside, "overconfident" above (the filter claims more accuracy than it
    has), "underconfident" below. Steps of a run are correlated, so a band for the time mean
    would be narrower and is not used: this one is the conservative test."""
    a = np.asarray(anees, float)
    n = np.asarray(n_counted, float)
    live = np.isfinite(a) & (n > 0)
    if not live.any():
        return None
    mean = float(np.mean(a[live]))
    lo, hi = (float(b) for b in metrics.chi2_band(float(np.mean(n[live])), 6)[0])
    word = "consistent" if lo <= mean <= hi else ("overconfident" if mean > hi
                                                  else "underconfident")
    return {"ideal": 6.0, "time_mean": mean, "band_95": [lo, hi], "verdict": word}


def metrics_document(sums, t, failed, scenario, seed, runs_requested, runs_ok, tracks=None,
                     daa_doc=None):
    """metrics.json: the contract the team's checks read (see the README). ``tracks``: the
    batch's counts of tracks started and diverged; ``daa_doc``: the detect-and-avoid section
    (cosim.run.risk.metrics_section)."""
    if sums is not None:
        s = sums.finish()
    else:
        nan = np.full(len(t), np.nan)
        s = {"n_tracks": np.zeros(len(t), int), "rmse": np.full((len(t), 6), np.nan),
             "rmse_rrel": nan, "rmse_ttg": nan, "sigma": np.full((len(t), 6), np.nan),
             "anees": nan, "anis": nan, "nees_band_95": np.full((len(t), 2), np.nan),
             "nis_band_95": np.full((len(t), 2), np.nan),
             "model_probabilities": np.full((len(t), 1), np.nan)}
    rmse = {"rrel": s["rmse_rrel"], "ttg": s["rmse_ttg"]}
    rmse.update({name: s["rmse"][:, j] for j, name in enumerate(STATES)})
    doc = {
        "scenario": scenario["name"],
        "filter": scenario["tracker"]["filter"],
        "time_s": t,
        "n_tracks": s["n_tracks"],
        "rmse": rmse,
        "sigma": {name: s["sigma"][:, j] for j, name in enumerate(STATES)},
        "anees": s["anees"],
        "anis": s["anis"],
        "nees_band_95": s["nees_band_95"],
        "nis_band_95": s["nis_band_95"],
        "rmse_time_mean": {k: metrics.time_mean(v) for k, v in rmse.items()},
        "rmse_at_s": {k: at_times(t, v) for k, v in (("rrel", rmse["rrel"]),
                                                     ("ttg", rmse["ttg"]))},
        "anees_verdict": anees_verdict(s["anees"], sums.arrays["n_nees"] if sums is not None
                                       else np.zeros(len(t))),
        "tracks": dict({"started": 0, "diverged": 0}, **(tracks or {}), scope=TRACK_SCOPE),
        "runs": runs_requested,
        "runs_ok": runs_ok,
        "failed": [{"run": r, "reason": why} for r, why in failed.items()],
        "seed": seed,
        "units": UNITS,
    }
    mu = s["model_probabilities"]
    names = [model_label(np.deg2rad(w)) for w in imm_model_rates_dps(scenario)]
    if len(names) > 1 and mu.shape[1] == len(names):
        doc["model_probabilities"] = {n: mu[:, j] for j, n in enumerate(names)}
    if daa_doc is not None:
        doc["daa"] = daa_doc
    return doc


def runs_columns(runs, columns):
    """Run-table rows of the given runs: one per run per sample, sorted by run then time."""
    cols = {}
    for run, c in zip(runs, columns, strict=True):
        n = len(c["t_s"])
        part = {"run": np.full(n, run, np.int64)}
        part.update(c)
        for k, v in part.items():
            cols.setdefault(k, []).append(np.asarray(v))
    if not cols:
        return {"run": np.empty(0, np.int64), "t_s": np.empty(0)}
    return {k: np.concatenate(v) for k, v in cols.items()}


def read_steps(batch_dir, columns):
    """A finished batch's run table as per-step arrays, the inverse of ``runs_columns``: (the
    runs in order (N,), the times (K,), {column: (N, K) float, NaN where empty})."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(batch_dir) / "runs.parquet", columns=["run", "t_s", *columns])
    runs = table.column("run").to_numpy()
    order = np.unique(runs)
    k = int(np.sum(runs == order[0]))
    t = table.column("t_s").to_numpy()[:k].astype(float)
    return order, t, {c: np.array(table.column(c).to_pylist(), float).reshape(len(order), k)
                      for c in columns}


def write_batch_summary(out_dir, sums, t, facts, failed, scenario, seed, runs_requested,
                        runs_ok, daa_doc=None):
    """Everything of a batch beside runs.parquet; returns the metrics document."""
    out = Path(out_dir)
    if facts:  # one row per run: closest approach, view exit, end of track, draws
        keys = list(dict.fromkeys(k for f in facts for k in f))
        write_table(out / "run_facts.parquet", {k: [f.get(k) for f in facts] for k in keys})
    tracks = {"started": sum(f.get("tracks", 0) for f in facts),
              "diverged": sum(f.get("diverged_tracks", 0) for f in facts)}
    mitigated = mitigation_section(facts) if daa_doc is not None else None
    if mitigated is not None:
        daa_doc = dict(daa_doc, mitigated=dict(mitigated, avoid=scenario["daa"]["avoid"]))
    doc = metrics_document(sums, t, failed, scenario, seed, runs_requested, runs_ok, tracks,
                           daa_doc)
    write_json(out / "metrics.json", doc)
    write_text(out / "scenario.toml", to_toml(scenario))
    write_json(out / "versions.json", versions())
    return doc


def summary_table(doc, times=("5", "10", "15")):
    """The lines printed at the end of a batch."""
    at = doc["rmse_at_s"]
    anees = np.array([np.nan if v is None else v for v in doc["anees"]], float)
    bands = np.array([[np.nan, np.nan] if b is None or b[0] is None else b
                      for b in doc["nees_band_95"]], float)
    live = np.isfinite(anees)
    inside = ((anees >= bands[:, 0]) & (anees <= bands[:, 1]))[live]
    tr = doc.get("tracks") or {}
    lines = [f"runs {doc['runs_ok']} of {doc['runs']} ({len(doc['failed'])} failed), "
             f"scenario {doc['scenario']}, filter {doc['filter']}, seed {doc['seed']}; "
             f"{tr.get('started', 0)} tracks, {tr.get('diverged', 0)} diverged",
             f"{'':14s}" + "".join(f"{t + ' s':>10s}" for t in times)]
    for name, unit in (("rrel", ""), ("ttg", " [s]")):
        vals = [at[name].get(t) for t in times]
        lines.append(f"{'RMSE ' + name + unit:14s}" + "".join(
            f"{'n/a' if v is None else format(v, '.4f'):>10s}" for v in vals))
    v = doc.get("anees_verdict")
    if live.any() and v:
        lo, hi = v["band_95"]
        lines.append(f"ANEES (6 dof): time mean {v['time_mean']:.2f} (ideal 6, 95 % band "
                     f"[{lo:.2f}, {hi:.2f}]): {v['verdict']}; inside its per-step band at "
                     f"{100 * inside.mean():.0f} % of {int(live.sum())} steps")
    lines.append("(rrel: the relative range error (r_est - r) / r; ttg: the time to go -r/rdot; "
                 "statistics over every live track)")
    lines.extend(daa_summary_lines(doc.get("daa"), times))
    return lines


def daa_summary_lines(d, times):
    """The DAA part of the batch summary, in words. Unmitigated: alerting against the truth,
    then Brier scores. Mitigated (``d["mitigated"]``, a closed loop that avoids): the
    avoidances, the losses and NMACs as flown, and alerting scored only on the runs that flew
    their plan (an alert that changed its flight has no outcome to be scored against)."""
    if not d:
        return []
    rule = (f"DAA {d['well_clear']} (alert: p_lowc >= {d['alert_probability']:g} for "
            f"{d['alert_confirm_steps']} steps)")
    m = d.get("mitigated")
    if m:
        unmitigated = ("score them unmitigated: --set daa.avoid=\"off\", or cosim risk")
        if m["unchanged_runs"]:
            alerting = (f"alerting, on the {_runs(m['unchanged_runs'])} flown as planned: "
                        + alerting_words(m["alerting_unchanged"]) + f"; not on the "
                        f"{m['avoiding_runs']} whose alert changed their flight ({unmitigated})")
        else:
            alerting = (f"alerting not scored: every run's alert changed its flight "
                        f"({unmitigated})")
        return [f"{rule}, mitigated (daa.avoid = \"{m['avoid']}\"): " + mitigated_words(m),
                alerting]
    lines = [f"{rule}: {_runs(d['runs'])}: " + alerting_words(d)]
    if "brier_at_s" in d:
        vals = [d["brier_at_s"].get(t) for t in times]
        lines.append(f"{'Brier p_lowc':14s}" + "".join(  # n/a: no live track then
            f"{'n/a' if v is None or not np.isfinite(v) else format(v, '.4f'):>10s}"
            for v in vals))
    return lines


def _runs(n):
    return f"{n} run" + ("" if n == 1 else "s")


def alerting_words(f):
    """The alerting figures (``tracker.daa.alerting_figures``) as words."""
    lead = f["median_alert_lead_s"]
    return (f"{f['lowc_runs']} lost well clear, {f['alerted_runs']} alerted; "
            f"{f['missed_alerts']} of the losses missed (no alert before it began), "
            f"{f['false_alerts']} false alerts (alerted, well clear kept); median alert lead "
            + ("n/a" if lead is None else f"{lead:.1f} s"))


def mitigated_words(m):
    """A mitigated batch's avoidances and outcomes as flown, as a sentence."""
    sep = m["closest_approach_m"]
    text = (f"{_runs(m['runs'])}, {m['avoiding_runs']} flew an avoidance and "
            f"{m['avoided_runs']} of them kept well clear; as flown {m['lowc_runs']} lost well "
            f"clear and {m['nmac_runs']} had an NMAC")
    if sep["median"] is not None:
        text += f"; closest approach median {sep['median']:.0f} m, least {sep['least']:.0f} m"
    return text


def mitigation_section(facts):
    """metrics.json's ``daa.mitigated`` of a batch flown with avoidance (its runs' facts carry
    ``avoid_start_s``), or None: the runs that flew an avoidance and those of them that kept
    well clear, the losses and NMACs as flown, the closest approaches, and the alerting figures
    of the runs that flew their plan (no avoidance), the only ones an alert did not change."""
    ok = [f for f in facts if "avoid_start_s" in f and "lowc" in f]
    if not ok:
        return None
    avoiding = [f for f in ok if f["avoid_start_s"] is not None]
    unchanged = [f for f in ok if f["avoid_start_s"] is None]
    miss = np.array([f["miss_distance_m"] for f in ok], float)

    def alerting(runs):
        return daa.alerting_figures(
            [f["lowc"] for f in runs],
            [np.nan if f["lowc_start_s"] is None else f["lowc_start_s"] for f in runs],
            [np.nan if f["alert_time_s"] is None else f["alert_time_s"] for f in runs])

    return {
        "runs": len(ok),
        "avoiding_runs": len(avoiding),
        "avoided_runs": sum(not f["lowc"] for f in avoiding),
        "lowc_runs": sum(bool(f["lowc"]) for f in ok),
        "nmac_runs": sum(bool(f["nmac"]) for f in ok),
        "max_heading_change_deg": {"median": _median_or_none(
            [f["max_heading_change_deg"] for f in avoiding])},
        "closest_approach_m": {"median": _median_or_none(miss),
                               "least": float(miss.min()) if miss.size else None},
        "unchanged_runs": len(unchanged),
        "alerting_unchanged": alerting(unchanged),
    }


def _median_or_none(values):
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def daa_run_line(summary):
    """One line on a run's DAA outcome (``cosim run``), or None without DAA."""
    if "alert_time_s" not in summary:
        return None
    at = summary["alert_time_s"]
    line = f"DAA: {'no alert' if at is None else f'alert at {at:.1f} s'}"
    if "lowc" in summary:
        start = summary["lowc_start_s"]
        line += ("; truth: well clear kept" if start is None
                 else f"; truth: loss of well clear at {start:.1f} s")
        if summary["alert_lead_s"] is not None:
            line += f" (lead {summary['alert_lead_s']:.1f} s)"
        if summary["nmac"]:
            line += f", NMAC at {summary['nmac_start_s']:.1f} s"
    return line


def _turn_words(d):
    change = d["change_deg"]
    to = (d["heading_deg"] + change) % 360.0
    if abs(change) < 1e-9:
        return f"held its heading ({to:.0f} deg) at {d['t_s']:.1f} s"
    side = "right" if change > 0 else "left"
    return f"turned {side} {abs(change):.0f} deg at {d['t_s']:.1f} s (to {to:.0f} deg)"


def avoidance_run_line(summary):
    """One line on what a mitigated run's avoidance did (``cosim run``): when it turned and by
    how much, when it was clear, and the separation kept; None for a run that flew no closed
    loop with avoidance."""
    if "avoid_start_s" not in summary:
        return None
    if summary["avoid_start_s"] is None:
        return "avoidance: none flown" + (" (no alert)" if summary.get("alert_time_s") is None
                                          else "")
    turns = [_turn_words(d) for d in summary.get("avoid_decisions") or []]
    text = "avoidance: " + ", then ".join(turns)
    text += f"; the track turned at most {summary['max_heading_change_deg']:.0f} deg"
    end = summary["avoid_end_s"]
    text += (f"; clear at {end:.1f} s, then back to the plan" if end is not None
             else "; not clear by the run's end")
    if summary.get("hmd_m") is not None:
        text += (f"; separation kept: {summary['hmd_m']:.0f} m horizontally and "
                 f"{abs(summary['vmd_m']):.0f} m vertically at {summary['t_cpa_s']:.1f} s")
    return text


def nis_verdict(mean_nis, band):
    """A mean NIS against its 95 % band in one word: "consistent" inside, "overconfident" above
    (the innovations are larger than the filter predicts), "underconfident" below; None without
    an update."""
    if mean_nis is None or band[0] is None:
        return None
    lo, hi = band
    return "consistent" if lo <= mean_nis <= hi else ("overconfident" if mean_nis > hi
                                                      else "underconfident")


def track_lines(summary, source):
    """What ``cosim track`` prints of its summary.json: the track's life, its last estimate and
    the mean NIS with its verdict; the DAA's alert."""
    if summary["track_start_s"] is None:
        lines = [f"{source}: {summary['rows']} rows, no usable bearing: no track"]
    else:
        last = summary["last"]
        end = summary["track_end"] or "lived to the end"
        lo, hi = summary["nis_band_95"]
        nis = ("no update, so no mean NIS" if summary["mean_nis"] is None else
               f"mean NIS {summary['mean_nis']:.2f} (95 % band {lo:.2f}-{hi:.2f}): "
               f"{nis_verdict(summary['mean_nis'], summary['nis_band_95'])}")
        lines = [f"{source}: {summary['rows']} rows, {summary['bearings']} bearings; track "
                 f"{summary['track_start_s']:.1f}-{last['t_s']:.1f} s ({end}); last estimate: "
                 f"range {last['range_m']:.0f} m (sigma {last['sigma_range_m']:.0f}), range "
                 f"rate {last['range_rate_mps']:.1f} m/s, time to go {last['ttg_s']:.1f} s; {nis}"]
    if "daa" in summary:
        d = summary["daa"]
        lines.append(f"DAA ({d['well_clear']}): " + ("no alert" if d["alert_time_s"] is None
                                                     else f"alert at {d['alert_time_s']:.1f} s"))
    return lines


def _mean_or_none(values):
    """The mean of the values that are not NaN, None where there are none (a run without
    bearings)."""
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    return float(v.mean()) if v.size else None


def run_summary(batch, scenario, seed):
    """summary.json of one run."""
    c, f = batch.columns[0], batch.facts[0]
    live = np.asarray(c["live"], bool)
    t = batch.t
    rrel = np.where(live, c["rrel"], np.nan)
    ttg_err = np.where(live, c["ttg_est_s"] - c["ttg_true_s"], np.nan)
    with np.errstate(invalid="ignore"):
        return {
            "scenario": scenario["name"],
            "seed": seed,
            "filter": scenario["tracker"]["filter"],
            "samples": len(t),
            **f,
            "rrel_at_s": at_times(t, rrel),
            "ttg_error_at_s": at_times(t, ttg_err),
            "mean_nees": _mean_or_none(np.where(live, c["nees"], np.nan)),
            "mean_nis": _mean_or_none(c["nis"]),
            "final_rrel": float(rrel[live][-1]) if live.any() else None,
        }
