"""A MAVLink 2 channel over a link: pymavlink's generated codec for every byte sent and received.

``Channel(link, system, component)`` encodes with pymavlink (dialect ``ardupilotmega``, a superset
of ``common``) and parses what the link delivers with robust parsing: a frame with a bad CRC, an
unknown message, a truncated or hostile frame is dropped and counted in ``stats`` (never raised),
so a noisy or malicious peer cannot stop the loop. Messages with an ID the dialect does not know are
dropped too: their CRC cannot be checked (no CRC_EXTRA), so a corrupted ID would pass as one. With ``signing_key`` (32 bytes; see
:func:`load_signing_key`) every outgoing frame is signed and incoming frames without a valid
signature are rejected and counted (``unsigned``, ``bad_signature``), as MAVLink 2 message signing
specifies, and so are replays (``replayed``): a signed frame whose timestamp is not newer than the
last one accepted on its stream (link id, system, component), or a new stream more than a minute
behind this end's clock. The signature is checked before the timestamp is believed (pymavlink's
own check records the timestamp first, so one forged frame with a future timestamp would lock the
genuine sender out). A :class:`Tlog` records both directions in the timestamped .tlog format that
QGroundControl, MAVProxy and pymavlink's ``mavlogdump.py`` read.
"""

from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from base.errors import FmulinkError

from bridge.link import frames
from bridge.link.transports import MAX_DATAGRAM, Link

MAV = mavlink
GCS_SYSTEM, GCS_COMPONENT = 255, 190  # the stack's MAVLink identity (a companion / GCS)
POSITION_MASK = 0x0DF8  # SET_POSITION_TARGET_LOCAL_NED's type_mask of a position alone: x, y, z used; velocity,
# acceleration, yaw and yaw rate ignored (what the stack sends each step, and the vehicle's lanes take)
MAX_DATAGRAMS = 256  # read per Channel.recv call on a datagram link
BURST_BYTES = 1000  # a datagram this long may be one of a sender's coalesced burst (links.MAX_DATAGRAM): read on
SCAN_BYTES = 120  # a datagram this long of more than one frame: checked in one compiled pass (frames.scanned)
LOCKSTEP_SPIN = 0.002  # lockstep across processes: poll without blocking this long before sleeping in recv
# (a peer that answers in microseconds is read at once; a sleeping receiver's wake-up costs ~1 ms on a VM)
SPIN_MISSES = 4  # spins in a row that found nothing (the peer is slower than a spin: a busy machine) ...
SPIN_REST = 32  # ... and the receives after them that block at once, leaving the CPU to the peer
SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here


@dataclass
class ChannelStats:
    sent: int = 0
    received: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    unsigned: int = 0
    replayed: int = 0  # signed with the right key, but not newer than the stream's last accepted frame
    malformed: int = 0  # bad prefix, bad length, unknown message, undecodable payload
    reasons: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "reasons"} | {"reasons": dict(self.reasons)}


class Tlog:
    """Appends every frame with an 8-byte big-endian microsecond timestamp (the .tlog format)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("wb")

    @staticmethod
    def now_us() -> int:
        """A record's timestamp now: wall-clock microseconds since the Unix epoch."""
        return int(time.time() * 1e6)

    def write(self, frame: bytes, t_us: int | None = None) -> None:
        if self._f is None:
            return
        self._f.write(frames.TLOG_STAMP.pack(self.now_us() if t_us is None else t_us) + frame)

    def write_many(self, framed) -> None:
        """Frames sent together, under one timestamp, in one write."""
        if self._f is None:
            return
        if framed:
            stamp = frames.TLOG_STAMP.pack(self.now_us())
            self._f.write(stamp + stamp.join(framed))  # each frame after its stamp

    def write_records(self, records: bytes) -> None:
        """Records already laid out as the .tlog's (each frame after its stamp: bridge.link.frames.pack_many's), in
        one write."""
        if self._f is not None and records:
            self._f.write(records)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def load_signing_key(path: str | Path) -> bytes:
    """A signing key from a file: 64 hex digits are the key itself; anything else is hashed with
    SHA-256 into one (MAVProxy's ``signing setup PASSPHRASE`` convention)."""
    p = Path(path)
    try:
        text = p.read_bytes().strip()
    except OSError as e:
        raise FmulinkError(f"{p}: cannot read the signing key: {e.strerror}") from None
    if not text:
        raise FmulinkError(f"{p}: the signing key file is empty")
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        pass
    return hashlib.sha256(text).digest()


class Channel:
    """MAVLink 2 framing of one link, as system/component ``system``/``component``."""

    def __init__(self, link: Link, system: int = 1, component: int = 1, *, signing_key: bytes | None = None,
                 link_id: int = 0, tlog: Tlog | None = None):
        self.link = link
        self.mav = mavlink.MAVLink(None, system, component)
        self.mav.robust_parsing = True
        self.stats = ChannelStats()
        self.tlog = tlog
        if signing_key is not None:
            if len(signing_key) != 32:
                raise FmulinkError(f"a MAVLink signing key is 32 bytes, got {len(signing_key)}")
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.link_id = link_id
            s.timestamp = int((time.time() - SIGNING_EPOCH) * 1e5)
            s.allow_unsigned_callback = lambda mav, msg_id: False
            self.mav.check_signature = self._check_signature
        self._sig_reason: str | None = None
        self._signing = signing_key is not None  # signed frames: pymavlink's own pack and decode
        self.skipped: frozenset[int] = frozenset()  # message ids checked and counted but not decoded (skip())
        self._skip_table = None  # the same, as frames.scan takes it
        self.leaned: frozenset[int] = frozenset()  # message ids read as frames.Lean views (lean())
        # a reader of whole datagrams: whole(data, frames) -> bool, given a datagram that is whole good frames
        # and those of them not skipped (frames.scan's rows); True: it took them (counted and logged here as
        # always, no message made); False: they are read as messages as always (a fleet's usual datagram
        # read as columns: bridge.fleet.lanes)
        self.whole: Callable[[bytes, np.ndarray], bool] | None = None
        self._spin_misses = 0  # recv's spins in a row that found nothing
        self._spin_rest = 0  # receives left that do not spin

    def skip(self, ids) -> None:
        """Receive the messages with these ids without decoding them: each frame's CRC is checked and it is
        counted and logged as always, and no message object is made (a reader that has no use for them:
        a lockstep stack and the telemetry it does not fly on). Signed frames are decoded whatever."""
        self.skipped = frozenset(ids)
        self._skip_table = frames.skip_table(self.skipped)

    def lean(self, ids) -> None:
        """Receive the flat messages with these ids as :class:`bridge.link.frames.Lean` views (their values in wire
        order, fields by name, no message object): checked, counted and logged as always (a reader that
        takes many of them each step: a fleet's vehicles their setpoints, its stacks their telemetry).
        Signed frames, and any frame the view does not apply to, are decoded whatever."""
        self.leaned = frozenset(ids)

    def _check_signature(self, msgbuf: bytearray, system: int, component: int) -> bool:
        """MAVLink 2 signing: the HMAC first, then the stream's timestamp rule (see the module doc)."""
        s = self.mav.signing
        if hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self._sig_reason = "bad_signature"
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        stamp = tlow + (thigh << 32)
        key = (msgbuf[-13], system, component)
        last = s.stream_timestamps.get(key)
        if (last is not None and stamp <= last) or (last is None and stamp + 6_000_000 < s.timestamp):
            self._sig_reason = "replayed"
            return False
        s.stream_timestamps[key] = stamp
        s.timestamp = max(s.timestamp, stamp)
        return True

    @property
    def signed(self) -> bool:
        return self.mav.signing.secret_key is not None

    def send(self, msg) -> bytes:
        """Encode ``msg`` (a pymavlink message object) and send it; returns the frame."""
        frame = self._frame(msg)
        self.send_frames([frame])
        return frame

    def send_args(self, cls, *args):
        """Encode ``cls(*args)`` (the arguments of its ``*_encode``) and send it, packed without making the
        message (:func:`bridge.link.frames.pack_args`) where it can be; returns what :meth:`again` sends again:
        the frame, or on a signed channel the message."""
        mav = self.mav
        frame = None if self._signing else frames.pack_args(cls, args, mav.seq, mav.srcSystem, mav.srcComponent)
        if frame is None:
            msg = cls(*args)
            frame = self.send(msg)
            return msg if self._signing else frame
        mav.seq = (mav.seq + 1) % 256
        self.send_frames([frame])
        return frame

    def send_rows(self, rows) -> list:
        """Encode and send ``rows``, each (message class, the arguments of its ``*_encode``), in order and in
        one write as :meth:`send_many` sends messages, each packed without making its message where
        :func:`bridge.link.frames.pack_args` can; returns what :meth:`again` sends again: the frames, or on a
        signed channel the messages."""
        if self._signing:
            msgs = [cls(*args) for cls, args in rows]
            self.send_many(msgs)
            return msgs
        mav = self.mav
        system, component, pack = mav.srcSystem, mav.srcComponent, frames.pack_args
        out = []
        for cls, args in rows:
            frame = pack(cls, args, mav.seq, system, component)
            if frame is None:
                frame = self._frame(cls(*args))  # moves seq on itself
            else:
                mav.seq = (mav.seq + 1) % 256
            out.append(frame)
        self.send_frames(out)
        return out

    def again(self, sent: list | bytes) -> None:
        """Send again what was sent: frames as they were (a list, or unsigned frames end to end in one bytes:
        a fleet's, bridge.fleet.frames); messages (what a signed channel keeps, since a signature's timestamp
        must be newer than the last one its receiver accepted) encoded anew."""
        if isinstance(sent, bytes):
            sent = [sent[a:b] for a, b, _ in frames.scanned(sent)]
        self.send_frames([f if isinstance(f, (bytes, bytearray)) else self._frame(f) for f in sent])

    def send_many(self, msgs) -> list[bytes]:
        """Encode and send ``msgs`` in order, in one write on a byte-stream link (TCP, serial) and in as
        few datagrams as fit on UDP (``links.coalesced``), so one step's messages cost one system call;
        returns the frames."""
        frames = [self._frame(m) for m in msgs]
        self.send_frames(frames)
        return frames

    def send_frames(self, frames: list[bytes]) -> None:
        """Send frames already encoded for this channel (:meth:`send_many`'s) as :meth:`send_many` sends
        them: in one write (one datagram when they fit in one, else as few as fit). They go to the tlog before
        they go out: a frame its peer has had is in the log even if a signal stops the process mid-send."""
        link = self.link
        if self.tlog is not None:
            self.tlog.write_many(frames)
        if len(frames) == 1:
            link.send(frames[0])
        elif not getattr(link, "framed", False) or sum(map(len, frames)) <= MAX_DATAGRAM:
            link.send(b"".join(frames))
        else:
            held = hasattr(link, "hold")
            if held:  # as coalesced([link])
                link.hold()
            try:
                for f in frames:
                    link.send(f)
            finally:
                if held:
                    link.release()
        self.stats.sent += len(frames)

    def _frame(self, msg) -> bytes:
        mav = self.mav
        frame = None if self._signing else frames.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent)
        if frame is None:
            frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def recv(self, timeout: float | None = 0.0, spin: float = 0.0, datagrams: int = MAX_DATAGRAMS) -> list:
        """Messages decoded from what arrives within ``timeout`` seconds (bad frames dropped, counted).

        ``spin`` seconds are spent polling without blocking first: a peer that answers within
        microseconds (lockstep) is then read without the wake-up latency of a blocking receive. Spinning
        only pays while the peer answers within it: after ``SPIN_MISSES`` spins in a row that found nothing
        (a peer that waits for a CPU this spin is taking), the next ``SPIN_REST`` receives block at once.
        On a framed link (UDP) every datagram is parsed on its own: a truncated frame at its end is
        dropped at once instead of waiting for bytes that belong to the next datagram. At most
        ``datagrams`` (``MAX_DATAGRAMS``) datagrams are read per call, so a flood cannot keep the caller
        from its own work (stepping, heartbeats): what it cannot read waits in, and overflows from, the
        kernel's bounded socket buffer. After a datagram shorter than ``BURST_BYTES`` (not part of a
        coalesced burst) the call returns: what came after it is read by the next (a receive that finds
        nothing costs a system call). A caller that knows the link is readable (a selector said so) reads
        one (``datagrams=1``).
        """
        data = b""
        if spin > 0 and self._spin_rest > 0:
            self._spin_rest -= 1
        elif spin > 0:
            spinning = getattr(self.link, "spin", None)
            if spinning is not None:
                data = spinning(spin)
            else:
                end = time.monotonic() + spin
                while not data and time.monotonic() < end:
                    data = self.link.recv(0.0)
            self._spin_misses = 0 if data else self._spin_misses + 1
            if self._spin_misses >= SPIN_MISSES:
                self._spin_misses, self._spin_rest = 0, SPIN_REST
        if not data:
            data = self.link.recv(timeout)
        if not getattr(self.link, "framed", False):
            return self._parse(data) if data else []  # a stream's bytes: no datagram to take whole
        out = []
        budget = datagrams
        while data:
            out += self._parse(data, self.whole if not out else None)  # once one is messages, so are the rest:
            # each datagram's frames taken in the order they came
            if self.mav.buf_len() > 0:
                self._count("malformed", "truncated frame")
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
                self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            budget -= 1  # more waiting is likely after a full datagram (a burst), rarely after a short one:
            more = budget > 0 and len(data) >= BURST_BYTES  # not asking then saves a receive that finds nothing
            data = self.link.recv(0.0) if more else b""
        return out

    def feed(self, data: bytes) -> list:
        """Decode raw bytes (as received) into messages.

        After a frame fails its CRC or header check, parsing resumes at the byte after that frame's
        start marker (pymavlink alone would skip the whole claimed length and could lose the next
        good frame).
        """
        mav = self.mav
        out = []
        try:
            m = mav.parse_char(data)
            while m is not None:
                if isinstance(m, mavlink.MAVLink_unknown):
                    # an ID this dialect lacks has no CRC_EXTRA, so its CRC cannot be checked: drop it
                    self._count("malformed", "unknown message id")
                elif isinstance(m, mavlink.MAVLink_bad_data):
                    if self._bad(m):
                        mav.buf = bytearray(m.data[1:]) + mav.buf[mav.buf_index:]
                        mav.buf_index = 0
                        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
                else:
                    out.append(m)
                    self.stats.received += 1
                    if self.tlog is not None:
                        self.tlog.write(bytes(m.get_msgbuf()))
                m = mav.parse_char(b"")
        except Exception as e:  # pymavlink raises more than MAVError on hostile input: never let it through
            self._count("malformed", f"{type(e).__name__}: {e}"[:80])
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return out

    def _parse(self, data: bytes, whole: Callable[[bytes, np.ndarray], bool] | None = None) -> list:
        """What arrived (a datagram, or a stream's bytes): while it is whole MAVLink 2 frames (the usual
        case: one, or a sender's coalesced burst) each is decoded whole (:func:`bridge.link.frames.unpack`,
        else pymavlink's generated ``decode``; CRC and signature checked as always), skipping the
        byte-wise buffering of ``parse_char``; from the first thing that is not a whole good frame on (a
        stream's partial frame, a bad one), the rest goes through :meth:`feed` (which buffers, counts and
        resynchronises). Whole good frames may go to ``whole`` (:attr:`whole`) first."""
        mav = self.mav
        if mav.buf_len():
            return self.feed(data)
        n = len(data)
        if n >= 12 and data[0] == 0xFD and data[2] == 0 and data[1] + 12 == n and not self._signing:
            one = self._one(data)  # one whole unsigned frame: a lockstep step's datagram, as a rule
            if one is not None:
                return one
        out: list = []
        logged: list = []  # the good frames, for the tlog (one write)
        i = 0
        skip = self.skipped if not self._signing else ()
        unpack = None if self._signing else frames.unpack
        leaned, lean = self.leaned, frames.lean_or_unpack
        rest: list = []
        try:
            if unpack is not None and n >= SCAN_BYTES and data[1] + 12 < n and frames.warmed():  # coalesced frames:
                # found and checked in one compiled pass (one long frame alone is quicker frame by frame)
                if skip and self.tlog is None:  # nothing to log: the frames skipped never leave the compiled pass
                    i = self._kept(data, out, whole)
                    if i < 0:
                        return out
                else:
                    found, _, end = frames.scan(data)
                    if end == n and whole is not None:  # logged first: what the reader does comes after it
                        logged = [data[a:b] for a, b in found[:, :2].tolist()]
                        if whole(data, found if not skip else found[~self._skip_table[found[:, 2]]]):
                            return out
                        logged = []
                    try:
                        for a, b, msg_id in found[:, :3].tolist():
                            frame = data[a:b]
                            if not (skip and msg_id in skip):
                                out.append(frames.read(frame, msg_id, msg_id in leaned))
                            logged.append(frame)
                            i = b
                    except Exception as e:  # hostile input must never escape
                        self._count("malformed", f"{type(e).__name__}: {e}"[:80])
                        return out
            while i < n:  # the rest (all of it, when not scanned), frame by frame
                if n - i < 12 or data[i] != 0xFD:
                    rest = self.feed(data[i:] if i else data)
                    break
                end = i + data[i + 1] + 12 + (13 if data[i + 2] & 0x01 else 0)
                if end > n:
                    rest = self.feed(data[i:] if i else data)
                    break
                frame = data[i:end] if i or end < n else data
                msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                if skip and msg_id in skip and frames.intact(frame):
                    logged.append(frame)
                    i = end
                    continue
                try:
                    m = None if unpack is None else lean(frame) if msg_id in leaned else unpack(frame)
                    if m is None:
                        m = mav.decode(bytearray(frame))
                        if isinstance(m, mavlink.MAVLink_unknown):
                            mav.total_packets_received += 1
                            mav.total_bytes_received += len(frame)
                            self._count("malformed", "unknown message id")
                            i = end
                            continue
                except mavlink.MAVError:
                    rest = self.feed(data[i:] if i else data)  # feed counts it, and resynchronises inside it
                    break
                except Exception as e:  # hostile input must never escape
                    self._count("malformed", f"{type(e).__name__}: {e}"[:80])
                    break
                logged.append(frame)
                out.append(m)
                i = end
        finally:
            if logged:
                self._received(logged, sum(map(len, logged)))
        return out + rest if rest else out

    def _kept(self, data: bytes, out: list, whole=None) -> int:
        """:meth:`_parse`'s compiled pass for a channel that skips some messages and logs nothing: the frames
        not skipped read in place into ``out`` (:func:`bridge.link.frames.scan`, :func:`bridge.link.frames.read_at`),
        every good frame counted; where the whole good frames end (the frame-by-frame path goes on from
        there), or -1 after a frame that could not be read (counted as malformed, the rest dropped) and
        when :attr:`whole` took the datagram."""
        leaned = self.leaned
        found, count, end = frames.scan(data, self._skip_table)
        if end == len(data) and whole is not None:
            self._counted(count, end)  # counted first: what the reader does comes after it
            if whole(data, found):
                return -1
            self._counted(-count, -end)  # read as messages after all: counted as they are read
        before = 0, 0  # the frames and bytes before the one being read
        try:
            for a, b, msg_id, k in found.tolist():
                before = k, a
                out.append(frames.read_at(data, a, b, msg_id, msg_id in leaned))
        except Exception as e:  # hostile input must never escape: counted up to the frame it met
            self._counted(*before)
            self._count("malformed", f"{type(e).__name__}: {e}"[:80])
            return -1
        self._counted(count, end)
        return end

    def _one(self, frame: bytes) -> list | None:
        """:meth:`_parse` of a datagram that is one whole unsigned MAVLink 2 frame: skipped (``skip``), read as
        a view (``lean``) or decoded, checked, counted and logged; None if it is not a good frame of a known
        message (then the frame-by-frame path meets it and counts why)."""
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        try:
            if msg_id in self.skipped:
                if not frames.intact(frame):
                    return None
                out = []
            else:  # each checks the frame once, as it reads it
                m = frames.lean(frame) if msg_id in self.leaned else frames.unpack(frame)
                if m is None:
                    return None
                out = [m]
        except Exception:  # hostile input: the frame-by-frame path counts it
            return None
        self._received((frame,), len(frame))
        return out

    def _received(self, logged, nbytes: int) -> None:
        """Count the good frames ``logged`` (received, in order; ``nbytes`` in all) and write them to the tlog."""
        self._counted(len(logged), nbytes)
        if self.tlog is not None:
            self.tlog.write_many(logged)

    def _counted(self, n: int, nbytes: int) -> None:
        """Count ``n`` good frames received, ``nbytes`` in all."""
        mav = self.mav
        mav.total_packets_received += n
        mav.total_bytes_received += nbytes
        self.stats.received += n

    def _bad(self, m) -> bool:
        """Count a rejected frame; True if the parser should resynchronise inside it."""
        reason = m.reason
        if "CRC" in reason:
            self._count("bad_crc", "invalid MAVLink CRC")
            return True
        if "signature" in reason.lower():
            why, self._sig_reason = self._sig_reason, None  # set by _check_signature; None: no signature
            if why == "replayed":
                self._count("replayed", "replayed or old timestamp")
            elif why == "bad_signature":
                self._count("bad_signature", "bad signature")
            else:
                self._count("unsigned", "unsigned")
            return False
        if reason == "Bad prefix":
            self._count("malformed", "bad prefix")
            return False
        self._count("malformed", reason.split(":")[0].split(" 0x")[0][:60])
        return "incompat_flags" in reason or "length" in reason.lower()

    def _count(self, kind: str, reason: str) -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        reasons = self.stats.reasons
        if reason not in reasons and len(reasons) >= 32:  # hostile input must not grow memory without bound
            reason = "other"
        reasons[reason] = reasons.get(reason, 0) + 1

    def close(self) -> None:
        self.link.close()
        if self.tlog is not None:
            self.tlog.close()
