"""The ``qstore`` parser, each command group's from its module, and the console script's
``main``: it runs the command, a closed pipe and an unreachable server ending it as a Unix
tool does."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from app.cli import compose, envs, lab, models, serve, train

DESCRIPTION = ("qstore: serve, env add | list | show, train, record, compose, front, models, "
               "edges, demo,\nreproduce, bench.")
GROUPS = (serve, envs, train, compose, models, lab)
"""Each module adds its commands (``add_parsers``), in the order ``--help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="qstore", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="what to do (qstore COMMAND --help for its options)")
    for group in GROUPS:
        group.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
        sys.stdout.flush()  # a reader gone away shows here, not at the interpreter's exit
    except BrokenPipeError:
        # the output's reader went away (qstore models | head): stop quietly, as Unix tools
        # do, with stdout on /dev/null so that nothing tries to write to the pipe again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(141) from None  # 128 + SIGPIPE, what a shell reports for one
    except Exception as exc:
        import httpx  # only here: --help needs no heavy import

        if isinstance(exc, httpx.TransportError) and getattr(args, "server", None):
            # after the client's retries: one line, not a traceback
            raise SystemExit(f"qstore {args.command}: cannot reach the server at "
                             f"{args.server} ({exc})") from exc
        raise
