"""Fly the autopilot checks of tests/cosim/truth/test_aircraft.py and print the measured figures.

For each aircraft at its study condition (c172x UAV at 50 m/s turning 4 deg/s, t6texan2
intruder at 100 m/s turning 10 deg/s, 1500 m), right and left: a steady turn after a step
command (measured 5-20 s into the turn), the roll-in time, and a 4 s S-turn flown to heading
targets beside the same S-turn flown on a timer; then 30 s of straight and level flight.

    python scripts/autopilot_check.py

``--envelope`` measures instead where each airframe trims straight and level, by altitude
(cosim.truth.aircraft.TRIM_ENVELOPES): a 10 m/s grid from 10 to 300 m/s, each edge bisected
to 0.25 m/s, printed rounded inward to 0.5 m/s.

    python scripts/autopilot_check.py --envelope [--models c172x] [--altitudes 1500,3000]
"""

from __future__ import annotations

import argparse
import math

from cosim.truth.autopilot_check import (
    CHECK_CONDITIONS,
    measure_s_turn,
    measure_straight_and_level,
    measure_turn,
)

S_TURN_S = 4.0


def trims(model, airspeed_mps, altitude_m):
    """Whether ``model`` trims straight and level at this true airspeed and altitude."""
    from cosim.truth.aircraft import Aircraft, Geodetic, TrimError

    try:
        Aircraft(model, origin=Geodetic(math.radians(58.41), math.radians(15.62), 0.0),
                 airspeed_mps=airspeed_mps, start_ned_m=(0.0, 0.0, -altitude_m))
    except TrimError:
        return False
    return True


def trim_envelope(model, altitude_m, grid=range(10, 301, 10), step=0.25):
    """(lowest, highest) airspeed that trims on the grid, each edge bisected to ``step``; None
    where none does."""
    ok = [v for v in grid if trims(model, float(v), altitude_m)]
    if not ok:
        return None

    def edge(inside, outside):
        while abs(outside - inside) > step:
            mid = 0.5 * (inside + outside)
            inside, outside = (mid, outside) if trims(model, mid, altitude_m) else (inside, mid)
        return inside

    return edge(float(ok[0]), ok[0] - float(grid.step)), edge(float(ok[-1]),
                                                               ok[-1] + float(grid.step))


def print_envelopes(models, altitudes):
    print("Straight and level trim envelope (true airspeed, m/s; rounded inward to 0.5)")
    print(f"{'aircraft':9} {'alt m':>6} {'lowest':>7} {'highest':>7}")
    for model in models:
        for alt in altitudes:
            env = trim_envelope(model, alt)
            if env is None:
                print(f"{model:9} {alt:6.0f} {'none':>7} {'none':>7}")
            else:
                lo, hi = math.ceil(env[0] * 2) / 2, math.floor(env[1] * 2) / 2
                print(f"{model:9} {alt:6.0f} {lo:7.1f} {hi:7.1f}")


def main(argv=None) -> None:
    parts = __doc__.split("\n\n")
    parser = argparse.ArgumentParser(
        description=" ".join(p.replace("\n", " ") for p in parts[:2]),
        epilog="examples:\n  python scripts/autopilot_check.py\n"
               "  python scripts/autopilot_check.py --envelope --models t6texan2 "
               "--altitudes 1500",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envelope", action="store_true",
                        help="measure the straight-and-level trim envelopes instead")
    parser.add_argument("--models", default=",".join(CHECK_CONDITIONS),
                        help="with --envelope: aircraft, comma-separated")
    parser.add_argument("--altitudes", default="100,1500,3000,5000,8000,12000",
                        help="with --envelope: altitudes in m, comma-separated")
    args = parser.parse_args(argv)
    if args.envelope:
        try:
            altitudes = [float(a) for a in args.altitudes.split(",")]
        except ValueError:
            parser.error(f"--altitudes: got {args.altitudes!r}; allowed: numbers, e.g. 1500,3000")
        from cosim.truth.aircraft import AIRCRAFT_TYPES

        models = args.models.split(",")
        unknown = [m for m in models if m not in AIRCRAFT_TYPES]
        if unknown:
            parser.error(f"--models: got {', '.join(unknown)}; allowed: "
                         + ", ".join(AIRCRAFT_TYPES))
        print_envelopes(models, altitudes)
        return
    header = (
        f"{'aircraft':9} {'side':5} {'cmd':>6} {'rate':>7} {'|beta|':>6} {'roll-in':>7} "
        f"{'alt':>5} {'speed':>5} {'bank':>5} {'roll-in':>7} {'S peak':>11} {'S end':>6} "
        f"{'timed':>6}"
    )
    units = (
        f"{'':9} {'':5} {'deg/s':>6} {'% cmd':>7} {'deg':>6} {'|beta|':>7} {'m':>5} "
        f"{'m/s':>5} {'deg':>5} {'s':>7} {'deg (kin)':>11} {'deg':>6} {'deg':>6}"
    )
    print(f"Steady turns (window 5-20 s into the turn) and {S_TURN_S:g} s S-turns")
    print(header)
    print(units)
    for model, (_, rate) in CHECK_CONDITIONS.items():
        for side, sign in (("right", 1.0), ("left", -1.0)):
            t = measure_turn(model, sign * rate)
            s = measure_s_turn(model, sign * rate, S_TURN_S)
            kinematic_peak = math.degrees(s.rate_rad_s * S_TURN_S / 2.0)
            print(
                f"{model:9} {side:5} {math.degrees(t.rate_cmd_rad_s):6.1f} "
                f"{100.0 * t.rate_ratio:7.2f} {math.degrees(t.max_abs_sideslip_rad):6.3f} "
                f"{math.degrees(t.max_abs_sideslip_roll_in_rad):7.2f} "
                f"{t.max_altitude_error_m:5.2f} {t.max_airspeed_error_mps:5.2f} "
                f"{math.degrees(t.steady_bank_rad):5.1f} {t.roll_in_s:7.2f} "
                f"{math.degrees(s.peak_offset_rad):5.1f} ({kinematic_peak:4.0f}) "
                f"{math.degrees(s.final_heading_error_rad):6.2f} "
                f"{math.degrees(s.timed_final_heading_error_rad):6.2f}"
            )
    print()
    print("Straight and level, 30 s")
    print(f"{'aircraft':9} {'alt m':>6} {'speed m/s':>9} {'|bank| deg':>10} {'track deg':>9}")
    for model in CHECK_CONDITIONS:
        f = measure_straight_and_level(model, 30.0)
        print(
            f"{model:9} {f.max_altitude_error_m:6.3f} {f.max_airspeed_error_mps:9.3f} "
            f"{math.degrees(f.max_abs_bank_rad):10.3f} {math.degrees(f.track_change_rad):9.3f}"
        )
    print()
    print(
        "rate: achieved track rate (slope of the track) over the command; |beta|: largest "
        "sideslip in the window; roll-in |beta|: largest from the step on; alt, speed: largest "
        "errors from the holds in the window; roll-in: step to 90 % of the steady bank; S peak: "
        "largest heading change (kinematic S-turn's); S end: heading error 6 s after the "
        "kinematic S-turn ends, flown to heading targets; timed: the same flown on a timer."
    )


if __name__ == "__main__":
    main()
