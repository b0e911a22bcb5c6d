"""Bad inputs and unusable folders are refused up front: one line naming the file,
key or path and what is allowed, exit status 2, nothing written, no work done."""

from __future__ import annotations

import pytest

from cosim.cli import main
from tests.cosim.faults import fill, tmpfs


def refused(capsys, argv, *needles, out=None):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1 and err.startswith(f"cosim {argv[0]}: error: "), err
    assert "Traceback" not in err and captured.out == ""  # nothing computed, nothing printed
    for needle in needles:
        assert needle in err, err
    if out is not None:
        assert not out.exists()
    return err


# ---------------------------------------------------------------- 8: scenario files


def test_a_scenario_file_that_is_not_utf8(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "Linköping"\n'.encode("latin-1"))
    out = tmp_path / "o"
    refused(capsys, ["batch", str(bad), "--runs", "2", "--seed", "1", "--out", str(out)],
            f"{bad}: not UTF-8 text", out=out)
    refused(capsys, ["run", str(bad), "--out", str(out)], f"{bad}: not UTF-8 text", out=out)


def test_a_directory_or_an_unreadable_path_as_a_scenario(tmp_path, capsys):
    out = tmp_path / "o"
    refused(capsys, ["batch", str(tmp_path), "--runs", "2", "--seed", "1", "--out", str(out)],
            f"scenario {tmp_path}: is a directory", out=out)
    refused(capsys, ["show", "/proc/self/mem"], "/proc/self/mem: cannot read (Input/output "
                                                "error)")


@pytest.mark.parametrize("spec, says", [
    ('{dist="normal", mean=3000, sigma=inf}', "sample.geometry.range_m.sigma: got inf"),
    ('{dist="normal", mean=nan, sigma=10}', "sample.geometry.range_m.mean: got nan"),
    ('{dist="uniform", low=-inf, high=3000}', "sample.geometry.range_m.low: got -inf"),
    ('{dist="uniform", low=-100, high=3000}', "sample.geometry.range_m.low: got -100; "
                                              "allowed: a number in (0, 1e+06]"),
    ('{dist="normal", mean=2e6, sigma=1}', "sample.geometry.range_m.mean: got 2000000"),
])
def test_sampled_distributions_are_checked_up_front(tmp_path, capsys, spec, says):
    out = tmp_path / "o"
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                     "--set", f'sample={{"geometry.range_m" = {spec}}}'], says, out=out)


def test_a_maneuver_rate_sampled_outside_its_range(tmp_path, capsys):
    out = tmp_path / "o"
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                     "--set", 'target.maneuvers=[{kind="ct", start_s=1, duration_s=2, '
                              'direction="left", rate_dps=3}]',
                     "--set", 'sample={"target.maneuvers[0].rate_dps" = {dist="uniform", '
                              'low=0, high=400}}'],
            "sample.target.maneuvers[0].rate_dps.high: got 400; allowed: a number in "
            "[-180, 180]", out=out)


@pytest.mark.parametrize("argv, says", [
    (["--runs", "100000000000"], "--runs: got 100000000000; allowed: an integer in [1, "),
    (["--runs", "10", "--set", "duration_s=3600", "--set", "sensor.rate_hz=1000", "--set",
      "geometry.beta_deg=0"],  # level: thesis-A's descent would reach the ground in an hour
     "is 3600001 samples per run, with a mixture of 128 components (tracker.mixture_ranges 16 "
     "x mixture_headings 8 x mixture_speeds 1): a chunk of 10 runs needs about"),
])
def test_a_batch_that_cannot_fit_in_memory_is_refused_up_front(tmp_path, capsys, argv, says):
    out = tmp_path / "o"
    full = ["batch", "thesis-A", "--seed", "1", "--out", str(out), *argv]
    refused(capsys, full, says, out=out)


@pytest.mark.parametrize("key, value, says", [
    ("sensor.sigma_az_mrad", "0", "sensor.sigma_az_mrad: got 0; allowed for tracking: a "
                                  "number in (0, 1000]"),
    ("sensor.sigma_el_mrad", "0", "sensor.sigma_el_mrad: got 0; allowed for tracking"),
    ("tracker.range_error_m", "-3000", "tracker.range_error_m: got -3000 with geometry.range_m "
                                       "3000: the initial range guess would be 0 m"),
])
def test_values_a_run_cannot_use_are_refused_up_front(tmp_path, capsys, key, value, says):
    out = tmp_path / "o"
    thesis_start = ["--set", "tracker.initial_guess=thesis", "--set",
                    "tracker.random_initial_errors=false"]  # where a fixed range error is used
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out),
                     *thesis_start, "--set", f"{key}={value}"], says, out=out)
    refused(capsys, ["run", "thesis-A", "--out", str(out), *thesis_start, "--set",
                     f"{key}={value}"], says, out=out)


def test_a_bad_chunk_size_from_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COSIM_CHUNK_RUNS", "0")
    out = tmp_path / "o"
    refused(capsys, ["batch", "thesis-A", "--runs", "2", "--seed", "1", "--out", str(out)],
            "COSIM_CHUNK_RUNS: got '0'; allowed: an integer >= 1", out=out)


# ---------------------------------------------------------------- 6: folders of cosim run


def test_run_checks_its_out_folder_before_the_run(tmp_path, capsys):
    ro = tmp_path / "ro"
    with tmpfs(ro, readonly=True):
        refused(capsys, ["run", "jsbsim-A", "--out", str(ro / "o")],
                f"cannot write --out {ro / 'o'}: Read-only file system")
        refused(capsys, ["run", "thesis-A", "--out", str(tmp_path / "o"), "--rrd",
                         str(ro / "x.rrd")], f"cannot write --rrd {ro / 'x.rrd'}: Read-only")
        assert not (tmp_path / "o").exists()
    full = tmp_path / "full"
    with tmpfs(full, size="64k"):
        fill(full)
        refused(capsys, ["run", "thesis-A", "--out", str(full / "o")],
                f"cannot write --out {full / 'o'}: No space left on device")
    (tmp_path / "file").write_text("")
    refused(capsys, ["run", "thesis-A", "--out", str(tmp_path / "file" / "o")],
            f"--out {tmp_path / 'file' / 'o'}: not a directory ({tmp_path / 'file'} is a file)")
