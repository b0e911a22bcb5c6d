"""The README's command blocks work as written: every command of every ```sh block is run
here (a quick variant of a long one: fewer runs, the thesis's --quick, the viewer replaced by
``rerun rrd verify`` of the same file) or is covered by a named test, and the ```python block
runs. A new command that fits neither fails ``test_every_command_is_run_or_covered``."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEST_COMMAND = "python -m venv v && v/bin/pip install -e '.[dev]' && v/bin/python -m pytest -q"

# Commands a test elsewhere runs for real; the test named must exist.
COVERED = {
    "python -m venv v": "tests/test_install.py::test_the_built_wheel_runs_jsbsim_and_the_"
                        "regression_suite (a fresh venv) and .ci/run",
    "v/bin/pip install -e .": "tests/test_install.py::test_the_built_wheel_runs_jsbsim_and_the_"
                              "regression_suite (the package with its dependencies)",
    "v/bin/pip install -e '.[dev]'": "tests/test_readme.py::test_ci_runs_the_readme_test_command",
    "v/bin/python -m pytest -q": "tests/test_readme.py::test_ci_runs_the_readme_test_command",
    "cosim regress": "tests/test_regression.py::test_tracker_metrics_have_not_got_worse (the "
                     "whole suite, as cosim regress runs it) and tests/test_install.py (cosim "
                     "regress --case from the wheel)",
    "python scripts/reproduce_thesis.py --out out/thesis":
        "tests/cosim/test_thesis_reproduction.py::test_quick_reproduction_writes_report_"
        "figures_and_verdicts (--quick)",
}


def sh_blocks(text=None):
    """The ```sh blocks of the README, each a list of commands: continuation lines joined,
    comments dropped, ``&&`` chains split."""
    text = README.read_text() if text is None else text
    blocks = []
    for body in re.findall(r"^```sh\n(.*?)^```", text, re.M | re.S):
        body = re.sub(r"\\\n\s*", " ", body)
        commands = []
        for line in body.splitlines():
            line = line.split(" #")[0].strip() if not line.strip().startswith("#") else ""
            commands += [c.strip() for c in line.split("&&") if c.strip()]
        blocks.append(commands)
    return blocks


def quick(command):
    """The command as the test runs it: fewer runs (enough for the runs it records), the
    optional [--flags] given, a v/bin/ prefix dropped (this interpreter is the venv's)."""
    command = command.replace("v/bin/cosim ", "cosim ")
    command = re.sub(r"\[(--[^\]]+)\]", r"\1", command)
    recorded = [int(x) for x in re.findall(r"\d+", (re.findall(r"--rrd-runs (\S+)", command)
                                                      or [""])[0])]
    return re.sub(r"--runs \d+", f"--runs {max([2] + [r + 1 for r in recorded])}", command)


def test_every_command_is_run_or_covered():
    commands = [c for block in sh_blocks() for c in block]
    assert len(commands) >= 20, commands  # the blocks were found
    for command in commands:
        argv = shlex.split(command)
        runnable = argv[0] in ("cosim", "v/bin/cosim", "rerun") or (
            argv[0] == "python" and argv[1].startswith("scripts/"))
        assert command in COVERED or runnable, f"{command!r}: run it in test_readme_block or " \
                                                "name the test that covers it in COVERED"
    for node in COVERED.values():
        path, func = node.split(" ")[0].split("::")
        assert re.search(rf"^def {func}\(", (ROOT / path).read_text(), re.M), node


def test_ci_runs_the_readme_test_command():
    """.ci/run's command is the README's test command, character for character; the test
    suite it runs is this one."""
    assert TEST_COMMAND in [c for c in re.findall(r"^```sh\n(.*?)\n```", README.read_text(),
                                                  re.M | re.S)]
    lines = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
             if line and not line.startswith("#")]
    assert lines[-1] == TEST_COMMAND
    assert "v/" in (ROOT / ".gitignore").read_text().splitlines()


def run_command(command, cwd, capsys):
    argv = shlex.split(quick(command))
    if argv[0] == "cosim":
        try:
            code = main(argv[1:])
        except SystemExit as exc:  # --version, --help
            code = exc.code
        out = capsys.readouterr().out
    elif argv[0] == "rerun":  # the viewer: the same binary loads the file headless instead
        res = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify",
                              *argv[1:]], cwd=cwd, capture_output=True, text=True, timeout=300)
        code, out = res.returncode, res.stdout + res.stderr
    else:
        res = subprocess.run([sys.executable, str(ROOT / argv[1]), *argv[2:]], cwd=cwd,
                             capture_output=True, text=True, timeout=900)
        code, out = res.returncode, res.stdout + res.stderr
    assert code == 0, f"{command!r} ({quick(command)!r}): exit {code}\n{out}"
    return out


BLOCKS = sh_blocks()


@pytest.mark.parametrize("block", BLOCKS, ids=[b[0].split(" --")[0] for b in BLOCKS])
def test_readme_block(block, tmp_path, monkeypatch, capsys):
    from tests.cosim.test_cli_track import hand_written_record

    monkeypatch.chdir(tmp_path)
    if any("flight.csv" in c for c in block):
        hand_written_record(tmp_path / "flight.csv")
    ran = 0
    for command in block:
        if command in COVERED:
            continue
        run_command(command, tmp_path, capsys)
        ran += 1
    if block[0].startswith("cosim list"):
        assert (tmp_path / "out" / "run1" / "summary.json").exists()
        assert (tmp_path / "out" / "B" / "metrics.json").exists()
        assert json.loads((tmp_path / "out" / "B" / "metrics.json").read_text())["filter"] == "imm"
    if any("reliability_diagram" in c for c in block):
        assert (tmp_path / "out" / "C" / "reliability.png").exists()
    if any("--rrd-runs 0,5,7" in c for c in block):
        assert {"run-000000.rrd", "run-000005.rrd", "run-000007.rrd"} <= {
            p.name for p in (tmp_path / "out" / "A" / "rrd").iterdir()}
    assert ran or all(c in COVERED for c in block)


def test_readme_python_block(tmp_path, monkeypatch):
    from tests.cosim.test_cli_track import hand_written_record

    blocks = re.findall(r"^```python\n(.*?)^```", README.read_text(), re.M | re.S)
    (code,) = [b for b in blocks if "track_record" in b]
    monkeypatch.chdir(tmp_path)
    hand_written_record(tmp_path / "flight.csv")
    scope = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102 - the README's own example
    result = scope["result"]
    assert result.live[0].any() and result.z.shape[-1] == 6
    assert scope["imm"].model_probabilities.shape[-1] > 1
    assert os.listdir(tmp_path) == ["flight.csv"]


def python_block(needle):
    (code,) = [b for b in re.findall(r"^```python\n(.*?)^```", README.read_text(), re.M | re.S)
               if needle in b]
    return code


def run_as_script(code, tmp_path, replacements):
    """A README block, with quick replacements (each must apply), run as a script in its own
    process, as a user saves and runs it: ``__main__`` guard and all."""
    for old, new in replacements:
        assert old in code, old
        code = code.replace(old, new)
    script = tmp_path / "example.py"
    script.write_text(code)
    res = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr[-3000:]
    return res.stdout


def test_readme_particle_reference_block(tmp_path):
    """The particle reference's example as a script, on 2 runs and 100 particles instead of
    200 and 1000 (its workers are processes: without the guard, BrokenProcessPool)."""
    code = python_block("reference_runs")
    assert 'if __name__ == "__main__":' in code
    run_as_script(code + "    print(ref.z_mean.shape)\n", tmp_path,
                  [("200, seed=1", "2, seed=1"), ("n_particles=1000", "n_particles=100")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["example.py"]


def test_readme_api_block(tmp_path):
    """The API's example as a script: a run, its record tracked, a batch and a risk study (a
    kinematic one with avoidance, 2 runs, instead of daa-risk's 20)."""
    code = python_block("from cosim import api")
    assert 'if __name__ == "__main__":' in code
    out = run_as_script(code, tmp_path, [
        ("runs=30, seed=1", "runs=3, seed=1"),
        ('api.risk("daa-risk", runs=20, seed=1)',
         "api.risk(\"thesis-C\", runs=2, seed=1, overrides=['daa.avoid=\"turn\"', "
         "'duration_s=22'])")])
    lines = out.splitlines()
    assert len(lines) == 4, out
    assert abs(float(lines[0])) < 0.1 and 0.5 < float(lines[1]) < 5.0  # rrel at 10 s, NIS
    rmse, rows, facts = lines[2].split()
    assert float(rmse) < 0.2 and int(rows) == 3 * 251 and int(facts) == 3
    assert lines[3].startswith("{") and lines[3].endswith(" 2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["example.py"]  # nothing left


def test_the_quick_start_lines_run_in_order(tmp_path, monkeypatch, capsys):
    """The quick start's commands after the install, as a newcomer types them: the run writes
    the record its cosim track line reads (there was no flight.csv to track)."""
    text = README.read_text()
    quick_start = text[text.index("## Quick start"):text.index("## The `cosim` command")]
    commands = [c for c in re.findall(r"`((?:cosim|rerun) [^`]+)`", quick_start)
                if not c.startswith("cosim batch")  # the main job: test_readme_block's
                and "--web-viewer" not in c]  # a browser's viewer (the file: rerun's verify)
    assert any(c.startswith("cosim track out/run1/record.parquet") for c in commands), commands
    monkeypatch.chdir(tmp_path)
    for command in commands:
        run_command(command, tmp_path, capsys)
    assert (tmp_path / "out" / "track" / "track.parquet").exists()
    summary = json.loads((tmp_path / "out" / "track" / "summary.json").read_text())
    assert summary["record"] == "out/run1/record.parquet" and summary["bearings"] > 100
    assert summary["nis_consistent"]  # tracked with the settings of the world it came from


def test_the_one_process_flag_the_readme_names_works():
    """The README's way to run the suite in one process works with the project's pytest
    options (``-p no:xdist`` does not: they name xdist's -n, and pytest exits 4)."""
    (flag,) = re.findall(r"`([^`]+)` runs it in one process", README.read_text())
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", *shlex.split(flag),
                          "tests/tracker/test_msc.py"], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0 and " passed" in res.stdout, res.stdout[-2000:] + res.stderr
    assert "created: " not in res.stdout  # no xdist workers


def test_the_layout_tables_name_every_module():
    """README's Layout and docs/design.md's package table name every module of tracker/ and
    cosim/ (tracker/mixture.py and tracker/prior.py, the product's own, were missing)."""
    layout = README.read_text()
    layout = layout[layout.index("## Layout"):layout.index("## Conventions")]
    design = (ROOT / "docs" / "design.md").read_text()
    design = design[design.index("| package | what lives there"):design.index("Rules the code")]
    for path in sorted([*(ROOT / "tracker").glob("*.py"), *(ROOT / "cosim").rglob("*.py")]):
        if path.name == "__init__.py":
            continue
        stem = path.stem
        for name, text in (("README.md", layout), ("docs/design.md", design)):
            assert re.search(rf"`([\w/]*/)?{stem}(\.py)?`", text), f"{path.relative_to(ROOT)} " \
                                                                    f"is not in {name}'s layout"
