"""What the command modules share: a call to the server and its refusals, the options every
server command takes, JSON options, tables and a stored model's line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from app.sdk.client import Client

T = TypeVar("T")

DEFAULT_SERVER = "http://127.0.0.1:8000"


def api_call(args: argparse.Namespace, call: Callable[[Client], T]) -> T:
    """Run ``call(client)``; a problem from the server goes to stderr, exit 1: as one
    paragraph, or as the server's JSON under ``--json``."""
    from app.cli.summary import problem_text
    from app.sdk.client import ApiError, Client

    with Client(args.server, token=args.token) as client:
        try:
            return call(client)
        except ApiError as exc:
            if getattr(args, "json", False):
                print(json.dumps(exc.problem, indent=2), file=sys.stderr)
            else:
                command = " ".join(filter(None, (args.command, getattr(args, "env_command", None))))
                print(f"qstore {command}: {problem_text(exc.problem)}", file=sys.stderr)
            raise SystemExit(1) from exc


def json_object(text: str | None, option: str) -> dict[str, Any]:
    """An option's JSON object; a bad one ends the command with its reason."""
    from app.envs.options import OptionError, json_object

    try:
        return json_object(text, option)
    except OptionError as exc:
        raise SystemExit(f"qstore: {exc}") from exc


def print_json(value: object) -> None:
    print(json.dumps(value, indent=2))


def print_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    from app.cli.summary import table

    print(table(headers, rows))


def print_model(args: argparse.Namespace, model: dict[str, Any], how: str = "") -> None:
    """A model the command stored: one line (``how``: what made its edges), or the server's
    JSON under ``--json``."""
    if args.json:
        print_json(model)
        return
    components = ", ".join(model.get("components") or []) or "one reward"
    print(f"model {model['id']} ({model['task']} v{model['version']}, {model['status']}): "
          f"{model['n_edges']} edges{how}; components: {components}")


def reader_args(p: argparse.ArgumentParser, func: Callable[[argparse.Namespace], None]
                ) -> None:
    """What a command that only reads a server takes besides its own options."""
    server_arg(p)
    json_arg(p)
    token_arg(p, write=False)
    p.set_defaults(func=func)


def json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true",
                   help="print the server's JSON answer as is (a refusal too, on stderr)")


def token_arg(p: argparse.ArgumentParser, write: bool) -> None:
    env_names = ["QSTORE_API_TOKEN"] if write else ["QSTORE_READ_TOKEN", "QSTORE_API_TOKEN"]
    default = next((os.environ[n] for n in env_names if os.environ.get(n)), None)
    p.add_argument("--token", default=default,
                   help=f"bearer token for the server (default: {' or '.join(env_names)})")


def server_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=DEFAULT_SERVER, metavar="URL",
                   help=f"the qstore server (default {DEFAULT_SERVER})")

