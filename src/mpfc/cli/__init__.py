"""The ``mpfc`` command line: argument parsing, then one library call per command."""

from mpfc.cli.commands import main

__all__ = ["main"]
