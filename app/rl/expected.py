"""Expected returns on a known stochastic model by finite-horizon dynamic programming.

The yardstick of the stochastic measures (a composed policy evaluated on the env's true ``P``,
its regret against the true optimum) and the oracle the tests hold ``exact`` to on an empirical
model. Deliberately plain: one Bellman backup per step left, over every outcome, in numpy.

The objective is the compose objective on a stochastic model: from the start, the expected
``Σ_{t<T} γ^t r(s_t, a_t, s_{t+1})``, where ``T`` is the step that enters a goal (goals are
absorbing: nothing more is earned), reaches a state with no available action, or ends the
``horizon``. So ``V_0 = 0``; ``V_k(s) = 0`` at a goal or a dead end; else
``V_k(s) = max_a Q_k(s, a)`` with ``Q_k(s, a) = Σ_s' P(s' | s, a) (r(s, a, s') + γ V_{k−1}(s'))``.

On an *empirical* model (counts recorded in an env) a non-goal state with no recorded action is
not a dead end but an open state: nothing is known past it. ``open_value=-inf`` values it as
``exact`` does on a stochastic model — ``−∞`` while steps remain, whatever γ — so no policy
enters one before its last step.

A policy acts by steps left: ``actions[k − 1, s]`` is its action at ``s`` with ``k`` steps left
(a stationary policy is one row, the same for every ``k``); ``-1`` is a state it says nothing
about (one a policy composed on recorded data never saw), where it acts uniformly at random
among the available actions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.core.mdp import FloatArray, IntArray, StochasticMDP


def backup(mdp: StochasticMDP, reward: FloatArray, values: FloatArray, gamma: float
           ) -> FloatArray:
    """``[n_states, n_actions]``: ``Σ_s' P(s' | s, a) (r(s, a, s') + γ V(s'))``, ``-inf``
    where the action is unavailable (and where an outcome's ``V(s')`` is, whatever γ)."""
    after = values[mdp.dst]
    future = np.where(np.isneginf(after), -np.inf, gamma * np.where(np.isneginf(after), 0.0,
                                                                     after))
    flat = np.bincount(mdp.outcome_sa, weights=mdp.prob * (reward + future),
                       minlength=len(mdp.sa_ptr) - 1)
    return np.where(mdp.valid, flat.reshape(mdp.n_states, mdp.n_actions), -np.inf)


@dataclass(frozen=True)
class Plan:
    """The optimal values and actions of a finite horizon."""

    values: FloatArray
    """``[horizon + 1, n_states]``: ``V_k`` for ``k`` steps left."""
    actions: IntArray
    """``[horizon, n_states]``: an optimal action with ``k`` steps left at row ``k − 1`` (the
    lowest of ties), ``-1`` at goals and dead ends."""
    start: int

    @property
    def value(self) -> float:
        """The optimal expected return from the start."""
        return float(self.values[-1, self.start])


Bools = np.ndarray[Any, np.dtype[np.bool_]]


def _ends(mdp: StochasticMDP) -> tuple[Bools, Bools]:
    """Goals, and the other states with no available action (dead or open ends)."""
    goal = np.zeros(mdp.n_states, dtype=bool)
    goal[mdp.goals] = True
    return goal, np.asarray(~mdp.valid.any(axis=1), dtype=bool) & ~goal


def optimal(mdp: StochasticMDP, reward: FloatArray, horizon: int | None = None,
            gamma: float = 1.0, start: int | None = None, open_value: float = 0.0) -> Plan:
    """Backward induction on the model's own ``P``: the best policy's expected return
    (``open_value``: module docstring)."""
    h = mdp.horizon if horizon is None else int(horizon)
    goal, end = _ends(mdp)
    stop = goal | end
    values = np.zeros((h + 1, mdp.n_states))
    actions = np.full((h, mdp.n_states), -1, dtype=np.int64)
    for k in range(1, h + 1):
        q = backup(mdp, reward, values[k - 1], gamma)
        best = np.argmax(q, axis=1)
        values[k] = np.where(goal, 0.0, np.where(end, open_value,
                                                 q[np.arange(mdp.n_states), best]))
        actions[k - 1] = np.where(stop | np.isneginf(values[k]), -1, best)
    return Plan(values, actions, mdp.start if start is None else int(start))


def evaluate(mdp: StochasticMDP, reward: FloatArray, actions: IntArray,
             horizon: int | None = None, gamma: float = 1.0) -> FloatArray:
    """``[n_states]``: the expected return of following ``actions`` (module docstring) for
    ``horizon`` steps from each state. An action the model does not have at a state the policy
    may reach is a ``ValueError``."""
    h = mdp.horizon if horizon is None else int(horizon)
    table = np.atleast_2d(np.asarray(actions, dtype=np.int64))
    if table.shape[1] != mdp.n_states or table.shape[0] not in (1, h):
        raise ValueError(f"a policy of shape {table.shape} for {mdp.n_states} states and "
                         f"horizon {h}: one row, or one per step left")
    goal, end = _ends(mdp)
    stop = goal | end
    valid = mdp.valid
    uniform = np.where(valid, 1.0, 0.0) / np.maximum(valid.sum(axis=1, keepdims=True), 1)
    values = np.zeros(mdp.n_states)
    for k in range(1, h + 1):
        row = table[0 if table.shape[0] == 1 else k - 1]
        q = backup(mdp, reward, values, gamma)
        given = row >= 0
        bad = given & ~stop & ~valid[np.arange(mdp.n_states), np.clip(row, 0, None)]
        bad |= given & (row >= mdp.n_actions)
        if bad.any():
            s = int(np.flatnonzero(bad)[0])
            raise ValueError(f"the policy takes action {int(row[s])} at state {s} with {k} "
                             "steps left, which the model does not have there")
        chosen = q[np.arange(mdp.n_states), np.clip(row, 0, mdp.n_actions - 1)]
        random = (uniform * np.where(valid, q, 0.0)).sum(axis=1)
        values = np.where(stop, 0.0, np.where(given, chosen, random))
    return values


def policy_value(mdp: StochasticMDP, reward: FloatArray, actions: IntArray,
                 horizon: int | None = None, gamma: float = 1.0, start: int | None = None
                 ) -> float:
    """The expected return of a policy from the start (:func:`evaluate`)."""
    return float(evaluate(mdp, reward, actions, horizon, gamma)[
        mdp.start if start is None else int(start)])


def policy_table(entries: Iterable[Mapping[str, Any]], n_states: int, horizon: int
                 ) -> IntArray:
    """``[horizon, n_states]`` actions from a compose answer's ``policy`` (``{state,
    steps_left, action}``; ``steps_left`` ``None`` or ``-1``: any steps left, unless the state
    has a row for that ``k``), ``-1`` elsewhere."""
    table = np.full((horizon, n_states), -1, dtype=np.int64)
    rows = [(int(e["state"]), -1 if e.get("steps_left") is None else int(e["steps_left"]),
             int(e["action"])) for e in entries]
    for s, k, a in sorted(rows, key=lambda row: row[1] != -1):  # "any" first, then each k
        if k == -1:
            table[:, s] = a
        elif 1 <= k <= horizon:
            table[k - 1, s] = a
    return table
