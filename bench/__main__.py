"""`python -m bench NAME [--json] [options]`: run one benchmark (see bench/__init__.py)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from bench import BENCHMARKS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description="fmulink benchmarks")
    ap.add_argument("name", choices=sorted(BENCHMARKS))
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (medians are reported; "
                    "default: the benchmark's own)")
    ap.add_argument("--steps", type=int, default=None, help="steps per round (default: the benchmark's own)")
    args = ap.parse_args(argv)
    mod = importlib.import_module(BENCHMARKS[args.name])
    kwargs = ({"rounds": args.rounds} if args.rounds else {}) | ({"steps": args.steps} if args.steps else {})
    result = mod.run(**kwargs)
    print(mod.table(result))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
