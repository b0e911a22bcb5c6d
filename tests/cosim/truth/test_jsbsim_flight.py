"""The fast flight loop (cosim.truth.jsbsim) against the plain per-frame Aircraft API.

The loop reads property nodes into flat lists, plans the commands ahead and flies each aircraft
in turn; the reference here builds an ``AircraftState`` every frame and flies both aircraft in
lockstep, as the engine did before. Both must give the same bits."""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from cosim.scenario import resolve
from cosim.truth import jsbsim as jsbsim_truth
from cosim.truth.aircraft import RATE_HZ, Aircraft, Geodetic
from cosim.truth.kinematic import target_start

# A climbing target in a rate table then a turn; the UAV in an S-turn; 20 Hz samples
OVERRIDES = [
    "duration_s=4", "sensor.rate_hz=20", "geometry.el0_deg=-8", "geometry.beta_deg=2",
    'uav.maneuvers=[{kind="s-turn", start_s=0.5, duration_s=2, direction="left", rate_dps=6}]',
    'target.maneuvers=[{kind="rate-table", times_s=[0.3, 1.0, 1.6], rates_dps=[4, -3]}, '
    '{kind="ct", start_s=2.5, duration_s=1, direction="right", rate_dps=7}]',
]


def reference_flight(sc):
    """Both aircraft stepped together through Aircraft.state() / set_turn_rate / step."""
    g = sc["geometry"]
    every = jsbsim_truth.steps_per_sample(sc["sensor"]["rate_hz"])
    n_frames = round(sc["duration_s"] * RATE_HZ)
    origin = Geodetic(math.radians(g["origin_lat_deg"]), math.radians(g["origin_lon_deg"]), 0.0)
    heading = math.radians(g["uav_heading_deg"])
    rel, v_tgt = target_start(g["range_m"], math.radians(g["az0_deg"]), math.radians(g["el0_deg"]),
                              math.radians(g["alpha_deg"]), math.radians(g["beta_deg"]),
                              g["target_speed_mps"], heading)
    start = np.array([0.0, 0.0, -g["altitude_m"]])
    planes = {
        "uav": Aircraft("c172x", origin=origin, airspeed_mps=g["uav_speed_mps"],
                        heading_rad=heading, start_ned_m=start),
        "target": Aircraft("t6texan2", origin=origin, airspeed_mps=float(np.linalg.norm(v_tgt)),
                           heading_rad=math.atan2(v_tgt[1], v_tgt[0]), start_ned_m=start + rel,
                           flight_path_rad=math.atan2(-v_tgt[2], math.hypot(v_tgt[0], v_tgt[1]))),
    }
    climb = {"uav": 0.0, "target": -float(v_tgt[2])}
    commanders = {s: jsbsim_truth.ManeuverCommander(sc[s]["maneuvers"]) for s in planes}
    h0 = {s: a.state().altitude_m for s, a in planes.items()}
    rows = {s: [] for s in planes}
    rotations = {s: [] for s in planes}
    for frame in range(n_frames + 1):
        t = frame / RATE_HZ
        for s, a in planes.items():
            state = a.state()
            rows[s].append(state)
            if frame % every == 0:
                rotations[s].append(a.body_to_ned())
            if frame < n_frames:
                a.set_turn_rate(commanders[s].turn_rate(t, state.track_rad))
                if climb[s]:
                    a.set_climb(h0[s] + climb[s] * (t + 1.0 / RATE_HZ), climb[s])
        if frame < n_frames:
            for a in planes.values():
                a.step()
    return rows, rotations, every


def test_the_fast_loop_flies_the_same_bits_as_the_per_frame_api():
    """Positions, velocities and every column bit for bit; the attitude to rounding."""
    sc = resolve("jsbsim-A", OVERRIDES)
    flight = jsbsim_truth._fly_cached(jsbsim_truth._truth_key(sc))
    rows, rotations, every = reference_flight(sc)
    assert abs(rows["target"][-1].altitude_m - rows["target"][0].altitude_m) > 5.0  # climbs
    for side in ("uav", "target"):
        r = rows[side]
        full = {k: np.array([getattr(s, k) for s in r]) for k in r[0].as_dict()}
        for k in ("north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "yaw_rad"):
            np.testing.assert_array_equal(flight.full_rate[f"{side}_{k}"], full[k], err_msg=k)
        pos = np.column_stack([full["north_m"], full["east_m"], full["down_m"]])[::every]
        vel = np.column_stack([full["v_north_mps"], full["v_east_mps"],
                               full["v_down_mps"]])[::every]
        np.testing.assert_array_equal(getattr(flight, f"{side}_position"), pos)
        np.testing.assert_array_equal(getattr(flight, f"{side}_velocity"), vel)
        # The attitude from JSBSim's Euler angles and geodetic position (its Tec2b to rounding,
        # without a matrix through the binding per sample): equal to 1e-10 rad (JSBSim's geodetic
        # latitude is good to about 1e-12 rad), not bit for bit.
        att = Rotation.from_matrix(np.array(rotations[side])).as_euler("ZYX")[:, ::-1]
        np.testing.assert_allclose(getattr(flight, f"{side}_attitude"), att, rtol=0, atol=1e-10)
        for k in jsbsim_truth.SAMPLE_FIELDS:
            np.testing.assert_array_equal(flight.columns[f"{side}_{k}"], full[k][::every],
                                          err_msg=k)
    # the maneuvers flew: the target's table and turn, the UAV's S-turn
    assert np.abs(flight.columns["target_turn_rate_cmd_rad_s"]).max() > math.radians(6.0)
    assert flight.columns["uav_turn_rate_cmd_rad_s"].min() < -math.radians(5.0)


def test_the_command_plan_follows_the_schedule_of_the_segments():
    """Rate tables against the kinematic truth's schedule (an independent reading of the same
    segments); heading maneuvers are handed to their HeadingLegs from their start frame on."""
    from cosim.truth.guidance import HeadingLegs
    from cosim.truth.maneuvers import schedule

    table = [{"kind": "rate-table", "times_s": [0.3, 1.0, 1.6], "rates_dps": [4.0, -3.0]},
             {"kind": "rate-table", "times_s": [2.0, 2.5], "rates_dps": [1.5]}]
    plan = jsbsim_truth.ManeuverCommander(table).plan(400)
    t = np.arange(400) / RATE_HZ
    np.testing.assert_allclose(plan, schedule(table).rate(t), rtol=0, atol=1e-15)
    assert all(type(r) is float for r in plan)
    turn = [{"kind": "s-turn", "start_s": 1.0, "duration_s": 2.0, "direction": "right",
             "rate_dps": 4.0}]
    plan = jsbsim_truth.ManeuverCommander(turn).plan(400)
    first = next(i for i, r in enumerate(plan) if isinstance(r, HeadingLegs))
    assert first == 120 and all(isinstance(r, HeadingLegs) for r in plan[first:])
    assert plan[:first] == [0.0] * first
    assert jsbsim_truth.ManeuverCommander([]).plan(5) == [0.0] * 5
