"""The plant <-> MAVLink mapping: which plant variables a vehicle reports and which it drives.

Profiles: ``uav`` (a plant with the ``uav`` FMU's variables, :data:`UAV_VARIABLES`, renamed by the
``[vehicle] variables`` table) or ``generic`` (any other plant: the ``telemetry`` outputs and
``commands`` inputs, by default every Real output and input). See :mod:`bridge.vehicle.endpoint`.
"""

from __future__ import annotations

from base.errors import ScenarioError

UAV_VARIABLES = {  # role -> the uav FMU's variable (a [vehicle] `variables` table renames them)
    "x": "px", "y": "py", "psi": "psi", "x_meas": "px_meas", "y_meas": "py_meas", "psi_meas": "psi_meas",
    "vx": "vx", "vy": "vy", "wz": "wz", "v_cmd": "v_cmd", "wz_cmd": "wz_cmd",
}


ALTITUDE = "pz"  # a uav vehicle's altitude as it reports it (NED down, LOCAL_POSITION_NED.z, m): its own state
# (the uav plant moves in the plane), recorded beside the plant's columns as ``pz`` (Master.signals)


def vehicle_signals(spec, plant) -> list[str]:
    """What a vehicle records of its own beside ``plant``'s columns: a uav its altitude (:data:`ALTITUDE`),
    unless the FMU has a variable of that name."""
    return [ALTITUDE] if resolve_profile(spec, plant) == "uav" and ALTITUDE not in plant.variables else []


def resolve_profile(spec, plant) -> str:
    if spec.profile != "auto":
        return spec.profile
    names = set(plant.variables)
    needed = {spec.variables.get(r, v) for r, v in UAV_VARIABLES.items()}
    return "uav" if needed <= names else "generic"


def vehicle_inputs(spec, plant) -> list[str]:
    """The plant inputs the vehicle drives (checked against the FMU)."""
    profile = resolve_profile(spec, plant)
    if profile == "uav":
        roles = {r: spec.variables.get(r, v) for r, v in UAV_VARIABLES.items()}
        problems = [f"{role} -> {var}: {p}" for role, var in roles.items()
                    if (p := plant.problem(var, "input" if role in ("v_cmd", "wz_cmd") else "output"))]
        if problems:
            raise ScenarioError(f"vehicle profile uav does not fit {plant.path.name}: " + "; ".join(problems))
        return [roles["v_cmd"], roles["wz_cmd"]]
    inputs = list(spec.commands) if spec.commands is not None else [
        v.name for v in plant.md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")][:16]
    problems = [f"{n}: {p}" for n in inputs if (p := plant.problem(n, "input"))]
    if problems:
        raise ScenarioError(f"vehicle commands do not fit {plant.path.name}: " + "; ".join(problems))
    return inputs


def vehicle_telemetry(spec, plant) -> list[str]:
    """The outputs a generic vehicle sends (checked against the FMU)."""
    names = list(spec.telemetry) if spec.telemetry is not None else [
        v.name for v in plant.md.modelVariables if v.causality == "output" and v.type in ("Real", "Float64")]
    problems = [f"{n}: {p}" for n in names if (p := plant.problem(n, "output"))]
    if problems:
        raise ScenarioError(f"vehicle telemetry does not fit {plant.path.name}: " + "; ".join(problems))
    if spec.telemetry_message == "debug_float_array" and len(names) > 58:
        raise ScenarioError(f"vehicle telemetry: at most 58 values fit DEBUG_FLOAT_ARRAY, got {len(names)}")
    return names
