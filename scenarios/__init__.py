"""The scenarios that ship with fmulink (TOML files beside this module; see cosim.scenario and bridge.scenario).

May import: nothing: data files (TOML) beside the floor.
"""
