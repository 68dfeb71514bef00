"""qstore, the command line: its parser and commands (:mod:`app.cli.commands`), and what it
prints for a person (:mod:`app.cli.summary`). ``main`` is the console script's entry point."""

from app.cli.commands import main

__all__ = ["main"]
