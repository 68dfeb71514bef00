"""Record any agent: a Gymnasium wrapper that streams the edges of whatever trains inside it.

``RecordEdges(env, client, model)`` sits between an agent and a discrete env. Every step
``(s, a, s', reward)`` it sees becomes an edge of the model: ``s`` and ``s'`` are the
observations' state ids under the codec of the model's env — the registry's, for an env of a
known kind (``gymnasium``, ``mo-gymnasium``, ``grid``…), else the observation space's
(:mod:`app.envs.codec`: Discrete → the int, MultiDiscrete, tuples and small integer arrays →
mixed-radix ids) —, ``reward`` the env's reward — a number, or for a model with k components
the env's vector of k (an MO-Gymnasium env's) — and ``visits`` how often the agent took ``a``
in ``s`` and landed in ``s'``. On an env registered as deterministic a second successor of one
``(s, a)`` is an error (:class:`NondeterministicEnv`); on a stochastic one (``dynamics:
"stochastic"``) every successor observed is its own edge with its absolute count n(s, a, s'),
and its reward must be one number (or vector) per ``(s, a, s')`` — qstore's model —, else
:class:`InconsistentReward`. The edges that changed are sent every ``batch_edges`` changes and on
:meth:`RecordEdges.flush`; :meth:`RecordEdges.close` sends the rest and seals the model.
Values are absolute (latest reward, total visits), so the client's retries of a failed batch
are harmless. Edges carry no ``q``: the agent's values are its own business, and ``exact``
composes from rewards.

A step whose ``info["invalid"]`` is set is not recorded: it is the no-op by which
:class:`~app.rl.gym_env.TabularEnv` answers an unavailable action, no transition of the env.
``qstore record`` (:func:`record`) runs an env of any kind qstore knows: imported by id, or
built in (a grid, with or without slip), as :func:`gym_env_of` makes it.

A wrapper needs ``gymnasium`` (the extra ``gym``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from tqdm import tqdm

from app.envs.codec import Codec, UnsupportedSpace, codec_for_space
from app.sdk.client import Client
from app.sdk.cover import Coverage, CoverConfig, allowed_actions, explore

Reward = float | tuple[float, ...]


class NondeterministicEnv(ValueError):
    """A state-action pair led to two different next states in an env registered as
    deterministic."""


class InconsistentReward(ValueError):
    """One transition ``(s, a, s')`` of a stochastic env earned two different rewards."""


def _reward(value: Any) -> Reward:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return float(arr)
    if arr.ndim != 1:
        raise ValueError(f"a reward is a number or a vector, not an array of shape {arr.shape}")
    return tuple(arr.tolist())


def _discrete(space: Any) -> tuple[int, int]:
    """``(n, start)`` of a ``Discrete`` action space."""
    if type(space).__name__ != "Discrete":
        raise UnsupportedSpace(f"{space!r} is not Discrete: qstore records discrete actions")
    return int(space.n), int(space.start)


def registered_codec(env: dict[str, Any]) -> Codec | None:
    """The registry's codec of a registered env (``GET /envs/{name}``), ``None`` for an env
    registered by hand (no known kind)."""
    kind = env.get("kind")
    if kind is None:
        return None
    from app.envs.registry import codec, is_known

    return codec(kind, env.get("params")) if is_known(kind) else None


class RecordEdges(gymnasium.Wrapper[Any, Any, Any, Any]):
    """Stream the transitions of whatever agent steps this env into model ``model``."""

    def __init__(
        self, env: gymnasium.Env[Any, Any], client: Client, model: int, *,
        codec: Codec | None = None, batch_edges: int = 5_000, seal: bool = True,
    ) -> None:
        super().__init__(env)
        self.client = client
        self.model = int(model)
        info = client.get_model(self.model)
        self.components: list[str] | None = info.get("components")
        registered = client.get_env(info["env"])
        self.codec = codec or registered_codec(registered) \
            or codec_for_space(env.observation_space)
        self.stochastic = registered.get("dynamics") == "stochastic"
        """The model's env is stochastic: an ``(s, a)`` may have several successors."""
        self.batch_edges = max(int(batch_edges), 1)
        self.seal_on_close = seal
        self.n_actions, self.action_start = _discrete(env.action_space)
        """The first action (``Discrete(n, start)``): qstore's action ids start at 0."""
        self.edges: dict[tuple[int, int, int], tuple[Reward, int]] = {}
        """``(s, a, s') → (reward, visits n(s, a, s'))``: everything recorded so far."""
        self._successor: dict[tuple[int, int], int] = {}
        """A deterministic env's one ``s'`` of each ``(s, a)`` seen."""
        self._dirty: set[tuple[int, int, int]] = set()
        self._state: int | None = None
        self.sent = 0
        """Edge lines the server accepted (an edge sent twice counts twice)."""
        self.steps = 0
        self.closed = False

    @property
    def state(self) -> int:
        """The id of the current observation (after :meth:`reset`)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._state = self.codec.encode(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        s2 = self.codec.encode(obs)
        if not info.get("invalid"):  # an unavailable action's no-op is no transition
            self.record(self._state, int(action) - self.action_start, s2, reward)
        self._state = s2
        return obs, reward, terminated, truncated, info

    def record(self, s: int, a: int, s2: int, reward: Any) -> None:
        """One transition; sends a batch once ``batch_edges`` edges changed."""
        value = self._checked(_reward(reward))
        if not self.stochastic:
            before = self._successor.setdefault((s, a), s2)
            if before != s2:
                raise NondeterministicEnv(
                    f"state {s} ({self.codec.decode_json(s)}), action {a} led to {before} and "
                    f"then to {s2}: the env is not deterministic; register it with dynamics "
                    "\"stochastic\" to record every successor with its count")
        key = (s, a, s2)
        old = self.edges.get(key)
        if old is not None and self.stochastic and old[0] != value:
            raise InconsistentReward(
                f"state {s} ({self.codec.decode_json(s)}), action {a}, next state {s2} earned "
                f"{old[0]!r} and then {value!r}: qstore's rewards are functions of (s, a, s')")
        self.edges[key] = (value, (old[1] if old else 0) + 1)
        self._dirty.add(key)
        self.steps += 1
        if len(self._dirty) >= self.batch_edges:
            self.flush()

    def _checked(self, reward: Reward) -> Reward:
        if isinstance(reward, float) and self.components is not None and \
                len(self.components) == 1:
            return (reward,)  # a one-component model of a scalar env
        k = None if isinstance(reward, float) else len(reward)
        want = None if self.components is None else len(self.components)
        if k != want:
            has = ("one reward" if want is None
                   else f"{want} components ({', '.join(self.components or [])})")
            got = "a number" if k is None else f"a vector of {k}"
            raise ValueError(f"model {self.model} has {has}, but the env's reward is {got}")
        return reward

    def flush(self) -> int:
        """Send the edges that changed since the last flush; returns how many were sent."""
        keys = sorted(self._dirty)
        for lo in range(0, len(keys), self.batch_edges):
            part = keys[lo:lo + self.batch_edges]
            self.sent += self.client.post_edges(self.model, self._ndjson(part))
            self._dirty.difference_update(part)
        return len(keys)

    def _ndjson(self, keys: list[tuple[int, int, int]]) -> bytes:
        lines = []
        for s, a, dst in keys:
            reward, visits = self.edges[(s, a, dst)]
            r = repr(reward) if isinstance(reward, float) else f"[{','.join(map(repr, reward))}]"
            lines.append(f'{{"src":{s},"action":{a},"dst":{dst},"reward":{r},"visits":{visits}}}\n')
        return "".join(lines).encode()

    def close(self) -> None:
        """Send what is left, seal the model (unless ``seal=False``), close the env. Closing
        twice does nothing more."""
        if not self.closed:
            self.flush()
            if self.seal_on_close:
                self.client.seal(self.model)
            self.closed = True
        super().close()


# --- qstore record: run a policy in an env, record one model ---------------------------------


POLICIES = ("random", "epsilon-greedy", "cover")
"""``qstore record --policy``."""
EPISODES = 5_000
"""``random`` and ``epsilon-greedy``'s episodes unless told (``cover`` stops by itself)."""


@dataclass(frozen=True)
class RecordConfig:
    episodes: int | None = None
    """A cap on episodes; ``None``: :data:`EPISODES`, or for ``cover`` none."""
    seed: int = 0
    policy: str = "random"
    """``random``: uniform actions. ``epsilon-greedy``: Q-learning on ``Σ weights·reward``
    (α, γ below), acting greedily but for a uniform action with probability ``epsilon``.
    ``cover``: directed exploration to every reachable ``(s, a)`` (:mod:`app.sdk.cover`)."""
    max_steps: int | None = None
    """A cap on env steps in all."""
    min_visits: int | None = None
    """``cover``'s visit target per ``(s, a)`` (``None``: :class:`~app.sdk.cover.CoverConfig`'s)."""
    epsilon: float = 0.1
    alpha: float = 0.1
    gamma: float = 0.99
    weights: tuple[float, ...] | None = None
    """``epsilon-greedy`` on a vector reward: the scalarization it learns (default: all 1)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(POLICIES)}, not {self.policy!r}")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError("episodes must be ≥ 1")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError("max-steps must be ≥ 1")
        if self.min_visits is not None and self.policy != "cover":
            raise ValueError("min-visits is the visit target of --policy cover")
        self.cover  # noqa: B018 - its own checks (min-visits ≥ 1)

    @property
    def cover(self) -> CoverConfig:
        return CoverConfig(min_visits=self.min_visits)

    @property
    def episode_cap(self) -> int | None:
        if self.episodes is not None or self.policy == "cover":
            return self.episodes
        return EPISODES
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError("epsilon must be in [0, 1]")


@dataclass
class RecordResult:
    episodes: int
    steps: int
    edges: int
    returns: list[Reward] = field(default_factory=list)
    """Each episode's undiscounted return (a vector for a vector reward)."""
    coverage: Coverage | None = None
    """``cover``'s: states, pairs, pairs at the target."""
    stopped: str = ""
    """Why the run ended: ``complete`` (cover), ``out of reach``, ``max-steps``, ``episodes``."""


class _EpsilonGreedy:
    """Tabular Q-learning on a scalarized reward, over the codec's state ids."""

    def __init__(self, n_actions: int, config: RecordConfig, rng: np.random.Generator) -> None:
        self.n_actions = n_actions
        self.config = config
        self.rng = rng
        self.q: dict[int, np.ndarray[Any, np.dtype[np.float64]]] = {}

    def _values(self, s: int) -> np.ndarray[Any, np.dtype[np.float64]]:
        return self.q.setdefault(s, np.zeros(self.n_actions))

    def act(self, s: int, allowed: np.ndarray[Any, np.dtype[np.int64]]) -> int:
        if self.rng.random() < self.config.epsilon:
            return int(self.rng.choice(allowed))
        values = self._values(s)[allowed]
        best = allowed[values == values.max()]
        return int(self.rng.choice(best))

    def learn(self, s: int, a: int, reward: Reward, s2: int, terminated: bool) -> None:
        r = np.asarray(reward, dtype=np.float64)
        weights = self.config.weights
        scalar = float(r if r.ndim == 0 else r @ (np.ones_like(r) if weights is None
                                                   else np.asarray(weights)))
        target = scalar + (0.0 if terminated else self.config.gamma * self._values(s2).max())
        values = self._values(s)
        values[a] += self.config.alpha * (target - values[a])


def run_policy(env: RecordEdges, config: RecordConfig, horizon: int | None = None,
               progress: bool = True, desc: str = "record") -> RecordResult:
    """Run ``config.policy`` in the recording env for its episodes (or steps), each of at
    most ``horizon`` steps (``None``: until it terminates or truncates); ``cover`` until it has
    every reachable pair. Every policy chooses among the actions of the env's
    ``info["action_mask"]`` where it gives one. Seeded: the first reset gets ``config.seed``,
    and so does the policy's generator."""
    if config.policy == "cover":
        return _run_cover(env, config, horizon, progress, desc)
    rng = np.random.default_rng(config.seed)
    n_actions = env.n_actions
    agent = _EpsilonGreedy(n_actions, config, rng) if config.policy == "epsilon-greedy" else None
    result = RecordResult(episodes=0, steps=0, edges=0)
    episodes = config.episode_cap or EPISODES
    bar = tqdm(total=episodes, desc=desc, unit="ep", disable=not progress)
    for episode in range(episodes):
        if config.max_steps is not None and result.steps >= config.max_steps:
            result.stopped = "max-steps"
            break
        _, info = env.reset(seed=config.seed if episode == 0 else None)
        total: Any = 0.0
        steps, done = 0, False
        while not done and (horizon is None or steps < horizon) and (
                config.max_steps is None or result.steps + steps < config.max_steps):
            s = env.state
            allowed = np.asarray(allowed_actions(info, n_actions))
            a = agent.act(s, allowed) if agent is not None else int(rng.choice(allowed))
            _, reward, terminated, truncated, info = env.step(a + env.action_start)
            if agent is not None:
                agent.learn(s, a, _reward(reward), env.state, terminated)
            total = total + np.asarray(reward, dtype=np.float64)
            steps += 1
            done = terminated or truncated
        result.steps += steps
        result.episodes += 1
        result.returns.append(_reward(total))
        bar.update(1)
        if episode % 50 == 0 or episode == episodes - 1:
            bar.set_postfix(edges=len(env.edges), sent=env.sent)
    bar.close()
    result.edges = len(env.edges)
    result.stopped = result.stopped or "episodes"
    return result


def _run_cover(env: RecordEdges, config: RecordConfig, horizon: int | None, progress: bool,
               desc: str) -> RecordResult:
    """``cover`` (:func:`app.sdk.cover.explore`), its bar the pairs at the target of those known."""
    bar = tqdm(total=0, desc=desc, unit="pair", disable=not progress)

    def show(cover: Any, steps: int) -> None:
        if steps % 200 == 0:
            now = cover.coverage()
            bar.total, bar.n = now.pairs, now.covered
            bar.set_postfix(steps=steps, states=now.states, refresh=True)

    run = explore(env, config.cover, seed=config.seed, horizon=horizon,
                  episodes=config.episode_cap, max_steps=config.max_steps,
                  on_step=show if progress else None)
    bar.total, bar.n = run.coverage.pairs, run.coverage.covered
    bar.close()
    return RecordResult(episodes=run.episodes, steps=run.steps, edges=len(env.edges),
                        returns=[_reward(r) for r in run.returns], coverage=run.coverage,
                        stopped=run.stopped)


def gym_env_of(env: dict[str, Any]) -> gymnasium.Env[Any, Any]:
    """A registered env (``GET /envs/{name}``) as a Gymnasium env: the one its kind makes
    (:meth:`~app.envs.registry.EnvKind.gym_env`: the env it was imported from by id), or
    else :class:`~app.rl.gym_env.TabularEnv` over the model the kind builds from its params,
    each step's reward the vector of the env's ``reward_names`` (its tasks), its start, goals
    and horizon the registered ones."""
    kind = env.get("kind")
    params = env.get("params") or {}
    from app.envs.registry import build, get_kind, is_known

    if kind is None or not is_known(kind):
        raise ValueError(f"env {env['name']} is of kind {kind or 'none (registered by hand)'}: "
                         "qstore record runs an env whose kind qstore knows (imported by id, "
                         "or built in), whose model it can step")
    made = get_kind(kind).gym_env(params)
    if made is not None:
        return made
    from app.rl.gym_env import TabularEnv

    model = build(kind, params).outcomes
    names = list(env.get("reward_names") or model.rewards)
    missing = [n for n in names if n not in model.rewards]
    if missing:
        raise ValueError(f"env {env['name']} names rewards {', '.join(missing)} that its "
                         f"{kind} model has not (it has {', '.join(model.rewards)})")
    model = replace(model, name=env["name"], start=int(env["start"]),
                    goals=np.array(sorted(env["goals"]), dtype=np.int64),
                    horizon=int(env["horizon"]))
    reward = np.stack([model.rewards[n] for n in names], axis=1)
    return TabularEnv(model, reward, reward_scale=1.0)


def record(client: Client, env_name: str, config: RecordConfig, task: str = "explore",
           batch_edges: int = 5_000, progress: bool = True
           ) -> tuple[dict[str, Any], RecordResult]:
    """``qstore record``: one model of ``env_name`` with the env's reward components, recorded
    while ``config.policy`` runs in the env; returns the sealed model and what the run saw."""
    from app.contract.models import ModelCreate

    env = client.get_env(env_name)
    gym_env = gym_env_of(env)
    learning = config.policy == "epsilon-greedy"
    model = client.create_model(env_name, ModelCreate(
        task=task, algorithm=("q-learning" if learning
                              else "cover" if config.policy == "cover" else "random"),
        gamma=config.gamma if learning else 1.0, alpha=config.alpha if learning else None,
        episodes=config.episode_cap, seed=config.seed, components=env.get("reward_names")))
    recorder = RecordEdges(gym_env, client, int(model["id"]), batch_edges=batch_edges)
    try:
        result = run_policy(recorder, config, horizon=int(env["horizon"]), progress=progress,
                            desc=f"{task} (model {model['id']})")
    finally:
        recorder.env.close()
    recorder.close()
    return client.get_model(int(model["id"])), result
