"""The encounter model's histories as JSBSim flies them (cosim.truth.histories): a history
within the airframe's envelope flown through its autopilot (turns, climbs, accelerations)
within the flight's goals; one beyond it clipped, counted and moved to keep the encounter's
geometry; the airframe chosen by the speeds; the envelope tables JSBSim's own trim."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.run.intruder_history import flown_errors
from cosim.scenario import resolve
from cosim.traffic.tracks import integrate
from cosim.truth import histories, jsbsim
from cosim.truth.aircraft import AIRCRAFT_TYPES
from cosim.truth.envelope import Trimmer

KT = 1852.0 / 3600.0
FPM = 0.3048 / 60.0
DEG = math.pi / 180.0


def commands(T, *pieces):
    """(T,) commands: value v over [a, b) for each (a, b, v)."""
    out = np.zeros(T)
    for a, b, v in pieces:
        out[a:b] = v
    return out


def maneuvering_track(T=30, v0=72.0):
    """A T-6's history within its envelope: turns both ways, a climb and a descent, an
    acceleration and a deceleration, 4 km north-east of the UAV."""
    a = commands(T, (8, 14, 0.5), (21, 25, -0.5))
    hdot = commands(T, (5, 13, 5.0), (15, 20, -3.0))
    w = commands(T, (3, 11, 3.0 * DEG), (13, 21, -2.0 * DEG))
    return integrate(v0, 2.0, 3000.0, 3000.0, 1450.0, a, hdot, w)


def flown(track, airframe, wind_mps=6.0, duration_s=30.0):
    sc = resolve("daa-uncor", [f"duration_s={duration_s:g}", 'environment.turbulence="none"',
                               f"environment.wind_speed_mps={wind_mps:g}",
                               "environment.wind_from_deg=300"])
    clipped = histories.clip(track, airframe, 15)
    flight = jsbsim.fly(sc, None, clipped)
    wind = np.array(sc["environment"]["wind_speed_mps"]) * -np.array(
        [math.cos(math.radians(300)), math.sin(math.radians(300)), 0.0])
    return clipped, flown_errors(flight, clipped, wind)


def rms(pair, keep):
    ref, got = (np.asarray(x) for x in pair)
    return float(np.sqrt(np.mean((got - ref)[keep] ** 2)))


def test_a_history_within_the_envelope_is_flown_within_the_goals():
    track = maneuvering_track()
    clipped, e = flown(track, "t6texan2")
    assert not clipped.seconds.any() and clipped.track is track  # nothing to clip
    keep = np.ones(len(e.clipped), bool)
    # the goals of the flight (docs/traffic.md): 0.5 deg/s, 150 ft/min, 2 kt
    assert rms(e.turn_rate_rad_s, keep) < 0.5 * DEG
    assert rms(e.vertical_rate_mps, keep) < 150 * FPM
    assert rms(e.airspeed_mps, keep) < 2 * KT
    # and it flew the maneuvers: the turn's heading change, the climb, the speed
    ref_turn, got_turn = (np.asarray(x) for x in e.turn_rate_rad_s)
    assert abs(got_turn[:12].sum() - ref_turn[:12].sum()) < 2 * DEG  # of 24 deg right
    ref_vs, got_vs = (np.asarray(x) for x in e.vertical_rate_mps)
    assert abs(got_vs[:14].sum() - ref_vs[:14].sum()) < 5.0  # of 40 m up
    assert abs(e.airspeed_mps[1][15] - track.airspeed_mps[15]) < 2 * KT  # 3 m/s faster


def test_a_history_beyond_the_airframe_is_clipped_counted_and_keeps_its_geometry():
    T = 40
    # a c172x asked for a T-6's climb, too tight a turn and too much speed
    hdot = commands(T, (5, 20, 8.0))
    w = commands(T, (22, 30, 12.0 * DEG))
    a = commands(T, (30, 39, 2.0))
    track = integrate(55.0, 0.5, 2000.0, -1000.0, 1500.0, np.zeros(T) + a, hdot, w)
    c = histories.clip(track, "c172x", 25)
    any_s, speed_s, climb_s, turn_s = c.count()
    assert climb_s == 15 and turn_s == 8 and speed_s > 0 and any_s == c.seconds.sum()
    env = histories.envelope("c172x")
    tr = c.track
    for k in range(T):  # (the envelope at the altitudes clipped, before the track was moved)
        lo, hi = env.vertical_rates(tr.airspeed_mps[k], tr.altitude_m[k])
        assert 1.05 * lo <= tr.vertical_rate_mps[k] <= 1.05 * hi
        assert abs(tr.turn_rate_rad_s[k]) <= env.max_turn_rate(tr.airspeed_mps[k],
                                                               tr.altitude_m[k]) + 1e-9
    assert tr.airspeed_mps.max() <= env.speed_band(tr.altitude_m.max())[1] + 0.5
    # where the sampled track is at the anchor (the closest approach), on its heading
    assert np.allclose(tr.position(25), track.position(25), atol=1e-6)
    assert abs(tr.heading_rad[25] - track.heading_rad[25]) < 1e-9
    # unclipped seconds keep the sampled commands
    keep = ~c.seconds[:T - 1] if len(c.seconds) == T - 1 else ~c.seconds
    assert np.array_equal(tr.turn_rate_rad_s[:len(keep)][keep],
                          track.turn_rate_rad_s[:len(keep)][keep])


@pytest.mark.parametrize("speed_kt, airframe", [(70.0, "c172x"), (180.0, "t6texan2")])
def test_the_airframe_is_the_one_that_flies_the_speeds(speed_kt, airframe):
    T = 20
    track = integrate(speed_kt * KT, 0.0, 0.0, 0.0, 1500.0, np.zeros(T), np.zeros(T),
                      np.zeros(T))
    c = histories.choose(track, ["c172x", "t6texan2"], 10)
    assert c.airframe == airframe and not c.seconds.any()


def test_the_envelope_table_is_jsbsim_s_trim():
    table = AIRCRAFT_TYPES["t6texan2"].envelope
    i, j = table.altitudes_m.index(1000.0), table.speeds_kt.index(160.0)
    t = Trimmer("t6texan2")
    v = 160.0 * KT
    climb = v * math.sin(t.steepest(1000.0, v, 1.0))
    assert climb == pytest.approx(table.climb_mps[i][j], abs=0.01)
    assert t.trims(1000.0, table.speeds_kt[0] * KT) is None  # the slow end does not trim


def test_the_envelope_script_remakes_the_table(tmp_path):
    script = Path(__file__).resolve().parents[3] / "scripts" / "airframe_envelopes.py"
    res = subprocess.run([sys.executable, str(script), "--quick"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    table = AIRCRAFT_TYPES["t6texan2"].envelope
    i = table.altitudes_m.index(1000.0)
    j = [table.speeds_kt.index(s) for s in (100.0, 120.0)]
    climb = re.search(r"climb_mps=\(\s*\(([^)]*)\)", res.stdout).group(1)
    descent = re.search(r"descent_mps=\(\s*\(([^)]*)\)", res.stdout).group(1)
    assert [float(x) for x in climb.split(",")] == [table.climb_mps[i][k] for k in j]
    assert [float(x) for x in descent.split(",")] == [table.descent_mps[i][k] for k in j]
