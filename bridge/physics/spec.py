"""The ``[physics]`` table: a plant FMU as an autopilot's simulator (see :mod:`bridge.physics`).

    [physics]
    autopilot = "ardupilot"            # ardupilot (JSON backend) | px4 (simulator_mavlink)
    plant = "quad"                     # default: the scenario's main plant
    motors = ["m1", "m2", "m3", "m4"]  # inputs set from PWM channels 1..N (ArduPilot), controls 0..N-1 (PX4)
    pwm_min = 1000                     # ArduPilot: PWM of command 0 ...
    pwm_max = 2000                     # ... and of command 1
    port = 9002                        # the port the physics listens on: ArduPilot UDP 9002 (replies go to the
                                       # sender), PX4 TCP 4560 + instance (the default follows the autopilot)
    wait = 120.0                       # s to wait for the autopilot's first packet
    peer_timeout = 5.0                 # s without a packet, once flying, before the run ends with an error
    speed = 1.0                        # PX4: the lockstep's pace, simulated over wall-clock time (PX4_SIM_SPEED_FACTOR
                                       # of PX4's own simulators); 0: as fast as PX4 answers. ArduPilot paces
                                       # itself (arducopter --speedup)
    variables = { x = "pos_n" }        # role -> plant variable renames (roles: OUTPUT_ROLES)

The default variable names are the ``quadrotor`` FMU's; another airframe FMU fits once it has
the same roles (renamed here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from base.tables import TableReader

AUTOPILOTS = ("ardupilot", "px4")
ARDUPILOT_PORT, PX4_PORT = 9002, 4560  # their SITL's defaults (instance 0)
# role -> the quadrotor FMU's output; what each autopilot reads
OUTPUT_ROLES = {r: r for r in (
    "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r", "ax", "ay", "az",
    "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z", "mag_x", "mag_y", "mag_z",
    "baro_pressure", "baro_temp", "gps_lat", "gps_lon", "gps_alt", "gps_vn", "gps_ve", "gps_vd",
    "imu_count", "mag_count", "baro_count", "gps_count")}
ARDUPILOT_ROLES = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "accel_x", "accel_y", "accel_z",
                   "gyro_x", "gyro_y", "gyro_z")


@dataclass(frozen=True)
class PhysicsSpec:
    """The ``[physics]`` table of a scenario."""

    autopilot: str = "ardupilot"
    plant: str | None = None
    motors: tuple[str, ...] = ("m1", "m2", "m3", "m4")
    pwm_min: int = 1000
    pwm_max: int = 2000
    port: int = 9002
    wait: float = 120.0
    peer_timeout: float = 5.0
    speed: float = 1.0
    variables: Mapping[str, str] = field(default_factory=dict)

    def role(self, name: str) -> str:
        """The plant variable that plays ``name``."""
        return self.variables.get(name, OUTPUT_ROLES[name])

    def roles(self) -> tuple[str, ...]:
        return ARDUPILOT_ROLES if self.autopilot == "ardupilot" else tuple(OUTPUT_ROLES)

    def requirements(self, scenario, plants):
        """The plant variables the mapping names, for :func:`cosim.run.check`."""
        name = self.plant or scenario.main_plant.name
        for var in self.motors:
            yield name, var, "input", "physics.motors"
        for role in self.roles():
            yield name, self.role(role), "output", f"physics ({self.autopilot}: {role})"


def parse_physics(raw: Mapping[str, Any], source: str) -> PhysicsSpec:
    r = TableReader(source, raw, "physics", set(PhysicsSpec.__dataclass_fields__))
    kw: dict[str, Any] = {}
    if "autopilot" in raw:
        kw["autopilot"] = r.get("autopilot", (str,), "ardupilot or px4")
        if kw["autopilot"] not in AUTOPILOTS:
            raise r.error("autopilot", f"expected one of {', '.join(AUTOPILOTS)}, got {kw['autopilot']!r}")
    if "plant" in raw:
        kw["plant"] = r.get("plant", (str,), "a plant name")
    if "motors" in raw:
        m = r.get("motors", (list,), "an array of input names")
        if not m or not all(isinstance(x, str) for x in m) or len(m) > 16:
            raise r.error("motors", f"expected 1 to 16 input names, got {m!r}")
        kw["motors"] = tuple(m)
    for k in ("pwm_min", "pwm_max", "port"):
        if k in raw:
            kw[k] = r.get(k, (int,), "an integer")
    if "port" not in kw and kw.get("autopilot") == "px4":
        kw["port"] = PX4_PORT
    if not 0 <= kw.get("port", 9002) <= 65535:
        raise r.error("port", f"expected 0..65535, got {kw['port']}")
    if not kw.get("pwm_min", 1000) < kw.get("pwm_max", 2000):
        raise r.error("pwm_max", "must be above pwm_min")
    for k in ("wait", "peer_timeout"):
        if k in raw:
            kw[k] = float(r.get(k, (int, float), "seconds"))
            if not kw[k] > 0:
                raise r.error(k, f"must be positive, got {kw[k]}")
    if "speed" in raw:
        kw["speed"] = float(r.get("speed", (int, float), "a speed factor"))
        if not (kw["speed"] >= 0 and math.isfinite(kw["speed"])):
            raise r.error("speed", f"expected a factor >= 0 (0: as fast as the autopilot answers), got {kw['speed']}")
    if "variables" in raw:
        v = r.get("variables", (dict,), "a table role = variable")
        unknown = sorted(set(v) - set(OUTPUT_ROLES))
        if unknown:
            raise r.error(f"variables.{unknown[0]}", f"unknown role (roles: {', '.join(OUTPUT_ROLES)})")
        if not all(isinstance(x, str) for x in v.values()):
            raise r.error("variables", "expected variable names")
        kw["variables"] = dict(v)
    return PhysicsSpec(**kw)


class PhysicsSection:
    """The ``[physics]`` table as a scenario section (:class:`cosim.scenario.Section`)."""

    name = "physics"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed) -> PhysicsSpec:
        spec = parse_physics(table, source)
        if spec.plant is not None:
            core.plant_named(spec.plant, "physics.plant")
        return spec


SECTION = PhysicsSection()
