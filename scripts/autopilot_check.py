"""Fly the autopilot checks of tests/cosim/truth/test_aircraft.py and print the measured figures.

For each aircraft at its study condition (c172x UAV at 50 m/s turning 4 deg/s, t6texan2
intruder at 100 m/s turning 10 deg/s, 1500 m), right and left: a steady turn after a step
command (measured 5-20 s into the turn), the roll-in time, and a 4 s S-turn flown to heading
targets beside the same S-turn flown on a timer; then 30 s of straight and level flight.

    python scripts/autopilot_check.py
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


def main(argv=None) -> None:
    argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0] + " " + __doc__.split("\n\n")[1].replace("\n", " "),
        epilog="example:\n  python scripts/autopilot_check.py",
        formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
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
