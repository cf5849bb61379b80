"""bridge.frames against pymavlink itself: over every message class of the dialect it packs and
unpacks, the same bytes and the same message objects as pymavlink's own pack and decode."""

from __future__ import annotations

import random
import re
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import frames
from bridge.channel import Channel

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
        direct = frames.pack_args(cls, [getattr(msg, f) for f in cls.fieldnames], mav.seq, 7, 42)
        assert direct in (None, theirs), cls.msgname  # None: arrays or text, left to pack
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


def test_pack_args_covers_the_flat_messages():
    flat = [c for c in PLANNED if frames.pack_args(c, [0] * len(c.fieldnames), 0, 1, 1) is not None]
    assert mavlink.MAVLink_set_position_target_local_ned_message in flat and len(flat) > len(PLANNED) // 2


@pytest.mark.parametrize("seed", range(2))
def test_a_lean_view_reads_what_pymavlink_decodes_over_the_flat_messages(seed):
    """frames.lean over every message class: for the flat ones without text, the values in wire order, each
    field by name, the target system and the source are what pymavlink's decode gives; the others (arrays,
    text) are left to unpack (None), as are a bad CRC and a short frame."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, 7, 42)
    viewed = 0
    for cls in PLANNED:
        msg = _random_message(cls, rng)
        frame = msg.pack(mav)
        view, ref = frames.lean(frame), mav.decode(bytearray(frame))
        flat = all(n == 0 for n in cls.array_lengths) and "char" not in cls.fieldtypes
        if not flat:
            assert view is None, cls.msgname
            continue
        viewed += 1
        assert view.get_type() == ref.get_type() and view.get_msgId() == ref.get_msgId(), cls.msgname
        assert (view.get_srcSystem(), view.get_srcComponent()) == (7, 42)
        assert all(_same(a, b) for a, b in zip(view.values, frames.fields(ref), strict=True)), cls.msgname
        for f in cls.fieldnames:
            assert _same(getattr(view, f), getattr(ref, f)), (cls.msgname, f)
        assert view.target_system == getattr(ref, "target_system", 0), cls.msgname
        with pytest.raises(AttributeError):
            view.no_such_field
        bad = bytearray(frame)
        bad[-1] ^= 1
        assert frames.lean(bytes(bad)) is None and frames.lean(frame[:-1]) is None, cls.msgname
    assert viewed > len(PLANNED) // 3


def test_a_leaned_channel_hands_out_views_checked_counted_and_logged(tmp_path):
    """Channel.lean: those ids arrive as views (counted, logged in order, a bad CRC counted as such), the other
    messages as message objects; a signed channel decodes them whatever."""
    from bridge.channel import Tlog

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
    from bridge.channel import Tlog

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
