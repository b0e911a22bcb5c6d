"""JSBSim aircraft flown by our own autopilot (``aircraft/autopilot.xml``).

An :class:`Aircraft` is one stock JSBSim model from the ``jsbsim`` package's own data
(``c172x`` for the UAV, ``t6texan2`` for the intruder) with our autopilot system added, set at
an initial condition, trimmed straight and level, engaged and flown at 120 Hz. Each object owns
its ``FGFDMExec``; FDMs are not picklable, so build the object inside the process that flies
it. Importing this module has no side effects.

Adding our system to a stock aircraft
    :mod:`cosim.truth.aircraft_folder` builds an aircraft folder of links to the stock model with
    our ``<system>`` added, one per process and model in the temporary directory, removed when
    the process exits; nothing of JSBSim's is copied into the repository. While
    loading and trimming, JSBSim's log goes to a collector (it would print a page per
    aircraft), and a failed trim's report goes into the :class:`TrimError`.

Per-aircraft numbers
    One XML file holds the laws; the numbers that differ between aircraft (bank and roll-rate
    limits, gains, the trim feed-forwards, the c172x's elevator play) are the
    :class:`AutopilotGains` of each :data:`AIRCRAFT_TYPES` entry, written to ``ap/param/*`` and
    ``ap/gain/*`` after loading. They sit here beside the tests that hold them to account, and a
    caller can try other values (``Aircraft(..., gains=...)``) without editing XML. The T-6 flies
    with its gear up: its gear-down drag coefficient (0.030) exceeds its clean one (0.023), and
    gear down a 10 deg/s turn at 100 m/s would need more than full power.

Frames
    Positions are North-East-Down metres relative to a geodetic origin (:class:`Geodetic`),
    computed with JSBSim's own frames: at set-up the FDM is put once at the origin to read
    JSBSim's ECEF position there and its ECEF-to-local-NED rotation there (from its
    ``Tl2b``/``Tec2b`` matrices); afterwards ``ned = C_ned0_ecef (ecef - ecef0)`` from
    ``position/ecef-*-ft``. That is the exact tangent-plane frame at the origin (JSBSim's earth
    is WGS84; its local frame uses the geodetic latitude). Away from the origin the tangent plane
    departs from the local level (0.7 m below it and 0.5 mrad of tilt 3 km away), so velocities
    and the body attitude matrix (:meth:`Aircraft.body_to_ned`) are given in that same origin
    frame, and ``heading_rad`` at set-up is a direction in it. The Euler angles, sideslip and
    turn rates are JSBSim's own, relative to the local level where the aircraft is, which is
    what its autopilot flies. Altitude is ``position/h-sl-ft``, which the autopilot holds.

Heading targets and checks
    :mod:`cosim.truth.guidance` flies S-, SS- and single turns as heading targets;
    :mod:`cosim.truth.autopilot_check` flies the standard checks.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from multiprocessing.util import Finalize
from pathlib import Path

import jsbsim
import numpy as np

from .aircraft_folder import jsbsim_log_captured, write_aircraft_folder
from .guidance import wrap_pi

FT = 0.3048  # m per ft
RATE_HZ = 120
# A vertical-speed command without a target altitude flies toward one this far away (ft)
VERTICAL_SPEED_FAR_FT = 1e6


class TrimError(RuntimeError):
    """JSBSim's trim did not converge for this aircraft at this condition."""


class PropertyNameError(KeyError):
    """A JSBSim property that the loaded model does not have (often a misspelling)."""


@dataclass(frozen=True)
class AutopilotGains:
    """Limits and gains of ``aircraft/autopilot.xml``, in its units (ft, s, rad, normalised
    commands). Each field is written to the property of the same name in
    :data:`GAIN_PROPERTIES`."""

    bank_limit_rad: float
    roll_rate_limit_rad_s: float
    bank_cmd_bandwidth_rad_s: float  # 1/time constant of the bank command's approach
    climb_rate_limit_fps: float
    elevator_backlash_norm: float  # play of the stock elevator actuator, in command units
    turn_rate_ki: float  # 1/s: bank trim from the measured track rate once the bank settles
    bank_kp: float  # aileron per rad of bank error
    bank_ki: float  # aileron per rad s
    roll_rate_kd: float  # aileron per rad/s of roll-rate error
    altitude_k: float  # ft/s of climb per ft of altitude error
    flight_path_kp: float  # rad of pitch per rad of flight-path error
    flight_path_ki: float
    pitch_kp: float  # nose-up elevator per rad of pitch error
    pitch_ki: float
    pitch_rate_kd: float  # nose-up elevator per rad/s of pitch-rate error
    elevator_per_load_factor: float  # nose-up elevator per g beyond 1 (feed-forward)
    sideslip_kp: float  # nose-right rudder per rad of sideslip
    sideslip_ki: float
    yaw_rate_kd: float  # nose-right rudder per rad/s of yaw rate short of the turn's
    aileron_rudder_crossfeed: float  # nose-right rudder per right aileron (adverse yaw)
    airspeed_kp: float  # throttle per ft/s of airspeed error
    airspeed_ki: float
    throttle_per_load_factor_sq: float  # throttle per (n^2 - 1): induced drag (feed-forward)


GAIN_PROPERTIES = {
    "bank_limit_rad": "ap/param/bank-limit-rad",
    "roll_rate_limit_rad_s": "ap/param/roll-rate-limit-rad_sec",
    "bank_cmd_bandwidth_rad_s": "ap/param/bank-cmd-bandwidth-rad_sec",
    "climb_rate_limit_fps": "ap/param/climb-rate-limit-fps",
    "elevator_backlash_norm": "ap/param/elevator-backlash-norm",
    "turn_rate_ki": "ap/gain/turn-rate-ki",
    "bank_kp": "ap/gain/bank-kp",
    "bank_ki": "ap/gain/bank-ki",
    "roll_rate_kd": "ap/gain/roll-rate-kd",
    "altitude_k": "ap/gain/altitude-k",
    "flight_path_kp": "ap/gain/flight-path-kp",
    "flight_path_ki": "ap/gain/flight-path-ki",
    "pitch_kp": "ap/gain/pitch-kp",
    "pitch_ki": "ap/gain/pitch-ki",
    "pitch_rate_kd": "ap/gain/pitch-rate-kd",
    "elevator_per_load_factor": "ap/gain/elevator-per-load-factor",
    "sideslip_kp": "ap/gain/sideslip-kp",
    "sideslip_ki": "ap/gain/sideslip-ki",
    "yaw_rate_kd": "ap/gain/yaw-rate-kd",
    "aileron_rudder_crossfeed": "ap/gain/aileron-rudder-crossfeed",
    "airspeed_kp": "ap/gain/airspeed-kp",
    "airspeed_ki": "ap/gain/airspeed-ki",
    "throttle_per_load_factor_sq": "ap/gain/throttle-per-load-factor-sq",
}


@dataclass(frozen=True)
class FlightEnvelope:
    """What an airframe flies in steady, straight flight, measured with JSBSim's trim
    (``cosim.truth.envelope``, ``scripts/airframe_envelopes.py``): at each altitude (rows) and
    true airspeed (columns), the steepest steady climb and descent (m/s, descent negative);
    NaN where it does not trim level."""

    altitudes_m: tuple
    speeds_kt: tuple
    climb_mps: tuple
    descent_mps: tuple


@dataclass(frozen=True)
class AircraftType:
    """A stock JSBSim model and how our autopilot flies it (and, where measured, what it can
    fly: ``envelope``, for the encounter model's histories)."""

    model: str
    gains: AutopilotGains
    retract_gear: bool = False
    envelope: FlightEnvelope | None = None


# What each airframe flies in steady flight (scripts/airframe_envelopes.py; JSBSim 1.3.3's
# trim, gear up for the T-6): the steepest steady climb and descent (m/s) per altitude (rows)
# and true airspeed (columns); NAN where it does not trim level.
NAN = float("nan")
C172X_ENVELOPE = FlightEnvelope(
    altitudes_m=(150.0, 1000.0, 2000.0, 3000.0),
    speeds_kt=(40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0, 110.0, 120.0, 130.0),
    climb_mps=(
        (NAN, 2.81, 3.83, 4.52, 5.11, 5.37, 5.06, 3.87, 2.03, NAN),
        (NAN, 2.28, 3.29, 3.93, 4.49, 4.74, 4.15, 3.17, 1.52, NAN),
        (NAN, 1.72, 2.61, 3.29, 3.76, 3.98, 3.51, 2.63, 1.27, NAN),
        (NAN, 1.16, 1.94, 2.66, 3.09, 3.23, 2.81, 2.01, 0.76, NAN),
    ),
    descent_mps=(
        (NAN, -1.62, -1.77, -2.31, -3.32, -4.87, -6.59, -8.40, -9.75, NAN),
        (NAN, -1.72, -1.81, -2.26, -3.26, -4.61, -6.10, -7.87, -9.08, NAN),
        (NAN, -1.86, -1.98, -2.31, -3.15, -4.36, -5.69, -7.18, -8.92, NAN),
        (NAN, -2.00, -2.15, -2.41, -3.09, -4.17, -5.27, -6.56, -8.16, NAN),
    ),
)

T6TEXAN2_ENVELOPE = FlightEnvelope(
    altitudes_m=(150.0, 1000.0, 2000.0, 3000.0),
    speeds_kt=(60.0, 80.0, 100.0, 120.0, 140.0, 160.0, 180.0, 200.0, 220.0, 240.0,
               260.0, 280.0, 300.0, 320.0),
    climb_mps=(
        (NAN, NAN, 14.30, 17.72, 20.49, 21.90, 22.07, 21.09, 18.94, 15.66, 10.96, 4.92, NAN, NAN),
        (NAN, NAN, 12.40, 15.86, 18.50, 20.05, 20.84, 20.13, 18.49, 15.82, 12.05, 6.30, NAN, NAN),
        (NAN, NAN, 10.27, 13.97, 16.11, 17.86, 19.11, 19.02, 18.03, 15.99, 13.15, 7.87, 1.06, NAN),
        (NAN, NAN, NAN, 11.41, 13.60, 15.66, 17.12, 17.78, 17.42, 16.33, 13.87, 8.86, 2.53, NAN),
    ),
    descent_mps=(
        (NAN, NAN, -5.27, -5.14, -5.41, -6.30, -8.09, -10.81, -14.51, -19.00, -24.37, -30.68, NAN,
         NAN),
        (NAN, NAN, -5.62, -5.14, -5.71, -6.41, -7.84, -10.39, -13.58, -17.66, -22.57, -28.18, NAN,
         NAN),
        (NAN, NAN, -6.31, -5.48, -6.00, -6.63, -7.59, -9.83, -12.66, -16.33, -20.76, -25.66,
         -31.64, NAN),
        (NAN, NAN, NAN, -6.15, -6.49, -6.86, -7.71, -9.27, -11.89, -15.15, -18.95, -23.33, -28.53,
         NAN),
    ),
)


# Gains were tuned on steady turns at the conditions below (both directions), then checked to
# stay stable with every loop gain doubled and halved at once (6 dB of gain margin); the
# feed-forwards started from the difference between level and turn trims (FGTrim's turn mode).
AIRCRAFT_TYPES: dict[str, AircraftType] = {
    # Cessna 172 as the UAV at 50 m/s: 4 deg/s needs 19.6 deg of bank. A 20 deg/s roll rate is
    # brisk for a light aircraft but ordinary, and rolls in within about a second.
    "c172x": AircraftType(
        model="c172x",
        gains=AutopilotGains(
            bank_limit_rad=math.radians(45.0),
            roll_rate_limit_rad_s=math.radians(20.0),
            bank_cmd_bandwidth_rad_s=4.0,
            climb_rate_limit_fps=10.0,
            # The stock elevator actuator has 0.05 rad of play, 0.125 of the command range
            # for trailing edge down: compensate a little less, never more, than that.
            elevator_backlash_norm=0.12,
            turn_rate_ki=0.5,
            bank_kp=4.0,
            bank_ki=0.12,
            roll_rate_kd=1.2,
            altitude_k=0.13,
            flight_path_kp=1.5,
            flight_path_ki=0.37,
            pitch_kp=3.0,
            pitch_ki=0.7,
            pitch_rate_kd=1.0,
            elevator_per_load_factor=0.48,
            sideslip_kp=10.0,
            sideslip_ki=4.0,
            yaw_rate_kd=3.0,
            aileron_rudder_crossfeed=0.2,
            airspeed_kp=0.07,
            airspeed_ki=0.007,
            throttle_per_load_factor_sq=0.08,
        ),
        envelope=C172X_ENVELOPE,
    ),
    # T-6 Texan II as the intruder at 100 m/s: 10 deg/s needs 60.6 deg of bank (2 g). 45 deg/s
    # of roll rate, well inside an aerobatic trainer's, rolls that in within 1.5 s; the 70 deg
    # bank limit allows 12.3 deg/s.
    "t6texan2": AircraftType(
        model="t6texan2",
        retract_gear=True,
        gains=AutopilotGains(
            bank_limit_rad=math.radians(70.0),
            roll_rate_limit_rad_s=math.radians(45.0),
            bank_cmd_bandwidth_rad_s=4.0,
            climb_rate_limit_fps=15.0,
            elevator_backlash_norm=0.0,
            turn_rate_ki=0.7,
            bank_kp=2.0,
            bank_ki=0.12,
            roll_rate_kd=0.7,
            altitude_k=0.1,
            flight_path_kp=3.8,
            flight_path_ki=1.0,
            pitch_kp=4.0,
            pitch_ki=0.17,
            pitch_rate_kd=1.0,
            elevator_per_load_factor=0.315,
            sideslip_kp=10.0,
            sideslip_ki=1.0,
            yaw_rate_kd=3.5,
            aileron_rudder_crossfeed=0.03,
            airspeed_kp=0.38,
            airspeed_ki=0.027,
            throttle_per_load_factor_sq=0.08,
        ),
        envelope=T6TEXAN2_ENVELOPE,
    ),
}

# Where each airframe trims straight and level (FGTrim's full trim, as ``Aircraft`` trims it):
# (altitude m, lowest, highest true airspeed m/s), measured by
# ``python scripts/autopilot_check.py --envelope`` (edges bisected to 0.25 m/s, rounded inward
# to 0.5 m/s); between rows the edges are interpolated, and above the last row the airframe
# does not trim. A climb or descent narrows the envelope (the T-6 at 1500 m: 48.5-135.5 m/s
# at +5 deg, 49.7-172.7 m/s at -5 deg but not at 70-90 m/s; the c172x 28.5-48.3 and
# 43.7-75.2 m/s).
TRIM_ENVELOPES: dict[str, tuple[tuple[float, float, float], ...]] = {
    "c172x": ((100.0, 21.5, 65.5), (1500.0, 22.5, 64.5), (3000.0, 24.5, 64.0),
              (5000.0, 27.5, 61.0), (8000.0, 42.0, 51.5)),
    "t6texan2": ((100.0, 46.0, 151.0), (1500.0, 49.5, 154.5), (3000.0, 53.5, 158.0),
                 (5000.0, 59.0, 156.0), (8000.0, 70.0, 160.5), (12000.0, 97.0, 147.5)),
}


@dataclass(frozen=True)
class Geodetic:
    """A point on JSBSim's WGS84 earth: geodetic latitude, longitude (rad), altitude (m)."""

    lat_rad: float
    lon_rad: float
    alt_m: float


@dataclass(frozen=True)
class AircraftState:
    """One sample of an aircraft's state: SI units and radians, plain floats.

    Position and velocity are in the NED frame of the aircraft's origin; the angles and rates
    are JSBSim's, relative to the local level (see the module docstring). ``track_rad`` is the
    direction of the horizontal velocity and ``turn_rate_rad_s`` its rate (positive right);
    ``yaw_rate_rad_s`` is the Euler yaw rate, which also carries the Dutch roll.
    """

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    v_north_mps: float
    v_east_mps: float
    v_down_mps: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    track_rad: float
    turn_rate_rad_s: float
    yaw_rate_rad_s: float
    sideslip_rad: float
    alpha_rad: float
    airspeed_mps: float
    altitude_m: float
    lat_rad: float
    lon_rad: float
    turn_rate_cmd_rad_s: float
    bank_cmd_rad: float
    aileron_cmd_norm: float
    elevator_cmd_norm: float
    rudder_cmd_norm: float
    throttle_cmd_norm: float
    aileron_pos_rad: float
    elevator_pos_rad: float
    rudder_pos_rad: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


# Every property the object reads or writes, checked once after loading: a misspelling fails at
# set-up instead of JSBSim silently creating a new property.
STATE_PROPERTIES = {
    "ecef_x": "position/ecef-x-ft",
    "ecef_y": "position/ecef-y-ft",
    "ecef_z": "position/ecef-z-ft",
    "vecef_x": "velocities/ecef-x-fps",
    "vecef_y": "velocities/ecef-y-fps",
    "vecef_z": "velocities/ecef-z-fps",
    "phi": "attitude/phi-rad",
    "theta": "attitude/theta-rad",
    "psi": "attitude/psi-rad",
    "track": "flight-path/psi-gt-rad",
    "track_rate": "ap/track-rate-rad_sec",
    "psidot": "velocities/psidot-rad_sec",
    "beta": "aero/beta-rad",
    "alpha": "aero/alpha-rad",
    "vtrue": "velocities/vtrue-fps",
    "h_sl": "position/h-sl-ft",
    "lat": "position/lat-geod-rad",
    "lon": "position/long-gc-rad",
    "turn_rate_cmd": "ap/turn-rate-cmd-rad_sec",
    "bank_cmd": "ap/bank-cmd-rad",
    "aileron_cmd": "fcs/aileron-cmd-norm",
    "elevator_cmd": "fcs/elevator-cmd-norm",
    "rudder_cmd": "fcs/rudder-cmd-norm",
    "throttle_cmd": "fcs/throttle-cmd-norm",
    "left_aileron_pos": "fcs/left-aileron-pos-rad",
    "right_aileron_pos": "fcs/right-aileron-pos-rad",
    "elevator_pos": "fcs/elevator-pos-rad",
    "rudder_pos": "fcs/rudder-pos-rad",
}
_SETUP_PROPERTIES = (
    "ic/lat-geod-rad",
    "ic/long-gc-rad",
    "ic/h-sl-ft",
    "ic/vt-fps",
    "ic/psi-true-rad",
    "ic/gamma-rad",
    "ic/phi-rad",
    "ic/beta-rad",
    "ic/p-rad_sec",
    "ic/q-rad_sec",
    "ic/r-rad_sec",
    "ic/vw-mag-fps",
    "ic/vw-dir-deg",
    "ic/vn-fps",
    "ic/ve-fps",
    "ic/vd-fps",
    "propulsion/set-running",
    "ap/engage",
    "ap/altitude-hold-ft",
    "ap/airspeed-hold-fps",
    "ap/climb-rate-ff-fps",
    "ap/vs-engage",
    "ap/vs-cmd-fps",
    "ap/trim/aileron-norm",
    "ap/trim/elevator-norm",
    "ap/trim/rudder-norm",
    "ap/trim/throttle-norm",
    "ap/trim/pitch-rad",
    "ap/track-previous-rad",
    *GAIN_PROPERTIES.values(),
)
_GEAR_PROPERTIES = ("gear/gear-cmd-norm", "gear/gear-pos-norm")



_FOLDERS: dict[str, Path] = {}
FOLDER_PREFIX = "cosim-aircraft-"


def remove_aircraft_folders_of(pid: int) -> None:
    """Remove the aircraft folders of process ``pid``, which has ended: a pool worker ended
    by a signal runs no exit handler, so its parent removes what the worker wrote."""
    for folder in Path(tempfile.gettempdir()).glob(f"{FOLDER_PREFIX}{pid}-*"):
        shutil.rmtree(folder, ignore_errors=True)


def _aircraft_folder(model: str, stock_dir: Path) -> Path:
    """This process's aircraft folder for ``model`` (our autopilot added), written on first use
    and removed when the process exits (``Finalize``, also in a pool worker that exits
    normally; one ended by a signal is swept by its parent). One folder a process rather than
    one a load: removing it after every load cost 10-25 ms on a busy disk, more than the load
    itself."""
    folder = _FOLDERS.get(model)
    if folder is None or not (folder / "aircraft" / model / f"{model}.xml").exists():
        folder = Path(tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}-"))
        Finalize(None, shutil.rmtree, args=(str(folder),), kwargs={"ignore_errors": True},
                 exitpriority=0)
        write_aircraft_folder(model, stock_dir, folder / "aircraft" / model)
        _FOLDERS[model] = folder
    return folder


def _matrix(get) -> np.ndarray:
    # The binding builds numpy.matrix objects, which warn on creation; we take plain arrays
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        return np.asarray(get(), dtype=float)


def _c_ned_ecef(fdm) -> np.ndarray:
    """JSBSim's rotation from ECEF to the local NED frame at the FDM's current position."""
    propagate = fdm.get_propagate()
    return _matrix(propagate.get_Tl2b).T @ _matrix(propagate.get_Tec2b)


class Aircraft:
    """A stock JSBSim aircraft under our autopilot, trimmed straight and level and engaged.

    ``start_ned_m`` places the aircraft relative to ``origin`` (negative down is up) and
    ``heading_rad`` is its initial direction of flight in the origin's NED frame. The autopilot
    holds the start altitude and ``airspeed_mps`` (true airspeed) until told otherwise, and flies
    the commanded turn rate (:meth:`set_turn_rate`) and, in its vertical-speed mode
    (:meth:`set_vertical_speed`), a climb or descent to a target altitude. Raises
    :class:`TrimError` if the model does not trim at that condition.
    """

    def __init__(
        self,
        model: str,
        *,
        origin: Geodetic,
        airspeed_mps: float,
        heading_rad: float = 0.0,
        start_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        gains: AutopilotGains | None = None,
        flight_path_rad: float = 0.0,
        wind_ned_mps: Sequence[float] = (0.0, 0.0, 0.0),
    ):
        if model not in AIRCRAFT_TYPES:
            raise ValueError(f"unknown aircraft {model!r}; known: {sorted(AIRCRAFT_TYPES)}")
        self.model = model
        self.type = AIRCRAFT_TYPES[model]
        self.gains = gains if gains is not None else self.type.gains
        self.origin = origin
        self._extra_nodes: dict[str, object] = {}
        with jsbsim_log_captured() as log:
            self._fdm = self._load(log)
            self._nodes = self._check_properties()
            for f in fields(self.gains):
                self._fdm[GAIN_PROPERTIES[f.name]] = float(getattr(self.gains, f.name))
            self._ecef0_ft, self._c_ned0_ecef = self._origin_frame()
            self.flight_path_rad = float(flight_path_rad)
            self.start = self._place(np.asarray(start_ned_m, float), airspeed_mps, heading_rad)
            self._trim(log, airspeed_mps)
            self._add_wind(np.asarray(wind_ned_mps, float))
        self._engage()

    # ----- set-up -----

    def _load(self, log) -> jsbsim.FGFDMExec:
        fdm = jsbsim.FGFDMExec(None)  # the package's own aircraft, engine and systems data
        fdm.set_debug_level(0)
        folder = _aircraft_folder(self.model, Path(fdm.get_root_dir()) / "aircraft" / self.model)
        fdm.set_output_path(str(folder))
        fdm.set_aircraft_path(str(folder / "aircraft"))
        if not fdm.load_model(self.model):
            raise RuntimeError(f"JSBSim could not load {self.model}: {log.records[-5:]}")
        fdm.disable_output()
        fdm.set_dt(1.0 / RATE_HZ)
        return fdm

    def _check_properties(self) -> dict[str, object]:
        names = [*STATE_PROPERTIES.values(), *_SETUP_PROPERTIES]
        if self.type.retract_gear:
            names += _GEAR_PROPERTIES
        manager = self._fdm.get_property_manager()
        missing = [name for name in names if not manager.hasNode(name)]
        if missing:
            raise PropertyNameError(f"{self.model} has no properties {missing}")
        return {key: self._node(name) for key, name in STATE_PROPERTIES.items()}

    def _node(self, name: str):
        node = self._fdm.get_property_manager().get_node(name, False)
        if node is None:
            raise PropertyNameError(f"{self.model} has no JSBSim property {name!r}")
        return node

    def _set_ic_position(self, lat_rad: float, lon_rad: float, alt_m: float) -> None:
        self._fdm["ic/lat-geod-rad"] = lat_rad
        self._fdm["ic/long-gc-rad"] = lon_rad
        self._fdm["ic/h-sl-ft"] = alt_m / FT
        if not self._fdm.run_ic():
            raise RuntimeError(f"{self.model}: JSBSim rejected the initial condition")

    def _origin_frame(self):
        o = self.origin
        self._set_ic_position(o.lat_rad, o.lon_rad, o.alt_m)
        return self._ecef_ft(), _c_ned_ecef(self._fdm)

    def _ecef_ft(self) -> np.ndarray:
        n = self._nodes
        return np.array([n[k].get_double_value() for k in ("ecef_x", "ecef_y", "ecef_z")])

    def _ned_m(self) -> np.ndarray:
        return self._c_ned0_ecef @ (self._ecef_ft() - self._ecef0_ft) * FT

    def _place(self, start_ned_m, airspeed_mps, heading_rad) -> Geodetic:
        """Put the initial condition at ``start_ned_m``: a flat-earth guess corrected with
        JSBSim's own transform until within 0.1 mm (each pass shrinks the error by about
        distance/earth radius)."""
        o = self.origin
        lat, lon, alt = o.lat_rad, o.lon_rad, o.alt_m - start_ned_m[2]
        radius_m = 6.371e6 + alt
        for _ in range(10):
            self._set_ic_position(lat, lon, alt)
            error = start_ned_m - self._ned_m()
            if np.max(np.abs(error)) < 1e-4:
                break
            lat += error[0] / radius_m
            lon += error[1] / (radius_m * math.cos(lat))
            alt -= error[2]
        else:
            raise RuntimeError(f"could not place {self.model} at NED {start_ned_m} m")
        # The direction of flight is given in the origin's frame: express it where we start
        direction0 = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
        direction = _c_ned_ecef(self._fdm) @ self._c_ned0_ecef.T @ direction0
        fdm = self._fdm
        fdm["ic/psi-true-rad"] = math.atan2(direction[1], direction[0]) % (2.0 * math.pi)
        fdm["ic/vt-fps"] = airspeed_mps / FT
        fdm["ic/gamma-rad"] = self.flight_path_rad  # trimmed in a steady climb or descent
        for name in ("ic/phi-rad", "ic/beta-rad"):
            fdm[name] = 0.0
        for name in ("ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[name] = 0.0
        if self.type.retract_gear:
            for name in _GEAR_PROPERTIES:
                fdm[name] = 0.0
        if not fdm.run_ic():
            raise RuntimeError(f"{self.model}: JSBSim rejected the initial condition")
        return Geodetic(lat, lon, alt)

    def _trim(self, log, airspeed_mps: float) -> None:
        fdm = self._fdm
        fdm["propulsion/set-running"] = -1
        condition = (
            f"{self.model} at {airspeed_mps:g} m/s true airspeed and {self.start.alt_m:g} m "
            "altitude, straight and "
            + (f"at {math.degrees(self.flight_path_rad):g} deg flight path"
               if self.flight_path_rad else "level")
        )
        first = len(log.records)
        try:
            fdm.do_trim(1)  # full trim: all six accelerations
        except jsbsim.TrimFailureError as exc:
            report = [r.strip() for r in log.records[first:] if "Failed" in r or "Sorry" in r]
            detail = "; ".join(report) if report else str(exc)
            raise TrimError(f"{condition} does not trim: {detail}") from None
        trimmed_mps = self._nodes["vtrue"].get_double_value() * FT
        if abs(trimmed_mps - airspeed_mps) > 0.1:
            raise TrimError(f"{condition} trimmed at {trimmed_mps:.2f} m/s instead")

    def _add_wind(self, wind_ned_mps: np.ndarray) -> None:
        """Put the trimmed aircraft into a steady wind (NED m/s, the direction it blows to, in
        the origin's frame), keeping its velocity through the air and its attitude: the ground
        velocity becomes air velocity + wind. A uniform wind changes nothing else, so the calm
        trim holds.

        JSBSim's ``RunIC`` sets the atmosphere's wind to the initial condition's
        ``airspeed vector - ground velocity``, while the flight model takes the airspeed as
        ``ground velocity - wind``: the two conventions disagree (JSBSim 1.3.3), and an IC with
        wind set through ``ic/vw-*`` before the trim flies a different airspeed than it was
        trimmed for. So the wind is set after the trim, in two steps on the trimmed IC, each
        keeping what the other set: the IC's wind (``ic/vw-*``, keeps the ground velocity) and
        then the ground velocity (``ic/v*-fps``, keeps the IC's wind)."""
        wind = _c_ned_ecef(self._fdm) @ self._c_ned0_ecef.T @ wind_ned_mps
        # JSBSim's IC wind is horizontal where the aircraft is: the origin's level wind, turned
        # here, tilts by the distance over the earth's radius (2 mrad 12 km out)
        wind[2] = 0.0
        speed = float(np.hypot(wind[0], wind[1]))
        if speed == 0.0:
            return
        fdm = self._fdm
        ground = np.array([fdm["velocities/v-north-fps"], fdm["velocities/v-east-fps"],
                           fdm["velocities/v-down-fps"]]) + wind / FT
        vtrue_fps = fdm["velocities/vtrue-fps"]
        attitude = [fdm[f"attitude/{a}-rad"] for a in ("phi", "theta")]
        fdm["ic/vw-mag-fps"] = speed / FT
        fdm["ic/vw-dir-deg"] = math.degrees(math.atan2(wind[1], wind[0]))
        # The IC still holds the attitude it was set with, not the trim's: RunIC would start
        # at the IC's pitch, the trim's angle of attack lost (0.09 rad for the T-6 at 65 m/s,
        # a 2 m sag before the autopilot recovers). The trim's attitude first, then the
        # ground velocity, which the IC keeps (with the wind), its angles of attack from both.
        for a, value in zip(("phi", "theta"), attitude, strict=True):
            fdm[f"ic/{a}-rad"] = value
        for name, v in zip(("ic/vn-fps", "ic/ve-fps", "ic/vd-fps"), ground, strict=True):
            fdm[name] = float(v)
        # RunIC runs the flight controls on a zero step: the autopilot's track-rate measure
        # (the track differenced with the last frame's over a 1 ms floor) sees the jump from
        # the calm track as a 155 rad/s turn, and the turn-rate integral, which integrates
        # with its last input, would start at its limit. A second RunIC sees no jump.
        for _ in range(2):
            if not fdm.run_ic():
                raise RuntimeError(f"{self.model}: JSBSim rejected the initial condition in "
                                   "wind")
        if abs(fdm["velocities/vtrue-fps"] - vtrue_fps) * FT > 1e-3:
            raise TrimError(f"{self.model}: the wind changed the true airspeed from "
                            f"{vtrue_fps * FT:.3f} to {fdm['velocities/vtrue-fps'] * FT:.3f} m/s")

    def _engage(self) -> None:
        fdm = self._fdm
        for axis in ("aileron", "elevator", "rudder", "throttle"):
            fdm[f"ap/trim/{axis}-norm"] = fdm[f"fcs/{axis}-cmd-norm"]
        fdm["ap/trim/pitch-rad"] = fdm["attitude/theta-rad"]
        fdm["ap/altitude-hold-ft"] = fdm["position/h-sl-ft"]
        fdm["ap/airspeed-hold-fps"] = fdm["velocities/vtrue-fps"]
        fdm["ap/climb-rate-ff-fps"] = fdm["velocities/h-dot-fps"]
        self.set_turn_rate(0.0)
        fdm["ap/engage"] = 1.0
        self.trim = {
            "throttle_norm": fdm["fcs/throttle-cmd-norm"],
            "pitch_trim_norm": fdm["fcs/pitch-trim-cmd-norm"],
            "pitch_rad": fdm["attitude/theta-rad"],
            "alpha_rad": fdm["aero/alpha-rad"],
        }

    # ----- commands -----

    def set_turn_rate(self, rate_rad_s: float) -> None:
        """Commanded turn rate, rad/s, positive to the right."""
        self._nodes["turn_rate_cmd"].set_double_value(float(rate_rad_s))

    def set_altitude_hold(self, altitude_m: float) -> None:
        self._fdm["ap/altitude-hold-ft"] = altitude_m / FT

    def set_climb(self, altitude_m: float, climb_rate_mps: float) -> None:
        """Hold a climbing (or descending) altitude: ``altitude_m`` is where the aircraft
        should be now, ``climb_rate_mps`` how fast that moves (fed forward)."""
        self._fdm["ap/altitude-hold-ft"] = altitude_m / FT
        self._fdm["ap/climb-rate-ff-fps"] = climb_rate_mps / FT

    def set_vertical_speed(self, vertical_speed_mps: float,
                           target_altitude_m: float | None = None) -> None:
        """The vertical-speed mode: climb (positive) or descend at ``vertical_speed_mps``
        (limited by the airframe's climb-rate limit) to ``target_altitude_m``, where the
        altitude hold takes over; without a target, toward one far in the speed's direction
        (the speed is flown until the next command). Ends with :meth:`release_vertical_speed`
        or :meth:`set_altitude_hold`."""
        fdm = self._fdm
        if target_altitude_m is None:
            far = math.copysign(VERTICAL_SPEED_FAR_FT, vertical_speed_mps)
            target_ft = fdm["position/h-sl-ft"] + far
        else:
            target_ft = target_altitude_m / FT
        fdm["ap/altitude-hold-ft"] = target_ft
        fdm["ap/vs-cmd-fps"] = vertical_speed_mps / FT
        fdm["ap/climb-rate-ff-fps"] = 0.0
        fdm["ap/vs-engage"] = 1.0

    def release_vertical_speed(self, altitude_m: float | None = None) -> None:
        """Back to the altitude hold, at ``altitude_m`` (default: where the aircraft is)."""
        fdm = self._fdm
        fdm["ap/vs-engage"] = 0.0
        fdm["ap/altitude-hold-ft"] = (fdm["position/h-sl-ft"] if altitude_m is None
                                      else altitude_m / FT)

    @property
    def vertical_speed_engaged(self) -> bool:
        return self._fdm["ap/vs-engage"] == 1.0

    def set_airspeed_hold(self, airspeed_mps: float) -> None:
        """True airspeed to hold, m/s."""
        self._fdm["ap/airspeed-hold-fps"] = airspeed_mps / FT

    @property
    def altitude_hold_m(self) -> float:
        return self._fdm["ap/altitude-hold-ft"] * FT

    @property
    def airspeed_hold_mps(self) -> float:
        return self._fdm["ap/airspeed-hold-fps"] * FT

    # ----- time -----

    @property
    def time_s(self) -> float:
        return self._fdm.get_sim_time()

    def step(self, steps: int = 1) -> None:
        """Advance ``steps`` frames of 1/120 s."""
        run = self._fdm.run
        for _ in range(steps):
            if not run():
                raise RuntimeError(f"{self.model}: JSBSim stopped at t = {self.time_s:.3f} s")

    def run_for(self, seconds: float) -> None:
        self.step(round(seconds * RATE_HZ))

    # ----- state -----

    def get(self, name: str) -> float:
        """Any JSBSim property by name; an unknown name raises :class:`PropertyNameError`."""
        return self._cached_node(name).get_double_value()

    def set(self, name: str, value: float) -> None:
        """Set an existing JSBSim property; an unknown name raises :class:`PropertyNameError`."""
        self._cached_node(name).set_double_value(float(value))

    def readers(self, *names: str) -> tuple:
        """No-argument readers of the given JSBSim properties, for loops that read every frame:
        bound ``get_double_value`` methods of their property nodes, the cheapest read the binding
        offers (about 35 ns, against about 80 ns for ``fdm[name]`` and 300 ns for
        ``get_property_value``). An unknown name raises :class:`PropertyNameError`."""
        return tuple(self._cached_node(name).get_double_value for name in names)

    def writer(self, name: str):
        """A one-argument writer (float) of an existing JSBSim property, as :meth:`readers`."""
        return self._cached_node(name).set_double_value

    @property
    def run_frame(self):
        """JSBSim's own ``run`` (one frame; returns False if JSBSim stopped), for tight loops."""
        return self._fdm.run

    @property
    def origin_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(ECEF position of the origin in ft, rotation from ECEF to the origin's NED axes)."""
        return self._ecef0_ft, self._c_ned0_ecef

    @property
    def ecef_to_body_getter(self):
        """The binding's own ``get_Tec2b`` (a numpy.matrix, which warns on creation), for tight
        loops that silence the warning once."""
        return self._fdm.get_propagate().get_Tec2b

    def ecef_to_body(self) -> np.ndarray:
        """JSBSim's rotation from ECEF to the body axes (its ``Tec2b``), as a plain array."""
        return _matrix(self._fdm.get_propagate().get_Tec2b)

    def body_to_ned(self) -> np.ndarray:
        """Rotation matrix from the body axes (FRD) to the origin's NED axes."""
        return self._c_ned0_ecef @ self.ecef_to_body().T

    def _cached_node(self, name: str):
        node = self._extra_nodes.get(name)
        if node is None:
            node = self._extra_nodes[name] = self._node(name)
        return node

    def state(self) -> AircraftState:
        v = {key: node.get_double_value() for key, node in self._nodes.items()}
        ecef = np.array([v["ecef_x"], v["ecef_y"], v["ecef_z"]])
        ned = self._c_ned0_ecef @ (ecef - self._ecef0_ft) * FT
        vel = self._c_ned0_ecef @ np.array([v["vecef_x"], v["vecef_y"], v["vecef_z"]]) * FT
        return AircraftState(
            t_s=self.time_s,
            north_m=float(ned[0]),
            east_m=float(ned[1]),
            down_m=float(ned[2]),
            v_north_mps=float(vel[0]),
            v_east_mps=float(vel[1]),
            v_down_mps=float(vel[2]),
            roll_rad=v["phi"],
            pitch_rad=v["theta"],
            yaw_rad=v["psi"],
            track_rad=wrap_pi(v["track"]),
            turn_rate_rad_s=v["track_rate"],
            yaw_rate_rad_s=v["psidot"],
            sideslip_rad=v["beta"],
            alpha_rad=v["alpha"],
            airspeed_mps=v["vtrue"] * FT,
            altitude_m=v["h_sl"] * FT,
            lat_rad=v["lat"],
            lon_rad=v["lon"],
            turn_rate_cmd_rad_s=v["turn_rate_cmd"],
            bank_cmd_rad=v["bank_cmd"],
            aileron_cmd_norm=v["aileron_cmd"],
            elevator_cmd_norm=v["elevator_cmd"],
            rudder_cmd_norm=v["rudder_cmd"],
            throttle_cmd_norm=v["throttle_cmd"],
            aileron_pos_rad=0.5 * (v["left_aileron_pos"] - v["right_aileron_pos"]),
            elevator_pos_rad=v["elevator_pos"],
            rudder_pos_rad=v["rudder_pos"],
        )

    # ----- lifetime -----

    def close(self) -> None:
        """Drop the FDM (JSBSim read its files at load time)."""
        self._fdm = None
        self._nodes = {}
        self._extra_nodes = {}

    def __enter__(self) -> Aircraft:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self):
        raise TypeError(
            "an Aircraft holds a JSBSim FDM, which cannot be pickled: build it in the process "
            "that flies it"
        )
