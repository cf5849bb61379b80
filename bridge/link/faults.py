"""Fault injection on a link: frames lost, duplicated, reordered, corrupted or delayed, seeded.

``--link-faults loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01,delay_ms=5`` wraps what a side sends in
a :class:`FaultyLink`; the channel above drops corrupted frames by their CRC and the lockstep
protocol re-requests lost ones, so a faulty run still records the same results.
"""

from __future__ import annotations

import math
import random
import time
from collections import deque
from dataclasses import dataclass

from base.errors import LinkError

from bridge.link.transports import Link

FAULT_KEYS = ("loss", "dup", "reorder", "corrupt", "delay_ms")


@dataclass(frozen=True)
class Faults:
    """What a :class:`FaultyLink` does to each frame sent: drop it (``loss``), send it twice (``dup``),
    hold it back until after the next frame (``reorder``), flip one bit (``corrupt``), each with the
    given probability; deliver every frame ``delay_ms`` late."""

    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "Faults":
        """``loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01,delay_ms=5``"""
        kw = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            key, eq, value = part.partition("=")
            if key not in FAULT_KEYS or not eq:
                raise LinkError(f"--link-faults: {part!r}: expected KEY=VALUE with KEY one of {', '.join(FAULT_KEYS)}")
            try:
                v = float(value)
            except ValueError:
                raise LinkError(f"--link-faults: {key}: not a number: {value!r}") from None
            limit = math.inf if key == "delay_ms" else 1.0
            if not 0.0 <= v <= limit or not math.isfinite(v):
                raise LinkError(f"--link-faults: {key} must be in [0, {'inf' if key == 'delay_ms' else 1}], got {v}")
            kw[key] = v
        return cls(**kw)

    @property
    def any(self) -> bool:
        return any(getattr(self, k) for k in FAULT_KEYS)


class FaultyLink:
    """Wraps a link and injects :class:`Faults` into what it sends, drawn from ``random.Random(seed)``;
    ``counts`` says what was done."""

    def __init__(self, inner: Link, faults: Faults, seed: int = 0):
        self.inner, self.faults, self.url = inner, faults, inner.url
        self.framed = getattr(inner, "framed", False)
        self.rng = random.Random(seed)
        self.counts = {k: 0 for k in ("sent", "lost", "duplicated", "reordered", "corrupted")}
        self._held: bytes | None = None
        self._delayed: deque[tuple[float, bytes]] = deque()

    def _emit(self, data: bytes) -> None:
        if self.faults.delay_ms > 0:
            self._delayed.append((time.monotonic() + self.faults.delay_ms / 1000, data))
            self._flush()
        else:
            self.inner.send(data)

    def _flush(self) -> None:
        now = time.monotonic()
        while self._delayed and self._delayed[0][0] <= now:
            self.inner.send(self._delayed.popleft()[1])

    def send(self, data: bytes) -> None:
        f, rng = self.faults, self.rng
        self.counts["sent"] += 1
        if rng.random() < f.loss:
            self.counts["lost"] += 1
            return
        if rng.random() < f.corrupt:
            b = bytearray(data)
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
            data = bytes(b)
            self.counts["corrupted"] += 1
        copies = 2 if rng.random() < f.dup else 1
        self.counts["duplicated"] += copies - 1
        if self._held is None and rng.random() < f.reorder:
            self._held = data  # goes out after the next frame
            self.counts["reordered"] += 1
            if copies == 2:
                self._emit(data)
            return
        for _ in range(copies):
            self._emit(data)
        if self._held is not None:
            held, self._held = self._held, None
            self._emit(held)

    def recv(self, timeout: float | None = 0.0) -> bytes:
        if self._delayed:
            wait = max(0.0, self._delayed[0][0] - time.monotonic())
            data = self.inner.recv(min(wait, timeout) if timeout is not None else wait)
            self._flush()
            if data or timeout == 0:
                return data
            return self.inner.recv(max(0.0, (timeout or 0) - wait) if timeout is not None else None)
        if self._held is not None and timeout != 0:
            # a held frame must not wait forever for a successor: release it when the sender idles
            data = self.inner.recv(min(timeout, 0.002) if timeout is not None else 0.002)
            if not data:
                held, self._held = self._held, None
                self._emit(held)
                return self.inner.recv(timeout)
            return data
        return self.inner.recv(timeout)

    def close(self) -> None:
        self._delayed.clear()
        self.inner.close()
