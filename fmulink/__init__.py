"""The ``fmulink`` command and the pytest plugin: the roof of the house.

- ``cli``: the command, one module per family of commands (``python -m fmulink`` is ``fmulink``).
- ``testing``: the pytest plugin (entry point ``pytest11: fmulink``): fixtures for a user's MAVLink
  loopback and firmware tests.

May import: every layer below.
"""
