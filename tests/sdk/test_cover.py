"""``qstore record --policy cover``: every reachable ``(s, a)``, found by the recorded graph
alone, on both databases through the real CLI and a live server."""

from __future__ import annotations

from collections import Counter, deque

import pytest

pytest.importorskip("gymnasium", reason="the extra 'gym' is not installed")

from app.cli import main as cli
from app.contract.envs import EnvCreate
from app.envs.registry import build

ICE = {"id": "FrozenLake-v1"}
"""FrozenLake 4×4 on ice: stochastic."""
DRY = {"id": "FrozenLake-v1", "kwargs": {"is_slippery": False}}
"""The same lake without slipping: deterministic, with walls (self-loops) and holes (ends)."""


def reachable_pairs(params: dict[str, object]) -> list[tuple[int, int]]:
    """The breadth-first oracle, on the env's true model: every available ``(s, a)`` of every
    non-goal state reachable from the start, in the order breadth-first search meets them."""
    model = build("gymnasium", params).outcomes
    goals = set(model.goals.tolist())
    seen, queue, pairs = {model.start}, deque([model.start]), []
    while queue:
        s = queue.popleft()
        if s in goals:
            continue
        for a in range(model.n_actions):
            lo, hi = model.sa_ptr[s * model.n_actions + a:s * model.n_actions + a + 2]
            if lo == hi:
                continue
            pairs.append((s, a))
            for s2 in model.dst[lo:hi].tolist():
                if s2 not in seen:
                    seen.add(s2)
                    queue.append(s2)
    return pairs


def register(client, name: str, params: dict[str, object]) -> dict[str, object]:
    r = client.http.post("/envs", json={"name": name, "kind": "gymnasium", "params": params})
    assert r.status_code == 201, r.text
    return r.json()


def visits_by_pair(client, model: int) -> Counter[tuple[int, int]]:
    n: Counter[tuple[int, int]] = Counter()
    for e in client.iter_edges(model):
        n[e["src"], e["action"]] += e["visits"]
    return n


def test_cover_stops_by_itself_having_tried_every_reachable_pair(client, server, new_name,
                                                                  capsys):
    name = new_name("dry")
    env = register(client, name, DRY)
    assert env["dynamics"] == "deterministic"
    cli(["record", "--server", server.base_url, "--env", name, "--policy", "cover",
         "--seed", "4", "--no-progress"])
    (model,) = client.iter_models(env=name)
    assert model["algorithm"] == "cover" and model["status"] == "ready"
    oracle = reachable_pairs(DRY)
    tried = visits_by_pair(client, int(model["id"]))
    assert sorted(tried) == sorted(oracle) and len(oracle) == len(set(oracle))
    out = capsys.readouterr().out.splitlines()
    steps = sum(tried.values())
    states = len({s for s, _ in oracle})
    assert out[1].startswith(f"cover: {len(oracle)} of {len(oracle)} pairs of {states} states "
                             f"at 1 visit in {steps} steps, ")
    assert out[1].endswith(": every reachable pair")
    # a walk to the nearest untried pair repeats little: far fewer steps than a random walk
    # needs to see them all (the same lake, the same seed)
    cli(["record", "--server", server.base_url, "--env", name, "--policy", "random",
         "--seed", "4", "--max-steps", str(steps), "--task", "random", "--no-progress"])
    (walk,) = client.iter_models(env=name, task="random")
    assert len(visits_by_pair(client, int(walk["id"]))) < len(oracle)


def test_max_steps_caps_cover_and_says_so(client, server, new_name, capsys):
    name = new_name("dry")
    register(client, name, DRY)
    cli(["record", "--server", server.base_url, "--env", name, "--policy", "cover",
         "--max-steps", "7", "--no-progress"])
    (model,) = client.iter_models(env=name)
    assert sum(visits_by_pair(client, int(model["id"])).values()) == 7
    assert capsys.readouterr().out.splitlines()[1].endswith("stopped (max-steps)")


def test_cover_on_a_stochastic_env_brings_every_reachable_pair_to_the_target(
        client, server, new_name, capsys):
    name = new_name("ice")
    assert register(client, name, ICE)["dynamics"] == "stochastic"
    cli(["record", "--server", server.base_url, "--env", name, "--policy", "cover",
         "--min-visits", "6", "--seed", "2", "--no-progress"])
    (model,) = client.iter_models(env=name)
    n = visits_by_pair(client, int(model["id"]))
    oracle = reachable_pairs(ICE)
    assert sorted(n) == sorted(oracle)
    assert min(n[p] for p in oracle) >= 6
    assert "every reachable pair" in capsys.readouterr().out


@pytest.mark.parametrize(("flags", "message"), [
    (["--policy", "cover", "--min-visits", "0"], "min-visits must be ≥ 1, not 0"),
    (["--policy", "random", "--min-visits", "3"], "min-visits is the visit target of "
                                                  "--policy cover"),
    (["--policy", "cover", "--max-steps", "0"], "max-steps must be ≥ 1"),
])
def test_bad_flags_are_clear_errors_that_store_nothing(client, server, new_name, flags,
                                                       message):
    name = new_name("dry")
    register(client, name, DRY)
    with pytest.raises(SystemExit, match=f"qstore record: {message}"):
        cli(["record", "--server", server.base_url, "--env", name, *flags, "--no-progress"])
    assert list(client.iter_models(env=name)) == []


def test_cover_refuses_an_env_it_cannot_step_and_stores_nothing(client, server, new_name):
    name = new_name("byhand")
    client.ensure_env(EnvCreate(name=name, n_states=16, n_actions=4, goals=[15]))
    with pytest.raises(SystemExit, match=r"qstore record: env \S+ is of kind none \(registered "
                                         r"by hand\).*whose model it can step"):
        cli(["record", "--server", server.base_url, "--env", name, "--policy", "cover",
             "--no-progress"])
    assert list(client.iter_models(env=name)) == []


def test_the_refinement_samples_the_better_action_until_it_is_sure():
    """A one-step stochastic env whose state ids are not 0…n (a codec's): action 1 pays 1 half
    the time, action 0 a quarter. After the coverage target the optimism prefers action 1 (the
    greedy policy's pair), and stops once that pair has ``refine_visits``."""
    import numpy as np

    from app.sdk.cover import Cover, CoverConfig

    config = CoverConfig(min_visits=4, refine_visits=60, replan_every=1)
    cover = Cover(stochastic=True, config=config, n_actions=2, horizon=1)
    rng = np.random.default_rng(0)
    start, win, lose = 7_000, 8_000, 9_000
    taken: Counter[int] = Counter()
    for _ in range(10_000):
        cover.see(start, (0, 1), at_reset=True)
        a = cover.act(start, 1)
        if a is None:
            break
        taken[a] += 1
        s2 = win if rng.random() < (0.5 if a == 1 else 0.25) else lose
        cover.update(start, a, s2, float(s2 == win), terminated=True)
    assert cover.refined and cover.remaining == 0
    assert cover.visits[start, 1] >= 60 and taken[1] > taken[0] >= 4
