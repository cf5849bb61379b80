"""``fmulink fmus``: the plant FMUs that ship with fmulink (built on first use)."""

from __future__ import annotations

import json

from base.errors import ScenarioError


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
    fm = sub.add_parser("fmus", help="the plant FMUs that ship with fmulink")
    fsub = fm.add_subparsers(dest="fmus_command", required=True)
    ls = fsub.add_parser("list", help="build (if needed) and describe every shipped plant FMU")
    ls.add_argument("--json", action="store_true")
    pth = fsub.add_parser("path", help="print the path of a built plant FMU (building it if needed)")
    pth.add_argument("name")
    fm.set_defaults(func=_cmd_fmus)


def _cmd_fmus(args) -> int:
    import fmpy

    import fmus

    if args.fmus_command == "path":
        if args.name not in fmus.PLANTS:
            raise ScenarioError(f"no plant {args.name!r} (plants: {', '.join(fmus.PLANTS)})")
        print(fmus.path(args.name))
        return 0
    rows = []
    for name in fmus.PLANTS:
        path = fmus.path(name)
        md = fmpy.read_model_description(str(path))
        by = lambda c: [v.name for v in md.modelVariables if v.causality == c]  # noqa: E731
        rows.append({
            "name": name, "path": str(path), "fmi_version": md.fmiVersion,
            "interfaces": [k for k, v in (("cs", md.coSimulation), ("me", md.modelExchange)) if v is not None],
            "description": md.description,
            "inputs": by("input"), "outputs": by("output"),
            "parameters": {v.name: _typed(v) for v in md.modelVariables if v.causality == "parameter"},
            "units": {v.name: v.unit for v in md.modelVariables if v.unit},
        })
    if args.json:
        print(json.dumps({"fmus": rows}))
    else:
        for r in rows:
            print(f"{r['name']}  (FMI {r['fmi_version']}, {'+'.join(r['interfaces'])})  {r['path']}")
            print(f"  inputs:     {', '.join(r['inputs'])}")
            print(f"  outputs:    {', '.join(r['outputs'])}")
            print(f"  parameters: {', '.join(f'{k}={v}' for k, v in r['parameters'].items())}")
    return 0


def _typed(v):
    """A variable's start value as the JSON type of its FMI type (FMPy keeps the XML literal)."""
    if v.start is None:
        return None
    if v.type == "Boolean":
        return str(v.start).lower() in ("true", "1")
    if v.type in ("Integer", "Enumeration"):
        return int(v.start)
    if v.type in ("Real", "Float64", "Float32"):
        return float(v.start)
    return v.start
