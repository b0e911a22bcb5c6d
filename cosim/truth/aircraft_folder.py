"""The throw-away aircraft folder that adds our autopilot system to a stock JSBSim model, and
the capture of JSBSim's log while loading and trimming.

JSBSim looks for ``<system file="...">`` in the aircraft's own folder first, so we build a
folder of symbolic links to the stock model's files (copies where links are not allowed), the
stock ``<model>.xml`` re-written with one ``<system file="cosim_autopilot"/>`` before its
``<flight_control>`` and without its ``<output>`` elements, and a link to our
``autopilot.xml``. JSBSim reads every file at load time, so the folder can go once the model is
loaded. The re-written model file is built once per process and model (parsing and writing the
stock XML cost about as much as JSBSim's own load of it).
"""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from functools import cache
from pathlib import Path

import jsbsim


def _autopilot_xml() -> Path:
    """Our autopilot system: the source tree's top-level ``aircraft/``, which a built wheel
    carries as package data in ``cosim/aircraft/`` (pyproject.toml maps one onto the other)."""
    here = Path(__file__).resolve()
    installed = here.parents[1] / "aircraft" / "autopilot.xml"
    return installed if installed.exists() else here.parents[2] / "aircraft" / "autopilot.xml"


AUTOPILOT_XML = _autopilot_xml()
# The name our system takes inside the temporary aircraft folder: distinct from the stock
# systems/Autopilot.xml, which "autopilot.xml" would shadow on a case-insensitive disk.
SYSTEM_NAME = "cosim_autopilot"


class CapturingLogger(jsbsim.FGLogger):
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
def jsbsim_log_captured():
    """JSBSim's logger is per thread: collect while inside, then put the previous one back."""
    previous = jsbsim.get_logger()
    logger = CapturingLogger()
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
    _link_or_copy(AUTOPILOT_XML, dest_dir / f"{SYSTEM_NAME}.xml")
    (dest_dir / f"{model}.xml").write_bytes(_model_xml_with_autopilot(model, str(stock_dir)))


@cache
def _model_xml_with_autopilot(model: str, stock_dir: str) -> bytes:
    """The stock ``<model>.xml`` without its outputs and with our system added, as bytes."""
    tree = ET.parse(Path(stock_dir) / f"{model}.xml")
    root = tree.getroot()
    for output in root.findall("output"):
        root.remove(output)
    tags = [child.tag for child in root]
    if "flight_control" not in tags:
        raise ValueError(f"{model}: no <flight_control> to insert the autopilot before")
    system = ET.Element("system", {"file": SYSTEM_NAME})
    system.tail = "\n"
    root.insert(tags.index("flight_control"), system)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
