"""Expectations: a run's own verdict, checked on what it recorded (``[[expect]]`` in a scenario).

Each entry is one check with a pass or fail, the measured value, the bound and the time of the worst
violation. Value checks read columns through the expression language of :mod:`cosim.verdicts.expr`; event
checks read the events a MAVLink log holds (mode changes, arming, STATUSTEXT, COMMAND_ACK), which a
layer above supplies as a :class:`Source` (:mod:`bridge.link.flight_log`). A scenario file is data, so no
entry ever executes code.

    [[expect]]                             # a value within bounds over a window
    value = "altitude"                     # an expression (cosim.verdicts.expr) over recorded columns
    response = "settling_time"             # or a step response's metric over the window: rise_time (10 to
    target = 2.0                           # 90 %, s), overshoot (% of the step), settling_time (into
    band = 0.05                            # target +- band x step to stay, s); min/max bound the metric
    min = 4.5                              # at least one of min, max
    max = 5.5
    when = "always"                        # always (default) | eventually | at_end
    during = [10.0, 60.0]                  # s (default: the whole run); by = T is during = [start, T]
    for = 2.0                              # with eventually: inside the bounds for at least 2 s at a stretch
    name = "holds 5 m"                     # default: the check written out

    [[expect]]                             # events (a MAVLink run)
    mode = "LOITER"                        # seen, by the autopilot's own name; never = true: never seen
    armed = true                           # armed (false: disarmed after arming) within the window
    statustext = "Failsafe"                # a STATUSTEXT matching this regular expression
    command_ack = "NAV_TAKEOFF"            # a COMMAND_ACK for this MAV_CMD with result = "ACCEPTED" (default)
    landed = [0.0, 0.0]                    # on the ground (and disarmed, where the log says) at the end
    radius = 1.0                           #   or by = T, touched down within radius m of (north, east)
    crash = "never"                        # never | expected: ground contact faster than speed = 3.0 m/s

    source = "observer"                    # any entry: the one recording it reads (SOURCES). Default: names
                                           # from results.csv, then the stack's MAVLink log; events from
                                           # the stack's log. A firmware flight also has "observer" (a second
                                           # link to the autopilot that no fault cuts) and "firmware" (its
                                           # output lines, as statustext events)

Vocabulary (names an expression may use beside the recorded columns and the log's ``MESSAGE.field``):
``north``, ``east``, ``down`` (the scenario's ``[output] track``, else the vehicle's
LOCAL_POSITION_NED), ``altitude`` (-down), ``speed`` (horizontal), ``climb`` (-d down/dt) and
``path_error`` (horizontal distance to the planned path: the entry's ``path = [[n, e], ...]``, else
the stack's waypoints). All the names of one expression must come from one recording (results.csv,
or one MAVLink message), which gives the samples their times.

Reading is by columns: only the columns some entry needs are read, once, whatever the number of
entries, so a check costs about one read of those columns (``python -m bench expect``).
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from base.clock import to_ns
from base.errors import RecordingError, ScenarioError
from base.tables import TableReader, type_name

from cosim.verdicts import expr as ex
from cosim.verdicts.moments import GROUND_M, FlightWatch, Moment, altitudes_of, parse_moment

WHEN = ("always", "eventually", "at_end")
CRASH = ("never", "expected")
EVENT_KINDS = ("mode", "armed", "statustext", "command_ack")
KINDS = ("value",) + EVENT_KINDS + ("landed", "crash")
VOCABULARY = ("north", "east", "down", "altitude", "speed", "climb", "path_error", "min_separation")
MAX_ENTRIES = 100_000


@dataclass(frozen=True)
class Expectation:
    """One ``[[expect]]`` entry as parsed (see the module doc); ``key`` is ``expect[i]``."""

    key: str
    kind: str
    name: str
    expr: ex.Expr | None = None  # value
    lo: float | None = None
    hi: float | None = None
    when: str = "always"
    window_ns: tuple[int | None, int | None] = (None, None)
    hold_ns: int = 0  # eventually ... for
    target: Any = None  # mode name, armed bool, statustext regex, command name, landed point, crash word
    result: str = "ACCEPTED"  # command_ack
    never: bool = False
    radius: float = 1.0  # landed
    speed: float = 3.0  # crash
    path: tuple[tuple[float, float], ...] | None = None
    system: int | None = None  # an event expectation: one vehicle's (its MAVLink system id), else any vehicle's
    window: tuple[Moment | None, Moment | None] = (None, None)  # a window timed by the flight, resolved when judged
    window_key: str = ""  # the key that wrote the window (during, by, after)
    source: str | None = None  # the one recording it reads (SOURCES), else the first that answers
    response: str | None = None  # value: a step response's metric (RESPONSES) instead of the values' bounds
    band: float = 0.05  # settling_time, oscillations: the band around the target, as a fraction of the step

    def moments(self) -> list[tuple[str, Moment]]:
        """The window's moments timed by the flight, with the key that wrote each."""
        return [(self.window_key, m) for m in self.window if m is not None and m.relative]


@dataclass(frozen=True)
class Verdict:
    """What one expectation found: ``measured`` against ``bound``, ``time_s`` of the worst sample."""

    key: str
    name: str
    kind: str
    passed: bool
    measured: float | str | None
    bound: str
    time_s: float | None
    detail: str = ""
    lo: float | None = None  # a measured number's bounds (a value's min and max, a landing's radius)
    hi: float | None = None
    unit: str | None = None  # the measured number's unit, where its columns declare one (expr.unit_of)

    def as_dict(self) -> dict:
        m = self.measured
        if isinstance(m, float) and not math.isfinite(m):
            m = str(m)
        out = {"name": self.name, "key": self.key, "kind": self.kind, "passed": self.passed, "measured": m,
               "bound": self.bound, "time_s": self.time_s, "detail": self.detail}
        if self.kind in ("value", "landed", "crash"):
            out.update(min=self.lo, max=self.hi, unit=self.unit)
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> "Verdict":
        """The verdict :meth:`as_dict` wrote (summary.json's ``expectations``)."""
        d = dict(d)
        lo, hi = d.pop("min", None), d.pop("max", None)
        return cls(**d, lo=lo, hi=hi)


# -- parsing ---------------------------------------------------------------------------------------------
_KEYS = {"name", "system", "value", "min", "max", "when", "during", "by", "after", "within", "for", "path", "mode",
         "armed", "statustext", "command_ack", "result", "never", "landed", "radius", "crash", "speed", "source",
         "response", "target", "band"}
# a step response's metrics and their units
RESPONSES = {"rise_time": "s", "overshoot": "%", "settling_time": "s", "oscillations": "swings"}
SOURCES = ("results", "stack", "observer", "firmware")  # results.csv, the stack's MAVLink log, a firmware
# flight's observer's log, the firmware's own output lines
SOURCE_NAMES = {"results": "results.csv", "stack": "the stack's log", "observer": "the observer's log",
                "firmware": "the firmware's output"}


def parse(entries: Any, source: str) -> tuple[Expectation, ...]:
    """``[[expect]]`` (an array of tables) into expectations; every error names ``expect[i].KEY``."""
    if not isinstance(entries, list):
        raise ScenarioError(f"{source}: expect: expected an array of tables ([[expect]]), got {type_name(entries)}")
    if len(entries) > MAX_ENTRIES:
        raise ScenarioError(f"{source}: expect: {len(entries)} entries (at most {MAX_ENTRIES})")
    out, names = [], set()
    for i, raw in enumerate(entries):
        e = _entry(TableReader(source, raw, f"expect[{i}]", _KEYS), f"expect[{i}]")
        if e.name in names:
            raise ScenarioError(f"{source}: expect[{i}].name: {e.name!r} names another expectation too")
        names.add(e.name)
        out.append(e)
    return tuple(out)


def _entry(r: TableReader, key: str) -> Expectation:
    kinds = [k for k in ("value",) + EVENT_KINDS + ("landed", "crash") if k in r.table]
    if len(kinds) != 1:
        raise r.error("", f"expected exactly one of {', '.join(KINDS)} (got {', '.join(kinds) or 'none'})")
    kind = kinds[0]
    allowed = {"name", kind, "during", "by", "after", "within", "source"} | {
        "value": {"min", "max", "when", "for", "path", "response", "target", "band"}, "mode": {"never", "system"},
        "armed": {"system"},
        "statustext": {"never", "system"}, "command_ack": {"result", "never", "system"}, "landed": {"radius", "path"},
        "crash": {"speed", "path"}}[kind]
    extra = sorted(set(r.table) - allowed)
    if extra:
        raise r.error(extra[0], f"not a key of a {kind} expectation (its keys: {', '.join(sorted(allowed))})")
    window, moments, wkey = _window(r)
    kw: dict[str, Any] = {"window_ns": window, "window": moments, "window_key": wkey}
    if "source" in r.table:
        kw["source"] = r.get("source", (str,), f"one of {', '.join(SOURCES)}")
        if kw["source"] not in SOURCES:
            raise r.error("source", f"expected one of {', '.join(SOURCES)}, got {kw['source']!r}")
    if "system" in r.table:
        system = r.get("system", (int,), "a MAVLink system id (1..254)")
        if not 1 <= system <= 254:
            raise r.error("system", f"expected a MAVLink system id 1..254, got {system}")
        kw["system"] = system
    number = lambda k, d=None: _number(r, k, d)  # noqa: E731
    if kind == "value":
        kw["expr"] = ex.parse(r.get("value", (str,), "an expression over recorded columns"), f"{r.source}: "
                              f"{r.key('value')}")
        kw["lo"], kw["hi"] = number("min"), number("max")
        if kw["lo"] is None and kw["hi"] is None:
            raise r.error("value", "needs a bound: min, max or both")
        if kw["lo"] is not None and kw["hi"] is not None and kw["lo"] > kw["hi"]:
            raise r.error("min", f"{kw['lo']!r} is above max {kw['hi']!r}")
        when = r.get("when", (str,), "always, eventually or at_end", "always")
        if when not in WHEN:
            raise r.error("when", f"expected one of {', '.join(WHEN)}, got {when!r}")
        kw["when"] = when
        hold = number("for")
        if hold is not None:
            if when != "eventually":
                raise r.error("for", f"a duration goes with when = \"eventually\" (this one is {when!r})")
            if hold < 0:
                raise r.error("for", f"must be >= 0 s, got {hold!r}")
            kw["hold_ns"] = to_ns(hold, r.key("for"))
        kw["path"] = _path(r)
        if "response" in r.table or "target" in r.table or "band" in r.table:
            _response(r, kw, window, moments)
    elif kind == "mode":
        kw["target"] = r.get("mode", (str,), "a mode name (GUIDED, LOITER, OFFBOARD, LAND, RTL, ...)")
        if not kw["target"].strip():
            raise r.error("mode", "expected a mode name, got an empty string")
        kw["never"] = r.get("never", (bool,), "true or false", False)
    elif kind == "armed":
        kw["target"] = r.get("armed", (bool,), "true (armed) or false (disarmed after arming)")
    elif kind == "statustext":
        pattern = r.get("statustext", (str,), "a regular expression")
        try:
            kw["target"] = re.compile(pattern)
        except re.error as err:
            raise r.error("statustext", f"not a regular expression: {err}") from None
        kw["never"] = r.get("never", (bool,), "true or false", False)
    elif kind == "command_ack":
        cmd = r.get("command_ack", (str, int), "a MAV_CMD name (NAV_TAKEOFF) or number")
        kw["target"] = cmd.upper().removeprefix("MAV_CMD_") if isinstance(cmd, str) else cmd
        kw["result"] = r.get("result", (str,), "a MAV_RESULT name (ACCEPTED, DENIED, ...)", "ACCEPTED").upper() \
            .removeprefix("MAV_RESULT_")
        kw["never"] = r.get("never", (bool,), "true or false", False)
    elif kind == "landed":
        point = r.numbers("landed", "a point [north, east] in m")
        if point is None or len(point) != 2:
            raise r.error("landed", f"expected a point [north, east] in m, got {r.table['landed']!r}")
        kw["target"] = point
        kw["radius"] = number("radius", 1.0)
        if not kw["radius"] > 0:
            raise r.error("radius", f"must be > 0 m, got {kw['radius']!r}")
        if window[0] is not None or moments[0] is not None:
            raise r.error(wkey, "a landing is checked at one time: give by = T (default: the end of the run)")
    else:
        word = r.get("crash", (str,), "never or expected")
        if word not in CRASH:
            raise r.error("crash", f"expected one of {', '.join(CRASH)}, got {word!r}")
        kw["target"] = word
        kw["speed"] = number("speed", 3.0)
        if not kw["speed"] > 0:
            raise r.error("speed", f"must be > 0 m/s, got {kw['speed']!r}")
    partial = Expectation(key, kind, "", **kw)
    name = r.get("name", (str,), "a string", None) or _describe(partial)
    return Expectation(key, kind, name, **kw)


def _response(r: TableReader, kw: dict, window, moments) -> None:
    """``response = "rise_time" | "overshoot" | "settling_time" | "oscillations"`` with ``target`` (the step's
    final value) and a window that begins at the step (``during``, ``after``): the metric is measured, and
    min/max bound it."""
    if "response" not in r.table:
        raise r.error("target" if "target" in r.table else "band", "goes with response = rise_time, overshoot, "
                      "settling_time or oscillations")
    kw["response"] = r.get("response", (str,), ", ".join(RESPONSES))
    if kw["response"] not in RESPONSES:
        raise r.error("response", f"expected one of {', '.join(RESPONSES)}, got {kw['response']!r}")
    target = _number(r, "target")
    if target is None:
        raise r.error("response", "needs target = the step's final value")
    kw["target"] = target
    if "band" in r.table:
        kw["band"] = _number(r, "band")
        if not 0 < kw["band"] < 1:
            raise r.error("band", f"a fraction of the step, between 0 and 1, got {kw['band']!r}")
    if kw["when"] != "always" or kw.get("hold_ns"):
        raise r.error("when", "a step response is measured over its window: no when or for")
    if window[0] is None and moments[0] is None:
        raise r.error("response", "needs a window that begins at the step (during = [t0, t1], after = T)")


def _step_response(e: Expectation, tw: np.ndarray, vw: np.ndarray) -> tuple[float, str]:
    """(the metric, a detail) of the step from the window's first value to ``e.target``: rise time 10 % to
    90 % (s), overshoot past the target (% of the step), settling time into the band around the target and
    staying there (s from the window's start); a response that never rises or settles: inf. Oscillations:
    how often the response swings through the target once it has got there, a swing counted when it
    passes from beyond the band on one side to beyond it on the other (the band keeps noise out of the
    count: a damped step swings 0 or 1 times, gains that make it ring, several)."""
    y0 = float(vw[0])
    step = e.target - y0
    if abs(step) < 1e-9 or not np.all(np.isfinite(vw)):
        return math.inf, f"no step: the window starts at the target ({_fmt(y0)})" if abs(step) < 1e-9 else \
            "the signal is not finite in the window"
    s = (vw - y0) / step
    if e.response == "overshoot":
        return max(0.0, float(s.max()) - 1.0) * 100.0, f"peak {_fmt(float(vw[int(np.argmax(s))]))}"
    if e.response == "rise_time":
        lo, hi = np.flatnonzero(s >= 0.1), np.flatnonzero(s >= 0.9)
        if not len(hi):
            return math.inf, f"never 90 % of the way to {_fmt(e.target)} (at most {_fmt(float(s.max()) * 100)} %)"
        return float(tw[hi[0]] - tw[lo[0]]), f"10 % at {_fmt(float(tw[lo[0]]))} s, 90 % at {_fmt(float(tw[hi[0]]))} s"
    if e.response == "oscillations":
        side = np.where(s > 1.0 + e.band, 1, np.where(s < 1.0 - e.band, -1, 0))
        beyond = side[side != 0]  # the sides it was on, in order, the band's inside left out
        reached = np.flatnonzero(beyond > 0)  # it starts below the target (s = 0): the first time above
        if not len(reached):
            swings = 0
        else:
            after = beyond[reached[0]:]
            swings = int(np.count_nonzero(after[1:] != after[:-1]))
        return float(swings), f"{swings} swings through {_fmt(e.target)} +- {_fmt(e.band * 100)} %"
    out = np.flatnonzero(np.abs(s - 1.0) > e.band)
    if len(out) and out[-1] == len(s) - 1:
        return math.inf, f"not within {_fmt(e.band * 100)} % of {_fmt(e.target)} at the window's end"
    settled = float(tw[out[-1] + 1]) if len(out) else float(tw[0])
    return settled - float(tw[0]), f"within {_fmt(e.band * 100)} % of {_fmt(e.target)} from {_fmt(settled)} s"


def _number(r: TableReader, k: str, default=None) -> float | None:
    v = r.get(k, (int, float), "a number", None)
    if v is None:
        return default
    if not math.isfinite(v):
        raise r.error(k, f"must be finite, got {v!r}")
    return float(v)


def _window(r: TableReader) -> tuple[tuple[int | None, int | None], tuple[Moment | None, Moment | None], str]:
    """(the window in ns of the clock, the window's moments if the flight times it, the key that wrote it):
    ``during = [t0, t1]``, ``by = T`` or ``after = T`` (with ``within = D``: until D s after it); each time
    seconds, or a moment (cosim.verdicts.moments: ``"takeoff + 10"``)."""
    given = [k for k in ("during", "by", "after") if k in r.table]
    if len(given) > 1:
        raise r.error(given[1], f"give one of during = [t0, t1], by = T or after = T (within = D), not {given[0]} too")
    if "within" in r.table and "after" not in r.table:
        raise r.error("within", "goes with after = T: the window from T to D s after it")
    if not given:
        return (None, None), (None, None), ""
    key = given[0]
    where = f"{r.source}: {r.key(key)}"
    if key == "by":
        ends = (None, parse_moment(r.table["by"], where))
    elif key == "after":
        start = parse_moment(r.table["after"], where)
        within = _number(r, "within")
        if within is not None and not within > 0:
            raise r.error("within", f"must be > 0 s, got {within!r}")
        ends = (start, None if within is None else Moment(start.anchor, start.offset + within))
    else:
        w = r.table["during"]
        if not isinstance(w, list) or len(w) != 2:
            raise r.error("during", f"expected a window [t0, t1] (seconds, or moments), got {w!r}")
        ends = (parse_moment(w[0], where), parse_moment(w[1], where))
    if not any(m is not None and m.relative for m in ends):  # on the clock: nanoseconds, as before
        t0, t1 = (None if m is None else m.offset for m in ends)
        if t0 is not None and t1 is not None and t0 >= t1:
            raise r.error(key, f"the window [{t0:g}, {t1:g}] s is empty: t0 must be before t1")
        return ((None if t0 is None else to_ns(t0, r.key(key)), None if t1 is None else to_ns(t1, r.key(key))),
                (None, None), key)
    a, b = ends
    if a is not None and b is not None and a.anchor == b.anchor and a.offset >= b.offset:
        raise r.error(key, f"the window [{a.text()}, {b.text()}] is empty: its start must be before its end")
    return (None, None), ends, key


def _path(r: TableReader):
    if "path" not in r.table:
        return None
    p = r.get("path", (list,), "an array of points [[north, east], ...]")
    if len(p) < 1 or not all(isinstance(q, list) and len(q) == 2 and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in q) for q in p):
        raise r.error("path", f"expected an array of points [[north, east], ...], got {p!r}")
    return tuple((float(a), float(b)) for a, b in p)


def _fmt(v: float) -> str:
    return f"{v:g}"


def _window_text(e: Expectation) -> str:
    a, b = e.window
    if (a is not None and a.relative) or (b is not None and b.relative):
        if a is None:
            return f" by {b.text()}"
        if b is None:
            return f" after {a.text()}"
        return f" from {a.text()} to {b.text()}"
    t0, t1 = e.window_ns
    if t0 is None and t1 is None:
        return ""
    if t0 is None:
        return f" by {_fmt(t1 / 1e9)} s"
    return f" during [{_fmt(t0 / 1e9)}, {_fmt(t1 / 1e9)}] s"


def _bound(e: Expectation) -> str:
    if e.kind == "value" and e.response is not None:
        what, unit = f"{e.response.replace('_', ' ')} of {e.expr.text} to {_fmt(e.target)}", RESPONSES[e.response]
        lo, hi = (f"{_fmt(b)} {unit}" if b is not None else None for b in (e.lo, e.hi))
        return f"{lo} <= {what} <= {hi}" if lo and hi else f"{what} >= {lo}" if lo else f"{what} <= {hi}"
    if e.kind == "value":
        if e.lo is not None and e.hi is not None:
            return f"{_fmt(e.lo)} <= {e.expr.text} <= {_fmt(e.hi)}"
        return f"{e.expr.text} >= {_fmt(e.lo)}" if e.lo is not None else f"{e.expr.text} <= {_fmt(e.hi)}"
    if e.kind == "mode":
        return f"mode {e.target} {'never seen' if e.never else 'seen'}"
    if e.kind == "armed":
        return "armed" if e.target else "disarmed after arming"
    if e.kind == "statustext":
        return f"STATUSTEXT /{e.target.pattern}/ {'never seen' if e.never else 'seen'}"
    if e.kind == "command_ack":
        return f"COMMAND_ACK {e.target} {e.result} {'never seen' if e.never else 'seen'}"
    if e.kind == "landed":
        return f"landed within {_fmt(e.radius)} m of ({_fmt(e.target[0])}, {_fmt(e.target[1])})"
    return f"no ground contact above {_fmt(e.speed)} m/s" if e.target == "never" else \
        f"a ground contact above {_fmt(e.speed)} m/s"


def _describe(e: Expectation) -> str:
    head = {"always": "always ", "eventually": "eventually ", "at_end": "at the end "}[e.when] \
        if e.kind == "value" and e.response is None else ""
    hold = f" for {_fmt(e.hold_ns / 1e9)} s" if e.hold_ns else ""
    who = f" (system {e.system})" if e.system is not None else ""
    where = f" (in {SOURCE_NAMES[e.source]})" if e.source else ""
    return head + _bound(e) + who + where + hold + _window_text(e)


# -- what a run recorded -----------------------------------------------------------------------------------
class Source(Protocol):
    """Recorded signals: columns grouped by the samples that give them their times, and events."""

    name: str  # what an expectation's ``source`` calls it (SOURCES)

    def group(self, name: str) -> str | None:
        """The recording that holds column ``name`` (results.csv, a MAVLink message), or None."""

    def unit(self, name: str) -> str | None:
        """Column ``name``'s unit, where the recording declares one, or None."""

    def read(self, group: str, names: Sequence[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The times (s) and the columns ``names`` of ``group``."""

    def events(self, kind: str, system: int | None = None) -> list[tuple[float, Any]] | None:
        """``kind``'s events as (time s, value) in time order (``system``: one MAVLink system's); None if this
        source records none."""

    def problem(self, kind: str, value: Any) -> str | None:
        """Why an event expectation's value (a mode name, a MAV_CMD) cannot occur here, or None."""


class CsvColumns:
    """``results.csv`` as a :class:`Source` (group ``results.csv``); columns read once, on first need.

    Before the run (``columns`` given) it only answers which names exist."""

    GROUP = "results.csv"
    name = "results"

    def __init__(self, path: str | Path, columns: Sequence[str] | None = None, units: Mapping[str, str] | None = None):
        self.path = Path(path)
        self.units = dict(units or {})  # column -> its declared unit (summary.json's "units")
        self._header = list(columns) if columns is not None else None
        self._cache: dict[str, np.ndarray] = {}
        self._t: np.ndarray | None = None

    @property
    def header(self) -> list[str]:
        if self._header is None:
            try:
                with self.path.open() as f:
                    line = f.readline()
            except OSError as e:
                raise RecordingError(f"{self.path}: cannot read: {e.strerror}") from None
            names = [c.strip().strip('"') for c in line.rstrip("\n").split(",")]
            if not line or names[0] != "time":
                raise RecordingError(f"{self.path}: not a results.csv (its first column is not \"time\")")
            self._header = names[1:]
        return self._header

    def group(self, name: str) -> str | None:
        return self.GROUP if name in self.header else None

    def unit(self, name: str) -> str | None:
        return self.units.get(name)

    def read(self, group: str, names: Sequence[str]):
        want = [n for n in dict.fromkeys(names) if n not in self._cache]
        if want or self._t is None:
            self._load(want)
        return self._t, {n: self._cache[n] for n in names}

    def _load(self, names: list[str]) -> None:
        index = {n: i + 1 for i, n in enumerate(self.header)}
        cols = [0] + [index[n] for n in names]
        rows = _count_rows(self.path)
        data = np.empty((len(cols), rows))
        if rows:
            chunk = 1 << 13  # rows a block: the parse buffer stays small beside the columns
            try:
                with self.path.open() as f:
                    f.readline()
                    done = 0
                    while done < rows:
                        block = np.loadtxt(f, delimiter=",", usecols=cols, max_rows=min(chunk, rows - done),
                                           ndmin=2, dtype=float)
                        if len(block) == 0:
                            break
                        data[:, done:done + len(block)] = block.T
                        done += len(block)
            except (ValueError, OSError) as e:
                raise RecordingError(f"{self.path}: cannot read the recorded columns: {e}") from None
            data = data[:, :done]
        self._t = data[0]
        for n, col in zip(names, data[1:]):
            self._cache[n] = col

    @property
    def bytes_read(self) -> int:
        """The bytes of the columns read so far (the time column and each one asked for)."""
        return 0 if self._t is None else (len(self._cache) + 1) * len(self._t) * 8

    def events(self, kind: str, system: int | None = None):
        return None

    def problem(self, kind: str, value: Any) -> str | None:
        return None


def _count_rows(path: Path) -> int:
    n = 0
    try:
        with path.open("rb") as f:
            while block := f.read(1 << 20):
                n += block.count(b"\n")
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e.strerror}") from None
    return max(n - 1, 0)


@dataclass(frozen=True)
class Vocabulary:
    """Where the vocabulary's names come from in one run: the position (north, east, down columns), an
    optional horizontal velocity (north, east) and the planned path (north, east points)."""

    position: tuple[str, str, str] | None = None
    velocity: tuple[str, str] | None = None
    path: tuple[tuple[float, float], ...] | None = None
    fleet: tuple[tuple[str, str], ...] | None = None  # each vehicle's (north, east) columns: min_separation


def _vocabulary_tree(name: str, voc: Vocabulary, path) -> tuple | None:
    if name == "min_separation":  # the closest two vehicles of a fleet, at each sample
        if not voc.fleet or len(voc.fleet) < 2:
            return None
        gaps = tuple(("call", "hypot", (("-", ("name", a[0]), ("name", b[0])), ("-", ("name", a[1]), ("name", b[1]))))
                     for i, a in enumerate(voc.fleet) for b in voc.fleet[i + 1:])
        return gaps[0] if len(gaps) == 1 else ("call", "min", gaps)
    if voc.position is None:
        return None
    n, e, d = (("name", c) for c in voc.position)
    if name in ("north", "east", "down"):
        return {"north": n, "east": e, "down": d}[name]
    if name == "altitude":
        return ("neg", d)
    if name == "climb":
        return ("neg", ("call", "rate", (d,)))
    if name == "speed":
        if voc.velocity is not None:
            return ("call", "hypot", tuple(("name", c) for c in voc.velocity))
        return ("call", "hypot", (("call", "rate", (n,)), ("call", "rate", (e,))))
    if name == "path_error" and path:
        return ("path", path, n, e)
    return None


class Recording:
    """The sources of one run and its vocabulary: resolves an expression's names to one group."""

    def __init__(self, sources: Sequence[Source], vocabulary: Vocabulary = Vocabulary(), start_ns: int = 0,
                 stop_ns: int | None = None, named: Mapping[str, float] | None = None,
                 mission: tuple[Sequence, float] = ((), 1.0), refused: Mapping[str, str] | None = None):
        self.sources, self.vocabulary = list(sources), vocabulary
        self.start_ns, self.stop_ns = start_ns, stop_ns
        self.named = dict(named or {})  # the named events' times (the run's [stack] events, when they fired)
        self.mission = mission  # the mission's waypoints and acceptance radius (waypoint N)
        self.refused = dict(refused or {})  # named events the autopilot did not take: why

    def flight(self, altitudes: Sequence[float] = ()) -> FlightWatch:
        """The flight events this recording shows (cosim.verdicts.moments), found as the stack finds them:
        the MAVLink log's arming, modes and LOCAL_POSITION_NED in time order (else the recorded track)."""
        watch = FlightWatch(*self.mission, altitudes)
        log = next((s for s in self.sources if getattr(s, "position", None) and s.group(s.position[0])), None)
        samples: list[tuple[float, int, Any]] = []
        if log is not None:
            t, cols = log.read(log.group(log.position[0]), list(log.position))
        elif self.vocabulary.position is not None and any(s.group(self.vocabulary.position[0]) for s in self.sources):
            src = next(s for s in self.sources if s.group(self.vocabulary.position[0]))
            t, cols = src.read(src.group(self.vocabulary.position[0]), list(self.vocabulary.position))
            log = src
        if log is not None:
            n, e, d = (cols[c] for c in (log.position if getattr(log, "position", None) else self.vocabulary.position))
            samples += [(float(t[i]), 2, (float(n[i]), float(e[i]), -float(d[i]))) for i in range(len(t))]
        for kind, order in (("armed", 0), ("mode", 1)):
            for tt, v in self.events(kind) or ():
                samples.append((tt, order, v))
        samples.sort(key=lambda x: (x[0], x[1]))
        for tt, order, v in samples:
            if order == 0:
                watch.armed(tt, v)
            elif order == 1:
                watch.mode(tt, v)
            else:
                watch.position(tt, *v)
        for name, tt in self.named.items():
            watch.fired(name, tt)
        return watch

    def resolve(self, e: Expectation) -> tuple[Source, str, tuple, list[str]]:
        """(source, group, tree with the vocabulary expanded, column names) for a value expectation."""
        tree = self._expand(e.expr.tree, e)
        names = sorted(ex.names_of(tree))
        homes = {}
        sources = self.of(e)
        for name in names:
            for s in sources:
                g = s.group(name)
                if g is not None:
                    homes[name] = (s, g)
                    break
            else:
                why = [w for s in sources if (w := getattr(s, "missing", lambda n: None)(name))]
                raise ScenarioError(f"{e.key}.value: {e.expr.text!r}: " + (why[0] if why else
                                    f"no column {name!r} in this run's {e.source} recording" if e.source else
                                    f"no column {name!r} in this run (" + self._known() + ")"))
        groups = {(id(s), g) for s, g in homes.values()}
        if len(groups) > 1:
            raise ScenarioError(f"{e.key}.value: {e.expr.text!r} mixes recordings sampled at other times ("
                                + ", ".join(f"{n} from {g}" for n, (_, g) in homes.items())
                                + "): write one expectation per recording")
        if not homes:  # a constant
            s, g = sources[0], CsvColumns.GROUP
            return s, g, tree, []
        s, g = next(iter(homes.values()))
        return s, g, tree, names

    def _known(self) -> str:
        cols = [c for s in self.sources if isinstance(s, CsvColumns) for c in s.header]
        shown = ", ".join(cols[:12]) + (", ..." if len(cols) > 12 else "")
        voc = ", ".join(VOCABULARY) if self.vocabulary.position is not None else \
            "no vocabulary: the run has no [output] track and no MAVLink position"
        return f"results.csv: {shown or 'none'}; vocabulary: {voc}" + (
            "; any MESSAGE.field of the MAVLink log" if len(self.sources) > 1 else "")

    def _expand(self, tree: tuple, e: Expectation) -> tuple:
        if tree[0] == "name":
            name = tree[1]
            if name in VOCABULARY and not any(s.group(name) for s in self.sources):
                v = _vocabulary_tree(name, self.vocabulary, e.path or self.vocabulary.path)
                if v is None:
                    why = ("no planned path (give path = [[north, east], ...])" if name == "path_error"
                           and self.vocabulary.position is not None
                           else "a fleet of two vehicles or more ([fleet])" if name == "min_separation"
                           else "no position in this run ([output] track, or a MAVLink vehicle's LOCAL_POSITION_NED)")
                    raise ScenarioError(f"{e.key}.value: {e.expr.text!r}: {name} needs {why}")
                return v
            return tree
        if tree[0] == "num":
            return tree
        if tree[0] == "call":
            return ("call", tree[1], tuple(self._expand(a, e) for a in tree[2]))
        return (tree[0],) + tuple(self._expand(a, e) for a in tree[1:])

    def of(self, e: Expectation) -> list:
        """The sources ``e`` reads: the one its ``source`` names, else all, in order (results.csv, the stack's
        log, the observer's, the firmware's lines)."""
        if e.source is None:
            return self.sources
        named = [s for s in self.sources if getattr(s, "name", None) == e.source]
        if not named:
            have = ", ".join(getattr(s, "name", "?") for s in self.sources)
            raise ScenarioError(f"{e.key}.source: this run records no {e.source} log (it has: {have}; a firmware "
                                "flight has an observer's log and the firmware's lines)")
        return named

    def events(self, kind: str, key: str | None = None, system: int | None = None,
               source: str | None = None) -> list[tuple[float, Any]] | None:
        """``kind``'s events (``system``: one vehicle's) from the first source that records them (``source``:
        from that one); none: None, or with ``key`` (an expectation that needs them) an error naming it."""
        for s in self.sources:
            if source is not None and getattr(s, "name", None) != source:
                continue
            ev = s.events(kind, system)
            if ev is not None:
                return ev
        if key is None:
            return None
        raise ScenarioError(f"{key}: a {kind} expectation reads the MAVLink log, which this run does not record "
                            "(run it over MAVLink: a transport other than direct)")

    def check(self, expectations: Sequence[Expectation], source: str) -> None:
        """Every expectation can be evaluated on this run (before it flies): names, windows, event kinds."""
        stop = self.stop_ns
        for e in expectations:
            try:
                which = e.window_key or "during"
                for t in e.window_ns:
                    if t is not None and (t < self.start_ns or (stop is not None and t > stop)):
                        raise ScenarioError(f"{e.key}.{which}: {t / 1e9:g} s is outside the run "
                                            f"[{self.start_ns / 1e9:g}, {(stop or 0) / 1e9:g}] s")
                if e.kind == "value":
                    self.resolve(e)
                elif e.kind in EVENT_KINDS:
                    self.events_problem(e)
                else:
                    self._position(e)
            except ScenarioError as err:
                raise ScenarioError(f"{source}: {err}") from None

    def events_problem(self, e: Expectation) -> None:
        for s in self.of(e):
            if hasattr(s, "event_kinds") and e.kind in s.event_kinds:
                why = s.problem(e.kind, e.target if e.kind != "command_ack" else (e.target, e.result))
                if why:
                    raise ScenarioError(f"{e.key}.{e.kind}: {why}")
                return
        if e.source is not None:
            raise ScenarioError(f"{e.key}.source: the {e.source} recording has no {e.kind} events")
        raise ScenarioError(f"{e.key}: a {e.kind} expectation reads the MAVLink log, which this run does not "
                            "record (run it over MAVLink: a transport other than direct)")

    def _position(self, e: Expectation):
        voc = self.vocabulary
        if voc.position is None:
            raise ScenarioError(f"{e.key}.{e.kind}: needs the vehicle's position ([output] track, or a MAVLink "
                                "vehicle's LOCAL_POSITION_NED)")
        return self.resolve(_position_probe(e, self))


# -- evaluation ----------------------------------------------------------------------------------------
def evaluate(expectations: Sequence[Expectation], rec: Recording) -> list[Verdict]:
    """Every expectation's verdict; the columns of each recording are read once for all of them."""
    plans = {}
    need: dict[tuple[int, str], tuple[Source, set[str]]] = {}
    for e in expectations:
        if e.kind == "value" or e.kind in ("landed", "crash"):
            probe = e if e.kind == "value" else _position_probe(e, rec)
            s, g, tree, names = rec.resolve(probe)
            plans[e.key] = (s, g, tree, names)
            need.setdefault((id(s), g), (s, set()))[1].update(names)
    data = {}
    for (sid, g), (s, names) in need.items():
        data[(sid, g)] = s.read(g, sorted(names))
    timed = [e for e in expectations if e.moments()]
    flight = rec.flight(altitudes_of(m for e in timed for _, m in e.moments())) if timed else None
    out = []
    for e in expectations:
        if e.moments():  # a window timed by the flight: on the clock once its events have happened
            e, unopened = _resolved(e, flight, rec.refused)
            if unopened is not None:
                out.append(unopened)
                continue
        if e.kind in EVENT_KINDS:
            out.append(_event(e, rec.events(e.kind, e.key, e.system, e.source)))
            continue
        s, g, tree, names = plans[e.key]
        t, cols = data[(id(s), g)]
        unit = getattr(s, "unit", lambda n: None)
        if e.kind == "value":
            v = _value(e, t, ex.Expr(e.expr.text, tree, frozenset(ex.names_of(tree))).evaluate(cols, t))
            if e.response is not None:
                out.append(replace(v, lo=e.lo, hi=e.hi, unit=RESPONSES[e.response]))
            elif e.hold_ns and v.detail.startswith("inside for"):  # measured: the longest stretch inside, s
                out.append(replace(v, lo=e.hold_ns / 1e9, hi=None, unit="s"))
            else:
                out.append(replace(v, lo=e.lo, hi=e.hi, unit=ex.unit_of(tree, {n: unit(n) for n in names})))
        else:
            along = ex.unit_of(tree, {n: unit(n) for n in names})  # the position's unit (m)
            out.append(replace(_landed(e, t, cols, rec.vocabulary, rec.events("armed")), hi=e.radius, unit=along)
                       if e.kind == "landed" else replace(_crash(e, t, cols, rec.vocabulary), hi=e.speed,
                                                           unit=f"{along}/s" if along else None))
    return out


def recording(scenario, csv: str | Path, columns: Sequence[str] | None = None,
              sources: Sequence[Source] = (), units: Mapping[str, str] | None = None) -> Recording:
    """The recording of a run of ``scenario``: its results.csv (``columns`` before the run: only names
    are known then), then ``sources`` (a MAVLink log), with the vocabulary's position from the
    scenario's ``[output] track``, else from the first source that names one (``position``,
    ``velocity`` and ``path`` attributes)."""
    if units is None and columns is None:  # a finished run: its summary says its columns' units
        try:
            units = json.loads((Path(csv).parent / "summary.json").read_text()).get("units")
        except (OSError, ValueError, AttributeError):
            units = None
    srcs: list[Source] = [CsvColumns(csv, columns, units), *sources]
    position = velocity = path = None
    if scenario.track is not None and len(scenario.track) == 3:  # a plane's track has no altitude: the log's has
        position = tuple(scenario.track)
    for s in sources:
        if position is None and getattr(s, "position", None):
            position, velocity = tuple(s.position), getattr(s, "velocity", None)
        path = path or getattr(s, "path", None)
    sim = scenario.simulation
    fleet = tuple(tuple(tr[:2]) for tr in scenario.tracks) if getattr(scenario, "tracks", None) else None
    named = next((s.named for s in sources if getattr(s, "named", None)), None)
    mission = next((s.mission for s in sources if getattr(s, "mission", None)), ((), 1.0))
    refused = next((s.refused for s in sources if getattr(s, "refused", None)), None)
    return Recording(srcs, Vocabulary(position, velocity, path, fleet), sim.start_ns, sim.stop_ns, named, mission,
                     refused)


def check_folder(scenario, folder: str | Path, sources: Sequence[Source] = ()) -> list[Verdict]:
    """The verdicts of ``scenario``'s expectations on the finished run in ``folder`` (its results.csv and
    ``sources``), each first checked to be one the run can answer."""
    rec = recording(scenario, Path(folder) / "results.csv", None, sources)
    rec.check(scenario.expect, scenario.source)
    return evaluate(scenario.expect, rec)


def _resolved(e: Expectation, flight: FlightWatch, refused: Mapping[str, str] = {}) -> tuple[Expectation, Verdict | None]:
    """``e`` with its window on the clock, from the flight's events; or, when one never happened (the vehicle
    never took off, waypoint 5 of 4, a fault that never fired) or the autopilot refused the fault that opens
    it, the failed verdict saying so: a window that never opened passes nothing."""
    ends = []
    for m in e.window:
        if m is None:
            ends.append(None)
            continue
        if m.anchor in refused:
            return e, Verdict(e.key, e.name, e.kind, False, None, _bound(e), None,
                              f"the fault {m.anchor} was not taken: {refused[m.anchor]}")
        t = flight.when(m)
        if t is None:
            return e, Verdict(e.key, e.name, e.kind, False, None, _bound(e), None,
                              f"the window never opened: {m.anchor} never happened")
        ends.append(round(t * 1e9))
    from dataclasses import replace

    return replace(e, window_ns=tuple(ends)), None


def _position_probe(e: Expectation, rec: Recording) -> Expectation:
    return Expectation(e.key, "value", e.name, ex.parse(" + ".join(rec.vocabulary.position), e.key), source=e.source)


def _window_slice(e: Expectation, t: np.ndarray) -> slice:
    """The samples inside the expectation's window (``t`` is sorted: a slice, so no copies)."""
    t0, t1 = e.window_ns
    a = 0 if t0 is None else int(np.searchsorted(t, t0 / 1e9 - 1e-12, side="left"))
    b = len(t) if t1 is None else int(np.searchsorted(t, t1 / 1e9 + 1e-12, side="right"))
    return slice(a, max(a, b))


def _value(e: Expectation, t: np.ndarray, v: np.ndarray) -> Verdict:
    bound = _bound(e)
    w = _window_slice(e, t)
    tw, vw = t[w], v[w]
    if not len(vw):
        return Verdict(e.key, e.name, e.kind, False, None, bound, None, "no sample in the window")
    if e.response is not None:
        x, detail = _step_response(e, tw, vw)
        return Verdict(e.key, e.name, e.kind, math.isfinite(x) and _inside(x, e), x, bound, float(tw[0]), detail)
    if e.when == "at_end":
        x = float(vw[-1])
        return Verdict(e.key, e.name, e.kind, _inside(x, e), x, bound, float(tw[-1]))
    # excess > 0 outside the bounds (NaN counts as outside: +inf), <= 0 inside; computed in place
    if e.lo is not None:
        excess = e.lo - vw
        if e.hi is not None:
            np.maximum(excess, vw - e.hi, out=excess)
    else:
        excess = vw - e.hi
    excess[np.isnan(excess)] = np.inf
    if e.when == "always":
        i = int(np.argmax(excess))
        x = float(vw[i])
        ok = bool(excess[i] <= 0)
        return Verdict(e.key, e.name, e.kind, ok, x, bound, float(tw[i]),
                       "" if ok else f"outside from {_fmt(float(tw[np.argmax(excess > 0)]))} s")
    inside = excess <= 0  # eventually (for hold)
    if e.hold_ns == 0:
        if inside.any():
            i = int(np.argmax(inside))
            return Verdict(e.key, e.name, e.kind, True, float(vw[i]), bound, float(tw[i]))
    else:
        best, best_at = 0.0, None
        hold = e.hold_ns / 1e9
        # stretches of consecutive inside samples: [first, last] times
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.view(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            length = float(tw[b - 1] - tw[a])
            if length >= hold - 1e-9:
                return Verdict(e.key, e.name, e.kind, True, length, bound, float(tw[a]),
                               f"inside for {_fmt(length)} s from {_fmt(float(tw[a]))} s")
            if length >= best:
                best, best_at = length, float(tw[a])
        if best_at is not None:
            return Verdict(e.key, e.name, e.kind, False, best, bound, best_at,
                           f"inside for {_fmt(best)} s at most (from {_fmt(best_at)} s), {_fmt(hold)} s needed")
    i = int(np.argmin(excess))
    return Verdict(e.key, e.name, e.kind, False, float(vw[i]), bound, float(tw[i]), "never inside the bounds "
                   "(the closest sample given)")


def _inside(x: float, e: Expectation) -> bool:
    return (e.lo is None or x >= e.lo) and (e.hi is None or x <= e.hi) and not math.isnan(x)


def _event(e: Expectation, events: list[tuple[float, Any]]) -> Verdict:
    bound = _bound(e)
    t0, t1 = e.window_ns
    lo = -math.inf if t0 is None else t0 / 1e9 - 1e-9
    hi = math.inf if t1 is None else t1 / 1e9 + 1e-9
    if e.kind == "armed":
        arms = [t for t, a in events if a]
        first_arm = arms[0] if arms else None
        if e.target:
            hit = [t for t, a in events if a and lo <= t <= hi]
            return (Verdict(e.key, e.name, e.kind, True, "armed", bound, hit[0]) if hit else
                    Verdict(e.key, e.name, e.kind, False, "armed" if first_arm is not None else "never armed", bound,
                            first_arm, "" if first_arm is None else f"first armed at {_fmt(first_arm)} s"))
        if first_arm is None:
            return Verdict(e.key, e.name, e.kind, False, "never armed", bound, None)
        hit = [t for t, a in events if not a and t > first_arm and lo <= t <= hi]
        later = [t for t, a in events if not a and t > first_arm]
        return (Verdict(e.key, e.name, e.kind, True, "disarmed", bound, hit[0]) if hit else
                Verdict(e.key, e.name, e.kind, False, "disarmed" if later else "still armed", bound,
                        later[0] if later else None, f"disarmed at {_fmt(later[0])} s" if later else ""))
    if e.kind == "mode":
        match = lambda v: v.upper() == e.target.upper()  # noqa: E731
    elif e.kind == "statustext":
        match = lambda v: e.target.search(v) is not None  # noqa: E731
    else:
        match = lambda v: (v[0] == e.target or (isinstance(e.target, int) and v[2] == e.target)) \
            and v[1] == e.result  # noqa: E731
    hits = [(t, v) for t, v in events if lo <= t <= hi and match(v)]
    shown = lambda v: v if isinstance(v, str) else f"{v[0]} {v[1]}"  # noqa: E731
    if e.never:
        if hits:
            return Verdict(e.key, e.name, e.kind, False, shown(hits[0][1]), bound, hits[0][0])
        return Verdict(e.key, e.name, e.kind, True, None, bound, None)
    if hits:
        return Verdict(e.key, e.name, e.kind, True, shown(hits[0][1]), bound, hits[0][0])
    seen = [shown(v) for t, v in events if lo <= t <= hi]
    if e.kind == "mode":
        seen = list(dict.fromkeys(seen))
    return Verdict(e.key, e.name, e.kind, False, None, bound, None,
                   "seen instead: " + ", ".join(seen[:8]) + (" ..." if len(seen) > 8 else "") if seen else
                   "nothing of the kind in the window")


def _landed(e: Expectation, t, cols, voc: Vocabulary, armed) -> Verdict:
    """On the ground at the end (or by T), disarmed where the log says, and touched down within the
    radius: the distance is measured where the final stretch on the ground began (a vehicle model
    that knows no ground may drift after it)."""
    bound = _bound(e)
    n, east, d = (cols[c] for c in voc.position)
    end = len(t) if e.window_ns[1] is None else int(np.searchsorted(t, e.window_ns[1] / 1e9 + 1e-12, side="right"))
    if end == 0:
        return Verdict(e.key, e.name, e.kind, False, None, bound, None, "no sample by then")
    i = end - 1
    up = np.flatnonzero(-d[:end] > GROUND_M)
    touch = int(up[-1]) + 1 if len(up) else 0  # the first sample of the last stretch on the ground
    problems = []
    if touch > i:
        problems.append(f"{_fmt(float(-d[i]))} m up")
        touch = i
    dist = float(math.hypot(n[touch] - e.target[0], east[touch] - e.target[1]))
    if armed is not None:
        state = [a for ta, a in armed if ta <= t[i] + 1e-9]
        if state and state[-1]:
            problems.append("still armed")
    if dist > e.radius:
        problems.append(f"touched down {_fmt(dist)} m from the point")
    return Verdict(e.key, e.name, e.kind, not problems, dist, bound, float(t[touch]), ", ".join(problems))


def _crash(e: Expectation, t, cols, voc: Vocabulary) -> Verdict:
    bound = _bound(e)
    d = cols[voc.position[2]]
    descent = ex.rate_of(d, t)  # down positive
    ground = -d <= GROUND_M
    touch = np.flatnonzero(ground[1:] & ~ground[:-1]) + 1
    worst, worst_t = 0.0, None
    for i in touch:  # the fastest descent over the 0.1 s before each touchdown
        j = np.searchsorted(t, t[i] - 0.1)
        s = float(np.max(descent[j:i + 1]))
        if s > worst:
            worst, worst_t = s, float(t[i])
    crashed = worst > e.speed
    ok = not crashed if e.target == "never" else crashed
    return Verdict(e.key, e.name, e.kind, ok, worst, bound, worst_t,
                   f"{len(touch)} ground contact{'s' if len(touch) != 1 else ''}")


# -- reports -----------------------------------------------------------------------------------------------
def table(verdicts: Sequence[Verdict]) -> str:
    """The verdicts as a table for a terminal (one line each)."""
    lines = []
    for v in verdicts:
        m = v.measured
        shown = "-" if m is None else (f"{m:.6g}" if isinstance(m, float) else str(m))
        at = "" if v.time_s is None else f" at {v.time_s:g} s"
        lines.append(f"{'PASS' if v.passed else 'FAIL'}  {v.name}: {shown}{at}" + (f" ({v.detail})" if v.detail else ""))
    failed = sum(not v.passed for v in verdicts)
    lines.append(f"expectations: {len(verdicts) - failed} passed, {failed} failed")
    return "\n".join(lines)


def junit(verdicts: Sequence[Verdict], scenario: str, path: str | Path, time_s: float = 0.0,
          error: str | None = None) -> Path:
    """JUnit XML (one testcase per expectation, classname ``fmulink.SCENARIO``) as pytest and CI servers read
    it; a run that ended in an error adds a testcase ``run`` with that error."""
    failures = sum(not v.passed for v in verdicts)
    suites = ET.Element("testsuites")
    suite = ET.SubElement(suites, "testsuite", name=f"fmulink.{scenario}", tests=str(len(verdicts) + bool(error)),
                          failures=str(failures), errors=str(int(bool(error))), skipped="0", time=f"{time_s:.3f}")
    if error:
        case = ET.SubElement(suite, "testcase", classname=f"fmulink.{scenario}", name="run", time=f"{time_s:.3f}")
        ET.SubElement(case, "error", message=error[:2000]).text = error
    for v in verdicts:
        case = ET.SubElement(suite, "testcase", classname=f"fmulink.{scenario}", name=v.name, time="0")
        if not v.passed:
            msg = failure_message(v.bound, v.measured, v.time_s)
            ET.SubElement(case, "failure", message=msg, type="expectation").text = msg + (
                f" ({v.detail})" if v.detail else "")
    return write_junit(suites, path)


def failure_message(bound: str, measured, time_s: float | None) -> str:
    """A failed expectation in one line, as JUnit's failure message."""
    shown = "-" if measured is None else (f"{measured:.6g}" if isinstance(measured, float) else str(measured))
    return f"{bound}: measured {shown}" + ("" if time_s is None else f" at {time_s:g} s")


def write_junit(suites: ET.Element, path: str | Path) -> Path:
    """Write a JUnit ``<testsuites>`` tree to ``path`` (a :class:`RecordingError` if it cannot)."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        ET.ElementTree(suites).write(p, encoding="utf-8", xml_declaration=True)
    except OSError as e:
        raise RecordingError(f"{p}: cannot write the JUnit report: {e.strerror}") from None
    return p


def spread(runs: Sequence[Sequence[Mapping[str, Any]]], seeds: Sequence[int]) -> list[dict]:
    """Over a campaign's runs (each its ``"expectations"`` list, in the same order, and its seed): per
    expectation, how many seeds passed, which failed, and the distribution of the measured values
    (min, median = p50, mean, 95th percentile, max) where they are numbers."""
    out = []
    if not runs:
        return out
    for i, first in enumerate(runs[0]):
        rows = [(seed, r[i]) for seed, r in zip(seeds, runs) if i < len(r) and r[i]["name"] == first["name"]]
        values = np.array([v["measured"] for _, v in rows if isinstance(v["measured"], (int, float))
                           and not isinstance(v["measured"], bool)], dtype=float)
        entry = {"name": first["name"], "runs": len(rows), "passed": sum(v["passed"] for _, v in rows),
                 "failed_seeds": [seed for seed, v in rows if not v["passed"]]}
        if len(values):
            entry.update(min=float(values.min()), median=float(np.median(values)), mean=float(values.mean()),
                         p50=float(np.percentile(values, 50)), p95=float(np.percentile(values, 95)),
                         max=float(values.max()))
        out.append(entry)
    return out
