"""StochasticMDP (app/core/mdp.py), the slippery grid (app/envs/kinds/grid/model.py), expected
returns on a known model (app/rl/expected.py) and the one Gymnasium env over a stochastic model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.mdp import StochasticMDP
from app.envs.kinds.grid.model import make_grid, slippery
from app.envs.registry import build
from app.rl.evaluate import true_optimum
from app.rl.expected import evaluate, optimal, policy_table, policy_value

PATH_GOLD = {"path": 1.0, "gold": 1.0}


def two_state(prob=(0.75, 0.25), **kw) -> StochasticMDP:
    """State 0, one action: back to 0 (reward 0, p 0.75) or to goal 1 (reward 1, p 0.25)."""
    fields = dict(name="two", kind="test", sa_ptr=np.array([0, 2, 2]), dst=np.array([0, 1]),
                  prob=np.array(prob, dtype=float), rewards={"r": np.array([0.0, 1.0])},
                  start=0, goals=np.array([1]), horizon=3, action_names=("go",))
    fields.update(kw)
    return StochasticMDP(**fields)


def test_the_model_checks_its_arrays():
    m = two_state()
    assert (m.n_states, m.n_actions, m.n_outcomes, m.max_successors) == (2, 1, 2, 2)
    assert m.valid.tolist() == [[True], [False]] and m.outcome_sa.tolist() == [0, 0]
    with pytest.raises(ValueError, match=r"sum to 0\.5"):
        two_state(prob=(0.25, 0.25))
    with pytest.raises(ValueError, match="> 0"):
        two_state(prob=(0.0, 1.0))
    with pytest.raises(ValueError, match="outside"):
        two_state(dst=np.array([0, 2]))
    with pytest.raises(ValueError, match="goals are absorbing"):
        two_state(goals=np.array([0]))
    with pytest.raises(ValueError, match="rise from 0"):
        two_state(sa_ptr=np.array([0, 2, 1]))


def test_backward_induction_by_hand():
    # P(reach the goal within k steps) = 1 − 0.75^k
    m = two_state()
    plan = optimal(m, m.rewards["r"])
    assert plan.values[:, 0] == pytest.approx([0, 1 - 0.75, 1 - 0.75**2, 1 - 0.75**3])
    assert plan.value == pytest.approx(1 - 0.75**3)
    assert plan.actions[:, 1].tolist() == [-1, -1, -1]  # the goal: nothing to do
    # discounted: V_k = 0.25·1 + 0.75·γ·V_{k−1}
    v = 0.0
    for _ in range(3):
        v = 0.25 + 0.75 * 0.5 * v
    assert optimal(m, m.rewards["r"], gamma=0.5).value == pytest.approx(v)


def test_from_outcomes_merges_and_normalises_counts():
    m = StochasticMDP.from_outcomes(
        name="c", kind="test", n_states=3, action_names=("a", "b"),
        src=np.array([0, 0, 0, 0]), action=np.array([1, 1, 1, 0]), dst=np.array([2, 1, 2, 1]),
        prob=np.array([3.0, 2.0, 5.0, 7.0]), rewards={"r": np.array([1.0, 0.0, 1.0, 4.0])},
        start=0, goals=np.array([2]), horizon=5)
    assert m.sa_ptr.tolist() == [0, 1, 3, 3, 3, 3, 3]
    assert m.dst.tolist() == [1, 1, 2] and m.prob.tolist() == [1.0, 0.2, 0.8]
    assert m.rewards["r"].tolist() == [4.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="two r rewards"):
        StochasticMDP.from_outcomes(
            name="c", kind="test", n_states=2, action_names=("a",), src=np.array([0, 0]),
            action=np.array([0, 0]), dst=np.array([1, 1]), prob=np.ones(2),
            rewards={"r": np.array([1.0, 2.0])}, start=0, goals=np.array([1]), horizon=2)


@pytest.mark.parametrize("moves", [2, 4])
@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_a_deterministic_model_as_outcomes_has_exacts_optimum(moves, gamma):
    g = make_grid(4, moves=moves)
    m = StochasticMDP.from_tabular(g)
    horizon = 12
    best = true_optimum(g, PATH_GOLD, gamma=gamma, horizon=horizon)
    plan = optimal(m, m.composed_reward(PATH_GOLD), horizon=horizon, gamma=gamma)
    assert plan.value == pytest.approx(best.ret, abs=1e-9)
    # and the optimal plan, evaluated as a policy, earns its own value
    assert policy_value(m, m.composed_reward(PATH_GOLD), plan.actions, horizon, gamma) \
        == pytest.approx(plan.value, abs=1e-9)


@pytest.mark.parametrize("moves", [2, 4])
def test_slip_zero_is_todays_grid_and_slip_spreads_each_move(moves):
    plain = build("grid", {"size": 5, "moves": moves})
    assert not plain.stochastic and plain.dynamics == "deterministic"
    same = build("grid", {"size": 5, "moves": moves, "slip": 0.0})
    assert np.array_equal(same.mdp.next_state, plain.mdp.next_state)
    slip = build("grid", {"size": 5, "moves": moves, "slip": 0.2})
    m = slip.model
    assert slip.stochastic and slip.dynamics == "stochastic" and isinstance(m, StochasticMDP)
    assert m.name == ("grid-5-slip0.2" if moves == 2 else "grid-5-m4-slip0.2")
    g = plain.mdp
    assert np.array_equal(m.valid, g.valid)  # slipping never makes an action available
    for s in range(g.n_states):
        for a in range(g.n_actions):
            where = m.outcomes(s, a)
            if not g.valid[s, a]:
                assert where.start == where.stop
                continue
            intended = int(g.next_state[s, a])
            got = dict(zip(m.dst[where].tolist(), m.prob[where].tolist(), strict=True))
            assert sum(got.values()) == pytest.approx(1.0)
            # the intended move keeps at least 1 − slip, and sideways ones are real moves
            assert got[intended] >= 0.8 - 1e-12
            moves_to = {int(g.next_state[s, b]): b for b in range(g.n_actions) if g.valid[s, b]}
            for dst, p in got.items():
                b = moves_to[dst]
                if dst != intended:
                    assert p == pytest.approx(0.2 if moves == 2 else 0.1)
                for task in g.tasks:  # each outcome's reward is that move's
                    k = where.start + m.dst[where].tolist().index(dst)
                    assert m.rewards[task][k] == g.rewards[task][s, b]
    if moves == 2:  # right/down only: still a DAG
        assert (m.dst > m.outcome_sa // m.n_actions).all()
    with pytest.raises(ValueError, match="slip"):
        slippery(g, 1.0)


def test_evaluate_a_policy_against_monte_carlo_in_the_gym_env():
    pytest.importorskip("gymnasium")
    from app.rl.gym_env import TabularEnv

    m = build("grid", {"size": 4, "moves": 4, "slip": 0.3}).outcomes
    reward = m.composed_reward({"path": 1.0, "step-cost": 1.0})
    horizon = 10
    m = replace(m, horizon=horizon)
    policy = optimal(m, reward).actions
    policy[:, 5] = -1  # a state it says nothing about: uniform there
    want = policy_value(m, reward, policy)
    env = TabularEnv(m, reward, reward_scale=1.0)
    returns = []
    for episode in range(4000):
        s, _ = env.reset(seed=episode)
        total, done, k = 0.0, False, horizon
        rng = np.random.default_rng(episode)
        while not done:
            a = int(policy[k - 1, int(s)])
            if a < 0:
                a = int(rng.choice(np.flatnonzero(m.valid[int(s)])))
            s, r, terminated, truncated, _ = env.step(a)
            total += r
            k -= 1
            done = terminated or truncated
        returns.append(total)
    sem = np.std(returns) / np.sqrt(len(returns))
    assert abs(np.mean(returns) - want) < 4 * sem


def test_evaluate_refuses_an_action_the_model_lacks_and_reads_compose_policies():
    m = build("grid", {"size": 3, "slip": 0.1}).outcomes
    reward = m.composed_reward(PATH_GOLD)
    with pytest.raises(ValueError, match="action 0 at state 2"):
        evaluate(m, reward, np.array([0, 0, 0, 0, 0, 0, 0, 0, -1]))
    table = policy_table([{"state": 0, "steps_left": None, "action": 1},
                          {"state": 1, "steps_left": 2, "action": 1},
                          {"state": 3, "steps_left": 1, "action": 0},
                          {"state": 3, "steps_left": -1, "action": 1}], m.n_states, 3)
    assert table[:, 0].tolist() == [1, 1, 1] and table[:, 1].tolist() == [-1, 1, -1]
    assert table[:, 3].tolist() == [0, 1, 1]  # its k = 1 row wins over its "any" row
    assert table[:, 2].max() == table[:, 4:].max() == -1


def test_the_gym_env_over_a_stochastic_model():
    pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from app.rl.gym_env import TabularEnv

    m = build("grid", {"size": 4, "slip": 0.4}).outcomes
    env = TabularEnv(m, m.rewards["path"])
    check_env(env, skip_render_check=True)

    def episode(seed):
        env.reset(seed=seed)
        seen, done = [], False
        while not done:
            s, _r, terminated, truncated, _ = env.step(0)  # always "right"
            seen.append(int(s))
            done = terminated or truncated
        return seen

    assert episode(3) == episode(3)  # seeded by reset
    assert len({tuple(episode(seed)) for seed in range(20)}) > 1  # and really random
    with pytest.raises(ValueError, match="does not match"):
        TabularEnv(m, np.zeros((m.n_states, m.n_actions)))


def test_an_open_state_of_an_empirical_model_is_avoided_while_steps_remain():
    # 0 --a0, +5--> 1 (not a goal, nothing recorded past it);  0 --a1, +1--> 2 (goal)
    m = StochasticMDP.from_outcomes(
        name="open", kind="test", n_states=3, action_names=("a0", "a1"), src=np.array([0, 0]),
        action=np.array([0, 1]), dst=np.array([1, 2]), prob=np.ones(2),
        rewards={"r": np.array([5.0, 1.0])}, start=0, goals=np.array([2]), horizon=2)
    assert optimal(m, m.rewards["r"]).value == 5.0  # a dead end of a true model: worth 0
    for gamma in (1.0, 0.5, 0.0):
        plan = optimal(m, m.rewards["r"], gamma=gamma, open_value=-np.inf)
        assert (plan.value, plan.actions[1, 0]) == (1.0, 1)
        assert plan.actions[0, 0] == 0  # the last step may enter it: nothing follows


def test_q_learning_in_a_stochastic_model_approaches_its_optimum():
    pytest.importorskip("gymnasium")
    from app.rl.agents import TabularConfig, train_tabular

    m = build("gymnasium", {"id": "FrozenLake-v1"}).outcomes
    reward = m.rewards["reward"]
    config = TabularConfig(episodes=6000, epsilon_decay=0.999, seed=3)  # γ 0.99, α 0.1
    q = train_tabular(m, reward, config)
    greedy = np.where(m.valid, q, -np.inf).argmax(axis=1)
    best = optimal(m, reward).value
    learned = policy_value(m, reward, greedy)
    untrained = policy_value(m, reward, np.zeros(m.n_states, dtype=np.int64))
    assert untrained < 0.1 < best - 0.1 < learned <= best + 1e-12
    # a budget of steps stops training wherever it falls; the same seed trains the same Q
    short = train_tabular(m, reward, config, max_steps=500)
    assert np.array_equal(short, train_tabular(m, reward, config, max_steps=500))
    assert not np.array_equal(short, q)
    with pytest.raises(ValueError, match="per outcome"):
        train_tabular(m, np.zeros((m.n_states, m.n_actions)), config)
