"""Our batched filters against the same filters assembled from filterpy's objects."""

import numpy as np

from tests.tracker.encounters import encounter, level_bearings
from tracker.initialisation import initial_state
from tracker.reference import FilterpyImm, FilterpyMscEkf
from tracker.track import TrackerConfig, track_batch


def reference_run(ref_cls, t, pu, vu, y, R, P0):
    ref = ref_cls(initial_state(y[0, 0], y[0, 1], 3300.0, 160.0), P0)
    out = np.empty((len(t), 6))
    if isinstance(ref, FilterpyImm):
        # Ours takes mu0 as the prior of the first bearing; IMMEstimator starts from mu0 @ M.
        ref.imm.cbar = ref.imm.mu.copy()
        for f in ref.filters:
            f.R = R[0]
        ref.imm.update(y[0])  # the first bearing updates the initial prior
        out[0] = ref.imm.x
    else:
        ref.f.update(y[0], HJacobian=lambda x: np.eye(6)[1:3], Hx=lambda x: x[1:3], R=R[0])
        out[0] = ref.f.x
    for k in range(1, len(t)):
        out[k] = ref.step(t[k] - t[k - 1], vu[k - 1], pu[k] - pu[k - 1], vu[k] - vu[k - 1],
                          y[k], R[k])
    return out


def test_msc_ekf_and_imm_match_their_filterpy_assemblies(rng):
    ct = [{"kind": "ct", "start_s": 8.0, "duration_s": 3.0, "direction": "right",
           "rate_dps": 10.0}]
    # The EKF on a straight target (a turning one drives its 1/r through zero, where our range
    # rule acts and filterpy has none); the IMM on a target turning 8-11 s.
    for name, ref_cls, turn in (("msc-ekf", FilterpyMscEkf, []), ("imm", FilterpyImm, ct)):
        t, pu, vu, att, zt = encounter(duration=14.0, target_turn=turn)
        y, R = level_bearings(zt, rng)
        cfg = TrackerConfig(filter=name, joseph=True, sigma_q=1e-4,  # filterpy: Joseph form
                            imm_models="thesis")
        P0 = cfg.initial_covariance(3000.0, 150.0, 100.0)
        ours = track_batch(t, y, R, pu[None], vu[None], cfg, 3300.0, 160.0, P0).z[0]
        ref = reference_run(ref_cls, t, pu, vu, y[0], R, P0)
        scale = np.abs(zt).max(axis=0)
        np.testing.assert_allclose(ours / scale, ref / scale, atol=1e-7, err_msg=name)
