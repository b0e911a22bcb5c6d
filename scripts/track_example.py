"""Track a recorded encounter: the tracker's whole path on a file, as a user with flight data
would run it.

It writes out/example_record.csv (the thesis's scenario A: target 3 km ahead closing at
150 m/s, UAV right S-turn 5-9 s, 0.1 mrad noise, the camera along the body x-axis), loads it
back with ``tracker.load_record``, runs the MSC-EKF and the IMM from a 10 % wrong initial range
and prints the relative range error and its sigma once a second.

    python scripts/track_example.py [--out out] [--seed 1]

Any record in the documented format is tracked from the command line by ``cosim track FILE
--out DIR --init-range-m R --init-closing-speed-mps V`` (same defaults as the simulator).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cosim.sensing.camera import camera_bearings
from cosim.truth.kinematic import fly, heading_of, target_start
from cosim.truth.maneuvers import schedule
from tracker import BearingRecord, TrackerConfig, load_record, save_record, track_record
from tracker.msc import cartesian_to_msc


def write_example_record(path, seed):
    t = np.arange(0.0, 20.0 + 1e-9, 0.1)
    p0, v0 = target_start(3000.0, 0.0, 0.0, np.deg2rad(2.0), np.deg2rad(-2.0), 100.0)
    pu, vu = fly(t, [0.0, 0.0, -1500.0], [50.0, 0.0, 0.0], schedule(
        [{"kind": "s-turn", "start_s": 5.0, "duration_s": 4.0, "direction": "right",
          "rate_dps": 4.0}]))
    pt, vt = fly(t, p0 + [0.0, 0.0, -1500.0], v0)
    att = np.zeros((len(t), 3))
    att[:, 2] = heading_of(vu)
    az, el, valid = camera_bearings(pt - pu, att, [0.0, 0.0, 0.0], 1e-4, 1e-4,
                                    np.deg2rad(110.0), np.deg2rad(15.0),
                                    np.random.default_rng(seed))
    save_record(BearingRecord(t, az, el, valid, pu, vu, att, [0.0, 0.0, 0.0]), path)
    return cartesian_to_msc(np.concatenate([pt - pu, vt - vu], axis=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "example_record.csv"
    z_true = write_example_record(path, args.seed)
    record = load_record(path)
    print(f"record: {path} ({len(record)} rows, {int(record.valid.sum())} bearings)")
    results = {}
    for name in ("msc-ekf", "imm"):
        # the example's intruder flies straight in calm air: say so (the default, 0.7 m/s^2,
        # is for aircraft in turbulence)
        cfg = TrackerConfig(filter=name, p_init="P1", sigma_q=3e-3)
        results[name] = track_record(record, cfg, init_range_m=3300.0,
                                     init_closing_speed_mps=160.0)
    print(f"{'t [s]':>6s} {'range [m]':>10s} | " + " | ".join(
        f"{n + ' rrel':>12s} {'sigma':>7s}" for n in results))
    for k in range(0, len(record), 10):
        cells = []
        for res in results.values():
            if res.live[0, k]:
                z = res.z[0, k]
                rrel = z_true[k, 0] / z[0] - 1.0
                sigma = np.sqrt(res.P[0, k, 0, 0]) / z[0]  # sigma of 1/r relative to 1/r
                cells.append(f"{rrel:12.4f} {sigma:7.4f}")
            else:
                cells.append(f"{'(ended)':>12s} {'':>7s}")
        print(f"{record.t[k]:6.1f} {1.0 / z_true[k, 0]:10.1f} | " + " | ".join(cells))
    for name, res in results.items():
        why = res.end_reason[0] or "lived to the end"
        print(f"{name}: track {why}" + (f" at {res.end_time[0]:.1f} s" if res.end_reason[0]
                                         else ""))


if __name__ == "__main__":
    main()
