"""The files of ``cosim encounters`` (docs/traffic.md): each encounter's tracks as CSV, one row
per aircraft and second, and one row of geometry and weights per encounter. Numbers are
written as Python's shortest round-trip text (the same floats give the same bytes)."""

from __future__ import annotations

import math

from .pairing import FT, Encounter

TRACK_COLUMNS = ("aircraft", "t_s", "north_m", "east_m", "altitude_m", "airspeed_mps",
                 "heading_deg", "vertical_rate_mps", "turn_rate_dps", "acceleration_mps2")
# Each column's meaning, for encounters.json and the docs
TRACK_UNITS = {
    "aircraft": "ownship | intruder",
    "t_s": "s since the encounter's start (the closest approach at t_cpa_s)",
    "north_m": "m, north of the own-ship's start",
    "east_m": "m, east of the own-ship's start",
    "altitude_m": "m above ground",
    "airspeed_mps": "m/s true airspeed at t_s (along the flight path; no wind)",
    "heading_deg": "deg clockwise from north at t_s, in [0, 360)",
    "vertical_rate_mps": "m/s, up, held over [t_s, t_s + 1)",
    "turn_rate_dps": "deg/s, positive to the right, held over [t_s, t_s + 1)",
    "acceleration_mps2": "m/s^2 along the flight path, held over [t_s, t_s + 1)",
}
INITIAL_KEYS = ("G", "A", "L", "v_kt", "vdot_kt_s", "hdot_ft_min", "psidot_deg_s",
                "altitude_ft")
GEOMETRY_COLUMNS = (
    "run", "weight", "weight_miss", "weight_hmd", "weight_vmd", "relative_speed_mps",
    "t_cpa_s", "hmd_m", "hmd_ft", "vmd_m", "vmd_ft", "relative_heading_deg", "flown_t_cpa_s",
    "flown_hmd_m", "flown_vmd_m", "initial_horizontal_m", "initial_vertical_m", "trials",
    *(f"intruder_{k}" for k in INITIAL_KEYS), *(f"ownship_{k}" for k in INITIAL_KEYS))
GEOMETRY_UNITS = {
    "weight": "the run's importance weight (run_facts.weight): weight_miss, times "
              "relative_speed_mps with weight.relative_speed",
    "weight_miss": "weight_hmd * weight_vmd: nominal over proposal density of the miss distances",
    "relative_speed_mps": "relative speed at the closest approach averaged over the relative "
                          "heading, m/s",
    "hmd_m": "signed horizontal miss at t_cpa_s as drawn, m; positive: the intruder on the "
             "own-ship's right",
    "vmd_m": "vertical miss at t_cpa_s, m; positive: the intruder above",
    "relative_heading_deg": "the intruder's heading minus the own-ship's at t_cpa_s, deg",
    "flown_t_cpa_s": "the horizontal closest approach of the tracks, s (and flown_hmd_m, "
                     "flown_vmd_m there, unsigned horizontally)",
    "initial_horizontal_m": "the aircraft's horizontal distance at t = 0, m (and vertical)",
    "trials": "pairs drawn for this encounter (the rejections included)",
    "intruder_*": "the model's initial values: G, A, L bins from 1, v kt, vdot kt/s, hdot "
                  "ft/min, psidot deg/s, the altitude drawn within the layer ft (ownship_*: "
                  "empty for the UAV on its plan)",
}


def _num(x):
    x = float(x)
    if not math.isfinite(x):
        return ""
    return repr(x + 0.0)  # no "-0.0"


def track_csv(enc: Encounter) -> str:
    lines = [",".join(TRACK_COLUMNS)]
    for name, trk in (("ownship", enc.ownship), ("intruder", enc.intruder)):
        cols = (trk.t_s, trk.north_m, trk.east_m, trk.altitude_m, trk.airspeed_mps,
                [math.degrees(h) for h in trk.heading_rad], trk.vertical_rate_mps,
                [math.degrees(w) for w in trk.turn_rate_rad_s], trk.acceleration_mps2)
        for row in zip(*cols, strict=True):
            lines.append(",".join([name, *(_num(x) for x in row)]))
    return "\n".join(lines) + "\n"


def geometry_row(run, enc: Encounter, weight):
    row = {"run": run, "weight": weight, "weight_miss": enc.weight_miss,
           "weight_hmd": enc.weight_hmd, "weight_vmd": enc.weight_vmd,
           "relative_speed_mps": enc.relative_speed_mps, "t_cpa_s": enc.t_cpa_s,
           "hmd_m": enc.hmd_m, "hmd_ft": enc.hmd_m / FT, "vmd_m": enc.vmd_m,
           "vmd_ft": enc.vmd_m / FT, "relative_heading_deg": enc.relative_heading_deg,
           "flown_t_cpa_s": enc.flown_t_cpa_s, "flown_hmd_m": enc.flown_hmd_m,
           "flown_vmd_m": enc.flown_vmd_m, "initial_horizontal_m": enc.initial_horizontal_m,
           "initial_vertical_m": enc.initial_vertical_m, "trials": enc.trials}
    for side, initial in (("intruder", enc.intruder_initial), ("ownship", enc.ownship_initial)):
        for k in INITIAL_KEYS:
            row[f"{side}_{k}"] = None if initial is None else initial[k]
    return row


def geometry_csv(rows) -> str:
    def cell(v):
        if v is None:
            return ""
        return str(v) if isinstance(v, int) else _num(v)

    lines = [",".join(GEOMETRY_COLUMNS)]
    lines += [",".join(cell(r[c]) for c in GEOMETRY_COLUMNS) for r in rows]
    return "\n".join(lines) + "\n"
