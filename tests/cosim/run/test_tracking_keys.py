"""No tracker default reads a key of the simulated world: a record tracked with two scenarios
that differ only in their truth-model keys gives the same bytes."""

from __future__ import annotations

from cosim.cli import main
from cosim.run import engine
from cosim.scenario import resolve

# Two worlds: the same tracker, sensor and DAA keys (all defaults), other truth-model keys.
CALM = """name = "calm"
truth = "kinematic"
[target]
process_noise_mps2 = 1e-4
[environment]
turbulence = "none"
"""
ROUGH = """name = "rough"
truth = "jsbsim"
[geometry]
range_m = 2000.0
target_speed_mps = 80.0
[target]
process_noise_mps2 = 0.5
aircraft = "c172x"
[environment]
turbulence = "moderate"
wind_speed_mps = 8.0
"""


def test_two_worlds_that_differ_only_in_truth_keys_track_a_record_alike(tmp_path):
    (tmp_path / "calm.toml").write_text(CALM)
    (tmp_path / "rough.toml").write_text(ROUGH)
    configs = [engine.tracker_config(resolve(str(tmp_path / f"{n}.toml")))
               for n in ("calm", "rough")]
    assert configs[0] == configs[1]
    d = tmp_path / "run"
    assert main(["run", "thesis-A", "--seed", "3", "--out", str(d)]) == 0
    out = []
    for name in ("calm", "rough"):
        e = tmp_path / f"track-{name}"
        assert main(["track", str(d / "record.parquet"), "--scenario",
                     str(tmp_path / f"{name}.toml"), "--out", str(e)]) == 0
        out.append((e / "track.parquet").read_bytes())
    assert out[0] == out[1]
