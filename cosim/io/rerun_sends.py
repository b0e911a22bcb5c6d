"""How a recording is sent to Rerun: the timeline, column sends of whole runs, static
archetypes, packed colours, line strips built as Arrow arrays, and line series that share one
entity.

Cost model (rerun-sdk 0.41): each chunk (one send_columns or one static log) costs about
0.15 ms to log and encode plus ~2 KB of schema and manifest in the file, whatever its size;
building columns in rerun's Python wrappers costs as much again. So the 3D entities carry their
colours and radii as columns of their own data chunk, related series share one entity (one
scalar instance per series), and the few static archetypes are built once per process.

Timeline ``time``: durations from the start of the run, in integer nanoseconds (times are
rounded to the nanosecond once, here).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import rerun as rr

TIMELINE = "time"


def ns(t):
    """Seconds to the integer-nanosecond durations of the timeline (rounded, not truncated:
    rerun's own float conversion truncates, which puts t = 41/10 s at 4099999999 ns)."""
    return np.round(np.asarray(t, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def send(rec, entity, t, columns):
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ns(t))],
                     columns=list(columns), strict=True)


def static(rec, entity, *archetypes):
    rec.log(entity, *archetypes, static=True, strict=True)


def rgba(color):
    """A colour (r, g, b[, a]) as rerun's packed 0xRRGGBBAA."""
    r, g, b, *a = color
    return np.uint32((r << 24) | (g << 16) | (b << 8) | (a[0] if a else 255))


_STRIP_TYPE = rr.components.LineStrip3DBatch._ARROW_DATATYPE
_STRIP_TYPE_2D = rr.components.LineStrip2DBatch._ARROW_DATATYPE


def strip_array(points, lengths):
    """A LineStrip3D (or, for (n, 2) points, LineStrip2D) Arrow array of consecutive strips of
    ``lengths`` points from ``points`` (built directly: rerun's own conversion goes strip by
    strip in Python)."""
    points = np.asarray(points)
    kind = _STRIP_TYPE_2D if points.ndim == 2 and points.shape[1] == 2 else _STRIP_TYPE
    flat = pa.array(np.ascontiguousarray(points, np.float32).reshape(-1), pa.float32())
    inner = pa.FixedSizeListArray.from_arrays(flat, type=kind.value_type)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), inner, type=kind)


def send_strips(rec, entity, t, points, point_counts, strips_per_row, color, width=1.5):
    """Line strips, one row per time: row k holds ``strips_per_row[k]`` strips (0: the row
    clears the entity), whose point counts are the next entries of ``point_counts``. Points
    (n, 2) make 2D strips."""
    n = len(point_counts)
    archetype = (rr.LineStrips2D if np.asarray(points).ndim == 2 and np.asarray(points).shape[1]
                 == 2 else rr.LineStrips3D)
    columns = archetype.columns(
        strips=strip_array(points, point_counts), colors=np.full(n, rgba(color)),
        radii=np.full(n, rr.Radius.ui_points(width), np.float32))
    send(rec, entity, t, columns.partition(np.asarray(strips_per_row, int)))


@dataclass
class Series:
    """Line series that share one plot entity: values (n, m) on the times t (n,), NaN where a
    series has no value; one name, colour and width per series; ``step``: drawn as steps (the
    value held until the next sample) instead of straight lines."""

    t: np.ndarray
    values: np.ndarray
    names: list
    colors: list
    widths: list
    step: bool = False


def line_series(rec, entity, t, values, names, colors, widths, step=False):
    """Line series sharing one entity: ``values`` (n, m), one scalar instance per series, NaN
    where a series has no value (the viewer draws a gap; every row keeps all m instances, as
    the viewer warns about a count that varies). Rows where no series has a value are left
    out. Returns [entity], or [] if nothing was logged."""
    v = np.asarray(values, float).reshape(len(t), -1)
    keep = np.any(np.isfinite(v), axis=1)
    if not keep.any():
        return []
    static(rec, entity, series_style(tuple(names), tuple(colors), tuple(widths), step))
    send(rec, entity, t[keep], rr.Scalars.columns(scalars=v[keep].reshape(-1)).partition(
        np.full(int(keep.sum()), v.shape[1])))
    return [entity]


def log_series(rec, series):
    """Log {entity: Series}; returns the entities logged."""
    out = []
    for entity, s in series.items():
        out += line_series(rec, entity, np.asarray(s.t, float), s.values, s.names, s.colors,
                       s.widths, s.step)
    return out


@functools.lru_cache(maxsize=64)
def series_style(names, colors, widths, step=False):
    return rr.SeriesLines(names=list(names), colors=list(colors), widths=list(widths),
                          interpolation_mode="StepAfter" if step else None)
