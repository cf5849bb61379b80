"""Links: byte transports addressed by URL, behind one small protocol (send, recv, close).

A link carries bytes and knows nothing of MAVLink (``bridge.link.channel.Channel`` frames and parses).
URLs, as MAVSDK names them, all binding to 127.0.0.1 unless a host is given:

    loopback://NAME           in-process pair: the first open of NAME is one end, the second the other
    udpin://HOST:PORT         bind and listen; replies go to the last peer heard from
    udpout://HOST:PORT        send to HOST:PORT from an ephemeral port, and hear its replies (connected)
    tcpin://HOST:PORT         listen, serve one client at a time
    tcpout://HOST:PORT        connect (retrying until ``connect_timeout``)
    serial:///dev/ttyX:BAUD   a serial port (pyserial), 8N1

``recv(timeout)`` returns the bytes available (``b""`` if none arrived within ``timeout`` seconds); a
link with ``framed = True`` (UDP) returns one datagram per call. Inside ``with coalesced(links):`` a UDP
link gathers what is sent into datagrams of at most ``MAX_DATAGRAM`` bytes (whole sends, never one split
across two), as MAVLink routers and PX4 pack a burst: a step's frames, or a fleet's, cost a few system
calls instead of one each. :class:`ReadySet` tells which of many UDP links have a datagram waiting (one
selector over their sockets: a fleet's links).
A TCP or loopback peer that closes raises :class:`LinkClosed`; UDP has no peer state, so a dead UDP
peer shows up as silence (the vehicle's failsafe handles that). Errors name the URL.
"""

from __future__ import annotations

import select
import selectors
import socket
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol
from urllib.parse import urlsplit

from base.errors import LinkClosed, LinkError

DEFAULT_HOST = "127.0.0.1"
MAX_DATAGRAM = 1400  # bytes of coalesced frames per UDP datagram: under a 1500-byte Ethernet MTU, and
# under the receive buffers of PX4 (1600) and MAVSDK / pymavlink (64 KiB)


class Link(Protocol):
    url: str

    def send(self, data: bytes) -> None: ...

    def recv(self, timeout: float | None = 0.0) -> bytes: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Address:
    scheme: str
    host: str
    port: int | None
    path: str  # loopback name or serial device
    baud: int | None


SCHEMES = ("loopback", "udpin", "udpout", "tcpin", "tcpout", "serial")


def parse_url(url: str) -> Address:
    parts = urlsplit(url)
    scheme = parts.scheme
    if scheme not in SCHEMES:
        raise LinkError(f"{url}: unknown link scheme {scheme!r} (expected one of: "
                        + ", ".join(f"{s}://" for s in SCHEMES) + ")")
    if scheme == "loopback":
        name = parts.netloc + parts.path
        if not name:
            raise LinkError(f"{url}: a loopback link needs a name, e.g. loopback://sim")
        return Address(scheme, "", None, name, None)
    if scheme == "serial":
        dev, _, baud = (parts.netloc + parts.path).rpartition(":")
        if not dev or not baud.isdigit():
            raise LinkError(f"{url}: expected serial:///dev/DEVICE:BAUD, e.g. serial:///dev/ttyUSB0:57600")
        return Address(scheme, "", None, dev, int(baud))
    host = parts.hostname or DEFAULT_HOST
    try:
        port = parts.port
    except ValueError:
        raise LinkError(f"{url}: the port must be a number from 0 to 65535") from None
    if port is None:
        raise LinkError(f"{url}: a port is required, e.g. {scheme}://127.0.0.1:14540")
    return Address(scheme, host, port, "", None)


def open_link(url: str, connect_timeout: float = 5.0) -> Link:
    """Open the link that ``url`` names (see the module docstring)."""
    a = parse_url(url)
    if a.scheme == "loopback":
        return LoopbackLink.open(a.path, url)
    if a.scheme == "udpin":
        return UdpLink(url, bind=(a.host, a.port), peer=None)
    if a.scheme == "udpout":
        return UdpLink(url, bind=(a.host, 0), peer=(a.host, a.port))
    if a.scheme == "tcpin":
        return TcpServerLink(url, (a.host, a.port))
    if a.scheme == "tcpout":
        return TcpClientLink(url, (a.host, a.port), connect_timeout)
    return SerialLink(url, a.path, a.baud)


# ---- loopback ----------------------------------------------------------------------------------


class _Pipe:
    def __init__(self):
        self.chunks: deque[bytes] = deque()
        self.cond = threading.Condition()
        self.closed = False


class LoopbackLink:
    """One end of an in-process pair; bytes sent on one end are received, in order, on the other."""

    _pending: dict[str, "LoopbackLink"] = {}
    _lock = threading.Lock()

    def __init__(self, url: str, rx: _Pipe, tx: _Pipe):
        self.url, self._rx, self._tx = url, rx, tx

    @classmethod
    def pair(cls, name: str = "pair") -> tuple["LoopbackLink", "LoopbackLink"]:
        a, b = _Pipe(), _Pipe()
        return cls(f"loopback://{name}", a, b), cls(f"loopback://{name}", b, a)

    @classmethod
    def open(cls, name: str, url: str) -> "LoopbackLink":
        with cls._lock:
            first = cls._pending.pop(name, None)
            if first is not None:
                return first._peer
            a, b = cls.pair(name)
            a._peer = b
            cls._pending[name] = a
            return a

    def send(self, data: bytes) -> None:
        with self._tx.cond:
            if self._tx.closed:
                raise LinkClosed(f"{self.url}: the peer closed the link")
            self._tx.chunks.append(bytes(data))
            self._tx.cond.notify()

    def recv(self, timeout: float | None = 0.0) -> bytes:
        with self._rx.cond:
            if not self._rx.chunks and not self._rx.closed and timeout != 0:
                self._rx.cond.wait(timeout)
            if self._rx.chunks:
                out = b"".join(self._rx.chunks)
                self._rx.chunks.clear()
                return out
            if self._rx.closed:
                raise LinkClosed(f"{self.url}: the peer closed the link")
            return b""

    def close(self) -> None:
        for pipe in (self._rx, self._tx):
            with pipe.cond:
                pipe.closed = True
                pipe.cond.notify_all()
        with LoopbackLink._lock:
            for k, v in list(LoopbackLink._pending.items()):
                if v is self:
                    del LoopbackLink._pending[k]


class InprocLink:
    """One end of a bare in-memory byte pipe for one thread (``inproc``): no locks, no waiting."""

    def __init__(self, url: str, rx: deque, tx: deque):
        self.url, self._rx, self._tx = url, rx, tx

    @classmethod
    def pair(cls) -> tuple["InprocLink", "InprocLink"]:
        a, b = deque(), deque()
        return cls("inproc://", a, b), cls("inproc://", b, a)

    def send(self, data: bytes) -> None:
        self._tx.append(data)

    def recv(self, timeout: float | None = 0.0) -> bytes:
        if not self._rx:
            return b""
        out = b"".join(self._rx)
        self._rx.clear()
        return out

    def close(self) -> None:
        pass


# ---- UDP ---------------------------------------------------------------------------------------


class UdpLink:
    """UDP: each send is one datagram, each recv returns one datagram (``framed``: a MAVLink frame never
    spans two). ``peer=None`` (udpin) replies to whoever spoke last."""

    framed = True

    def __init__(self, url: str, bind: tuple[str, int], peer: tuple[str, int] | None):
        self.url = url
        self.peer = peer
        self._timeout: float | None = -1.0  # the socket's, as last set (-1: not yet)
        self._rx = bytearray(65535)
        self._view = memoryview(self._rx)
        self._udpin = url.startswith("udpin")
        self._held = 0  # coalesced() depth: while > 0, sends gather in _pending
        self._pending: list[bytes] = []
        self._pending_len = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise LinkError(f"{url}: cannot bind {bind[0]}:{bind[1]}: {e.strerror}") from None
        # udpout: the socket connected to its one peer, so a send skips the address and route lookups of an
        # unconnected one (a quarter of its cost on loopback) and only that peer is heard
        self._connected = peer is not None
        if self._connected:
            try:
                self.sock.connect(peer)
            except OSError as e:
                self.sock.close()
                raise LinkError(f"{url}: cannot send to {peer[0]}:{peer[1]}: {e.strerror}") from None
        self.local_address = self.sock.getsockname()
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)

    def hold(self) -> None:
        self._held += 1

    def release(self) -> None:
        self._held -= 1
        if self._held == 0:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            data, self._pending, self._pending_len = b"".join(self._pending), [], 0
            self._sendto(data)

    def send(self, data: bytes) -> None:
        if self._held:
            if self._pending_len and self._pending_len + len(data) > MAX_DATAGRAM:
                self._flush()
            self._pending.append(data)
            self._pending_len += len(data)
            return
        self._sendto(data)

    def send_parts(self, data: bytes, ends: list[int], start: int = 0) -> None:
        """:meth:`send` of each part of ``data`` (the parts end to end from ``start``, part i ending at
        ``ends[i]``), in one call: the same datagrams, a fleet's frames sent link by link, not vehicle by
        vehicle (:func:`send_parts`)."""
        if not self._held:
            for end in ends:
                self._sendto(data[start:end])
                start = end
            return
        gathered, total = start, self._pending_len  # data[gathered:start]: parts in hand, not yet in _pending
        for end in ends:
            if total and total + end - start > MAX_DATAGRAM:
                if start > gathered:
                    self._pending.append(data[gathered:start])
                self._flush()
                gathered, total = start, 0
            total += end - start
            start = end
        if start > gathered:
            self._pending.append(data[gathered:start])
        self._pending_len = total

    def _sendto(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin before any peer spoke: nobody to send to (as pymavlink and MAVSDK do)
        try:
            if self._connected:
                self.sock.send(data)
            else:
                self.sock.sendto(data, self.peer)
        except OSError as e:
            if e.errno in (111, 113):  # ECONNREFUSED / EHOSTUNREACH from an ICMP reply: silence, as UDP is
                return
            raise LinkError(f"{self.url}: send failed: {e.strerror}") from None

    def recv(self, timeout: float | None = 0.0) -> bytes:
        timeout = timeout if timeout is None or timeout > 0 else 0.0
        if timeout != self._timeout:  # settimeout is a system call of its own: only when it changes
            self.sock.settimeout(timeout)
            self._timeout = timeout
        try:
            n, addr = self.sock.recvfrom_into(self._rx)  # into one buffer: a fresh 64 KiB one per datagram is
        except (BlockingIOError, socket.timeout):  # an mmap, a page fault and an munmap each
            return b""
        except ConnectionRefusedError:
            return b""  # an ICMP port-unreachable for an earlier datagram: the peer is not there yet
        if self._udpin:
            self.peer = addr
        return bytes(self._view[:n])

    def spin(self, seconds: float) -> bytes:
        """A datagram arriving within ``seconds``, polled for without sleeping (b"" if none came): a
        lockstep peer's answer, read without a blocking receive's wake-up latency. The socket is asked
        with poll(2), which costs a quarter of a receive that finds nothing (no exception raised)."""
        poll, end = self._poll.poll, time.monotonic() + seconds
        while not poll(0):
            if time.monotonic() >= end:
                return b""
        return self.recv(0.0)

    def close(self) -> None:
        self.sock.close()


def send_parts(link, data: bytes, ends: list[int], start: int = 0) -> None:
    """``link.send`` of each part of ``data`` (end to end from ``start``, part i ending at ``ends[i]``): one
    call on a link that gathers them (:meth:`UdpLink.send_parts`), else one send a part."""
    many = getattr(link, "send_parts", None)
    if many is not None:
        many(data, ends, start)
        return
    for end in ends:
        link.send(data[start:end])
        start = end


@contextmanager
def coalesced(links):
    """What is sent on ``links`` inside the block goes out at its end, in datagrams of at most
    ``MAX_DATAGRAM`` bytes on a UDP link (see the module doc); other links send as they always do."""
    held = []
    for link in {id(k): k for k in links}.values():
        if hasattr(link, "hold"):
            link.hold()
            held.append(link)
    try:
        yield
    finally:
        for link in held:
            link.release()


class ReadySet:
    """Which of many UDP links have a datagram waiting: one selector (epoll) over their sockets, so a fleet
    of N links costs a poll of the ready ones, not N receive attempts. ``None`` from :meth:`of` when a link
    has no socket of its own to watch (in-process pairs, TCP, wrapped links): poll them all then."""

    def __init__(self, links):
        self._sel = selectors.DefaultSelector()
        for i, link in enumerate(links):
            self._sel.register(link.sock, selectors.EVENT_READ, i)

    @classmethod
    def of(cls, links) -> "ReadySet | None":
        return cls(links) if links and all(type(k) is UdpLink for k in links) else None

    def ready(self, timeout: float = 0.0, spin: float = 0.0) -> list[int]:
        """The indices of the links with something to read within ``timeout`` s (polled without sleeping
        for ``spin`` s first, as Channel.recv does)."""
        if spin > 0:
            end = time.monotonic() + spin
            while time.monotonic() < end:
                got = self._sel.select(0)
                if got:
                    return sorted(key.data for key, _ in got)
        return sorted(key.data for key, _ in self._sel.select(timeout if timeout and timeout > 0 else 0))

    def close(self) -> None:
        self._sel.close()


# ---- TCP ---------------------------------------------------------------------------------------


class _StreamLink:
    url: str
    conn: socket.socket | None

    def send(self, data: bytes) -> None:
        conn = self._connection(0.0)
        if conn is None:
            return  # tcpin with no client yet
        try:
            conn.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            self._drop()
            raise LinkClosed(f"{self.url}: the peer closed the connection") from None

    def recv(self, timeout: float | None = 0.0) -> bytes:
        deadline = None if timeout is None else time.monotonic() + timeout
        conn = self._connection(timeout)
        if conn is None:
            return b""
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
        conn.settimeout(remaining if remaining is None or remaining > 0 else 0.0)
        chunks = []
        try:
            while True:
                data = conn.recv(65536)
                if not data:
                    self._drop()
                    if chunks:
                        break
                    raise LinkClosed(f"{self.url}: the peer closed the connection")
                chunks.append(data)
                conn.settimeout(0.0)
        except (BlockingIOError, socket.timeout):
            pass
        except ConnectionResetError:
            self._drop()
            if not chunks:
                raise LinkClosed(f"{self.url}: the peer reset the connection") from None
        return b"".join(chunks)

    def _drop(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


class TcpServerLink(_StreamLink):
    def __init__(self, url: str, bind: tuple[str, int]):
        self.url = url
        self.conn = None
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind(bind)
        except OSError as e:
            self.server.close()
            raise LinkError(f"{url}: cannot listen on {bind[0]}:{bind[1]}: {e.strerror}") from None
        self.server.listen(1)
        self.local_address = self.server.getsockname()

    def _connection(self, timeout: float | None) -> socket.socket | None:
        if self.conn is None:
            sel = selectors.DefaultSelector()
            sel.register(self.server, selectors.EVENT_READ)
            ready = sel.select(timeout)
            sel.close()
            if not ready:
                return None
            self.conn, _ = self.server.accept()
            self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return self.conn

    def close(self) -> None:
        self._drop()
        self.server.close()


class TcpClientLink(_StreamLink):
    def __init__(self, url: str, peer: tuple[str, int], connect_timeout: float):
        self.url = url
        deadline = time.monotonic() + connect_timeout
        while True:
            try:
                self.conn = socket.create_connection(peer, timeout=max(0.05, deadline - time.monotonic()))
                break
            except OSError as e:
                if time.monotonic() >= deadline:
                    raise LinkError(f"{url}: cannot connect to {peer[0]}:{peer[1]}: {e.strerror or e}") from None
                time.sleep(0.05)
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _connection(self, timeout: float | None) -> socket.socket | None:
        if self.conn is None:
            raise LinkClosed(f"{self.url}: the peer closed the connection")
        return self.conn

    def close(self) -> None:
        self._drop()


# ---- serial ------------------------------------------------------------------------------------


class SerialLink:
    def __init__(self, url: str, device: str, baud: int):
        import serial

        self.url = url
        try:
            self.port = serial.Serial(device, baudrate=baud, timeout=0)
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"{url}: cannot open {device}: {e}") from None

    def send(self, data: bytes) -> None:
        self.port.write(data)

    def recv(self, timeout: float | None = 0.0) -> bytes:
        self.port.timeout = timeout
        first = self.port.read(1)
        if not first:
            return b""
        self.port.timeout = 0
        return first + self.port.read(self.port.in_waiting or 0)

    def close(self) -> None:
        self.port.close()


TRANSPORTS = ("inproc", "loopback", "udp", "tcp")  # the MAVLink transports of one process's lockstep pair


def link_pair(transport: str):
    """(vehicle link, stack link) for ``transport``, both in this process."""
    if transport == "inproc":
        return InprocLink.pair()
    if transport == "loopback":
        return LoopbackLink.pair("fmulink")
    if transport == "udp":  # as PX4 SITL: the vehicle sends to the port the stack listens on
        s = open_link("udpin://127.0.0.1:0")
        return open_link(f"udpout://127.0.0.1:{s.local_address[1]}"), s
    if transport == "tcp":
        v = open_link("tcpin://127.0.0.1:0")
        return v, open_link(f"tcpout://127.0.0.1:{v.local_address[1]}")
    raise LinkError(f"unknown transport {transport!r} (transports: {', '.join(TRANSPORTS)})")
