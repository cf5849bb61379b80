"""The ``fmulink`` command (the roof of the house: it may use every layer below)."""
