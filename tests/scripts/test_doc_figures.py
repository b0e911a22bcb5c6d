"""scripts/doc_figures.py: the docs' quick figures re-made at their documented size hold, and
a doc whose number moved is named with its doc value and the new one (exit 1)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "doc_figures.py"


def doc_figures(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=1800)


def copy_docs(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs",
                    ignore=shutil.ignore_patterns("*.png", "*-figures"))
    return tmp_path


def set_figure(path: Path, name: str, old: str, new: str):
    text = path.read_text()
    marked = f"<!-- fig:{name} -->{old}<!-- /fig -->"
    assert marked in text, (path, marked)
    path.write_text(text.replace(marked, f"<!-- fig:{name} -->{new}<!-- /fig -->", 1))


def test_the_registry_and_the_docs_markers_agree():
    """Every figure is marked where the registry says, every marker is registered, and every
    slow figure has its source's date-and-commit stamp beside it in the same file."""
    res = doc_figures("--list")
    assert res.returncode == 0, res.stderr
    assert "daa-random-rrel-10s [slow]" in res.stdout
    assert "thesis-A-30-rrel-5s [quick]" in res.stdout
    assert "from: cosim batch daa-random --runs 200 --seed 1" in res.stdout


def test_the_quick_figures_hold_and_a_moved_one_is_named(tmp_path):
    """The quick figures (the defaults, the README's quick start `cosim batch thesis-A --runs
    30 --seed 1`) re-made at their documented size: on a copy of the docs with one run-made
    number changed, exactly that figure is named, with the doc's value and the new one."""
    root = copy_docs(tmp_path)
    design = root / "docs" / "design.md"
    doc_value = next(line for line in design.read_text().splitlines()
                     if "fig:thesis-A-30-rrel-5s" in line).split(
        "<!-- fig:thesis-A-30-rrel-5s -->")[1].split("<!-- /fig -->")[0]
    set_figure(design, "thesis-A-30-rrel-5s", doc_value, "0.999")
    res = doc_figures("--check", "--quick", "--root", root)
    assert res.returncode == 1, res.stdout + res.stderr
    moved = [line for line in res.stdout.splitlines() if " moved (" in line]
    assert moved == [f"thesis-A-30-rrel-5s moved (docs/design.md:"
                     f"{moved[0].split(':')[1].split(')')[0]}): doc '0.999', "
                     f"now '{doc_value}'"], res.stdout
    assert "figures checked, 1 moved" in res.stdout


def test_a_moved_default_is_named_and_write_puts_it_back(tmp_path):
    """The alert threshold quoted in README and daa.md comes from the scenario defaults: a
    copy saying 0.5 fails naming the figure and every place, --write restores the default's."""
    root = copy_docs(tmp_path)
    for path in (root / "README.md", root / "docs" / "daa.md"):
        set_figure(path, "daa-alert-probability", "0.3", "0.5")
    res = doc_figures("--check", "--only", "daa-alert-probability", "--root", root)
    assert res.returncode == 1
    assert "daa-alert-probability moved (README.md:" in res.stdout
    assert "daa-alert-probability moved (docs/daa.md:" in res.stdout
    assert "doc '0.5', now '0.3'" in res.stdout
    res = doc_figures("--write", "--only", "daa-alert-probability", "--root", root)
    assert res.returncode == 0, res.stderr
    assert (root / "README.md").read_text() == (ROOT / "README.md").read_text()
    res = doc_figures("--check", "--only", "daa-alert-probability", "--root", root)
    assert res.returncode == 0, res.stdout


def test_a_slow_figure_without_its_stamp_or_an_unknown_marker_is_refused(tmp_path):
    root = copy_docs(tmp_path)
    readme = root / "README.md"
    text = readme.read_text()
    readme.write_text(text.replace("<!-- stamp:thesis-C-200 -->", "<!-- stamp:other -->"))
    res = doc_figures("--list", "--root", root)
    assert res.returncode == 2
    assert "README.md: slow figure thesis-C-200-lead without its <!-- stamp:thesis-C-200 -->" \
        in res.stderr
    readme.write_text(text + "\nsee <!-- fig:no-such-figure -->1<!-- /fig -->\n")
    res = doc_figures("--list", "--root", root)
    assert res.returncode == 2
    assert "marker fig:no-such-figure is not a registered figure" in res.stderr
    # a marker opening a line would make markdown show that line raw
    marker = "<!-- fig:thesis-A-200-recorded -->"
    readme.write_text(text.replace(f"records {marker}", f"records\n{marker}"))
    res = doc_figures("--list", "--root", root)
    assert res.returncode == 2
    assert "README.md:" in res.stderr and "a marker opens the line" in res.stderr
