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

Two lighter forms serve a loop that sends and reads the same few messages every step: :func:`pack_args`
packs a message from the arguments of its ``*_encode`` without making the message object, and
:func:`lean` reads a frame as a :class:`Lean` view (its values in wire order, fields by name on demand)
without making one either; both over every message class, arrays and text included.

:func:`pack_many` packs several message classes for many senders at once (a fleet's step): each class's
rows a numpy structured array laid out as its wire format, and one compiled pass over all of them that drops
each payload's trailing zeros, writes the headers and CRCs, and lays the frames out end to end, sender by
sender (and as .tlog records too); :class:`Packer` is one class's rows and frames. Their frames are
:func:`pack`'s (and so pymavlink's) byte for byte.
"""

from __future__ import annotations

import operator
import re
import struct
from typing import NamedTuple, Sequence

import numba
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

_AFTER_MAGIC = struct.Struct("<BBBBBBHB")  # a MAVLink 2 header after its magic byte (what the CRC covers)
_Header = mavlink.MAVLink_header
_new = object.__new__
_CRC = struct.Struct("<H")
_crc16 = mavlink.mcrf4xx  # fastcrc's CRC-16/MCRF4XX when installed (a dependency), None otherwise


class _Plan:
    """How one message class's fields become its payload and back."""

    __slots__ = ("cls", "unpacker", "size", "crc_extra", "extra", "msg_id", "wire", "ctor", "get", "pick", "names",
                 "template", "from_args", "flatten", "defaults", "slots", "target", "truncated")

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
        # a flat message made without its generated __init__: the attributes that __init__ leaves (taken from
        # one it made), then the fields; and the wire order of a constructor-order argument list
        self.names = tuple(cls.fieldnames)
        self.defaults = cls.__init__.__defaults__ or ()  # the trailing arguments' (extension fields, arrays)
        self.template = None
        if flat:
            proto = cls(*([0] * len(cls.fieldnames)))
            self.template = {k: v for k, v in vars(proto).items() if k not in cls.fieldnames and k != "_header"}
            self.from_args = operator.itemgetter(*(cls.fieldnames.index(name) for name, _ in self.wire))
            self.flatten = None
        else:  # arrays or text: the arguments in wire order, each array's values in line (text as given)
            order = [(cls.fieldnames.index(name), 0 if name in text else n)
                     for name, n in zip(cls.ordered_fieldnames, cls.array_lengths)]
            self.flatten = _Flatten(order)
            # one array: a count of values struct accepts can only be the array's own; with two, a short one
            # and a long one could add up to it, so they go through the checks of _Flatten
            self.from_args = _flattening(order) if sum(1 for _, n in order if n) == 1 else self.flatten
        # a Lean view's fields by name: (place in the wire-order values, what it is there: 1 one value, n an
        # array of n, -1 text as its raw bytes), as the constructor plan reads them; where its target system is
        self.slots = dict(zip(cls.fieldnames, self.ctor))
        target = self.slots.get("target_system")
        self.target = target[0] if target is not None and target[1] == 1 else None
        self.truncated: dict[int, tuple] = {}  # a truncated payload's length: how it reads (_truncated)


class _Flatten:
    """The wire-order values of a constructor-order argument list: (argument, 0: one value, n: n values)."""

    __slots__ = ("order",)

    def __init__(self, order: list[tuple[int, int]]):
        self.order = order

    def __call__(self, args) -> list | None:
        values: list = []
        for i, n in self.order:
            if n:
                a = args[i]
                if len(a) < n:
                    return None  # pymavlink's pack indexes every element: its error, not ours
                values.extend(a[:n])
            else:
                values.append(args[i])
        return values


def _flattening(order: list[tuple[int, int]]):
    """:class:`_Flatten` for arguments whose arrays are as long as their fields, as one generated expression
    (twice as fast as its loop): an array of another length gives a count of values that ``struct`` refuses,
    and :func:`pack_args` then asks :class:`_Flatten`."""
    parts = [f"*a[{i}]" if n else f"a[{i}]" for i, n in order]
    return eval(f"lambda a: ({', '.join(parts)},)")  # its text is made above, of indices only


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
    payload, crc, frame = _framed(plan, values, seq, system, component)
    # what pymavlink's _pack leaves on the message object
    msg._payload, msg._crc, msg._msgbuf = payload, crc, bytearray(frame)
    msg._header = mavlink.MAVLink_header(plan.msg_id, 0, 0, len(payload), seq, system, component)
    return frame


def _framed(plan: _Plan, values, seq: int, system: int, component: int) -> tuple[bytes, int, bytes]:
    """(payload, CRC, frame) of the wire-order ``values``."""
    payload = plan.unpacker.pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one
    msg_id = plan.msg_id
    body = _AFTER_MAGIC.pack(len(payload), 0, 0, seq, system, component, msg_id & 0xFFFF, msg_id >> 16) + payload
    crc = _crc16(plan.extra, _crc16(body, 0xFFFF))
    return payload, crc, b"\xfd" + body + _CRC.pack(crc)


def _plan_by_id(msg_id: int) -> _Plan | None:
    plan = _BY_ID.get(msg_id, False)
    if plan is False:
        cls = mavlink.mavlink_map.get(msg_id)
        plan = _BY_ID[msg_id] = _plan_of(cls) if cls is not None else None
    return plan


def _checked(frame: bytes) -> _Plan | None:
    """The plan of ``frame`` if it is one whole unsigned MAVLink 2 frame of a known message with the right CRC."""
    if len(frame) < 12 or frame[0] != 0xFD or frame[2] != 0 or len(frame) != frame[1] + 12:
        return None
    plan = _plan_by_id(frame[7] | frame[8] << 8 | frame[9] << 16)
    if plan is None or _crc16(plan.extra, _crc16(frame[1:-2], 0xFFFF)) != (frame[-2] | frame[-1] << 8):
        return None
    return plan


def intact(frame: bytes) -> bool:
    """Whether ``frame`` is one whole unsigned MAVLink 2 frame of a known message with the right CRC (what
    :func:`unpack` checks before it decodes): a frame its reader does not decode is still checked."""
    return _checked(frame) is not None


def unpack(frame: bytes):
    """The message pymavlink's ``decode`` makes of one whole unsigned MAVLink 2 ``frame``; None where
    pymavlink must decode it (see the module doc: it also raises the errors)."""
    plan = _checked(frame)
    return None if plan is None else _unpacked(plan, frame)


def _unpacked(plan: _Plan, frame: bytes):
    """:func:`unpack` of a frame whose CRC is checked (``plan`` its message's)."""
    msg_id, crc = plan.msg_id, frame[-2] | frame[-1] << 8
    payload = frame[10:-2]
    if len(payload) < plan.size:
        payload += bytes(plan.size - len(payload))
    elif len(payload) > plan.size:
        payload = payload[:plan.size]
    t = plan.unpacker.unpack(payload)
    if plan.template is not None:  # what cls(*fields) leaves, without the call chain of its __init__
        m = _new(plan.cls)
        d = m.__dict__
        d.update(plan.template)
        d.update(zip(plan.names, plan.pick(t)))
    else:
        m = plan.cls(*[t[i] if n == 1 else t[i].rstrip(b"\0") if n < 0 else list(t[i:i + n]) for i, n in plan.ctor])
    buf = bytearray(frame)
    m._signed, m._msgbuf, m._payload, m._crc = False, buf, buf[6:-2], crc
    h = _new(_Header)
    h.__dict__.update(mlen=frame[1], seq=frame[4], srcSystem=frame[5], srcComponent=frame[6], msgId=msg_id,
                      incompat_flags=0, compat_flags=frame[3])
    m._header = h
    return m


class Lean:
    """A message read from its frame without making the message object (:func:`lean`): its values in wire
    order (``values``, what the class's ``unpacker`` reads: an array's values in line, text as its raw
    bytes), its source system and component, its target system (0 when it has none), and, for the rarer
    reader, each field by name as pymavlink's message has it (an array a list, text a str) and pymavlink's
    ``get_type``, ``get_msgId``, ``get_srcSystem`` and ``get_srcComponent``. Read-only."""

    __slots__ = ("plan", "values", "src_system", "src_component", "target_system")

    def __getattr__(self, name: str):
        try:
            at, n = self.plan.slots[name]
        except KeyError:
            raise AttributeError(f"{self.plan.cls.msgname} has no field {name!r}") from None
        v = self.values
        if n == 1:
            return v[at]
        if n > 0:
            return list(v[at:at + n])
        return v[at].split(b"\0", 1)[0].decode("ascii", errors="replace")  # as the generated __init__ does

    def get_type(self) -> str:
        return self.plan.cls.msgname

    def get_msgId(self) -> int:
        return self.plan.msg_id

    def get_srcSystem(self) -> int:
        return self.src_system

    def get_srcComponent(self) -> int:
        return self.src_component

    def __repr__(self) -> str:
        return f"Lean({self.plan.cls.msgname}, {self.values})"


def lean(frame: bytes) -> Lean | None:
    """``frame`` as a :class:`Lean` view if it is a whole unsigned MAVLink 2 frame of a known message with the
    right CRC (None otherwise: the caller decodes it as always, and so meets its errors)."""
    plan = _checked(frame)
    return None if plan is None else _viewed(plan, frame)


def _viewed(plan: _Plan, frame: bytes) -> Lean:
    """:func:`lean` of a frame whose CRC is checked (``plan`` its message's)."""
    payload = frame[10:-2]
    n = len(payload)
    if n < plan.size:  # truncated (MAVLink 2 drops trailing zeros): the bytes there read, the rest zeros
        try:
            read, zeros = plan.truncated[n]
        except KeyError:
            read, zeros = plan.truncated[n] = _truncated(plan, n)
        values = read.unpack(payload) + zeros if read is not None else plan.unpacker.unpack(payload + bytes(plan.size - n))
    else:
        values = plan.unpacker.unpack(payload[:plan.size] if n > plan.size else payload)
    return _view(plan, values, frame[5], frame[6])


def _view(plan: _Plan, values: tuple, system: int, component: int) -> Lean:
    """The :class:`Lean` view of a frame's ``values`` (wire order), from ``system`` and ``component``."""
    v = _new(Lean)
    v.plan, v.values, v.src_system, v.src_component = plan, values, system, component
    v.target_system = 0 if plan.target is None else values[plan.target]
    return v


def _truncated(plan: _Plan, n: int) -> tuple:
    """How a payload truncated to ``n`` bytes reads: (the struct of the values it holds, the values of the zero
    bytes after them), when ``n`` ends a value; (None, None) when it ends inside one (padded then)."""
    formats = [f"{c}s" if k == "s" else k for c, k in _items(plan.cls) for _ in range(1 if k == "s" else c)]
    at = 0
    for i, f in enumerate(formats):
        if at == n:
            return struct.Struct("<" + "".join(formats[:i])), plan.unpacker.unpack(bytes(plan.size))[i:]
        at += struct.calcsize("<" + f)
    return None, None


def scanned(data: bytes) -> list:
    """The whole unsigned MAVLink 2 frames of known messages with the right CRC that ``data`` (a datagram of
    coalesced frames) starts with, up to the first that is not one: [start, end, message id] each, found
    and checked by one compiled pass over the bytes (:func:`_scan`); read each with :func:`read`."""
    return scan(data)[0][:, :3].tolist()


def scan(data: bytes, skip: np.ndarray = None) -> tuple[np.ndarray, int, int]:
    """:func:`scanned` as an array, for a reader that skips some messages (``skip``, :func:`skip_table`; None:
    none): (the rows [start, end, message id, its ordinal among all the frames] of the frames not skipped, the
    number of all, the byte they end at). The frames skipped cost one compiled pass only."""
    bounds = np.empty((len(data) // 12, 4), np.int64)
    kept, count, end = _scan(np.frombuffer(data, np.uint8), _EXTRA, _NO_SKIP if skip is None else skip, bounds)
    return bounds[:kept], count, end


def skip_table(ids) -> np.ndarray:
    """The table :func:`scan` takes: True at each of message ids ``ids``."""
    table = np.zeros(len(_EXTRA), np.bool_)
    table[[i for i in ids if 0 <= i < len(table)]] = True
    return table


def read_at(data: bytes, start: int, end: int, msg_id: int, view: bool):
    """:func:`read` of the frame at ``data[start:end]`` (one :func:`scan` found); a view is read in
    place, without copying the frame out."""
    plan = _plan_by_id(msg_id)
    if view:
        n = end - start - 12
        if n == plan.size:
            values = plan.unpacker.unpack_from(data, start + 10)
        else:
            read, zeros = plan.truncated.get(n, (None, None))
            values = read.unpack_from(data, start + 10) + zeros if read is not None and n < plan.size else None
        if values is not None:
            return _view(plan, values, data[start + 5], data[start + 6])
    frame = data[start:end]
    return _viewed(plan, frame) if view else _unpacked(plan, frame)


def warm() -> None:
    """Compile :func:`scanned`'s pass now (or load it from numba's cache: some 0.4 s), once per process. A
    channel reads long datagrams with it only once it is warm (:func:`warmed`): a lockstep endpoint warms it
    as it starts, and a real-time one never waits for the compiler in the middle of a run."""
    global _warm
    if not _warm:
        from fmus.build import compiling_once

        with compiling_once("frames-scan"):
            scanned(bytes(12))  # scan's pass: one compiled function
        _warm = True


def warmed() -> bool:
    return _warm


_warm = False


def read(frame: bytes, msg_id: int, view: bool):
    """A frame :func:`scanned` found, as :func:`lean`'s view (``view``) or :func:`unpack`'s message."""
    plan = _plan_by_id(msg_id)
    return _viewed(plan, frame) if view else _unpacked(plan, frame)


def offset(cls, name: str) -> int:
    """Where field ``name`` of message class ``cls`` starts in a :class:`Lean` view's ``values``."""
    return _plan_of(cls).slots[name][0]


def lean_or_unpack(frame: bytes):
    """:func:`lean`'s view of ``frame``, else :func:`unpack`'s message (None: pymavlink's to decode)."""
    return lean(frame) or unpack(frame)


def fields(msg) -> tuple:
    """A flat message's values in wire order: a :class:`Lean` view's own, or a message object's read (the
    one shape a reader of both takes)."""
    if msg.__class__ is Lean:
        return msg.values
    get = _plan_of(type(msg)).get
    return get(msg) if get is not None else tuple(getattr(msg, name) for name in msg.ordered_fieldnames)


def pack_args(cls, args, seq: int, system: int, component: int) -> bytes | None:
    """The frame :func:`pack` writes for ``cls(*args)`` (the arguments in the order of the class's
    ``*_encode``), without making the message; None where :func:`pack` would return None or an array
    argument is shorter than its field (pymavlink's error is then for ``pack`` to raise)."""
    plan = _plan_of(cls)
    if plan is None:
        return None
    missing = len(plan.names) - len(args)
    if missing > 0:  # the trailing ones left out: their defaults, as the constructor takes them
        if missing > len(plan.defaults):
            return None
        args = (*args, *plan.defaults[len(plan.defaults) - missing:])
    try:
        values = plan.from_args(args)
        if values is not None:
            return _framed(plan, values, seq, system, component)[2]
    except struct.error:  # the array not as long as its field (or a value its field cannot hold)
        values = plan.flatten(args) if plan.flatten is not None else None
        if values is not None:
            return _framed(plan, values, seq, system, component)[2]
    return None


_NUMPY = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8", "f": "<f4",
          "d": "<f8", "c": "S1"}


def _items(cls) -> list[tuple[int, str]]:
    """Each field of ``cls``'s payload in wire order as its ``unpacker`` format has it: (count, struct code),
    an array n values of its code, text (``s``) n bytes."""
    return [(int(count or 1), code) for count, code in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format)]


def wire_dtype(cls) -> np.dtype:
    """A numpy structured dtype laid out byte for byte as ``cls``'s payload (its ``unpacker`` format), one
    field per message field in wire order (arrays as subarrays, text as bytes)."""
    fields = []
    for name, (n, code) in zip(cls.ordered_fieldnames, _items(cls)):
        if code == "s":
            fields.append((name, f"S{n}"))
        else:
            fields.append((name, _NUMPY[code], (n,)) if n > 1 else (name, _NUMPY[code]))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: the wire dtype is {dtype.itemsize} bytes, the payload {cls.unpacker.size}")
    return dtype


class Packer:
    """Unsigned MAVLink 2 frames of message class ``cls`` for many rows at once (see the module doc): its rows
    for :func:`pack_many`, and :meth:`pack` of them alone."""

    def __init__(self, cls):
        self.cls, self.dtype = cls, wire_dtype(cls)
        self.size, self.extra, self.msg_id = cls.unpacker.size, bytes([cls.crc_extra]), cls.id

    def rows(self, n: int) -> np.ndarray:
        """``n`` zeroed rows to fill, field by field (``rows["x"] = ...``)."""
        return np.zeros(n, self.dtype)

    def pack(self, rows: np.ndarray, seq, system, component) -> list[bytes]:
        """Row i as the frame ``pack`` writes for sequence number ``seq[i]``, system ``system[i]`` and
        component ``component[i]`` (arrays, or one value for every row): :func:`pack_many` of this class
        alone, each frame one slice of its bytes."""
        packed = pack_many([self], [rows], 1, seq, system, component)
        ends = packed.ends.tolist()
        return [packed.blob[a:b] for a, b in zip([0] + ends[:-1], ends)]


class Packed(NamedTuple):
    """Frames of many senders, end to end, sender by sender (:func:`pack_many`)."""

    blob: bytes  # every sender's frames, the first sender's first
    ends: np.ndarray  # where each sender's frames end in ``blob`` (the next one's start)
    logged: bytes | None  # the same frames as .tlog records: each after the 8-byte stamp (``stamp`` given)


def pack_many(packers: Sequence[Packer], rows: Sequence[np.ndarray], counts, seq, system, component,
              stamp: int | None = None) -> Packed:
    """Each sender's frames of several message classes at once: sender i sends ``rows[c][i]`` of class
    ``packers[c]`` for each c below ``counts[i]`` (an array, or one count for all), in that order, numbered
    from sequence number ``seq[i]`` on, as system ``system[i]``, component ``component[i]`` (arrays, or one
    value for every sender). With ``stamp`` (microseconds), the frames are also laid out as .tlog records
    under that stamp.

    The payloads are the rows' bytes (each a structured array in the class's wire layout, :func:`wire_dtype`);
    one compiled pass (:func:`_pack_frames`) drops each payload's trailing zeros (MAVLink 2 keeps one byte),
    writes the headers and CRCs, and lays the frames out: :func:`pack`'s (and so pymavlink's) byte for byte."""
    n = len(rows[0])
    payload = np.concatenate([r.view(np.uint8).reshape(n, p.size) for p, r in zip(packers, rows)], axis=1)
    offsets = np.cumsum([0] + [p.size for p in packers], dtype=np.int64)
    ids = np.array([p.msg_id for p in packers], np.int64)
    extras = np.array([p.extra[0] for p in packers], np.uint8)

    def each(v, dtype):
        return np.ascontiguousarray(np.broadcast_to(np.asarray(v).astype(dtype, copy=False), n))

    counts = each(counts, np.int64)
    frames_max = len(packers) * n
    out = np.empty(frames_max * 12 + payload.size, np.uint8)
    log = np.empty(frames_max * 20 + payload.size if stamp is not None else 0, np.uint8)
    ends = np.empty(n, np.int64)
    stamped = np.frombuffer(TLOG_STAMP.pack(stamp if stamp is not None else 0), np.uint8)
    size, logged = _pack_frames(payload, offsets, ids, extras, counts, each(seq, np.int64), each(system, np.uint8),
                                each(component, np.uint8), stamped, stamp is not None, out, log, ends)
    return Packed(out[:size].tobytes(), ends, log[:logged].tobytes() if stamp is not None else None)


TLOG_STAMP = struct.Struct(">Q")  # a .tlog record's timestamp, before each frame (channel.Tlog's)


@numba.njit(cache=True, nogil=True)
def _pack_frames(payload, offsets, ids, extras, counts, seq, system, component, stamp, stamped, out, log,
                 ends):  # pragma: no cover - compiled
    """:func:`pack_many`'s pass: sender i's frames (classes 0 to counts[i] - 1, payload row i at offsets[c] to
    offsets[c + 1]) written end to end into ``out``, where they end into ``ends[i]``; each frame also after
    the 8 ``stamp`` bytes into ``log`` when ``stamped``. (Bytes written to out, to log.)"""
    p, q = 0, 0
    for i in range(payload.shape[0]):
        for c in range(counts[i]):
            a = offsets[c]
            length = offsets[c + 1] - a
            while length > 1 and payload[i, a + length - 1] == 0:
                length -= 1
            msg_id = ids[c]
            out[p] = 0xFD
            out[p + 1] = length
            out[p + 2] = 0
            out[p + 3] = 0
            out[p + 4] = (seq[i] + c) & 0xFF
            out[p + 5] = system[i]
            out[p + 6] = component[i]
            out[p + 7] = msg_id & 0xFF
            out[p + 8] = (msg_id >> 8) & 0xFF
            out[p + 9] = (msg_id >> 16) & 0xFF
            out[p + 10:p + 10 + length] = payload[i, a:a + length]
            crc = 0xFFFF
            for j in range(p + 1, p + 10 + length):
                crc = _crc_step(crc, out[j])
            crc = _crc_step(crc, extras[c])
            end = p + 10 + length
            out[end] = crc & 0xFF
            out[end + 1] = crc >> 8
            if stamped:
                log[q:q + 8] = stamp
                log[q + 8:q + 10 + end - p] = out[p:end + 2]
                q += 10 + end - p
            p = end + 2
        ends[i] = p
    return p, q


@numba.njit(cache=True, nogil=True, inline="always")
def _crc_step(crc, b):  # pragma: no cover - compiled
    """CRC-16/MCRF4XX (pymavlink's x25crc) after one more byte ``b``."""
    tmp = (b ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _extra_table() -> np.ndarray:
    """Each known message id's CRC-extra byte (-1: unknown, or planned by pymavlink alone)."""
    table = np.full(1 << 16, -1, np.int16)
    if _crc16 is not None:
        for msg_id, cls in mavlink.mavlink_map.items():
            if msg_id < len(table):
                table[msg_id] = cls.crc_extra
    return table


_EXTRA = _extra_table()
_NO_SKIP = np.zeros(len(_EXTRA), np.bool_)  # scanned: every frame


@numba.njit(cache=True, nogil=True)
def _scan(buf, extra, skip, bounds):  # pragma: no cover - compiled
    """The whole unsigned MAVLink 2 frames of known ids with the right CRC (CRC-16/MCRF4XX over bytes 1 to the
    end of the payload, then the id's CRC-extra byte) at the start of ``buf``, up to the first that is not
    one: each that ``skip`` does not mark written into ``bounds`` (start, end, message id, its ordinal among
    all); (how many were written, how many frames in all, the byte the last ends at)."""
    n, i, k, count = buf.shape[0], 0, 0, 0
    while i + 12 <= n:
        if buf[i] != 0xFD or buf[i + 2] != 0:
            break
        end = i + buf[i + 1] + 12
        if end > n:
            break
        msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        if msg_id >= extra.shape[0] or extra[msg_id] < 0:
            break
        crc = 0xFFFF
        for j in range(i + 1, end - 1):
            crc = _crc_step(crc, buf[j] if j < end - 2 else extra[msg_id])
        if crc != (buf[end - 2] | buf[end - 1] << 8):
            break
        if not skip[msg_id]:
            bounds[k, 0], bounds[k, 1], bounds[k, 2], bounds[k, 3] = i, end, msg_id, count
            k += 1
        count += 1
        i = end
    return k, count, i
