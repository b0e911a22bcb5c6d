"""Encounters as the generation tool forms them: the drawn geometry flown at t_cpa_s, the filters
kept, the relative heading and speed factor against their definitions, the nominal vertical-miss
shares against plain sampling of the model's pairs, and the weights: their mean is 1 and the
weighted miss distances follow the nominal distributions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad

from cosim.scenario import resolve
from cosim.traffic import pairing
from cosim.traffic.pairing import FT, KT, NM


def config_of(model_file, *sets):
    sc = resolve("daa-uncor", [f'traffic.model_file="{model_file}"', *sets])
    return pairing.TrafficConfig.of(sc)


SHORT = ("traffic.t_cpa_s=40", "traffic.duration_s=50", "duration_s=50")


@pytest.fixture(scope="module")
def plan(model_file):
    return config_of(model_file)


@pytest.fixture(scope="module")
def sampled(model_file):
    return config_of(model_file, 'traffic.ownship="model"')


def check_geometry(cfg, enc):
    k = cfg.t_cpa_s
    own, intr = enc.ownship, enc.intruder
    r = intr.position(k) - own.position(k)
    assert abs(math.hypot(r[0], r[1]) - abs(enc.hmd_m)) < 1e-6
    assert abs(r[2] - enc.vmd_m) < 1e-9
    v = intr.horizontal_velocity(k) - own.horizontal_velocity(k)
    assert abs(r[:2] @ v) < 1e-6 * np.linalg.norm(v) * max(abs(enc.hmd_m), 1.0)  # a minimum
    right = np.array([-math.sin(own.heading_rad[k]), math.cos(own.heading_rad[k])])
    assert math.copysign(1, r[:2] @ right) == math.copysign(1, enc.hmd_m) or \
        abs(r[:2] @ right) < 1e-6
    rel = math.degrees(intr.heading_rad[k] - own.heading_rad[k])
    assert abs((rel - enc.relative_heading_deg + 180) % 360 - 180) < 1e-9
    # the closest approach flown is the drawn one, to the tool's tolerances
    assert abs(enc.flown_hmd_m - abs(enc.hmd_m)) < 500 * FT
    assert abs(abs(enc.flown_vmd_m) - abs(enc.vmd_m)) < 20 * FT
    assert not (enc.initial_vertical_m < 800 * FT and enc.initial_horizontal_m < 1.5 * NM)
    lo, hi = cfg.intruder_speed_kt
    assert np.all((intr.airspeed_mps >= lo * KT - 1e-9) & (intr.airspeed_mps <= hi * KT + 1e-9))
    assert np.all(intr.altitude_m >= cfg.intruder_altitude_ft[0] * FT - 1e-9)
    edges = cfg.vmd_edges_ft
    assert edges[0] <= enc.vmd_m / FT < edges[-1]
    assert cfg.hmd_edges_ft[0] <= enc.hmd_m / FT <= cfg.hmd_edges_ft[-1]


def test_the_uav_on_its_plan_meets_the_intruder_at_the_drawn_miss_distances(plan):
    turns = np.zeros(plan.duration_s)
    turns[115:117], turns[117:119] = 4.0, -4.0  # daa-uncor's S-turn
    for seed in range(12):
        enc = pairing.sample_encounter(plan, np.random.default_rng(seed), turns)
        check_geometry(plan, enc)
        own = enc.ownship
        assert np.all(own.airspeed_mps == 50.0) and np.all(own.altitude_m == 1500.0)
        assert (own.north_m[0], own.east_m[0], own.heading_rad[0]) == (0.0, 0.0, 0.0)
        assert np.isclose(np.degrees(own.heading_rad[117]), 8.0)
        assert np.isclose(own.heading_rad[119], 0.0, atol=1e-12)
        assert enc.ownship_initial is None and enc.intruder_initial["G"] == 1
        assert enc.intruder_initial["A"] == 4


def test_a_sampled_own_ship_stays_within_the_uav_envelope(sampled):
    for seed in range(8):
        enc = pairing.sample_encounter(sampled, np.random.default_rng(seed))
        check_geometry(sampled, enc)
        own = enc.ownship
        lo, hi = sampled.ownship_speed_kt
        assert np.all((own.airspeed_mps >= lo * KT - 1e-9) & (own.airspeed_mps <= hi * KT))
        lo, hi = sampled.ownship_altitude_ft
        assert np.all((own.altitude_m >= lo * FT - 1e-9) & (own.altitude_m <= hi * FT + 1e-9))
        assert np.isclose(own.heading_rad[sampled.t_cpa_s], 0.0)  # the UAV's heading
        assert (own.north_m[0], own.east_m[0]) == (0.0, 0.0)
        assert enc.ownship_initial is not None


def test_pairs_whose_closest_approach_is_not_the_drawn_one_are_refused(plan):
    """A UAV circling at 12 deg/s passes the intruder closer at other times than at t_cpa_s:
    such pairs are refused, and the kept ones fly their drawn miss distances."""
    refused = 0
    for seed in range(8):
        enc = pairing.sample_encounter(plan, np.random.default_rng(seed),
                                       np.full(plan.duration_s, 12.0))
        refused += enc.refused["closest_approach"]
        check_geometry(plan, enc)
    assert refused > 0


def test_pairs_that_start_too_close_are_refused(model_file):
    cfg = config_of(model_file, "traffic.min_initial_horizontal_nm=7.0",
                    "traffic.min_initial_vertical_ft=50000")
    refused = 0
    for seed in range(10):
        enc = pairing.sample_encounter(cfg, np.random.default_rng(seed))
        refused += enc.refused["initial_separation"]
        assert enc.initial_horizontal_m >= 7.0 * NM
    assert refused > 0


def test_the_same_stream_gives_the_same_encounter(plan):
    a = pairing.sample_encounter(plan, np.random.default_rng(7))
    b = pairing.sample_encounter(plan, np.random.default_rng(7))
    assert np.array_equal(a.intruder.north_m, b.intruder.north_m)
    assert a.weight() == b.weight() and a.hmd_m == b.hmd_m


def test_the_mean_relative_speed_is_the_headings_average():
    rng = np.random.default_rng(1)
    for _ in range(20):
        v1, v2 = rng.uniform(5, 150, 2)
        d1, d2 = rng.normal(0, 5, 2)

        def speed(psi, v1=v1, v2=v2, d1=d1, d2=d2):
            return math.sqrt((v2 * math.cos(psi) - v1) ** 2 + (v2 * math.sin(psi)) ** 2
                             + (d2 - d1) ** 2)

        exact = quad(speed, -math.pi, math.pi, epsabs=1e-10, limit=200)[0] / (2 * math.pi)
        assert abs(pairing.mean_relative_speed(v1, v2, d1, d2) / exact - 1) < 1e-9


def test_the_relative_heading_is_drawn_in_proportion_to_the_relative_speed():
    v1, v2, d1, d2 = 50.0, 80.0, 0.0, 3.0
    rng = np.random.default_rng(2)
    psi = np.array([pairing.draw_relative_heading(v1, v2, d1, d2, rng) for _ in range(20000)])
    edges = np.linspace(-math.pi, math.pi, 13)
    counts = np.histogram(psi, edges)[0]

    def speed(p):
        return math.sqrt((v2 * math.cos(p) - v1) ** 2 + (v2 * math.sin(p)) ** 2 + 9.0)

    total = quad(speed, -math.pi, math.pi)[0]
    p = np.array([quad(speed, a, b)[0] / total
                  for a, b in zip(edges[:-1], edges[1:], strict=True)])
    assert np.all(np.abs(counts / 20000 - p) < 5 * np.sqrt(p * (1 - p) / 20000))


def test_a_mixture_of_uniforms_gives_its_cdf_and_the_misses_of_two_mixtures_exactly():
    """UniformMixture's CDF and, through its integral, P(A - B in [x1, x2]) for A and B
    mixtures of uniforms (the nominal vertical misses), against sampling."""
    rng = np.random.default_rng(3)
    lo_a, hi_a, w_a = np.array([0.0, 500.0, 800.0]), np.array([1000.0, 600.0, 4000.0]), \
        np.array([0.5, 0.2, 0.3])
    lo_b, hi_b, w_b = np.array([300.0, 2000.0]), np.array([2500.0, 2100.0]), np.array([0.7, 0.3])
    n = 400_000
    ka, kb = rng.choice(3, n, p=w_a), rng.choice(2, n, p=w_b)
    a = rng.uniform(lo_a[ka], hi_a[ka])
    b = rng.uniform(lo_b[kb], hi_b[kb])
    mix = pairing.UniformMixture(lo_a, hi_a, w_a)
    for x in (-10.0, 250.0, 550.0, 900.0, 3999.0, 5000.0):
        assert abs(mix.cdf(x) - np.mean(a <= x)) < 5 * 0.5 / math.sqrt(n)
    g = mix.cdf_integral
    for x1, x2 in ((-3000, -1000), (-1000, -100), (-100, 0), (0, 700), (700, 5000)):
        p = sum(wb * (g(hb + e) - g(lb + e)) / (hb - lb) * (1 if e == x2 else -1)
                for lb, hb, wb in zip(lo_b, hi_b, w_b, strict=True) for e in (x2, x1))
        emp = np.mean((a - b >= x1) & (a - b < x2))
        assert abs(p - emp) < 5 * math.sqrt(max(p * (1 - p), 1e-6) / n) + 1e-9, (x1, x2, p, emp)


def natural_vmd_shares(cfg, n, seed):
    """The vertical misses of pairs as the model gives them, by plain sampling: the intruder
    (and own-ship) candidates with their filters, no rejection on the miss."""
    model, tab = pairing.load(cfg)
    rng = np.random.default_rng(seed)
    ints, owns = [], []
    while len(ints) < n:
        ints += [c for c in pairing._candidates(cfg, model, tab, 256, rng, cfg.intruder_speed_kt,
                                                cfg.intruder_altitude_ft) if c is not None]
    if cfg.ownship == "model":
        while len(owns) < n:
            owns += [c for c in pairing._candidates(cfg, model, tab, 256, rng,
                                                    cfg.ownship_speed_kt,
                                                    cfg.ownship_altitude_ft) if c is not None]
    k = cfg.t_cpa_s
    h_int = np.array([c.altitude_m[k] for c in ints[:n]])
    h_own = cfg.uav_altitude_m if not owns else np.array([c.altitude_m[k] for c in owns[:n]])
    dh = (h_int - h_own) / FT
    counts = np.histogram(dh, cfg.vmd_edges_ft)[0]
    return counts / counts.sum(), counts.sum()


@pytest.mark.parametrize("ownship", ["plan", "model"])
def test_the_nominal_vertical_miss_shares_match_plain_sampling(model_file, ownship):
    cfg = config_of(model_file, f'traffic.ownship="{ownship}"', *SHORT)
    shares = np.array(pairing.nominal_vmd_bin_shares(cfg))
    emp, inside = natural_vmd_shares(cfg, 40_000, 17)
    assert np.all(np.abs(emp - shares) < 5 * np.sqrt(shares * (1 - shares) / inside) + 2e-3), \
        (emp, shares, inside)
    assert np.isclose(pairing.vmd_normalizer(cfg), shares @ (np.array(cfg.vmd_proportions)
                                                             / max(cfg.vmd_proportions)))


def test_the_weights_give_back_the_nominal_miss_distances(model_file):
    """Over every pair that passed the vertical rejection (the encounters, and the pairs the
    checks after the draw refused), drawn as a batch draws them: the mean weight of the miss
    distances is 1, and the weighted shares of the HMD bins are the nominal's (uniform) and of
    the VMD bins the pairs' own (plain sampling), within 4 standard errors of their means."""
    cfg = config_of(model_file, *SHORT)
    encs = [pairing.sample_encounter(cfg, np.random.default_rng([5, i])) for i in range(1200)]
    draws = np.array([(e.hmd_m / FT, e.vmd_m / FT, e.weight_hmd, e.weight_vmd) for e in encs]
                     + [d[1:] for e in encs for d in e.refused_draws])
    n = len(draws)
    assert n > len(encs)  # some pairs were refused after their draw
    w = draws[:, 2] * draws[:, 3]
    assert abs(w.mean() - 1) < 4 * w.std() / math.sqrt(n), (w.mean(), w.std())
    hmd, vmd = draws[:, 0], draws[:, 1]
    e_h = np.asarray(cfg.hmd_edges_ft)
    nominal_h = np.diff(e_h) / (e_h[-1] - e_h[0])
    nominal_v, _ = natural_vmd_shares(cfg, 40_000, 23)
    for x, edges, nominal in ((hmd, e_h, nominal_h), (vmd, cfg.vmd_edges_ft, nominal_v)):
        j = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(nominal) - 1)
        for b in range(len(nominal)):
            terms = w * (j == b)  # the weighted share's terms: mean = the nominal share
            se = terms.std() / math.sqrt(n)
            assert abs(terms.mean() - nominal[b]) < 4 * se + 3e-3, (b, terms.mean(), nominal[b])


def test_filters_that_leave_no_pair_end_in_a_clear_error(model_file, monkeypatch):
    monkeypatch.setattr(pairing, "MAX_TRIALS", 64)
    cfg = dataclasses.replace(config_of(model_file, *SHORT), intruder_speed_kt=(299.0, 300.0))
    with pytest.raises(pairing.EncounterError, match="no intruder track in 64 of the model's "
                       "passes its filters"):
        pairing.sample_encounter(cfg, np.random.default_rng(0))
    cfg = dataclasses.replace(config_of(model_file, *SHORT), vmd_edges_ft=(
        -1500.0, -500.0, -100.0, 0.0, 100.0, 500.0, 1500.0), vmd_proportions=(0, 0, 1e-9, 0, 0,
                                                                                 0))
    with pytest.raises(pairing.EncounterError, match="no encounter in 64 trials"):
        pairing.sample_encounter(cfg, np.random.default_rng(0))
