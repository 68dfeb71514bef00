"""``RecordEdges``: whatever agent trains inside the wrapper, its transitions become a model."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the extra 'gym' is not installed")

from app.contract.envs import EnvCreate  # noqa: E402
from app.contract.models import ModelCreate  # noqa: E402
from app.sdk.client import Client  # noqa: E402
from app.sdk.recording import (  # noqa: E402
    InconsistentReward,
    NondeterministicEnv,
    RecordConfig,
    RecordEdges,
    record,
    run_policy,
)

HOLES = (5, 7, 11, 12)


def frozen_lake(slippery: bool = False) -> gymnasium.Env:
    return gymnasium.make("FrozenLake-v1", map_name="4x4", is_slippery=slippery)


@pytest.fixture
def lake(client: Client, new_name) -> str:
    """FrozenLake 4×4 registered by hand: its holes and its goal end an episode."""
    name = new_name("lake")
    client.ensure_env(EnvCreate(name=name, n_states=16, n_actions=4, goals=[15, *HOLES],
                                action_names=["left", "down", "right", "up"], horizon=100))
    return name


def stored(client: Client, model: int) -> dict[tuple[int, int, int], tuple[float, int]]:
    """``(s, a, s') → (reward, visits)``, as :attr:`RecordEdges.edges` keeps them."""
    return {(e["src"], e["action"], e["dst"]): (e["reward"], e["visits"])
            for e in client.iter_edges(model)}


def model_of(client: Client, env: str, **extra: object) -> int:
    return int(client.create_model(env, ModelCreate(task="explore", algorithm="external",
                                                    gamma=0.99, **extra))["id"])


def test_a_cleanrl_style_q_learning_loop_is_recorded_and_composed(client, lake):
    model = model_of(client, lake)
    env = RecordEdges(frozen_lake(), client, model, batch_edges=7)
    rng = np.random.default_rng(0)
    q = np.zeros((16, 4))
    seen: Counter[tuple[int, int]] = Counter()
    wins = 0
    for episode in range(300):
        obs, _ = env.reset(seed=episode)
        done = False
        while not done:
            s = int(obs)
            best = np.flatnonzero(q[s] == q[s].max())
            a = int(rng.integers(4)) if rng.random() < 0.3 else int(rng.choice(best))
            obs, r, terminated, truncated, _ = env.step(a)
            wins += float(r) > 0
            q[s, a] += 0.5 * (float(r) + 0.9 * (0 if terminated else q[int(obs)].max()) - q[s, a])
            seen[(s, a)] += 1
            done = terminated or truncated
    assert wins > 50  # the agent learned its way to the goal
    assert env.sent > len(env.edges) > 7  # several batches, some edges sent more than once
    env.close()
    assert client.get_model(model)["status"] == "ready"
    edges = stored(client, model)
    assert edges == env.edges
    assert {(s, a): v for (s, a, _), (_, v) in edges.items()} == dict(seen)
    assert sum(v for _, v in edges.values()) == env.steps
    result = client.compose({"env": lake, "terms": [{"model": model}]})
    assert result["return"] == 1.0 and result["reached_goal"]
    assert len(result["path"]) == 6 and result["path"][-1]["next_state"] == 15
    env.close()  # closing twice seals once
    assert client.get_model(model)["status"] == "ready"


def test_sending_a_batch_twice_changes_nothing(client, lake):
    model = model_of(client, lake)
    env = RecordEdges(frozen_lake(), client, model, seal=False)
    run_policy(env, RecordConfig(episodes=50, seed=1), progress=False)
    env.flush()
    before = stored(client, model)
    env._dirty.update(env.edges)  # as if the response to the last batch had been lost
    assert env.flush() == len(env.edges)
    assert stored(client, model) == before
    env.close()
    assert client.get_model(model)["status"] == "training"  # seal=False: the caller seals


def test_a_slippery_lake_is_refused_before_anything_wrong_is_sent(client, lake):
    model = model_of(client, lake)
    env = RecordEdges(frozen_lake(slippery=True), client, model, batch_edges=1)
    with pytest.raises(NondeterministicEnv, match="not deterministic"):
        run_policy(env, RecordConfig(episodes=200, seed=0), progress=False)
    sent = stored(client, model)
    assert sent.keys() <= env.edges.keys()
    assert len({(s, a) for s, a, _ in sent}) == len(sent)  # one successor each


@pytest.fixture
def icy_lake(client: Client, new_name) -> str:
    """FrozenLake 4×4 on ice (Gymnasium's default), imported by id: a stochastic env."""
    name = new_name("ice")
    r = client.http.post("/envs", json={"name": name, "kind": "gymnasium",
                                        "params": {"id": "FrozenLake-v1"}})
    assert r.status_code == 201 and r.json()["dynamics"] == "stochastic", r.text
    return name


class Counting(gymnasium.Wrapper):
    """Counts the transitions it passes on, below the recorder: the ground truth."""

    def __init__(self, env):
        super().__init__(env)
        self.counts: Counter[tuple[int, int, int]] = Counter()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.obs = int(obs)
        return obs, info

    def step(self, action):
        obs, r, terminated, truncated, info = self.env.step(action)
        self.counts[self.obs, int(action), int(obs)] += 1
        self.obs = int(obs)
        return obs, r, terminated, truncated, info


def test_a_stochastic_env_records_every_successor_with_its_count(client, icy_lake):
    model = model_of(client, icy_lake)
    counting = Counting(frozen_lake(slippery=True))
    env = RecordEdges(counting, client, model, batch_edges=13, seal=False)
    assert env.stochastic
    run_policy(env, RecordConfig(episodes=300, seed=4), progress=False)
    env.flush()
    before = stored(client, model)
    assert before == env.edges
    assert {k: v for k, (_, v) in before.items()} == dict(counting.counts)
    successors = Counter((s, a) for s, a, _ in before)
    assert max(successors.values()) == 3  # slipping: three ways to go
    assert all(r == (1.0 if d == 15 else 0.0) for (_, _, d), (r, _) in before.items())
    env._dirty.update(env.edges)  # a batch whose answer was lost, sent again: no change
    env.flush()
    assert stored(client, model) == before
    run_policy(env, RecordConfig(episodes=50, seed=5), progress=False)  # counts only grow
    env.close()
    after = stored(client, model)
    assert all(after[k][1] >= v for k, (_, v) in before.items())
    assert sum(v for _, v in after.values()) == env.steps


def test_a_stochastic_transition_with_two_rewards_is_refused(client, icy_lake):
    env = RecordEdges(frozen_lake(slippery=True), client, model_of(client, icy_lake))
    env.record(0, 1, 4, 0.0)
    env.record(0, 1, 1, 0.0)  # another successor: fine
    with pytest.raises(InconsistentReward, match="functions of"):
        env.record(0, 1, 4, 0.5)


def test_qstore_record_on_a_stochastic_env(client, icy_lake):
    model, result = record(client, icy_lake, RecordConfig(episodes=200, seed=1),
                           progress=False)
    assert model["status"] == "ready"
    edges = stored(client, int(model["id"]))
    assert sum(v for _, v in edges.values()) == result.steps
    assert len(edges) > len({(s, a) for s, a, _ in edges})


def test_vector_rewards_go_to_a_model_with_components(client, new_name):
    name = new_name("two")
    client.ensure_env(EnvCreate(name=name, n_states=16, n_actions=4, goals=[15, *HOLES]))
    model = model_of(client, name, components=["goal", "step"])

    class TwoRewards(gymnasium.Wrapper):
        def step(self, action):
            obs, r, terminated, truncated, info = self.env.step(action)
            return obs, np.array([r, -1.0], dtype=np.float32), terminated, truncated, info

    env = RecordEdges(TwoRewards(frozen_lake()), client, model)
    result = run_policy(env, RecordConfig(episodes=300, seed=2), progress=False)
    env.close()
    assert result.edges == len(env.edges) and len(result.returns[0]) == 2
    edges = stored(client, model)
    assert all(r[1] == -1.0 and r[0] in (0.0, 1.0) for r, _ in edges.values())
    shortest = client.compose({"env": name, "terms": [
        {"model": model, "component": "goal", "weight": 10},
        {"model": model, "component": "step", "weight": 1}]})
    assert [t["return"] for t in shortest["term_returns"]] == [1.0, -6.0]


def test_a_reward_that_does_not_fit_the_model_is_refused_at_once(client, lake):
    model = model_of(client, lake, components=["a", "b", "c"])
    env = RecordEdges(frozen_lake(), client, model)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"has 3 components \(a, b, c\), but the env's reward "
                                         "is a number"):
        env.step(2)
    assert env.edges == {}
    scalar = RecordEdges(frozen_lake(), client, model_of(client, lake))
    with pytest.raises(ValueError, match="has one reward, but the env's reward is a vector of 2"):
        scalar.record(0, 2, 1, np.array([1.0, 2.0]))
    assert scalar.edges == {}


def test_epsilon_greedy_learns_its_scalarization(client, lake):
    model = model_of(client, lake)
    env = RecordEdges(frozen_lake(), client, model)
    result = run_policy(env, RecordConfig(episodes=400, seed=3, policy="epsilon-greedy",
                                          epsilon=0.2, alpha=0.5), progress=False)
    env.close()
    late = result.returns[-100:]
    assert sum(late) / len(late) > 0.5  # mostly greedy by then, and the greedy path is found
    assert client.compose({"env": lake, "terms": [{"model": model}]})["return"] == 1.0


def test_qstore_record_makes_one_vector_model_of_an_imported_env(client, server, new_name,
                                                                 capsys):
    pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
    pytest.importorskip("app.envs.kinds.farama.importer",
                        reason="the importer of envs by id is not on this branch")
    from app.cli import main as cli

    name = new_name("fruit")
    client.request("POST", "/envs", json={"name": name, "kind": "mo-gymnasium",
                                          "params": {"id": "fruit-tree-v0",
                                                     "kwargs": {"depth": 5}}})
    env = client.get_env(name)
    cli(["record", "--server", server.base_url, "--env", name, "--episodes", "400",
         "--seed", "3", "--no-progress"])
    (model,) = client.iter_models(env=name)
    assert model["status"] == "ready" and model["algorithm"] == "random"
    assert model["components"] == env["reward_names"] and len(env["reward_names"]) == 6
    # every edge of the depth-5 tree (2 + 4 + … + 32), each reward a vector of 6
    edges = list(client.iter_edges(model["id"]))
    assert len(edges) == 62 and all(len(e["reward"]) == 6 for e in edges)
    assert sum(e["visits"] for e in edges) == 400 * 5
    assert capsys.readouterr().out.startswith(
        f"model {model['id']} (explore v1, ready): 62 edges from 2000 steps of 400 random "
        "episodes; components: ")
    # the same seed records the same edges again
    cli(["record", "--server", server.base_url, "--env", name, "--episodes", "400",
         "--seed", "3", "--no-progress", "--policy", "epsilon-greedy", "--weights",
         "1,0,0,0,0,0", "--task", "protein"])
    (learned,) = client.iter_models(env=name, task="protein")
    assert learned["algorithm"] == "q-learning" and learned["n_edges"] <= 62


def test_qstore_record_refuses_what_it_cannot_run(client, server, lake, capsys):
    from app.cli import main as cli

    with pytest.raises(SystemExit, match=r"qstore record: env \S+ is of kind none \(registered "
                                         r"by hand\)"):
        cli(["record", "--server", server.base_url, "--env", lake, "--no-progress"])
    with pytest.raises(SystemExit) as exit_:
        cli(["record", "--server", server.base_url, "--env", lake, "--policy", "greedy"])
    assert exit_.value.code == 2 and "invalid choice: 'greedy'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        cli(["record", "--server", server.base_url, "--env", "no-such-env"])
    assert exit_.value.code == 1
    assert "Not found (404)" in capsys.readouterr().err
    assert list(client.iter_models(env=lake)) == []


SLIP_GRID = {"size": 5, "moves": 2, "slip": 0.2}
"""Right and down, each slipping to the other with 0.2 (off the grid: not taken)."""


def test_qstore_record_on_a_built_in_slip_grid(client, server, new_name, capsys):
    """A built-in kind steps the model the server builds: every outcome with its count, each
    reward the vector of the env's tasks, no unavailable action (the env's action mask); the
    counts estimate P, and the compose on them is near the true optimum on the true P."""
    from app.cli import main as cli
    from app.envs.registry import build
    from app.rl.expected import optimal, policy_table, policy_value
    from tests.test_stochastic_measure import empirical

    name = new_name("slipgrid")
    r = client.http.post("/envs", json={"name": name, "kind": "grid", "params": SLIP_GRID})
    assert r.status_code == 201 and r.json()["dynamics"] == "stochastic", r.text
    env = client.get_env(name)
    cli(["record", "--server", server.base_url, "--env", name, "--episodes", "3000",
         "--seed", "0", "--no-progress"])
    (model,) = client.iter_models(env=name)
    assert model["status"] == "ready" and model["components"] == env["reward_names"]
    assert capsys.readouterr().out.startswith(f"model {model['id']} (explore v1, ready)")
    true = build("grid", SLIP_GRID).outcomes
    outcome = {}
    for s in range(true.n_states):
        for a in range(true.n_actions):
            for k in range(*true.sa_ptr[[s * true.n_actions + a, s * true.n_actions + a + 1]]):
                outcome[s, a, int(true.dst[k])] = k
    edges = list(client.iter_edges(int(model["id"])))
    n_sa: Counter[tuple[int, int]] = Counter()
    for e in edges:
        k = outcome[e["src"], e["action"], e["dst"]]  # a true outcome: none of a no-op
        assert e["reward"] == [float(true.rewards[t][k]) for t in env["reward_names"]]
        n_sa[e["src"], e["action"]] += e["visits"]
    assert max(Counter((e["src"], e["action"]) for e in edges).values()) == 2  # it slipped
    for e in edges:
        if n_sa[e["src"], e["action"]] >= 300:
            k = outcome[e["src"], e["action"], e["dst"]]
            assert abs(e["visits"] / n_sa[e["src"], e["action"]] - true.prob[k]) < 0.1
    answer = client.compose({"env": name, "terms": [
        {"model": int(model["id"]), "component": c, "weight": 1.0} for c in ("path", "hazard")]})
    p_hat = empirical(client, int(model["id"]), env)  # value iteration on the stored counts
    oracle = optimal(p_hat, p_hat.rewards["path"] + p_hat.rewards["hazard"], open_value=-np.inf)
    assert answer["expected_return"] == pytest.approx(oracle.value, abs=1e-9)
    reward = true.composed_reward({"path": 1.0, "hazard": 1.0})
    value = policy_value(true, reward, policy_table(answer["policy"], true.n_states,
                                                    true.horizon))
    best = optimal(true, reward).value  # 104.1; a uniformly random policy's: 99.8
    print(f"slip grid recorded: true optimum {best:.4f}, the compose's {value:.4f} on the true P")
    assert best - 0.01 * abs(best) < value <= best + 1e-9


def test_the_wrapper_on_a_built_in_env_records_no_unavailable_action(client, new_name):
    """An agent's own loop inside :class:`RecordEdges` over a built-in grid: an unavailable
    action is the env's no-op (``info["invalid"]``), recorded as nothing; the slip grid's
    successors are all kept, and a deterministic grid (slip 0) records as one."""
    from app.sdk.recording import gym_env_of

    for slip in (0.2, 0.0):
        name = new_name("grid")
        params = {**SLIP_GRID, "slip": slip}
        r = client.http.post("/envs", json={"name": name, "kind": "grid", "params": params})
        assert r.status_code == 201, r.text
        env = RecordEdges(gym_env_of(client.get_env(name)), client, model_of(
            client, name, components=client.get_env(name)["reward_names"]), seal=False)
        assert env.stochastic == (slip > 0)
        _, info = env.reset(seed=0)
        assert info["action_mask"].tolist() == [1, 1]
        for _ in range(4):  # right along the top row, to its last cell
            _, _, _, _, info = env.step(0)
        top_right = env.state
        if slip == 0.0:
            assert top_right == 4 and info["action_mask"].tolist() == [0, 1]
            recorded = dict(env.edges)
            _, reward, terminated, _, info = env.step(0)  # off the grid: unavailable
            assert info["invalid"] and env.state == top_right and not terminated
            assert env.edges == recorded and env.steps == 4
            assert reward.tolist() == [-0.1] * len(env.components or [])
        result = run_policy(env, RecordConfig(episodes=200, seed=1), progress=False)
        env.close()
        edges = stored(client, env.model)
        assert sum(v for _, v in edges.values()) == env.steps
        assert env.steps == result.steps + 4  # every step of the policy's recorded once
        successors = Counter((s, a) for s, a, _ in edges)
        assert max(successors.values()) == (2 if slip else 1)
