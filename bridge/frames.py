"""MAVLink 2 frames of pymavlink's generated message classes, packed and unpacked in one pass.

pymavlink's ``pack`` and ``decode`` spend most of a frame's time in per-call Python (a header object, a
version check, a byte-wise loop stripping the payload's trailing zeros, re-derived field maps); a fleet
sends five frames per vehicle and step. :func:`pack` and :func:`unpack` do the same work with a plan
made once per message class from the class's own generated tables (``unpacker``, ``orders``,
``lengths``, ``array_lengths``, ``crc_extra``) and the CRC of pymavlink's own choice (fastcrc's
CRC-16/MCRF4XX): the bytes written are pymavlink's byte for byte, and what is read is the message
object pymavlink's ``decode`` returns, attribute for attribute (both checked over every message class
of the dialect in the tests). Where a plan does not apply they return None and the caller uses
pymavlink itself: signed frames, MAVLink 1, unknown IDs, and every frame that is not well formed (bad
CRC, wrong length), so pymavlink's own error reaches the count.
"""

from __future__ import annotations

import operator
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_crc16 = mavlink.mcrf4xx  # fastcrc's CRC-16/MCRF4XX when installed (a dependency), None otherwise


class _Plan:
    """How one message class's fields become its payload and back."""

    __slots__ = ("cls", "unpacker", "size", "crc_extra", "extra", "msg_id", "wire", "ctor", "get", "pick")

    def __init__(self, cls):
        self.cls, self.unpacker, self.size = cls, cls.unpacker, cls.unpacker.size
        self.crc_extra, self.extra, self.msg_id = cls.crc_extra, bytes([cls.crc_extra]), cls.id
        text = {name for name, kind in zip(cls.fieldnames, cls.fieldtypes) if kind == "char"}
        # wire order, as the generated pack() lays them out: (attribute, 0: one value, n: n values); a text
        # field is its raw bytes (the generated class keeps them as _NAME_raw)
        self.wire = [(f"_{name}_raw", 0) if name in text else (name, n)
                     for name, n in zip(cls.ordered_fieldnames, cls.array_lengths)]
        # constructor order (the XML's), each a slice of the unpacked tuple (one value, a list, or text: -1)
        starts, at = [], 0
        for n in cls.lengths:
            starts.append(at)
            at += n
        self.ctor = [(starts[o], -1 if cls.ordered_fieldnames[o] in text else cls.lengths[o]) for o in cls.orders]
        # the common case, one value per field: both directions in one C call (a tuple of the fields in wire
        # order; the unpacked values in constructor order)
        flat = all(n == 0 for _, n in self.wire) and all(n == 1 for _, n in self.ctor) and len(self.wire) > 1
        self.get = operator.attrgetter(*(name for name, _ in self.wire)) if flat else None
        self.pick = operator.itemgetter(*(i for i, _ in self.ctor)) if flat else None


_PLANS: dict[type, _Plan] = {}
_BY_ID: dict[int, _Plan | None] = {}


def _plan_of(cls) -> _Plan | None:
    plan = _PLANS.get(cls)
    if plan is None and cls not in _PLANS:
        plan = _PLANS[cls] = _Plan(cls) if _crc16 is not None else None
    return plan


def pack(msg, seq: int, system: int, component: int) -> bytes | None:
    """``msg`` as the unsigned MAVLink 2 frame pymavlink's ``msg.pack(mav)`` writes for a MAVLink of that
    system, component and sequence number; None where pymavlink must do it (see the module doc)."""
    plan = _plan_of(type(msg))
    if plan is None:
        return None
    if plan.get is not None:
        values = plan.get(msg)
    else:
        values = []
        for name, n in plan.wire:
            if n:
                values.extend(getattr(msg, name))
            else:
                values.append(getattr(msg, name))
    payload = plan.unpacker.pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one
    msg_id = plan.msg_id
    body = _HEADER.pack(0xFD, len(payload), 0, 0, seq, system, component, msg_id & 0xFFFF, msg_id >> 16) + payload
    crc = _crc16(plan.extra, _crc16(body[1:], 0xFFFF))
    frame = body + _CRC.pack(crc)
    # what pymavlink's _pack leaves on the message object
    msg._payload, msg._crc, msg._msgbuf = payload, crc, bytearray(frame)
    msg._header = mavlink.MAVLink_header(msg_id, 0, 0, len(payload), seq, system, component)
    return frame


def unpack(frame: bytes):
    """The message pymavlink's ``decode`` makes of one whole unsigned MAVLink 2 ``frame``; None where
    pymavlink must decode it (see the module doc: it also raises the errors)."""
    if len(frame) < 12 or frame[0] != 0xFD or frame[2] != 0 or len(frame) != frame[1] + 12:
        return None
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    plan = _BY_ID.get(msg_id, False)
    if plan is False:
        cls = mavlink.mavlink_map.get(msg_id)
        plan = _BY_ID[msg_id] = _plan_of(cls) if cls is not None else None
    if plan is None:
        return None
    crc = frame[-2] | frame[-1] << 8
    if _crc16(plan.extra, _crc16(frame[1:-2], 0xFFFF)) != crc:
        return None
    payload = frame[10:-2]
    if len(payload) < plan.size:
        payload += bytes(plan.size - len(payload))
    elif len(payload) > plan.size:
        payload = payload[:plan.size]
    t = plan.unpacker.unpack(payload)
    if plan.pick is not None:
        m = plan.cls(*plan.pick(t))
    else:
        m = plan.cls(*[t[i] if n == 1 else t[i].rstrip(b"\0") if n < 0 else list(t[i:i + n]) for i, n in plan.ctor])
    buf = bytearray(frame)
    m._signed, m._msgbuf, m._payload, m._crc = False, buf, buf[6:-2], crc
    m._header = mavlink.MAVLink_header(msg_id, 0, frame[3], frame[1], frame[4], frame[5], frame[6])
    return m
