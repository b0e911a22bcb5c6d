"""The intruder-motion prior of an encounter model (tracker.prior = "uncor") against the
model's own sampler: the airspeed interval and the vertical rates' RMS computed from the counts
match those of 10^5 initial states drawn and dediscretized as the tracks are; and the scenario
key takes them into the tracker, or refuses a missing file in one line."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.cli import main
from cosim.run import engine
from cosim.scenario import resolve
from cosim.traffic import motion_prior, sampler
from cosim.traffic.model import read_model
from cosim.traffic.pairing import SHIPPED_MODEL


def test_the_prior_is_the_models_sampled_airspeeds_and_climbs(model_file):
    model = read_model(model_file)
    lo, hi, climb = motion_prior.motion_prior(model)
    n = 100_000
    d = sampler.draw(sampler.tables(model, 0.0), n, 1, np.random.default_rng(4))
    v = d.initial_values[:, model.index(motion_prior.AIRSPEED)] * motion_prior.KT
    h = d.initial_values[:, model.index(motion_prior.VERTICAL_RATE)] * motion_prior.FPM
    # the share of the draws below each end is its quantile, within 5 binomial sigmas; and so
    # for quantiles across the bins
    edges = np.asarray(model.boundaries[model.index(motion_prior.AIRSPEED)]) * motion_prior.KT
    p = sampler.initial_marginals(model)[model.index(motion_prior.AIRSPEED)]
    ends = list(zip((lo, hi), motion_prior.SPEED_QUANTILES, strict=True))
    ends += [(motion_prior._piecewise_uniform_quantile(edges, p, q), q)
             for q in (0.02, 0.1, 0.3, 0.5, 0.8, 0.97)]
    for end, q in ends:
        share = np.mean(v < end)
        assert abs(share - q) < 5.0 * np.sqrt(q * (1.0 - q) / n), (end, q, share)
    rms = np.sqrt(np.mean(h * h))
    assert abs(rms - climb) < 0.01 * climb, (climb, rms)
    assert 0 < lo < hi and climb > 0


def test_the_shipped_models_prior_is_the_one_the_docs_quote():
    lo, hi, climb = motion_prior.motion_prior_of_file(str(SHIPPED_MODEL))
    assert (round(lo, 1), round(hi, 1), round(climb, 2)) == (16.0, 132.3, 1.55)


def test_the_key_puts_the_models_prior_into_the_tracker(model_file, monkeypatch):
    lo, hi, climb = motion_prior.motion_prior(read_model(model_file))
    stated = engine.tracker_config(resolve("thesis-A"))
    cfg = engine.tracker_config(resolve("thesis-A", ['tracker.prior="uncor"',
                                                     f'tracker.prior_model_file="{model_file}"']))
    assert cfg.prior_speed_mps == (lo, hi) and cfg.prior_climb_sigma_mps == climb
    assert stated.prior_speed_mps != cfg.prior_speed_mps
    assert cfg.bearings_prior().speed_mps == (lo, hi)


def test_a_missing_model_is_one_line_before_anything_flies(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("AEM_DIR_BAYES", str(tmp_path / "empty"))
    out = tmp_path / "B"
    assert main(["batch", "thesis-A", "--runs", "2", "--out", str(out),
                 "--set", 'tracker.prior="uncor"']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'tracker.prior_model_file: "auto" found no' in err[0]
    assert not out.exists()
    with pytest.raises(Exception, match="tracker.prior_model_file: '/nowhere' is not a file"):
        engine.check_inputs(resolve("thesis-A", ['tracker.prior="uncor"',
                                                 'tracker.prior_model_file="/nowhere"']))
