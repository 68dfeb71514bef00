"""What an env kind adds to the command line: ``qstore train --env KIND``'s options for it,
and the registry params they make. A kind declares one :class:`CliOptions` (kinds that share
their options, as ``gymnasium`` and ``mo-gymnasium`` do, share one object), so that the CLI
learns a new kind's options from the kind's own folder."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


class OptionError(ValueError):
    """An option that is wrong by itself (not JSON, missing): the CLI prints it and exits 1."""


@dataclass(frozen=True)
class CliOptions:
    """A kind's options: an argument group (``add`` fills it), the params they make, and the
    tasks its models train (a fragment of ``--task``'s help)."""

    title: str
    """The group's heading in ``qstore train --help``."""
    tasks: str
    """``grid: path, gold, hazard, step-cost``."""
    add: Callable[[argparse._ArgumentGroup], None]
    params: Callable[[argparse.Namespace], dict[str, Any]]
    """The registry params from the parsed options (:class:`OptionError` for a bad one)."""
    order: int
    """Where the group shows among the kinds' (the paper's envs first)."""


def json_object(text: str | None, option: str) -> dict[str, Any]:
    """An option's JSON object (``--kwargs``, ``--params``); none given: ``{}``."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise OptionError(f"{option} is not JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise OptionError(f"{option} must be a JSON object")
    return value
