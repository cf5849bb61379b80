"""`python -m bench NAME [--json] [--save] [options]`: run one benchmark (see bench/__init__.py).

``--save`` appends the result to ``bench/results/NAME.json`` with the machine, the date and the commit
it was measured on (as asv and pytest-benchmark keep theirs); ``python -m bench report`` prints the
latest saved result of every benchmark as the table docs/benchmarks.md shows.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from bench import BENCHMARKS
from bench.results import report, save


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description="fmulink benchmarks")
    ap.add_argument("name", choices=sorted(BENCHMARKS) + ["report"],
                    help="a benchmark, or report: the latest saved result of each, as a table")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    ap.add_argument("--save", action="store_true", help="append the result, with its machine, date and commit, to "
                    "bench/results/NAME.json")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (medians are reported; "
                    "default: the benchmark's own)")
    ap.add_argument("--steps", type=int, default=None, help="steps per round (default: the benchmark's own)")
    ap.add_argument("--frames", type=int, default=None, help="fuzz: hostile frames in all (default 10^6)")
    args = ap.parse_args(argv)
    if args.name == "report":
        print(report())
        return 0
    mod = importlib.import_module(BENCHMARKS[args.name])
    kwargs = {k: v for k, v in (("rounds", args.rounds), ("steps", args.steps), ("frames", args.frames)) if v}
    result = mod.run(**kwargs)
    print(mod.table(result))
    if args.save:
        print(f"saved: {save(args.name, result, kwargs)}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
