"""``qstore compose`` prints a summary a person reads; ``--json`` the server's response."""

from __future__ import annotations

import json

import pytest

from app.cli import main as cli
from app.cli.summary import compose_summary, path_rows, problem_text
from app.envs.kinds.grid.model import grid_name, make_grid
from app.rl.agents import TabularConfig


@pytest.fixture(scope="module")
def grid_models(server) -> tuple[str, int]:
    """A 5×5 grid's env name and its path model (its gold model is ``gold@latest``)."""
    from app.sdk.client import Client
    from app.sdk.worker import train_and_stream

    mdp = make_grid(5)
    with Client(server.base_url) as client:
        ids = [train_and_stream(client, mdp, task, TabularConfig(episodes=300, seed=seed),
                                progress=False)["id"]
               for seed, task in enumerate(("path", "gold"))]
    return grid_name(5), ids[0]


def test_compose_prints_returns_path_and_grid(server, grid_models, capsys):
    env, path_model = grid_models
    args = ["compose", "--server", server.base_url, "--env", env,
            "--term", f"{path_model}", "--term", "gold@latest:2"]
    cli([*args, "--json"])
    result = json.loads(capsys.readouterr().out)
    cli(args)
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0].startswith(f"{env}: exact from state 0")
    assert f"return {result['return']:.6g}" in lines[1]
    assert "reached goal: yes" in lines[1]
    # one row a term, with its weight and return
    rows = {line.split()[0]: line.split() for line in lines if "(model" in line}
    assert rows["path"][-2:] == ["1", f"{result['term_returns'][0]['return']:.6g}"]
    assert rows["gold@latest"][-2:] == ["2", f"{result['term_returns'][1]['return']:.6g}"]
    # the path by action names, then the grid with it drawn: S … T, the golds it collects
    names = [s["action_name"] for s in result["path"]]
    assert set(names) <= {"right", "down"} and len(names) == 8
    step_rows = [line.split() for line in lines if line.split()[:1] and
                 line.split()[0].isdigit() and len(line.split()) >= 5]
    assert [r[2] for r in step_rows] == names
    grid = [line for line in lines if line.startswith(("S ", "· ", "$ ", "G ", "↓ ", "→ "))]
    assert len(grid) == 5 and grid[0].startswith("S") and grid[-1].endswith("T")
    assert sum(line.count("$") for line in grid) == result["term_returns"][1]["return"] - 100
    assert "edges every term recorded" in lines[-1]


def test_a_problem_goes_to_stderr_as_a_paragraph_and_as_json_under_json(server, capsys):
    args = ["compose", "--server", server.base_url, "--env", "no-such-env", "--term", "1"]
    with pytest.raises(SystemExit) as exit_:
        cli([*args, "--json"])
    assert exit_.value.code == 1
    captured = capsys.readouterr()
    problem = json.loads(captured.err)
    assert problem["status"] == 404 and captured.out == ""
    with pytest.raises(SystemExit) as exit_:
        cli(args)
    assert exit_.value.code == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.strip() == (f"qstore compose: {problem['title']} (404): "
                                    f"{problem['detail']} [env: no-such-env]")


def test_a_refusal_names_its_fields_and_every_field_error():
    problem = {"type": "about:blank", "title": "Unprocessable content", "status": 422,
               "detail": "terms.0.weight: Input should be a valid number", "instance": "/compose",
               "errors": [{"field": "terms.0.weight", "message": "Input should be a valid number"},
                          {"field": "solver", "message": "Input should be 'exact'"}],
               "limit": "max_horizon", "components": ["treasure", "time"]}
    text = problem_text(problem, width=1000)
    assert text == ("Unprocessable content (422): terms.0.weight: Input should be a valid number; "
                    "also solver: Input should be 'exact' [limit: max_horizon; components: "
                    "treasure, time]")
    assert all(len(line) <= 60 for line in problem_text(problem, width=60).splitlines())


def _step(t: int, **extra: object) -> dict[str, object]:
    return {"state": t, "action": t % 2, "action_name": None, "next_state": t + 1,
            "reward": 1.0, **extra}


def test_long_paths_show_their_ends_and_observations():
    path = [_step(t, observation=[t, 0]) for t in range(100)]
    headers, rows = path_rows(path, max_steps=8)
    assert headers[-1] == "observation"
    assert [r[0] for r in rows] == [0, 1, 2, 3, 4, 5, "…", 98, 99]
    assert rows[6][2] == "92 more steps"
    assert rows[-1][2] == "1" and rows[-1][-1] == "[99,0]"
    assert len(path_rows(path, max_steps=0)[1]) == 100
    # an env registered by hand has no observations: no column of nulls
    headers, _ = path_rows([_step(0, observation=None, next_observation=None)], max_steps=8)
    assert "observation" not in headers


def test_summary_names_components_and_the_transfer_source():
    result = {
        "env": "dst", "solver": "transfer", "start": 0, "gamma": 0.99, "horizon": 100,
        "path": [_step(0)], "return": -1.5, "reached_goal": False, "guarantee": "none",
        "term_returns": [{"model": 7, "task": "explore", "component": "time", "weight": -1.0,
                          "return": 1.5, "ref": None}],
        "source": {"model": 7, "task": "explore", "term": 0},
        "stats": {"states": 2, "edges": 1, "left_out": 0, "conflicts": 0, "total_ms": 0.5,
                  "cache_hit": True},
    }
    text = compose_summary(result, {"kind": "mo-gymnasium", "params": {}})
    assert "γ = 0.99" in text and "reached goal: no" in text
    assert "explore/time (model 7)" in text
    assert "policy followed: model 7 (explore), term 1" in text
    assert "cached graph" in text and "\nS" not in text



def test_a_stochastic_answer_prints_its_expectations_policy_and_rollout(client, new_name):
    """Over a live server: a stochastic env's compose, summarised."""
    from tests.service.api.test_compose_stochastic import a_problem, post_terms, register

    problem, weights = a_problem()
    env = new_name("slipsum")
    register(client, env, problem, horizon=8)
    ids = post_terms(client, env, problem)
    result = client.http.post("/compose", json={
        "env": env, "terms": [{"model": m, "weight": w} for m, w in zip(ids, weights,
                                                                          strict=True)]}).json()
    text = compose_summary(result, max_steps=3)
    lines = text.splitlines()
    assert lines[1].startswith(f"expected return {result['expected_return']:.6g}")
    assert f"{result['min_visits']} visits" in lines[1]
    stationary = [r for r in result["policy"] if r["steps_left"] is None]
    assert f"policy: the action of each of {len(stationary)} states" in text
    assert f"one rollout of it: {len(result['path'])} steps" in text
    assert "expected reward under the recorded model" in text
    header = next(line for line in lines if line.startswith("term"))
    assert header.split()[:4] == ["term", "weight", "expected", "rollout"]
    assert "expected reward" in next(line for line in lines if line.startswith("t "))
    if len(stationary) > 3:
        assert f"{len(stationary) - 3} more rows" in text
    # on the env's own model nothing was recorded: no visit counts
    assert "visits" not in compose_summary(result, max_steps=3, dynamics="true")


def _policy_answer(policy: list[dict[str, object]]) -> dict[str, object]:
    return {"env": "lake", "solver": "exact", "start": 0, "gamma": 1.0, "horizon": 20,
            "path": [_step(0)], "return": 0.5, "reached_goal": True, "guarantee": "g",
            "expected_return": 0.7, "expected_returns": [0.7], "goal_probability": 0.9,
            "min_visits": 4, "policy": policy,
            "term_returns": [{"model": 1, "task": "explore", "component": "reward",
                              "weight": 1.0, "return": 0.5, "ref": "explore@latest"}],
            "stats": {"states": 4, "edges": 9, "left_out": 0, "conflicts": 0,
                      "total_ms": 1.0, "cache_hit": False}}


def test_the_stationary_policy_comes_first_and_the_steps_left_rows_are_summarised():
    row = {"action": 0, "action_name": "left", "observation": None}
    policy = [{**row, "state": s, "steps_left": None} for s in range(4)]
    policy += [{**row, "state": s, "steps_left": k, "action": 2, "action_name": "right"}
               for s in (0, 1, 3) for k in (1, 2, 5)]
    policy.sort(key=lambda r: (r["state"], -1 if r["steps_left"] is None else r["steps_left"]))
    text = compose_summary(_policy_answer(policy))
    lines = text.splitlines()
    first = lines.index(next(line for line in lines if line.startswith("policy:")))
    assert lines[first + 1].split() == ["state", "action"]  # no steps-left column
    assert [line.split() for line in lines[first + 3:first + 7]] == [
        [str(s), "left"] for s in range(4)]
    assert lines[first + 7] == ("states 0–1, 3 act differently in the last 5 steps: "
                                "--steps-left shows them")
    assert "right" not in text
    listed = compose_summary(_policy_answer(policy), steps_left=True)
    assert "and with few steps left (9 rows):" in listed
    assert sum(line.split()[-1:] == ["right"] for line in listed.splitlines()) == 9


def test_compose_and_front_on_the_envs_true_dynamics_from_the_command_line(
        client, server, new_name, capsys):
    """``--dynamics true`` composes a slip grid on its own P, ``--seed`` picks the rollout;
    ``qstore front --dynamics true`` gives that model's front."""
    from app.envs.registry import build
    from app.rl.expected import optimal

    env = new_name("slipcli")
    params = {"size": 3, "moves": 2, "slip": 0.2}
    r = client.http.post("/envs", json={"name": env, "kind": "grid", "params": params})
    assert r.status_code == 201, r.text
    for task in ("path", "gold"):  # nothing recorded: the terms name the env's rewards
        model = client.http.post(f"/envs/{env}/models", json={
            "task": task, "algorithm": "external", "gamma": 1.0}).json()["id"]
        client.seal(model)
    args = ["compose", "--server", server.base_url, "--env", env, "--term", "path@latest",
            "--term", "gold@latest:2", "--dynamics", "true"]
    cli([*args, "--json", "--seed", "3"])
    result = json.loads(capsys.readouterr().out)
    true = build("grid", params).outcomes
    best = optimal(true, true.composed_reward({"path": 1.0, "gold": 2.0})).value
    assert result["expected_return"] == pytest.approx(best, abs=1e-9)
    assert "recorded" not in result["guarantee"]
    rollouts = set()
    for seed in range(8):
        cli([*args, "--json", "--seed", str(seed)])
        rollouts.add(tuple(s["next_state"] for s in json.loads(capsys.readouterr().out)["path"]))
    assert len(rollouts) > 1  # the seed draws the rollout
    cli(args)
    assert capsys.readouterr().out.splitlines()[1].startswith(
        f"expected return {result['expected_return']:.6g}")
    with pytest.raises(SystemExit):  # recorded (the default): the models stored nothing
        cli([*args[:-2], "--json"])
    assert json.loads(capsys.readouterr().err)["reason"] == "no-path"
    cli(["front", "--server", server.base_url, "--env", env, "--term", "path@latest",
         "--term", "gold@latest", "--kind", "convex", "--dynamics", "true"])
    out = capsys.readouterr().out
    assert "convex front:" in out
