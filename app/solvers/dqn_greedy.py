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

from app.graph import Graph
from app.solvers.common import Objective, Solution, SolverOptions
from app.solvers.greedy_k import greedy_k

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


READS_REWARDS_ONLY = frozenset({"exact", "ex-nonzero-discount", "scratch"})
"""Solvers whose answer depends on the stored rewards (and the env), never on a term's q —
unless those rewards were themselves recovered from q (a bare Q-table upload)."""


def dqn_note(graph: Graph, solver: str) -> str:
    """What a compose response's ``guarantee`` must add when some terms are DQN models
    (``algorithm == "dqn"``), ``""`` when none is.

    A DQN model's q is a Q-network's estimate, not a converged Q-table, so no optimality is
    claimed for a solver that reads it (ex-zero-discount, greedy-k, dqn-greedy, transfer,
    gpi). ``exact`` and ``ex-nonzero-discount`` over *stored* rewards never read q: they stay
    optimal over the stored graph (the composed reward of every stored edge is the env's,
    recorded in training); ``scratch`` trains on those rewards and claims nothing either way.
    Rewards recovered from a DQN's q by the Bellman residual carry the network's error into
    every solver, so then nothing is claimed for any.
    """
    dqn = [i for i, m in enumerate(graph.meta) if m.algorithm == "dqn"]
    if not dqn:
        return ""
    names = ", ".join(
        f"model {graph.meta[i].model_id}" if graph.meta[i].model_id is not None else f"term {i}"
        for i in dqn
    )
    one = len(dqn) == 1
    which = f"{names} {'is a DQN model' if one else 'are DQN models'}"
    its = "its" if one else "their"
    recovered = [i for i in dqn if i < len(graph.stats.recovered) and graph.stats.recovered[i]]
    if recovered:
        return (f"; no optimality is claimed: {which}, with rewards recovered from {its} q, "
                "a Q-network's estimate")
    if solver in READS_REWARDS_ONLY:
        return (f"; {which}: {solver} reads only the stored rewards (the env's, recorded in "
                "training), never the network's q, so the statement above holds over the "
                "stored graph; no optimality is claimed for solvers that read a DQN model's q")
    return (f"; no optimality is claimed: {which}, and {solver} reads {its} q, a Q-network's "
            "estimate rather than a converged Q-table")


__all__ = ["GUARANTEE", "NAME", "READS_REWARDS_ONLY", "dqn_greedy", "dqn_note"]
