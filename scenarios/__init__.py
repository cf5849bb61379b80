"""The scenarios that ship with fmulink (TOML files beside this module; see bridge.scenario)."""
