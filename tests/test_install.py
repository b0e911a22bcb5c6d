"""A plain install works: the built wheel, installed with its dependencies into a fresh
virtual environment that sees nothing of this interpreter's packages, runs a JSBSim encounter
and the regression suite from a folder outside the source tree.

The wheel is built from a copy of the source (so the tree gets no build/ or egg-info) and
installed as a user installs it: pip resolves its dependencies from the package index (about
45 s here, measured; pip's cache makes it cheaper where it keeps one). The venv has no system
site-packages, so a dependency missing from pyproject.toml fails here, whatever the test's own
interpreter has; the test checks that the package imported is the wheel's.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# v/ is the README's venv (and .venv, venv the usual others): not source
SKIP = shutil.ignore_patterns(".git", "__pycache__", "*.egg-info", "build", "dist", "out",
                              ".pytest_cache", ".ruff_cache", "*.rrd", "*.parquet", "v", ".venv",
                              "venv")


def run(cmd, cwd, env=None):
    out = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=900)
    assert out.returncode == 0, f"{cmd}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


def test_the_built_wheel_runs_jsbsim_and_the_regression_suite(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    dist = tmp_path / "dist"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, src], tmp_path)
    (wheel,) = dist.glob("uav_cosim-*.whl")

    env_dir = tmp_path / "env"
    venv.create(env_dir, with_pip=False, system_site_packages=False, symlinks=os.name != "nt")
    scripts = Path(sysconfig.get_path("scripts", vars={"base": str(env_dir)}))
    purelib = Path(sysconfig.get_path("purelib", vars={"base": str(env_dir)}))
    python = scripts / "python"
    run([sys.executable, "-m", "pip", "--python", python, "install", "-q", wheel], tmp_path)
    isolated = run([python, "-c", "import sys; print(sys.prefix != sys.base_prefix, "
                    "any('site-packages' in p and not p.startswith(sys.prefix) for p in "
                    "sys.path))"], tmp_path).stdout.split()
    assert isolated == ["True", "False"], isolated  # its own packages only

    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "AEM_DIR_BAYES")}
    where = run([python, "-c", "import cosim, tracker; print(cosim.__file__, tracker.__file__)"],
                cwd, env).stdout.split()
    assert all(Path(p).is_relative_to(purelib) for p in where), where  # the wheel, not the tree
    cosim = scripts / "cosim"
    assert "0.1.0" in run([cosim, "--version"], cwd, env).stdout
    out = run([cosim, "run", "jsbsim-A", "--seed", "1", "--out", "X"], cwd, env)
    assert (cwd / "X" / "run.parquet").exists() and "closest approach" in out.stdout
    # the suite and its goldens are package data (the whole suite runs in test_regression.py)
    out = run([cosim, "regress", "--case", "kinematic-B-thesis-P2"], cwd, env)
    assert "0 worse than their golden" in out.stdout, out.stdout
    # the encounter model ships with the package: daa-uncor's encounters need no download
    out = run([cosim, "encounters", "daa-uncor", "--runs", "1", "--seed", "1", "--out", "E",
               "--set", "traffic.t_cpa_s=40", "--set", "traffic.duration_s=50", "--set",
               "duration_s=50"], cwd, env)
    assert (cwd / "E" / "geometry.csv").exists(), out.stdout
    assert sorted(p.name for p in cwd.iterdir()) == ["E", "X"]  # JSBSim wrote nothing there


def test_every_package_is_listed_in_pyproject():
    """pyproject.toml lists its packages (to map the top-level aircraft/ into the wheel): a new
    package must be listed there too, or a plain install lacks it."""
    import tomllib

    from setuptools import find_packages

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"])
    found = set(find_packages(str(ROOT), include=["tracker*", "cosim*"]))
    assert found | {"cosim.aircraft"} == listed
