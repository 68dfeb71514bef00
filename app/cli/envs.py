"""``qstore env add | list | show``: a server's envs."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from app.cli.common import (
    api_call,
    json_arg,
    json_object,
    print_json,
    print_table,
    reader_args,
    server_arg,
    token_arg,
)

if TYPE_CHECKING:
    from collections import Counter

    from app.sdk.client import Client


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from app.envs.registry import kind_names

    p = sub.add_parser("env", help="register, list and show a server's envs")
    env_sub = p.add_subparsers(dest="env_command", required=True, metavar="add | list | show",
                               help="add: register an env the server builds from its kind; "
                                    "list: every env as a table; show: one env and its models")
    e = env_sub.add_parser("list", help="every env of a server, as a table")
    reader_args(e, _env_list)
    e = env_sub.add_parser("show", help="an env's summary: its shape, goals, reward "
                           "components, dynamics and models")
    e.add_argument("name", metavar="NAME", help="the env's name in the store")
    reader_args(e, _env_show)
    e = env_sub.add_parser("add", help="register an env the server builds from its kind: "
                           "qstore env add dst mo-gymnasium:deep-sea-treasure-v0")
    e.add_argument("name", metavar="NAME", help="the env's name in the store")
    e.add_argument("spec", metavar="KIND[:ID]",
                   help=f"an env kind ({', '.join(kind_names())}), with a Gymnasium id after "
                        "':' for gymnasium and mo-gymnasium")
    e.add_argument("--params", metavar="JSON", help="the kind's params as a JSON object "
                   "(grid: '{\"size\": 8}')")
    e.add_argument("--kwargs", metavar="JSON",
                   help="gymnasium.make's keyword arguments as a JSON object "
                        "('{\"is_slippery\": false}')")
    e.add_argument("--horizon", type=int, help="default: the env's registered time limit")
    server_arg(e)
    json_arg(e)
    token_arg(e, write=True)
    e.set_defaults(func=_env_add)


def _env_add(args: argparse.Namespace) -> None:
    """``qstore env add NAME KIND[:ID]``: the server builds the env from its kind."""
    kind, _, env_id = args.spec.partition(":")
    params = json_object(args.params, "--params")
    if env_id:
        params["id"] = env_id
    if args.kwargs is not None:
        params["kwargs"] = json_object(args.kwargs, "--kwargs")
    body: dict[str, Any] = {"name": args.name, "kind": kind, "params": params}
    if args.horizon is not None:
        body["horizon"] = args.horizon
    env = api_call(args, lambda client: client.request("POST", "/envs", json=body))
    if args.json:
        print_json(env)
        return
    from app.cli.summary import env_summary

    print(env_summary(env, []))


def _env_list(args: argparse.Namespace) -> None:
    """``qstore env list``: every env, with how many models each has."""
    from collections import Counter

    from app.cli.summary import env_rows

    def fetch(client: Client) -> tuple[list[dict[str, Any]], Counter[str]]:
        envs = client.request("GET", "/envs")
        return envs, (Counter() if args.json else Counter(m["env"] for m in client.iter_models()))

    envs, models = api_call(args, fetch)
    if args.json:
        print_json(envs)
    else:
        print_table(*env_rows(envs, models))


def _env_show(args: argparse.Namespace) -> None:
    """``qstore env show NAME``: the env's summary and its models."""
    from app.cli.summary import env_summary

    def fetch(client: Client) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        env = client.get_env(args.name)
        return env, ([] if args.json else list(client.iter_models(env=args.name)))

    env, models = api_call(args, fetch)
    if args.json:
        print_json(env)
    else:
        print(env_summary(env, models))
