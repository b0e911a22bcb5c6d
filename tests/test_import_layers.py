"""The package's layers, read from the source: every import statement of every module (those
inside functions too, where a circle hides) is resolved and held against the stage order.

``cosim``'s stages, lowest first: scenario, traffic, truth, sensing, io, run, and on top the
commands (cli, its console script and API, regress and thesis). A stage imports only its own and
lower stages. ``io`` (files, tables and recordings) sits below ``run``: a batch writes its
parts, tables and recordings through it, and a recording reads the results it is given by
their attributes, never by importing the code that made them. ``tracker`` imports none of
``cosim``, ``jsbsim`` or ``rerun``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("scenario", "traffic", "truth", "sensing", "io", "run", "commands")
# the top: may import any stage
COMMANDS = {"cli", "command", "api", "regress", "thesis", "__init__", "__main__"}
TRACKER_NEVER = ("cosim", "jsbsim", "rerun")


def module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path, text=None):
    """(line, absolute module name) of every import in ``path`` (or in ``text`` as if it were
    that module's source), relative ones resolved."""
    tree = ast.parse(path.read_text() if text is None else text, filename=str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(
        ".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module
            if node.level and not node.module:  # "from . import a, b": each a module
                out += [(node.lineno, f"{prefix}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, prefix))
    return out


def stage(module):
    """The stage of a ``cosim`` module, by its first folder or file under ``cosim``."""
    parts = module.split(".")
    if len(parts) == 1:
        return "commands"
    top = parts[1]
    if top in COMMANDS:
        return "commands"
    if top not in STAGES:
        raise AssertionError(f"{module}: not in a stage; add its folder to STAGES")
    return top


def sources(package):
    return sorted((ROOT / package).rglob("*.py"))


def upward_imports():
    found = []
    for path in sources("cosim"):
        mine = stage(module_name(path))
        for line, target in imports(path):
            if not target.startswith("cosim.") and target != "cosim":
                continue
            theirs = stage(target)
            if STAGES.index(theirs) > STAGES.index(mine):
                found.append(f"{path.relative_to(ROOT)}:{line} ({mine}) imports {target} "
                             f"({theirs})")
    return found


def test_no_cosim_stage_imports_a_higher_one():
    assert upward_imports() == []


def test_io_imports_nothing_of_run():
    found = [f"{p.relative_to(ROOT)}:{line} imports {t}" for p in sources("cosim/io")
             for line, t in imports(p) if t == "cosim.run" or t.startswith("cosim.run.")]
    assert found == []


def test_tracker_imports_no_cosim_jsbsim_or_rerun():
    found = [f"{p.relative_to(ROOT)}:{line} imports {t}" for p in sources("tracker")
             for line, t in imports(p) if t.split(".")[0] in TRACKER_NEVER]
    assert found == []


def import_graph(package):
    """{module: the package's modules it imports} (an import of a name resolves to the module
    that holds it)."""
    paths = {module_name(p): p for p in sources(package)}
    graph = {}
    for name, path in paths.items():
        targets = set()
        for _, target in imports(path):
            while target and target not in paths:
                target = target.rpartition(".")[0]
            if target and target != name and target != package:
                targets.add(target)
        graph[name] = targets
    return graph


def circles(graph):
    """The import circles of ``graph``: each strongly connected set of two or more modules."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.mark.parametrize("package", ["cosim", "tracker"])
def test_no_two_modules_import_each_other(package):
    """No circle, direct or through others, and none hidden in a function's import: each
    module's helpers live below it (a run's failure text in ``run.errors``, the planned
    heading in ``truth.maneuvers``, the recording's sends in ``io.rerun_sends``)."""
    assert circles(import_graph(package)) == []


@pytest.mark.parametrize("text, module, expected", [
    ("from ..run.closed_loop import planned_heading", "cosim/io/avoid_recording.py",
     "cosim.run.closed_loop"),
    ("from . import outputs", "cosim/io/recording.py", "cosim.io.outputs"),
    ("from .. import cli", "cosim/run/batch.py", "cosim.cli"),
    ("import cosim.run.engine", "cosim/truth/cpa.py", "cosim.run.engine"),
])
def test_the_walk_resolves_relative_imports_inside_functions(text, module, expected):
    """The reader of imports itself: an import inside a function, relative or absolute,
    resolves to the absolute name the layer check compares, and that import would be upward
    where it is."""
    path = ROOT / module
    found = imports(path, f"def f():\n    {text}\n")
    assert found == [(2, expected)]
    assert STAGES.index(stage(expected)) > STAGES.index(stage(module_name(path))) or \
        expected == "cosim.io.outputs"
