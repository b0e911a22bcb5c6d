"""Random streams and what stays the same across machines (docs/design.md, Determinism).

- One machine: the same seed gives the same bytes with any workers or backend
  (tests/cosim/run/test_batch_scale.py).
- Any machine: the kinematic truth and the camera's bearings are bit for bit the same
  (``tracker.portable``): a stored hash, computed again here as this machine and as a machine
  unlike it (numpy's SIMD dispatch, the C library's FMA variants and OpenBLAS's kernels turned
  down), which rounds numpy's and the C library's transcendental functions differently.
- Any machine, to a stated tolerance: JSBSim's truth (relative 1e-9) and the tracker's metrics
  (relative 1e-6); stored values, and the two "machines" against each other.
"""

import hashlib
import json
import os
import platform
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.run import engine

# The streams before the realism streams were added; children of a run's SeedSequence are
# positional.
ORIGINAL_STREAMS = ("uav", "target", "sensor", "initial_errors", "sampling", "navigation")

# thesis-A with process noise, random initial errors and navigation attitude noise, 4 runs of
# seed 7; and a sampled, windy, turning variant with a turned and misaligned camera
BATCH = ["thesis-A", "--runs", "4", "--seed", "7", "--workers", "1",
         "--set", "uav.nav_attitude_noise_mrad=0.1", "--set", "tracker.random_initial_errors=true"]
VARIED = ["thesis-A", "--runs", "6", "--seed", "3", "--workers", "1",
          "--set", "uav.nav_attitude_noise_mrad=0.1", "--set", "sensor.mount_yaw_deg=12.5",
          "--set", "sensor.mount_pitch_deg=-3", "--set", "sensor.misalignment_sigma_mrad=2",
          "--set", "environment.wind_speed_mps=7", "--set", "environment.wind_from_deg=65",
          "--set", 'target.maneuvers=[{kind="s-turn", start_s=4, duration_s=10, '
                   'direction="left", rate_dps=6}]',
          "--set", 'sample={"geometry.uav_heading_deg" = {dist = "uniform", low = -180.0, '
                   'high = 180.0}, "geometry.az0_deg" = {dist = "uniform", low = -40.0, '
                   'high = 40.0}}']
JSBSIM = ["jsbsim-A", "--seed", "1", "--set", "duration_s=4"]

# sha256 of the truth and camera columns (truth_and_bearing_hash): the same on every machine
BATCH_HASH = "88b3af4140aaae652d6e8e12ba4df76bc53f45a2cc93f8135af188bbe95efce8"
VARIED_HASH = "f8511e66cbe667c8826e1f7989f68db660aafec727e46d4d14358a2e283e8e58"

# BATCH's runs 0-3 at 3 s and 12 s as the code before the realism models drew them (main at
# 56a6db6); the elementary functions changed since by an ulp here and there, the draws not
REFERENCE_ROWS = [30, 120, 281, 371, 532, 622, 783, 873]
REFERENCE = {
    "target_n_m": [2700.365506600263, 1801.463806224054, 2700.3653053627604, 1801.4598768205458,
                   2700.365415757568, 1801.460286666023, 2700.364857583656, 1801.4589781214925],
    "target_e_m": [10.463365494557848, 41.85213952347337, 10.463142805812014, 41.85451653748957,
                   10.463570076334667, 41.85527276967148, 10.46360210947518, 41.85605068931435],
    "target_d_m": [-1489.5304076969358, -1458.1221221626085, -1489.5300925840668,
                   -1458.119056310162, -1489.529695757919, -1458.1144137772544,
                   -1489.5306280791278, -1458.124702304518],
    "uav_n_m": [150.00009273700886, 599.3513034511583, 150.0005748536627, 599.3535267531679,
                149.99969364897646, 599.3523199533925, 149.99997612451506, 599.3486626981609],
    "uav_e_m": [-0.0001977109547786533, 13.936527822678327, -0.0005592133531178368,
                13.935779051306493, 0.00021876109551427725, 13.945540744493828,
                0.0002127467904213629, 13.939795916699174],
    "uav_yaw_rad": [-2.6272205627701646e-06, -1.2953558211388545e-05, -6.258824253268317e-06,
                    -3.8276748466666685e-06, 3.0562712374407862e-06, 1.6743529883595923e-05,
                    3.3875578191380117e-06, 1.0366151352218173e-06],
    "az_cam_rad": [0.004111381269066264, 0.023355697951500217, 0.004013561986841893,
                   0.023260603556141547, 0.004054040535414572, 0.023114411598558558,
                   0.00399951821255196, 0.0232925857837325],
    "el_cam_rad": [-0.004089775924570088, -0.03484569757391246, -0.004232616667850518,
                   -0.034780717060817534, -0.0039787610135411456, -0.034740302717459655,
                   -0.003942732798700609, -0.034604910935926665],
    "true_z1": [0.0003920940708472645, 0.0008311407190740364, 0.0003920941759590455,
                0.0008311448913425012, 0.00039209402332556723, 0.0008311437411031608,
                0.0003920941533566436, 0.0008311423143829402],
    "true_z2": [0.004102747174636306, 0.02321795611261588, 0.004102802701954449,
                0.023220673760991753, 0.004102663597860016, 0.02321315519022784,
                0.004102679868342996, 0.023218533008710948],
    "true_z5": [0.0016086728057533794, 0.005790237166311158, 0.001608753183616566,
                0.005790833806613019, 0.0016085736823697348, 0.005789122190995375,
                0.0016085936402427793, 0.005790459704755508],
}

# Stated tolerances across machines (measured between the two "machines" here: 1e-12 for the
# tracker's metrics, 1e-15 for JSBSim's positions)
TRACKER_RTOL = 1e-6
JSBSIM_RTOL = 1e-9
# BATCH's tracker metrics and JSBSIM's last sample; a change to the tracker or the autopilot
# that you mean moves them: print them with _measure(os.environ) and paste them here
TRACKER_REFERENCE = {"rrel_5": 0.23318215741945075, "rrel_10": 0.36702702776767804,
                     "rrel_15": 0.16978844833162526, "ttg_10": 18.72998706301518,
                     "anees": 12.208001763866147}
JSBSIM_REFERENCE = {"target": [2600.382435308991, 13.911792981835134, -1486.2255059965735],
                    "uav": [200.03974181563828, 0.19490109049403767, -1500.0298792345234],
                    "az_cam_rad": 0.0038347844818595136}


# The hashed columns under the names they had when the hash was taken (the run table's
# vocabulary changed since; docs/tables.md).
HASHED_AS = {**{f"z{j}_true": f"true_z{j}" for j in range(1, 7)},
             **{f"{who}_{axis}_m": f"{who}_{axis[0]}_m" for who in ("uav", "target")
                for axis in ("north", "east", "down")},
             "az_rad": "az_cam_rad", "el_rad": "el_cam_rad", "valid": "in_view"}


def truth_and_bearing_hash(path):
    """sha256 over the run table's truth and camera columns (the tracker's are left out: its
    defaults may change without changing what the runs draw)."""
    table = pq.read_table(path)
    cols = [c for c in table.column_names if c in ("run", "t_s") or c in HASHED_AS
            or c.startswith(("uav_", "target_"))]
    h = hashlib.sha256()
    for c in cols:
        h.update(HASHED_AS.get(c, c).encode())
        h.update(np.ascontiguousarray(table.column(c).to_numpy()).tobytes())
    return h.hexdigest()


def unlike_this_machine():
    """The environment of a machine that rounds differently: numpy's dispatched kernels off
    (AVX-512's SVML, AVX2's), the C library's FMA variants off (glibc), OpenBLAS's oldest
    x86-64 kernels."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    env = dict(os.environ)
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(f for f in __cpu_dispatch__
                                               if __cpu_features__.get(f))
    env["GLIBC_TUNABLES"] = "glibc.cpu.hwcaps=-AVX2,-FMA"
    if platform.machine() in ("x86_64", "AMD64"):
        env["OPENBLAS_CORETYPE"] = "Prescott"
    return env


_PROGRAM = """
import contextlib, io, json, sys
import pyarrow.parquet as pq
sys.path.insert(0, sys.argv[2])
from cosim.cli import main
from tests.cosim.run.test_streams import (BATCH, HASHED_AS, JSBSIM, VARIED,
                                          truth_and_bearing_hash)
out, res = sys.argv[1], {}
with contextlib.redirect_stdout(io.StringIO()):
    for name, args in (("batch", BATCH), ("varied", VARIED)):
        assert main(["batch", *args, "--out", f"{out}/{name}"]) == 0
        res[name] = truth_and_bearing_hash(f"{out}/{name}/runs.parquet")
    assert main(["run", *JSBSIM, "--out", f"{out}/jsbsim"]) == 0
m = json.load(open(f"{out}/batch/metrics.json"))
res["tracker"] = {"rrel_5": m["rmse_at_s"]["rrel"]["5"], "rrel_10": m["rmse_at_s"]["rrel"]["10"],
                  "rrel_15": m["rmse_at_s"]["rrel"]["15"], "ttg_10": m["rmse_at_s"]["ttg"]["10"],
                  "anees": m["anees_verdict"]["time_mean"]}
t = pq.read_table(f"{out}/jsbsim/run.parquet").to_pydict()
res["jsbsim"] = {s: [t[f"{s}_{a}_m"][-1] for a in ("north", "east", "down")]
                 for s in ("target", "uav")}
res["jsbsim"]["az_cam_rad"] = t["az_rad"][-1]
named = {old: new for new, old in HASHED_AS.items()}
runs = pq.read_table(f"{out}/batch/runs.parquet")
res["rows"] = {c: [runs.column(named.get(c, c))[i].as_py() for i in ROWS] for c in COLUMNS}
print(json.dumps(res))
"""


def _measure(env, out):
    program = _PROGRAM.replace("ROWS", repr(REFERENCE_ROWS)).replace(
        "COLUMNS", repr(list(REFERENCE)))
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    done = subprocess.run([sys.executable, "-c", program, str(out), repo], env=env,
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def two_machines(tmp_path_factory):
    """The same runs measured as this machine and as one unlike it."""
    return (_measure(dict(os.environ), tmp_path_factory.mktemp("here")),
            _measure(unlike_this_machine(), tmp_path_factory.mktemp("unlike")))


def test_existing_streams_keep_their_places():
    assert engine.STREAMS[:len(ORIGINAL_STREAMS)] == ORIGINAL_STREAMS
    assert len(set(engine.STREAMS)) == len(engine.STREAMS)


def test_kinematic_truth_and_bearings_are_the_same_bits_on_any_machine(two_machines):
    here, unlike = two_machines
    assert here["batch"] == unlike["batch"] == BATCH_HASH
    assert here["varied"] == unlike["varied"] == VARIED_HASH


def test_an_existing_scenarios_runs_draw_what_they_drew_before(two_machines):
    """The truth and bearings are those of the code before the realism models, to rounding
    (a changed draw moves a bearing by its noise, 0.1 mrad)."""
    for column, reference in REFERENCE.items():
        np.testing.assert_allclose(two_machines[0]["rows"][column], reference, rtol=1e-12,
                                   atol=1e-15, err_msg=column)


def test_jsbsim_truth_and_the_tracker_agree_across_machines_to_the_stated_tolerance(
        two_machines):
    for measured in two_machines:
        for side in ("target", "uav"):
            np.testing.assert_allclose(measured["jsbsim"][side], JSBSIM_REFERENCE[side],
                                       rtol=JSBSIM_RTOL, err_msg=side)
        assert measured["jsbsim"]["az_cam_rad"] == pytest.approx(
            JSBSIM_REFERENCE["az_cam_rad"], rel=JSBSIM_RTOL)
        for key, value in TRACKER_REFERENCE.items():
            assert measured["tracker"][key] == pytest.approx(value, rel=TRACKER_RTOL), key


def test_the_truth_and_the_camera_call_none_of_numpys_dispatched_functions(monkeypatch):
    """What the portable promise rests on: simulating a run (kinematic truth, wind, the
    camera with its mounting and misalignment, the true MSC state) calls no numpy function
    that numpy dispatches on the CPU's features (sin, cos, arctan2, exp, ...)."""
    from numpy.lib.introspect import opt_func_info

    from cosim.scenario import resolve

    dispatched = sorted(name for name, loops in opt_func_info().items() if hasattr(np, name)
                        and name not in ("argmax", "argmin") and any(
        " " in t["available"].strip() for sig, t in loops.items() if sig.startswith("d")))
    transcendental = [n for n in dispatched if n.startswith(("sin", "cos", "tan", "arc", "exp",
                                                             "log", "power", "cbrt"))]
    assert {"sin", "cos", "arctan2", "exp"} <= set(transcendental)

    def refuse(name):
        def call(*args, **kwargs):
            raise AssertionError(f"numpy.{name} on the truth's or the camera's path")
        return call

    sc = resolve(VARIED[0], [VARIED[i + 1] for i, a in enumerate(VARIED) if a == "--set"])
    # The camera's compiled rows are compiled (or loaded) first: numba's typing looks numpy's
    # ufuncs up, which the patch below replaces. Their code calls none of numpy's functions
    # (tracker.portable_compiled: IEEE-754 operations only).
    engine.simulate(sc, np.random.SeedSequence(3))
    for name in transcendental:
        monkeypatch.setattr(np, name, refuse(name))
    enc = engine.simulate(sc, np.random.SeedSequence(3))
    assert np.isfinite(enc.az[enc.valid]).all() and enc.valid.any()


def test_the_cameras_portable_rotations_are_scipys():
    """camera.body_to_ned (through tracker.portable) is scipy's ZYX rotation to rounding."""
    from scipy.spatial.transform import Rotation

    from cosim.sensing.camera import body_to_ned

    att = np.random.default_rng(4).uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (500, 3))
    np.testing.assert_allclose(body_to_ned(att),
                               Rotation.from_euler("ZYX", att[:, ::-1]).as_matrix(), atol=1e-15)
