"""DQN Greedy (paper §5.1.2): the source networks' greedy policies, spliced at shared states.

The paper's DQN baseline takes "one optimal policy based on each reward function" — each
source network's greedy policy, ``argmax_a Q_i(s, a)`` of its own q — "then enumerates all
possible paths based on combining them, and outputs the one with the highest cumulative
reward". A path that combines the policies may switch from one to another at any state, so
the paths it enumerates are exactly the start-to-goal paths over the graph that keeps, at
every state, each term's greedy action (the union over terms). That is
:func:`~app.solvers.greedy_k.greedy_k` with ``k = 1``, which this solver runs: the exact
dynamic program over the kept edges returns the best of those paths by composed return
(in ``O(|E|)`` on a DAG rather than by enumeration), ties to the lowest action.

Which states it may visit: any state reachable from the start over the kept edges — a state
one policy reaches and another policy's action leaves — which is the paper's "combining them".
It is not restricted to the states each policy visits on its own rollout: a policy's greedy
action is taken at every state of the graph, including states that policy alone would never
reach. The argmax is over the edges stored in the graph, which are the edges every term
recorded (a composed reward exists only there): for DQN models exported with every available
``(s, a)`` (``app.rl.dqn``, the default) that is the network's argmax over the available
actions; for models exported with only their visited edges, a network whose favourite action
was left out takes its best stored one.

It reads the terms' q and nothing else to choose, so it claims nothing: the q of a DQN model
is a network's estimate, and even exact Q-tables' greedy actions need not contain the
composed optimum (paper Figs. 7, 11: recall below 100%). It works on any models, not only
DQN ones.
"""

from __future__ import annotations

from dataclasses import replace

from app.core.graph import Graph
from app.solvers.common import Objective, Solution, SolverOptions
from app.solvers.exact import warm_up as warm_up_exact
from app.solvers.greedy_k import GreedyKStats, greedy_k
from app.solvers.spec import ONE_SUCCESSOR, SolverSpec

NAME = "dqn-greedy"
GUARANTEE = (
    "none: the best path over the union of the {m} source policies' greedy actions (each "
    "term's argmax of its own q at every state, spliced at shared states; the paper's DQN "
    "Greedy, greedy-k with k = 1) — it may miss the optimum"
)


def dqn_greedy(
    graph: Graph, objective: Objective, options: SolverOptions | None = None
) -> Solution:
    """Greedy-k with ``k = 1`` (``options.k`` is ignored), named and guaranteed as DQN Greedy."""
    base = options or SolverOptions()
    solution = greedy_k(graph, objective, replace(base, k=1))
    return replace(solution, solver=NAME, guarantee=GUARANTEE.format(m=graph.n_terms))


# compared by the DQN part of ``qstore reproduce``, on DQN models; it runs exact's kernels
SPEC = SolverSpec(NAME, dqn_greedy, reads_q=True, needs_env=False, stats=GreedyKStats,
                  warm_up=warm_up_exact,
                  deterministic_only=f"{ONE_SUCCESSOR} (the paper's DQN Greedy expands each "
                                     "source's greedy action to the one state it leads to)")


__all__ = ["GUARANTEE", "NAME", "SPEC", "dqn_greedy"]
