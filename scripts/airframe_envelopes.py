"""Measure what each stock airframe of ``AIRCRAFT_TYPES`` flies in steady flight, with JSBSim's
own trim (``cosim.truth.envelope``): per altitude and true airspeed, the steepest steady climb
and descent (m/s), NaN where it does not trim level. It prints the ``FlightEnvelope`` tables
that ``cosim/truth/aircraft.py`` holds (docs/traffic.md, "The flight").

    python scripts/airframe_envelopes.py            # the tables in aircraft.py (minutes)
    python scripts/airframe_envelopes.py --quick    # the T-6 at one altitude, two speeds
"""

from __future__ import annotations

import argparse
import textwrap

import numpy as np

from cosim.truth.envelope import measure

ALTITUDES_M = (150.0, 1000.0, 2000.0, 3000.0)  # above the gear of a fixed-gear airframe
SPEEDS_KT = {"c172x": tuple(range(40, 140, 10)), "t6texan2": tuple(range(60, 340, 20))}


def _tuple(values, indent):
    """A tuple literal wrapped within 99 columns, NAN where the aircraft does not trim."""
    cells = ["NAN" if not np.isfinite(x) else f"{x:.2f}" for x in values]
    return textwrap.fill(", ".join(cells), 99 - indent, initial_indent="(",
                         subsequent_indent=" " * 1).replace("\n", "\n" + " " * indent) + "),"


def table(model, altitudes_m, speeds_kt):
    """The ``FlightEnvelope`` of ``model`` as aircraft.py holds it."""
    climb, descent = measure(model, altitudes_m, speeds_kt)
    out = [f"{model.upper()}_ENVELOPE = FlightEnvelope(",
           f"    altitudes_m={tuple(float(h) for h in altitudes_m)},",
           "    speeds_kt=" + _tuple([float(s) for s in speeds_kt], 14)[:-1].replace(
               ".00", ".0") + ","]
    for name, a in (("climb_mps", climb), ("descent_mps", descent)):
        out.append(f"    {name}=(")
        out += ["        " + _tuple(r, 8) for r in a]
        out.append("    ),")
    return "\n".join(out) + "\n)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one altitude, two speeds")
    ap.add_argument("--model", action="append", help="airframe (default: every one)")
    args = ap.parse_args(argv)
    # --quick: the T-6 alone (its trims take milliseconds; the c172x's about a second)
    for model in args.model or (["t6texan2"] if args.quick else list(SPEEDS_KT)):
        speeds = SPEEDS_KT[model]
        if args.quick:
            print(table(model, ALTITUDES_M[1:2], speeds[2:4]), flush=True)
        else:
            print(table(model, ALTITUDES_M, speeds), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
