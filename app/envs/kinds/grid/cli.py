"""``qstore train --env grid``'s options."""

from __future__ import annotations

import argparse
from typing import Any

from app.envs.options import CliOptions


def _add(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--size", type=int, default=8, help="the grid's width W (default 8)")
    g.add_argument("--moves", type=int, default=2, choices=[2, 4],
                   help="2: right and down (a DAG); 4: every direction, a state also "
                        "remembers the golds collected (W ≤ 12)")
    g.add_argument("--hazard-seed", type=int, default=0,
                   help="seed of the hazard cells (task hazard)")
    g.add_argument("--slip", type=float, default=0.0, metavar="P",
                   help="the probability a move goes sideways instead (default 0); above 0 the "
                        "env is stochastic (grid-8-slip0.1): q-learning and sarsa only")


def _params(args: argparse.Namespace) -> dict[str, Any]:
    return {"size": args.size, "moves": args.moves, "hazard_seed": args.hazard_seed,
            "slip": args.slip}


OPTIONS = CliOptions(title="grid (--env grid)", tasks="grid: path, gold, hazard, step-cost",
                     add=_add, params=_params, order=0)
