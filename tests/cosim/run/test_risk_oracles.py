"""The oracle arms of the closed loop: the sensor-oracle knows the truth only from the camera's
first detection and only while the camera sees the intruder (coasting straight otherwise); the
oracle's probabilities are the truth's indicators, sharp to a tenth of a per cent of the
well-clear radius."""

import numpy as np
import pytest

from cosim.run import batch, closed_loop
from cosim.scenario import resolve
from tracker import daa
from tracker.msc import cartesian_to_msc

# Kinematic head-on, 4.5 km apart, closing at 150 m/s, passing 60 m right at 30 s
HEAD_ON = ["geometry.kind=\"cpa\"", "geometry.t_cpa_s=30", "geometry.hmd_m=60",
           "geometry.vmd_m=0", "geometry.relative_heading_deg=180", "duration_s=36",
           "uav.maneuvers=[]", "daa.samples=8"]


def fly(scenario, arm, runs=(0, 1), seed=5):
    return closed_loop.fly_chunk(scenario, [batch.run_seed(seed, r) for r in runs],
                                 list(runs), arm)


@pytest.fixture(scope="module")
def late_camera():
    """A camera that first sees the intruder at 2.5 km (about 13 s in) and then misses a
    frame in four: the truth knows the collision course from the start."""
    sc = resolve("thesis-C", [*HEAD_ON, "daa.avoid=\"turn\"", "sensor.detection_range_m=2500",
                              "sensor.detection_probability=0.75"])
    return {arm: fly(sc, arm) for arm in ("oracle", "sensor-oracle")}


def test_the_sensor_oracle_knows_the_truth_from_the_first_detection_and_coasts(late_camera):
    lr = late_camera["sensor-oracle"]
    z, P, live, components = lr.estimate
    assert components is None
    t = lr.track.t
    for i, enc in enumerate(lr.encounters):
        seen = np.asarray(enc.valid, bool)
        k0 = int(np.argmax(seen))
        assert seen.any() and 100 < k0 < 160  # first seen at 2.5 km, not at the start
        assert not live[i, :k0].any() and live[i, k0:].all()
        assert np.isnan(lr.p_lowc[i, :k0]).all() and np.isfinite(lr.p_lowc[i, k0:]).all()
        x = np.concatenate([enc.target_position - enc.uav_position,
                            enc.target_velocity - enc.uav_velocity], axis=1)
        gaps = 0
        for k in range(k0, len(t)):
            if seen[k]:
                last = k
            else:
                gaps += 1
            coast = x[last].copy()
            coast[:3] += (t[k] - t[last]) * x[last, 3:]
            np.testing.assert_allclose(z[i, k], cartesian_to_msc(coast[None])[0], rtol=1e-12,
                                       atol=1e-15)
        assert gaps > 20  # the coasting was exercised
        np.testing.assert_allclose(P[i, k0:], closed_loop.oracle_estimate(
            cartesian_to_msc_inverse(z[i, k0:]))[1], rtol=1e-9)


def cartesian_to_msc_inverse(z):
    from tracker.msc import msc_to_cartesian

    return msc_to_cartesian(z)


def test_the_sensor_oracle_acts_only_after_the_first_detection_the_oracle_before(late_camera):
    for i in range(2):
        enc = late_camera["sensor-oracle"].encounters[i]
        first_seen = enc.t[int(np.argmax(enc.valid))]
        oracle = late_camera["oracle"].facts[i]
        sensed = late_camera["sensor-oracle"].facts[i]
        assert oracle["avoid_start_s"] is not None and oracle["avoid_start_s"] < first_seen
        assert sensed["avoid_start_s"] is not None and sensed["avoid_start_s"] >= first_seen
        alert = late_camera["sensor-oracle"].alert[i]
        assert enc.t[int(np.argmax(alert))] >= first_seen


@pytest.mark.parametrize("margin, inside", [(1e-3, False), (-1e-3, True)])
def test_the_oracle_probability_is_the_truths_indicator(margin, inside):
    """Straight flights passing a thousandth of the well-clear radius outside (or inside) it:
    at every frame the oracle's p_lowc is 0 (or 1 while the loss lies ahead or is on, 0 after
    it), to 1e-6. A covariance blurred to three times its sigmas reads up to 1e-3 there."""
    dthr = daa.VOLUMES["do365-noncoop"].dthr_m
    sc = resolve("thesis-C", [*HEAD_ON, f"geometry.hmd_m={dthr * (1 + margin)!r}",
                              "uav.process_noise_mps2=0", "target.process_noise_mps2=0"])
    lr = fly(sc, "oracle", runs=(0,))
    enc = lr.encounters[0]
    rel = enc.target_position - enc.uav_position
    horizontal = np.hypot(rel[:, 0], rel[:, 1])
    assert horizontal.min() == pytest.approx(dthr * (1 + margin), abs=1e-6)
    p = lr.p_lowc[0]
    assert np.isfinite(p).all()
    if not inside:
        assert p.max() <= 1e-6
        return
    v = enc.target_velocity[0] - enc.uav_velocity[0]
    # the loss ends when the straight line leaves the cylinder
    a = v[0] ** 2 + v[1] ** 2
    b = 2 * (rel[0, 0] * v[0] + rel[0, 1] * v[1])
    c = horizontal[0] ** 2 - dthr ** 2
    t_exit = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    t = enc.t
    before, after = t < t_exit - 0.3, t > t_exit + 0.3
    assert before.sum() > 290 and after.any()
    assert p[before].min() >= 1 - 1e-6
    assert p[after].max() <= 1e-6
