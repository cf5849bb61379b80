"""The floor of fmulink: what every layer above may use, importing nothing of fmulink.

- ``errors``: the one error hierarchy (``FmulinkError`` and its kinds).
- ``clock``: simulation time as integer nanoseconds.
- ``tables``: typed access to a scenario's TOML tables, errors naming the file and the key.
- ``angles``: wrapping angles.
- ``exits``: a process's exit without the last garbage collections over what it imported.

May import: nothing of fmulink (the floor).
"""
