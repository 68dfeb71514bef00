"""Gymnasium / MO-Gymnasium envs by id: the imported model is the env's, exactly.

For every deep-sea-treasure map and fruit-tree at depths 5–7, ``exact`` on the imported model
matches MO-Gymnasium's own ``pareto_front(γ)`` for 200+ weights on the simplex at γ = 1 and
0.99, and an independent check for weights of mixed sign; each path, replayed in the real env
from its observations and actions, earns the returns ``exact`` reports.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from app.core.mdp import StochasticMDP, TabularMDP
from app.envs import registry
from app.envs.kinds.farama.importer import StochasticEnv, UnsupportedEnv, import_env
from app.rl.evaluate import full_graph
from app.rl.expected import optimal
from app.solvers import Objective, exact

gymnasium = pytest.importorskip("gymnasium")
mo_gymnasium = pytest.importorskip("mo_gymnasium")

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

MO_ENVS = [
    ("deep-sea-treasure-v0", {}),
    ("deep-sea-treasure-concave-v0", {}),
    ("deep-sea-treasure-mirrored-v0", {}),
    ("fruit-tree-v0", {"depth": 5}),
    ("fruit-tree-v0", {"depth": 6}),
    ("fruit-tree-v0", {"depth": 7}),
]


def _simplex(k: int, n: int, seed: int) -> np.ndarray:
    """``n`` weight vectors on the simplex: the vertices, then Dirichlet samples."""
    rng = np.random.default_rng(seed)
    return np.vstack([np.eye(k), rng.dirichlet(np.ones(k), size=n - k)])


def _solve(mdp: TabularMDP, weights, gamma: float):
    graph = full_graph(mdp, list(mdp.tasks))
    return exact(graph, Objective(tuple(float(w) for w in weights), mdp.goals, mdp.horizon,
                                  gamma))


def _dense_optimum(mdp: TabularMDP, weights, gamma: float) -> float:
    """Backward induction on the dense tables: the best return within the horizon that ends
    on entering a goal (an implementation independent of exact's graph and kernels)."""
    reward = sum(w * mdp.rewards[t] for w, t in zip(weights, mdp.tasks, strict=True))
    valid = mdp.next_state >= 0
    goal = np.zeros(mdp.n_states, dtype=bool)
    goal[mdp.goals] = True
    value = np.where(goal, 0.0, -np.inf)
    for _ in range(mdp.horizon):
        nxt = np.where(valid, value[np.where(valid, mdp.next_state, 0)], -np.inf)
        q = np.where(valid, reward + gamma * nxt, -np.inf)
        value = np.where(goal, 0.0, q.max(axis=1))
    return float(value[mdp.start])


def _replay(env_id: str, kwargs: dict, built, solution, gamma: float) -> np.ndarray:
    """Step the real env along the path from its observations and actions; its discounted
    reward vector."""
    env = mo_gymnasium.make(env_id, **kwargs)
    codec = built.codec
    obs, _ = env.reset(seed=0)
    assert codec.to_json(obs) == codec.decode_json(int(solution.states[0]))
    total = np.zeros(len(built.reward_names))
    terminated = False
    steps = len(solution.actions)
    for t, (action, s2) in enumerate(zip(solution.actions, solution.states[1:], strict=True)):
        assert not terminated
        obs, reward, terminated, truncated, _ = env.step(int(action))
        assert codec.to_json(obs) == codec.decode_json(int(s2))
        assert not truncated or t == steps - 1  # the TimeLimit is the horizon
        total += gamma**t * np.asarray(reward, dtype=np.float64)
    assert terminated  # the path ends on entering a goal, where the env's episode ends
    env.close()
    return total


@pytest.mark.parametrize(("env_id", "kwargs"), MO_ENVS, ids=lambda v: str(v))
@pytest.mark.parametrize("gamma", [1.0, 0.99])
def test_exact_on_the_imported_env_meets_the_published_front(env_id, kwargs, gamma):
    built = registry.build("mo-gymnasium", {"id": env_id, "kwargs": kwargs})
    mdp = built.mdp
    front = np.asarray(gymnasium.make(env_id, **kwargs).unwrapped.pareto_front(gamma),
                       dtype=np.float64)
    assert front.shape[1] == len(mdp.tasks)
    weights = _simplex(len(mdp.tasks), 200, seed=len(mdp.tasks))
    replayed = 0
    for i, w in enumerate(weights):
        solution = _solve(mdp, w, gamma)
        assert solution.reached_goal
        best = float((front @ w).max())
        assert solution.ret == pytest.approx(best, rel=1e-5, abs=1e-4), (w, solution.ret, best)
        if i % 20 == 0:  # replaying costs an env per path: a tenth of them, vertices included
            returns = _replay(env_id, kwargs, built, solution, gamma)
            assert tuple(returns) == pytest.approx(solution.term_returns, rel=1e-5, abs=1e-4)
            assert float(returns @ w) == pytest.approx(solution.ret, rel=1e-5, abs=1e-4)
            replayed += 1
    assert replayed >= 10


@pytest.mark.parametrize(("env_id", "kwargs"), MO_ENVS, ids=lambda v: str(v))
def test_mixed_sign_weights_against_an_independent_optimum(env_id, kwargs):
    built = registry.build("mo-gymnasium", {"id": env_id, "kwargs": kwargs})
    mdp = built.mdp
    rng = np.random.default_rng(7)
    for gamma in (1.0, 0.99):
        for w in rng.uniform(-1.0, 1.0, size=(6, len(mdp.tasks))):
            solution = _solve(mdp, w, gamma)
            expected = _dense_optimum(mdp, w, gamma)
            assert solution.ret == pytest.approx(expected, rel=1e-6, abs=1e-6), w
            returns = _replay(env_id, kwargs, built, solution, gamma)
            assert float(returns @ w) == pytest.approx(solution.ret, rel=1e-5, abs=1e-4)


def test_fruit_tree_paths_enumerated():
    """Depth 5: all 32 root-to-leaf paths by brute force, for weights of either sign."""
    mdp = registry.build("mo-gymnasium", {"id": "fruit-tree-v0",
                                          "kwargs": {"depth": 5}}).mdp
    goal = set(mdp.goals.tolist())
    rng = np.random.default_rng(3)
    for w in rng.uniform(-1.0, 1.0, size=(10, 6)):
        reward = sum(wi * mdp.rewards[t] for wi, t in zip(w, mdp.tasks, strict=True))
        best = -np.inf
        for actions in itertools.product(range(2), repeat=5):
            s, ret = mdp.start, 0.0
            for t, a in enumerate(actions):
                ret += 0.99**t * reward[s, a]
                s = int(mdp.next_state[s, a])
            assert s in goal
            best = max(best, ret)
        assert _solve(mdp, w, 0.99).ret == pytest.approx(best, abs=1e-9)


def test_deep_sea_treasure_as_the_env_defines_it():
    built, stats = import_env("deep-sea-treasure-v0", mo=True)
    mdp = built.mdp
    assert stats.method == "step" and stats.states == 72
    assert mdp.tasks == ("treasure", "time")
    assert mdp.action_names == ("up", "down", "left", "right")
    assert (mdp.horizon, mdp.start) == (100, 0)  # the registered TimeLimit; [0, 0]
    assert len(mdp.goals) == 10  # ten treasures, each ends the episode
    assert built.codec.decode_json(int(mdp.goals[0])) == [1, 0]
    first = built.codec.encode(np.array([1, 0], dtype=np.int32))
    assert mdp.rewards["treasure"][0, 1] == pytest.approx(0.7)  # down onto the first one
    assert int(mdp.next_state[0, 1]) == first
    assert int(mdp.next_state[0, 0]) == 0 and mdp.rewards["time"][0, 0] == -1.0  # off-grid
    assert (mdp.next_state[mdp.goals] == -1).all()


@pytest.mark.parametrize(
    ("env_id", "kwargs", "n_states", "names"),
    [
        ("FrozenLake-v1", {"is_slippery": False}, 16, ("left", "down", "right", "up")),
        ("FrozenLake-v1", {"is_slippery": False, "map_name": "8x8"}, 64, None),
        ("CliffWalking-v1", {}, 48, ("up", "right", "down", "left")),
        ("Taxi-v4", {}, 500, ("south", "north", "east", "west", "pickup", "dropoff")),
    ],
)
def test_p_table_envs(env_id, kwargs, n_states, names):
    built, stats = import_env(env_id, kwargs)
    mdp = built.mdp
    assert stats.method == "P" and mdp.n_states == n_states and mdp.tasks == ("reward",)
    if names:
        assert mdp.action_names == names
    env = gymnasium.make(env_id, **kwargs)
    assert mdp.horizon == (env.spec.max_episode_steps or n_states)
    table = env.unwrapped.P
    for s in range(n_states):
        if mdp.is_goal(s):
            continue
        for a in range(mdp.n_actions):
            ((_, s2, r, _),) = table[s][a]
            assert (int(mdp.next_state[s, a]), mdp.rewards["reward"][s, a]) == (s2, r)
    optimum = _solve(mdp, [1.0], 1.0)
    # the path replayed in the env gives the same return
    obs, _ = env.reset(seed=0)
    assert obs == mdp.start
    total = 0.0
    for a, s2 in zip(optimum.actions, optimum.states[1:], strict=True):
        obs, r, terminated, _, _ = env.step(int(a))
        assert obs == s2
        total += r
    assert terminated and total == optimum.ret


def test_frozen_lake_goal_is_reached_optimally():
    mdp = registry.build("gymnasium", {"id": "FrozenLake-v1",
                                       "kwargs": {"is_slippery": False}}).mdp
    solution = _solve(mdp, [1.0], 0.9)
    assert solution.ret == pytest.approx(0.9**5)  # six moves to the goal, reward 1 at the end
    assert int(solution.states[-1]) == 15


def test_four_room_on_a_small_maze():
    """four-room's family: a maze of one room (kwargs), enumerated with its collected flags."""
    maze = np.array([["_", " ", "1"], [" ", "X", " "], ["2", " ", "G"]])
    built, stats = import_env("four-room-v0", {"maze": maze}, mo=True)
    mdp = built.mdp
    assert stats.method == "step"
    # 7 free cells × which of the 2 shapes were collected, less those the cells rule out
    assert 7 <= stats.states <= 7 * 4
    assert mdp.tasks == ("shape-1", "shape-2", "shape-3")
    assert built.codec.decode_json(mdp.start) == [0, 0, 0, 0]
    best = _solve(mdp, [1.0, 1.0, 0.0], 1.0)
    # both shapes, then the goal (which pays 1 on every component)
    assert best.ret == pytest.approx(4.0)


@pytest.mark.parametrize("kwargs", [{}, {"map_name": "8x8"}])
def test_a_slippery_frozen_lake_is_its_p_table(kwargs):
    """``is_slippery=True`` (the default): every outcome of the env's ``P`` with its
    probability, outcomes of one ``s'`` added."""
    built, stats = import_env("FrozenLake-v1", kwargs)
    m = built.model
    assert isinstance(m, StochasticMDP) and built.dynamics == "stochastic"
    assert stats.method == "P" and m.max_successors == 3 and m.tasks == ("reward",)
    table = gymnasium.make("FrozenLake-v1", **kwargs).unwrapped.P
    n_states = m.n_states
    for s in range(n_states):
        for a in range(m.n_actions):
            where = m.outcomes(s, a)
            if m.is_goal(s):
                assert where.start == where.stop  # goals (holes and the goal) are absorbing
                continue
            want: dict[int, float] = {}
            for p, s2, r, _ in table[s][a]:
                want[s2] = want.get(s2, 0.0) + p
                assert m.rewards["reward"][where][m.dst[where].tolist().index(s2)] == r
            got = dict(zip(m.dst[where].tolist(), m.prob[where].tolist(), strict=True))
            assert got.keys() == want.keys()
            assert all(got[k] == pytest.approx(want[k], abs=1e-15) for k in want)
    # the optimum on the imported model = value iteration on gymnasium's own P list
    horizon = m.horizon
    v = [0.0] * n_states
    for _ in range(horizon):
        v = [0.0 if m.is_goal(s) else max(
            sum(p * (r + v[s2]) for p, s2, r, _ in table[s][a]) for a in range(4))
            for s in range(n_states)]
    assert optimal(m, m.rewards["reward"]).value == pytest.approx(v[m.start], abs=1e-12)
    with pytest.raises(registry.StochasticDynamics, match="stochastic"):
        _ = built.mdp  # no next_state table for what needs one


def test_envs_that_are_random_when_stepped_are_refused():
    with pytest.raises(StochasticEnv, match="never their probabilities") as refused:
        import_env("resource-gathering-v0", mo=True)  # an enemy attacks one time in ten
    # with its end flag (dying on an enemy's cell is not surviving there), what to register
    register = refused.value.extra["register"]
    assert (register["n_states"], register["start"], register["dynamics"]) == (
        200, 176, "stochastic")
    assert register["goals"] == list(range(1, 200, 2))  # every id with the flag set
    assert register["reward_names"] == ["enemy", "gold", "gem"] and register["horizon"] == 100
    env = registry.get_kind("mo-gymnasium")
    codec = env.codec(env.parse({"id": "resource-gathering-v0"}))
    assert codec.decode_json(176) == [4, 2, 0, 0, 0]  # home, nothing carried, not ended


def test_unsupported_envs_are_named():
    with pytest.raises(UnsupportedEnv, match=r"Box\(.*float32"):
        import_env("CartPole-v1")
    with pytest.raises(UnsupportedEnv, match="Dict"):
        import_env("breakable-bottles-v0", mo=True)


@pytest.mark.parametrize(("env_id", "mo", "where"), [("Blackjack-v1", False, "reset"),
                                                     ("fishwood-v0", True, "stepped")])
def test_an_env_random_when_stepped_is_told_to_be_recorded(env_id: str, mo: bool,
                                                           where: str) -> None:
    with pytest.raises(StochasticEnv) as exc:
        import_env(env_id, mo=mo)
    message = str(exc.value)
    assert f"is random when {where}" in message
    assert "dynamics \"stochastic\"" in message and "qstore record" in message
    register = exc.value.extra["register"]
    assert register["dynamics"] == "stochastic"
    assert ("start" in register) == (where == "stepped")


def test_unknown_ids_list_close_matches():
    with pytest.raises(registry.EnvBuildError) as exc:
        import_env("deep-sea-treasur-v0", mo=True)
    assert "deep-sea-treasure-v0" in str(exc.value)
    assert "deep-sea-treasure-v0" in exc.value.extra["close_matches"]
    with pytest.raises(registry.EnvBuildError, match="FrozenLake-v1"):
        import_env("frozenlake-v1")


def test_the_cap_names_itself():
    with pytest.raises(registry.TooManyStates, match="QSTORE_MAX_ENV_STATES") as exc:
        import_env("deep-sea-treasure-mirrored-v0", mo=True, max_states=200)
    assert exc.value.extra["limit"] == "max_env_states"
    with pytest.raises(registry.TooManyStates, match="100"):
        import_env("Taxi-v4", max_states=100)


def test_bad_kwargs_and_params():
    with pytest.raises(registry.EnvBuildError, match=r"gymnasium\.make"):
        import_env("FrozenLake-v1", {"no_such_setting": 1})
    with pytest.raises(registry.EnvBuildError, match="no setting 'ids'"):
        registry.build("gymnasium", {"ids": "FrozenLake-v1"})
    with pytest.raises(registry.EnvBuildError, match="id"):
        registry.build("gymnasium", {"kwargs": {}})


def test_codec_without_building():
    """A compose decodes a path with the kind's codec, which needs no enumeration."""
    codec = registry.codec("mo-gymnasium", {"id": "deep-sea-treasure-mirrored-v0"})
    assert codec.size == 21 * 21
    built = registry.build("mo-gymnasium", {"id": "deep-sea-treasure-mirrored-v0"})
    assert built.codec == codec
    assert codec.decode_json(built.mdp.start) == [0, 10]
