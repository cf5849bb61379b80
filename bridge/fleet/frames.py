"""A lockstep uav fleet's telemetry, every vehicle's frame of a step packed at once.

The batched twin of :meth:`bridge.vehicle.endpoint.Vehicle.frame` (uav profile, lockstep, unsigned): the same
messages with the same fields (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
GPS_RAW_INT, and ArduPilot's EKF_STATUS_REPORT), each vehicle's values read from its plant's outputs and
its own state (altitude, GPS fault, readiness), computed over a block of vehicles as numpy columns and
packed by :func:`bridge.link.frames.pack_many` in one compiled pass, end to end, vehicle by vehicle: no message
object, no frame object per vehicle (the outputs of a block of plants read in one copy). Each vehicle's frames
carry its own system id and its channel's next sequence numbers, so what goes out is what the vehicle's own
channel would have framed (the frames parse with pymavlink into the values ``frame`` computes;
tests/test_fleet_frames.py). :meth:`FleetFrames.publish` sends each vehicle's frames as one slice of that
buffer (what it keeps to send again; a link's vehicles in one call: :func:`bridge.link.transports.send_parts`),
and writes the tlog's records the same pass laid out, in one write.
Used by :class:`bridge.fleet.vehicles.Fleet` when every vehicle qualifies (:func:`batched`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from bridge.link.channel import MAV
from bridge.link.frames import Packed, Packer, pack_many
from bridge.link.transports import send_parts

EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial: the flat-earth offset around home of Vehicle.frame
_ROLES = ("x_meas", "y_meas", "psi_meas", "vx", "vy", "wz")
_PACKERS: dict[type, Packer] = {}
_HEARTBEATS = [MAV.MAVLink_heartbeat_message, MAV.MAVLink_sys_status_message, MAV.MAVLink_system_time_message,
               MAV.MAVLink_extended_sys_state_message]  # a uav vehicle's once a second (Vehicle.heartbeat_rows)


def _packer(cls) -> Packer:
    p = _PACKERS.get(cls)
    if p is None:
        p = _PACKERS[cls] = Packer(cls)
    return p


def _send(links: Sequence, blob: bytes, ends: list[int]) -> None:
    """Vehicle i's part of ``blob`` (ending at ``ends[i]``, the next starting there) sent on ``links[i]``,
    each run of consecutive vehicles on one link in one call (:func:`bridge.link.transports.send_parts`)."""
    start, k, n = 0, 0, len(links)
    while k < n:
        link, j = links[k], k + 1
        while j < n and links[j] is link:
            j += 1
        send_parts(link, blob, ends[k:j], start)
        start, k = ends[j - 1], j


def batched(vehicles: Sequence) -> bool:
    """Whether :class:`FleetFrames` frames these vehicles: uav profile, lockstep, unsigned channels, one tlog
    (or none), and one plant layout (the same outputs at the same indices)."""
    if not vehicles:
        return False
    first = vehicles[0]
    if not all(v.profile == "uav" and v.lockstep and not v.channel.signed and v.channel.tlog is first.channel.tlog
               for v in vehicles):
        return False
    return all(v.plant.outputs == first.plant.outputs and v.roles == first.roles for v in vehicles)


class FleetFrames:
    """Every vehicle's telemetry frame of the current step (see the module doc)."""

    def __init__(self, vehicles: Sequence):
        self.vehicles = list(vehicles)
        first = self.vehicles[0]
        self.idx = np.array([first.plant.outputs.index(first.roles[r]) for r in _ROLES])
        home = np.array([v.spec.home for v in self.vehicles], dtype=float)
        self.lat0, self.lon0, self.alt0 = home[:, 0], home[:, 1], home[:, 2]
        self.lon_scale = EARTH_RADIUS * np.cos(np.radians(self.lat0))
        self.mavs = [v.channel.mav for v in self.vehicles]  # each vehicle's sequence numbers
        self.links = [v.channel.link for v in self.vehicles]
        self.tlog = first.channel.tlog  # the fleet's one tlog (batched)
        self.ys = [v.plant.y for v in self.vehicles]  # each plant's outputs (bound for the session, updated in place)
        self.failsafes = [v.failsafes for v in self.vehicles]
        self.system = np.array([v.mav.srcSystem for v in self.vehicles], dtype=np.uint8)
        self.component = np.array([v.mav.srcComponent for v in self.vehicles], dtype=np.uint8)
        self.ardupilot = np.array([v.flavour == "ardupilot" for v in self.vehicles])
        self.ready_after = np.array([v.spec.ready_after for v in self.vehicles], dtype=float)
        warm = _packer(MAV.MAVLink_heartbeat_message)
        warm.pack(warm.rows(1), 0, 1, 1)  # the packing pass compiled (or loaded from numba's cache) now, not in a step
        self.classes = [MAV.MAVLink_attitude_message, MAV.MAVLink_attitude_quaternion_message,
                        MAV.MAVLink_local_position_ned_message, MAV.MAVLink_global_position_int_message,
                        MAV.MAVLink_gps_raw_int_message]

    def frames(self, lo: int, hi: int, stamp: int | None = None) -> tuple[Packed, list[int]]:
        """The frames of vehicles ``lo`` to ``hi`` (exclusive) end to end (with ``stamp``, as .tlog records
        too: :func:`bridge.link.frames.pack_many`), each vehicle's in the order :meth:`Vehicle.frame` lists them,
        and how many each has; each vehicle's channel's sequence number is moved past its frames (the caller
        sends them: :meth:`publish`)."""
        vs = self.vehicles[lo:hi]
        n = len(vs)
        lat0, lon0, alt0, lon_scale = self.lat0[lo:hi], self.lon0[lo:hi], self.alt0[lo:hi], self.lon_scale[lo:hi]
        system, component = self.system[lo:hi], self.component[lo:hi]
        ardupilot, ready_after = self.ardupilot[lo:hi], self.ready_after[lo:hi]
        first = vs[0]
        ms, us = first.boot_ms(), first.boot_us()
        y = np.concatenate(self.ys[lo:hi]).reshape(n, -1)[:, self.idx]
        x, yy, psi, vx, vy, wz = y.T
        z = np.fromiter((v.z for v in vs), float, n)
        gps_ok = np.fromiter((f.gps_ok for f in self.failsafes[lo:hi]), bool, n)
        mavs = self.mavs[lo:hi]
        seq0 = np.fromiter((m.seq for m in mavs), np.int64, n)

        yaw = (psi + np.pi) % (2 * np.pi) - np.pi  # base.angles.wrap
        lat = lat0 + np.degrees(x / EARTH_RADIUS)
        lon = lon0 + np.degrees(yy / lon_scale)
        alt = alt0 - z
        with np.errstate(invalid="ignore"):  # a plant output that is not finite packs as the cast gives it
            lat7, lon7, alt_mm = np.rint(lat * 1e7), np.rint(lon * 1e7), np.rint(alt * 1000)
            hdg = np.rint(np.degrees(yaw) % 360 * 100) % 36000
            speed = np.hypot(vx, vy)
            cog = np.where(speed > 0.05, np.rint(np.degrees(np.arctan2(vy, vx)) % 360 * 100) % 36000, 65535)

        packers = [_packer(c) for c in self.classes]
        att, attq, lpn, gpi, gps = (p.rows(n) for p in packers)
        att["time_boot_ms"], att["yaw"], att["yawspeed"] = ms, yaw, wz
        attq["time_boot_ms"], attq["q1"], attq["q4"], attq["yawspeed"] = ms, np.cos(yaw / 2), np.sin(yaw / 2), wz
        lpn["time_boot_ms"], lpn["x"], lpn["y"], lpn["z"], lpn["vx"], lpn["vy"] = ms, x, yy, z, vx, vy
        with np.errstate(invalid="ignore"):
            gpi["time_boot_ms"], gpi["lat"], gpi["lon"], gpi["alt"] = ms, lat7, lon7, alt_mm
            gpi["relative_alt"], gpi["vx"], gpi["vy"], gpi["hdg"] = np.rint(-z * 1000), np.rint(vx * 100), np.rint(vy * 100), hdg
            ok = gps_ok
            gps["time_usec"] = us
            gps["fix_type"] = np.where(ok, 3, 0)
            gps["lat"], gps["lon"], gps["alt"] = np.where(ok, lat7, 0), np.where(ok, lon7, 0), np.where(ok, alt_mm, 0)
            gps["eph"], gps["epv"] = np.where(ok, 100, 65535), np.where(ok, 100, 65535)
            gps["vel"] = np.where(ok, np.rint(speed * 100), 65535)
            gps["cog"] = np.where(ok, cog, 65535)
            gps["satellites_visible"] = np.where(ok, 10, 0)

        rows = [att, attq, lpn, gpi, gps]
        if ardupilot.any():
            ekf_p = _packer(MAV.MAVLink_ekf_status_report_message)
            ekf = ekf_p.rows(n)
            ekf["flags"] = np.where(us / 1e6 >= ready_after, 0x3FF, 0)
            for f in ("velocity_variance", "pos_horiz_variance", "pos_vert_variance", "compass_variance"):
                ekf[f] = 0.01
            packers.append(ekf_p)
            rows.append(ekf)
        count = len(self.classes) + ardupilot
        packed = pack_many(packers, rows, count, seq0, system, component, stamp)
        for m, seq in zip(mavs, ((seq0 + count) % 256).tolist()):
            m.seq = seq
        return packed, count.tolist()

    def heartbeats(self, lo: int, hi: int, t_ns: int) -> None:
        """:meth:`Vehicle.heartbeat` of vehicles ``lo`` to ``hi`` (exclusive), those not done and due at session
        time ``t_ns`` (in a fleet that started together, every one of them once a second): their rows
        (:meth:`Vehicle.heartbeat_rows`) packed at once (:meth:`pack_rows`), sent as each vehicle's own
        channel sends them, in one write each, and written to the tlog in one write."""
        due = [v for v in self.vehicles[lo:hi] if not v.done and t_ns >= v._next_heartbeat_ns]
        if not due:
            return
        tlog = self.tlog
        packed = self.pack_rows(due, [v.heartbeat_rows(t_ns) for v in due], None if tlog is None else tlog.now_us())
        if tlog is not None:  # logged before sent, as Channel.send_frames
            tlog.write_records(packed.logged)
        _send([v.channel.link for v in due], packed.blob, packed.ends.tolist())
        count = len(_HEARTBEATS)
        for v in due:
            v.channel.stats.sent += count

    @staticmethod
    def pack_rows(vehicles: Sequence, rows: Sequence[list[tuple]], stamp: int | None = None) -> Packed:
        """Each uav vehicle's heartbeat rows (:meth:`Vehicle.heartbeat_rows`: the classes of ``_HEARTBEATS``, in
        that order) as its channel frames them (:meth:`Channel.send_rows`: its system, component
        and next sequence numbers, which it moves past them), every vehicle's at once (:func:`pack_many`)."""
        n, classes = len(vehicles), _HEARTBEATS
        packers = [_packer(c) for c in classes]
        tables = []
        for c, (cls, p) in enumerate(zip(classes, packers)):
            table = p.rows(n)
            for name, column in zip(cls.fieldnames, zip(*(r[c][1] for r in rows))):
                table[name] = column
            tables.append(table)
        mavs = [v.channel.mav for v in vehicles]
        seq0 = np.fromiter((m.seq for m in mavs), np.int64, n)
        system = np.fromiter((m.srcSystem for m in mavs), np.uint8, n)
        component = np.fromiter((m.srcComponent for m in mavs), np.uint8, n)
        packed = pack_many(packers, tables, len(classes), seq0, system, component, stamp)
        for m, seq in zip(mavs, ((seq0 + len(classes)) % 256).tolist()):
            m.seq = seq
        return packed

    def publish(self, lo: int, hi: int, now: float) -> None:
        """:meth:`Vehicle.publish_frame` of vehicles ``lo`` to ``hi`` (exclusive): their frames of this step
        (:meth:`frames`) sent, each vehicle's in one write (in a fleet's step its links gather them into as
        few datagrams as fit: ``links.coalesced``), and written to their tlog in one write."""
        tlog = self.tlog
        packed, counts = self.frames(lo, hi, None if tlog is None else tlog.now_us())
        blob, ends = packed.blob, packed.ends.tolist()
        if tlog is not None:  # logged before sent, as Channel.send_frames
            tlog.write_records(packed.logged)
        _send(self.links[lo:hi], blob, ends)
        start = 0
        for v, end, count in zip(self.vehicles[lo:hi], ends, counts):
            v.framed(blob[start:end], count, now)
            start = end
