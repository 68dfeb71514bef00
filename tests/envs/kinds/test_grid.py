"""Grid World (app/envs/kinds/grid/model.py).

Expected numbers come from the documented definitions only: ``path`` pays
``dis(s) − dis(s')`` and 100 on entering the target, ``gold`` +1 per gold not yet collected and
100 at the target, so with right/down moves the best return of ``path + gold`` is
``(2W − 3) + 100 + (W − 2) + 100 = 3W + 195``.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.envs.kinds.grid.model import (
    HAZARD_PENALTY,
    MAX_SIZE_FOUR_MOVES,
    TARGET_BONUS,
    cell_of,
    default_horizon,
    grid_name,
    make_grid,
)
from app.rl.evaluate import full_graph, path_return, true_optimum
from app.solvers.common import NoPathError

PATH_GOLD = {"path": 1.0, "gold": 1.0}
RIGHT, DOWN, LEFT, UP = 0, 1, 2, 3


def state_of(size: int, row: int, col: int, mask: int = 0) -> int:
    """The state id of a cell (and, with four moves, a gold mask), as the module documents."""
    return mask * size * size + row * size + col


def staircase(size: int) -> list[int]:
    """right, down, right, down, …: along the diagonal, through every gold."""
    return [RIGHT, DOWN] * (size - 1)


def walk(mdp, actions: list[int]) -> list[int]:
    states = [mdp.start]
    for a in actions:
        s2 = int(mdp.next_state[states[-1], a])
        assert s2 >= 0, f"action {a} unavailable in {states[-1]}"
        states.append(s2)
    return states


# --- the documented optimum ---------------------------------------------------------------


@pytest.mark.parametrize("size", [2, 3, 4, 5, 8, 13, 50])
def test_combined_optimum_is_3w_plus_195(size: int) -> None:
    mdp = make_grid(size)
    sol = true_optimum(mdp, PATH_GOLD)
    assert sol.ret == 3 * size + 195
    assert sol.reached_goal
    assert len(sol.edges) == 2 * size - 2  # every right/down path has the same length
    # each term's share, from the definitions
    assert sol.term_returns == (2 * size + 97, size + 98)
    # the solver's path is a real path of the env, with the same return
    assert path_return(mdp, sol.states.tolist(), sol.actions.tolist(), PATH_GOLD) == sol.ret


@pytest.mark.parametrize("size", [2, 3, 6, 9])
def test_staircase_attains_3w_plus_195(size: int) -> None:
    mdp = make_grid(size)
    states = walk(mdp, staircase(size))
    assert states[-1] == state_of(size, size - 1, size - 1)
    assert mdp.is_goal(states[-1])
    assert path_return(mdp, states, staircase(size), PATH_GOLD) == 3 * size + 195


@pytest.mark.parametrize("size", [3, 5, 8])
def test_every_right_down_path_pays_the_same_path_reward(size: int) -> None:
    """``path`` telescopes: any monotone path to the target earns 2W − 3 + 100."""
    mdp = make_grid(size)
    rng = np.random.default_rng(size)
    for _ in range(20):
        moves = [RIGHT] * (size - 1) + [DOWN] * (size - 1)
        rng.shuffle(moves)
        states = walk(mdp, moves)
        assert mdp.is_goal(states[-1])
        assert path_return(mdp, states, moves, {"path": 1.0}) == 2 * size - 3 + TARGET_BONUS
        assert path_return(mdp, states, moves, {"step-cost": 1.0}) == -(2 * size - 2)


def test_optimum_less_than_all_golds_off_staircase() -> None:
    """Skipping the diagonal loses golds: a path along the top row then down collects none."""
    size = 6
    mdp = make_grid(size)
    moves = [RIGHT] * (size - 1) + [DOWN] * (size - 1)
    states = walk(mdp, moves)
    assert path_return(mdp, states, moves, {"gold": 1.0}) == TARGET_BONUS


# --- graph shape ----------------------------------------------------------------------------


@pytest.mark.parametrize("size", [2, 3, 4, 7])
def test_right_down_graph_is_a_dag_and_four_moves_is_not(size: int) -> None:
    two = full_graph(make_grid(size), ["path", "gold"])
    assert two.is_dag
    assert two.max_depth == 2 * size - 2
    four = full_graph(make_grid(size, moves=4), ["path", "gold"])
    assert not four.is_dag
    assert four.max_depth is None


@pytest.mark.parametrize("size", [2, 3, 4, 6])
def test_state_counts_and_goals(size: int) -> None:
    two = make_grid(size)
    assert two.n_states == size * size
    assert two.n_actions == 2
    assert two.action_names == ("right", "down")
    assert two.goals.tolist() == [size * size - 1]
    assert two.start == 0
    assert two.horizon == default_horizon(size) == max(100, 4 * size)
    four = make_grid(size, moves=4)
    golds = size - 2
    assert four.n_states == size * size * 2**golds
    assert four.n_actions == 4
    assert four.action_names == ("right", "down", "left", "up")
    assert four.goals.tolist() == [m * size * size + size * size - 1 for m in range(2**golds)]
    assert set(two.tasks) == set(four.tasks) == {"path", "gold", "hazard", "step-cost"}


@pytest.mark.parametrize("moves", [2, 4])
def test_unavailable_actions_are_minus_one_never_self_loops(moves: int) -> None:
    size = 4
    mdp = make_grid(size, moves=moves)
    assert not (mdp.next_state == np.arange(mdp.n_states)[:, None]).any()
    for s in range(mdp.n_states):
        r, c = cell_of(s, size)
        at_target = (r, c) == (size - 1, size - 1)
        for a, name in enumerate(mdp.action_names):
            dr, dc = {"right": (0, 1), "down": (1, 0), "left": (0, -1), "up": (-1, 0)}[name]
            on_grid = 0 <= r + dr < size and 0 <= c + dc < size
            s2 = int(mdp.next_state[s, a])
            if at_target or not on_grid:
                assert s2 == -1
                for task in mdp.tasks:
                    assert mdp.rewards[task][s, a] == 0.0
            else:
                assert cell_of(s2, size) == (r + dr, c + dc)
    # all actions are unavailable at every goal (goals are absorbing)
    assert (mdp.next_state[mdp.goals] == -1).all()
    assert not mdp.valid[mdp.goals].any()


# --- rewards by hand ----------------------------------------------------------------------


def test_two_move_rewards_by_hand() -> None:
    size = 4
    g = make_grid(size)
    R = g.rewards
    s00, s01, s10, s11 = (state_of(size, 0, 0), state_of(size, 0, 1), state_of(size, 1, 0),
                          state_of(size, 1, 1))
    assert g.next_state[s00, RIGHT] == s01 and g.next_state[s00, DOWN] == s10
    # one step closer, no gold
    assert R["path"][s00, RIGHT] == 1.0 and R["gold"][s00, RIGHT] == 0.0
    assert R["step-cost"][s00, RIGHT] == -1.0
    # entering the gold at (1, 1) from above and from the left
    assert R["gold"][s01, DOWN] == 1.0 and R["gold"][s10, RIGHT] == 1.0
    assert R["path"][s01, DOWN] == 1.0
    # leaving a gold pays no gold
    assert R["gold"][s11, RIGHT] == 0.0 and R["gold"][s11, DOWN] == 0.0
    # entering the target pays 100 in both tasks (not 1 for the step closer)
    left_of_target, above_target = state_of(size, 3, 2), state_of(size, 2, 3)
    for s, a in ((left_of_target, RIGHT), (above_target, DOWN)):
        assert g.next_state[s, a] == state_of(size, 3, 3)
        assert R["path"][s, a] == TARGET_BONUS
        assert R["gold"][s, a] == TARGET_BONUS
        assert R["step-cost"][s, a] == -1.0
    # off the grid
    assert g.next_state[state_of(size, 0, 3), RIGHT] == -1
    assert g.next_state[state_of(size, 3, 0), DOWN] == -1


def test_four_move_gold_pays_once() -> None:
    size = 4
    g = make_grid(size, moves=4)
    R = g.rewards
    # golds at (1,1) (bit 0) and (2,2) (bit 1)
    s01 = state_of(size, 0, 1)
    s11_m1 = state_of(size, 1, 1, mask=1)
    assert g.next_state[s01, DOWN] == s11_m1  # entering the gold sets its bit
    assert R["gold"][s01, DOWN] == 1.0
    s12_m1 = state_of(size, 1, 2, mask=1)
    assert g.next_state[s11_m1, RIGHT] == s12_m1
    assert R["gold"][s11_m1, RIGHT] == 0.0
    assert R["path"][s11_m1, RIGHT] == 1.0
    # coming back to the same gold with its bit set pays nothing, and moving away costs a step
    assert g.next_state[s12_m1, LEFT] == s11_m1
    assert R["gold"][s12_m1, LEFT] == 0.0
    assert R["path"][s12_m1, LEFT] == -1.0
    # the same move without the bit set pays the gold
    s12_m0 = state_of(size, 1, 2)
    assert g.next_state[s12_m0, LEFT] == s11_m1
    assert R["gold"][s12_m0, LEFT] == 1.0
    # a second gold adds its own bit
    s21_m1 = state_of(size, 2, 1, mask=1)
    assert g.next_state[s21_m1, RIGHT] == state_of(size, 2, 2, mask=3)
    assert R["gold"][s21_m1, RIGHT] == 1.0
    # the target pays 100 with any mask
    for mask in range(4):
        s = state_of(size, 3, 2, mask)
        assert g.next_state[s, RIGHT] == state_of(size, 3, 3, mask)
        assert R["path"][s, RIGHT] == TARGET_BONUS == R["gold"][s, RIGHT]
    # off the grid at the start
    assert g.next_state[0, LEFT] == -1 and g.next_state[0, UP] == -1


def test_four_move_random_walks_collect_each_gold_at_most_once() -> None:
    size = 5
    g = make_grid(size, moves=4)
    rng = np.random.default_rng(7)
    for _ in range(200):
        s, paid = g.start, []
        for _ in range(60):
            acts = np.flatnonzero(g.valid[s])
            if not len(acts):
                break
            a = int(rng.choice(acts))
            s2 = int(g.next_state[s, a])
            r = g.rewards["gold"][s, a]
            if r == 1.0:
                paid.append(cell_of(s2, size))
            else:
                assert r in (0.0, TARGET_BONUS)
            s = s2
        assert len(paid) == len(set(paid)) <= size - 2
        assert all(r == c for r, c in paid)  # golds are on the diagonal


@pytest.mark.parametrize("moves", [2, 4])
def test_path_and_step_cost_follow_manhattan_definition(moves: int) -> None:
    size = 5
    g = make_grid(size, moves=moves)
    s, a = np.nonzero(g.valid)
    for si, ai in zip(s.tolist(), a.tolist(), strict=True):
        s2 = int(g.next_state[si, ai])
        (r1, c1), (r2, c2) = cell_of(si, size), cell_of(s2, size)
        dis1 = (size - 1 - r1) + (size - 1 - c1)
        dis2 = (size - 1 - r2) + (size - 1 - c2)
        expected = TARGET_BONUS if dis2 == 0 else dis1 - dis2
        assert g.rewards["path"][si, ai] == expected
        assert g.rewards["step-cost"][si, ai] == -1.0


def test_hazards() -> None:
    size = 8
    g = make_grid(size, hazard_seed=3)
    h = g.rewards["hazard"]
    s, a = np.nonzero(g.valid)
    dst = g.next_state[s, a]
    by_cell: dict[int, set[float]] = {}
    for d, r in zip(dst.tolist(), h[s, a].tolist(), strict=True):
        by_cell.setdefault(d, set()).add(r)
    # the hazard reward is a property of the cell entered
    assert all(len(v) == 1 for v in by_cell.values())
    hazard_cells = {d for d, v in by_cell.items() if v == {HAZARD_PENALTY}}
    assert all(v <= {0.0, HAZARD_PENALTY} for v in by_cell.values())
    assert hazard_cells  # a fifth of 64 cells: some exist
    # never the start, the target or a gold
    diag = {state_of(size, i, i) for i in range(1, size - 1)}
    assert not hazard_cells & (diag | {0, size * size - 1})
    # another seed, another set; density 0, none
    other = make_grid(size, hazard_seed=4).rewards["hazard"]
    assert not np.array_equal(other, h)
    assert not make_grid(size, hazard_density=0.0).rewards["hazard"].any()
    # the same seed gives the same hazards
    assert np.array_equal(make_grid(size, hazard_seed=3).rewards["hazard"], h)


def test_composed_reward_is_weighted_sum() -> None:
    g = make_grid(4)
    rc = g.composed_reward({"path": 2.0, "gold": -0.5, "step-cost": 3.0})
    expected = 2.0 * g.rewards["path"] - 0.5 * g.rewards["gold"] + 3.0 * g.rewards["step-cost"]
    assert np.array_equal(rc, expected)
    with pytest.raises(KeyError):
        g.composed_reward({"nope": 1.0})


def test_names_and_cells() -> None:
    assert grid_name(8) == "grid-8"
    assert grid_name(8, 4) == "grid-8-m4"
    assert make_grid(5).name == "grid-5" and make_grid(5, moves=4).name == "grid-5-m4"
    assert cell_of(state_of(5, 3, 2, mask=6), 5) == (3, 2)
    assert make_grid(3).kind == "grid"
    assert make_grid(3, horizon=7).horizon == 7


@pytest.mark.parametrize(
    "kwargs",
    [
        {"size": 1},
        {"size": 0},
        {"size": -3},
        {"size": 4, "moves": 3},
        {"size": 4, "moves": 1},
        {"size": MAX_SIZE_FOUR_MOVES + 1, "moves": 4},
        {"size": 4, "hazard_density": 1.0},
        {"size": 4, "hazard_density": -0.1},
    ],
)
def test_make_grid_validation(kwargs) -> None:
    with pytest.raises(ValueError):
        make_grid(**kwargs)


def test_true_optimum_respects_horizon() -> None:
    size = 4
    with pytest.raises(NoPathError):
        true_optimum(make_grid(size), PATH_GOLD, horizon=2 * size - 3)
    assert true_optimum(make_grid(size), PATH_GOLD, horizon=2 * size - 2).ret == 3 * size + 195
