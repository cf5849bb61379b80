"""The ``fmulink`` command.

    fmulink run [SCENARIO | SYSTEM.ssp] [--plant FMU [--interface auto|cs|me] [--solver cvode|euler|rk4]]
                [--start-time S] [--stop-time S] [--step S] [--seed N] [--out DIR] [--json] [--no-plot]
                [--algorithm jacobi|gauss-seidel] [--loops refuse|iterate]
                [--transport direct|inproc|loopback|udp|tcp] [--signing-key FILE] [--link-faults SPEC]
                [--junit FILE] [--firmware PATH]
    fmulink check RUN_DIR [SCENARIO] [--json] [--junit FILE]
    fmulink test PATH... [--seeds N] [--repeat R] [--workers N | --scheduler URL] [--junit FILE] [--firmware PATH]
                 [--out DIR] [--json]
    fmulink export-ssp SCENARIO OUT.ssp
    fmulink campaign SCENARIO [--seeds N] [--seed S] [--workers N | --scheduler URL] [--run-timeout S] [--out DIR]
                     [--json] [--junit FILE] [--firmware PATH]
    fmulink vehicle --plant FMU|NAME [--scenario S] --link URL [--lockstep|--realtime] [--flavour px4|ardupilot]
                    [--speed X]
    fmulink stack [--link URL] [--scenario S] [--system N] [--lockstep|--realtime] [--duration S] [--until S]
    fmulink physics [--autopilot ardupilot|px4] [--plant FMU] [--scenario S] [--port 9002] [--seed N] [--stop-time S]
                    [--speed X]
    fmulink reproduce ckf [--runs N] [--matched] [--workers N | --scheduler tcp://HOST:PORT] [--json]
    fmulink reproduce robot [--seed N] [--seeds K] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink reproduce uav [--seed N] [--seeds K] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink reproduce pso [--swarm M] [--seeds K] [--heldout H] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink tune SCENARIO --method pso|ga [--iterations N] [--swarm M] [--seeds K] [--heldout H] [--out DIR]
                 [--fitness offline|closed-loop] [--objective estimate|tracking] [--workers N | --scheduler URL]
                 [--json]
    fmulink tune FLIGHT --param NAME=LO:HI[:log] ... --method pso|ga [--iterations N] [--swarm M] [--seeds K]
                 [--heldout H] [--objective EXPR] [--workers W | --scheduler URL] [--out DIR] [--firmware PATH]
    fmulink fmus list [--json]
    fmulink fmus path NAME

Errors a user can cause print one line, ``fmulink: error: ...``, on stderr and exit with status 2
(with ``--json`` the last stdout line is still one JSON object, with ``"status"`` and ``"error"``).
A run whose scenario's expectations (``[[expect]]``, :mod:`cosim.verdicts.expect`) fail exits with status 1;
``--junit FILE`` writes them as JUnit XML.

One module per family of commands: ``runs`` (run, check, export-ssp), ``mavlink`` (vehicle, stack,
physics), ``campaign``, ``suite`` (test), ``papers`` (reproduce, tune), ``fmus``; ``common`` holds what they
share.

May import: every layer below; the families import ``common``, never each other.
"""

from __future__ import annotations

import argparse
import json
import sys

from base.errors import FmulinkError

from fmulink.cli import campaign, fmus, mavlink, papers, runs, suite
from fmulink.cli.common import public, verdicts

FAMILIES = (runs, mavlink, papers, campaign, suite, fmus)  # each adds its commands (``add``), each command its ``func``


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fmulink", description="FMI co-simulation with a MAVLink SITL bridge")
    sub = ap.add_subparsers(dest="command", required=True)
    for family in FAMILIES:
        family.add(sub)
    return ap


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal

    args = _parser().parse_args(argv)
    if args.command in ("vehicle", "stack", "physics", "run", "campaign", "test"):
        try:
            signal.signal(signal.SIGTERM, _sigterm)  # `kill` stops a served run as Ctrl-C does: data kept
        except ValueError:
            pass  # not the main thread (in-process tests)
    try:
        import numpy as np

        with np.errstate(all="ignore"):  # numerical trouble surfaces as the checks' own one-line errors
            return args.func(args)
    except FmulinkError as e:
        msg = " ".join(str(e).split())  # one line, whatever the message held
        interrupted = getattr(e, "kind", "") == "interrupted"
        print(f"fmulink: {'' if interrupted else 'error: '}{msg}", file=sys.stderr)
        outcome = getattr(e, "outcome", None)
        summary = dict(outcome.summary) if outcome is not None else {"status": "error", "error": msg}
        summary["error"] = msg
        if getattr(args, "junit", None):
            from cosim.verdicts.expect import junit

            try:
                junit(verdicts(summary), summary.get("scenario") or args.command, args.junit,
                      summary.get("wall_s") or 0.0, msg)
            except FmulinkError as je:
                print(f"fmulink: error: {je}", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps(public(summary)))
        return 130 if interrupted else 2
    except KeyboardInterrupt:
        print("fmulink: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of our output left (`fmulink run | head -1`): quiet, as a pipe's
        _stdout_gone()  # writer is; what the command wrote on disk is as it left it
        return 141  # 128 + SIGPIPE, what a shell reports for a writer its pipe stopped


def entry() -> None:
    """A command as its own process (``fmulink ...``, ``python -m fmulink ...``): :func:`main`, then an exit
    that skips the interpreter's last garbage collections over what the command imported
    (:func:`base.exits.lean_exit`: half a second of every command)."""
    from base.exits import lean_exit

    lean_exit()
    sys.exit(main())


def _stdout_gone() -> None:
    """Standard output sent to /dev/null, so the interpreter's last flush does not fail on the closed pipe."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
