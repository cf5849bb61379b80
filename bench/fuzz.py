"""fuzz: hostile MAVLink at a running vehicle endpoint, then at a running stack; nothing may crash or move.

Frames (seeded, ``--frames N`` in all, half per phase): random bytes; valid frames with 1-4 bytes
mutated and the CRC fixed up so they parse; truncated and oversize frames; MAVLink 1 frames; and
semantically bad valid frames (NaN and infinite setpoints and parameters, out-of-range enums and type
masks, unknown coordinate frames, another target system or component, commands in the wrong mode).

Phase 1, the vehicle: ``fmulink vehicle --plant uav`` in real time on UDP (its own process), fuzzed
from one socket that also hears it. A mutated frame that decodes to a valid message able to change the
vehicle (an accepted command, a parameter, a setpoint for it) is not sent (``skipped_valid``): every
frame sent must then leave the vehicle as it was. ``bad_state_changes`` counts what moved anyway:
recorded rows with a non-zero plant input, heartbeats showing it armed or in another mode, parameters
whose value changed (all read before and after). Also: the heartbeat count in each 2 s window (the vehicle beats at 1 Hz), the
vehicle's RSS before and after, its own counters of what it parsed and rejected, by reason.

Phase 2, the stack: the arm (two_link_mavlink, generic profile, 1 kHz lockstep) over UDP on
127.0.0.1, the stack's incoming datagrams salted with the fuzz frames (those from the vehicle's system that
would decode as valid telemetry with finite values, or as its heartbeat, acknowledgements or texts,
are not sent). ``bad_state_changes`` counts recorded rows that differ from the same run without fuzz.

``crashes``: the vehicle process dying or any exception escaping either side (must be 0).
"""

from __future__ import annotations

import json
import math
import random
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav2
from pymavlink.generator.mavcrc import x25crc

from bench._proc import free_port, rss_kb, served_vehicle, stop
CHANGERS = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED",
            "SET_POSITION_TARGET_GLOBAL_INT", "HIL_ACTUATOR_CONTROLS", "SET_ACTUATOR_CONTROL_TARGET"}
STACK_SENSITIVE = {"HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "LOCAL_POSITION_NED", "ATTITUDE", "DEBUG_FLOAT_ARRAY",
                   "NAMED_VALUE_FLOAT", "GPS_RAW_INT", "EKF_STATUS_REPORT"}
NAN, INF = float("nan"), float("inf")
MIN_S = 6.0  # the vehicle phase lasts at least this long, so the heartbeat is measured over 2 s windows
WINDOW_S = 2.0


class Frames:
    """A seeded generator of hostile frames, each tagged with its category."""

    def __init__(self, seed: int, src: int, comp: int, target: int, stack: bool = False):
        self.rng = random.Random(seed)
        self.stack = stack  # the semantic frames a stack must refuse, rather than a vehicle
        self.current_stamp: int | None = None  # the stamp of the frame the stack is about to answer
        self.enc2 = mav2.MAVLink(None, src, comp)
        self.enc1 = mav1.MAVLink(None, src, comp)
        self.enc_other = mav2.MAVLink(None, src, 50)  # the same system, another component
        self.ref = mav2.MAVLink(None, 250, 250)  # the oracle's own parser
        self.ref.robust_parsing = True
        self.target = target
        self.skipped_valid = 0

    def valid(self, enc, mod):
        r, t = self.rng, self.target
        kinds = [
            lambda: mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
            lambda: mod.MAVLink_ping_message(r.getrandbits(32), r.getrandbits(16), 0, 0),
            lambda: mod.MAVLink_param_request_read_message(t, 1, b"v_max", -1),
            lambda: mod.MAVLink_param_request_list_message(t, 1),
            lambda: mod.MAVLink_command_long_message(t, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0),
            lambda: mod.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            lambda: mod.MAVLink_set_position_target_local_ned_message(0, 2, 1, 1, 0x0DF8, 1, 2, -3, 0, 0, 0, 0, 0, 0,
                                                                      0, 0),
            lambda: mod.MAVLink_statustext_message(6, b"fuzz"),
            lambda: mod.MAVLink_timesync_message(0, r.getrandbits(40)),
            lambda: mod.MAVLink_system_time_message(r.getrandbits(50), r.getrandbits(31)),
        ]
        return r.choice(kinds)().pack(enc)

    def semantic_telemetry(self):
        """Telemetry a stack must refuse: not finite, or from another component of the vehicle's system
        (most with the stamp of the real frame that follows them, the step the stack is about to answer)."""
        r, m = self.rng, mav2
        bad = r.choice([NAN, INF, -INF])
        stamp = self.current_stamp if self.current_stamp is not None and r.random() < 0.8 else r.randrange(0, 2001) * 1000
        enc = self.enc2 if r.random() < 0.6 else self.enc_other
        finite = enc is self.enc_other
        data = [r.uniform(-3, 3) if finite else bad for _ in range(4)] + [NAN] * 54
        kinds = [
            lambda: m.MAVLink_debug_float_array_message(stamp, b"fmulink", 0, data),
            lambda: m.MAVLink_named_value_float_message(stamp // 1000, b"q1_meas", data[0]),
            lambda: m.MAVLink_local_position_ned_message(stamp // 1000, data[0], data[1], data[2], 0, 0, 0),
            lambda: m.MAVLink_attitude_message(stamp // 1000, 0, 0, data[0], 0, 0, 0),
        ]
        return r.choice(kinds)().pack(enc)

    def semantic(self):
        """Valid frames that must change nothing: unusable numbers, other targets, wrong modes."""
        if self.stack and self.rng.random() < 0.6:
            return self.semantic_telemetry()
        r, t, m = self.rng, self.target, mav2
        bad = r.choice([NAN, INF, -INF])
        kinds = [
            lambda: m.MAVLink_set_position_target_local_ned_message(0, t, 1, 1, 0x0DF8, bad, 0, -2, 0, 0, 0, 0, 0, 0, 0,
                                                                    0),
            lambda: m.MAVLink_set_position_target_local_ned_message(0, t, 1, r.choice([0, 2, 5, 99, 255]), 0x0DF8, 1,
                                                                    1, -2, 0, 0, 0, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_set_position_target_local_ned_message(0, t, 1, 1, r.getrandbits(16), 1, 1, -2, 1, 1, 0,
                                                                    0, 0, 0, 0, 0),  # wrong mode: disarmed
            lambda: m.MAVLink_command_long_message(t, 1, 400, 0, bad, 0, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_command_long_message(t, 1, 176, 0, 1, r.choice([bad, 99.0, -7.0]), 0, 0, 0, 0, 0),
            lambda: m.MAVLink_command_long_message(t, 1, 511, 0, bad, bad, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_command_long_message(t, 1, 22, 0, 0, 0, 0, 0, 0, 0, 5),  # takeoff while disarmed
            lambda: m.MAVLink_command_long_message(t, 1, r.randrange(1, 65535), 0, *(r.random() for _ in range(7))),
            lambda: m.MAVLink_command_long_message(r.choice([2, 3, 77]), 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_command_long_message(t, r.choice([2, 50, 190]), 400, 0, 1, 0, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_param_set_message(t, 1, b"v_max", bad, 9),
            lambda: m.MAVLink_param_set_message(t, 1, b"no_such_param", 1.0, 9),
            lambda: m.MAVLink_param_set_message(2, 1, b"v_max", 9.0, 9),
            lambda: m.MAVLink_set_mode_message(2, 1, 6 << 16),
            lambda: m.MAVLink_command_int_message(t, 1, r.choice([0, 99]), 400, 0, 0, bad, 0, 0, 0, 0, 0, 0),
            lambda: m.MAVLink_hil_actuator_controls_message(0, [bad] * 16, 0, 0),
            lambda: m.MAVLink_file_transfer_protocol_message(0, t, 1, [r.randrange(256) for _ in range(251)]),
        ]
        return r.choice(kinds)().pack(self.enc2)

    def mutated(self):
        r = self.rng
        frame = bytearray(self.valid(self.enc2, mav2))
        for _ in range(r.randint(1, 4)):
            frame[r.randrange(1, len(frame))] = r.randrange(256)
        _fix_crc(frame)
        return bytes(frame)

    def decodes_to(self, frame: bytes):
        """What the oracle's own parser makes of a frame: the messages, or [] for garbage."""
        try:
            out = []
            m = self.ref.parse_char(frame)
            while m is not None:
                if not isinstance(m, (mav2.MAVLink_bad_data, mav2.MAVLink_unknown)):
                    out.append(m)
                m = self.ref.parse_char(b"")
            return out
        except Exception:  # noqa: BLE001 (garbage, as far as the oracle can tell)
            return []
        finally:
            self.ref.buf = bytearray()
            self.ref.buf_index = 0
            self.ref.expected_length = mav2.HEADER_LEN_V1 + 2

    def next(self, harmful) -> tuple[str, bytes] | None:
        """(category, frame), or None when the frame drawn would legitimately change the target."""
        r = self.rng
        kind = r.choice(["random", "mutated", "mutated", "truncated", "oversize", "mavlink1", "semantic", "semantic"])
        if kind == "random":
            n = r.randint(1, 300)
            head = bytes([r.choice([0xFD, 0xFE, r.randrange(256)])]) if r.random() < 0.7 else b""
            frame = head + bytes(r.getrandbits(8) for _ in range(n))
        elif kind == "mutated":
            frame = self.mutated()
        elif kind == "truncated":
            f = self.valid(self.enc2, mav2)
            frame = f[: r.randrange(1, len(f))]
        elif kind == "oversize":
            f = bytearray(self.valid(self.enc2, mav2))
            if r.random() < 0.5:
                f[1] = min(255, f[1] + r.randint(1, 200))  # claims more payload than it has
                frame = bytes(f)
            else:
                frame = bytes(f) + bytes(r.getrandbits(8) for _ in range(r.randint(1, 300)))
        elif kind == "mavlink1":
            frame = self.valid(self.enc1, mav1)
            if r.random() < 0.5:
                frame = bytearray(frame)
                frame[r.randrange(1, len(frame))] ^= 1 << r.randrange(8)
                frame = bytes(frame)
        else:
            frame = self.semantic()
        if kind != "semantic" and any(harmful(m) for m in self.decodes_to(frame)):
            self.skipped_valid += 1
            return None
        return kind, frame


def _fix_crc(frame: bytearray) -> None:
    """Recompute a MAVLink 2 frame's CRC for its (possibly mutated) message id, so it parses."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return
    n = frame[1]
    end = 10 + n
    if len(frame) < end + 2:
        return
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    extra = mav2.mavlink_map.get(msgid)
    if extra is None:
        return
    crc = x25crc(bytes(frame[1:end]))
    crc.accumulate_str(bytes([extra.crc_extra]))
    frame[end], frame[end + 1] = crc.crc & 0xFF, crc.crc >> 8


# ---- phase 1: the vehicle ------------------------------------------------------------------------


class _Listener:
    """The fuzzer's socket's inbound side: heartbeats (armed, mode) and parameter values."""

    def __init__(self, sock):
        self.sock = sock
        self.mav = mav2.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.heartbeats: list[tuple[float, int, int]] = []  # (wall, base_mode, custom_mode)
        self.params: dict[str, float] = {}

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for m in self.mav.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "HEARTBEAT" and m.get_srcSystem() == 1:
                    self.heartbeats.append((time.monotonic(), m.base_mode, m.custom_mode))
                elif kind == "PARAM_VALUE":
                    self.params[m.param_id] = m.param_value


def _read_params(sock, listener, enc) -> dict[str, float]:
    listener.params = {}
    sock.send(enc.param_request_list_encode(1, 1).pack(enc))
    deadline = time.monotonic() + 5
    count = None
    while time.monotonic() < deadline:
        listener.drain()
        if listener.params and count == len(listener.params):
            break
        count = len(listener.params)
        time.sleep(0.2)
    return dict(listener.params)


def vehicle_phase(frames: int, seed: int, folder: Path | None = None) -> dict:
    out = Path(tempfile.mkdtemp(prefix="fmulink-fuzz-", dir=folder))
    proc, sock = served_vehicle(["--plant", "uav", "--realtime", "--stop-time", "1000000", "--out", str(out)],
                                free_port())
    listener = _Listener(sock)
    enc = mav2.MAVLink(None, 255, 190)
    gen = Frames(seed, 255, 190, 1)

    def harmful(m) -> bool:  # would legitimately change the vehicle: a changer addressed to it
        return m.get_type() in CHANGERS and getattr(m, "target_system", 1) in (0, 1) and \
            getattr(m, "target_component", 1) in (0, 1)

    crashes, categories = [], {}
    try:
        deadline = time.monotonic() + 60
        while not listener.heartbeats:  # the vehicle is up and knows our address
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the vehicle did not start: {proc.stderr.read().decode()[-500:]}")
            sock.send(enc.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(enc))
            time.sleep(0.1)
            listener.drain()
        params_before = _read_params(sock, listener, enc)
        rss_before = rss_kb(proc.pid)
        hb_from = len(listener.heartbeats)
        t0 = time.monotonic()
        sent = 0
        pause = max(0.0005, MIN_S / max(frames, 1) * 64)  # at most ~50k frames/s, and at least MIN_S s
        while sent < frames:
            item = gen.next(harmful)
            if item is None:
                continue
            kind, frame = item
            try:
                sock.send(frame)
            except (BlockingIOError, ConnectionRefusedError):
                time.sleep(0.001)
                continue
            sent += 1
            categories[kind] = categories.get(kind, 0) + 1
            if sent % 64 == 0:
                listener.drain()
                time.sleep(pause)  # fuzzing, not flooding (that is `bench flood`'s job)
            if proc.poll() is not None:
                crashes.append(f"the vehicle exited with {proc.returncode}")
                break
        fuzz_s = time.monotonic() - t0
        time.sleep(1.5)
        listener.drain()
        rss_after = rss_kb(proc.pid)
        params_after = _read_params(sock, listener, enc) if proc.poll() is None else {}
    finally:
        stop(proc)
        sock.close()
    stderr = proc.stderr.read().decode(errors="replace")
    if "Traceback" in stderr:
        crashes.append(stderr.strip().splitlines()[-1])
    summary = json.loads((out / "summary.json").read_text())
    from fmpy.util import read_csv

    rows = read_csv(str(out / "results.csv"))
    moved_rows = int(np.count_nonzero((rows["v_cmd"] != 0) | (rows["wz_cmd"] != 0)))
    beats = listener.heartbeats[hb_from:]
    base0 = listener.heartbeats[0][1:] if listener.heartbeats else (0, 0)
    moved_beats = sum(1 for _, base, custom in beats if base & 0x80 or (base, custom) != base0)
    changed_params = sorted(k for k in params_before if params_after.get(k) != params_before[k]
                            and not (math.isnan(params_before[k]) and math.isnan(params_after.get(k, 0.0))))
    windows = [sum(1 for t, *_ in beats if t0 + i * WINDOW_S <= t < t0 + (i + 1) * WINDOW_S)
               for i in range(int(fuzz_s // WINDOW_S))]
    mav = summary.get("mavlink", {})
    return {
        "frames": sent, "categories": categories, "skipped_valid": gen.skipped_valid, "fuzz_s": round(fuzz_s, 3),
        "frames_per_s": round(sent / fuzz_s) if fuzz_s else None,
        "crashes": len(crashes), "crash_messages": crashes,
        "bad_state_changes": moved_rows + moved_beats + len(changed_params),
        "bad_state_detail": {"rows_with_inputs": moved_rows, "heartbeats_armed_or_moded": moved_beats,
                             "params_changed": changed_params},
        "heartbeats_per_2s": {"min": min(windows) if windows else None, "max": max(windows) if windows else None,
                              "windows": len(windows), "rate_hz": round(len(beats) / fuzz_s, 3) if fuzz_s else None},
        "rss_kb": {"before": rss_before, "after": rss_after}, "params_read": len(params_before),
        "vehicle_link": mav.get("vehicle_link"), "vehicle": mav.get("vehicle"),
        "exit_status": summary.get("status"), "folder": str(out),
    }


# ---- phase 2: the stack ----------------------------------------------------------------------------


class _Salted:
    """A link whose receive side also delivers fuzz frames, ``per_recv`` at a time, before the real data."""

    def __init__(self, link, gen: Frames, harmful, budget: int, per_recv: int):
        self.link, self.gen, self.harmful, self.budget, self.per_recv = link, gen, harmful, budget, per_recv
        self.framed = getattr(link, "framed", False)
        self.sent, self.categories = 0, {}
        self._queue: list[bytes] = []

    def __getattr__(self, name):
        return getattr(self.link, name)

    def send(self, data: bytes) -> None:
        self.link.send(data)

    def recv(self, timeout=0.0) -> bytes:
        if self._queue:  # a datagram link: one fuzz datagram per receive, the real one last
            return self._queue.pop(0)
        data = self.link.recv(timeout)
        if not data or self.sent >= self.budget:
            return data
        for m in self.gen.decodes_to(data):  # salt this step: hostile telemetry with the real frame's stamp
            if m.get_type() == "DEBUG_FLOAT_ARRAY":
                self.gen.current_stamp = m.time_usec
        salt = []
        while len(salt) < self.per_recv and self.sent < self.budget:
            item = self.gen.next(self.harmful)
            if item is None:
                continue
            kind, frame = item
            salt.append(frame)
            self.sent += 1
            self.categories[kind] = self.categories.get(kind, 0) + 1
        if self.framed:
            self._queue = salt[1:] + [data]
            return salt[0] if salt else data
        return b"".join(salt) + data  # a stream: the junk before the real bytes

    def close(self):
        self.link.close()


def stack_phase(frames: int, seed: int) -> dict:
    from bridge import scenario as sc
    from bridge.link.channel import Channel
    from bridge.sitl import link_pair, plan
    from bridge.stack.client import Stack
    from bridge.vehicle.mapping import vehicle_inputs, vehicle_telemetry
    from bridge.vehicle.endpoint import Vehicle
    from cosim.observers import MemoryRecorder
    from cosim.run import build_master, checked_plants

    steps = 2000
    scenario = sc.load("two_link_mavlink").with_simulation(stop_ns=steps * 1_000_000, transport="direct")
    vspec, sspec = scenario.section("vehicle"), scenario.section("stack")

    def one(salted: bool):
        with checked_plants(scenario) as plants:
            name, _, inputs = plan(plants, scenario)
            master = build_master(scenario, plants, {name: inputs})
            vlink, slink = link_pair("udp")
            gen = Frames(seed + 1, 1, 1, 255, stack=True)

            def harmful(m):  # anything from the vehicle's system that the stack acts on
                return m.get_srcSystem() == vspec.system and m.get_type() in STACK_SENSITIVE

            link = _Salted(slink, gen, harmful, frames, max(1, frames // steps + 1)) if salted else slink
            rec = MemoryRecorder()
            vehicle = Vehicle(master, name, Channel(vlink, vspec.system, vspec.component), vspec, lockstep=True,
                              observers=[rec])
            stack = Stack(Channel(link, 255, 190), sspec, vspec, profile="generic",
                          telemetry=list(vehicle_telemetry(vspec, plants[name])),
                          n_inputs=len(vehicle_inputs(vspec, plants[name])), lockstep=True)
            vehicle.start()
            while vehicle.poll(0.0) and stack.poll(0.0):
                pass
            vehicle.close(vehicle.done)
            extra = {"sent": link.sent, "categories": link.categories, "skipped_valid": gen.skipped_valid,
                     "stack_link": stack.channel.stats.as_dict(), "stack_rejected_telemetry": stack.rejected,
                     "vehicle_resends": vehicle.stats.resends} if salted else {}
            vlink.close(), slink.close()
            return rec.values, vehicle.done, extra

    crashes = []
    clean, _, _ = one(False)
    t0 = time.monotonic()
    try:
        fuzzed, done, extra = one(True)
    except Exception as e:  # noqa: BLE001 (a crash is the measured outcome here)
        crashes.append(f"{type(e).__name__}: {e}")
        fuzzed, done, extra = np.zeros((0, clean.shape[1])), False, {}
    fuzz_s = time.monotonic() - t0
    n = min(len(clean), len(fuzzed))
    differing = int(np.count_nonzero(np.any(clean[:n] != fuzzed[:n], axis=1))) + abs(len(clean) - len(fuzzed))
    return {"frames": extra.get("sent", 0), "steps": steps, "completed": bool(done), "fuzz_s": round(fuzz_s, 3),
            "crashes": len(crashes), "crash_messages": crashes, "bad_state_changes": differing, **extra}


def run(frames: int = 10**6, seed: int = 1, folder: Path | None = None) -> dict:
    half = frames // 2
    v = vehicle_phase(half, seed, folder)  # the vehicle's run folder under ``folder`` (default: a temporary one)
    s = stack_phase(frames - half, seed)
    return {"bench": "fuzz", "frames": v["frames"] + s["frames"], "crashes": v["crashes"] + s["crashes"],
            "bad_state_changes": v["bad_state_changes"] + s["bad_state_changes"], "seed": seed,
            "vehicle": v, "stack": s}


def table(r: dict) -> str:
    v, s = r["vehicle"], r["stack"]
    link = v.get("vehicle_link") or {}
    lines = [f"fuzz: {r['frames']} hostile frames (seed {r['seed']}), crashes {r['crashes']}, "
             f"bad state changes {r['bad_state_changes']}",
             f"  vehicle: {v['frames']} frames in {v['fuzz_s']} s ({v['frames_per_s']}/s), by kind {v['categories']}",
             f"    parsed {link.get('received')}, rejected: crc {link.get('bad_crc')}, malformed {link.get('malformed')}"
             f"; refused by the vehicle: {({k: v['vehicle'][k] for k in ('rejected_setpoints', 'rejected_commands', 'rejected_params', 'foreign', 'unsupported_commands')} if v.get('vehicle') else None)}",
             f"    heartbeats per 2 s window {v['heartbeats_per_2s']}, RSS {v['rss_kb']['before']} -> "
             f"{v['rss_kb']['after']} kB, valid changers not sent {v['skipped_valid']}",
             f"    bad state: {v['bad_state_detail']}",
             f"  stack: {s['frames']} frames over {s['steps']} lockstep steps in {s['fuzz_s']} s, completed "
             f"{s['completed']}, rows differing from the clean run {s['bad_state_changes']}, telemetry refused "
             f"{s.get('stack_rejected_telemetry')}"]
    return "\n".join(lines)
