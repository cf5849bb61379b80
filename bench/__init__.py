"""fmulink benchmarks: `python -m bench NAME [--json]` from the repository root.

Each benchmark measures fmulink and its named anchors side by side in one run (interleaved rounds,
medians), prints a table, and with --json prints `{"bench": NAME, "ratios": {...}, ...}` last.
Ratios, not absolute times, are the results: this machine is shared and noisy. ``fuzz``, ``soak``
and ``flood`` measure robustness instead: counts that must be zero, rates, pacing and memory.
"""

BENCHMARKS = {"fmu_step": "bench.fmu_step", "loop": "bench.loop", "filters": "bench.filters",
              "tune": "bench.tune", "campaign": "bench.campaign", "physics": "bench.physics",
              "fuzz": "bench.fuzz", "soak": "bench.soak", "flood": "bench.flood",
              "system": "bench.system", "expect": "bench.expect", "flights": "bench.flights",
              "fleet": "bench.fleet", "coupling": "bench.coupling", "suite": "bench.suite", "autotune": "bench.autotune"}
