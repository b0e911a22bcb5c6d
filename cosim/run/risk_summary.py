"""What a risk study says: risk.json's document from its arms' run facts, and the printed table.

The arms' facts are read a column at a time (``read_arm``: the columns the ratios, the alert
statistics and the adaptive proposal need), so a study of a million encounters fits in memory;
the intervals of every ratio come from one stream of bootstrap resamples
(``tracker.risk_ratio.summaries``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from tracker import daa, risk_ratio

from .closed_loop import ARMS

MITIGATED = ("tracker", "sensor-oracle", "oracle")
LABELS = {"tracker": "our tracker", "sensor-oracle": "sensor-oracle (an oracle study)",
          "oracle": "oracle (an oracle study)"}
ORACLE_NOTE = (
    "oracle arms (oracle studies, not the product): oracle acts on the true relative state at "
    "every frame; sensor-oracle on the true state only from the camera's first detection and "
    "while the camera sees the intruder (coasting straight on the last one seen otherwise). "
    "The same guidance flies every mitigated arm: the oracle's ratio is what this guidance "
    "leaves with perfect knowledge, not a bound on it (a track can lead the guidance to a "
    "better maneuver than the truth does)")
TABLE_HEADER = ("| mitigation | risk ratio [95 % CI] | induced risk ratio | "
                "LoWC ratio [95 % CI] |")
TABLE_RULE = "|---|---|---|---|"
# Where the tracker's NMAC risk ratio goes: each part the difference of two arms' ratios
SPLIT = (("guidance", "oracle", None), ("coverage", "sensor-oracle", "oracle"),
         ("estimation", "tracker", "sensor-oracle"))
SPLIT_TEXT = {"guidance": "the guidance with the truth (oracle)",
              "coverage": "the camera's coverage (sensor-oracle - oracle)",
              "estimation": "the estimation (tracker - sensor-oracle)"}
BOOLEAN = ("nmac", "lowc")
NUMBERS = ("weight", "lowc_start_s", "alert_time_s", "avoid_start_s", "avoid_end_s",
           "max_heading_change_deg")


class ArmUnreadable(RuntimeError):
    """An arm's finished files that cannot be read as its batch wrote them."""


def read_arm(folder, first=0, drawn=()):
    """An arm's finished batch as columns: {"run" (global: ``first`` + the batch's run),
    "nmac", "lowc" (bool), "weight" (1 where the batch has none), the alerting and avoidance
    times (NaN where none), "drawn:KEY" for ``drawn``, "failed" [(run, reason)]}."""
    folder = Path(folder)
    try:
        doc = json.loads((folder / "metrics.json").read_text())
        failed = [(first + int(f["run"]), str(f["reason"])) for f in doc["failed"]]
        ok = int(doc["runs_ok"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ArmUnreadable(f"{folder / 'metrics.json'}: unreadable ({exc})") from None
    names = ["run", *BOOLEAN, *NUMBERS, *(f"drawn:{k}" for k in drawn)]
    if ok == 0:
        cols = {n: np.empty(0) for n in names}
        cols["run"] = np.empty(0, np.int64)
        cols.update({n: np.empty(0, bool) for n in BOOLEAN})
        cols["failed"] = failed
        return cols
    try:
        table = pq.read_table(folder / "run_facts.parquet")
    except (OSError, ValueError) as exc:
        raise ArmUnreadable(f"{folder / 'run_facts.parquet'}: unreadable ({exc})") from None
    have = set(table.column_names)
    cols = {"failed": failed}
    for name in names:
        if name not in have:
            if name in BOOLEAN or name == "run":
                raise ArmUnreadable(f"{folder / 'run_facts.parquet'}: no column {name!r}")
            cols[name] = np.ones(table.num_rows) if name == "weight" else \
                np.full(table.num_rows, np.nan)
            continue
        values = table.column(name).to_pylist()
        if name in BOOLEAN:
            cols[name] = np.array(values, bool)
        elif name == "run":
            cols[name] = first + np.array(values, np.int64)
        else:
            cols[name] = np.array([np.nan if v is None else v for v in values], float)
    if table.num_rows != ok:
        raise ArmUnreadable(f"{folder / 'run_facts.parquet'}: {table.num_rows} runs, its "
                            f"metrics.json says {ok}")
    return cols


def concatenate(parts):
    """The columns of several blocks of one arm, in run order."""
    if len(parts) == 1:
        return parts[0]
    out = {"failed": [f for p in parts for f in p["failed"]]}
    for name in parts[0]:
        if name != "failed":
            out[name] = np.concatenate([p[name] for p in parts])
    return out


def summarise(scenario, seed, study, arms, asked, flown, first_in_estimate=0):
    """risk.json's document: ``arms`` {arm: columns} (``read_arm``, every block) of the
    ``flown`` runs 0 .. flown - 1 (of ``asked``), ``study`` the study's own section (its
    kind, proposal, blocks, why it stopped). The ratios read the runs from
    ``first_in_estimate`` on (an adaptive study's pilot block fits its proposal only)."""
    common = arms["unmitigated"]["run"]
    for arm in MITIGATED:
        common = np.intersect1d(common, arms[arm]["run"])
    lost = sorted(set(range(flown)) - set(common.tolist()))
    common = common[common >= first_in_estimate]
    rows = {arm: np.searchsorted(arms[arm]["run"], common) for arm in ARMS}
    base = {k: v[rows["unmitigated"]] for k, v in arms["unmitigated"].items() if k != "failed"}
    w = base["weight"]
    for arm in MITIGATED:  # the arms flew the same encounters: the same weights
        if not np.array_equal(arms[arm]["weight"][rows[arm]], w):
            raise RuntimeError(f"the {arm} arm's weights differ from the unmitigated arm's")
    failed = {arm: [{"run": int(r), "reason": why} for r, why in sorted(arms[arm]["failed"])]
              for arm in ARMS}
    doc = {"scenario": scenario["name"], "seed": seed, "study": study,
           "runs": {"asked": asked, "flown": flown,
                    "in_every_arm": flown - len(lost), "in_estimate": int(common.size),
                    "failed_in_an_arm": [int(r) for r in lost], "failed": failed},
           "weighted": bool(common.size) and not np.all(w == 1.0),
           "risk_ratio": {}, "induced_risk_ratio": {}, "lowc_ratio": {}, "risk_split": {},
           "counts": {}, "alerts": {}, "oracle_note": ORACLE_NOTE,
           "definitions": "DEGAS computeMetric (tracker.risk_ratio): weighted ratio, analytic "
                          "se, bias-corrected percentile bootstrap 95 % CI "
                          f"({risk_ratio.RESAMPLES} resamples); risk_split: the tracker's risk "
                          "ratio as the oracle's plus the differences of the arms' ratios, each "
                          "with its paired bootstrap 95 % CI"}
    cases = {}
    for arm in MITIGATED:
        f = arms[arm]
        cases[f"nmac:{arm}"] = (f["nmac"][rows[arm]], base["nmac"])
        cases[f"lowc:{arm}"] = (f["lowc"][rows[arm]], base["lowc"])
    pairs = [(f"nmac:{a}", f"nmac:{b}") for _, a, b in SPLIT if b is not None]
    s = risk_ratio.summaries(cases, w, differences=pairs)
    for arm in MITIGATED:
        nm, lw = s[f"nmac:{arm}"], s[f"lowc:{arm}"]
        doc["risk_ratio"][arm] = nm["ratio"] if nm else None
        doc["induced_risk_ratio"][arm] = nm["induced"] if nm else None
        doc["lowc_ratio"][arm] = lw["ratio"] if lw else None
        doc["counts"][arm] = {"nmac": nm["counts"] if nm else None,
                              "lowc": lw["counts"] if lw else None}
        f = {k: v[rows[arm]] for k, v in arms[arm].items() if k != "failed"}
        doc["alerts"][arm] = alert_statistics(f)
    for part, a, b in SPLIT:
        if b is None:
            r = doc["risk_ratio"][a]
            doc["risk_split"][part] = None if r is None else {"value": r["value"],
                                                              "ci95": r["ci95"]}
        else:
            doc["risk_split"][part] = s[f"nmac:{a} - nmac:{b}"]
    doc["alerts"]["unmitigated"] = alert_statistics(base)
    return doc


def alert_statistics(f):
    """Alerting and avoidance figures of an arm's runs (its columns)."""
    out = daa.alerting_figures(f["lowc"], f["lowc_start_s"], f["alert_time_s"])
    avoided = np.isfinite(f["avoid_start_s"])
    out["avoided_runs"] = int(avoided.sum())
    out["nmac_runs"] = int(np.sum(f["nmac"]))
    if avoided.any():
        out["median_max_heading_change_deg"] = float(np.median(
            f["max_heading_change_deg"][avoided]))
        cleared = avoided & np.isfinite(f["avoid_end_s"])
        held = (f["avoid_end_s"] - f["avoid_start_s"])[cleared]
        out["cleared_runs"] = int(cleared.sum())
        out["median_avoidance_s"] = float(np.median(held)) if held.size else None
    return out


def _cell(block, ci=True):
    if not block or block.get("value") is None:
        return "n/a"
    text = f"{block['value']:.3f}"
    if ci:
        lo, hi = block["ci95"]
        text += " [" + ", ".join("n/a" if v is None else f"{v:.3f}" for v in (lo, hi)) + "]"
    return text


def summary_table(doc, allowed_failures=None):
    """The printed summary: the ratios' table, where the tracker's risk goes, the runs (and
    those excluded), the counts behind the ratios, the study's end."""
    lines = [TABLE_HEADER, TABLE_RULE]
    for arm in MITIGATED:
        lines.append(f"| {LABELS[arm]} | {_cell(doc['risk_ratio'][arm])} | "
                     f"{_cell(doc['induced_risk_ratio'][arm], ci=False)} | "
                     f"{_cell(doc['lowc_ratio'][arm])} |")
    split = doc["risk_split"]
    if all(split.get(p) and split[p]["value"] is not None for p, _, _ in SPLIT):
        lines.append("our risk ratio " + _cell(doc["risk_ratio"]["tracker"]) + " = " + " + ".join(
            f"{SPLIT_TEXT[p]} {_cell(split[p])}" for p, _, _ in SPLIT))
    r = doc["runs"]
    n_out = len(r["failed_in_an_arm"])
    text = f"runs: {r['in_every_arm']} of {r['flown']} flown in every arm"
    if r["in_estimate"] != r["in_every_arm"]:
        text += (f", {r['in_estimate']} in the ratios (the pilot block's "
                 f"{r['in_every_arm'] - r['in_estimate']} fit the adaptive proposal only)")
    if n_out:
        per_arm = ", ".join(f"{arm} {len(r['failed'][arm])}" for arm in ARMS
                            if r["failed"][arm])
        text += (f"; {n_out} excluded from every ratio: failed in an arm ({per_arm}; "
                 "risk.json lists them)")
        if allowed_failures is not None and n_out <= allowed_failures:
            text += f", allowed by --allow-failures {allowed_failures}"
    lines.append(text)
    for arm in MITIGATED:
        c = doc["counts"][arm]
        if c["nmac"] is None:
            continue
        n, lw = c["nmac"], c["lowc"]
        lines.append(f"{LABELS[arm]}: NMAC {n['mitigated_events']} mitigated / "
                     f"{n['unmitigated_events']} unmitigated ({n['induced_events']} induced), "
                     f"LoWC {lw['mitigated_events']} / {lw['unmitigated_events']}; weighted "
                     f"{_g(n['mitigated_weighted'])} / {_g(n['unmitigated_weighted'])}, "
                     f"{_g(lw['mitigated_weighted'])} / {_g(lw['unmitigated_weighted'])}")
    study = doc.get("study") or {}
    if study.get("stopped") and (study.get("kind") != "fixed" or study.get("proposal") !=
                                 "scenario"):
        lines.append(f"study: {study['stopped']['text']}")
    lines.append(ORACLE_NOTE)
    return lines


def _g(x):
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.4g}"
