"""Gymnasium and MO-Gymnasium envs by id, as a :class:`~app.core.mdp.TabularMDP` and a codec.

The model comes from the env's own dynamics:

- **its ``P`` table** where it has one (the toy-text envs: FrozenLake, CliffWalking, Taxi):
  ``P[s][a]`` lists ``(p, s', r, done)``. One outcome per ``(s, a)`` is a
  :class:`~app.core.mdp.TabularMDP`; several (FrozenLake with ``is_slippery=True``, Gymnasium's
  default) a :class:`~app.core.mdp.StochasticMDP` with the table's probabilities (outcomes of one
  ``s'`` added; two rewards for one ``(s, a, s')`` are refused: qstore's rewards are
  ``r(s, a, s')``);
- otherwise **breadth-first enumeration through the env's own ``step``**, for the families
  whose internal state :data:`FAMILIES` knows how to save and restore (every deep-sea-treasure
  map, fruit-tree at any depth, four-room, resource-gathering): from the reset observation,
  every action of every state reached is stepped from a restored copy of that state, then
  stepped again from the same copy with the env's RNG seeded anew; any difference (next
  observation, reward, end of episode) is stochastic dynamics, refused: stepping shows that
  outcomes differ, never their probabilities (resource-gathering's enemy attack). A state's id
  is the codec's id of its observation, so a path's ids decode back to what the env returns; two
  different internal states with one observation would make the observation not Markov
  (refused).

Entering a state where the episode terminates makes it a goal (absorbing); the registered
``TimeLimit`` is the default horizon (else the number of states reached, which no simple path
exceeds); the reward vector's components are the model's reward tables, named by the family
(``treasure``, ``time`` for deep-sea-treasure; a scalar env's one component is ``reward``).

Needs the extra ``gym`` (gymnasium, and mo-gymnasium for its envs); imported lazily.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import pickle
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.core.mdp import EnvModel, FloatArray, IntArray, StochasticMDP, TabularMDP
from app.envs.codec import ArrayCodec, Codec, ObservationError, UnsupportedSpace, codec_for_space
from app.envs.registry import BuiltEnv, EnvBuildError, MissingExtra, TooManyStates

STOCHASTIC = ("stepping an env shows that its outcomes differ, never their probabilities, so "
              "its stochastic dynamics cannot be imported this way: record it (RecordEdges, "
              "qstore record) into an env registered with its shape and dynamics "
              "\"stochastic\"")
RESTEPS = 1
"""Re-steps of every transition, each drawing from its own random stream (the env's
``np_random`` is swapped for it; seeded, so the check is the same on every run): a random
transition shows up as a difference."""


class StochasticEnv(EnvBuildError):
    """The dynamics are not deterministic."""


class NotMarkov(EnvBuildError):
    """Two internal states share an observation."""


class UnsupportedEnv(EnvBuildError):
    """No way to read this env's dynamics (no ``P``, no known family), or a space without a
    codec."""


@dataclass(frozen=True)
class Family:
    """How to read the dynamics of one env class by stepping it."""

    attrs: tuple[str, ...]
    """The attributes that hold the env's whole internal state (saved and restored)."""
    reward_names: tuple[str, ...] | None = None
    action_names: tuple[str, ...] | None = None
    codec: Callable[[Any], Codec] | None = None
    """A codec tighter than the declared observation space (the env's real bounds)."""
    end_flag: bool = False
    """Its observation does not say whether the episode ended: qstore sees it with
    ``terminated`` appended (:class:`app.envs.kinds.farama.end_flag.EndFlag`)."""


def _four_room_codec(env: Any) -> Codec:
    # The declared Box bounds every element by the maze's height; a collected flag is 0 or 1.
    n_shapes = len(env.shape_ids)
    high = (env.height - 1, env.width - 1, *(1,) * n_shapes)
    return ArrayCodec("Box", (0,) * len(high), high, (len(high),), "int32")


def _resource_gathering_codec(env: Any) -> Codec:
    # row, column, gold, gem, and the end flag: 5 × 5 × 2 × 2 × 2 ids
    high = (env.size - 1, env.size - 1, 1, 1, 1)
    return ArrayCodec("Box", (0,) * len(high), high, (len(high),), "int32")


FAMILIES: Mapping[str, Family] = {
    "DeepSeaTreasure": Family(("current_state",), ("treasure", "time"),
                              ("up", "down", "left", "right")),
    "FruitTreeEnv": Family(("current_state", "terminal"),
                           ("protein", "carbs", "fats", "vitamins", "minerals", "water"),
                           ("left", "right")),
    "FourRoom": Family(("state",), ("shape-1", "shape-2", "shape-3"),
                       ("left", "up", "right", "down"), _four_room_codec),
    "ResourceGathering": Family(("current_pos", "has_gem", "has_gold"),
                                ("enemy", "gold", "gem"), ("up", "down", "left", "right"),
                                _resource_gathering_codec, end_flag=True),
}
"""Env classes (``type(env.unwrapped).__name__``) enumerated through ``step``."""

P_ACTIONS: Mapping[str, tuple[str, ...]] = {
    "FrozenLakeEnv": ("left", "down", "right", "up"),
    "CliffWalkingEnv": ("up", "right", "down", "left"),
    "TaxiEnv": ("south", "north", "east", "west", "pickup", "dropoff"),
}
"""Action names of the ``P``-table envs qstore knows."""


def _gymnasium(mo: bool) -> Any:
    kind = "mo-gymnasium" if mo else "gymnasium"
    try:
        import gymnasium

        if mo:
            import mo_gymnasium  # noqa: F401 - registers its envs with gymnasium
    except ImportError as exc:
        raise MissingExtra(
            f"env kind {kind!r} needs the extra 'gym' (gymnasium, mo-gymnasium), which is not "
            "installed here: pip install -e \".[gym]\"", extra="gym") from exc
    return gymnasium


def make_env(env_id: str, kwargs: Mapping[str, Any], mo: bool) -> Any:
    """``gymnasium.make(env_id, **kwargs)``; an unknown id lists the close matches."""
    gymnasium = _gymnasium(mo)
    known = list(gymnasium.registry)
    if env_id not in gymnasium.registry:
        lowered = {k.lower(): k for k in known}
        close = [lowered[m] for m in difflib.get_close_matches(env_id.lower(), list(lowered),
                                                               n=5, cutoff=0.6)]
        hint = f"; close matches: {', '.join(close)}" if close else ""
        where = "mo-gymnasium's or gymnasium's" if mo else "gymnasium's"
        raise EnvBuildError(f"no env {env_id!r} in {where} registry{hint}",
                            field="params.id", close_matches=close)
    try:
        env = gymnasium.make(env_id, **dict(kwargs))
    except Exception as exc:  # the env's constructor: any error is the caller's settings
        raise EnvBuildError(f"gymnasium.make({env_id!r}, **{dict(kwargs)!r}) failed: "
                            f"{type(exc).__name__}: {exc}", field="params.kwargs") from exc
    family = FAMILIES.get(type(env.unwrapped).__name__)
    if family is not None and family.end_flag:
        from app.envs.kinds.farama.end_flag import EndFlag

        return EndFlag(env)
    return env


def env_codec(env: Any) -> Codec:
    """The codec of an env's observations (its family's, or its declared space's)."""
    unwrapped = env.unwrapped
    family = FAMILIES.get(type(unwrapped).__name__)
    if family is not None and family.codec is not None:
        return family.codec(unwrapped)
    try:
        return codec_for_space(env.observation_space)
    except UnsupportedSpace as exc:
        raise UnsupportedEnv(f"{env.spec.id if env.spec else type(unwrapped).__name__}: "
                             f"observation space {exc}", field="params.id") from exc


def _n_actions(env: Any) -> tuple[int, int]:
    space = env.action_space
    if type(space).__name__ != "Discrete":
        raise UnsupportedEnv(f"action space {space!r} is not Discrete: qstore's actions are "
                             "numbered 0..n-1", field="params.id")
    return int(space.n), int(space.start)


def _reward_names(count: int, family: Family | None, scalar: bool) -> tuple[str, ...]:
    if scalar:
        return ("reward",)
    if family is not None and family.reward_names is not None \
            and len(family.reward_names) == count:
        return family.reward_names
    return tuple(f"r{i}" for i in range(count))


def mdp_name(env_id: str, kwargs: Mapping[str, Any]) -> str:
    """The model's name: the id (``/`` → ``-``), and a digest of non-default kwargs."""
    name = env_id.replace("/", "-")
    if kwargs:
        blob = json.dumps(dict(kwargs), sort_keys=True, default=str)
        name += "-" + hashlib.sha256(blob.encode()).hexdigest()[:8]
    return name


class _Tables:
    """Dense tables over the codec's ids, filled as transitions are found."""

    def __init__(self, n_states: int, n_actions: int, n_rewards: int) -> None:
        self.next_state = np.full((n_states, n_actions), -1, dtype=np.int64)
        self.reward = np.zeros((n_rewards, n_states, n_actions), dtype=np.float64)

    def add(self, s: int, a: int, s2: int, reward: np.ndarray[Any, Any]) -> None:
        if len(reward) != self.reward.shape[0]:
            raise UnsupportedEnv(f"the env's reward has {len(reward)} components here and "
                                 f"{self.reward.shape[0]} elsewhere", field="params.id")
        self.next_state[s, a] = s2
        self.reward[:, s, a] = reward

    def tables(self, names: tuple[str, ...]) -> dict[str, FloatArray]:
        return {name: self.reward[i] for i, name in enumerate(names)}


def _key(value: Any) -> Any:
    """A value as something ``==`` compares exactly and fast (arrays by dtype, shape, bytes)."""
    if isinstance(value, np.ndarray):
        return value.dtype.str, value.shape, value.tobytes()
    if isinstance(value, tuple | list):
        return tuple(_key(v) for v in value)
    return value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@dataclass(frozen=True)
class _Outcomes:
    """A ``P`` table's outcomes ``(s, a, s', p, r)``, one per ``(s, a, s')``."""

    src: IntArray
    action: IntArray
    dst: IntArray
    prob: FloatArray
    reward: FloatArray

    @property
    def stochastic(self) -> bool:
        key = self.src * (int(self.action.max(initial=0)) + 1) + self.action
        return len(np.unique(key)) < len(key)


def _from_p_table(env: Any, codec: Codec, n_actions: int, max_states: int | None
                  ) -> tuple[_Outcomes, set[int], int]:
    table = env.unwrapped.P
    n_states = codec.size
    if max_states is not None and n_states > max_states:
        raise TooManyStates(f"the env has {n_states} states, more than this server's limit of "
                            f"{max_states} (QSTORE_MAX_ENV_STATES)", limit="max_env_states")
    rows: list[tuple[int, int, int, float, float]] = []
    terminal: set[int] = set()
    for s in range(n_states):
        for a in range(n_actions):
            merged: dict[int, tuple[float, float]] = {}
            for p, s2, r, done in table[s][a]:
                if p <= 0:
                    continue
                s2, r = int(s2), float(r)
                before = merged.get(s2)
                if before is not None and before[1] != r:
                    raise UnsupportedEnv(
                        f"state {s}, action {a} reaches {s2} with two rewards ({before[1]!r} "
                        f"and {r!r}) in the env's P table: qstore's rewards are functions of "
                        "(s, a, s')", field="params", state=s, action=a)
                merged[s2] = ((before[0] if before else 0.0) + float(p), r)
                if done:
                    terminal.add(s2)
            total = sum(p for p, _ in merged.values())
            if abs(total - 1.0) > 1e-6:
                raise UnsupportedEnv(f"state {s}, action {a}: the env's P table's "
                                     f"probabilities sum to {total!r}, not 1", field="params",
                                     state=s, action=a)
            rows += [(s, a, s2, p / total, r) for s2, (p, r) in sorted(merged.items())]
    src, action, dst = (np.array([row[i] for row in rows], dtype=np.int64) for i in range(3))
    prob, reward = (np.array([row[i] for row in rows], dtype=np.float64) for i in (3, 4))
    return _Outcomes(src, action, dst, prob, reward), terminal, n_states


class _Stepper:
    """Steps the unwrapped env from saved internal states."""

    def __init__(self, env: Any, family: Family) -> None:
        self.env = env
        self.attrs = family.attrs
        self.end_flag = family.end_flag
        seeding = _seeding()
        self.streams = [seeding.np_random(k)[0] for k in range(RESTEPS + 1)]

    def save(self) -> bytes:
        # pickled: a compact copy, and equal bytes for equal states (the Markov check)
        return pickle.dumps(tuple(getattr(self.env, a) for a in self.attrs), protocol=5)

    def restore(self, state: bytes) -> None:
        for a, v in zip(self.attrs, pickle.loads(state), strict=True):
            setattr(self.env, a, v)

    def step(self, state: bytes, action: int, stream: int
             ) -> tuple[Any, np.ndarray[Any, Any], bool]:
        self.restore(state)
        self.env.np_random = self.streams[stream]
        obs, reward, terminated, _truncated, _info = self.env.step(action)
        if self.end_flag:
            from app.envs.kinds.farama.end_flag import flagged

            obs = flagged(obs, terminated)
        return obs, np.atleast_1d(np.asarray(reward, dtype=np.float64)).ravel(), bool(terminated)


RANDOMNESS_PROBES = 4
"""Seeds an env of an unknown family is reset and stepped with, to tell randomness from a
state qstore cannot save: the same actions give the same outcomes under every seed, or not."""
PROBE_STEPS = 20


def _trajectory(env: Any, seed: int, n_actions: int, action_start: int) -> list[tuple[Any, ...]]:
    """From ``reset(seed)``, the observations, rewards and ends of a fixed action sequence."""
    obs, _ = env.reset(seed=seed)
    seen: list[tuple[Any, ...]] = [(_key(obs),)]
    for t in range(PROBE_STEPS):
        obs, reward, terminated, truncated, _ = env.step(action_start + t % n_actions)
        seen.append((_key(obs), np.asarray(reward, dtype=np.float64).tobytes(), terminated))
        if terminated or truncated:
            break
    return seen


def _refuse_unknown(env: Any, env_id: str, cls: str, codec: Codec, n_actions: int,
                    action_start: int, start: int) -> None:
    """An env with no P table and no family qstore can step from a saved state: refused, and
    where the obstacle is its randomness, told so with what to do instead."""
    runs = [_trajectory(env, seed, n_actions, action_start) for seed in range(RANDOMNESS_PROBES)]
    if any(run != runs[0] for run in runs[1:]):
        where = "reset" if any(run[0] != runs[0][0] for run in runs[1:]) else "stepped"
        limit = env.spec.max_episode_steps if env.spec is not None else None
        register = {"n_states": codec.size, "n_actions": n_actions,
                    **({"start": start} if where == "stepped" else {}),
                    **({"horizon": int(limit)} if limit else {}), "dynamics": "stochastic"}
        raise StochasticEnv(
            f"{env_id} ({cls}) is random when {where}: the same actions from reset under "
            f"{RANDOMNESS_PROBES} seeds gave different outcomes, and it has no P table to read "
            "their probabilities from. Register it by hand with its shape and dynamics "
            "\"stochastic\" (POST /envs with the problem's 'register' member, adding its goals) "
            "and record it (qstore record, or RecordEdges in your own loop)",
            field="params.id", register=register)
    raise UnsupportedEnv(
        f"{env_id} ({cls}) has no P table and qstore does not know how to save and restore "
        f"its state to enumerate it; it knows {', '.join(sorted(FAMILIES))}",
        field="params.id")


def _seeding() -> Any:
    from gymnasium.utils import seeding

    return seeding


def _recordable(env: Any, family: Family, codec: Codec, n_actions: int, start: int
                ) -> dict[str, Any]:
    """What ``POST /envs`` needs beside the kind and params to register an env of an
    end-flag family for recording: its shape, start, goals (every id whose end flag is set:
    entering one ended the episode) and horizon."""
    goals = [i for i in range(codec.size)
             if isinstance(obs := codec.decode_json(i), list) and obs[-1] == 1]
    limit = env.spec.max_episode_steps if env.spec is not None else None
    return {"n_states": codec.size, "n_actions": n_actions, "start": start, "goals": goals,
            "horizon": int(limit) if limit else codec.size, "dynamics": "stochastic",
            "reward_names": list(family.reward_names or ()),
            "action_names": list(family.action_names or ())}


def _by_stepping(env: Any, family: Family, codec: Codec, n_actions: int, action_start: int,
                 start_obs: Any, max_states: int | None, env_id: str
                 ) -> tuple[_Tables, set[int], int, int]:
    if max_states is not None and codec.size > max_states:
        raise TooManyStates(
            f"{env_id}'s observation space ({codec.describe()}) has {codec.size} ids, more "
            f"than this server's limit of {max_states} states (QSTORE_MAX_ENV_STATES)",
            limit="max_env_states")
    stepper = _Stepper(env.unwrapped, family)
    start = codec.encode(start_obs)
    saved = {start: stepper.save()}
    queue = deque([start])
    found: _Tables | None = None
    ids: dict[Any, int] = {}
    """The id of each observation seen (by :func:`_key`): each is encoded once."""
    terminal: dict[int, bool] = {}
    """Whether entering a state ends the episode (the start is never entered to begin)."""
    steps = 0
    while queue:
        s = queue.popleft()
        state = saved[s]
        for a in range(n_actions):
            obs, reward, done = stepper.step(state, a + action_start, 0)
            after = stepper.save()
            steps += 1
            seen = (_key(obs), reward.tobytes(), done)
            for k in range(1, RESTEPS + 1):
                obs2, reward2, done2 = stepper.step(state, a + action_start, k)
                steps += 1
                if (_key(obs2), reward2.tobytes(), done2) != seen:
                    extra = {} if not family.end_flag else {
                        "register": _recordable(env, family, codec, n_actions, start)}
                    raise StochasticEnv(
                        f"{env_id}: stepping action {a} from the observation "
                        f"{codec.decode_json(s)} twice gave different results: {STOCHASTIC}"
                        + (" (the problem's 'register' member is that env)" if extra else ""),
                        field="params.id", observation=codec.decode_json(s), action=a,
                        **extra)
            try:
                s2 = ids.get(seen[0])
                if s2 is None:
                    s2 = ids[seen[0]] = codec.encode(obs)
            except ObservationError as exc:
                raise UnsupportedEnv(f"{env_id} returned an observation outside its space: "
                                     f"{exc}", field="params.id") from exc
            if s2 in saved:
                if saved[s2] != after and not _same(pickle.loads(saved[s2]),
                                                     pickle.loads(after)):
                    raise NotMarkov(
                        f"{env_id}: the observation {codec.decode_json(s2)} stands for two "
                        "different internal states of the env, so it is not Markov: qstore "
                        "needs a state the observation determines", field="params.id",
                        observation=codec.decode_json(s2))
                if terminal.setdefault(s2, done) != done:
                    raise NotMarkov(
                        f"{env_id}: entering the observation {codec.decode_json(s2)} ends the "
                        "episode from one state and not from another: not Markov",
                        field="params.id", observation=codec.decode_json(s2))
            else:
                if max_states is not None and len(saved) >= max_states:
                    raise TooManyStates(
                        f"{env_id}: the enumeration passed this server's limit of {max_states} "
                        "states (QSTORE_MAX_ENV_STATES)", limit="max_env_states")
                saved[s2] = after
                terminal[s2] = done
                if not done:
                    queue.append(s2)
            if found is None:
                found = _Tables(codec.size, n_actions, len(reward))
            found.add(s, a, s2, reward)
    if terminal.get(start):
        raise UnsupportedEnv(
            f"{env_id}: entering the start observation {codec.decode_json(start)} ends the "
            "episode, so the start would be a goal, and qstore's goals are absorbing",
            field="params.id")
    if found is None:
        raise UnsupportedEnv(f"{env_id} has no transitions from its start", field="params.id")
    return found, {s for s, t in terminal.items() if t}, len(saved), steps


@dataclass(frozen=True)
class ImportStats:
    method: str
    """``P`` (the env's table) or ``step`` (enumerated through ``step``)."""
    states: int
    """States reached (``P``: every state of the table)."""
    steps: int
    """Env steps taken (``P``: none)."""


def _layout_cells(value: Any) -> int:
    """The cells a layout given in kwargs spells out: its scalars, a string's characters."""
    if isinstance(value, str):
        return len(value)
    if isinstance(value, Mapping):
        return sum(_layout_cells(v) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(_layout_cells(v) for v in value)
    return 1


def _check_layout_size(kwargs: Mapping[str, Any], max_states: int) -> None:
    """Refuse, before the env's constructor runs, a layout larger than the state cap: the
    constructor of a FrozenLake ``desc`` or a deep-sea-treasure ``dst_map`` builds its
    tables (a ``P`` entry per cell and action: seconds and gigabytes at 10⁷ cells) before
    any state can be counted. The cap bounds the cells, walls included."""
    cells = _layout_cells(kwargs)
    if cells > max_states:
        raise TooManyStates(
            f"params.kwargs spell out a layout of {cells} cells, more than this server's limit "
            f"of {max_states} (QSTORE_MAX_ENV_STATES), which bounds the layout an env is built "
            "from as well as its states", limit="max_env_states", field="params.kwargs")


def import_env(env_id: str, kwargs: Mapping[str, Any] | None = None, seed: int = 0,
               mo: bool = False, max_states: int | None = None,
               kind: str | None = None) -> tuple[BuiltEnv, ImportStats]:
    """The model and codec of a registered Gymnasium (``mo``: MO-Gymnasium) env."""
    kwargs = dict(kwargs or {})
    if max_states is not None:
        _check_layout_size(kwargs, max_states)
    env = make_env(env_id, kwargs, mo)
    try:
        return _import(env, env_id, kwargs, seed, max_states,
                       kind or ("mo-gymnasium" if mo else "gymnasium"))
    finally:
        env.close()


def _import(env: Any, env_id: str, kwargs: dict[str, Any], seed: int, max_states: int | None,
            kind: str) -> tuple[BuiltEnv, ImportStats]:
    unwrapped = env.unwrapped
    cls = type(unwrapped).__name__
    codec = env_codec(env)
    n_actions, action_start = _n_actions(env)
    start_obs, _ = env.reset(seed=seed)
    start = codec.encode(start_obs)
    family = FAMILIES.get(cls)
    outcomes: _Outcomes | None = None
    if hasattr(unwrapped, "P") and family is None:
        outcomes, goals, reached = _from_p_table(env, codec, n_actions, max_states)
        method, steps = "P", 0
        names: tuple[str, ...] = ("reward",)
        action_names = P_ACTIONS.get(cls)
        found = _Tables(codec.size, n_actions, 1)
        if not outcomes.stochastic:
            for s, a, s2, r in zip(outcomes.src, outcomes.action, outcomes.dst,
                                   outcomes.reward, strict=True):
                found.add(int(s), int(a), int(s2), np.array([r]))
            outcomes = None
    elif family is not None:
        found, goals, reached, steps = _by_stepping(env, family, codec, n_actions, action_start,
                                                    start_obs, max_states, env_id)
        method = "step"
        width = found.reward.shape[0]
        scalar = not hasattr(unwrapped, "reward_space") and width == 1
        names = _reward_names(width, family, scalar)
        action_names = family.action_names
    else:
        _refuse_unknown(env, env_id, cls, codec, n_actions, action_start, start)
    goal_ids = np.asarray(sorted(goals), dtype=np.int64)
    limit = env.spec.max_episode_steps if env.spec is not None else None
    horizon = int(limit) if limit else max(reached, 1)
    if action_names is None or len(action_names) != n_actions:
        action_names = tuple(str(a + action_start) for a in range(n_actions))
    params = {"id": env_id, "kwargs": kwargs, "seed": seed, "method": method,
              "reachable_states": reached, "observation_space": codec.describe()}
    model: EnvModel
    if outcomes is not None:
        moving = ~np.isin(outcomes.src, goal_ids)  # goals are absorbing: the episode has ended
        model = StochasticMDP.from_outcomes(
            name=mdp_name(env_id, kwargs), kind=kind, n_states=codec.size,
            action_names=action_names, src=outcomes.src[moving],
            action=outcomes.action[moving], dst=outcomes.dst[moving],
            prob=outcomes.prob[moving], rewards={names[0]: outcomes.reward[moving]},
            start=start, goals=goal_ids, horizon=horizon, params=params)
    else:
        next_state = found.next_state
        next_state[goal_ids] = -1  # goals are absorbing: the episode has ended
        model = TabularMDP(
            name=mdp_name(env_id, kwargs), kind=kind, next_state=next_state,
            rewards=found.tables(names), start=start, goals=goal_ids, horizon=horizon,
            action_names=action_names, params=params)
    return BuiltEnv(model, codec), ImportStats(method, reached, steps)
