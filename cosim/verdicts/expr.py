"""A small arithmetic language over recorded columns, for expectations (``value = "hypot(px - 10, py)"``).

A scenario file is data from others, so an expression is parsed here, never handed to ``eval``:
numbers, names (``px``, ``uav.px``, ``LOCAL_POSITION_NED.z``: letters, digits, ``_`` and dots),
``+ - * /``, ``^`` (or ``**``, right-associative, binding tighter than a unary minus as in
mathematics: ``-x^2`` is ``-(x^2)``), parentheses, ``pi``, and the functions of :data:`FUNCTIONS`.
An expression is evaluated on whole columns at once (numpy arrays), so its cost is a few array
operations per node whatever the number of rows.

    e = parse("hypot(px - 10, py)", where="expect[0].value")
    e.names                      # {'px', 'py'}
    e.evaluate({"px": px, "py": py}, t)   # an array the length of t

``rate(x)`` is the derivative in time (differences over the samples' times, the first sample's rate
is the second's); ``wrap(a)`` wraps an angle to (-pi, pi]; ``deg`` and ``rad`` convert angles.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from base.errors import ScenarioError


def rate_of(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    if len(t) < 2:
        return np.zeros_like(x, dtype=float)
    dt = np.diff(t)
    d = np.divide(np.diff(x), dt, out=np.zeros(len(dt)), where=dt > 0)
    return np.concatenate([d[:1], d])


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


# name -> (argument count, or None for two or more; f(args, t))
FUNCTIONS: dict[str, tuple[int | None, Callable]] = {
    "abs": (1, lambda a, t: np.abs(a[0])),
    "sqrt": (1, lambda a, t: np.sqrt(a[0])),
    "sin": (1, lambda a, t: np.sin(a[0])),
    "cos": (1, lambda a, t: np.cos(a[0])),
    "tan": (1, lambda a, t: np.tan(a[0])),
    "atan2": (2, lambda a, t: np.arctan2(a[0], a[1])),
    "deg": (1, lambda a, t: np.degrees(a[0])),
    "rad": (1, lambda a, t: np.radians(a[0])),
    "wrap": (1, lambda a, t: _wrap(a[0])),
    "rate": (1, lambda a, t: rate_of(np.broadcast_to(a[0], t.shape).astype(float), t)),
    "hypot": (None, lambda a, t: np.sqrt(sum(np.square(x) for x in a))),
    "min": (None, lambda a, t: np.minimum.reduce(np.broadcast_arrays(*a))),
    "max": (None, lambda a, t: np.maximum.reduce(np.broadcast_arrays(*a))),
}
CONSTANTS = {"pi": np.pi}

_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_.]*)"
                    r"|(?P<op>\*\*|[-+*/^(),]))")
MAX_LENGTH = 1000  # characters: an expression is a line, not a program


@dataclass(frozen=True)
class Expr:
    """A parsed expression: its text, the column names it reads, and its tree."""

    text: str
    tree: tuple
    names: frozenset[str]

    def evaluate(self, columns: Mapping[str, np.ndarray], t: np.ndarray, block: int = 1 << 16) -> np.ndarray:
        """The expression on ``columns`` (each an array like ``t``, the samples' times in s), ``block``
        samples at a time into one result: the temporaries of a long expression stay a block's size.
        A block starts as many samples early as ``rate`` is nested (its backward differences)."""
        out = np.empty(t.shape)
        back = _rate_depth(self.tree)
        with np.errstate(all="ignore"):
            for a in range(0, len(t), block):
                b = min(a + block, len(t))
                a0 = max(a - back, 0)
                part = {n: columns[n][a0:b] for n in self.names}
                out[a:b] = np.broadcast_to(np.asarray(_eval(self.tree, part, t[a0:b]), dtype=float), (b - a0,))[a - a0:]
        return out


def path_distance(path, north: np.ndarray, east: np.ndarray) -> np.ndarray:
    """Horizontal distance of each (north, east) to the polyline ``path`` (a running minimum over its
    segments: the memory of one column whatever the path's length)."""
    pts = np.asarray(path, dtype=float)
    north, east = np.broadcast_arrays(np.asarray(north, dtype=float), np.asarray(east, dtype=float))
    best = np.hypot(north - pts[0, 0], east - pts[0, 1])
    for (a0, a1), (b0, b1) in zip(pts[:-1], pts[1:]):
        d0, d1 = b0 - a0, b1 - a1
        ll = d0 * d0 + d1 * d1
        if ll == 0:
            continue
        s = np.clip(((north - a0) * d0 + (east - a1) * d1) / ll, 0.0, 1.0)
        np.minimum(best, np.hypot(north - (a0 + s * d0), east - (a1 + s * d1)), out=best)
    return best


def names_of(tree: tuple) -> set[str]:
    """The column names a tree reads."""
    if tree[0] == "name":
        return {tree[1]}
    if tree[0] == "num":
        return set()
    if tree[0] == "call":
        return set().union(*(names_of(a) for a in tree[2]))
    if tree[0] == "path":
        return names_of(tree[2]) | names_of(tree[3])
    return set().union(*(names_of(a) for a in tree[1:]))


def unit_of(tree: tuple, units: Mapping[str, str | None]) -> str | None:
    """The unit of ``tree``'s value from its columns' ``units`` (FMU-declared, MAVLink's), where the
    expression keeps one: sums, differences, ``abs``, ``hypot``, ``min``, ``max`` of one unit keep it, ``rate``
    divides it by s, ``deg`` and ``wrap`` give deg and rad; a product, a quotient, a constant mixed in, or
    any name whose unit is not known: None (unknown), never a guess. A bare number has unit \"\"."""
    kind = tree[0]
    if kind == "num":
        return ""
    if kind == "name":
        return units.get(tree[1])
    if kind == "path":
        u = {unit_of(tree[2], units), unit_of(tree[3], units)}
        return u.pop() if len(u) == 1 else None
    if kind == "neg":
        return unit_of(tree[1], units)
    if kind == "call":
        f, args = tree[1], [unit_of(a, units) for a in tree[2]]
        if f == "rate":
            return None if args[0] is None else ("1/s" if args[0] == "" else f"{args[0]}/s")
        if f == "deg":
            return "deg"
        if f in ("wrap", "rad"):
            return "rad" if f == "rad" or args[0] == "rad" else None
        if f in ("abs", "hypot", "min", "max"):
            return args[0] if len(set(args)) == 1 else None
        return None
    if kind in ("+", "-"):
        a, b = unit_of(tree[1], units), unit_of(tree[2], units)
        if tree[1][0] == "num" or tree[2][0] == "num":  # an offset: the other side's unit
            return b if tree[1][0] == "num" else a
        return a if a == b else None
    if kind in ("*", "/") and tree[2][0] == "num" or kind == "*" and tree[1][0] == "num":  # a scale: its unit
        return unit_of(tree[1] if tree[2][0] == "num" else tree[2], units)
    return None


def _rate_depth(node: tuple) -> int:
    if node[0] in ("num", "name"):
        return 0
    if node[0] == "call":
        inner = max(_rate_depth(a) for a in node[2])
        return inner + (node[1] == "rate")
    if node[0] == "path":
        return max(_rate_depth(node[2]), _rate_depth(node[3]))
    return max(_rate_depth(a) for a in node[1:])


def _eval(node: tuple, columns, t):
    kind = node[0]
    if kind == "num":
        return node[1]
    if kind == "name":
        return columns[node[1]]
    if kind == "path":  # ("path", points, north tree, east tree): built by callers, not written in text
        return path_distance(node[1], _eval(node[2], columns, t), _eval(node[3], columns, t))
    if kind == "neg":
        return -_eval(node[1], columns, t)
    if kind == "call":
        return FUNCTIONS[node[1]][1]([_eval(a, columns, t) for a in node[2]], t)
    a, b = _eval(node[1], columns, t), _eval(node[2], columns, t)
    return {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "^": np.power}[kind](a, b)


def parse(text: str, where: str) -> Expr:
    """Parse ``text``; a syntax error is a :class:`ScenarioError` naming ``where`` and the position."""
    if not isinstance(text, str) or not text.strip():
        raise ScenarioError(f"{where}: expected an expression over recorded columns, got {text!r}")
    if len(text) > MAX_LENGTH:
        raise ScenarioError(f"{where}: the expression is {len(text)} characters long (at most {MAX_LENGTH})")
    tokens = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ScenarioError(f"{where}: {text!r}: unexpected {text[pos:].lstrip()[:1]!r} at character "
                                f"{len(text) - len(text[pos:].lstrip()) + 1}")
        kind = m.lastgroup
        tokens.append((kind, "**" if m.group(kind) == "^" else m.group(kind), m.start(kind)))
        pos = m.end()
    p = _Parser(text, tokens, where)
    tree = p.expr()
    if p.i < len(tokens):
        p.fail(f"unexpected {tokens[p.i][1]!r}")
    return Expr(text, tree, frozenset(p.names))


class _Parser:
    def __init__(self, text, tokens, where):
        self.text, self.tokens, self.where = text, tokens, where
        self.i = 0
        self.names: set[str] = set()
        self.depth = 0

    def fail(self, what: str):
        at = self.tokens[self.i][2] + 1 if self.i < len(self.tokens) else len(self.text) + 1
        raise ScenarioError(f"{self.where}: {self.text!r}: {what} at character {at}")

    def peek(self):
        return self.tokens[self.i][1] if self.i < len(self.tokens) else None

    def take(self, op=None):
        if self.i >= len(self.tokens):
            self.fail("the expression ends early" if op is None else f"expected {op!r}, the expression ends")
        tok = self.tokens[self.i]
        if op is not None and tok[1] != op:
            self.fail(f"expected {op!r}, got {tok[1]!r}")
        self.i += 1
        return tok

    def expr(self):
        self.depth += 1
        if self.depth > 100:
            self.fail("nested too deep")
        node = self.term()
        while self.peek() in ("+", "-"):
            op = self.take()[1]
            node = (op, node, self.term())
        self.depth -= 1
        return node

    def term(self):
        node = self.unary()
        while self.peek() in ("*", "/"):
            op = self.take()[1]
            node = (op, node, self.unary())
        return node

    def unary(self):
        if self.peek() in ("-", "+"):
            op = self.take()[1]
            self.depth += 1
            if self.depth > 100:
                self.fail("nested too deep")
            node = self.unary()
            self.depth -= 1
            return ("neg", node) if op == "-" else node
        return self.power()

    def power(self):
        node = self.atom()
        if self.peek() == "**":
            self.take()
            return ("^", node, self.unary())
        return node

    def atom(self):
        kind, value, _ = self.take()
        if kind == "num":
            return ("num", float(value))
        if kind == "name":
            if self.peek() == "(":
                if value not in FUNCTIONS:
                    self.i -= 1
                    self.fail(f"no function {value!r} (functions: {', '.join(sorted(FUNCTIONS))})")
                self.take("(")
                args = [self.expr()]
                while self.peek() == ",":
                    self.take()
                    args.append(self.expr())
                self.take(")")
                count = FUNCTIONS[value][0]
                if (count is None and len(args) < 2) or (count is not None and len(args) != count):
                    self.i -= 1
                    self.fail(f"{value}() takes {'two or more' if count is None else count} argument"
                              f"{'' if count == 1 else 's'}, got {len(args)}")
                return ("call", value, tuple(args))
            if value in CONSTANTS:
                return ("num", CONSTANTS[value])
            if value.endswith(".") or ".." in value:
                self.i -= 1
                self.fail(f"{value!r} is not a column name")
            self.names.add(value)
            return ("name", value)
        if value == "(":
            node = self.expr()
            self.take(")")
            return node
        self.i -= 1
        self.fail(f"unexpected {value!r}")
