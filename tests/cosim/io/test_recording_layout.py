"""The recording's layout helpers on their own: legend placement, the IMM models' colours and
key, the events' time column, and the first-order range sigma against sampling."""

import numpy as np
import pytest

from cosim.io import estimates, events, legends, palette
from cosim.scenario import resolve, schema
from tests.cosim.io.test_recording import min_delta_e

PX = (380.0, 150.0)
NAMES = ["turn rate cmd (deg/s)", "turn rate (deg/s)", "bank cmd (deg)", "bank (deg)"]


def test_legend_goes_to_an_empty_corner():
    t = np.linspace(0.0, 20.0, 201)
    # High on the right half, low on the left: the top-left corner is free.
    v = np.where(t > 10.0, 0.95, 0.05)[:, None]
    y, corner = legends.legend_placement(t, v, (0.0, 20.0), (0.0, 1.0), NAMES, PX)
    assert (y, corner) == ((0.0, 1.0), "LeftTop")
    assert legends.legend_covers(t, v, (0.0, 20.0), y, NAMES, PX, corner) == 0
    assert legends.legend_covers(t, v, (0.0, 20.0), y, NAMES, PX, "RightTop") > 0


def test_legend_gets_headroom_where_every_corner_has_data():
    t = np.linspace(0.0, 20.0, 201)
    v = np.column_stack([np.sin(t), -np.sin(t)])  # fills the plot's height everywhere
    for c in legends.LEGEND_CORNERS:
        assert legends.legend_covers(t, v, (0.0, 20.0), (-1.0, 1.0), NAMES, PX, c) > 0
    y, corner = legends.legend_placement(t, v, (0.0, 20.0), (-1.0, 1.0), NAMES, PX)
    # The least headroom: a top corner, the y range widened upwards only.
    assert corner.endswith("Top") and y[0] == -1.0 and 1.0 < y[1] < 1.0 + 2.0 / (1 - 0.77)
    assert legends.legend_covers(t, v, (0.0, 20.0), y, NAMES, PX, corner) == 0
    # The box is the legend's: one row of 22 px per series, 6.5 px per character.
    wf, hf = legends.legend_box(NAMES, PX)
    assert hf == pytest.approx((18 + 4 * 22 + 8) / 150) and wf == pytest.approx(
        (44 + 6.5 * len(NAMES[0]) + 8) / 380)


@pytest.mark.parametrize("models, least", [
    (None, 30.0),  # the default seven: CV and CT +-5, 10, 15 deg/s
    ('"thesis"', 30.0),
    ("[0, 3, 6, 9, 12, 15, -3, -6]", 20.0),  # more right turns than warm colours
])
def test_model_colours_are_distinct(models, least):
    sets = ['tracker.filter="imm"'] + ([f"tracker.imm_models={models}"] if models else [])
    sc = resolve("thesis-A", sets)
    m = len(schema.imm_model_rates_dps(sc))
    colors = estimates.model_colors(sc, m)
    assert len(set(colors)) == m
    assert min_delta_e(colors) >= least
    assert colors == estimates.model_colors(sc, m)  # the same on every call
    rates = schema.imm_model_rates_dps(sc)
    # Right turns warm, left turns cool, in order of rate; CV light grey.
    assert colors[rates.index(0)] == palette.CV_MODEL_COLOR
    right = sorted((w, j) for j, w in enumerate(rates) if w > 0)
    for n, (_, j) in enumerate(right[:3]):
        assert colors[j] == palette.RIGHT_TURN_COLORS[n]
    left = sorted((-w, j) for j, w in enumerate(rates) if w < 0)
    for n, (_, j) in enumerate(left[:3]):
        assert colors[j] == palette.LEFT_TURN_COLORS[n]


def test_many_models_still_get_distinct_colours():
    sc = resolve("thesis-A", ['tracker.filter="imm"',
                              "tracker.imm_models=" + str(list(range(-20, 21, 2)))])
    m = len(schema.imm_model_rates_dps(sc))
    assert m == 21 and len(set(estimates.model_colors(sc, m))) == m


def test_model_key_is_one_row_by_rate():
    sc = resolve("thesis-A", ['tracker.filter="imm"'])
    rates = schema.imm_model_rates_dps(sc)
    xy = estimates.model_key_positions(sc, len(rates))
    assert list(np.argsort(xy[:, 0])) == list(np.argsort(rates)) and not xy[:, 1].any()
    assert np.allclose(np.diff(np.sort(xy[:, 0])), estimates.MODEL_KEY_SPACING)


def test_event_texts_lead_with_the_time_in_one_width():
    texts = events.event_texts([0.0, 5.0, 18.46, 123.4], ["a", "b", "c", "d"], 250.0)
    assert texts == ["  0.0 s  a", "  5.0 s  b", " 18.5 s  c", "123.4 s  d"]


def test_first_order_range_sigma_against_sampling():
    """sigma_range = sqrt(P11) / z1^2 is the delta method for r = 1/z1: against the sampled
    spread of 1/z1 it is right to 1 % where sigma_z1 / z1 is 1 % (a converged track), and
    under-states the spread (r's distribution is skewed) where it is 30 % (the start)."""
    rng = np.random.default_rng(7)
    z1 = 1.0 / 2000.0
    for rel, tol in ((0.01, 0.01), (0.3, None)):
        P = np.zeros((6, 6))
        P[0, 0] = (rel * z1) ** 2
        s = estimates.range_sigma(np.array([z1, 0, 0, 0, 0, 0]), P)
        assert s == pytest.approx(rel * 2000.0)
        draws = rng.normal(z1, rel * z1, 400_000)
        spread = np.std(1.0 / draws[draws > 0.2 * z1])
        if tol is not None:
            assert s == pytest.approx(spread, rel=tol)
        else:
            assert s < 0.8 * spread
