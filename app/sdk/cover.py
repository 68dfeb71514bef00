"""``cover``: directed exploration that tries every reachable ``(s, a)`` in the fewest env steps.

qstore's fronts and composes are exact over what was recorded, so a record's job is to hold
every reachable ``(s, a)`` — on a deterministic env once (then every weighting and both fronts
are exact), on a stochastic one ``min_visits`` times and then as often as the composed
policies need. A random walk spends almost all its steps where it has been; ``cover`` plans
over what it has recorded so far and walks only to what it still needs:

- **deterministic**: breadth-first over the known edges from the current state to the nearest
  state with an untried action (within the steps the episode has left), walk there, try it,
  continue from where it lands. Reset only when the episode ends or nothing untried is
  reachable from here; stop when nothing untried is reachable from the start either.
- **stochastic**, in two phases. *Coverage* (R-max's known-state MDP, Brafman & Tennenholtz
  2002): a pair visited fewer than ``min_visits`` times is *unknown* and worth 1 on arrival; a
  known pair is worth ``γ · Σ_s' P̂(s' | s, a) V(s')`` on the counts so far, and an episode's end
  leads back to the reset state (a reset costs no step). Value iteration on that MDP walks, by
  the likeliest short way, to the nearest unknown pair; at a state with unknown pairs it takes
  the least visited; it replans only when the known pairs or states change. *Refinement*
  (optimism in the face of uncertainty, towards the pairs the composed policies use): for
  each weighting in turn — each reward component alone, and their sum — it acts, by steps
  left, on ``Q̂_k(s, a) + c · spread(s, a) / √n(s, a)`` from backward induction on ``P̂``, so
  its samples go where a good policy of that weighting goes and to the actions that might
  still beat its choice; it stops once every pair that weighting's greedy policy takes with
  probability ≥ ``support`` has ``refine_visits`` visits.

Why: qstore records for *every* weighting of the reward components, chosen after the record,
so coverage first gives every pair some visits (a composed policy may depend on any), and the
refinement spends the rest where policies of the components and their sum actually go,
which is where ``P̂``'s errors cost return; a uniform target on every pair (the simulation of
issue 20: m ≈ 1 000 each) spends most of its samples on pairs no good policy takes. The
defaults (:data:`STOCHASTIC_MIN_VISITS`, ``refine_visits``) are the ones measured on FrozenLake
8×8 in ``docs/explore.md``.

Both need only ``reset`` and ``step``: returning to a state replays a recorded action sequence
from where the agent stands (after a reset, the start), never a saved env state. Seeded: ties
between equally visited pairs go to the lowest action, and the driver's first reset gets the
seed.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from app.core.mdp import FloatArray, StochasticMDP
from app.rl.expected import backup


class SteppedEnv(Protocol):
    """What cover needs of the env it explores (:class:`app.sdk.recording.RecordEdges` is
    one): Gymnasium's ``reset`` and ``step``, the state id the last of them reached, and the
    env's action range."""

    @property
    def stochastic(self) -> bool: ...

    @property
    def n_actions(self) -> int: ...

    @property
    def action_start(self) -> int: ...

    @property
    def state(self) -> int: ...

    def reset(self, *, seed: int | None = None) -> tuple[Any, dict[str, Any]]: ...

    def step(self, action: int) -> tuple[Any, Any, bool, bool, dict[str, Any]]: ...

STOCHASTIC_MIN_VISITS = 10
"""Visits per ``(s, a)`` on a stochastic env unless told otherwise (measured:
``docs/explore.md``)."""


@dataclass(frozen=True)
class CoverConfig:
    """The exploration's hyperparameters."""

    min_visits: int | None = None
    """Visits each reachable ``(s, a)`` needs: ``None`` is 1 on a deterministic env (one try is
    the whole model) and :data:`STOCHASTIC_MIN_VISITS` on a stochastic one."""
    gamma: float = 0.9
    """The stochastic planner's discount: how much a nearer unknown pair is preferred to a
    farther one (0.9: ten steps away is worth a third of one step away)."""
    sweeps: int = 300
    """Most value-iteration sweeps a replan takes (it stops sooner once values move < 1e-6)."""
    replan_every: int = 10
    """Episodes between two refinement plans (and checks of its stopping rule)."""
    confidence: float = 1.0
    """The refinement's width of ``Q̂(s, a)``: ``confidence · spread(s, a) / √n(s, a)``, the
    spread the range of ``r + V̂(s')`` over the outcomes seen (0 where one outcome was)."""
    support: float = 0.05
    refine_visits: int = 1_000
    """The refinement stops once, for every weighting, each pair its greedy policy on ``P̂``
    takes with probability ≥ ``support`` (from the start, at some step) has this many visits:
    a simulation sampling every pair m times reached 0.99 of FrozenLake 8×8's optimum from
    m ≈ 1 000 (issue 20); the optimism puts those samples where the policies go."""

    def __post_init__(self) -> None:
        if self.min_visits is not None and self.min_visits < 1:
            raise ValueError(f"min-visits must be ≥ 1, not {self.min_visits}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"the planner's gamma must be in (0, 1), not {self.gamma}")

    def target(self, stochastic: bool) -> int:
        """The visit target on an env of these dynamics."""
        if self.min_visits is not None:
            return self.min_visits
        return STOCHASTIC_MIN_VISITS if stochastic else 1


@dataclass
class Coverage:
    """Where a cover run stands."""

    states: int
    """Non-terminal states seen."""
    pairs: int
    """Their available ``(s, a)``: the pairs known to exist."""
    covered: int
    """Pairs at the visit target."""
    min_visits: int
    complete: bool = False
    """Every pair reachable from the start is at the target (no cap stopped the run)."""


class Cover:
    """What the recorded graph says, and the action that heads for what it still lacks."""

    def __init__(self, stochastic: bool, config: CoverConfig, n_actions: int,
                 horizon: int | None) -> None:
        self.stochastic = stochastic
        self.n_actions = n_actions
        self.horizon = horizon
        self.config = config
        self.target = config.target(stochastic)
        self.allowed: dict[int, tuple[int, ...]] = {}
        """Each non-terminal state seen → its available actions."""
        self.terminal: set[int] = set()
        """States whose entry ended an episode (goals: nothing to try there)."""
        self.visits: Counter[tuple[int, int]] = Counter()
        self.outcomes: dict[tuple[int, int], Counter[int]] = {}
        """``(s, a) → s' → n(s, a, s')``."""
        self.covered = 0
        self.n_pairs = 0
        self.rewards: dict[tuple[int, int, int], Any] = {}
        """``(s, a, s') → its reward`` (a number, or a vector of the components)."""
        self.reset_state: int | None = None
        self.episodes = 0
        self._refine: _Refine | None = None
        self.refined = False
        """Every weighting's likely pairs have ``refine_visits``: nothing left to sample."""
        self._plan: deque[int] = deque()
        self._values: dict[int, float] | None = None
        """The stochastic planner's ``V``, ``None`` once a replan is due."""

    # --- what was seen ---------------------------------------------------------------------

    def see(self, s: int, allowed: tuple[int, ...], *, at_reset: bool = False) -> None:
        """State ``s`` observed with these available actions (a terminal one is never seen)."""
        if s not in self.allowed and s not in self.terminal:
            self.allowed[s] = allowed
            self.n_pairs += len(allowed)
            self._values = None
            self._refine = None  # a plan over the states it knew
        if at_reset:
            self.reset_state = s
            self._plan.clear()
            if self.stochastic and self.remaining == 0 and not self.refined and (
                    self._refine is None or self.episodes % self.config.replan_every == 0):
                self._replan_refinement()
            self.episodes += 1

    def update(self, s: int, a: int, s2: int, reward: Any, terminated: bool) -> None:
        """One transition the env made."""
        self.rewards[s, a, s2] = reward
        self.visits[s, a] += 1
        self.outcomes.setdefault((s, a), Counter())[s2] += 1
        if self.visits[s, a] == self.target:
            self.covered += 1
            self._values = None
        if terminated and s2 not in self.terminal:
            self.terminal.add(s2)
            # a state seen before it was seen to end an episode has nothing to try after all
            for b in self.allowed.pop(s2, ()):
                self.covered -= self.visits[s2, b] >= self.target
                self.n_pairs -= 1
            self._values = None

    def untried(self, s: int) -> list[int]:
        """``s``'s available actions below the visit target, least visited first."""
        under = [a for a in self.allowed.get(s, ()) if self.visits[s, a] < self.target]
        return sorted(under, key=lambda a: (self.visits[s, a], a))

    def coverage(self) -> Coverage:
        return Coverage(states=len(self.allowed), pairs=self.n_pairs, covered=self.covered,
                        min_visits=self.target)

    @property
    def remaining(self) -> int:
        """Pairs seen below the visit target."""
        return self.n_pairs - self.covered

    # --- the next action -------------------------------------------------------------------

    def act(self, s: int, steps_left: int | None) -> int | None:
        """The action to take at ``s`` (the current state), ``None`` if nothing the record
        lacks is reachable from here within ``steps_left`` steps (``None``: no limit)."""
        if s in self.terminal:
            return None
        if not self.stochastic:
            if not self._plan:
                self._plan = deque(self._nearest_untried(s, steps_left) or ())
            return self._plan.popleft() if self._plan else None
        under = self.untried(s)
        if under:
            return under[0]
        if self.remaining:
            return self._steer(s)
        if self.refined or self._refine is None:
            return None
        return self._refine.act(s, steps_left)

    def _nearest_untried(self, s: int, steps_left: int | None) -> list[int] | None:
        """Breadth-first over the tried edges: the actions to the nearest untried pair."""
        parent: dict[int, tuple[int, int] | None] = {s: None}
        depth = {s: 0}
        queue = deque([s])
        while queue:
            u = queue.popleft()
            if steps_left is not None and depth[u] >= steps_left:
                continue  # its own try would come after the episode's last step
            under = self.untried(u)
            if under:
                path = [under[0]]
                while (link := parent[u]) is not None:
                    u, a = link
                    path.append(a)
                return path[::-1]
            for a in self.allowed.get(u, ()):
                nxt = self.outcomes.get((u, a))
                if nxt is None:
                    continue
                (v,) = nxt  # deterministic: one successor
                if v not in parent and v not in self.terminal:
                    parent[v] = (u, a)
                    depth[v] = depth[u] + 1
                    queue.append(v)
        return None

    def _steer(self, s: int) -> int | None:
        """The stochastic planner's best action at a state whose pairs are all known."""
        values = self._values if self._values is not None else self._replan()
        best, best_q = None, 0.0
        for a in self.allowed.get(s, ()):
            q = self._q(s, a, values)
            if q > best_q + 1e-12:
                best, best_q = a, q
        return best

    def _q(self, s: int, a: int, values: dict[int, float]) -> float:
        if self.visits[s, a] < self.target:
            return 1.0
        counts = self.outcomes[s, a]
        n = self.visits[s, a]
        return self.config.gamma * sum(c * self._value_after(v, values)
                                       for v, c in counts.items()) / n

    def _value_after(self, v: int, values: dict[int, float]) -> float:
        if v in self.terminal:  # the episode ends; the next starts at the reset state
            return values.get(self.reset_state, 0.0) if self.reset_state is not None else 0.0
        return values[v]

    def _replan(self) -> dict[int, float]:
        """Value iteration on the known-state MDP, vectorized over the known pairs."""
        states = list(self.allowed)
        index = {s: i for i, s in enumerate(states)}
        n = len(states)
        # an outcome that ends the episode leads to the reset state (n, worth 0, if none)
        ended = n if self.reset_state is None else index.get(self.reset_state, n)
        fixed = np.zeros(n)  # a state with an unknown pair is worth 1 whatever else it has
        pair_src: list[int] = []
        rows: list[int] = []
        dst: list[int] = []
        prob: list[float] = []
        for s in states:
            for a in self.allowed[s]:
                if self.visits[s, a] < self.target:
                    fixed[index[s]] = 1.0
                    continue
                total = self.visits[s, a]
                for v, c in self.outcomes[s, a].items():
                    rows.append(len(pair_src))
                    dst.append(ended if v in self.terminal else index[v])
                    prob.append(c / total)
                pair_src.append(index[s])
        row_a, dst_a, prob_a = np.array(rows, np.int64), np.array(dst, np.int64), np.array(prob)
        src_a = np.array(pair_src, np.int64)
        values = fixed.copy()
        for _ in range(self.config.sweeps):
            after = np.append(values, 0.0)[dst_a]
            q = self.config.gamma * np.bincount(row_a, weights=prob_a * after,
                                                minlength=len(src_a))
            new = fixed.copy()
            np.maximum.at(new, src_a, q)
            moved = float(np.max(np.abs(new - values))) if n else 0.0
            values = new
            if moved < 1e-6:
                break
        self._values = {s: float(values[i]) for i, s in enumerate(states)}
        return self._values


    # --- the refinement: optimism on P̂, where the composed policies go ----------------------

    def _model(self) -> tuple[StochasticMDP, dict[int, int], FloatArray]:
        """``P̂`` over dense state ids, and each outcome's reward vector."""
        states = [*self.allowed, *sorted(self.terminal)]
        index = {s: i for i, s in enumerate(states)}
        keys = [(s, a, v) for (s, a), outs in self.outcomes.items() if s in self.allowed
                for v in outs]
        src, action, dst = (np.array([f(k) for k in keys], dtype=np.int64) for f in (
            lambda k: index[k[0]], lambda k: k[1], lambda k: index[k[2]]))
        counts = np.array([self.outcomes[s, a][v] for s, a, v in keys], dtype=np.float64)
        rewards = np.array([np.atleast_1d(self.rewards[k]) for k in keys], dtype=np.float64)
        assert self.reset_state is not None and self.horizon is not None
        mdp = StochasticMDP.from_outcomes(
            name="cover", kind="empirical", n_states=len(states),
            action_names=tuple(str(a) for a in range(self.n_actions)), src=src,
            action=action, dst=dst, prob=counts,
            rewards={str(i): rewards[:, i] for i in range(rewards.shape[1])},
            start=index[self.reset_state],
            goals=np.array([index[s] for s in sorted(self.terminal)], dtype=np.int64),
            horizon=self.horizon)
        return mdp, index, np.stack([mdp.rewards[str(i)] for i in range(rewards.shape[1])], 1)

    def _replan_refinement(self) -> None:
        """The next weighting's optimistic plan; ``refined`` once every weighting's likely
        choices are confident."""
        mdp, index, rewards = self._model()
        k = rewards.shape[1]
        weightings = [np.ones(1)] if k == 1 else [*np.eye(k), np.ones(k)]
        visits = np.zeros(len(mdp.sa_ptr) - 1)
        for (s, a), n in self.visits.items():
            if s in self.allowed:
                visits[index[s] * self.n_actions + a] = n
        plans = [_Refine.plan(mdp, rewards @ w, visits, self.config, index) for w in weightings]
        if all(p.confident for p in plans):
            self.refined = True
            return
        self._refine = plans[(self.episodes // self.config.replan_every) % len(plans)]


class _Refine:
    """One weighting's optimistic plan on ``P̂``: ``Q̂_k(s, a) + width(s, a)`` by steps left."""

    def __init__(self, q: FloatArray, width: FloatArray, index: dict[int, int],
                 confident: bool) -> None:
        self.q, self.width, self.index, self.confident = q, width, index, confident

    @classmethod
    def plan(cls, mdp: StochasticMDP, reward: FloatArray, visits: FloatArray,
             config: CoverConfig, index: dict[int, int]) -> _Refine:
        h, n_s, n_a = mdp.horizon, mdp.n_states, mdp.n_actions
        valid = mdp.valid
        q = np.empty((h, n_s, n_a))
        values = np.zeros(n_s)
        for k in range(h):
            q[k] = backup(mdp, reward, values, 1.0)
            values = np.where(valid.any(axis=1), q[k].max(axis=1, initial=-np.inf), 0.0)
        # the spread of r + V̂(s') over each pair's outcomes: how far one sample may move Q̂
        after = reward + values[mdp.dst]
        starts = mdp.sa_ptr[:-1]
        has = np.diff(mdp.sa_ptr) > 0
        spread = np.zeros(len(starts))
        if mdp.n_outcomes:
            hi = np.maximum.reduceat(after, np.minimum(starts, mdp.n_outcomes - 1))
            lo = np.minimum.reduceat(after, np.minimum(starts, mdp.n_outcomes - 1))
            spread = np.where(has, hi - lo, 0.0)
        width = (config.confidence * spread / np.sqrt(np.maximum(visits, 1.0))).reshape(n_s, n_a)
        return cls(q, width, index, cls._least_used(mdp, q, visits, config.support)
                   >= config.refine_visits)

    @staticmethod
    def _least_used(mdp: StochasticMDP, q: FloatArray, visits: FloatArray, support: float
                    ) -> float:
        """The fewest visits of a pair the greedy policy takes with probability ≥
        ``support`` (on ``P̂``, from the start, at some step)."""
        n_a = mdp.n_actions
        least = np.inf
        reach = np.zeros(mdp.n_states)
        reach[mdp.start] = 1.0
        sa = mdp.outcome_sa
        for k in range(mdp.horizon - 1, -1, -1):
            qk = q[k]
            acting = np.isfinite(qk).any(axis=1)
            best = np.argmax(qk, axis=1)
            likely = np.flatnonzero(acting & (reach >= support))
            if len(likely):
                least = min(least, float(visits[likely * n_a + best[likely]].min()))
            chosen = np.zeros(mdp.n_states * n_a, dtype=bool)
            live = np.flatnonzero(acting)
            chosen[live * n_a + best[live]] = True
            mask = chosen[sa]
            reach = np.bincount(mdp.dst[mask], weights=reach[sa[mask] // n_a] * mdp.prob[mask],
                                minlength=mdp.n_states).astype(np.float64)
        return least

    def act(self, s: int, steps_left: int | None) -> int | None:
        h = self.q.shape[0]
        k = h if steps_left is None else min(max(steps_left, 1), h)
        row = self.q[k - 1, self.index[s]] + self.width[self.index[s]]
        if not np.isfinite(row).any():
            return None
        return int(np.argmax(row))


def allowed_actions(info: dict[str, Any], n_actions: int) -> tuple[int, ...]:
    """The actions of the env's ``info["action_mask"]`` (Gymnasium's convention), else all."""
    mask = info.get("action_mask")
    if mask is not None:
        allowed = np.flatnonzero(np.asarray(mask)[:n_actions])
        if len(allowed):
            return tuple(int(a) for a in allowed)
    return tuple(range(n_actions))


@dataclass
class CoverRun:
    """What :func:`explore` did."""

    steps: int
    episodes: int
    returns: list[Any]
    coverage: Coverage
    stopped: str
    """``complete``; ``out of reach`` (pairs seen that no walk from the start reaches within
    the horizon); or the cap that ended it: ``max-steps``, ``episodes``."""


def explore(env: SteppedEnv, config: CoverConfig, *, seed: int, horizon: int | None,
            episodes: int | None = None, max_steps: int | None = None,
            on_step: Callable[[Cover, int], None] | None = None) -> CoverRun:
    """Run cover in the recording env until every reachable pair is at the target, or a cap
    (``episodes``, ``max_steps`` env steps in all) ends it. ``horizon``: the most steps an
    episode takes (the registered one). ``on_step(cover, steps)`` after each step (the
    progress bar; the bench's curves)."""
    cover = Cover(env.stochastic, config, env.n_actions, horizon)
    steps, done_episodes, returns = 0, 0, []
    stopped = "complete"
    while True:
        if episodes is not None and done_episodes >= episodes:
            stopped = "episodes"
            break
        if max_steps is not None and steps >= max_steps:
            stopped = "max-steps"
            break
        _, info = env.reset(seed=seed if done_episodes == 0 and steps == 0 else None)
        s = env.state
        cover.see(s, allowed_actions(info, env.n_actions), at_reset=True)
        total: Any = 0.0
        t = 0
        while max_steps is None or steps < max_steps:
            a = cover.act(s, None if horizon is None else horizon - t)
            if a is None:
                break
            _, reward, terminated, truncated, info = env.step(a + env.action_start)
            s2 = env.state
            total = total + np.asarray(reward, dtype=np.float64)
            steps += 1
            t += 1
            cover.update(s, a, s2, reward, bool(terminated))
            if not terminated:
                cover.see(s2, allowed_actions(info, env.n_actions))
            if on_step is not None:
                on_step(cover, steps)
            s = s2
            if terminated or truncated or (horizon is not None and t >= horizon):
                break
        if t:
            done_episodes += 1
            returns.append(total)
        else:  # nothing the record lacks is reachable from the start
            stopped = "complete" if cover.remaining == 0 else "out of reach"
            break
    coverage = cover.coverage()
    coverage.complete = stopped == "complete"
    return CoverRun(steps, done_episodes, returns, coverage, stopped)
