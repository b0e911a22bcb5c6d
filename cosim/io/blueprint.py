"""The layout a run's recording opens on (``default_blueprint``): a 3D view framing both
aircraft, the map and the camera's view below it, and beside them a grid of the time series,
the IMM models' colour key and the events."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import rerun.blueprint as rrb

from .estimates import MODEL_KEY, MODEL_KEY_SPACING, SENSOR
from .events import EVENTS
from .legends import legend_placement
from .plots import PLOTS, sigma_axis, statistic_axis, time_series
from .rerun_sends import TIMELINE
from .risk_recording import daa_series
from .scene import has_truth, initial_range
from .trajectories import MAP, TARGET, WORLD, map_xy


def encounter_bounds(enc):
    """(centre, size) of the box holding both aircraft's paths (the own-ship's alone without
    truth, with the initial guess's range around it)."""
    pts = [np.asarray(enc.uav_position, float)]
    if has_truth(enc):
        pts.append(np.asarray(enc.target_position, float))
    p = np.concatenate(pts)
    lo, hi = p.min(axis=0), p.max(axis=0)
    scale = initial_range(enc)
    if not has_truth(enc):
        lo, hi = lo - 0.5 * scale, hi + 0.5 * scale
    size = max(float(np.max(hi - lo)), 0.2 * scale)
    return 0.5 * (lo + hi), size


@dataclass
class PlotSpec:
    """One time-series view: its title, the plot entities it shows, its y range and whether
    it has a legend (``legend=False``: the title names the series and their colours)."""

    name: str
    entities: list
    y_range: tuple
    legend: bool = True


# Layout (default_blueprint), on a 1920 x 1080 screen; the legend placement sizes the plots from
# it (a larger screen only leaves more room).
SCREEN_PX = (1920.0, 1080.0)
SCREEN_CHROME_PX = 60.0  # the viewer's top bar and the collapsed time panel
PLOT_CHROME_PX = (50.0, 48.0)  # a plot's y-axis labels; its title bar and time-axis labels
COLUMN_SHARES = (5.0, 4.0)  # the 3D view, map and camera; the plots and events
LEFT_ROW_SHARES = (3.0, 2.0)  # the 3D view; the map and camera row
SIDE_ROW_SHARES = (1.0, 2.0)  # the camera view; the close-up and autopilot tabs
KEY_ROW_PX = 64.0  # the IMM models' key under the plots
EVENTS_ROW_PX = 280.0  # the events under the plots (and key): nine rows and more
TAB_BAR_PX = 24.0


def plot_specs(enc, series):
    """The plots of the grid, in order, from the logged ``series`` ({entity: Series})."""
    g = enc.scenario.get("geometry", {})
    scale = float(g.get("range_m", 3000.0))
    duration = float(enc.t[-1])
    truth = has_truth(enc)
    have = set(series)
    specs = [PlotSpec("Range (m): truth grey, estimate green, +-1 sigma" if truth else
                      "Range (m): estimate green, +-1 sigma", [f"{PLOTS}/range"],
                      (0.0, 1.5 * scale), legend=False)]
    sig = series[f"{PLOTS}/range_sigma"].values
    specs.append(PlotSpec("Range sigma (m): green; |r_est - r|: grey" if truth else
                          "Range sigma (m), first order", [f"{PLOTS}/range_sigma"],
                          sigma_axis(sig), legend=False))
    if truth:
        specs.append(PlotSpec("Relative range error (r_est - r) / r", [f"{PLOTS}/range_error"],
                              (-1.0, 1.0), legend=False))
    specs.append(PlotSpec("Time to go (s): truth grey, estimate green" if truth else
                          "Time to go (s), estimate", [f"{PLOTS}/time_to_go"],
                          (-5.0, 1.5 * duration), legend=False))
    for key, dof in (("nees", 6), ("nis", 2)):
        if f"{PLOTS}/{key}" in have:
            values = series[f"{PLOTS}/{key}"].values[:, 0]
            specs.append(PlotSpec(f"{key.upper()} ({dof} dof), 95 % band grey",
                                  [f"{PLOTS}/{key}"], statistic_axis(values, dof),
                                  legend=False))
    daa = [e for e in (f"{PLOTS}/daa/probability", f"{PLOTS}/daa/alert") if e in have]
    if daa:
        specs.append(PlotSpec("DAA: p_lowc red, p_nmac purple, alert orange (0/1)", daa,
                              (-0.05, 1.1), legend=False))
    if f"{PLOTS}/daa/miss" in have:
        specs.append(PlotSpec("DAA miss (m): horiz. red, 16/84 % grey, vert. blue",
                              [f"{PLOTS}/daa/miss"], (-0.2 * scale, 0.8 * scale),
                              legend=False))
    if f"{PLOTS}/model_probability" in have:
        specs.append(PlotSpec("IMM model probabilities (colours: key below)",
                              [f"{PLOTS}/model_probability"], (-0.02, 1.02), legend=False))
    if f"{PLOTS}/range_models" in have:
        specs.append(PlotSpec("IMM per-model range (m)", [f"{PLOTS}/range_models"],
                              (0.0, 1.5 * scale), legend=False))
    return specs


def autopilot_specs(series):
    out = []
    for side, label in (("uav", "UAV"), ("target", "Intruder")):
        entity = f"{PLOTS}/autopilot/{side}"
        if entity in series:
            v = series[entity].values
            lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
            pad = 0.05 * max(hi - lo, 1.0)
            out.append(PlotSpec(f"{label} autopilot", [entity],
                                (lo - pad, hi + pad)))
    return out


def _combined(series, entities):
    """Times, values (n, m) and names of the series of ``entities``, on the first's times."""
    t = np.asarray(series[entities[0]].t, float)
    values = np.column_stack([np.asarray(series[e].values, float).reshape(len(t), -1)
                              for e in entities])
    names = [n for e in entities for n in series[e].names]
    return t, values, names


def run_window(t_range):
    """The time axis every plot opens on: the run's window ``t_range`` (s, from its first to
    its last sample), the same in every view (an axis the viewer fits by itself differs from
    plot to plot, and reaches into negative time)."""
    start, end = (rrb.TimeRangeBoundary.absolute(seconds=float(x)) for x in t_range)
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=start, end=end))


def time_series_view(spec, series, t_range, plot_px):
    """A TimeSeriesView of ``spec`` on the run's window ``t_range``: its legend hidden, or
    where it covers no data (``legend_placement``, which may widen the y range)."""
    y_range, legend = spec.y_range, rrb.PlotLegend(visible=False)
    if spec.legend:
        t, values, names = _combined(series, spec.entities)
        y_range, corner = legend_placement(t, values, t_range, spec.y_range, names, plot_px)
        legend = rrb.PlotLegend(corner=getattr(rrb.components.Corner2D, corner), visible=True)
    if len(spec.entities) == 1:
        origin, contents = spec.entities[0], "$origin/**"
    else:
        origin = os.path.commonpath(spec.entities)
        contents = [f"+ {e}" for e in spec.entities]
    return rrb.TimeSeriesView(origin=origin, contents=contents, name=spec.name,
                              axis_x=run_window(t_range), axis_y=rrb.ScalarAxis(range=y_range),
                              plot_legend=legend)


def default_blueprint(enc, res, i=0):
    """The layout the file opens on: a 3D view that frames the whole encounter and, below it, a
    top-down map beside the camera's view over the intruder close-up and the autopilots (tabs);
    beside them a grid of time series, the IMM models' colour key and the events."""
    g = enc.scenario.get("geometry", {})
    scale = float(g.get("range_m", 3000.0))
    truth = has_truth(enc)
    heading = math.radians(float(g.get("uav_heading_deg", 0.0))) if truth else float(
        np.arctan2(enc.uav_velocity[0, 1], enc.uav_velocity[0, 0]))
    fwd = np.array([math.cos(heading), math.sin(heading), 0.0])
    right = np.array([-math.sin(heading), math.cos(heading), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    # The 3D eye: behind, left of and above the box of both paths, looking at its centre, so
    # both aircraft stay on screen whatever the geometry (it does not follow the UAV).
    centre, size = encounter_bounds(enc)
    view3d = rrb.Spatial3DView(
        origin=WORLD, name="Encounter (NED, m)",
        eye_controls=rrb.EyeControls3D(
            position=centre + size * (-0.75 * fwd - 0.55 * right + 0.55 * up),
            look_target=centre, eye_up=up))
    c2 = map_xy(centre[None])[0]
    half = 0.6 * size
    map_view = rrb.Spatial2DView(
        origin=MAP, name="Map (east, north up; m)",
        visual_bounds=rrb.VisualBounds2D(x_range=[c2[0] - half, c2[0] + half],
                                         y_range=[c2[1] - half, c2[1] + half]))
    sen = enc.scenario["sensor"]
    a, e = float(sen["fov_az_deg"]), float(sen["fov_el_deg"])
    sensor_view = rrb.Spatial2DView(
        origin=SENSOR, name="Camera view (az right, el up; deg)",
        visual_bounds=rrb.VisualBounds2D(x_range=[-1.05 * a, 1.05 * a],
                                         y_range=[-1.6 * e, 1.6 * e]))
    series = time_series(enc, res, i)
    series.update(daa_series(enc, getattr(res, "daa", None), i))
    t_range = (float(enc.t[0]), float(enc.t[-1]))
    specs = plot_specs(enc, series)
    m = res.model_probabilities.shape[2]
    # Plot sizes on the reference screen, for the legends.
    height = SCREEN_PX[1] - SCREEN_CHROME_PX
    right_w = SCREEN_PX[0] * COLUMN_SHARES[1] / sum(COLUMN_SHARES)
    grid_h = height - EVENTS_ROW_PX - (KEY_ROW_PX if m > 1 else 0.0)
    avoid_views = []
    if getattr(res, "loop", None) is not None and res.loop.facts[i]["avoid_decisions"]:
        hidden = rrb.PlotLegend(visible=False)
        avoid_views = [
            rrb.TimeSeriesView(origin=f"{PLOTS}/avoid/heading", name="Avoidance: heading (deg)",
                               axis_x=run_window(t_range), plot_legend=hidden),
            rrb.TimeSeriesView(origin=f"{PLOTS}/avoid/turn",
                               name="Avoidance: turn rate (deg/s), bank (deg)",
                               axis_x=run_window(t_range), plot_legend=hidden),
            rrb.BarChartView(origin=f"{PLOTS}/avoid/bands", plot_legend=hidden,
                             name="Bands: p_lowc per turn (deg, + right)")]
        if res.loop.facts[i].get("max_altitude_change_m"):  # a vertical maneuver flew
            avoid_views.append(rrb.TimeSeriesView(
                origin=f"{PLOTS}/avoid/vertical", name="Avoidance: height (m), vertical speed",
                axis_x=run_window(t_range), plot_legend=hidden))
    rows = math.ceil((len(specs) + len(avoid_views)) / 2)
    plot_px = (right_w / 2 - PLOT_CHROME_PX[0], grid_h / rows - PLOT_CHROME_PX[1])
    plots = [time_series_view(s, series, t_range, plot_px) for s in specs] + avoid_views
    tabs = []
    if truth:
        # A close-up following the intruder, from its right and above: the estimate and its
        # ellipsoid (a needle along the line of sight once the angles are known) by the truth.
        q0 = enc.target_position[0]
        tabs.append(rrb.Spatial3DView(
            origin=WORLD, name="Close-up (m)",
            eye_controls=rrb.EyeControls3D(
                position=q0 + scale * (0.01 * fwd + 0.05 * right + 0.03 * up), look_target=q0,
                eye_up=up, tracking_entity=TARGET)))
    left_w = SCREEN_PX[0] - right_w
    tab_px = (left_w / 2 - PLOT_CHROME_PX[0],
              height * LEFT_ROW_SHARES[1] / sum(LEFT_ROW_SHARES) * SIDE_ROW_SHARES[1]
              / sum(SIDE_ROW_SHARES) - TAB_BAR_PX - PLOT_CHROME_PX[1])
    tabs += [time_series_view(s, series, t_range, tab_px) for s in autopilot_specs(series)]
    side = [sensor_view]
    if tabs:
        side.append(rrb.Tabs(*tabs, active_tab=0) if len(tabs) > 1 else tabs[0])
    side_view = (rrb.Vertical(*side, row_shares=list(SIDE_ROW_SHARES)) if len(side) > 1
                 else sensor_view)
    left = rrb.Vertical(view3d, rrb.Horizontal(map_view, side_view),
                        row_shares=list(LEFT_ROW_SHARES))
    right_col, shares = [rrb.Grid(*plots, grid_columns=2)], [grid_h]
    if m > 1:
        right_col.append(rrb.Spatial2DView(origin=MODEL_KEY, name="IMM models (colour key)",
                                           visual_bounds=model_key_bounds(m)))
        shares.append(KEY_ROW_PX)
    right_col.append(rrb.TextLogView(
        origin=EVENTS, name="Events",
        columns=rrb.archetypes.TextLogColumns(
            timeline_columns=[rrb.components.TimelineColumn(TIMELINE, visible=False)],
            text_log_columns=[rrb.components.TextLogColumn("LogLevel"),
                              rrb.components.TextLogColumn("Body")]),
        format_options=rrb.archetypes.TextLogFormat(monospace_body=True)))
    shares.append(EVENTS_ROW_PX)
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Vertical(*right_col, row_shares=shares),
                       column_shares=list(COLUMN_SHARES)),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def model_key_bounds(m):
    half = 0.5 * MODEL_KEY_SPACING
    return rrb.VisualBounds2D(x_range=[-half, MODEL_KEY_SPACING * (m - 1) + half],
                              y_range=[-1.0, 1.5])
