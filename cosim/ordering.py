"""The master's step order: Jacobi or Gauss-Seidel, from the connection graph and the FMUs' ModelStructure.

``jacobi`` (the default): every plant steps on the values of t_k; every connection carries one
communication step of delay; plants step in declaration order.

``gauss-seidel``: plants step one after another, each taking its inputs from what its sources hold
when it steps, so a plant stepped after its source gets the source's output at t_k+1 and that
connection carries no delay. The order: the strongly connected components of the plant graph (an edge
per connection, source to destination) in topological order (declaration order between independent
ones), so every connection between components is delay-free; inside a component (plants that feed
each other round a cycle) one connection of each cycle must carry a delay, and the order puts that
delay where it costs least: on an input that no connected output of its plant depends on directly
(ModelStructure: the output's ``dependencies``; an output without the attribute depends on every
input, as FMI reads it). The chosen order and every connection still carrying a delay (its destination
steps before its source) are in the run's summary.

Algebraic loops: a cycle of direct-feedthrough connections, each input reaching its plant's connected
output in the same instant, found on the graph of ports (an edge per connection and one from each
input to each output that depends on it directly). Such a cycle has no consistent value under a
delay-free order: :func:`plan` names it; the master refuses it under Gauss-Seidel, or iterates it with
``loops = "iterate"`` (:mod:`cosim.loops`). Under Jacobi every connection is delayed, so a loop is
stepped with its delay, as today (unless ``loops = "iterate"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

ALGORITHMS = ("jacobi", "gauss-seidel")
LOOPS = ("refuse", "iterate")  # what the master does with an algebraic loop (cosim.loops iterates)


@dataclass(frozen=True)
class Loop:
    """An algebraic loop: the connections of one cycle (or several sharing ports) of direct feedthrough."""

    connections: tuple  # cosim.master.Connection, in declaration order
    plants: tuple[str, ...]  # the plants on it, in declaration order

    @property
    def name(self) -> str:
        return ", ".join(f"{c.src}.{c.src_var} -> {c.dst}.{c.dst_var}" for c in self.connections)


@dataclass(frozen=True)
class Plan:
    """How a master steps its plants (see the module doc)."""

    algorithm: str
    order: tuple[str, ...]  # plant names, in stepping order
    delayed: tuple  # the connections whose destination steps before their source: one step of delay
    loops: tuple[Loop, ...]  # the algebraic loops found
    groups: tuple[tuple[str, ...], ...]  # the plants of each strongly connected component, in stepping order

    def summary(self) -> dict:
        """The plan for summary.json."""
        return {"algorithm": self.algorithm, "order": list(self.order),
                "delayed": [f"{c.src}.{c.src_var} -> {c.dst}.{c.dst_var}" for c in self.delayed],
                "loops": [loop.name for loop in self.loops]}


def direct_dependencies(plant) -> dict[str, set[str] | None]:
    """Output name -> the inputs it depends on directly (ModelStructure), or None when the FMU does not say
    (then it depends on every input)."""
    inputs = {v.name for v in plant.md.modelVariables if v.causality == "input"}
    out = {}
    for unknown in plant.md.outputs or ():
        deps = unknown.dependencies
        out[unknown.variable.name] = None if deps is None else {d.name for d in deps if d.name in inputs}
    return out


def _components(nodes: Sequence, succ: Mapping) -> list[list]:
    """Strongly connected components (Tarjan, iterative), in reverse topological order."""
    index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(succ.get(root, ())))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(succ.get(w, ()))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    comps.append(comp)
    return comps


def algebraic_loops(plants: Mapping, connections: Sequence) -> list[Loop]:
    """The algebraic loops of ``connections`` among ``plants`` (see the module doc), in declaration order."""
    deps = {n: direct_dependencies(p) for n, p in plants.items()}
    succ: dict[tuple, list[tuple]] = {}
    connected_out = {(c.src, c.src_var) for c in connections}
    for c in connections:
        succ.setdefault(("out", c.src, c.src_var), []).append(("in", c.dst, c.dst_var))
    for c in connections:  # input -> each connected output of its plant that depends on it directly
        for plant, out in connected_out:
            if plant == c.dst:
                d = deps[plant].get(out)
                if d is None or c.dst_var in d:
                    succ.setdefault(("in", plant, c.dst_var), []).append(("out", plant, out))
    nodes = [("out", c.src, c.src_var) for c in connections] + [("in", c.dst, c.dst_var) for c in connections]
    loops = []
    for comp in _components(list(dict.fromkeys(nodes)), succ):
        members = set(comp)
        if len(comp) < 2:
            continue
        cs = tuple(c for c in connections if ("out", c.src, c.src_var) in members and ("in", c.dst, c.dst_var) in members)
        names = {c.src for c in cs} | {c.dst for c in cs}
        loops.append(Loop(cs, tuple(n for n in plants if n in names)))
    loops.sort(key=lambda loop: connections.index(loop.connections[0]))
    return loops


def plan(plants: Mapping, connections: Sequence, algorithm: str = "jacobi") -> Plan:
    """The step order of ``plants`` (name -> :class:`cosim.plant.Plant`, in declaration order) under
    ``algorithm`` (see the module doc)."""
    names = list(plants)
    loops = tuple(algebraic_loops(plants, connections))
    succ: dict[str, list[str]] = {}
    for c in connections:
        if c.src != c.dst:
            succ.setdefault(c.src, []).append(c.dst)
    comps = _components(names, succ)[::-1]  # topological order of the condensation...
    comps = _stable(comps, succ, names)  # ...with declaration order between independent components
    at = {n: i for i, n in enumerate(names)}
    if algorithm == "jacobi":
        return Plan(algorithm, tuple(names), tuple(connections), loops,
                    tuple(tuple(sorted(c, key=at.__getitem__)) for c in comps))
    deps = {n: direct_dependencies(p) for n, p in plants.items()}
    connected_out = {(c.src, c.src_var) for c in connections}

    def feedthrough(plant: str, var: str) -> bool:  # some connected output of plant depends on input var directly
        return any(p == plant and (deps[p].get(o) is None or var in deps[p].get(o)) for p, o in connected_out)

    order: list[str] = []
    for comp in comps:
        left = sorted(comp, key=at.__getitem__)
        while left:
            def cost(n: str) -> tuple[int, int, int]:
                into = [c for c in connections if c.dst == n and c.src in left and c.src != n]
                hard = sum(feedthrough(n, c.dst_var) for c in into)
                return hard, len(into) - hard, at[n]
            best = min(left, key=cost)
            order.append(best)
            left.remove(best)
    pos = {n: i for i, n in enumerate(order)}
    delayed = tuple(c for c in connections if pos[c.dst] <= pos[c.src])
    groups = tuple(tuple(sorted(c, key=pos.__getitem__)) for c in comps)
    return Plan(algorithm, tuple(order), delayed, loops, groups)


def _stable(comps: list[list[str]], succ: Mapping, names: list[str]) -> list[list[str]]:
    """``comps`` in a topological order that takes, at each point, the ready component declared first
    (Kahn's algorithm with a heap: a fleet of a thousand unconnected plants orders in linear time)."""
    import heapq

    at = {n: i for i, n in enumerate(names)}
    of = {n: i for i, comp in enumerate(comps) for n in comp}
    waiting = [0] * len(comps)
    after: list[set[int]] = [set() for _ in comps]
    for a, bs in succ.items():
        for b in bs:
            if of[a] != of[b] and of[b] not in after[of[a]]:
                after[of[a]].add(of[b])
                waiting[of[b]] += 1
    first = [min(at[n] for n in comp) for comp in comps]
    ready = [(first[i], i) for i in range(len(comps)) if waiting[i] == 0]
    heapq.heapify(ready)
    out = []
    while ready:
        _, i = heapq.heappop(ready)
        out.append(comps[i])
        for j in after[i]:
            waiting[j] -= 1
            if waiting[j] == 0:
                heapq.heappush(ready, (first[j], j))
    return out
