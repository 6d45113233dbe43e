"""The autopilot parameter files of the deployment kit: read and found.

The files live in the package (``companion/kit/``), so that an installed companion (a wheel,
no checkout) finds what ``albatross preflight`` compares with and the SITL boots;
``deploy/ardupilot/albatross.parm`` and ``deploy/px4/albatross.params`` are links to them,
where the rest of the kit is.

Each file is in the format its autopilot's ground stations load, so that an operator loads
the very file ``albatross preflight`` compares with and the SITL shim boots:

* ArduPilot ``.parm`` (MAVProxy ``param load``, Mission Planner "Load from file"): one
  ``NAME VALUE`` (or ``NAME,VALUE``) per line.
* QGroundControl ``.params`` (PX4): ``VEHICLE_ID<TAB>COMPONENT_ID<TAB>NAME<TAB>VALUE<TAB>TYPE``
  per line, TYPE the MAV_PARAM_TYPE (6 INT32, 9 REAL32). QGroundControl splits on tabs and
  skips a line of another field count, so nothing may follow the type.

In both, a line starting with ``#`` is a comment. A comment line starting with ``#@`` is a
directive for the parameter on the next line, which the ground stations skip like any
comment:

* ``#@ reboot`` -- the autopilot takes the value only after a reboot (the fix says so);
* ``#@ optional: WHY`` -- some supported firmware lacks the parameter (ArduPlane 4.5/4.6 have
  no GUIDED_TIMEOUT): its absence is no fault, and WHY says what stands in for it.

Malformed files raise :class:`~albatross.config.ConfigError` naming the file and the line.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from albatross.config import ConfigError

__all__ = ["KIT_DIR", "DEPLOY_DIR", "KIT_FILES", "KitParam", "ParamFile", "load_param_file",
           "kit_path", "load_kit", "INT_TYPES", "REAL32"]

#: The kit's parameter files, package data.
KIT_DIR = Path(__file__).with_name("kit")
#: The deployment kit in a checkout (units, configs, links to the parameter files); absent
#: from an installed package.
DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"
#: The kit's parameter file of each autopilot family, relative to :data:`KIT_DIR` (and to
#: :data:`DEPLOY_DIR`, where a link stands for it).
KIT_FILES = {"ardupilot": Path("ardupilot") / "albatross.parm",
             "px4": Path("px4") / "albatross.params"}

#: MAV_PARAM_TYPE: UINT8 1, INT8 2, UINT16 3, INT16 4, UINT32 5, INT32 6, REAL32 9.
INT_TYPES = {1: (0, 2**8 - 1), 2: (-2**7, 2**7 - 1), 3: (0, 2**16 - 1), 4: (-2**15, 2**15 - 1),
             5: (0, 2**32 - 1), 6: (-2**31, 2**31 - 1)}
REAL32 = 9
# Both autopilots: at most 16 characters (PARAM_VALUE.param_id), upper case, digits, "_".
_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}\Z")


@dataclass(frozen=True)
class KitParam:
    """One parameter of a kit file.

    Attributes
    ----------
    name, value : the parameter and the value the kit sets.
    line : its line in the file (1-based), for messages.
    ptype : the MAV_PARAM_TYPE the file gives (QGroundControl files), else None.
    reboot : the autopilot applies it only after a reboot (``#@ reboot``).
    optional : why the parameter may be absent (``#@ optional: ...``), else None.
    """

    name: str
    value: float
    line: int
    ptype: int | None = None
    reboot: bool = False
    optional: str | None = None


@dataclass(frozen=True)
class ParamFile:
    """A parsed parameter file: its parameters in file order."""

    path: Path
    autopilot: Literal["ardupilot", "px4"]
    params: dict[str, KitParam]

    def values(self) -> dict[str, float]:
        """``{name: value}``: what the shim boots over its stock table."""
        return {p.name: p.value for p in self.params.values()}


def kit_path(autopilot: str) -> Path:
    """The kit's parameter file of ``autopilot`` ("ardupilot" or "px4")."""
    if autopilot not in KIT_FILES:
        raise ValueError(f"no kit parameter file for autopilot {autopilot!r} "
                         f"({', '.join(KIT_FILES)})")
    return KIT_DIR / KIT_FILES[autopilot]


def load_kit(autopilot: str) -> ParamFile:
    """The kit's parameter file of ``autopilot``, parsed."""
    return load_param_file(kit_path(autopilot))


def load_param_file(path: str | Path) -> ParamFile:
    """Read an ArduPilot ``.parm``/``.param`` or a QGroundControl ``.params`` file.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ConfigError
        A line is malformed, a name is not a parameter name or repeats, a value is not a
        number (or not whole for an integer type), or a directive is unknown.
    """
    p = Path(path)
    if p.suffix not in (".parm", ".param", ".params"):
        raise ConfigError(f"{p}: not a parameter file (.parm/.param: ArduPilot, "
                          ".params: QGroundControl)")
    if not p.is_file():
        raise FileNotFoundError(f"parameter file not found: {p}")
    qgc = p.suffix == ".params"
    params: dict[str, KitParam] = {}
    reboot, optional = False, None
    for n, raw in enumerate(p.read_text().splitlines(), start=1):
        line = raw.strip()
        if line.startswith("#@"):
            word, _, rest = line[2:].strip().partition(":")
            word = word.strip()
            if word == "reboot" and not rest:
                reboot = True
            elif word == "optional" and rest.strip():
                optional = rest.strip()
            else:
                raise ConfigError(f"{p}:{n}: unknown directive {line!r} "
                                  "(`#@ reboot` or `#@ optional: WHY`)")
            continue
        if not line or line.startswith("#"):
            continue
        kp = (_qgc_line if qgc else _parm_line)(p, n, raw)
        if kp.name in params:
            raise ConfigError(f"{p}:{n}: {kp.name} again (first on line "
                              f"{params[kp.name].line}): the autopilot would take the last")
        params[kp.name] = KitParam(kp.name, kp.value, n, kp.ptype, reboot, optional)
        reboot, optional = False, None
    if reboot or optional is not None:
        raise ConfigError(f"{p}: a `#@` directive at the end applies to no parameter")
    return ParamFile(p, "px4" if qgc else "ardupilot", params)


def _number(path: Path, n: int, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{path}:{n}: value {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{path}:{n}: value {text!r} is not finite")
    return v


def _checked_name(path: Path, n: int, name: str) -> str:
    if not _NAME.match(name):
        raise ConfigError(f"{path}:{n}: {name!r} is not a parameter name "
                          "(upper case, digits and _, at most 16 characters)")
    return name


def _parm_line(path: Path, n: int, raw: str) -> KitParam:
    # MAVProxy (pymavlink mavparm.load) drops a trailing comment and reads a comma as a space.
    fields = raw.split("#", 1)[0].replace(",", " ").split()
    if len(fields) != 2:
        raise ConfigError(f"{path}:{n}: expected `NAME VALUE`, got {raw.strip()!r}")
    return KitParam(_checked_name(path, n, fields[0]), _number(path, n, fields[1]), n)


def _qgc_line(path: Path, n: int, raw: str) -> KitParam:
    fields = raw.strip().split("\t")
    if len(fields) != 5:
        raise ConfigError(f"{path}:{n}: expected 5 tab-separated fields (vehicle id, "
                          f"component id, name, value, type), got {len(fields)}: "
                          f"{raw.strip()!r}")
    sysid, compid, name, value, ptype = (f.strip() for f in fields)
    if not (sysid.isdigit() and compid.isdigit() and ptype.isdigit()):
        raise ConfigError(f"{path}:{n}: vehicle id, component id and type must be whole "
                          f"numbers: {raw.strip()!r}")
    t = int(ptype)
    if t not in INT_TYPES and t != REAL32:
        raise ConfigError(f"{path}:{n}: type {t} is no MAV_PARAM_TYPE a PX4 parameter has "
                          "(6 INT32, 9 REAL32)")
    v = _number(path, n, value)
    if t in INT_TYPES:
        lo, hi = INT_TYPES[t]
        if not v.is_integer() or not lo <= v <= hi:
            raise ConfigError(f"{path}:{n}: {name} is an integer type ({t}) but the value "
                              f"is {value}")
    return KitParam(_checked_name(path, n, name), v, n, t)
