"""Algebraic loops solved by fixed-point iteration, with the plants rolled back between tries.

An :class:`IteratedLoop` steps the plants of one strongly connected component of the plant graph that
holds an algebraic loop (:mod:`cosim.ordering`) over one base step from t_k to t_k+1:

  1. every plant's FMU state at t_k is kept (fmi2GetFMUstate / fmi3GetFMUState);
  2. a try: the plants step in the plan's order, each taking its inputs from what its sources hold
     when it steps (Gauss-Seidel: the loop's values from this try where its source already stepped,
     else from the last try; the first try starts from the values of t_k);
  3. the residual: the largest change any loop input would see if taken again now, relative to
     (1 + |value|); at or under ``tolerance`` the try is the step (its inputs are a fixed point to
     the tolerance), else every plant is rolled back to t_k (fmi2SetFMUstate) and tried again;
  4. ``max_iterations`` tries without convergence end the run with an error naming the loop, the
     residual and the time.

The accepted try is an ordinary step: a rolled-back plant is exactly where it was (its FMU state, the
time it holds), so a run whose rejected tries are removed is bit for bit the same.
"""

from __future__ import annotations

import numpy as np

from base.errors import SimulationError


class IteratedLoop:
    """The plants of one loop group, stepped together to a fixed point (see the module doc); it takes the
    place of those plants in the master's schedule and steps like one (``step(t, h)``)."""

    def __init__(self, name: str, members: list, tolerance: float, max_iterations: int):
        """``members``: (plant, links) in stepping order, links as the master's (cosim.master.copy_links)."""
        self.name = name  # the loop, as ordering.Loop.name
        self.members = members
        self.tolerance, self.max_iterations = tolerance, max_iterations
        self.iterations: list[int] = []  # tries per step, for the summary
        self.used = [[np.zeros(len(link[1])) for link in links] for _p, links in members]

    def step(self, t: float, h: float) -> None:
        members = self.members
        for plant, _links in members:
            plant.save_state()
        residual = np.inf
        for attempt in range(1, self.max_iterations + 1):
            if attempt > 1:
                for plant, _links in members:
                    plant.restore_state()
            for (plant, links), used in zip(members, self.used):
                for link, keep in zip(links, used):
                    u, ui, y, yi = link[:4]
                    u[ui] = y[yi] if len(link) == 4 else y[yi] * link[4] + link[5]
                    keep[:] = u[ui]
                plant.step(t, h)
            residual = 0.0
            for (_plant, links), used in zip(members, self.used):
                for link, keep in zip(links, used):
                    y, yi = link[2], link[3]
                    now = y[yi] if len(link) == 4 else y[yi] * link[4] + link[5]
                    residual = max(residual, float(np.max(np.abs(now - keep) / (1.0 + np.abs(now)))))
            if residual <= self.tolerance:
                self.iterations.append(attempt)
                return
        raise SimulationError(f"algebraic loop {self.name}: no fixed point to {self.tolerance:g} in "
                              f"{self.max_iterations} iterations in the step from t = {t:.9g} s "
                              f"(residual {residual:.3g})", time_s=t)

    def close(self) -> None:
        for plant, _links in self.members:
            plant.free_state()

    def summary(self) -> dict:
        n = np.array(self.iterations or [0])
        return {"loop": self.name, "steps": len(self.iterations), "iterations_mean": float(n.mean()),
                "iterations_max": int(n.max())}
