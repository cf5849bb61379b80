"""The ``[firmware]`` table: which autopilot SITL firmware a flight flies, with what parameters, on
which instance and its ports (:mod:`bridge.firmware.autopilot` starts it, :mod:`bridge.firmware.flight`
flies it).

    [firmware]
    autopilot = "ardupilot"             # ardupilot (ArduCopter SITL) | px4 (PX4 SITL)
    path = "~/ardupilot/build/sitl/bin/arducopter"   # the binary (ArduPilot) or the build folder (PX4,
                                        # build/px4_sitl_default); default: --firmware PATH, else
                                        # FMULINK_ARDUCOPTER / FMULINK_PX4
    defaults = ["copter.parm"]          # ArduPilot: parameter files (default: the checkout's stock
                                        # Tools/autotest/default_params/copter.parm, or FMULINK_ARDUCOPTER_DEFAULTS)
    params = { SIM_WIND_SPD = 3.0 }     # parameters set at boot (ArduPilot: one more defaults file;
                                        # PX4: PX4_PARAM_<NAME>, read by its rcS)
    speedup = 10.0                      # simulated over wall-clock time: ArduPilot --speedup, PX4's lockstep
                                        # pace (PX4_SIM_SPEED_FACTOR; 0: as fast as PX4 answers)
    instance = "auto"                   # the first instance whose ports are free (or a number: -I N / -i N)
    instances = [0, 1, 2]               # a [fleet]'s, one per vehicle (default: the first free ones)
    ready_timeout = 120.0               # wall s for the firmware to take its physics and its stack
    stop_timeout = 10.0                 # wall s for it to end on SIGTERM before SIGKILL
    model = "none_iris"                 # the firmware's physics: fmulink's by default (PX4: PX4_SIM_MODEL none_iris,
                                        # an airframe that runs simulator_mavlink; ArduPilot: --model JSON);
                                        # its own (PX4 "sihsim_quadx", ArduPilot "quad") for a comparison
    args = []                           # more command-line arguments for the firmware
    boot = "each"                       # each: every flight boots the firmware; once: a flight that ends
                                        # landed and disarmed leaves it booted for this process's next flight
                                        # of the same table (ArduPilot; see bridge.firmware.kept)
    settle = 30.0                       # boot once: s the kept vehicle stands still on the ground, carried back to
                                        # its start, before the next flight (ArduCopter's height estimate takes
                                        # about 30 s to recover from a landing)

Ports follow each autopilot's own instance rules (:func:`ports`): ArduPilot ``-I N``: MAVLink TCP
5760 + 10N (SERIAL0, where the stack connects), JSON physics UDP 9002 + 10N; PX4 ``-i N``: simulator
TCP 4560 + N, offboard MAVLink UDP 14540 + N (MAV_SYS_ID 1 + N).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from base.errors import ScenarioError
from base.tables import TableReader

from bridge.vehicle.spec import VehicleSpec

AUTOPILOTS = ("ardupilot", "px4")
ENV = {"ardupilot": "FMULINK_ARDUCOPTER", "px4": "FMULINK_PX4"}  # where the firmware is found by default
DEFAULTS_ENV = "FMULINK_ARDUCOPTER_DEFAULTS"
MODELS = {"ardupilot": "JSON:127.0.0.1", "px4": "none_iris"}  # each firmware's physics when it is fmulink's
MAX_INSTANCES = 32
LOG = "firmware.log"
READY_TEXT = "Waiting for connection"  # what ArduCopter SITL prints once it listens on SERIAL0 (it steps once a client is there)
LOG_TAIL = 1500  # characters of firmware.log an error quotes
BOOTS = ("each", "once")
LIVE = {"ardupilot": ("ATC_", "PSC_"), "px4": ("MC_", "MPC_")}  # parameter families the firmware reads while it runs


@dataclass(frozen=True)
class Ports:
    """One instance's ports on 127.0.0.1."""

    physics: int  # where fmulink's physics listens (ArduPilot UDP, PX4 TCP)
    mavlink: int  # where the stack talks to the autopilot (ArduPilot TCP SERIAL0, PX4 UDP offboard)
    bound: tuple[tuple[str, int], ...]  # every (udp|tcp, port) the instance binds, checked free before use
    observer: int  # the flight's observer's port (ArduPilot TCP SERIAL1, PX4 UDP GCS link): no fault cuts it

    def stack_url(self, autopilot: str) -> str:
        """The ``fmulink stack --link`` URL of this instance."""
        return (f"tcpout://127.0.0.1:{self.mavlink}" if autopilot == "ardupilot"
                else f"udpin://127.0.0.1:{self.mavlink}")

    def observer_url(self, autopilot: str) -> str:
        """The observer's link (bridge.firmware.observer): a client of SERIAL1, or PX4's GCS link's partner."""
        return f"{'tcpout' if autopilot == 'ardupilot' else 'udpout'}://127.0.0.1:{self.observer}"


def ports(autopilot: str, instance: int) -> Ports:
    """The autopilot's own port rules for ``instance`` (ArduPilot SITL ``-I N``, PX4 SITL ``-i N``)."""
    n = instance
    if autopilot == "ardupilot":  # SERIAL0..2 on TCP 5760/5762/5763, RC in on UDP 5501, JSON on 9002, IRLock 9005
        bound = (("tcp", 5760 + 10 * n), ("tcp", 5762 + 10 * n), ("tcp", 5763 + 10 * n), ("udp", 5501 + 10 * n),
                 ("udp", 9002 + 10 * n), ("udp", 9003 + 10 * n), ("udp", 9005 + 10 * n))
        return Ports(9002 + 10 * n, 5760 + 10 * n, bound, 5762 + 10 * n)
    # simulator TCP 4560, offboard 14540 / onboard 14580 / GCS 18570 (local ports of its MAVLink instances)
    bound = (("tcp", 4560 + n), ("udp", 14540 + n), ("udp", 14580 + n), ("udp", 18570 + n))
    return Ports(4560 + n, 14540 + n, bound, 18570 + n)


def vehicle_of(spec: "FirmwareSpec", instance: int) -> VehicleSpec:
    """What the stack flies: the autopilot of ``instance`` (the uav profile in its own flavour)."""
    return VehicleSpec(profile="uav", flavour=spec.autopilot, system=system_id(spec.autopilot, instance))


def fleet_links(spec: "FirmwareSpec", vehicles: int) -> list[tuple[VehicleSpec, str]]:
    """A firmware fleet's stack links: (the vehicle, its instance's stack URL) per vehicle, on ``[firmware]
    instances`` (default 0, 1, ...)."""
    numbers = list(spec.instances) or list(range(vehicles))
    return [(vehicle_of(spec, n), ports(spec.autopilot, n).stack_url(spec.autopilot)) for n in numbers]


def system_id(autopilot: str, instance: int) -> int:
    """The MAVLink system id the instance runs with (PX4's rcS sets MAV_SYS_ID = 1 + instance;
    ArduPilot keeps SYSID_THISMAV 1 on every instance)."""
    return 1 + instance if autopilot == "px4" else 1


@dataclass(frozen=True)
class FirmwareSpec:
    """The ``[firmware]`` table of a scenario."""

    autopilot: str = "ardupilot"
    path: str | None = None  # resolved against the scenario's folder; None: the environment variable
    defaults: tuple[str, ...] = ()
    params: Mapping[str, float] = field(default_factory=dict)
    speedup: float = 1.0
    instance: int | None = None  # None: the first free one
    instances: tuple[int, ...] = ()  # a fleet's, one per vehicle (); (): the first free ones
    ready_timeout: float = 120.0
    stop_timeout: float = 10.0  # wall s a firmware has to end on SIGTERM before it is killed (SIGKILL)
    model: str | None = None  # None: fmulink's physics (MODELS)
    args: tuple[str, ...] = ()
    boot: str = "each"
    settle: float = 30.0
    base_dir: str = "."

    def boot_key(self) -> tuple:
        """What a booted firmware is, but for the parameters the firmware reads while it runs (:data:`LIVE`): a
        kept autopilot flies a flight whose table has the same key (bridge.firmware.kept)."""
        live = LIVE[self.autopilot]
        fixed = tuple(sorted((k, v) for k, v in self.params.items() if not k.startswith(live)))
        return (self.autopilot, self.path, self.defaults, fixed, self.speedup, self.instance, self.model, self.args,
                self.base_dir)

    def located(self, override: str | None = None) -> Path:
        """The firmware (``override``: ``--firmware PATH``), or a :class:`ScenarioError` saying how to name it."""
        where = override or self.path or os.environ.get(ENV[self.autopilot])
        what = "an ArduCopter SITL binary" if self.autopilot == "ardupilot" else "a PX4 SITL build folder"
        if not where:
            raise ScenarioError(f"firmware.path: no {self.autopilot} firmware named: set firmware.path, --firmware "
                                f"PATH or {ENV[self.autopilot]} ({what})")
        p = Path(os.path.expanduser(where))
        p = p if p.is_absolute() else (Path(self.base_dir) / p).resolve()
        exe = p if self.autopilot == "ardupilot" else p / "bin" / "px4"
        if not exe.is_file() or not os.access(exe, os.X_OK):
            raise ScenarioError(f"firmware.path: {p} is not {what} (no executable {exe})")
        return p

    def parameter_files(self, binary: Path) -> list[Path]:
        """ArduPilot's defaults files: the table's, or the stock copter.parm of the binary's checkout."""
        if self.defaults:
            files = [Path(d) if Path(d).is_absolute() else (Path(self.base_dir) / d).resolve() for d in self.defaults]
        elif os.environ.get(DEFAULTS_ENV):
            files = [Path(os.environ[DEFAULTS_ENV])]
        else:
            files = [ardupilot_checkout(binary) / "Tools" / "autotest" / "default_params" / "copter.parm"]
        for f in files:
            if not f.is_file():
                raise ScenarioError(f"firmware.defaults: no parameter file {f} (set firmware.defaults or {DEFAULTS_ENV})")
        return files


def ardupilot_checkout(binary: Path) -> Path:
    """The ArduPilot checkout a SITL binary was built in (``CHECKOUT/build/sitl/bin/arducopter``)."""
    parents = binary.resolve().parents
    return parents[3] if len(parents) > 3 else parents[-1]


def parse_firmware(raw: Mapping[str, Any], source: str, base_dir: Path) -> FirmwareSpec:
    r = TableReader(source, raw, "firmware", set(FirmwareSpec.__dataclass_fields__) - {"base_dir"})
    kw: dict[str, Any] = {"base_dir": str(base_dir)}
    autopilot = r.get("autopilot", (str,), "ardupilot or px4", required=True)
    if autopilot not in AUTOPILOTS:
        raise r.error("autopilot", f"expected one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")
    kw["autopilot"] = autopilot
    for k in ("path", "model"):
        if k in raw:
            kw[k] = r.get(k, (str,), "a string")
    if "defaults" in raw:
        d = r.get("defaults", (str, list), "a parameter file or an array of them")
        d = [d] if isinstance(d, str) else d
        if not all(isinstance(x, str) for x in d):
            raise r.error("defaults", f"expected file names, got {d!r}")
        kw["defaults"] = tuple(d)
    if "params" in raw:
        p = r.get("params", (dict,), "a table NAME = number")
        for name, v in p.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise r.error(f"params.{name}", f"expected a finite number, got {v!r}")
            if not name.replace("_", "").isalnum() or len(name) > 16:
                raise r.error(f"params.{name}", "expected a parameter name (letters, digits, _; at most 16)")
        kw["params"] = dict(p)
    if "speedup" in raw:
        kw["speedup"] = float(r.get("speedup", (int, float), "a speed-up factor"))
        least = 0.0 if autopilot == "px4" else 1.0
        if not (kw["speedup"] >= least and math.isfinite(kw["speedup"])) or (autopilot == "px4" and 0 < kw["speedup"] < 0.1):
            raise r.error("speedup", f"expected a factor >= {least:g}"
                          + (" (0: as fast as PX4 answers)" if autopilot == "px4" else "") + f", got {kw['speedup']}")
    if "instance" in raw:
        i = r.get("instance", (int, str), '"auto" or an instance number')
        if i != "auto" and not (isinstance(i, int) and 0 <= i < MAX_INSTANCES):
            raise r.error("instance", f'expected "auto" or 0..{MAX_INSTANCES - 1}, got {i!r}')
        kw["instance"] = None if i == "auto" else i
    if "instances" in raw:
        i = r.get("instances", (list,), "an array of instance numbers, one per vehicle of the fleet")
        if not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n < MAX_INSTANCES for n in i) or \
                len(set(i)) != len(i):
            raise r.error("instances", f"expected distinct instance numbers 0..{MAX_INSTANCES - 1}, got {i!r}")
        kw["instances"] = tuple(i)
    for key in ("ready_timeout", "stop_timeout"):
        if key in raw:
            kw[key] = float(r.get(key, (int, float), "seconds"))
            if not kw[key] > 0:
                raise r.error(key, f"must be positive, got {kw[key]}")
    if "settle" in raw:
        kw["settle"] = float(r.get("settle", (int, float), "seconds"))
        if not (0 <= kw["settle"] <= 600):
            raise r.error("settle", f"expected 0 to 600 s, got {kw['settle']}")
    if "args" in raw:
        a = r.get("args", (list,), "an array of strings")
        if not all(isinstance(x, str) for x in a):
            raise r.error("args", f"expected strings, got {a!r}")
        kw["args"] = tuple(a)
    if "boot" in raw:
        kw["boot"] = r.get("boot", (str,), "each or once")
        if kw["boot"] not in BOOTS:
            raise r.error("boot", f"expected one of {', '.join(BOOTS)}, got {kw['boot']!r}")
        if kw["boot"] == "once" and autopilot != "ardupilot":
            raise r.error("boot", "once: only ArduPilot keeps a booted firmware for the next flight (PX4's simulator "
                          "link is not handed on yet); use each")
    return FirmwareSpec(**kw)


class FirmwareSection:
    """The ``[firmware]`` table as a scenario section (:class:`cosim.scenario.Section`); it needs the
    ``[physics]`` table of the same autopilot (parsed before it), a ``[stack]`` (its mission; checked
    by :mod:`bridge.scenario`) and no ``[vehicle]``: the vehicle is the autopilot."""

    name = "firmware"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed) -> FirmwareSpec:
        spec = parse_firmware(table, source, core.plants[0].base_dir if core.plants else Path.cwd())
        physics = parsed.get("physics")
        if physics is None:
            raise ScenarioError(f"{source}: firmware: a firmware flight needs a [physics] table (autopilot = "
                                f"{spec.autopilot!r}): the plant FMU the firmware flies on")
        if physics.autopilot != spec.autopilot:
            raise ScenarioError(f"{source}: firmware.autopilot: {spec.autopilot!r}, but physics.autopilot is "
                                f"{physics.autopilot!r}")
        if parsed.get("vehicle") is not None:
            raise ScenarioError(f"{source}: vehicle: a firmware flight's vehicle is the autopilot; remove the "
                                "[vehicle] table (the stack's target follows [firmware])")
        return spec


SECTION = FirmwareSection()
