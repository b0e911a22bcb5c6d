"""The thesis's own formulation, re-built to test explanations of where our numbers differ.

``body_frame_rrel`` runs the MSC-EKF the thesis's way: the state in the UAV's body (heading)
frame, the platform's coordinated turn entering as appendix B's input u_ct, and the frame
change after each step by appendix B's R_ct either as printed or transposed (the correct
change of frame, see tests/tracker/test_motion.py). Kinematic truth only (unbanked UAV, camera
along the body x-axis, so body-frame bearings are the camera's).
"""

from __future__ import annotations

import numpy as np

from tracker import ekf
from tracker.initialisation import initial_state
from tracker.motion import process_noise, transition

from ..run import batch, engine
from ..scenario import resolve


def _rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.kron(np.eye(2), r)


def body_frame_rrel(scenario_name, overrides, runs, seed, P0, printed_rotation):
    """RMSE of the relative range error per sample (K,) over ``runs`` runs."""
    sc = resolve(scenario_name, list(overrides))
    cfg = engine.tracker_config(sc)
    R = np.diag([cfg.sigma_az_rad**2, cfg.sigma_el_rad**2])
    errs = []
    for run in range(runs):
        enc = engine.simulate(sc, batch.run_seed(seed, run))
        r0, vc = engine.initial_guess(enc)
        heading = np.unwrap(np.arctan2(enc.uav_velocity[:, 1], enc.uav_velocity[:, 0]))
        speed = np.linalg.norm(enc.uav_velocity[:, :2], axis=1)
        k0 = int(np.argmax(enc.valid))
        z, P = initial_state(enc.az[k0], enc.el[k0], r0, vc), P0.copy()
        rrel = np.full(len(enc.t), np.nan)
        with np.errstate(all="ignore"):
            for k in range(k0, len(enc.t)):
                if k > k0:
                    dt = enc.t[k] - enc.t[k - 1]
                    th = heading[k] - heading[k - 1]  # platform turn over the step
                    v = speed[k - 1]
                    sw = np.sinc(th / np.pi)
                    cw = (1.0 - np.cos(th)) / th if abs(th) > 1e-12 else 0.0
                    # Appendix B's u_ct in our axes (y right, a right turn positive).
                    u = np.array([dt * v * (1 - sw), -dt * cw * v, 0.0,
                                  v * (1 - np.cos(th)), -v * np.sin(th), 0.0])
                    rot = _rotation(th) if printed_rotation else _rotation(th).T
                    z, P = ekf.predict(z, P, rot @ transition(0.0, dt), rot @ u,
                                       process_noise(dt, cfg.sigma_q))
                if enc.valid[k]:
                    res = ekf.update(z, P, np.array([enc.az[k], enc.el[k]]), R)
                    z, P = res.z, res.P
                rrel[k] = enc.z_true[k, 0] / z[0] - 1.0
        errs.append(rrel)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.nanmean(np.square(errs), axis=0))
