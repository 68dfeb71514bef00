"""qstore, the command line: one module per command group — serve, envs (env add | list |
show), train (train, record), compose (compose, front), models (models, edges), lab (demo,
reproduce, bench) — each adding its commands to the parser (:mod:`app.cli.parser`), what they
share (:mod:`app.cli.common`) and what they print for a person (:mod:`app.cli.summary`).
``main`` is the console script's entry point."""

from app.cli.parser import build_parser, main

__all__ = ["build_parser", "main"]
