"""JSBSim aircraft flown by our own autopilot (``aircraft/autopilot.xml``).

An :class:`Aircraft` is one stock JSBSim model from the ``jsbsim`` package's own data
(``c172x`` for the UAV, ``t6texan2`` for the intruder) with our autopilot system added, set at
an initial condition, trimmed straight and level, engaged and flown at 120 Hz. Each object owns
its ``FGFDMExec``; FDMs are not picklable, so build the object inside the process that flies
it. Importing this module has no side effects.

Adding our system to a stock aircraft
    JSBSim looks for ``<system file="...">`` in the aircraft's own folder first, so the object
    builds a throw-away aircraft folder: symbolic links to the stock model's files (copies
    where links are not allowed), the stock ``<model>.xml`` re-written with one
    ``<system file="cosim_autopilot"/>`` before its ``<flight_control>`` and without its
    ``<output>`` elements (the c172x would otherwise write ``JSBout172B.csv`` into the working
    directory), and a link to ``aircraft/autopilot.xml``. JSBSim reads every file at load time,
    so the folder is deleted as soon as the model is loaded. Nothing of JSBSim's is copied into
    the repository; the stock engines and systems are found through the package's own paths.
    While loading and trimming, JSBSim's log goes to a collector (it would print a page per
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

Heading targets
    With a finite roll rate a timed S-turn does not end on its initial heading. :class:`HeadingLegs`
    flies such maneuvers as heading targets instead: turn at the maneuver's rate to
    ``psi0 + offset``, then back to ``psi0``, with :func:`heading_capture_turn_rate` saturating the
    command at the maneuver's rate and making it proportional to the heading error near each
    target. An S-turn of whole duration ``D`` at rate ``w`` uses ``offset = w D / 2``, the heading
    the kinematic S-turn reaches.

Checks
    :func:`measure_turn`, :func:`measure_straight_and_level` and :func:`measure_s_turn` fly the
    standard checks and return their figures; ``tests/cosim/test_aircraft.py`` asserts on them
    and ``scripts/autopilot_check.py`` prints them.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import jsbsim
import numpy as np

FT = 0.3048  # m per ft
RATE_HZ = 120
AUTOPILOT_XML = Path(__file__).resolve().parent.parent / "aircraft" / "autopilot.xml"
# The name our system takes inside the temporary aircraft folder: distinct from the stock
# systems/Autopilot.xml, which "autopilot.xml" would shadow on a case-insensitive disk.
_SYSTEM_NAME = "cosim_autopilot"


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
class AircraftType:
    """A stock JSBSim model and how our autopilot flies it."""

    model: str
    gains: AutopilotGains
    retract_gear: bool = False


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
    ),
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
_STATE_PROPERTIES = {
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
    "propulsion/set-running",
    "ap/engage",
    "ap/altitude-hold-ft",
    "ap/airspeed-hold-fps",
    "ap/climb-rate-ff-fps",
    "ap/trim/aileron-norm",
    "ap/trim/elevator-norm",
    "ap/trim/rudder-norm",
    "ap/trim/throttle-norm",
    "ap/trim/pitch-rad",
    *GAIN_PROPERTIES.values(),
)
_GEAR_PROPERTIES = ("gear/gear-cmd-norm", "gear/gear-pos-norm")


class _CapturingLogger(jsbsim.FGLogger):
    """Collects JSBSim's log records instead of printing them."""

    def __init__(self):
        super().__init__()
        self.records: list[str] = []
        self._parts: list[str] = []

    def set_level(self, level):
        self._parts = []

    def file_location(self, filename, line):
        pass

    def message(self, message):
        self._parts.append(message)

    def format(self, format):
        pass

    def flush(self):
        if self._parts:
            self.records.append("".join(self._parts))
        self._parts = []


@contextmanager
def _jsbsim_log_captured():
    """JSBSim's logger is per thread: collect while inside, then put the previous one back."""
    previous = jsbsim.get_logger()
    logger = _CapturingLogger()
    jsbsim.set_logger(logger)
    try:
        yield logger
    finally:
        jsbsim.set_logger(previous)


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.symlink(src, dst, target_is_directory=src.is_dir())
    except OSError:  # e.g. Windows without the symlink privilege
        if src.is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy2(src, dst)


def write_aircraft_folder(model: str, stock_dir: Path, dest_dir: Path) -> None:
    """Write the stock aircraft folder ``stock_dir`` to ``dest_dir`` with our autopilot added.

    See the module docstring; ``dest_dir`` must not exist.
    """
    dest_dir.mkdir(parents=True)
    for entry in stock_dir.iterdir():
        if entry.name != f"{model}.xml":
            _link_or_copy(entry, dest_dir / entry.name)
    _link_or_copy(AUTOPILOT_XML, dest_dir / f"{_SYSTEM_NAME}.xml")

    tree = ET.parse(stock_dir / f"{model}.xml")
    root = tree.getroot()
    for output in root.findall("output"):
        root.remove(output)
    tags = [child.tag for child in root]
    if "flight_control" not in tags:
        raise ValueError(f"{model}: no <flight_control> to insert the autopilot before")
    system = ET.Element("system", {"file": _SYSTEM_NAME})
    system.tail = "\n"
    root.insert(tags.index("flight_control"), system)
    tree.write(dest_dir / f"{model}.xml", encoding="utf-8", xml_declaration=True)


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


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
    the commanded turn rate (:meth:`set_turn_rate`). Raises :class:`TrimError` if the model does
    not trim at that condition.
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
    ):
        if model not in AIRCRAFT_TYPES:
            raise ValueError(f"unknown aircraft {model!r}; known: {sorted(AIRCRAFT_TYPES)}")
        self.model = model
        self.type = AIRCRAFT_TYPES[model]
        self.gains = gains if gains is not None else self.type.gains
        self.origin = origin
        self._extra_nodes: dict[str, object] = {}
        with _jsbsim_log_captured() as log:
            self._fdm = self._load(log)
            self._nodes = self._check_properties()
            for f in fields(self.gains):
                self._fdm[GAIN_PROPERTIES[f.name]] = float(getattr(self.gains, f.name))
            self._ecef0_ft, self._c_ned0_ecef = self._origin_frame()
            self.flight_path_rad = float(flight_path_rad)
            self.start = self._place(np.asarray(start_ned_m, float), airspeed_mps, heading_rad)
            self._trim(log, airspeed_mps)
        self._engage()

    # ----- set-up -----

    def _load(self, log) -> jsbsim.FGFDMExec:
        fdm = jsbsim.FGFDMExec(None)  # the package's own aircraft, engine and systems data
        fdm.set_debug_level(0)
        stock_dir = Path(fdm.get_root_dir()) / "aircraft" / self.model
        tmp = Path(tempfile.mkdtemp(prefix="cosim-aircraft-"))
        try:
            write_aircraft_folder(self.model, stock_dir, tmp / "aircraft" / self.model)
            fdm.set_output_path(str(tmp))
            fdm.set_aircraft_path(str(tmp / "aircraft"))
            if not fdm.load_model(self.model):
                raise RuntimeError(f"JSBSim could not load {self.model}: {log.records[-5:]}")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        fdm.disable_output()
        fdm.set_dt(1.0 / RATE_HZ)
        return fdm

    def _check_properties(self) -> dict[str, object]:
        names = [*_STATE_PROPERTIES.values(), *_SETUP_PROPERTIES]
        if self.type.retract_gear:
            names += _GEAR_PROPERTIES
        manager = self._fdm.get_property_manager()
        missing = [name for name in names if not manager.hasNode(name)]
        if missing:
            raise PropertyNameError(f"{self.model} has no properties {missing}")
        return {key: self._node(name) for key, name in _STATE_PROPERTIES.items()}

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
        node = self._extra_nodes.get(name)
        if node is None:
            node = self._extra_nodes[name] = self._node(name)
        return node.get_double_value()

    def set(self, name: str, value: float) -> None:
        """Set an existing JSBSim property; an unknown name raises :class:`PropertyNameError`."""
        node = self._extra_nodes.get(name)
        if node is None:
            node = self._extra_nodes[name] = self._node(name)
        node.set_double_value(float(value))

    def body_to_ned(self) -> np.ndarray:
        """Rotation matrix from the body axes (FRD) to the origin's NED axes."""
        c_body_ecef = _matrix(self._fdm.get_propagate().get_Tec2b)
        return self._c_ned0_ecef @ c_body_ecef.T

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
            track_rad=_wrap_pi(v["track"]),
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
        """Drop the FDM (its temporary folder is already gone)."""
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


# ----- heading targets -----


def heading_capture_turn_rate(
    heading_rad: float, target_rad: float, rate_rad_s: float, capture_time_s: float = 1.0
) -> float:
    """Turn-rate command that flies to ``target_rad`` at ``|rate_rad_s|`` and captures it.

    Far from the target the command is the maneuver's rate toward the target; within
    ``|rate_rad_s| * capture_time_s`` of it the command is the heading error over
    ``capture_time_s``, so the heading settles on the target with that time constant instead of
    overshooting by the roll-out. The error is taken as given, not wrapped: pass unwrapped
    headings for turns beyond 180 deg.
    """
    rate = abs(rate_rad_s)
    return float(np.clip((target_rad - heading_rad) / capture_time_s, -rate, rate))


@dataclass
class HeadingLegs:
    """A maneuver flown as a sequence of heading targets, each at the maneuver's rate.

    ``offsets_rad`` are targets relative to the track at ``start_s`` (positive right), flown in
    order with :func:`heading_capture_turn_rate` at ``rate_rad_s``. A leg ends once the track is
    within ``switch_tolerance_rad`` of its target; the last target is then held. The track is
    unwrapped as it is fed in, so a maneuver may turn any number of times. Each leg reaches its
    target heading, so the maneuver lasts longer than its kinematic counterpart by about the
    roll-in and roll-out times, but passes through the kinematic headings and ends on the last.
    """

    start_s: float
    offsets_rad: tuple[float, ...]
    rate_rad_s: float
    capture_time_s: float = 1.0
    switch_tolerance_rad: float = math.radians(0.5)
    _initial: float | None = field(default=None, init=False, repr=False)
    _unwrapped: float | None = field(default=None, init=False, repr=False)
    _leg: int = field(default=0, init=False, repr=False)

    @classmethod
    def s_turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """S-turn of whole ``duration_s``; ``rate_rad_s`` is signed, positive turns right first.

        The first target is ``rate * duration / 2``, the heading the kinematic S-turn reaches.
        """
        offset = rate_rad_s * duration_s / 2.0
        return cls(start_s, (offset, 0.0), abs(rate_rad_s), **kw)

    @classmethod
    def ss_turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """Right-left-left-right (for a positive rate), the kinematic one's quarter headings."""
        offset = rate_rad_s * duration_s / 4.0
        return cls(start_s, (offset, 0.0, -offset, 0.0), abs(rate_rad_s), **kw)

    @classmethod
    def turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """One turn through ``rate_rad_s * duration_s``."""
        return cls(start_s, (rate_rad_s * duration_s,), abs(rate_rad_s), **kw)

    @property
    def initial_heading_rad(self) -> float | None:
        """The (unwrapped) track at ``start_s``, once the maneuver has started."""
        return self._initial

    @property
    def on_last_leg(self) -> bool:
        return self._initial is not None and self._leg == len(self.offsets_rad) - 1

    def target_rad(self) -> float:
        """The current leg's (unwrapped) target heading."""
        return self._initial + self.offsets_rad[self._leg]

    def turn_rate(self, t_s: float, track_rad: float) -> float:
        """The turn-rate command at time ``t_s`` for the current (wrapped) track angle.

        Call it every step: it unwraps the track from one call to the next.
        """
        if self._unwrapped is None:
            self._unwrapped = track_rad
        else:
            self._unwrapped += _wrap_pi(track_rad - self._unwrapped)
        if t_s < self.start_s:
            return 0.0
        if self._initial is None:
            self._initial = self._unwrapped
        while (
            self._leg < len(self.offsets_rad) - 1
            and abs(self.target_rad() - self._unwrapped) < self.switch_tolerance_rad
        ):
            self._leg += 1
        return heading_capture_turn_rate(
            self._unwrapped, self.target_rad(), self.rate_rad_s, self.capture_time_s
        )


# ----- checks -----

# Where the checks fly: Linkoping, the seed thesis's home, at the study's 1500 m
CHECK_ORIGIN = Geodetic(math.radians(58.41), math.radians(15.62), 1500.0)
# The study's conditions: the UAV at 50 m/s turning 4 deg/s, the intruder at 100 m/s, 10 deg/s
CHECK_CONDITIONS = {
    "c172x": (50.0, math.radians(4.0)),
    "t6texan2": (100.0, math.radians(10.0)),
}


@dataclass(frozen=True)
class Flight:
    """Samples of a flight, one per frame, as arrays named after :class:`AircraftState`."""

    samples: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.samples[name]

    def window(self, t0_s: float, t1_s: float) -> np.ndarray:
        t = self.samples["t_s"]
        return (t >= t0_s) & (t < t1_s)


def fly(aircraft: Aircraft, duration_s: float, command: Callable[[AircraftState], float]):
    """Fly ``duration_s``, setting the turn rate to ``command(state)`` every frame."""
    rows = []
    state = aircraft.state()
    for _ in range(round(duration_s * RATE_HZ)):
        aircraft.set_turn_rate(command(state))
        aircraft.step()
        state = aircraft.state()
        rows.append(state)
    return Flight({k: np.array([getattr(r, k) for r in rows]) for k in rows[0].as_dict()})


@dataclass(frozen=True)
class TurnFigures:
    """A steady turn after a step command, measured over a window after the roll-in."""

    model: str
    rate_cmd_rad_s: float
    rate_achieved_rad_s: float  # slope of the unwrapped track over the window
    max_abs_sideslip_rad: float  # over the window
    max_abs_sideslip_roll_in_rad: float  # over the whole turn, roll-in included
    max_altitude_error_m: float  # over the window, from the altitude hold
    max_airspeed_error_mps: float  # over the window, from the airspeed hold
    steady_bank_rad: float  # mean bank over the window
    roll_in_s: float  # from the step to 90 % of the steady bank

    @property
    def rate_ratio(self) -> float:
        return self.rate_achieved_rad_s / self.rate_cmd_rad_s


def measure_turn(
    model: str,
    rate_rad_s: float | None = None,
    *,
    airspeed_mps: float | None = None,
    straight_s: float = 3.0,
    turn_s: float = 20.0,
    window_s: tuple[float, float] = (5.0, 20.0),
) -> TurnFigures:
    """Fly straight, step the turn-rate command to ``rate_rad_s``, hold it; measure."""
    default_speed, default_rate = CHECK_CONDITIONS[model]
    speed = default_speed if airspeed_mps is None else airspeed_mps
    rate = default_rate if rate_rad_s is None else rate_rad_s
    with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
        altitude_hold, airspeed_hold = ac.altitude_hold_m, ac.airspeed_hold_mps
        t_step = ac.time_s + straight_s
        flight = fly(ac, straight_s + turn_s, lambda s: rate if s.t_s >= t_step else 0.0)
    t = flight["t_s"]
    w = flight.window(t_step + window_s[0], t_step + window_s[1])
    turning = t >= t_step
    track = np.unwrap(flight["track_rad"])
    steady_bank = float(np.mean(flight["roll_rad"][w]))
    reached = turning & (flight["roll_rad"] * math.copysign(1.0, steady_bank) >= 0.9 * abs(
        steady_bank
    ))
    return TurnFigures(
        model=model,
        rate_cmd_rad_s=rate,
        rate_achieved_rad_s=float(np.polyfit(t[w], track[w], 1)[0]),
        max_abs_sideslip_rad=float(np.max(np.abs(flight["sideslip_rad"][w]))),
        max_abs_sideslip_roll_in_rad=float(np.max(np.abs(flight["sideslip_rad"][turning]))),
        max_altitude_error_m=float(np.max(np.abs(flight["altitude_m"][w] - altitude_hold))),
        max_airspeed_error_mps=float(np.max(np.abs(flight["airspeed_mps"][w] - airspeed_hold))),
        steady_bank_rad=steady_bank,
        roll_in_s=float(t[np.argmax(reached)] - t_step) if reached.any() else math.inf,
    )


@dataclass(frozen=True)
class LevelFigures:
    """Straight and level flight under the autopilot."""

    model: str
    duration_s: float
    max_altitude_error_m: float
    max_airspeed_error_mps: float
    max_abs_bank_rad: float
    track_change_rad: float


def measure_straight_and_level(model: str, duration_s: float = 30.0) -> LevelFigures:
    speed, _ = CHECK_CONDITIONS[model]
    with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
        altitude_hold, airspeed_hold = ac.altitude_hold_m, ac.airspeed_hold_mps
        track0 = ac.state().track_rad
        flight = fly(ac, duration_s, lambda s: 0.0)
    return LevelFigures(
        model=model,
        duration_s=duration_s,
        max_altitude_error_m=float(np.max(np.abs(flight["altitude_m"] - altitude_hold))),
        max_airspeed_error_mps=float(np.max(np.abs(flight["airspeed_mps"] - airspeed_hold))),
        max_abs_bank_rad=float(np.max(np.abs(flight["roll_rad"]))),
        track_change_rad=_wrap_pi(float(flight["track_rad"][-1]) - track0),
    )


@dataclass(frozen=True)
class STurnFigures:
    """An S-turn flown to heading targets, beside the same S-turn flown on a timer."""

    model: str
    rate_rad_s: float
    duration_s: float
    peak_offset_rad: float  # largest track change, signed (the kinematic one: rate * D / 2)
    final_heading_error_rad: float  # track change ``settle_s`` after the kinematic end
    timed_final_heading_error_rad: float  # the same, flying the timed rate schedule


def measure_s_turn(
    model: str,
    rate_rad_s: float | None = None,
    duration_s: float = 4.0,
    *,
    start_s: float = 2.0,
    settle_s: float = 6.0,
) -> STurnFigures:
    """Fly an S-turn (first turn to the side of ``rate_rad_s``'s sign) to heading targets and
    on a timer; measure each one's heading ``settle_s`` after the kinematic S-turn would end."""
    speed, default_rate = CHECK_CONDITIONS[model]
    rate = default_rate if rate_rad_s is None else rate_rad_s
    total_s = start_s + duration_s + settle_s

    def track_change(command):
        with Aircraft(model, origin=CHECK_ORIGIN, airspeed_mps=speed) as ac:
            t0 = ac.time_s
            flight = fly(ac, total_s, lambda s: command(s.t_s - t0, s))
        change = np.unwrap(flight["track_rad"]) - flight["track_rad"][0]
        return change

    legs = HeadingLegs.s_turn(start_s, duration_s, rate)
    targeted = track_change(lambda t, s: legs.turn_rate(t, s.track_rad))

    def timed(t, _state):
        if start_s <= t < start_s + duration_s / 2:
            return rate
        if start_s + duration_s / 2 <= t < start_s + duration_s:
            return -rate
        return 0.0

    on_timer = track_change(timed)
    peak = targeted[np.argmax(np.abs(targeted))]
    return STurnFigures(
        model=model,
        rate_rad_s=rate,
        duration_s=duration_s,
        peak_offset_rad=float(peak),
        final_heading_error_rad=float(targeted[-1]),
        timed_final_heading_error_rad=float(on_timer[-1]),
    )
