"""Where a plot's legend goes so that it covers no data.

The viewer draws a plot's legend inside one corner of the plot, over the data. Its size in
pixels (measured on rerun 0.41's viewer): a row per series, a width by its longest name. The
plots' sizes come from the layout on a 1920 x 1080 screen (a larger screen only leaves more
room). ``legend_placement`` picks the corner whose legend box holds no data, or else widens
the y range at the top or bottom until one does.
"""

from __future__ import annotations

import numpy as np

LEGEND_ROW_PX = 22.0
LEGEND_CHAR_PX = 6.5
LEGEND_PAD_PX = (44.0, 18.0)  # width: the colour dot and margins; height: margins
LEGEND_MARGIN_PX = 8.0  # from the plot's corner
LEGEND_CORNERS = ("RightTop", "LeftTop", "RightBottom", "LeftBottom")  # in this preference


def legend_box(names, plot_px):
    """(width, height) of a legend as fractions of a plot of ``plot_px`` (w, h) pixels."""
    w = LEGEND_PAD_PX[0] + LEGEND_CHAR_PX * max(len(n) for n in names) + LEGEND_MARGIN_PX
    h = LEGEND_PAD_PX[1] + LEGEND_ROW_PX * len(names) + LEGEND_MARGIN_PX
    return w / plot_px[0], h / plot_px[1]


def _in_box(x, y, corner, box):
    """Points (x, y) in [0, 1]^2 plot coordinates inside the legend box at ``corner``."""
    wf, hf = box
    in_x = x >= 1.0 - wf if corner.startswith("Right") else x <= wf
    in_y = y >= 1.0 - hf if corner.endswith("Top") else y <= hf
    return in_x & in_y & (y >= 0.0) & (y <= 1.0)


def legend_covers(t, values, t_range, y_range, names, plot_px, corner):
    """How many data points of ``values`` (n, m) at times t the legend at ``corner`` covers."""
    x, y = _plot_coordinates(t, values, t_range, y_range)
    return int(np.count_nonzero(_in_box(x, y, corner, legend_box(names, plot_px))))


def _plot_coordinates(t, values, t_range, y_range):
    v = np.asarray(values, float).reshape(len(t), -1)
    tt = np.repeat(np.asarray(t, float), v.shape[1])
    v = v.reshape(-1)
    ok = np.isfinite(v)
    (t0, t1), (lo, hi) = t_range, y_range
    return (tt[ok] - t0) / max(t1 - t0, 1e-9), (v[ok] - lo) / max(hi - lo, 1e-12)


def legend_placement(t, values, t_range, y_range, names, plot_px):
    """(y_range, corner) for a plot's legend that covers no data point: the first corner of
    ``LEGEND_CORNERS`` whose box is empty, else the corner that needs the least headroom, with
    the y range widened at its side so that the data in the box's time span pass under (or
    over) it."""
    box = legend_box(names, plot_px)
    wf, hf = box
    x, y = _plot_coordinates(t, values, t_range, y_range)
    for corner in LEGEND_CORNERS:
        if not np.any(_in_box(x, y, corner, box)):
            return tuple(y_range), corner
    if hf >= 0.9:  # no headroom makes room: the legend is as tall as the plot
        return tuple(y_range), LEGEND_CORNERS[0]
    lo, hi = y_range
    best = None
    for corner in LEGEND_CORNERS:
        span = (x >= 1.0 - wf) if corner.startswith("Right") else (x <= wf)
        shown = span & (y >= 0.0) & (y <= 1.0)
        if corner.endswith("Top"):
            # data up to y_max must end below the box: lo + (y_max - lo) <= (1 - hf)(hi' - lo)
            top = float(y[shown].max())
            new = (lo, lo + (hi - lo) * top / (1.0 - hf) * 1.02)
        else:
            bottom = float(y[shown].min())
            new = (hi - (hi - lo) * (1.0 - bottom) / (1.0 - hf) * 1.02, hi)
        grow = (new[1] - new[0]) / (hi - lo)
        if best is None or grow < best[0]:
            best = (grow, new, corner)
    return best[1], best[2]
