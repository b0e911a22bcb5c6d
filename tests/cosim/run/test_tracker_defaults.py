"""The simulator's tracker defaults: a start whose errors follow the prior, track health, and
tracks that end and start again."""

import numpy as np
import pytest

from cosim.run import batch, engine
from cosim.scenario import resolve
from cosim.thesis.studies import CH7_UAV, ch7_target
from tracker import metrics


def initial_nees(res):
    err = metrics.state_error(res.z[:, 0], res.z_true[:, 0])
    return metrics.nees(err[:, None], res.P[:, :1])[:, 0]


TRUTH_START = "tracker.initial_guess=truth"
SMALL_ERRORS = [TRUTH_START, "tracker.p1_sigma_range_m=60", "tracker.range_error_m=60",
                "tracker.p1_sigma_speed_mps=3", "tracker.speed_error_mps=3",
                "tracker.p1_sigma_direction_deg=0.5"]


@pytest.mark.parametrize("name", ["thesis-A", "thesis-B"])
def test_the_truth_start_is_distributed_as_its_prior(name):
    """The oracle start: errors drawn from the very distribution P1 states, so the NEES of the
    initial estimates (before any update) averages chi-square(6) over runs, on a crossing
    geometry too. With small errors exactly (the 99 % band of 600 runs); with the thesis's 10 %
    range sigma a first-order prior is about 4 % above 6 (6.22 over 2000 runs of thesis-A,
    seed 1: 1/r is not linear in r)."""
    small = initial_nees(batch.run_batch(resolve(name, SMALL_ERRORS), 600, 3, workers=1))
    lo, hi = metrics.chi2_band(len(small), 6, confidence=0.99)[0]
    assert lo < small.mean() < hi, small.mean()
    default = initial_nees(batch.run_batch(resolve(name, [TRUTH_START]), 600, 3, workers=1))
    assert 5.6 < default.mean() < 6.9, default.mean()


def test_the_thesis_start_is_not():
    """The thesis's start (head-on closing speed, zero line-of-sight rates) on scenario B,
    where the own-ship's motion turns the line of sight: its initial NEES is far off."""
    res = batch.run_batch(resolve("thesis-B", ["tracker.initial_guess=thesis",
                                               "tracker.p_init=P1"]), 50, 3, workers=1)
    err = metrics.state_error(res.z[:, 0], res.z_true[:, 0])
    assert metrics.nees(err[:, None], res.P[:, :1])[:, 0].mean() > 20


def test_defaults_flag_no_track_and_a_diverging_one_is_reported(tmp_path):
    good = batch.run_batch(resolve("thesis-A"), 200, 1, workers=1)
    assert sum(f["diverged_tracks"] for f in good.facts) == 0
    # The MSC-EKF (CV) against a target S-turn from the left: diverges, and is reported.
    bad = batch.run_batch(resolve("thesis-B", [CH7_UAV, "duration_s=18",
                                               ch7_target(10, "left")]), 10, 1, workers=1)
    assert all(f["diverged_tracks"] >= 1 and f["tracks"] >= 2 for f in bad.facts)
    doc = batch.run_batch_to_dir(resolve("thesis-B", [CH7_UAV, "duration_s=18",
                                                      ch7_target(10, "left")]), 10, 1,
                                 tmp_path, workers=1)
    assert doc["tracks"]["diverged"] == sum(f["diverged_tracks"] for f in bad.facts) > 0
    assert doc["tracks"]["started"] == sum(f["tracks"] for f in bad.facts)


def test_a_target_lost_in_a_bank_comes_back_as_a_new_track():
    """jsbsim-B with an 8 deg/s UAV S-turn: the bank takes the target out of the camera's
    15 deg elevation limit twice for more than 2 s; each time the track ends and a new one
    starts on the first bearing back, numbered, in the run table too."""
    sc = resolve("jsbsim-B", ['uav.maneuvers=[{kind="s-turn", start_s=5, duration_s=4, '
                              'direction="right", rate_dps=8}]'])
    res = batch.run_batch(sc, 1, 1, workers=1)
    tracks = res.facts[0]["track_list"]
    cols = res.columns[0]
    t, seen = cols["t_s"], np.asarray(cols["valid"], bool)
    back = t[1:][seen[1:] & ~seen[:-1]]
    assert len(tracks) == res.facts[0]["tracks"] >= 3
    assert [tr["end_reason"] for tr in tracks[:-1]] == ["no-measurement"] * (len(tracks) - 1)
    for tr, t_back in zip(tracks[1:], back, strict=False):
        assert tr["start_s"] == pytest.approx(t_back)
    ids = np.asarray(cols["track_id"])
    assert list(dict.fromkeys(ids[ids >= 0])) == list(range(len(tracks)))
    assert np.all((ids >= 0) == np.asarray(cols["live"], bool))


def test_the_process_noise_is_a_tracker_key_whatever_the_world():
    """The filter's process noise is tracker.sigma_q_mps2 alone: the default, or what a world
    states for its reason (the thesis's 1e-4, calm JSBSim air's 3e-3, the DAA world's 0.7);
    the world's own keys (its truth, the target's noise, the turbulence) never change it."""
    from cosim.scenario import resolve_table
    from tracker.track import DEFAULT_SIGMA_Q_MPS2

    # a world that states nothing gets the default, however rough or calm it is
    for world in ({}, {"truth": "jsbsim", "environment": {"turbulence": "severe"}},
                  {"target": {"process_noise_mps2": 0.01}}):
        sc = resolve_table({"name": "w", **world})
        assert engine.tracker_config(sc).sigma_q == DEFAULT_SIGMA_Q_MPS2
    assert engine.tracker_config(resolve("thesis-A")).sigma_q == 1e-4
    assert engine.tracker_config(resolve("jsbsim-A")).sigma_q == 3e-3
    assert engine.tracker_config(resolve("daa-head-on")).sigma_q == 0.7
    assert engine.tracker_config(resolve("jsbsim-A", ["tracker.sigma_q_mps2=0.5"])).sigma_q \
        == 0.5
    for world in (["target.process_noise_mps2=0.02"], ['truth="jsbsim"'],
                  ['truth="jsbsim"', 'environment.turbulence="severe"']):
        assert engine.tracker_config(resolve("thesis-A", world)).sigma_q == 1e-4
