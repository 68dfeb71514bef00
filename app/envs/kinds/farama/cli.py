"""``qstore train --env gymnasium | mo-gymnasium``'s options (one group for both kinds)."""

from __future__ import annotations

import argparse
from typing import Any

from app.envs.options import CliOptions, OptionError, json_object


def _add(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--id", help="a registered env id (deep-sea-treasure-v0); extra 'gym'")
    g.add_argument("--kwargs", metavar="JSON", help="gymnasium.make's keyword arguments")


def _params(args: argparse.Namespace) -> dict[str, Any]:
    if not args.id:
        raise OptionError(f"--env {args.env} needs --id (a registered env id)")
    return {"id": args.id, "kwargs": json_object(args.kwargs, "--kwargs")}


OPTIONS = CliOptions(
    title="gymnasium, mo-gymnasium (--env gymnasium | mo-gymnasium)",
    tasks="gymnasium, mo-gymnasium: one of the env's reward components (deep-sea-treasure: "
          "treasure, time; a scalar env: reward)", add=_add, params=_params, order=2)
