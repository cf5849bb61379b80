"""The MAVLink bridge: transports on 127.0.0.1, the codec channel under hostile input, the vehicle's
protocols against pymavlink's own client (mavutil), signing, failsafe, lockstep under link faults,
and determinism across transports. Loops are bounded; waits end by themselves."""

from __future__ import annotations

import contextlib
import math
import os
import random
import socket
import threading
import time
from dataclasses import replace

import numpy as np

import pytest
from pymavlink import mavutil

from base.errors import FmulinkError, LinkClosed, LinkError, ScenarioError
from bridge import scenario as sc
from bridge.link.channel import MAV, Channel, load_signing_key
from bridge.link.faults import Faults, FaultyLink
from bridge.link.transports import MAX_DATAGRAM, LoopbackLink, coalesced, open_link, parse_url, send_parts
from bridge.link.modes import decode_mode, encode_mode, px4_custom_mode
from bridge.vehicle.position_loop import PlanarAutopilot, Setpoint
from bridge.sitl import LinkOptions, plan
from bridge.sitl import run as sitl_run
from bridge.vehicle.endpoint import Vehicle
from bridge.vehicle.spec import VehicleSpec
from cosim.observers import MemoryRecorder
from cosim.run import build_master, checked_plants


def free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- links ------------------------------------------------------------------------------------


def _roundtrip(a, b, payload=b"\xfd hello"):
    a.send(payload)
    got = b""
    for _ in range(100):
        got += b.recv(0.05)
        if len(got) >= len(payload):
            break
    assert got == payload
    b.send(payload[::-1])
    back = b""
    for _ in range(100):
        back += a.recv(0.05)
        if len(back) >= len(payload):
            break
    assert back == payload[::-1]


def test_loopback_link_by_name_and_close():
    a = open_link("loopback://t1")
    b = open_link("loopback://t1")
    _roundtrip(a, b)
    b.close()
    with pytest.raises(LinkClosed):
        a.recv(0.01)


def test_udp_links():
    port = free_port()
    server = open_link(f"udpin://127.0.0.1:{port}")
    client = open_link(f"udpout://127.0.0.1:{port}")
    _roundtrip(client, server)  # udpin answers whoever spoke last
    server.close(), client.close()


def test_a_udpout_link_hears_its_peer_only_and_a_spin_returns_what_arrives():
    """udpout is connected to its peer: its replies arrive, a stranger's datagram does not; an unanswered
    send is silence. UdpLink.spin returns a datagram that arrives while it polls, b"" when none came."""
    server = open_link("udpin://127.0.0.1:0")
    client = open_link(f"udpout://127.0.0.1:{server.local_address[1]}")
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert client.spin(0.01) == b""
        client.send(b"ping")
        assert server.spin(2.0) == b"ping"
        stranger.sendto(b"not from the peer", client.local_address)
        server.send(b"pong")
        assert client.spin(2.0) == b"pong" and client.recv(0.2) == b""
        server.close()
        client.send(b"nobody there")  # the ICMP reply that comes back is read as silence
        assert client.spin(0.05) == b"" and client.recv(0.05) == b""
    finally:
        stranger.close(), client.close(), server.close()


def test_a_channel_rests_its_spin_after_spins_that_find_nothing_and_still_reads_what_comes():
    """Channel.recv's spin pays only while the peer answers within it: after SPIN_MISSES spins in a row that
    found nothing, the next SPIN_REST receives do not spin (they block at once); a frame that arrives is read
    all the same, and a spin that finds one keeps the channel spinning."""
    from bridge.link import channel as ch

    server = open_link("udpin://127.0.0.1:0")
    client = open_link(f"udpout://127.0.0.1:{server.local_address[1]}")
    spins = []
    spin = server.spin
    server.spin = lambda seconds: spins.append(seconds) or spin(seconds)
    rx, tx = Channel(server, 1, 1), Channel(client, 255, 190)
    try:
        for _ in range(ch.SPIN_MISSES):
            assert rx.recv(0.0, spin=0.001) == []
        assert len(spins) == ch.SPIN_MISSES
        tx.send(tx.mav.heartbeat_encode(6, 8, 0, 0, 4, 3))
        got = rx.recv(2.0, spin=0.001)  # resting: no spin, the blocking receive reads it
        assert [m.get_type() for m in got] == ["HEARTBEAT"] and len(spins) == ch.SPIN_MISSES
        for _ in range(ch.SPIN_REST - 1):
            rx.recv(0.0, spin=0.001)
        assert len(spins) == ch.SPIN_MISSES  # the rest is over ...
        tx.send(tx.mav.heartbeat_encode(6, 8, 0, 0, 4, 3))
        assert [m.get_type() for m in rx.recv(0.0, spin=2.0)] == ["HEARTBEAT"]  # ... it spins, and finds it
        assert len(spins) == ch.SPIN_MISSES + 1
    finally:
        client.close(), server.close()


def test_tcp_links_and_dead_peer():
    server = open_link("tcpin://127.0.0.1:0")
    client = open_link(f"tcpout://127.0.0.1:{server.local_address[1]}")
    _roundtrip(client, server)
    client.close()
    with pytest.raises(LinkClosed):
        for _ in range(50):
            server.recv(0.02)
    server.close()


def test_serial_link_over_a_pty():
    pytest.importorskip("serial")
    master_fd, slave_fd = os.openpty()
    name = os.ttyname(slave_fd)
    link = open_link(f"serial://{name}:57600")
    try:
        os.write(master_fd, b"\xfd abc")
        got = b""
        for _ in range(50):
            got += link.recv(0.05)
            if len(got) >= 5:
                break
        assert got == b"\xfd abc"
        link.send(b"xyz")
        assert os.read(master_fd, 3) == b"xyz"
    finally:
        link.close()
        os.close(master_fd)
        os.close(slave_fd)


@pytest.mark.parametrize("url, needle", [("http://x:1", "unknown link scheme"), ("udpin://127.0.0.1", "a port is required"),
                                         ("serial:///dev/ttyUSB0", "expected serial:///dev/DEVICE:BAUD"),
                                         ("loopback://", "needs a name"), ("udpin://127.0.0.1:99999", "port")])
def test_bad_urls(url, needle):
    with pytest.raises(LinkError, match=needle):
        parse_url(url)


def test_port_in_use_is_a_clear_error():
    a = open_link("udpin://127.0.0.1:0")
    with pytest.raises(LinkError, match="cannot bind"):
        open_link(f"udpin://127.0.0.1:{a.local_address[1]}")
    a.close()


# ---- the channel ---------------------------------------------------------------------------------


def test_channel_drops_and_counts_corrupt_frames_and_resyncs():
    a, b = LoopbackLink.pair()
    tx, rx = Channel(a, 1, 1), Channel(b, 255, 190)
    rng = random.Random(7)
    good = 0
    for i in range(2000):
        frame = bytearray(MAV.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx.mav))
        if rng.random() < 0.3:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        else:
            good += 1
        a.send(bytes(frame))
    msgs = rx.recv(0.1)
    assert len(msgs) == good and all(m.get_type() == "ATTITUDE" for m in msgs)
    assert rx.stats.bad_crc > 0 and rx.stats.received == good


def test_send_many_is_one_write_on_a_stream_and_whole_frames_in_few_datagrams_on_udp():
    """A step's messages: one write on a byte stream, in order, every frame counted (and tlogged); on UDP
    as few datagrams as hold them (at most MAX_DATAGRAM bytes each, no frame split), each parsed whole."""
    writes = []

    class Stream:
        def send(self, data):
            writes.append(data)

    ch = Channel(Stream(), 1, 1)
    msgs = [MAV.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0) for i in range(3)]
    ch.send_many(msgs)
    assert len(writes) == 1 and ch.stats.sent == 3
    decoded = Channel(Stream(), 255, 190).feed(writes[0])
    assert [m.time_boot_ms for m in decoded] == [0, 1, 2] and [m.get_seq() for m in decoded] == [0, 1, 2]
    a = open_link("udpin://127.0.0.1:0")
    b = open_link(f"udpout://127.0.0.1:{a.local_address[1]}")
    try:
        Channel(b, 1, 1).send_many(msgs)
        assert a.recv(1.0) == writes[0]  # the three frames in one datagram
        many = [MAV.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0) for i in range(100)]
        tx = Channel(b, 1, 1)
        tx.send_many(many)
        rx = Channel(a, 255, 190)
        got = []
        sizes = []
        while len(got) < 100:
            d = a.recv(1.0)
            assert d, "a datagram went missing on loopback"
            sizes.append(len(d))
            got += rx._parse(d)
        frame = len(writes[0]) // 3
        assert [m.time_boot_ms for m in got] == list(range(100)) and rx.stats.received == 100
        assert all(s % frame == 0 and s <= MAX_DATAGRAM for s in sizes) and len(sizes) == -(-100 // (MAX_DATAGRAM // frame))
    finally:
        a.close(), b.close()


@pytest.mark.parametrize("held", [True, False])
def test_send_parts_sends_the_datagrams_of_a_send_a_part(held):
    """A fleet's frames sent link by link (links.send_parts): on UDP, held (a fleet's step) or not, after
    what the link held already, the datagrams of sending each part on its own, part for part; on a link
    without it (loopback), one send a part."""
    rng = random.Random(7)
    sizes = [700, 700, 1360, 41] + [rng.choice((40, 180, 260, 700, 1400, 1600)) for _ in range(60)] + [700]  # 1400
    # bytes fill a datagram, 1401 do not
    data = bytes(rng.randrange(256) for _ in range(sum(sizes) + 90))
    ends = (90 + np.cumsum(sizes)).tolist()
    got = {}
    for how in ("parts", "one by one"):
        a = open_link("udpin://127.0.0.1:0")
        b = open_link(f"udpout://127.0.0.1:{a.local_address[1]}")
        try:
            with coalesced([b]) if held else contextlib.nullcontext():
                b.send(b"x" * 500)  # in hand before the parts
                if how == "parts":
                    send_parts(b, data, ends, 90)
                else:
                    for start, end in zip([90] + ends[:-1], ends):
                        b.send(data[start:end])
                b.send(b"y" * 1300)  # after them: not in the last parts' datagram
            got[how] = []
            while (d := a.recv(0.5)):
                got[how].append(d)
        finally:
            a.close(), b.close()
    assert got["parts"] == got["one by one"] and b"".join(got["parts"]) == b"x" * 500 + data[90:] + b"y" * 1300
    if held:  # gathered: fewer datagrams than parts, none over the limit but a part that is alone
        assert len(got["parts"]) < len(sizes) and all(len(d) <= MAX_DATAGRAM or len(d) == 1600
                                                      for d in got["parts"])
    else:
        assert len(got["parts"]) == len(sizes) + 2
    x, y = LoopbackLink.pair()
    send_parts(x, data, ends[:3], 90)
    assert y.recv(0.0) == data[90:ends[2]]


def test_a_coalesced_datagram_with_a_bad_frame_keeps_the_good_ones_around_it():
    """A corrupted frame inside a burst is counted; the frames before and after it still arrive."""
    mav = Channel(None, 1, 1)
    frames = [mav._frame(MAV.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0)) for i in range(5)]
    bad = bytearray(frames[2])
    bad[12] ^= 0xFF  # a payload byte: the CRC no longer matches
    rx = Channel(None, 255, 190)
    got = rx._parse(b"".join(frames[:2]) + bytes(bad) + b"".join(frames[3:]))
    assert [m.time_boot_ms for m in got] == [0, 1, 3, 4] and rx.stats.bad_crc == 1


@pytest.mark.parametrize("kind", ["stream", "datagram"])
def test_channel_survives_hostile_bytes(kind):
    if kind == "stream":
        a, b = LoopbackLink.pair()
    else:
        b = open_link("udpin://127.0.0.1:0")
        a = open_link(f"udpout://127.0.0.1:{b.local_address[1]}")
    tx, rx = Channel(a, 1, 1), Channel(b, 255, 190)
    rng = random.Random(3)
    for _ in range(300):  # random garbage, truncated frames, frames with random payloads
        garbage = rng.randrange(3)
        if garbage == 0:
            a.send(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        elif garbage == 1:
            f = MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(tx.mav)
            a.send(f[: rng.randrange(1, len(f))])
        else:
            a.send(bytes([0xFD, rng.randrange(256), 0, 0, 0, 1, 1]) + bytes(rng.randrange(256) for _ in range(280)))
        rx.recv(0.0)
    # a stream parser inside a bogus frame needs its claimed length (at most 280 bytes) to resync;
    # a datagram parser starts clean with the next datagram
    n = 20 if kind == "stream" else 2
    for _ in range(n):
        tx.send(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    got = []
    for _ in range(20):
        got += [m.get_type() for m in rx.recv(0.02)]
    assert got.count("HEARTBEAT") >= (n - 14 if kind == "stream" else n)  # recovered; nothing raised
    assert rx.stats.malformed + rx.stats.bad_crc > 0
    a.close(), b.close()


def test_signing_rejects_unsigned_and_wrongly_signed():
    key = bytes(range(32))
    a, b = LoopbackLink.pair()
    signed, plain, wrong = Channel(a, 1, 1, signing_key=key), Channel(a, 1, 1), Channel(a, 1, 1, signing_key=bytes(32))
    rx = Channel(b, 255, 190, signing_key=key)
    signed.send(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    plain.send(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    wrong.send(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    assert len(rx.recv(0.05)) == 1
    assert rx.stats.unsigned == 1 and rx.stats.bad_signature == 1


def test_signing_key_file(tmp_path):
    hexkey = tmp_path / "k.hex"
    hexkey.write_text("00" * 31 + "ff\n")
    assert load_signing_key(hexkey) == bytes(31) + b"\xff"
    phrase = tmp_path / "k.txt"
    phrase.write_text("correct horse")
    assert len(load_signing_key(phrase)) == 32


# ---- modes and the position loop -----------------------------------------------------------------


def test_mode_encodings_round_trip():
    for mode in ("manual", "offboard", "takeoff", "hold", "land"):
        assert decode_mode("px4", encode_mode("px4", mode)) == mode
    assert encode_mode("px4", "offboard") == px4_custom_mode(6) == 6 << 16
    assert encode_mode("ardupilot", "offboard") == 4  # GUIDED
    assert decode_mode("ardupilot", 17) == "hold"  # BRAKE, what MAVSDK's offboard.stop() asks for


def test_planar_autopilot_within_limits():
    ap = PlanarAutopilot(v_max=1.5, wz_max=0.5, kp_pos=0.8, kp_yaw=2.0)
    v, wz = ap.command(Setpoint(position=(10.0, 0.0)), 0.0, 0.0, 0.0)
    assert v == 1.5 and wz == 0.0  # straight ahead, capped speed
    v, wz = ap.command(Setpoint(position=(0.0, 10.0)), 0.0, 0.0, 0.0)
    assert v == pytest.approx(0.0, abs=1e-9) and wz == 0.5  # target abeam: turn first, capped rate
    v, wz = ap.command(Setpoint(velocity=(0.3, 0.0), yaw_rate=-0.2), 0.0, 0.0, 0.0)
    assert v == pytest.approx(0.3) and wz == -0.2
    v, wz = ap.command(Setpoint(position=(0.0, 0.0), yaw=1.0), 0.0, 0.0, 0.0)
    assert v == 0.0 and wz == 0.5  # at the target: hold the yaw target
    assert ap.command(None, 0, 0, 0) == (0.0, 0.0)


# ---- a served vehicle and a real pymavlink client ------------------------------------------------


@contextlib.contextmanager
def served(scenario, *, realtime=True, signing_key=None, **spec_changes):
    """The scenario's vehicle in a thread on udpout://127.0.0.1:PORT; yields (vehicle, client, recorder)."""
    spec = replace(scenario.section("vehicle") or VehicleSpec(), **spec_changes)
    scenario = scenario.with_section("vehicle", spec)
    with checked_plants(scenario) as plants:
        name, _, inputs = plan(plants, scenario)
        master = build_master(scenario, plants, {name: inputs})
        port = free_port()
        client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        chan = Channel(open_link(f"udpout://127.0.0.1:{port}"), spec.system, spec.component, signing_key=signing_key)
        mem = MemoryRecorder()
        vehicle = Vehicle(master, name, chan, spec, lockstep=not realtime, observers=[mem])
        stop = threading.Event()
        errors = []

        def loop():
            try:
                vehicle.start()
                while not stop.is_set() and vehicle.poll(0.002):
                    pass
                vehicle.close(vehicle.done)
            except BaseException as e:  # surfaced by the test
                errors.append(e)

        t = threading.Thread(target=loop, daemon=True)
        t.start()
        try:
            assert client.wait_heartbeat(timeout=10) is not None, "no heartbeat from the vehicle"
            yield vehicle, client, mem
        finally:
            stop.set()
            t.join(timeout=10)
            client.close()
            chan.close()
        if errors:
            raise errors[0]


def uav_scenario(**sim):
    s = sc.load("default")
    return s.with_simulation(stop_ns=600_000_000_000, transport="direct", **sim)


def recv(client, kind, timeout=5.0, cond=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = client.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def command(client, cmd, *params, timeout=5.0):
    p = list(params) + [0.0] * (7 - len(params))
    client.mav.command_long_send(1, 1, cmd, 0, *p)
    return recv(client, "COMMAND_ACK", timeout, lambda m: m.command == cmd).result


def test_heartbeat_sys_status_and_requested_messages():
    with served(uav_scenario()) as (vehicle, client, _):
        hb = recv(client, "HEARTBEAT")
        assert hb.type == MAV.MAV_TYPE_QUADROTOR and hb.autopilot == MAV.MAV_AUTOPILOT_PX4
        assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
        st = recv(client, "SYS_STATUS")
        gps = MAV.MAV_SYS_STATUS_SENSOR_GPS
        assert st.onboard_control_sensors_present & gps and st.onboard_control_sensors_health & gps
        fence = MAV.MAV_SYS_STATUS_GEOFENCE  # no fence: not present, not enabled, and not breached
        assert not st.onboard_control_sensors_present & fence and not st.onboard_control_sensors_enabled & fence
        assert st.onboard_control_sensors_health & fence
        assert command(client, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == MAV.MAV_RESULT_ACCEPTED
        assert recv(client, "AUTOPILOT_VERSION").capabilities & MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert command(client, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION) == MAV.MAV_RESULT_ACCEPTED
        home = recv(client, "HOME_POSITION")
        assert home.latitude == round(47.397742 * 1e7)
        assert command(client, 31000) == MAV.MAV_RESULT_UNSUPPORTED  # never silence
        assert command(client, MAV.MAV_CMD_REQUEST_MESSAGE, 9999) == MAV.MAV_RESULT_UNSUPPORTED
        for kind in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
                     "SYSTEM_TIME", "EXTENDED_SYS_STATE"):
            recv(client, kind)
        assert vehicle.stats.unsupported_commands == 2


def test_parameter_protocol_changes_the_fmu():
    with served(uav_scenario()) as (vehicle, client, _):
        client.mav.param_request_list_send(1, 1)
        params = {}
        while True:
            m = recv(client, "PARAM_VALUE")
            params[m.param_id] = m
            if len(params) == m.param_count:
                break
        assert {"tau_v", "v_max", "seed", "substeps", "sigma_pos"} <= set(params)
        assert sorted(p.param_index for p in params.values()) == list(range(len(params)))
        assert params["tau_v"].param_value == pytest.approx(0.5)
        client.mav.param_request_read_send(1, 1, b"v_max", -1)
        assert recv(client, "PARAM_VALUE", cond=lambda m: m.param_id == "v_max").param_value == pytest.approx(1.5)
        client.mav.param_set_send(1, 1, b"tau_v", 0.25, MAV.MAV_PARAM_TYPE_REAL32)
        assert recv(client, "PARAM_VALUE", cond=lambda m: m.param_id == "tau_v").param_value == pytest.approx(0.25)
        assert vehicle.plant.get("tau_v") == pytest.approx(0.25)  # the FMU itself changed
        client.mav.param_set_send(1, 1, b"substeps", 3.0, MAV.MAV_PARAM_TYPE_INT32)  # fixed: refused
        echoed = recv(client, "PARAM_VALUE", cond=lambda m: m.param_id == "substeps")
        assert vehicle.plant.get("substeps") == 10 and echoed.param_type == MAV.MAV_PARAM_TYPE_INT32
        assert "fixed" in recv(client, "STATUSTEXT").text


def test_ftp_is_nacked_so_ground_stations_fall_back():
    with served(uav_scenario()) as (_, client, _):
        payload = [7, 0, 0, 4] + [0] * 247  # seq 7, OpenFileRO "@PARAM/param.pck"
        client.mav.file_transfer_protocol_send(0, 1, 1, payload)
        m = recv(client, "FILE_TRANSFER_PROTOCOL")
        assert m.payload[3] == 129 and m.payload[5] == 4 and m.payload[12] == 10  # NAK, FileNotFound
        assert m.payload[0] == 8


@pytest.mark.parametrize("flavour, mode_params, custom", [("px4", (1, 6, 0), 6 << 16), ("ardupilot", (1, 4), 4)])
def test_arm_offboard_takeoff_and_fly_a_setpoint(flavour, mode_params, custom):
    with served(uav_scenario(), flavour=flavour, speed=4.0) as (vehicle, client, mem):  # real time, 4x
        if flavour == "px4":  # arm, AUTO.TAKEOFF (all params NaN but the altitude), then OFFBOARD
            assert command(client, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
            assert command(client, MAV.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 6, 3.0) == MAV.MAV_RESULT_ACCEPTED
            recv(client, "HEARTBEAT", cond=lambda m: m.custom_mode == px4_custom_mode(4, 2))  # AUTO.TAKEOFF
            recv(client, "LOCAL_POSITION_NED", 10, lambda m: m.z < -2.9)  # the reported altitude climbs, holds
            assert command(client, MAV.MAV_CMD_DO_SET_MODE, *mode_params) == MAV.MAV_RESULT_ACCEPTED
        else:  # ArduCopter: takeoff only in GUIDED; GUIDED, arm, NAV_TAKEOFF(param7 = altitude)
            assert command(client, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
            assert command(client, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == MAV.MAV_RESULT_DENIED
            assert command(client, MAV.MAV_CMD_DO_SET_MODE, *mode_params) == MAV.MAV_RESULT_ACCEPTED
            assert command(client, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == MAV.MAV_RESULT_ACCEPTED
            recv(client, "LOCAL_POSITION_NED", 10, lambda m: m.z < -2.9)
        hb = recv(client, "HEARTBEAT", cond=lambda m: m.custom_mode == custom)
        assert hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
        deadline = time.monotonic() + 20
        target = (3.0, 1.0)
        while time.monotonic() < deadline:  # stream the setpoint, as offboard requires, until there
            client.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DF8, *target, -3.0,
                                                          0, 0, 0, 0, 0, 0, 0, 0)
            p = recv(client, "LOCAL_POSITION_NED")
            if np.hypot(p.x - target[0], p.y - target[1]) < 0.3:
                break
        else:
            raise AssertionError("the vehicle did not reach the setpoint")
        cols = mem.columns
        v_cmd = mem.values[:, cols.index("v_cmd")]
        assert v_cmd.max() <= 1.5 + 1e-12 and np.abs(mem.values[:, cols.index("wz_cmd")]).max() <= 0.5 + 1e-12


def test_realtime_failsafe_engages_and_resumes():
    # a failsafe timeout far above a loaded machine's scheduling stalls: the 20 Hz stream never trips it
    with served(uav_scenario(), failsafe_timeout=1.0) as (vehicle, client, mem):
        command(client, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(client, MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0)

        def stream(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                client.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_BODY_NED, 0x0DC7, 0, 0, 0,
                                                              1.0, 0, 0, 0, 0, 0, 0, 0)  # 1 m/s ahead
                time.sleep(0.05)

        stream(1.0)
        assert not vehicle.failsafe
        text = recv(client, "STATUSTEXT", 5, lambda m: "failsafe:" in m.text)  # silence: hold
        assert vehicle.failsafe and vehicle.stats.failsafe_engaged == 1
        n_hold = len(mem.times)
        time.sleep(0.3)
        held = mem.values[n_hold:, mem.columns.index("v_cmd")]
        assert len(held) and np.all(held == 0.0)  # holding: zero speed command
        stream(0.5)
        recv(client, "STATUSTEXT", 5, lambda m: "cleared" in m.text)
        assert not vehicle.failsafe and "holding" in text.text


def test_signed_vehicle_rejects_unsigned_commands():
    key = bytes(range(1, 33))
    with served(uav_scenario(), signing_key=key) as (vehicle, client, _):
        for _ in range(3):
            client.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 5
        while vehicle.channel.stats.unsigned < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert vehicle.channel.stats.unsigned == 3 and not vehicle.armed  # rejected, counted, safe
        client.setup_signing(key, sign_outgoing=True)
        assert command(client, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
        assert vehicle.armed


# ---- lockstep runs --------------------------------------------------------------------------------


def short(name: str, seconds: float):
    s = sc.load(name)
    return s.with_simulation(stop_ns=int(seconds * 1e9))


def lockstep(scenario, transport, options=LinkOptions()):
    with checked_plants(scenario) as plants:
        name, _, inputs = plan(plants, scenario)
        master = build_master(scenario, plants, {name: inputs})
        mem = MemoryRecorder()
        out = sitl_run(master, name, scenario, transport, [mem], options=options)
        return mem, out


def test_a_stack_slow_on_a_frame_does_not_take_the_vehicle_for_gone(monkeypatch):
    """The time the stack spends on what it heard (a filter compiled on the first frame, on a fresh clone) is
    its own, not the vehicle's silence: a first frame that takes the stack longer than [vehicle]
    peer_timeout to answer ends nothing."""
    from controllers.waypoints import WaypointMission

    s = short("default", 2.0)
    s = s.with_section("vehicle", replace(s.section("vehicle"), peer_timeout=0.3))
    fly, slow = WaypointMission.__call__, []

    def first_frame_slow(self, t, estimate, reference=None):
        if not slow:
            slow.append(t)
            time.sleep(0.6)  # twice the peer timeout, in the stack's own work on the frame
        return fly(self, t, estimate, reference)

    monkeypatch.setattr(WaypointMission, "__call__", first_frame_slow)
    mem, out = lockstep(s, "inproc")
    assert slow and len(mem.values) == 41  # every step of the 2 s flown


@pytest.mark.parametrize("name, seconds", [("default", 20.0), ("two_link_mavlink", 0.5), ("two_link_robot", 0.5),
                                           ("uav_guidance", 5.0)])
def test_results_bit_identical_across_transports(name, seconds):
    runs = {t: lockstep(short(name, seconds), t)[0] for t in ("inproc", "loopback", "udp", "tcp")}
    ref = runs["inproc"].values
    assert len(ref) == int(round(seconds / (short(name, seconds).simulation.step_ns / 1e9))) + 1
    for t, mem in runs.items():
        assert np.array_equal(mem.values, ref), t
    assert np.abs(ref).max() > 0.1  # the loop did something


def test_inproc_mavlink_equals_the_same_commands_applied_directly():
    """The MAVLink path changes nothing but float32 rounding: replaying its recorded (float32) commands
    into the plant without MAVLink gives the same trajectory, bit for bit."""
    scenario = short("two_link_mavlink", 0.3)
    mem, _ = lockstep(scenario, "inproc")
    cols = mem.columns
    tau = mem.values[1:, [cols.index("tau1"), cols.index("tau2")]]
    assert np.array_equal(tau, tau.astype(np.float32).astype(np.float64))  # commands are float32 on the wire
    from cosim.plant import Plant

    import fmus

    p = Plant(fmus.path("two_link"), name="arm")
    try:
        p.bind(["tau1", "tau2"], [c for c in cols if c not in ("tau1", "tau2")])
        p.reset(0.0, {**scenario.plants[0].start_values, "seed": 1})
        rows = [p.y.copy()]
        for k, u in enumerate(tau):
            p.u[:] = u
            p.step(k * 0.001, 0.001)
            rows.append(p.y.copy())
    finally:
        p.close()
    direct = np.array(rows)
    ours = mem.values[:, [cols.index(c) for c in cols if c not in ("tau1", "tau2")]]
    assert np.array_equal(direct, ours)


@pytest.mark.parametrize("transport", ["loopback", "udp"])
def test_lockstep_recovers_lost_frames(transport):
    clean, _ = lockstep(short("two_link_mavlink", 0.3), transport)
    faults = Faults.parse("loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01")
    faulty, out = lockstep(short("two_link_mavlink", 0.3), transport,
                           LinkOptions(faults=faults, fault_seed=5, resend_timeout=0.005))
    assert np.array_equal(clean.values, faulty.values)  # nothing skipped, nothing applied twice
    counts = out.vehicle.channel.link.counts
    assert counts["lost"] > 0 and counts["duplicated"] > 0 and counts["reordered"] > 0
    assert out.vehicle.stats.resends > 0 and out.vehicle.stats.steps == 300
    assert out.vehicle.stats.stale_commands > 0  # duplicates arrived and were ignored


def test_lockstep_with_signing_equals_unsigned():
    plain, _ = lockstep(short("default", 5.0), "udp")
    signed, out = lockstep(short("default", 5.0), "udp", LinkOptions(signing_key=bytes(range(32))))
    assert np.array_equal(plain.values, signed.values)
    assert out.stack.channel.stats.received > 0 and out.stack.channel.stats.unsigned == 0


def test_faulty_link_is_seeded():
    def pattern(seed):
        a, b = LoopbackLink.pair()
        f = FaultyLink(a, Faults(loss=0.3, dup=0.2, reorder=0.2, corrupt=0.1), seed=seed)
        for i in range(200):
            f.send(bytes([i % 256]) * 8)
        return b.recv(0.0), dict(f.counts)

    assert pattern(1) == pattern(1) and pattern(1) != pattern(2)


@pytest.mark.parametrize("spec", ["loss=0.2", "dup=0.3", "reorder=0.3", "corrupt=0.1", "delay_ms=2"])
def test_fault_matrix_each_fault_alone(spec):
    """Every fault kind on its own, both directions: lockstep still gives the fault-free result."""
    clean, _ = lockstep(short("two_link_mavlink", 0.15), "loopback")
    faulty, out = lockstep(short("two_link_mavlink", 0.15), "loopback",
                           LinkOptions(faults=Faults.parse(spec), fault_seed=11, resend_timeout=0.005))
    assert np.array_equal(clean.values, faulty.values)
    counts = {k: out.vehicle.channel.link.counts[k] + out.stack.channel.link.counts[k]
              for k in ("lost", "duplicated", "reordered", "corrupted")}
    kind = spec.split("=")[0]
    expected = {"loss": "lost", "dup": "duplicated", "reorder": "reordered", "corrupt": "corrupted"}.get(kind)
    if expected:
        assert counts[expected] > 0
    if kind == "corrupt":
        assert out.vehicle.channel.stats.bad_crc + out.stack.channel.stats.bad_crc \
            + out.vehicle.channel.stats.malformed + out.stack.channel.stats.malformed > 0


def test_realtime_failsafe_under_link_loss():
    """A real-time vehicle whose stack's link goes dead: it holds, says so, counts it, and resumes
    when the link comes back."""
    from bridge.stack.client import Stack
    from bridge.stack.spec import StackSpec

    with served(uav_scenario(), failsafe_timeout=0.25) as (vehicle, client, mem):
        port = client.port.getsockname()[1]
        client.close()
        link = FaultyLink(open_link(f"udpin://127.0.0.1:{port}"), Faults(), seed=4)
        stack = Stack(Channel(link, 255, 190), StackSpec(params={"waypoints": ((20.0, 0.0),)}), vehicle.spec, profile="uav",
                      lockstep=False)

        def run_until(cond, seconds):
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline and not cond():
                stack.poll(0.01)
            assert cond(), vehicle.stats

        run_until(lambda: stack.phase == "flying" and vehicle.stats.commands > 20, 10)
        link.faults = Faults(loss=1.0)  # the link dies
        run_until(lambda: vehicle.failsafe, 5)
        held = len(mem.times)
        run_until(lambda: len(mem.times) > held + 5, 5)
        assert np.all(mem.values[held:, mem.columns.index("v_cmd")] == 0.0)  # holding
        link.faults = Faults()  # and comes back
        run_until(lambda: not vehicle.failsafe, 5)
        link.close()
        assert vehicle.stats.failsafe_engaged == 1 and vehicle.stats.failsafe_steps > 0 and link.counts["lost"] > 0


def test_set_message_interval_changes_streams():
    """Counted on the vehicle's own clock (its messages' time_boot_ms) over 2 s of it: what the rates are,
    however busy the machine; everything after the second ACK was sent after the change (one socket, in
    order), so nothing needs to drain first."""
    with served(uav_scenario()) as (vehicle, client, _):
        assert command(client, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_GPS_RAW_INT, -1) \
            == MAV.MAV_RESULT_ACCEPTED
        assert command(client, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 500_000) \
            == MAV.MAV_RESULT_ACCEPTED
        counts = {"GPS_RAW_INT": 0, "ATTITUDE": 0, "LOCAL_POSITION_NED": 0}
        t0 = None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = client.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_type() not in counts:
                continue
            t = m.time_usec / 1e6 if m.get_type() == "GPS_RAW_INT" else m.time_boot_ms / 1e3
            t0 = t if t0 is None else t0
            if t >= t0 + 2.0:
                break
            counts[m.get_type()] += 1
        assert counts["GPS_RAW_INT"] == 0 and 3 <= counts["ATTITUDE"] <= 5, counts  # 2 Hz over 2 s
        assert counts["LOCAL_POSITION_NED"] > 4 * counts["ATTITUDE"]  # the others keep their default rate


def test_tlog_has_both_directions_and_pymavlink_reads_it(tmp_path):
    from bridge.sitl import execute

    s = short("default", 3.0)
    outcome = execute(s, tmp_path / "run")
    log = mavutil.mavlink_connection(outcome.summary["tlog"])
    kinds = {}
    while (m := log.recv_match()) is not None:
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
    assert kinds["SET_POSITION_TARGET_LOCAL_NED"] == 60  # stack -> vehicle, one per step
    assert kinds["LOCAL_POSITION_NED"] >= 61 and kinds["COMMAND_ACK"] == 2 and kinds["HEARTBEAT"] >= 3
    assert outcome.summary["mavlink"]["vehicle"]["steps"] == 60
    import subprocess
    import sys

    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "COMMAND_ACK",
                           outcome.summary["tlog"]], capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0 and dump.stdout.count("COMMAND_ACK {command : ") == 2  # pymavlink's own tool


def test_stack_flies_an_ardupilot_flavoured_vehicle_in_lockstep():
    s = short("default", 40.0)
    s = s.with_section("vehicle", replace(s.section("vehicle"), flavour="ardupilot"))
    mem, out = lockstep(s, "udp")
    cols = mem.columns
    px, py = mem.values[:, cols.index("px")], mem.values[:, cols.index("py")]
    assert px.max() > 5.5 and py.max() > 5.5 and math.hypot(px[-1], py[-1]) < 0.6
    assert out.vehicle.mode == "offboard" and out.vehicle.z == pytest.approx(-2.0)  # GUIDED, at altitude


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_stack_in_real_time_as_against_a_real_autopilot(flavour):
    """The stack's real-time path (prestream for PX4, latest-value telemetry, no lockstep stamps)."""
    from bridge.stack.client import Stack
    from bridge.stack.spec import StackSpec

    with served(uav_scenario(), flavour=flavour, speed=4.0) as (vehicle, client, mem):  # real time, 4x: the
        port = client.port.getsockname()[1]                                              # stack on its clock
        client.close()
        stack = Stack(Channel(open_link(f"udpin://127.0.0.1:{port}"), 255, 190),
                      StackSpec(params={"waypoints": ((3.0, 0.0),)}, prestream=0.3), vehicle.spec, profile="uav", lockstep=False)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not stack.controller.finished:
            stack.poll(0.01)
        stack.channel.close()
        assert stack.controller.finished and stack.phase == "flying" and vehicle.armed
        x = mem.values[-1, mem.columns.index("px")]
        assert x > 2.5


def test_command_int_and_land():
    with served(uav_scenario()) as (vehicle, client, _):
        def command_int(cmd, *params):
            p = list(params) + [0.0] * (7 - len(params))
            client.mav.command_int_send(1, 1, MAV.MAV_FRAME_GLOBAL, cmd, 0, 0, p[0], p[1], p[2], p[3], 0, 0, p[6])
            return recv(client, "COMMAND_ACK", 5, lambda m: m.command == cmd).result

        assert command_int(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
        assert command_int(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == MAV.MAV_RESULT_ACCEPTED
        recv(client, "EXTENDED_SYS_STATE", 10, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_IN_AIR)
        assert command_int(MAV.MAV_CMD_NAV_LAND) == MAV.MAV_RESULT_ACCEPTED
        recv(client, "HEARTBEAT", 10, lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)  # landed: disarmed
        assert recv(client, "LOCAL_POSITION_NED").z == 0.0 and not vehicle.armed


def test_generic_mapping_variants_give_the_same_run():
    """NAMED_VALUE_FLOAT + SET_ACTUATOR_CONTROL_TARGET carry the same float32 values as
    DEBUG_FLOAT_ARRAY + HIL_ACTUATOR_CONTROLS: the same lockstep run, bit for bit."""
    base = short("two_link_mavlink", 0.2)
    alt = base.with_section("vehicle", replace(base.section("vehicle"), telemetry_message="named_value_float",
                                        command_message="set_actuator_control_target"))
    a, _ = lockstep(base, "inproc")
    b, out = lockstep(alt, "udp")
    assert np.array_equal(a.values, b.values) and out.vehicle.stats.steps == 200


def test_lockstep_commands_with_wrong_stamps_are_an_error_not_a_hang():
    from base.errors import FmulinkError

    s = short("two_link_mavlink", 5.0).with_simulation(transport="direct")
    with pytest.raises(FmulinkError, match=r"no command answers step 0 \(expected stamp 0, the stack sends 7\)"):
        with served(s, realtime=False, peer_timeout=0.4, resend_timeout=0.05) as (vehicle, client, _):
            deadline = time.monotonic() + 2.0  # the vehicle gives up after peer_timeout = 0.4 s
            while time.monotonic() < deadline:
                m = client.recv_match(type="DEBUG_FLOAT_ARRAY", blocking=True, timeout=0.1)
                if m is not None:  # answer, but with a stamp that answers no step
                    client.mav.hil_actuator_controls_send(m.time_usec + 7, [0.0] * 16, 129, 1)
            assert vehicle.stats.steps == 0 and vehicle.stats.stale_commands > 0


def test_stack_estimator_and_controller_over_mavlink_equal_the_in_process_loop():
    """Experiment B over MAVLink (two_link_robot: the stack's EKF on the received angles, FL + SMC +
    fuzzy on its estimate) flies the arm as the in-process loop of `reproduce robot` does: the only
    difference is the float32 telemetry."""
    from experiments import robot as eb

    mem, _ = lockstep(sc.load("two_link_robot"), "inproc")
    r = mem.result()
    t, q = r["time"], np.stack([r["q1"], r["q2"]], axis=-1)
    _, q_direct, _, _, _ = eb.closed_loop("fl_smc_fuzzy", eb.scenario_for(1))
    assert np.abs(q - q_direct).max() < 1e-5  # radians, over 4000 steps
    err = np.degrees(q[t > 2.0] - np.array(eb.TARGET))
    assert np.sqrt(np.mean(err ** 2)) < 0.2  # holds 70/90 deg under the model error and the disturbance


@pytest.mark.parametrize("stack, estimator, needle", [
    ('controller = "fl_smc"', "", "runs on a filter's estimate"),
    ('controller = "fl"', 'filter = "ekf"\nq = [1e-8, 1e-4, 1e-8]\nr = [1e-5, 1e-5]', "needs 4 entries in q"),
    ('controller = "pd"', 'filter = "ekf"\nmodel = "arm"\nq = [1.0]\nr = [1.0]', "estimator.model"),
])
def test_stack_estimator_configuration_errors(tmp_path, cli, stack, estimator, needle):
    from tests.conftest import assert_one_line_error

    text = sc.builtin_path("two_link_robot").read_text()
    text = text.replace('controller = "fl_smc_fuzzy"', stack)
    head, _, _ = text.partition("\n[estimator]\n")
    text = head + ("[estimator]\n" + estimator + "\n" if estimator else "")
    (tmp_path / "s.toml").write_text(text)
    assert_one_line_error(cli("run", str(tmp_path / "s.toml"), "--stop-time", "0.01"), needle)


def test_uav_guidance_over_mavlink_flies_as_the_in_process_loop():
    """A2 over MAVLink (uav_guidance: the stack's CKF on LOCAL_POSITION_NED / ATTITUDE, air-velocity
    guidance sent as body-frame speed and yaw rate) against the in-process loop of `reproduce uav`:
    the same flight within a millimetre (float32 telemetry, the few frames of arming)."""
    from experiments import uav as eu

    mem, _ = lockstep(short("uav_guidance", 60.0), "inproc")
    r = mem.result()
    direct = eu.run("indoor1", series=True)
    _, xr, yr, px, py, _, _ = direct["_series"]
    n = len(r["px"])
    assert np.hypot(r["px"] - px[:n], r["py"] - py[:n]).max() < 1e-3
    assert np.hypot(r["px"] - xr[:n], r["py"] - yr[:n]).mean() < 0.05
    assert np.all(r["v_cmd"] <= 1.5 + 1e-6) and np.all(np.abs(r["wz_cmd"]) <= 0.5 + 1e-6)


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.partition("\n[estimator]\n")[0] + "\n", "runs on a filter's estimate"),
    (lambda t: t.replace('controller = "guidance"', 'controller = "waypoints"'), "serves controller = \"guidance\""),
    (lambda t: t.replace('map = "indoor1"', 'map = "outdoor9"'), "no map 'outdoor9'"),
    (lambda t: t.replace('model = "uav_wind"', 'model = "two_link"'), "needs 4 entries in q"),
])
def test_uav_guidance_configuration_errors(tmp_path, cli, edit, needle):
    from tests.conftest import assert_one_line_error

    (tmp_path / "s.toml").write_text(edit(sc.builtin_path("uav_guidance").read_text()))
    assert_one_line_error(cli("run", str(tmp_path / "s.toml"), "--stop-time", "0.5"), needle)


def test_predictive_controller_in_the_stack_flies_as_the_in_process_loop():
    """`controller = "predictive"` (stochastic_predictive: the stack's adaptive CKF hands its Gaussian
    to paper A's predictive controller) over MAVLink against the same filter and controller stepping
    the FMU in process, given what the wire gives the stack: y and the command r rounded to float32
    (DEBUG_FLOAT_ARRAY, SET_ACTUATOR_CONTROL_TARGET), the filter predicting with the unrounded plan.
    The MAVLink path adds nothing else, so the two runs are the same bit for bit, on any CPU: both
    sides run in this process on the same kernels (a closed loop of SLSQP plans amplifies any other
    difference, such as the float32 rounding itself, into another plan within a few hundred steps).
    Both hold x near 4 through the disturbance burst with the output inside its chance-constrained band."""
    from controllers.predictive import PredictiveController
    from cosim.run import driven_session
    from estimators.registry import make_filter

    s = short("stochastic_predictive", 400.0)
    mem, out = lockstep(s, "inproc")
    r = mem.result()
    # one plan per frame: 400 steps, and the frame after the last (answered, not applied)
    assert isinstance(out.stack.controller, PredictiveController) and out.stack.controller.calls == 401

    est = s.section("estimator")
    f, entry = make_filter(est.filter, est.model, est.q, est.r, 1.0)
    mpc = PredictiveController(f, horizon=5, u_min=[-2.0], u_max=[6.0], y_min=[0.2], y_max=[1.8], p=0.05,
                               iterations=1, u_nominal=[2.0], inputs=entry.model_input)
    wire = lambda v: np.asarray(v, dtype=np.float32).astype(float)  # noqa: E731  a float32 field and back
    x_direct, u_direct = [], []
    with driven_session(s, ["r"]) as (session, plant, _):
        iy = plant.outputs.index("y")
        g, _ = f.update(entry.prior(None), wire(plant.y[iy:iy + 1]))
        while not session.done:
            t = session.t_ns / 1e9
            u = mpc(t, g, [4.0])
            plant.u[:] = wire(u)
            u_direct.append(plant.u[0])
            session.step()
            g, _ = f.update(f.predict(g, entry.model_input(u, t, 0), 1.0), wire(plant.y[iy:iy + 1]))
            x_direct.append(plant.y[plant.outputs.index("x")])
    x = r["x"][1:]
    assert np.array_equal(x, np.array(x_direct))
    assert np.array_equal(r["r"][1:], np.array(u_direct))  # the commands applied, step by step
    assert np.sqrt(np.mean((x[50:] - 4.0) ** 2)) < 0.6  # held at 4, the burst (300-350 s) included
    assert np.mean((r["y"][1:] < 0.2) | (r["y"][1:] > 1.8)) <= 0.05


def test_stack_flies_the_ardupilot_sequence_through_the_firmware_behaviours(tmp_path):
    """ardupilot_square against fmulink's vehicle with ArduCopter's behaviours on (arming refused for
    the first 5 s, a takeoff that an early setpoint would cancel): the stack retries arming until
    accepted, waits for the altitude, flies the square, lands and sees the disarm."""
    from bridge.sitl import execute

    outcome = execute(sc.load("ardupilot_square"), tmp_path / "run")
    assert outcome.summary["status"] == "ok"
    log = mavutil.mavlink_connection(outcome.summary["tlog"])
    acks = []
    while (m := log.recv_match(type=["COMMAND_ACK", "STATUSTEXT"])) is not None:
        acks.append((m.command, m.result) if m.get_type() == "COMMAND_ACK" else m.text)
    arms = [a for a in acks if isinstance(a, tuple) and a[0] == 400]
    assert arms[0] == (400, MAV.MAV_RESULT_FAILED) and arms[-1] == (400, 0) and len(arms) >= 3
    assert "Arm: System not initialised" in acks and (22, 0) in acks and (21, 0) in acks  # takeoff, land
    r = read_csv_run(tmp_path / "run")
    for cx, cy in ((10, 0), (10, 10), (0, 10)):
        assert np.min(np.hypot(r["px"] - cx, r["py"] - cy)) < 0.5  # every corner reached


def read_csv_run(folder):
    from fmpy.util import read_csv

    return read_csv(folder / "results.csv")


def test_an_early_setpoint_cancels_the_takeoff_and_the_stack_sees_the_disarm(tmp_path):
    """What the shipped stack did against real ArduCopter: a setpoint right after the NAV_TAKEOFF ACK.
    fmulink's vehicle (takeoff_cancel) stays on the ground and disarms disarm_delay later; a stack
    watching the vehicle ends with an error, never ok."""
    from bridge.stack.client import Stack
    from bridge.stack.spec import StackSpec

    s = short("ardupilot_square", 30.0)
    s = s.with_section("vehicle", replace(s.section("vehicle"), ready_after=0.0, disarm_delay=2.0))
    stack = {}

    class Hasty(Stack):  # the old sequence: fly as soon as the takeoff is acknowledged
        def _answer(self, stamp, measured):
            if self.phase == "climbing":
                self.phase = "flying"
            super()._answer(stamp, measured)

    with checked_plants(s) as plants:
        name, spec, inputs = plan(plants, s)
        master = build_master(s, plants, {name: inputs})
        vlink, slink = LoopbackLink.pair("hasty")
        vehicle = Vehicle(master, name, Channel(vlink, 1, 1), spec, lockstep=True)
        stack["s"] = Hasty(Channel(slink, 255, 190), s.section("stack"), spec, profile="uav", lockstep=True)
        vehicle.start()
        with pytest.raises(Exception, match="the vehicle disarmed while flying"):
            for _ in range(200_000):
                if not (vehicle.poll(0.0) and stack["s"].poll(0.0)):
                    break
        vehicle.close(False)
    assert vehicle.z == 0.0 and not vehicle.armed  # it never left the ground
    assert isinstance(stack["s"].spec, StackSpec)


def test_stack_waits_in_real_time_for_the_vehicle_to_report_itself_ready():
    """Real time, ArduPilot flavour: the stack sends no arm request before the vehicle reports a GPS
    fix and an EKF position (EKF_STATUS_REPORT), which fmulink's vehicle does after ready_after."""
    s = short("ardupilot_square", 300.0)
    s = s.with_section("vehicle", replace(s.section("vehicle"), ready_after=1.5))
    from bridge.stack.client import Stack

    with checked_plants(s) as plants:
        name, spec, inputs = plan(plants, s)
        master = build_master(s, plants, {name: inputs})
        vlink, slink = LoopbackLink.pair("ready")
        vehicle = Vehicle(master, name, Channel(vlink, 1, 1), spec, lockstep=False)
        stack = Stack(Channel(slink, 255, 190), s.section("stack"), spec, profile="uav", lockstep=False)
        vehicle.start()
        t0 = time.monotonic()
        arm_requested_at = None
        while time.monotonic() - t0 < 20.0 and stack.phase not in ("climbing", "flying"):
            vehicle.poll(0.005)
            stack.poll(0.0)
            if stack.phase in ("mode", "mode_confirm", "arming") and arm_requested_at is None:
                arm_requested_at = vehicle.boot_ms() / 1000  # on the vehicle's clock, however late it started
        vehicle.close(False)
    assert arm_requested_at is not None and arm_requested_at >= 1.5  # not before the vehicle was ready
    assert stack.phase in ("climbing", "flying") and vehicle.armed


def test_a_stack_that_hears_only_another_systems_autopilot_says_so(monkeypatch):
    """A stack flying system 1 on a link whose autopilot is system 2 (PX4 SITL -i 1, a stack started by hand):
    one error naming both systems and how to choose, not a wait without end."""
    from bridge.stack import client as stack_client
    from bridge.stack.client import Stack

    monkeypatch.setattr(stack_client, "WRONG_SYSTEM_S", 0.3)
    s = short("px4_square", 300.0)
    with checked_plants(s) as plants:
        name, spec, inputs = plan(plants, s)
        master = build_master(s, plants, {name: inputs})
        vlink, slink = LoopbackLink.pair("other-system")
        vehicle = Vehicle(master, name, Channel(vlink, 2, 1), replace(spec, system=2), lockstep=False)
        stack = Stack(Channel(slink, 255, 190), s.section("stack"), replace(spec, system=1), profile="uav",
                      lockstep=False)
        vehicle.start()
        deadline = time.monotonic() + 20
        with pytest.raises(FmulinkError, match=r"autopilot heard here is system 2, not the stack's vehicle "
                                               r"\(system 1: set \[vehicle\] system, or fmulink stack --system N\)"):
            while time.monotonic() < deadline:
                vehicle.poll(0.005)
                stack.poll(0.0)
        vehicle.close(False)
    assert stack.phase == "discover"


def test_a_uav_vehicles_altitude_is_recorded_as_its_frames_report_it(tmp_path):
    """The uav plant moves in the plane; the vehicle keeps its altitude itself (takeoff, climb, land). It is
    recorded beside the plant's columns as ``pz`` (NED down), each sample what that step's LOCAL_POSITION_NED
    said; a record list may name it over MAVLink, and a direct run (no vehicle) refuses it by its key."""
    from bridge.sitl import execute

    base = sc.builtin_path("default").read_text().replace("stop_time = 60.0", "stop_time = 4.0")
    (tmp_path / "a.toml").write_text(base)
    assert execute(sc.load(tmp_path / "a.toml"), tmp_path / "a").summary["status"] == "ok"
    r = read_csv_run(tmp_path / "a")
    reported = {}
    log = mavutil.mavlink_connection(str(tmp_path / "a" / "mavlink.tlog"))
    while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        reported[m.time_boot_ms] = m.z
    assert r["pz"][0] == 0.0 and r["pz"].min() == pytest.approx(-2.0)
    assert [float(np.float32(z)) for z in r["pz"][1:]] == [reported[t] for t in np.rint(r["time"][1:] * 1000).astype(int)]
    (tmp_path / "b.toml").write_text(base.split("[output]")[0] + '[output]\nrecord = ["uav.px", "uav.py", "uav.pz"]\n'
                                     'plot = ["pz"]\ntrack = ["px", "py", "pz"]\n')
    assert execute(sc.load(tmp_path / "b.toml"), tmp_path / "b").summary["status"] == "ok"
    assert read_csv_run(tmp_path / "b").dtype.names == ("time", "px", "py", "pz")
    with pytest.raises(ScenarioError, match=r"pz.*output\.record\[2\]"):
        execute(sc.load(tmp_path / "b.toml").with_simulation(transport="direct"), tmp_path / "c")
