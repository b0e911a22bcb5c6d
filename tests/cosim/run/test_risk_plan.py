"""A staged risk study's plan without flights: its blocks in run order, their seeds, the
stopping rule's half-width, a study's definition checked."""

import numpy as np
import pytest

from cosim.run import risk_study
from cosim.scenario import resolve
from tracker import risk_ratio


def study(**kw):
    return risk_study.Study(resolve("thesis-C"), 1, **kw)


def test_blocks_are_fixed_in_run_order_and_grow_by_a_tenth():
    s = study(target_halfwidth=0.05, max_runs=5000, block_runs=100)
    blocks = list(s.blocks())
    assert [b[0] for b in blocks] == list(range(len(blocks)))
    assert all(b[1] == sum(x[2] for x in blocks[:i]) for i, b in enumerate(blocks))
    assert sum(b[2] for b in blocks) == 5000
    sizes = {first: size for _, first, size in blocks}
    assert sizes[0] == sizes[900] == 100 and sizes[1000] == 100 and sizes[1100] == 200
    assert all(size <= max(100, 0.1 * first + 100) for first, size in sizes.items())
    assert len(blocks) < 30
    # the plan is a function of the definition alone
    assert list(study(target_halfwidth=0.01, max_runs=5000, block_runs=100).blocks()) == blocks


def test_block_seeds_are_the_studys_for_block_0_and_distinct_after():
    seeds = [risk_study.block_seed(7, b) for b in range(200)]
    assert seeds[0] == 7 and len(set(seeds)) == 200
    assert all(0 <= s < 2**63 for s in seeds)
    assert seeds == [risk_study.block_seed(7, b) for b in range(200)]
    assert risk_study.block_seed(8, 1) != seeds[1]


def test_the_stopping_half_width_waits_for_events_and_does_not_trust_zero():
    w = np.ones(400)
    n = np.zeros(400, bool)
    n[:19] = True
    m = np.zeros(400, bool)
    s = risk_ratio.ratio_summary(m, n, w)
    assert risk_study.stopping_halfwidth(s, n, w) is None  # 19 < 20 nominal NMACs
    n[:40] = True
    s = risk_ratio.ratio_summary(m, n, w)
    assert s["ratio"]["ci95"] == [0.0, 0.0]  # the bootstrap's interval without an event
    assert risk_study.stopping_halfwidth(s, n, w) == pytest.approx(1.84 / 40)
    m[:10] = True
    s = risk_ratio.ratio_summary(m, n, w)
    lo, hi = s["ratio"]["ci95"]
    assert risk_study.stopping_halfwidth(s, n, w) == pytest.approx((hi - lo) / 2)


@pytest.mark.parametrize("kw, words", [
    ({}, "allowed: --runs N (a fixed study) or --target-halfwidth H --max-runs N"),
    ({"runs": 5, "target_halfwidth": 0.1, "max_runs": 9}, "allowed: --runs N"),
    ({"target_halfwidth": 0.1}, "--target-halfwidth and --max-runs: allowed only together"),
    ({"runs": 5, "proposal": "clever"}, "--proposal: got 'clever'"),
    ({"target_halfwidth": -1.0, "max_runs": 9}, "--target-halfwidth: got -1.0"),
    ({"runs": 0}, "--runs: got 0"),
])
def test_a_studys_definition_is_checked(kw, words):
    assert words in study(**kw).problem()
