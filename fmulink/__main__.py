from fmulink.cli import entry

entry()
