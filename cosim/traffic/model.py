"""MIT Lincoln Laboratory's encounter models: the ASCII parameter file, read and written.

A parameter file (em-model-manned-bayes, ``model/*.txt``; read there by ``em_read.m``) holds
two Bayesian networks and how to turn their bins into numbers, in sections headed ``# NAME``:

- ``labels_initial``: the initial network's variables, quoted and comma-separated;
- ``G_initial``: its graph, one row per variable (``G[i, j] = 1``: i is a parent of j);
- ``r_initial``: each variable's number of bins (its cardinality);
- ``N_initial``: the counts, one line: per variable in label order, per parent configuration
  (the first parent's bin varying fastest), the counts of its r bins;
- ``labels_transition``, ``G_transition``, ``r_transition``, ``N_transition``: the same for the
  transition network, whose labels are the initial variables followed by the dynamic ones at
  the next second ("\\dot v(t+1)" beside "\\dot v(t)"); counts are stored only for those;
- ``boundaries``: one line per initial variable, its bin edges (``*``: a category, no edges);
- ``resample_rates``: per initial variable, the probability per second that a value is drawn
  anew within its bin (0: never).

``read_model`` checks every section against the others and raises ``ModelFileError`` (a
``ScenarioError``: bad input) with one line naming the file, the section and what is wrong.
``write_model`` writes the same format (a model read and written gives the same model).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..scenario import ScenarioError

SECTIONS = ("labels_initial", "G_initial", "r_initial", "N_initial", "labels_transition",
            "G_transition", "r_transition", "N_transition", "boundaries", "resample_rates")


class ModelFileError(ScenarioError):
    """A parameter file that cannot be read; the message names the file, section and fault."""


@dataclass(frozen=True)
class Network:
    """One Bayesian network over discrete variables (bins numbered from 0).

    ``graph[i, j]``: variable i is a parent of j. ``counts[i]``: (r_i, q_i) counts of i's bins
    per configuration of its parents (q_i = the product of their cardinalities, the first
    parent's bin varying fastest), or None for a variable the network holds no table for (the
    transition network's variables at t)."""

    labels: tuple
    graph: np.ndarray
    cardinality: np.ndarray
    counts: tuple

    @property
    def n(self):
        return len(self.labels)

    def parents(self, i):
        return np.flatnonzero(self.graph[:, i])

    def strides(self, i):
        """Column index = sum over the parents (ascending) of bin * stride (as asub2ind)."""
        r = self.cardinality[self.parents(i)]
        return np.concatenate([[1], np.cumprod(r[:-1])]).astype(np.int64) if r.size else \
            np.zeros(0, np.int64)

    def order(self):
        """A topological order: parents first, the lowest index first among the ready ones."""
        return topological_order(self.graph)


@dataclass(frozen=True)
class EncounterModel:
    """A parameter file's content. ``temporal_map``: pairs (index at t, index at t+1) in the
    transition network; ``boundaries[i]``: the bin edges of initial variable i, or None for a
    category; ``zero_bins[i]``: the bin that straddles 0 (its values are exactly 0), or None."""

    initial: Network
    transition: Network
    boundaries: tuple
    resample_rates: np.ndarray
    temporal_map: tuple
    zero_bins: tuple
    source: str = ""

    def index(self, label):
        """The initial network's index of a variable ('L', 'v', '\\dot h', ...)."""
        try:
            return self.initial.labels.index(label)
        except ValueError:
            raise ModelFileError(f"{self.source}: labels_initial: no variable {label!r}; it has "
                                 + ", ".join(self.initial.labels)) from None

    def dynamic(self):
        """[(i_t, i_next)] of the dynamic variables (transition-network indices; i_t is also
        the variable's index in the initial network)."""
        return list(self.temporal_map)


def topological_order(graph):
    graph = np.asarray(graph, bool)
    n = len(graph)
    indegree = graph.sum(axis=0).astype(int)
    done, order = np.zeros(n, bool), []
    while len(order) < n:
        ready = [j for j in range(n) if not done[j] and indegree[j] == 0]
        if not ready:
            return None
        j = ready[0]
        done[j] = True
        order.append(j)
        indegree -= graph[j].astype(int)
    return tuple(order)


def zero_bin(edges):
    """The bin (0-based) whose edges straddle 0, as em_read's extract_zero_bins finds it."""
    if edges is None or len(edges) <= 2:
        return None
    z = None
    for j in range(1, len(edges)):
        if edges[j - 1] < 0 < edges[j]:
            z = j - 1
    return z


# ------------------------------------------------------------------------------------ reading

def read_model(path):
    """The EncounterModel of a parameter file; ModelFileError for one that cannot be used."""
    path = Path(path)
    name = str(path)
    if not path.exists():
        raise ModelFileError(f"{name}: no such file")
    if not path.is_file():
        raise ModelFileError(f"{name}: not a regular file; allowed: an encounter model "
                             "parameter file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{name}: not text ({exc.reason} at byte {exc.start}); allowed: "
                             "an encounter model parameter file") from None
    except OSError as exc:
        raise ModelFileError(f"{name}: cannot read ({exc.strerror or exc})") from None
    return parse_model(text, name)


def parse_model(text, name="<model>"):
    sections = _sections(text, name)
    labels_i = _labels(sections, "labels_initial", name)
    n = len(labels_i)
    graph_i = _graph(sections, "G_initial", n, name)
    card_i = _cardinality(sections, "r_initial", n, name)
    counts_i = _counts(sections, "N_initial", graph_i, card_i, range(n), name)
    initial = Network(labels_i, graph_i, card_i, counts_i)

    labels_t = _labels(sections, "labels_transition", name)
    nt = len(labels_t)
    if tuple(x.removesuffix("(t)").rstrip() for x in labels_t[:n]) != labels_i:
        raise ModelFileError(f"{name}: labels_transition: starts {list(labels_t[:n])}; allowed: "
                             f"the initial variables first ({list(labels_i)})")
    graph_t = _graph(sections, "G_transition", nt, name)
    card_t = _cardinality(sections, "r_transition", nt, name)
    if not np.array_equal(card_t[:n], card_i):
        raise ModelFileError(f"{name}: r_transition: {card_t[:n].tolist()} for the initial "
                             f"variables; allowed: r_initial's {card_i.tolist()}")
    temporal = _temporal_map(labels_t, name)
    dyn_next = [b for _, b in temporal]
    if sorted(dyn_next) != list(range(n, nt)):
        raise ModelFileError(f"{name}: labels_transition: the variables after the initial ones "
                             "must each be a '(t+1)' of a '(t)' variable; found "
                             f"{list(labels_t[n:])}")
    for a, b in temporal:
        if card_t[a] != card_t[b]:
            raise ModelFileError(f"{name}: r_transition: {labels_t[a]} has {card_t[a]} bins and "
                                 f"{labels_t[b]} {card_t[b]}; allowed: the same")
        if graph_t[b].any():
            raise ModelFileError(f"{name}: G_transition: {labels_t[b]} is a parent; allowed: no "
                                 "children of a variable at t+1")
    counts_t = _counts(sections, "N_transition", graph_t, card_t, range(n, nt), name)
    transition = Network(labels_t, graph_t, card_t, counts_t)

    boundaries = _boundaries(sections, labels_i, card_i, name)
    rates = _numbers(sections, "resample_rates", name, n)
    if np.any(rates < 0) or np.any(rates > 1):
        raise ModelFileError(f"{name}: resample_rates: {rates.tolist()}; allowed: "
                             "probabilities per second in [0, 1]")
    return EncounterModel(initial, transition, tuple(boundaries), rates, tuple(temporal),
                          tuple(zero_bin(b) for b in boundaries), name)


def _sections(text, name):
    sections, current = {}, None
    for number, line in enumerate(text.replace("\r\n", "\n").split("\n"), start=1):
        if line.startswith("#"):
            current = line[1:].strip()
            if current not in SECTIONS:
                raise ModelFileError(f"{name}: line {number}: unknown section '# {current}'; "
                                     "allowed: " + ", ".join(SECTIONS))
            if current in sections:
                raise ModelFileError(f"{name}: line {number}: '# {current}' appears twice")
            sections[current] = []
        elif current is None:
            if line.strip():
                raise ModelFileError(f"{name}: line {number}: text before the first section; "
                                     "allowed: a file that starts with '# labels_initial'")
        else:
            sections[current].append((number, line))
    for s in SECTIONS:
        if s not in sections:
            raise ModelFileError(f"{name}: no '# {s}' section; a parameter file has "
                                 + ", ".join(SECTIONS))
    for lines in sections.values():  # trailing blank lines belong to no row
        while lines and not lines[-1][1].strip():
            lines.pop()
    return sections


def _rows(sections, section, name, count):
    rows = sections[section]
    if len(rows) < count:
        raise ModelFileError(f"{name}: {section}: {len(rows)} lines; allowed: {count}")
    if len(rows) > count:
        extra = rows[count][0]
        raise ModelFileError(f"{name}: line {extra}: {section} has more than its {count} "
                             f"line{'s' if count > 1 else ''}")
    return rows


def _labels(sections, section, name):
    ((number, line),) = _rows(sections, section, name, 1)
    parts = [p.strip() for p in line.split(",")]
    labels = []
    for p in parts:
        m = re.fullmatch(r'"([^"]*)"', p)
        if not m or not m.group(1):
            raise ModelFileError(f"{name}: line {number}: {section}: {p!r} is not a quoted "
                                 "label; allowed: \"A\", \"B\", ...")
        labels.append(m.group(1))
    if len(set(labels)) != len(labels):
        raise ModelFileError(f"{name}: line {number}: {section}: a label appears twice")
    return tuple(labels)


def _floats(section, number, line, name):
    try:
        values = np.array([float(x) for x in line.split()], float)
    except ValueError:
        bad = next(x for x in line.split() if not _is_float(x))
        raise ModelFileError(f"{name}: line {number}: {section}: {bad!r} is not a number") \
            from None
    if not np.all(np.isfinite(values)):
        raise ModelFileError(f"{name}: line {number}: {section}: a value is not finite")
    return values


def _is_float(x):
    try:
        float(x)
        return True
    except ValueError:
        return False


def _numbers(sections, section, name, count=None):
    ((number, line),) = _rows(sections, section, name, 1)
    values = _floats(section, number, line, name)
    if count is not None and len(values) != count:
        raise ModelFileError(f"{name}: line {number}: {section}: {len(values)} values; "
                             f"allowed: {count} (one per variable)")
    return values


def _graph(sections, section, n, name):
    rows = _rows(sections, section, name, n)
    g = np.zeros((n, n), bool)
    for i, (number, line) in enumerate(rows):
        values = _floats(section, number, line, name)
        if len(values) != n or not np.all((values == 0) | (values == 1)):
            raise ModelFileError(f"{name}: line {number}: {section}: row {i + 1} is "
                                 f"{line.strip()!r}; allowed: {n} zeros and ones")
        g[i] = values == 1
    if np.any(np.diag(g)):
        raise ModelFileError(f"{name}: {section}: a variable is its own parent")
    if topological_order(g) is None:
        raise ModelFileError(f"{name}: {section}: the graph has a cycle; allowed: a directed "
                             "acyclic graph")
    return g


def _cardinality(sections, section, n, name):
    values = _numbers(sections, section, name, n)
    if np.any(values < 1) or np.any(values != np.round(values)):
        raise ModelFileError(f"{name}: {section}: {values.tolist()}; allowed: integers >= 1")
    return values.astype(np.int64)


def _counts(sections, section, graph, card, variables, name):
    ((number, line),) = _rows(sections, section, name, 1)
    values = _floats(section, number, line, name)
    if np.any(values < 0):
        raise ModelFileError(f"{name}: line {number}: {section}: a count is negative")
    sizes = {i: int(card[i]) * int(np.prod(card[np.flatnonzero(graph[:, i])])) for i in
             variables}
    need = sum(sizes.values())
    if len(values) != need:
        raise ModelFileError(f"{name}: line {number}: {section}: {len(values)} counts; the graph "
                             f"and cardinalities need {need}")
    out, offset = [None] * len(card), 0
    for i in variables:
        r = int(card[i])
        block = values[offset:offset + sizes[i]]
        out[i] = block.reshape(-1, r).T.copy()  # (r, q): column j holds one configuration
        offset += sizes[i]
    return tuple(out)


def _temporal_map(labels, name):
    pairs = []
    for a, label in enumerate(labels):
        if label.endswith("(t)"):
            stem = label[:-3]
            nxt = [b for b, x in enumerate(labels) if x == stem + "(t+1)"]
            if len(nxt) != 1:
                raise ModelFileError(f"{name}: labels_transition: {label!r} has no "
                                     f"{stem + '(t+1)'!r}")
            pairs.append((a, nxt[0]))
    if not pairs:
        raise ModelFileError(f"{name}: labels_transition: no dynamic variable (a label ending "
                             "in '(t)' with its '(t+1)')")
    return pairs


def _boundaries(sections, labels, card, name):
    rows = _rows(sections, "boundaries", name, len(labels))
    out = []
    for i, (number, line) in enumerate(rows):
        if line.strip() == "*":
            out.append(None)
            continue
        edges = _floats("boundaries", number, line, name)
        if len(edges) != card[i] + 1 or np.any(np.diff(edges) <= 0):
            raise ModelFileError(f"{name}: line {number}: boundaries of {labels[i]}: "
                                 f"{line.strip()!r}; allowed: '*' or {card[i] + 1} increasing "
                                 "edges (one more than its bins)")
        out.append(edges)
    return out


# ------------------------------------------------------------------------------------ writing

def model_text(model: EncounterModel) -> str:
    """The parameter file of a model, in the format ``read_model`` reads."""
    out = []

    def network(net, suffix, variables):
        out.append(f"# labels_{suffix}")
        out.append(", ".join(f'"{x}"' for x in net.labels) + " ")
        out.append(f"# G_{suffix}")
        out.extend(" ".join(str(int(v)) for v in row) + " " for row in net.graph)
        out.append(f"# r_{suffix}")
        out.append(" ".join(str(int(v)) for v in net.cardinality) + " ")
        out.append(f"# N_{suffix}")
        out.append(" ".join(_num(v) for i in variables for v in net.counts[i].T.ravel()) + " ")

    network(model.initial, "initial", range(model.initial.n))
    network(model.transition, "transition", range(model.initial.n, model.transition.n))
    out.append("# boundaries")
    out.extend("* " if b is None else " ".join(_num(v) for v in b) + " "
               for b in model.boundaries)
    out.append("# resample_rates")
    out.append(" ".join(_num(v) for v in model.resample_rates) + " ")
    return "\n".join(out) + "\n"


def _num(v):
    v = float(v)
    return str(int(v)) if v == math.floor(v) and abs(v) < 2 ** 53 else repr(v)


def write_model(model: EncounterModel, path):
    Path(path).write_text(model_text(model), encoding="utf-8")
