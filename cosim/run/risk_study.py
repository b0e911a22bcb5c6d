"""``cosim risk``: the same encounters flown unmitigated, mitigated on our tracker, on the
sensor-oracle and on the oracle, and the risk ratios between them (``risk_summary``,
``tracker.risk_ratio``).

Two kinds of study, each in its folder DIR with ``study.json`` (what defines it) and, at the
end, ``risk.json``:

- **fixed** (``--runs N``, the scenario's own proposal): one batch folder per arm,
  ``DIR/unmitigated``, ``DIR/tracker``, ``DIR/sensor-oracle``, ``DIR/oracle``, each an ordinary
  batch (its ``batch.json`` names its arm) of the same N runs on the same seed;
- **staged** (``--target-halfwidth H --max-runs N``, or ``--proposal adaptive``): blocks of
  runs in run order, ``DIR/blocks/block-BBBB/ARM``, each block's arms batches of its runs on the
  block's seed (block 0 on the study's seed, block b on ``block_seed(seed, b)``) and the
  block's proposal (the scenario's, or the adaptive one fitted to the blocks before it,
  ``proposal``). Blocks hold ``block_runs`` runs, later a tenth of the runs flown before them
  (``BLOCK_GROWTH``, in whole ``block_runs``), so a study of any size has few checkpoints.
  After each block the stopping rule reads every block so far: the study stops once the 95 %
  CI half-width of our tracker's risk ratio is at most H (``stopping_halfwidth``), or at N
  runs. The rule is evaluated only at these checkpoints, fixed in run order, on the finished
  blocks' facts, so the same seed stops at the same run with any workers or backend, and a
  resumed study where the uninterrupted one does.

Every arm flies the same runs with the same seeds (the same turbulence, camera and navigation
noise); the unmitigated arm flies the same loop with its guidance off. The study holds the lock
of DIR for its whole run (a batch or another study there is refused); ``resume`` finishes the
blocks and arms where they stopped, and redoes an arm whose finished files are missing or
damaged (``arm_damage``). A run that fails in an arm is listed in risk.json and left out of
every ratio; the command exits 1 when any did, unless allowed (``--allow-failures``).
"""

from __future__ import annotations

import json
import math
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from tracker import risk_ratio

from ..io import outputs
from . import batch, engine, folders, proposal, risk_summary
from .closed_loop import ARMS
from .risk_summary import (  # noqa: F401 - the study's names, used from here
    LABELS,
    MITIGATED,
    ORACLE_NOTE,
    TABLE_HEADER,
    TABLE_RULE,
    ArmUnreadable,
    summary_table,
)

STUDY_FORMAT = 2
PROPOSALS = ("scenario", "adaptive")
BLOCK_RUNS = 100  # the runs of a staged study's first blocks
BLOCK_GROWTH = 0.1  # later blocks: this share of the runs flown before them
MIN_NOMINAL_EVENTS = 20  # unmitigated NMACs before the stopping rule may stop a study
ZERO_EVENTS_HALF = 1.84  # without a mitigated NMAC: half of the rule of three (3.69 / n)
_BLOCK_SPAWN = 2**32 - 1  # the spawn key of the blocks' seeds (the runs' keys are their index)
STUDY_KEYS = ("format", "scenario", "seed", "runs", "target_halfwidth", "max_runs",
              "proposal", "block_runs")


class RiskIncomplete(batch.BatchIncomplete):
    """Chunks of an arm that could not be finished; the study folder keeps the rest."""

    def __init__(self, out, lost, runs):
        super().__init__(out, lost, runs)
        self.args = (str(self.args[0]).replace("cosim batch --resume", "cosim risk --resume"),)


class RiskInterrupted(RuntimeError):
    def __init__(self, signum, out, kept):
        import signal

        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}: kept {kept} in {out}; "
                         f"resume with: cosim risk --resume {out}")


@dataclass(frozen=True)
class Study:
    """What defines a study (its study.json): the scenario and seed, and either ``runs`` (a
    fixed number) or ``target_halfwidth`` with ``max_runs`` (a sequential study); the
    ``proposal`` its blocks draw from and ``block_runs``."""

    scenario: dict
    seed: int
    runs: int | None = None
    target_halfwidth: float | None = None
    max_runs: int | None = None
    proposal: str = "scenario"
    block_runs: int = BLOCK_RUNS

    @property
    def staged(self):
        return self.proposal == "adaptive" or self.target_halfwidth is not None

    @property
    def limit(self):
        return self.runs if self.runs is not None else self.max_runs

    def meta(self):
        return {"format": STUDY_FORMAT, "scenario": self.scenario, "seed": self.seed,
                "runs": self.runs, "target_halfwidth": self.target_halfwidth,
                "max_runs": self.max_runs, "proposal": self.proposal,
                "block_runs": self.block_runs}

    def problem(self):
        """What makes the definition inconsistent (the flags' words), or None."""
        if (self.runs is None) == (self.target_halfwidth is None):
            return "allowed: --runs N (a fixed study) or --target-halfwidth H --max-runs N"
        if (self.target_halfwidth is None) != (self.max_runs is None):
            return "--target-halfwidth and --max-runs: allowed only together"
        if self.proposal not in PROPOSALS:
            return f"--proposal: got {self.proposal!r}; allowed: " + " | ".join(PROPOSALS)
        h = self.target_halfwidth
        if h is not None and not (isinstance(h, int | float) and math.isfinite(h) and h > 0):
            return f"--target-halfwidth: got {h!r}; allowed: a number > 0"
        for name, v in (("--runs", self.runs), ("--max-runs", self.max_runs),
                        ("--block-runs", self.block_runs)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                return f"{name}: got {v!r}; allowed: an integer >= 1"
        if self.proposal == "adaptive" and self.limit <= self.block_runs:
            flag = "--runs" if self.runs is not None else "--max-runs"
            return (f"{flag}: got {self.limit}; allowed with --proposal adaptive: more than "
                    f"--block-runs {self.block_runs} (the pilot block only fits the proposal)")
        return None

    def blocks(self):
        """The staged study's blocks in run order: (index, first run, runs), to ``limit``."""
        first, index = 0, 0
        while first < self.limit:
            size = max(self.block_runs, self.block_runs * math.ceil(
                BLOCK_GROWTH * first / self.block_runs))
            size = min(size, self.limit - first)
            yield index, first, size
            first += size
            index += 1

    def what(self):
        name = self.scenario["name"]
        if self.target_halfwidth is None:
            text = f"{name}, {self.runs} runs, seed {self.seed}"
        else:
            text = (f"{name}, to a half-width of {self.target_halfwidth:g} within "
                    f"{self.max_runs} runs, seed {self.seed}")
        return text + (", adaptive proposal" if self.proposal == "adaptive" else "")


def block_seed(seed, index):
    """The batch seed of a staged study's block: the study's for block 0, else a 63-bit one
    drawn from it for the block (the runs of a block are the runs of that seed)."""
    if index == 0:
        return seed
    words = np.random.SeedSequence(seed, spawn_key=(_BLOCK_SPAWN, index)).generate_state(
        2, np.uint32)
    return (int(words[0]) << 31) | (int(words[1]) >> 1)


def read_study(out):
    """study.json of a study folder, checked (its scenario validated again): its document."""
    from ..scenario.schema import ScenarioError, check_samples, validate

    path = Path(out) / "study.json"
    if not Path(out).is_dir():
        raise batch.BatchError(f"--resume {out}: not a risk study folder (no such directory)")
    if not path.exists():
        raise batch.BatchError(f"--resume {out}: no study.json there; nothing to resume")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise batch.BatchError(f"{path}: unreadable ({outputs.os_cause(exc)})") from None
    if isinstance(meta, dict) and meta.get("format") == 1:
        raise batch.BatchError(f"{path}: a study of an earlier version (three arms, format 1); "
                               "allowed: fly it anew with --overwrite")
    if not isinstance(meta, dict) or set(meta) != set(STUDY_KEYS) or \
            meta["format"] != STUDY_FORMAT:
        raise batch.BatchError(f"{path}: not a risk study description; allowed: format "
                               f"{STUDY_FORMAT} with the keys " + ", ".join(STUDY_KEYS))
    seed = meta["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise batch.BatchError(f"{path}: seed is {seed!r}; allowed: an integer >= 0")
    try:
        meta["scenario"] = validate(meta["scenario"])
        check_samples(meta["scenario"], meta["scenario"]["sample"])
    except ScenarioError as exc:
        raise batch.BatchError(f"{path}: its scenario is not valid: {exc}") from None
    why = from_meta(meta).problem()
    if why is not None:
        raise batch.BatchError(f"{path}: {why}")
    return meta


def from_meta(meta):
    return Study(meta["scenario"], meta["seed"], meta["runs"], meta["target_halfwidth"],
                 meta["max_runs"], meta["proposal"], meta["block_runs"])


@dataclass
class _Context:
    """What every arm of a study runs with."""

    out: Path
    claim: object
    workers: int
    backend: str
    scheduler: str | None
    progress: object
    record: object
    report: object


def run_study(study, out, workers=None, backend="processes", scheduler=None, resume=False,
              overwrite=False, progress=None, record=None, report=None):
    """Fly (or finish) the study's arms into ``out`` and write risk.json; returns its
    document. ``record``: (folder, runs, failed) of the runs to record, each arm's in
    folder/ARM (as ``cosim batch --rrd-dir``); ``report(text)``: the study's progress in
    lines. The study claims ``out`` (``folders.claim_folder``, command "risk") for its whole
    run; each arm's batch claims its own folder inside it as a part of the study. Raises
    batch.BatchError (bad input), folders.FolderRefused (a folder another job holds),
    RiskIncomplete, RiskInterrupted or outputs.OutputError."""
    out = Path(out)
    workers = workers or batch.default_workers()
    report = report or _quiet
    why = study.problem()
    if why is not None:
        raise batch.BatchError(why)
    meta = study.meta()
    if resume:
        old = read_study(out)
        if _json(old) != _json(meta):
            raise batch.BatchError(f"--resume {out}: the study there differs; resume it with "
                                   "its own settings")
    first = next(study.blocks())[2] if study.staged else study.runs
    batch.check_fits(study.scenario, first, workers, batch.chunk_size(study.scenario, first))
    batch.check_backend(backend, scheduler)
    job = folders.job_digest(meta)
    with folders.claim_folder(out, "risk", job, study.what(), overwrite=overwrite,
                              resume=resume, resumable=True,
                              flag="--resume" if resume else "--out") as claim, \
            batch.interrupts_raise():
        try:
            if not resume:
                outputs.write_json(out / "study.json", meta)
            report(_start_line(study, out, workers, backend, resume))
            ctx = _Context(out, claim, workers, backend, scheduler, progress, record, report)
            doc = _run_staged(study, ctx) if study.staged else _run_fixed(study, ctx)
            outputs.write_json(out / "risk.json", doc)
            claim.finish()
            return doc
        except batch.Interrupted as exc:  # between the arms' batches (each handles its own)
            for s in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C must not cut this
                signal.signal(s, signal.SIG_IGN)
            raise RiskInterrupted(exc.signum, out, _kept(out)) from None


def _quiet(text):
    pass


def _json(doc):
    return json.loads(json.dumps(outputs._clean(doc)))


def _start_line(study, out, workers, backend, resume):
    verb = "finishing" if resume else "flying"
    arms = ", ".join(ARMS)
    if not study.staged:
        return (f"{verb} {study.what()}: every encounter in {len(ARMS)} arms ({arms}), "
                f"{len(ARMS) * study.runs} closed-loop flights, into {out} on {workers} workers "
                f"({backend}); Ctrl-C keeps what finished (cosim risk --resume {out})")
    goal = (f"until our risk ratio's 95 % CI half-width is at most {study.target_halfwidth:g} "
            f"or {study.max_runs} encounters have flown" if study.target_halfwidth is not None
            else f"{study.runs} encounters")
    return (f"{verb} {study.what()}: {goal}, in blocks of {study.block_runs} runs (later a "
            f"tenth of those flown), each in {len(ARMS)} arms ({arms}), proposal "
            f"{study.proposal}, into {out} on {workers} workers ({backend}); Ctrl-C keeps what "
            f"finished (cosim risk --resume {out})")


# ------------------------------------------------------------------ the two kinds


def _run_fixed(study, ctx):
    cols = {}
    for arm in ARMS:
        cols[arm] = _fly_arm(ctx, study.scenario, study.runs, study.seed, ctx.out / arm, arm,
                             0, ())
    section = {"kind": "fixed", "proposal": "scenario", "runs": study.runs,
               "stopped": {"reason": "runs", "text": f"all {study.runs} encounters flown "
                           f"(--runs {study.runs})"}}
    return risk_summary.summarise(study.scenario, study.seed, section, cols, study.runs,
                                  study.runs)


def block_folder(out, index, arm):
    return Path(out) / "blocks" / f"block-{index:04d}" / arm


def _run_staged(study, ctx):
    drawn = tuple(proposal.adaptable(study.scenario)) if study.proposal == "adaptive" else ()
    # An adaptive study's pilot block fits its proposal and is left out of the ratios: drawn
    # from the scenario's proposal, its encounters weigh several times more than the adapted
    # blocks' and would hold most of the estimate's variance
    pilot = next(study.blocks())[2] if study.proposal == "adaptive" else 0
    parts = {arm: [] for arm in ARMS}
    blocks, stopped, flown = [], None, 0
    for index, first, size in study.blocks():
        scenario, how = _block_proposal(study, index, parts, drawn)
        seed = block_seed(study.seed, index)
        for arm in ARMS:
            parts[arm].append(_fly_arm(ctx, scenario, size, seed, block_folder(ctx.out, index,
                                                                                 arm),
                                       arm, first, drawn))
        flown = first + size
        blocks.append({"block": index, "first_run": first, "runs": size, "seed": seed,
                       "proposal": how})
        check = checkpoint({arm: risk_summary.concatenate(parts[arm]) for arm in ARMS}, first,
                           pilot)
        h, goal = check["halfwidth"], study.target_halfwidth
        ctx.report(_block_line(index, first, size, how, check, goal, flown))
        if not check["block_ok"]:
            stopped = {"reason": "failed", "halfwidth": h, "text": (
                f"stopped after block {index}: none of its {size} runs flew in every arm")}
            break
        if goal is not None and h is not None and h <= goal:
            stopped = {"reason": "target", "halfwidth": h, "text": (
                f"stopped after {flown} encounters ({index + 1} blocks): our risk ratio's 95 % "
                f"CI half-width {h:.4f} <= {goal:g}")}
            break
        if flown >= study.limit:
            if goal is None:
                stopped = {"reason": "runs", "halfwidth": h, "text": (
                    f"all {flown} encounters flown (--runs {study.runs})")}
            else:
                stopped = {"reason": "max_runs", "halfwidth": h, "text": (
                    f"stopped at --max-runs {study.max_runs}: our risk ratio's 95 % CI "
                    + (f"half-width {h:.4f} > {goal:g}" if h is not None else
                       f"half-width not yet read (the rule needs {MIN_NOMINAL_EVENTS} "
                       "unmitigated NMACs)"))}
            break
    cols = {arm: risk_summary.concatenate(parts[arm]) for arm in ARMS}
    section = {"kind": "sequential" if study.target_halfwidth is not None else "fixed",
               "proposal": study.proposal, "target_halfwidth": study.target_halfwidth,
               "max_runs": study.max_runs, "runs": study.runs, "block_runs": study.block_runs,
               "min_nominal_nmacs": MIN_NOMINAL_EVENTS, "flown": flown,
               "pilot_runs": pilot, "blocks": blocks, "stopped": stopped}
    return risk_summary.summarise(study.scenario, study.seed, section, cols, study.limit, flown,
                                  first_in_estimate=pilot)


def _block_proposal(study, index, parts, drawn):
    """The scenario block ``index`` draws from, and its description."""
    if study.proposal == "scenario":
        return study.scenario, {"adapted": False, "why": "the scenario's proposal"}
    if index == 0:
        return study.scenario, {"adapted": False, "why": "the pilot: the scenario's proposal"}
    base = risk_summary.concatenate(parts["unmitigated"])
    mine = risk_summary.concatenate(parts["tracker"])
    common, i, j = np.intersect1d(base["run"], mine["run"], return_indices=True)
    return proposal.fit(study.scenario, {k: base[f"drawn:{k}"][i] for k in drawn},
                        mine["nmac"][j], base["nmac"][i], mine["lowc"][j], base["lowc"][i],
                        base["weight"][i])


def checkpoint(cols, last_first=None, first_in_estimate=0):
    """Our tracker's risk ratio over the runs flown in every arm so far (from
    ``first_in_estimate`` on), the stopping rule's half-width (``stopping_halfwidth``), and
    whether the last block (runs from ``last_first``) has a run flown in every arm."""
    common = cols["unmitigated"]["run"]
    for arm in MITIGATED:
        common = np.intersect1d(common, cols[arm]["run"])
    block_ok = last_first is None or bool(np.any(common >= last_first))
    common = common[common >= first_in_estimate]
    base = cols["unmitigated"]
    i = np.searchsorted(base["run"], common)
    j = np.searchsorted(cols["tracker"]["run"], common)
    n, w = base["nmac"][i], base["weight"][i]
    s = risk_ratio.summaries({"tracker": (cols["tracker"]["nmac"][j], n)}, w)["tracker"]
    return {"summary": s, "halfwidth": None if s is None else stopping_halfwidth(s, n, w),
            "block_ok": block_ok}


def stopping_halfwidth(summary, nominal, weights):
    """The half-width the stopping rule reads: half the 95 % CI of the risk ratio, once
    ``MIN_NOMINAL_EVENTS`` unmitigated NMACs are in (None before, or without an interval).
    Without a mitigated NMAC the bootstrap's interval is [0, 0] whatever the count, so the
    half-width is then at least half the rule of three's upper end, ZERO_EVENTS_HALF / n, with
    n the nominal NMACs' effective count (sum(w n))^2 / sum((w n)^2)."""
    c = summary["counts"]
    lo, hi = summary["ratio"]["ci95"]
    if c["unmitigated_events"] < MIN_NOMINAL_EVENTS or lo is None or hi is None:
        return None
    half = (hi - lo) / 2.0
    if c["mitigated_events"] == 0:
        wn = np.asarray(weights, float) * np.asarray(nominal, bool)
        half = max(half, ZERO_EVENTS_HALF * float(np.sum(wn ** 2)) / float(np.sum(wn)) ** 2)
    return half


def _block_line(index, first, size, how, check, goal, flown):
    s = check["summary"]
    text = (f"block {index} (runs {first}-{first + size - 1}, "
            f"{'adapted proposal' if how.get('adapted') else how['why']}) done, {flown} "
            "encounters: ")
    if s is None and how.get("why", "").startswith("the pilot"):
        return text + "the pilot fits the proposal (it is left out of the ratios)"
    if s is None or s["ratio"]["value"] is None:
        return text + "no unmitigated NMAC yet"
    r, c = s["ratio"], s["counts"]
    lo, hi = r["ci95"]
    text += (f"our risk ratio {r['value']:.3f} [{'n/a' if lo is None else format(lo, '.3f')}, "
             f"{'n/a' if hi is None else format(hi, '.3f')}] on {c['unmitigated_events']} "
             "unmitigated NMACs")
    h = check["halfwidth"]
    if goal is not None:
        text += (f"; half-width {h:.4f} " + ("<=" if h <= goal else ">") + f" {goal:g}"
                 if h is not None else f"; the rule waits for {MIN_NOMINAL_EVENTS} NMACs")
    return text


# ------------------------------------------------------------------ one arm


def _fly_arm(ctx, scenario, runs, seed, folder, arm, first, drawn):
    """Fly, finish or check one arm's batch; returns its columns (``risk_summary.read_arm``).
    A finished arm whose files are missing or damaged is flown again (the same bytes)."""
    holder = folders.read_holder(folder) if folder.is_dir() else None
    complete = holder is not None and holder.state == "complete" and \
        (folder / "metrics.json").exists()
    resume, overwrite = (folder / "batch.json").exists(), False
    if complete:
        why = arm_damage(folder, scenario, runs)
        if why is None:
            return risk_summary.read_arm(folder, first, drawn)
        ctx.report(f"{folder}: {why}; the arm is flown again")
        resume, overwrite = False, True
    try:
        batch.run_batch_to_dir(scenario, runs, seed, folder, ctx.workers, ctx.backend,
                               ctx.scheduler, resume=resume, progress=ctx.progress, arm=arm,
                               within=ctx.claim, overwrite=overwrite,
                               record=_record_spec(ctx.record, arm, first, runs))
    except batch.BatchInterrupted as exc:
        raise RiskInterrupted(exc.signum, ctx.out, _kept(ctx.out)) from None
    except batch.BatchIncomplete as exc:
        raise RiskIncomplete(ctx.out, exc.lost, exc.total) from None
    return risk_summary.read_arm(folder, first, drawn)


def arm_damage(folder, scenario, runs):
    """Why a finished arm's files are not the ones its batch wrote (missing, unreadable,
    holding other counts), or None."""
    folder = Path(folder)
    for name in ("metrics.json", "runs.parquet", "batch.json"):
        if not (folder / name).exists():
            return f"{name} is missing"
    try:
        cols = risk_summary.read_arm(folder)
    except ArmUnreadable as exc:
        return str(exc).replace(f"{folder}/", "")
    ok = len(cols["run"])
    try:
        rows = pq.ParquetFile(folder / "runs.parquet").metadata.num_rows
    except (OSError, ValueError) as exc:
        return f"runs.parquet is unreadable ({exc})"
    k = len(engine.sample_times(scenario))
    if ok and rows != ok * k:
        return f"runs.parquet holds {rows} rows, not {ok} runs of {k} samples"
    if ok + len(cols["failed"]) != runs:
        return f"metrics.json accounts for {ok + len(cols['failed'])} of its {runs} runs"
    return None


def _record_spec(record, arm, first, runs):
    """The RecordSpec of an arm's batch (its runs first .. first + runs - 1), or None."""
    if record is None:
        return None
    folder, chosen, failed = record
    local = frozenset(r - first for r in chosen if first <= r < first + runs)
    if not local and not failed:
        return None
    where = Path(folder) / arm
    targets = () if first == 0 else tuple(
        (r, str(where / f"run-{first + r:06d}.rrd")) for r in range(runs))
    return batch.RecordSpec(str(where), local, bool(failed), targets)


def _kept(out):
    parts = []
    arms = [(arm, out / arm) for arm in ARMS]
    blocks = sorted((out / "blocks").glob("block-*")) if (out / "blocks").is_dir() else []
    if blocks:
        done = [b for b in blocks if all((b / arm / "metrics.json").exists() for arm in ARMS)]
        if done:
            parts.append(f"{len(done)} complete block(s)")
        arms = [(f"{b.name} {arm}", b / arm) for b in blocks if b not in done for arm in ARMS]
    for name, folder in arms:
        if (folder / "metrics.json").exists():
            parts.append(f"{name} complete")
        elif (folder / "batch.json").exists():
            try:
                done = len(batch.finished_parts(folder))
                total = len(batch.plan_of(batch.read_batch_meta(folder)))
                parts.append(f"{name} {done} of {total} chunks")
            except batch.BatchError:
                parts.append(f"{name} started")
    return ", ".join(parts) or "nothing"
