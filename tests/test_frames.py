"""bridge.link.frames against pymavlink itself: over every message class of the dialect it packs and
unpacks, the same bytes and the same message objects as pymavlink's own pack and decode."""

from __future__ import annotations

import random
import re
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.link import frames
from bridge.link.channel import Channel

_RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-2**15, 2**15 - 1), "H": (0, 2**16 - 1), "i": (-2**31, 2**31 - 1),
           "I": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1)}


def _value(rng: random.Random, code: str, size: int = 1):
    if code == "s":  # text: ASCII, shorter than the field or filling it
        return bytes(rng.choice(b"abcXYZ_ 09") for _ in range(rng.choice([0, 1, size // 2, size])))
    if code in "fd":
        v = rng.choice([0.0, -0.0, 1.5, rng.uniform(-1e6, 1e6), float("inf"), float("nan")])
        return struct.unpack("<f", struct.pack("<f", v))[0] if code == "f" else v
    lo, hi = _RANGES[code]
    return rng.choice([0, lo, hi, rng.randint(lo, hi)])  # zeros: the payload's trailing zeros are stripped


def _random_message(cls, rng: random.Random):
    codes = [c for n, c in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format) for _ in range(1 if c == "s" else int(n or 1))]
    types = {name: codes[sum(cls.lengths[:i])] for i, name in enumerate(cls.ordered_fieldnames)}
    args = []
    for name in cls.fieldnames:
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if types[name] == "s":
            args.append(_value(rng, "s", n))
        else:
            args.append([_value(rng, types[name]) for _ in range(n)] if n else _value(rng, types[name]))
    return cls(*args)


def _same(a, b) -> bool:
    return a == b or (a != a and b != b)  # NaN


PLANNED = list(mavlink.mavlink_map.values())


@pytest.mark.parametrize("seed", range(3))
def test_pack_and_unpack_are_pymavlinks_byte_for_byte_over_the_dialect(seed):
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, 7, 42)
    for cls in PLANNED:
        msg = _random_message(cls, rng)
        mav.seq = rng.randrange(256)
        theirs = msg.pack(mav)
        ours = frames.pack(msg, mav.seq, 7, 42)
        assert ours == theirs, cls.msgname
        args = [getattr(msg, f"_{f}_raw", getattr(msg, f)) for f in cls.fieldnames]  # text as given, as bytes
        assert frames.pack_args(cls, args, mav.seq, 7, 42) == theirs, cls.msgname
        mine, ref = frames.unpack(ours), mav.decode(bytearray(theirs))
        assert type(mine) is type(ref), cls.msgname
        for f in cls.fieldnames:
            va, vb = getattr(mine, f), getattr(ref, f)
            if isinstance(vb, list):
                assert len(va) == len(vb) and all(_same(x, y) for x, y in zip(va, vb)), (cls.msgname, f)
            else:
                assert _same(va, vb), (cls.msgname, f)
        for get in ("get_msgbuf", "get_payload", "get_crc", "get_seq", "get_srcSystem", "get_srcComponent",
                    "get_msgId", "get_signed", "get_type"):
            assert getattr(mine, get)() == getattr(ref, get)(), (cls.msgname, get)
        assert vars(mine.get_header()) == vars(ref.get_header()), cls.msgname


def test_pack_args_leaves_a_short_array_to_pymavlink():
    """An array argument shorter than its field: None (pymavlink's pack raises on it), as for a short one to pack."""
    cls = mavlink.MAVLink_hil_actuator_controls_message
    assert frames.pack_args(cls, [1, [0.5] * 15, 0, 0], 0, 1, 1) is None
    with pytest.raises(IndexError):
        cls(1, [0.5] * 15, 0, 0).pack(mavlink.MAVLink(None, 1, 1))
    assert frames.pack_args(cls, [1, [0.5] * 17, 0, 0], 0, 1, 1) == cls(1, [0.5] * 17, 0, 0).pack(mavlink.MAVLink(None, 1, 1))


def test_pack_args_fills_the_left_out_trailing_arguments_with_their_defaults():
    """Extension fields left out (as ``*_encode`` callers do): their constructor defaults, pymavlink's bytes."""
    gps = mavlink.MAVLink_gps_raw_int_message
    args = (7, 3, 515000000, 130000000, 5000, 100, 100, 12, 9000, 10)  # no alt_ellipsoid, h_acc, ... yaw
    assert len(args) < len(gps.fieldnames)
    assert frames.pack_args(gps, args, 5, 1, 1) == gps(*args).pack(_seq(5))
    assert frames.pack_args(gps, args[:2], 5, 1, 1) is None  # a required one left out: pymavlink's TypeError


def _seq(n: int):
    mav = mavlink.MAVLink(None, 1, 1)
    mav.seq = n
    return mav


@pytest.mark.parametrize("seed", range(2))
def test_a_lean_view_reads_what_pymavlink_decodes_over_the_dialect(seed):
    """frames.lean over every message class: each field by name (arrays as lists, text as str), the target
    system and the source are what pymavlink's decode gives, and for the flat ones the values in wire order
    too; a bad CRC and a short frame are left to unpack (None)."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, 7, 42)
    for cls in PLANNED:
        msg = _random_message(cls, rng)
        frame = msg.pack(mav)
        view, ref = frames.lean(frame), mav.decode(bytearray(frame))
        assert view.get_type() == ref.get_type() and view.get_msgId() == ref.get_msgId(), cls.msgname
        assert (view.get_srcSystem(), view.get_srcComponent()) == (7, 42)
        if all(n == 0 for n in cls.array_lengths) and "char" not in cls.fieldtypes:
            assert all(_same(a, b) for a, b in zip(view.values, frames.fields(ref), strict=True)), cls.msgname
        assert len(view.values) == len(cls.unpacker.unpack(bytes(cls.unpacker.size))), cls.msgname
        for f in cls.fieldnames:
            va, vb = getattr(view, f), getattr(ref, f)
            assert type(va) is type(vb), (cls.msgname, f)
            if isinstance(vb, list):
                assert len(va) == len(vb) and all(_same(x, y) for x, y in zip(va, vb)), (cls.msgname, f)
            else:
                assert _same(va, vb), (cls.msgname, f)
        assert view.target_system == getattr(ref, "target_system", 0), cls.msgname
        with pytest.raises(AttributeError):
            view.no_such_field
        bad = bytearray(frame)
        bad[-1] ^= 1
        assert frames.lean(bytes(bad)) is None and frames.lean(frame[:-1]) is None, cls.msgname


def test_a_lean_view_of_a_truncated_payload_reads_it_as_padded_with_zeros():
    """MAVLink 2 drops a payload's trailing zeros: a view of every truncated length of every message class,
    whether the cut ends a value (read short, zeros after) or falls inside one, holds the values of the payload
    padded back to its size."""
    rng = random.Random(5)
    for cls in PLANNED:
        size = cls.unpacker.size
        for n in range(1, size):
            payload = bytes(rng.randrange(256) for _ in range(n - 1)) + bytes([rng.randrange(1, 256)])
            body = struct.pack("<BBBBBBHB", n, 0, 0, 3, 7, 42, cls.id & 0xFFFF, cls.id >> 16) + payload
            crc = mavlink.x25crc(body)
            crc.accumulate(bytes([cls.crc_extra]))
            view = frames.lean(b"\xfd" + body + struct.pack("<H", crc.crc))
            full = cls.unpacker.unpack(payload + bytes(size - n))
            assert all(_same(a, b) for a, b in zip(view.values, full, strict=True)), (cls.msgname, n)
            assert [type(a) for a in view.values] == [type(b) for b in full], (cls.msgname, n)


def test_a_leaned_channel_hands_out_views_checked_counted_and_logged(tmp_path):
    """Channel.lean: those ids arrive as views (counted, logged in order, a bad CRC counted as such), the other
    messages as message objects; a signed channel decodes them whatever."""
    from bridge.link.channel import Tlog

    tx = Channel(None, 1, 1)
    rx = Channel(None, 255, 190, tlog=Tlog(tmp_path / "rx.tlog"))
    rx.lean([mavlink.MAVLINK_MSG_ID_ATTITUDE])
    att = tx._frame(tx.mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0))
    text = tx._frame(tx.mav.statustext_encode(6, b"ready"))
    bad = bytearray(tx._frame(tx.mav.attitude_encode(2, 0.1, 0.2, 0.3, 0, 0, 0)))
    bad[-1] ^= 0x55
    got = rx._parse(att + text + att)
    assert [type(m) for m in got] == [frames.Lean, mavlink.MAVLink_statustext_message, frames.Lean]
    assert got[0].time_boot_ms == 1 and abs(got[0].yaw - 0.3) < 1e-6 and rx.stats.received == 3
    assert rx._parse(bytes(bad)) == [] and rx.stats.bad_crc == 1
    rx.tlog.close()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "rx.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds == ["ATTITUDE", "STATUSTEXT", "ATTITUDE"]
    key = bytes(range(32))
    stx, srx = Channel(None, 1, 1, signing_key=key), Channel(None, 255, 190, signing_key=key)
    srx.lean([mavlink.MAVLINK_MSG_ID_ATTITUDE])
    got = srx._parse(stx._frame(stx.mav.attitude_encode(3, 0.1, 0.2, 0.3, 0, 0, 0)))
    assert [type(m) for m in got] == [mavlink.MAVLink_attitude_message]


def test_what_frames_leaves_to_pymavlink():
    mav = mavlink.MAVLink(None, 1, 1)
    good = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    bad = bytearray(good)
    bad[-1] ^= 1
    assert frames.unpack(bytes(bad)) is None  # a bad CRC: pymavlink's decode raises it
    assert frames.unpack(good[:-1]) is None  # a wrong length
    assert frames.unpack(b"\xfe" + good[1:]) is None  # not MAVLink 2


def test_a_channel_decodes_a_coalesced_burst_in_order():
    """A coalesced burst of frames, text among them, arrives whole and in order."""
    tx, rx = Channel(None, 1, 1), Channel(None, 255, 190)
    msgs = [tx.mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0), tx.mav.statustext_encode(6, b"ready"),
            tx.mav.hil_actuator_controls_encode(5, [0.5] * 16, 129, 1)]
    got = rx._parse(b"".join(tx._frame(m) for m in msgs))
    assert [m.get_type() for m in got] == ["ATTITUDE", "STATUSTEXT", "HIL_ACTUATOR_CONTROLS"]
    assert got[1].text == "ready" and got[2].controls == [0.5] * 16 and [m.get_seq() for m in got] == [0, 1, 2]


def test_a_skipped_message_is_checked_counted_and_logged_not_decoded(tmp_path):
    """Channel.skip: the frame's CRC is checked (a bad one counted as such), a good one counted and logged in
    the tlog as received, and no message object is handed out; the other messages as always."""
    from bridge.link.channel import Tlog

    tx = Channel(None, 1, 1)
    rx = Channel(None, 255, 190, tlog=Tlog(tmp_path / "rx.tlog"))
    rx.skip([mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION])
    att = tx._frame(tx.mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0))
    quat = tx._frame(tx.mav.attitude_quaternion_encode(1, 1.0, 0, 0, 0, 0, 0, 0))
    bad = bytearray(tx._frame(tx.mav.attitude_quaternion_encode(2, 1.0, 0, 0, 0, 0, 0, 0)))
    bad[-1] ^= 0x55
    got = rx._parse(att + quat + att)
    assert [m.get_type() for m in got] == ["ATTITUDE", "ATTITUDE"] and rx.stats.received == 3
    got = rx._parse(bytes(bad))
    assert got == [] and rx.stats.bad_crc == 1 and rx.stats.received == 3
    rx.tlog.close()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "rx.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds == ["ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE"]  # the skipped one is in the log, in order


def test_a_datagram_of_one_frame_is_read_as_the_frame_by_frame_path_reads_it(tmp_path):
    """Channel._parse's one-frame path (a lockstep step's datagram) against its frame-by-frame path (the same
    frame followed by a STATUSTEXT): the same views, messages and counts, the same tlog; a skipped frame
    counted and logged, a bad CRC, a signed or a truncated frame met by the frame-by-frame path as before."""
    from bridge.link.channel import Tlog

    tx = Channel(None, 1, 1)
    hac = tx._frame(tx.mav.hil_actuator_controls_encode(7, [0.25] * 16, 129, 1))
    att = tx._frame(tx.mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0))
    quat = tx._frame(tx.mav.attitude_quaternion_encode(1, 1.0, 0, 0, 0, 0, 0, 0))
    text = tx._frame(tx.mav.statustext_encode(6, b"ready"))
    chans = []
    for name in ("one", "many"):
        rx = Channel(None, 255, 190, tlog=Tlog(tmp_path / f"{name}.tlog"))
        rx.lean([mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS])
        rx.skip([mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION])
        chans.append(rx)
    one, many = chans
    got = [m for f in (hac, att, quat) for m in one._parse(f)]
    ref = [m for f in (hac, att, quat) for m in many._parse(f + text)[:-1]]
    assert [type(m) for m in got] == [type(m) for m in ref] == [frames.Lean, mavlink.MAVLink_attitude_message]
    assert got[0].values == ref[0].values and got[0].controls == [0.25] * 16 and got[1].yaw == ref[1].yaw
    assert one.stats.received == 3 and many.stats.received == 6
    assert one.mav.total_packets_received == 3 and one.mav.total_bytes_received == len(hac + att + quat)
    bad = bytearray(hac)
    bad[-1] ^= 0x55
    assert one._parse(bytes(bad)) == [] and one.stats.bad_crc == 1 and one.stats.received == 3
    assert one._parse(hac[:-1]) == [] and one.stats.received == 3  # not whole: buffered as a stream's would be
    for rx in chans:
        rx.tlog.close()
    from pymavlink import mavutil

    kinds = {}
    for name in ("one", "many"):
        log = mavutil.mavlink_connection(str(tmp_path / f"{name}.tlog"))
        kinds[name] = []
        while (m := log.recv_match()) is not None:
            kinds[name].append(m.get_type())
    assert kinds["one"] == ["HIL_ACTUATOR_CONTROLS", "ATTITUDE", "ATTITUDE_QUATERNION"]
    assert kinds["many"] == [k for k in kinds["one"] for k in (k, "STATUSTEXT")]


@pytest.mark.parametrize("seed", range(2))
def test_scanned_finds_and_checks_the_frames_a_datagram_starts_with(seed):
    """frames.scanned over datagrams of every message class: each frame's bounds and id, read as lean and
    unpack read it; it stops at a bad CRC, a signed frame, an unknown id and a truncated end."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, 7, 42)
    for i in range(0, len(PLANNED), 8):
        packed = [_random_message(cls, rng).pack(mav) for cls in PLANNED[i:i + 8]]
        data = b"".join(packed)
        rows = frames.scanned(data)
        ends = [sum(map(len, packed[:j + 1])) for j in range(len(packed))]
        assert [b for _, b, _ in rows] == ends and [a for a, _, _ in rows] == [0] + ends[:-1]
        for (a, b, msg_id), cls in zip(rows, PLANNED[i:i + 8]):
            assert msg_id == cls.id
            frame = data[a:b]
            view, msg = frames.read(frame, msg_id, True), frames.read(frame, msg_id, False)
            assert all(_same(x, y) for x, y in zip(view.values, frames.lean(frame).values, strict=True))
            assert msg.get_msgbuf() == frames.unpack(frame).get_msgbuf() and type(msg) is cls
        k = rng.randrange(len(packed))
        bad = bytearray(data)
        bad[ends[k] - 1] ^= 0x40  # frame k's CRC
        assert len(frames.scanned(bytes(bad))) == k
        assert len(frames.scanned(data[:-1])) == len(packed) - 1
    signed = bytearray(packed[0])
    signed[2] = 1
    assert frames.scanned(bytes(signed) + packed[1]) == []
    unknown = bytearray(packed[0])
    unknown[7:10] = (0xFF, 0xFF, 0x00)  # id 65535: not in the dialect
    assert frames.scanned(packed[1] + bytes(unknown)) == frames.scanned(packed[1])


@pytest.mark.parametrize("seed", range(2))
def test_a_channel_that_skips_and_logs_nothing_reads_what_the_logging_one_reads(tmp_path, seed):
    """Channel._kept (frames.scan, frames.read_at: a channel with skipped ids and no tlog, as a fleet's
    stacks) against the path that logs every frame: over datagrams of every message class, whole and truncated
    payloads, the same views and messages and the same counts; a bad frame inside a datagram stops the compiled
    pass where the logging path stops, and what follows it is read frame by frame the same."""
    from bridge.link.channel import Tlog

    frames.warm()
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, 7, 42)
    for i in range(0, len(PLANNED), 8):
        classes = PLANNED[i:i + 8]
        packed = [_random_message(cls, rng).pack(mav) for cls in classes]
        skipped = {cls.id for cls in rng.sample(classes, 3)}
        leaned = {cls.id for cls in classes if cls.id not in skipped and rng.random() < 0.7}
        for cut in (None, rng.randrange(len(packed))):
            data = bytearray(b"".join(packed))
            if cut is not None:
                data[sum(map(len, packed[:cut + 1])) - 1] ^= 0x40  # frame `cut`'s CRC
            chans = [Channel(None, 255, 190), Channel(None, 255, 190, tlog=Tlog(tmp_path / "rx.tlog"))]
            for ch in chans:
                ch.skip(skipped)
                ch.lean(leaned)
            (quiet, logged) = [ch._parse(bytes(data)) for ch in chans]
            assert [type(m) for m in quiet] == [type(m) for m in logged]
            for a, b in zip(quiet, logged):
                if type(a) is frames.Lean:
                    assert all(_same(x, y) for x, y in zip(a.values, b.values, strict=True))
                    assert (a.src_system, a.src_component, a.target_system) == (b.src_system, b.src_component,
                                                                               b.target_system)
                else:
                    assert a.get_msgbuf() == b.get_msgbuf()
            for kind in ("received", "bad_crc", "malformed"):
                assert getattr(chans[0].stats, kind) == getattr(chans[1].stats, kind), kind
            assert chans[0].mav.total_packets_received == chans[1].mav.total_packets_received
            assert chans[0].mav.total_bytes_received == chans[1].mav.total_bytes_received
            assert chans[0].stats.received == len(packed) if cut is None else chans[0].stats.received >= cut
            chans[1].tlog.close()


def test_a_long_datagram_with_a_bad_frame_in_it_delivers_the_others():
    """A datagram long enough for the compiled pass (channel.SCAN_BYTES, once warm): the frames before a bad one and,
    resynchronised, the ones after it arrive in order; the bad CRC is counted; skipped and leaned ids as always."""
    from bridge.link.channel import SCAN_BYTES

    frames.warm()  # as a lockstep endpoint does
    assert frames.warmed()
    tx, rx = Channel(None, 1, 1), Channel(None, 255, 190)
    rx.skip([mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION])
    rx.lean([mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED])
    good = [tx._frame(tx.mav.local_position_ned_encode(i, i, 0, 0, 0, 0, 0)) for i in range(8)]
    quat = tx._frame(tx.mav.attitude_quaternion_encode(1, 1.0, 0, 0, 0, 0, 0, 0))
    bad = bytearray(tx._frame(tx.mav.local_position_ned_encode(99, 0, 0, 0, 0, 0, 0)))
    bad[-2] ^= 0x11
    data = b"".join(good[:4]) + quat + bytes(bad) + b"".join(good[4:])
    assert len(data) >= SCAN_BYTES
    got = rx._parse(data)
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED"] * 8 and [m.time_boot_ms for m in got] == list(range(8))
    assert [type(m) for m in got[:4]] == [frames.Lean] * 4  # after the bad one, pymavlink's parser (Channel.feed)
    assert rx.stats.bad_crc == 1 and rx.stats.received == 9
