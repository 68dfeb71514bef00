"""``qstore models`` (a server's models) and ``qstore edges`` (a model's stored edges), as
tables."""

from __future__ import annotations

import argparse
from itertools import islice
from typing import TYPE_CHECKING, Any

from app.cli.common import api_call, json_arg, print_json, print_table, server_arg, token_arg

if TYPE_CHECKING:
    from app.sdk.client import Client


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("models", help="list a server's models as a table")
    server_arg(p)
    p.add_argument("--env", help="only this env's models")
    p.add_argument("--task", help="only this task's models")
    p.add_argument("--status", choices=["training", "ready"], help="only models in this state")
    p.add_argument("--limit", type=int, default=1000, help="at most this many (default 1000)")
    json_arg(p)
    token_arg(p, write=False)
    p.set_defaults(func=_models)

    p = sub.add_parser("edges", help="list a model's stored edges as a table")
    p.add_argument("model", type=int, metavar="MODEL", help="the model's id")
    server_arg(p)
    p.add_argument("--src", type=int, help="only edges from this state")
    p.add_argument("--dst", type=int, help="only edges into this state")
    p.add_argument("--limit", type=int, default=100, help="at most this many (default 100)")
    json_arg(p)
    token_arg(p, write=False)
    p.set_defaults(func=_edges)


def _models(args: argparse.Namespace) -> None:
    from app.cli.summary import model_rows

    def fetch(client: Client) -> list[dict[str, Any]]:
        found = client.iter_models(env=args.env, task=args.task, status=args.status)
        return list(islice(found, args.limit))

    models = api_call(args, fetch)
    if args.json:
        print_json(models)
        return
    print_table(*model_rows(models, with_env=True))


def _edges(args: argparse.Namespace) -> None:
    def fetch(client: Client) -> list[dict[str, Any]]:
        found = client.iter_edges(args.model, src=args.src, dst=args.dst,
                                  page_size=min(args.limit, 1000))
        return list(islice(found, args.limit))

    edges = api_call(args, fetch)
    if args.json:
        print_json(edges)
        return
    print_table(["src", "action", "dst", "q", "reward", "visits"],
                [[e["src"], e["action"], e["dst"], _value(e["q"]), _value(e["reward"]),
                  e["visits"]] for e in edges])


def _value(v: float | list[float] | None) -> str | None:
    """A stored value as a cell: ``None`` where not stored, a reward vector as r1,…,rk."""
    if isinstance(v, list):
        return ",".join(f"{x:.6g}" for x in v)
    return None if v is None else f"{v:.6g}"
