"""The command's edges: a "did you mean" for names, keys, flags and choices; a subcommand's
own usage for what it does not take; the seed's one default; help that says what is written."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cosim.cli import DEFAULT_SEED, build_parser, main


def one_line(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("argv, says", [
    (["show", "thesis-a"], "scenario 'thesis-a': neither a built-in nor a file; did you mean "
                           "thesis-A?"),
    (["show", "jsbsim-a"], "did you mean jsbsim-A?"),
    (["show", "daa-randm"], "did you mean daa-random?"),
    (["show", "thesis-A", "--set", "tracker.fliter=\"imm\""],
     "tracker.fliter: unknown key; did you mean tracker.filter?"),
    (["show", "thesis-A", "--set", "trackr.filter=\"imm\""],
     "trackr: unknown table; did you mean tracker?"),
    (["show", "thesis-A", "--set", "sensor.sigma_az=0.2"], "did you mean sensor.sigma_az_mrad?"),
])
def test_a_mistyped_name_or_key_gets_a_did_you_mean(capsys, argv, says):
    assert says in one_line(capsys, argv)


def test_a_name_nothing_is_close_to_gets_no_guess(capsys):
    err = one_line(capsys, ["show", "thesis-A", "--set", "tracker.zzzzzz=1"])
    assert "did you mean" not in err and "allowed here: filter" in err


def test_a_file_key_and_a_maneuver_key_get_a_did_you_mean(tmp_path, capsys):
    (tmp_path / "a.toml").write_text('[tracker]\nfliter = "imm"\n')
    assert "tracker.fliter: unknown key; did you mean tracker.filter?" in one_line(
        capsys, ["show", str(tmp_path / "a.toml")])
    (tmp_path / "b.toml").write_text('[[uav.maneuvers]]\nkind = "ct"\nstart_s = 1\n'
                                     'duration_s = 2\nrate_dp = 3\n')
    assert "did you mean uav.maneuvers[0].rate_dps?" in one_line(
        capsys, ["show", str(tmp_path / "b.toml")])


def test_a_bad_base_names_the_file_that_named_it(tmp_path, capsys):
    (tmp_path / "mine.toml").write_text('base = "thesis-a"\n')
    (tmp_path / "top.toml").write_text('base = "mine.toml"\n')
    err = one_line(capsys, ["show", str(tmp_path / "top.toml")])
    assert f"{tmp_path / 'mine.toml'}: base = 'thesis-a': neither a built-in nor a file; did " \
           "you mean thesis-A?" in err
    (tmp_path / "top.toml").write_text('base = "missing.toml"\n')
    assert f"{tmp_path / 'top.toml'}: base = 'missing.toml': neither" in one_line(
        capsys, ["show", str(tmp_path / "top.toml")])


def cosim(*args):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("args, usage, says", [
    (["run", "thesis-A", "--sed", "1"], "usage: cosim run ",
     "cosim run: error: unrecognized arguments: --sed 1; did you mean --seed?"),
    (["batch", "thesis-A", "--runs", "2", "--out", "o", "--wokers=2"], "usage: cosim batch ",
     "cosim batch: error: unrecognized arguments: --wokers=2; did you mean --workers?"),
    (["track", "f.csv", "--out", "o", "--init-range", "3000", "x"], "usage: cosim track ",
     "unrecognized arguments: x"),
    (["rn", "thesis-A"], "usage: cosim ", "invalid choice: 'rn'"),
    (["batch", "thesis-A", "--backend", "daks"], "usage: cosim batch ", "did you mean dask?"),
])
def test_what_a_subcommand_does_not_take_gets_its_own_usage(args, usage, says, tmp_path):
    res = cosim(*args)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.startswith(usage) and says in res.stderr, res.stderr
    if args[0] in ("run", "batch", "track"):
        assert "usage: cosim [-h]" not in res.stderr  # not the top level's
    assert not (tmp_path / "o").exists()


def test_rn_gets_run_suggested():
    assert "did you mean run?" in cosim("rn").stderr


def test_a_negative_number_in_exponent_form_is_a_value_not_an_option(tmp_path, capsys):
    """argparse takes -1e9 for an option; ours take it as the value it is, then check it."""
    args = build_parser().parse_args(["track", "f.csv", "--out", "o",
                                      "--init-closing-speed-mps", "-1e9"])
    assert args.init_closing_speed_mps == -1e9
    args = build_parser().parse_args(["track", "f.csv", "--out", "o", "--init-range-m", "-2.5E-3"])
    assert args.init_range_m == -2.5e-3
    err = one_line(capsys, ["track", "f.csv", "--out", str(tmp_path / "o"),
                            "--init-closing-speed-mps", "-inf"])
    assert "--init-closing-speed-mps: got -inf; allowed: a number in [-1500, 1500]" in err
    err = one_line(capsys, ["track", "f.csv", "--out", str(tmp_path / "o"),
                            "--init-closing-speed-mps", "-1e9"])
    assert "--init-closing-speed-mps: got -1e+09; allowed: a number in [-1500, 1500] (m/s" in err
    err = one_line(capsys, ["track", "f.csv", "--out", str(tmp_path / "o"),
                            "--init-range-m", "-1e9"])
    assert "--init-range-m: got -1e+09; allowed: a number > 0" in err


def test_the_seed_defaults_the_same_everywhere(tmp_path, capsys):
    """cosim run, batch and risk draw with the seed 0 when none is given; each says so."""
    parser = build_parser()
    for command in ("run", "batch", "risk"):
        sub = next(a for a in parser._actions if hasattr(a, "choices") and a.choices and
                   command in a.choices).choices[command]
        assert f"(default {DEFAULT_SEED}" in sub.format_help().replace("\n", " "), command
    assert main(["batch", "thesis-A", "--runs", "2", "--out", str(tmp_path / "b"),
                 "--workers", "1", "--set", "duration_s=3"]) == 0
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["seed"] == DEFAULT_SEED
    assert main(["run", "thesis-A", "--out", str(tmp_path / "r"), "--set", "duration_s=3"]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["seed"] == DEFAULT_SEED
    capsys.readouterr()


def test_run_help_says_its_default_folder_and_every_file_it_writes():
    text = " ".join(cosim("run", "--help").stdout.split())
    assert "output folder (default: out/run)" in text
    for name in ("run.parquet", "record.parquet", "summary.json", "cosim track"):
        assert name in text, name


def test_a_derived_scenario_redefines_a_sampled_key_whole(tmp_path):
    """base = "daa-random" with its own hmd distribution: the base's piecewise-uniform (edges,
    weights) is replaced, not merged into the new uniform; the base's other draws stay."""
    import numpy as np

    from cosim.scenario import resolve
    from cosim.scenario.sampling import draw

    path = tmp_path / "wide.toml"
    path.write_text('base = "daa-random"\n[sample]\n"geometry.hmd_m" = {dist = "uniform", '
                    'low = -3000.0, high = 3000.0}\n')
    sc = resolve(str(path))
    assert sc["sample"]["geometry.hmd_m"] == {"dist": "uniform", "low": -3000.0, "high": 3000.0}
    assert sc["sample"]["geometry.t_cpa_s"] == resolve("daa-random")["sample"]["geometry.t_cpa_s"]
    rng = np.random.default_rng(1)
    hmd = [draw(sc, sc["sample"], rng)[1]["geometry.hmd_m"] for _ in range(200)]
    assert min(hmd) < -2000.0 and max(hmd) > 2000.0  # beyond the base's 2 km


def test_daa_random_flies_the_open_loop_by_default():
    """The set that scores alerting scores it on the flights its alerts warn of."""
    from cosim.scenario import resolve

    assert resolve("daa-random")["daa"]["avoid"] == "off"
    assert resolve("daa-head-on")["daa"]["avoid"] == "turn"


def test_autopilot_check_help_prints_help_and_flies_nothing():
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "autopilot_check.py"
    res = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.startswith("usage: autopilot_check.py")
    assert "Steady turns" not in res.stdout and "c172x" in res.stdout  # said, not flown
    res = subprocess.run([sys.executable, str(script), "--fast"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "unrecognized arguments: --fast" in res.stderr
