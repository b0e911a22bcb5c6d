"""The traffic scripts run as a user runs them (``--quick``, on the synthetic model): their
tables and figures come out, and say what the checks say."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[3] / "scripts"


def script(name, *args, cwd):
    res = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)], cwd=cwd,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, f"{name}: exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_sampler_script_quick(tmp_path, model_file):
    png = tmp_path / "sampler.png"
    out = script("traffic_sampler.py", "--quick", "--model-file", model_file, "--out", png,
                 cwd=tmp_path)
    worst = float(re.search(r"all variables\s+([\d.]+)", out).group(1))
    assert worst < 0.02  # 20000 draws
    ratios = [float(m) for m in re.findall(r"^\s+\S.*?\s+[\d.]+\s+[\d.]+\s+([\d.]+)\s{3}", out,
                                            re.M)]
    assert len(ratios) == 3 and all(abs(r - 1) < 0.25 for r in ratios), out
    assert png.stat().st_size > 10_000


def test_weights_script_quick(tmp_path, model_file):
    png = tmp_path / "weights.png"
    out = script("traffic_weights.py", "--quick", "--set", f'traffic.model_file="{model_file}"',
                 "--set", "traffic.t_cpa_s=40", "--set", "traffic.duration_s=50", "--set",
                 "duration_s=50", "--out", png, cwd=tmp_path)
    mean = float(re.search(r"mean weight of the miss distances ([\d.]+)", out).group(1))
    assert 0.6 < mean < 1.4  # 200 encounters
    assert len(re.findall(r"^\s+\[\s*-?\d+,\s*-?\d+\)", out, re.M)) == 12
    assert png.stat().st_size > 10_000


def test_flown_script_quick(tmp_path, model_file):
    out = script("traffic_flown.py", "--quick", "--set", f'traffic.model_file="{model_file}"',
                 "--set", 'environment.turbulence="none"', cwd=tmp_path)
    assert re.search(r"2 of 2 encounters flown .* 40 s each, 80 seconds", out), out
    assert re.search(r"clipped seconds: \d+ \(", out), out
    rows = re.findall(r"^\s+(turn rate|vertical rate|airspeed)\s+([\d.]+)\s+<= ([\d.]+) .*"
                      r"(yes|NO)$", out, re.M)
    assert [r[0] for r in rows] == ["turn rate", "vertical rate", "airspeed"], out
    assert all(float(r[1]) <= float(r[2]) and r[3] == "yes" for r in rows), out  # calm air
