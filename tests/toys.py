"""A solver and an env kind that live in the test tree alone, registered when imported: what
``docs/contributing.md`` promises a new solver or env kind costs (a module and its entry).

``greedy-step`` walks from the start along the out-edge of the largest composed reward (the
lowest action on a tie) until a goal, the horizon or a dead end: myopic, so on ``toy-chain`` it
answers a path ``exact`` beats. ``toy-chain`` is a line of ``length`` states: ``step`` moves one
state on (``near`` 1, ``far`` 0), ``leap`` two (``near`` 0, ``far`` 1.5); the last state is the
goal. It brings its own ``qstore train --env toy-chain`` option (``--length``) and its own
picture of a path under ``qstore compose``'s summary, as a kind's folder does.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ConfigDict, with_config
from typing_extensions import TypedDict  # pydantic validates only its TypedDict before 3.12

from app.core.graph import Graph
from app.core.mdp import TabularMDP
from app.envs.codec import DiscreteCodec
from app.envs.options import CliOptions
from app.envs.registry import BuiltEnv, EnvKind
from app.envs.registry import register as register_kind
from app.solvers.common import Objective, Solution, SolverOptions, composed_rewards, score_path
from app.solvers.registry import SolverSpec
from app.solvers.registry import register as register_solver

NEAR, FAR = 1.0, 1.5


@with_config(ConfigDict(extra="forbid"))
class GreedyStepStats(TypedDict):
    method: str
    steps: int
    solve_ms: float


def greedy_step(graph: Graph, objective: Objective, options: SolverOptions) -> Solution:
    began = time.perf_counter()
    reward = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    state, path = graph.start, []
    while not goal[state] and len(path) < objective.horizon:
        lo, hi = int(graph.indptr[state]), int(graph.indptr[state + 1])
        if lo == hi:
            break
        edge = lo + int(np.argmax(reward[lo:hi]))  # edges of a state are in action order
        path.append(edge)
        state = int(graph.dst[edge])
    stats = {"method": "greedy", "steps": len(path),
             "solve_ms": (time.perf_counter() - began) * 1e3}
    return score_path(graph, path, objective, solver="greedy-step", stats=stats, goal=goal,
                      guarantee="none: each step the largest composed reward")


@dataclass(frozen=True)
class ChainParams:
    length: int = 5


def _chain_options(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--length", type=int, default=5, help="states on the line (default 5)")


CHAIN_OPTIONS = CliOptions(title="toy chain (--env toy-chain)", tasks="toy-chain: near, far",
                           add=_chain_options, params=lambda args: {"length": args.length},
                           order=9)


class ChainKind(EnvKind[ChainParams]):
    name = "toy-chain"
    params_type = ChainParams
    cli = CHAIN_OPTIONS

    def text_picture(self, params: Mapping[str, Any], states: Sequence[int]) -> str:
        """The line, ``*`` on each state the path visits: ``* · * · *``."""
        return " ".join("*" if s in states else "·" for s in range(int(params["length"])))

    def build(self, params: ChainParams, max_states: int | None = None) -> BuiltEnv:
        n = params.length
        state = np.arange(n)
        next_state = np.stack([state + 1, state + 2], axis=1)
        next_state[next_state >= n] = -1
        next_state[n - 1] = -1  # the goal is absorbing
        near = np.where(next_state >= 0, [[NEAR, 0.0]], 0.0)
        far = np.where(next_state >= 0, [[0.0, FAR]], 0.0)
        mdp = TabularMDP(name=f"toy-chain-{n}", kind=self.name, next_state=next_state,
                         rewards={"near": near, "far": far}, start=0,
                         goals=np.array([n - 1]), horizon=n, action_names=("step", "leap"),
                         params={"length": n})
        return BuiltEnv(mdp, DiscreteCodec(n))


register_solver(SolverSpec("greedy-step", greedy_step, reads_q=False, needs_env=False,
                           stats=GreedyStepStats))
register_kind(ChainKind())
