"""bridge.fleet.frames: a fleet's telemetry packed at once is what each vehicle's own frame() says, as pymavlink
reads it (every field, system id, sequence number and CRC), across flavours, altitudes and a GPS fault."""

from __future__ import annotations

import struct
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.link import frames
from bridge import scenario as sc
from bridge.link.channel import Channel, Tlog
from bridge.fleet.vehicles import Fleet
from bridge.fleet.frames import FleetFrames, batched
from bridge.fleet.spec import expand
from bridge.link.transports import MAX_DATAGRAM, LoopbackLink, link_pair
from bridge.vehicle.mapping import vehicle_inputs
from cosim.run import build_master, checked_plants


def _values(msg) -> dict:
    return {f: getattr(msg, f) for f in msg.fieldnames}


def test_a_fleets_batched_frames_are_each_vehicles_own(tmp_path):
    s = expand(sc.load("fleet_square"))
    fleet = s.section("fleet")
    base = s.section("vehicle")
    with checked_plants(s) as plants:
        inputs = {v.name: vehicle_inputs(base, plants[v.name]) for v in fleet.vehicles}
        master = build_master(s, plants, inputs)
        specs = [replace(base, system=v.system, plant=v.name, flavour="ardupilot" if i == 1 else "px4",
                         ready_after=0.0 if i == 1 else base.ready_after) for i, v in enumerate(fleet.vehicles)]
        links = [LoopbackLink.pair(f"ff{i}")[1] for i in range(len(specs))]
        chans = [Channel(k, sp.system, sp.component) for k, sp in zip(links, specs)]
        f = Fleet(master, [(v.name, sp, c) for v, sp, c in zip(fleet.vehicles, specs, chans)], [], lockstep=True)
        f.start()
        try:
            assert batched(f.vehicles) and f._frames is not None
            for k in range(12):  # move the plants: speed and turn rate commanded, the plants step
                for v in f.vehicles:
                    v.plant.u[v._input_idx[0]], v.plant.u[v._input_idx[1]] = 1.0 + 0.3 * k, 0.4
                f._advance()
                f._sample()
            f.vehicles[0].z, f.vehicles[2].z = -2.5, -0.75
            f.vehicles[2].failsafes.failed["gps"] = mavlink.FAILURE_TYPE_OFF  # as MAV_CMD_INJECT_FAILURE leaves it
            assert not f.vehicles[2].failsafes.gps_ok and f.vehicles[0].failsafes.gps_ok
            for v in f.vehicles:
                v.mav.seq = 250 + v.spec.system  # the sequence numbers wrap inside the frame
            before = [v.mav.seq for v in f.vehicles]
            ff = FleetFrames(f.vehicles)
            batch, stamp = [], struct.pack(">Q", 1_234_567)
            for lo, hi in ((0, 2), (2, 3)):  # three vehicles in two blocks
                packed, counts = ff.frames(lo, hi, 1_234_567)
                ends = packed.ends.tolist()
                assert ends[-1] == len(packed.blob)
                for v, a, b, count in zip(f.vehicles[lo:hi], [0] + ends[:-1], ends, counts):
                    mine = packed.blob[a:b]
                    bounds = frames.scanned(mine)  # whole frames, end to end, their CRCs right
                    assert len(bounds) == count and bounds[-1][1] == len(mine)
                    batch.append((v, [mine[x:y] for x, y, _ in bounds]))
                # the same frames as .tlog records, each after the stamp
                assert packed.logged == b"".join(stamp + fr for _, framed in batch[lo:hi] for fr in framed)
            for v, seq0, (_, framed) in zip(f.vehicles, before, batch):
                ref = mavlink.MAVLink(None, v.spec.system, v.spec.component)
                ref.seq = seq0
                theirs = []
                for m in v.frame():  # as the vehicle's channel frames them (pymavlink's send moves seq on)
                    theirs.append(m.pack(ref))
                    ref.seq = (ref.seq + 1) % 256
                assert v.mav.seq == ref.seq  # the channel moved past the frames
                assert len(framed) == len(theirs) == (6 if v.flavour == "ardupilot" else 5)
                reader = mavlink.MAVLink(None, 255, 190)
                for ours, want in zip(framed, theirs):
                    a, b = reader.decode(bytearray(ours)), reader.decode(bytearray(want))  # the CRC checked
                    assert (a.get_type(), a.get_seq(), a.get_srcSystem(), a.get_srcComponent()) == \
                           (b.get_type(), b.get_seq(), b.get_srcSystem(), b.get_srcComponent())
                    va, vb = _values(a), _values(b)
                    for name in va:  # floats: the same float32, or one rounding apart (numpy's cos vs libm's)
                        x, y = np.asarray(va[name], float), np.asarray(vb[name], float)
                        assert np.allclose(x, y, rtol=2e-7, atol=0), (a.get_type(), name, va[name], vb[name])
                    if ours != want:  # bytes differ only where a float32 did
                        assert a.get_type() in ("ATTITUDE_QUATERNION", "ATTITUDE"), a.get_type()
        finally:
            f.close(True)


@contextmanager
def shared_fleet(tmp_path, count: int, flavour=lambda i: None):
    """A lockstep fleet of ``count`` uav vehicles (fleet_square's) on one shared UDP link with one tlog,
    started, what it sent as it started read off: (fleet, its link, the ground's end, the tlog); the
    vehicle i flies ``flavour(i)`` (None: the scenario's)."""
    text = sc.builtin_path("fleet_square").read_text().replace("count = 3\n", f'count = {count}\nlink = "shared"\n')
    (tmp_path / "shared.toml").write_text(text)
    s = expand(sc.load(tmp_path / "shared.toml"))
    fleet, base = s.section("fleet"), s.section("vehicle")
    vehicle_link, ground = link_pair("udp")
    tlog = Tlog(tmp_path / "fleet.tlog")
    with checked_plants(s) as plants:
        inputs = {v.name: vehicle_inputs(base, plants[v.name]) for v in fleet.vehicles}
        master = build_master(s, plants, inputs)
        specs = [replace(base, system=v.system, plant=v.name, flavour=flavour(i) or base.flavour)
                 for i, v in enumerate(fleet.vehicles)]
        chans = [Channel(vehicle_link, sp.system, sp.component, tlog=tlog) for sp in specs]
        f = Fleet(master, [(v.name, sp, c) for v, sp, c in zip(fleet.vehicles, specs, chans)], [], lockstep=True)
        f.start()
        try:
            while ground.recv(0.2):  # what the vehicles sent as they started (heartbeats, first frames)
                pass
            yield f, vehicle_link, ground, tlog
        finally:
            f.close(True)
            vehicle_link.close()
            ground.close()


def test_a_fleets_batched_heartbeats_are_each_vehicles_own_and_only_the_due_ones(tmp_path):
    """FleetFrames.pack_rows: each vehicle's heartbeat rows (armed or not, PX4 or ArduPilot, a GPS fault) as
    its channel's send_rows frames them, byte for byte, its sequence numbers moved past them (wrapping).
    FleetFrames.heartbeats on a shared UDP link held as a step holds it: the due vehicles' only (not one
    done, not one due later), each one's four in one datagram's run, counted, tlogged."""
    with shared_fleet(tmp_path, 6, lambda i: "ardupilot" if i % 2 else "px4") as (f, vehicle_link, ground, tlog):
        vs = f.vehicles
        vs[1].armed, vs[1].mode, vs[4].mode, vs[2].z = True, "offboard", "land", -3.0
        vs[3].failsafes.failed["gps"] = mavlink.FAILURE_TYPE_OFF
        for v in vs:
            v.mav.seq = 251 + v.spec.system
        before = [v.mav.seq for v in vs]
        rows = [v.heartbeat_rows(10**9) for v in vs]
        packed = FleetFrames.pack_rows(vs, rows)
        ends = packed.ends.tolist()
        for v, seq, r, a, b in zip(vs, before, rows, [0] + ends[:-1], ends):
            want = b"".join(frames.pack_args(cls, args, (seq + c) % 256, v.spec.system, v.spec.component)
                            for c, (cls, args) in enumerate(r))
            assert packed.blob[a:b] == want and v.mav.seq == (seq + 4) % 256
        assert all(v._next_heartbeat_ns == 2 * 10**9 for v in vs)

        vs[2].done, vs[5]._next_heartbeat_ns = True, 3 * 10**9  # neither is due at 2 s
        sent = [v.channel.stats.sent for v in vs]
        tlog.flush()
        started = (tmp_path / "fleet.tlog").stat().st_size
        vehicle_link.hold()  # as Fleet.arrived's coalesced()
        f._frames.heartbeats(0, 6, 2 * 10**9)
        vehicle_link.release()
        data = b""
        while (d := ground.recv(0.5)):
            assert len(d) <= MAX_DATAGRAM
            data += d
        got = [frames.unpack(data[a:b]) for a, b, _ in frames.scanned(data)]
        due = [v for i, v in enumerate(vs) if i not in (2, 5)]
        assert [(m.get_srcSystem(), m.get_type()) for m in got] == [
            (v.spec.system, t) for v in due for t in ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE")]
        for v, m in zip(due, got[::4]):
            assert (m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status) == v._heartbeat_fields()
        for v, m in zip(due, got[3::4]):
            assert m.landed_state == v._extended_sys_state()[1][1]
        assert [v.channel.stats.sent - n for v, n in zip(vs, sent)] == [4, 4, 0, 4, 4, 0]
        assert vs[2]._next_heartbeat_ns == 2 * 10**9 and vs[0]._next_heartbeat_ns == 3 * 10**9
        tlog.close()
        logged = (tmp_path / "fleet.tlog").read_bytes()[started:]
        assert len(logged) == len(data) + 8 * len(got)  # each frame after its stamp


@pytest.mark.parametrize("blocks", [[(0, 12)], [(0, 5), (5, 12)]])
def test_a_blocks_frames_go_out_as_few_datagrams_as_fit_each_vehicles_whole(tmp_path, blocks):
    """FleetFrames.publish on a shared UDP link, held as a fleet's step holds it: every datagram at most
    MAX_DATAGRAM bytes and whole vehicles' frames, the vehicles in order, each vehicle's frames what it keeps to send again (and does,
    each frame its own tlog record), its channel counting them; the tlog's records the frames sent."""
    with shared_fleet(tmp_path, 12) as (f, vehicle_link, ground, tlog):
        tlog.flush()
        started = (tmp_path / "fleet.tlog").stat().st_size
        sent = [v.channel.stats.sent for v in f.vehicles]
        f._advance()
        f._sample()
        vehicle_link.hold()  # as Fleet.arrived's coalesced()
        for lo, hi in blocks:  # a block may start inside the link's run of vehicles
            f._frames.publish(lo, hi, 5.0)
        vehicle_link.release()
        datagrams = []
        while (d := ground.recv(0.5)):
            datagrams.append(d)
        assert 1 < len(datagrams) and all(len(d) <= MAX_DATAGRAM for d in datagrams)
        assert sum(map(len, datagrams)) > MAX_DATAGRAM * (len(datagrams) - 1) * 0.8  # filled, not one per vehicle
        mine = [v._frame for v in f.vehicles]
        assert b"".join(datagrams) == b"".join(mine)  # whole vehicles, in order
        at = 0
        for d in datagrams:  # each datagram ends where a vehicle's frames end
            at += len(d)
            assert at in np.cumsum([len(m) for m in mine])
        for v, m, before in zip(f.vehicles, mine, sent):
            framed = frames.scanned(m)
            assert len(framed) == 5 and framed[-1][1] == len(m)
            assert {frames.unpack(m[a:b]).get_srcSystem() for a, b, _ in framed} == {v.spec.system}
            assert v.channel.stats.sent == before + 5 and v._frame_sent_wall == 5.0
        f.vehicles[4]._heard = True  # it has heard its stack (else a heartbeat goes first)
        f.vehicles[4].resend_frame()  # the same frames again, each its own tlog record
        assert ground.recv(0.5) == mine[4] and f.vehicles[4].channel.stats.sent == sent[4] + 10
        tlog.close()
        data = (tmp_path / "fleet.tlog").read_bytes()[started:]
        records = []
        while data:
            size = 12 + data[9]  # after the 8-byte stamp: magic, payload length, ...
            records.append(data[8:8 + size])
            data = data[8 + size:]
        first = [m[a:b] for m in mine for a, b, _ in frames.scanned(m)]
        assert records == first + first[20:25]


def test_the_packer_is_pymavlinks_byte_for_byte():
    """Rows of random values of a few classes, zeros among them (the payload's trailing zeros dropped)."""
    rng = np.random.default_rng(3)
    for cls in (mavlink.MAVLink_attitude_message, mavlink.MAVLink_gps_raw_int_message,
                mavlink.MAVLink_set_position_target_local_ned_message, mavlink.MAVLink_heartbeat_message):
        p = frames.Packer(cls)
        rows = p.rows(40)
        for name in rows.dtype.names:
            kind = rows.dtype[name]
            if kind.kind == "f":
                rows[name] = np.where(rng.random(40) < 0.3, 0.0, rng.normal(0, 100, 40))
            else:
                info = np.iinfo(kind)
                rows[name] = np.where(rng.random(40) < 0.3, 0, rng.integers(info.min, info.max, 40, endpoint=True, dtype=kind))
        rows[-1] = np.zeros(1, rows.dtype)  # an all-zero payload keeps one byte
        seq, system = rng.integers(0, 256, 40), rng.integers(1, 251, 40)
        got = p.pack(rows, seq, system, 7)
        for i in range(40):
            mav = mavlink.MAVLink(None, int(system[i]), 7)
            mav.seq = int(seq[i])
            args = [rows[i][name].item() for name in cls.ordered_fieldnames]
            msg = cls(*[args[cls.ordered_fieldnames.index(f)] for f in cls.fieldnames])
            assert got[i] == msg.pack(mav), (cls.msgname, i)


@pytest.mark.parametrize("cls", list(mavlink.mavlink_map.values())[:400:7])
def test_the_wire_dtype_is_the_payload(cls):
    assert frames.wire_dtype(cls).itemsize == cls.unpacker.size
