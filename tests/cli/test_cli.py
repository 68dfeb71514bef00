"""The command line's own contract (its verbs talk to a live server in the other tests)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator

import pytest

import app.cli as cli
from app.cli import lab
from app.sdk.client import ApiError
from qstore_lab import run


def test_bench_names_match_what_bench_runs() -> None:
    assert lab.BENCHES == run.BENCHES


def test_every_verb_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    for verb in ("serve", "train", "compose", "front", "demo", "reproduce", "bench", "models",
                 "edges"):
        with pytest.raises(SystemExit) as exit_:
            cli.main([verb, "--help"])
        assert exit_.value.code == 0
        assert "usage: qstore" in capsys.readouterr().out


def test_seal_retried_after_it_took_effect_returns_the_model(client, new_name) -> None:
    from app.envs.kinds.grid.model import make_grid
    from app.rl.agents import TabularConfig
    from app.sdk.worker import train_and_stream

    model = train_and_stream(client, make_grid(3), "path", TabularConfig(episodes=5),
                             progress=False)
    # as if the first seal's response had been lost and the worker sent it again
    again = client.seal(model["id"])
    assert again["id"] == model["id"] and again["status"] == "ready"


def test_seal_of_an_unknown_model_still_fails(client) -> None:
    with pytest.raises(ApiError) as err:
        client.seal(2**31 - 2)
    assert err.value.status == 404


def _commands(parser: argparse.ArgumentParser, prefix: str = "qstore"
              ) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, f"{prefix} {name}")


def test_every_option_of_every_command_has_a_help_line() -> None:
    missing = []
    commands = list(_commands(cli.build_parser()))
    assert len(commands) > 8
    for command, parser in commands:
        helped = {a.dest for a in parser._actions if a.help and a.help != argparse.SUPPRESS}
        missing += [f"{command} {'/'.join(a.option_strings) or a.dest}"
                    for a in parser._actions if a.dest not in helped]
    assert not missing, f"options without a help line: {missing}"
    # every subcommand says what it does in `qstore --help`
    subs = next(a for a in cli.build_parser()._actions
                if isinstance(a, argparse._SubParsersAction))
    assert all(c.help for c in subs._choices_actions)


def test_a_server_that_cannot_be_reached_is_one_line_not_a_traceback(monkeypatch) -> None:
    import app.sdk.client

    monkeypatch.setattr(app.sdk.client.time, "sleep", lambda seconds: None)  # the retries' backoff
    with pytest.raises(SystemExit) as stopped:
        cli.main(["models", "--server", "http://127.0.0.1:9"])  # the discard port: refused
    assert str(stopped.value.code).startswith(
        "qstore models: cannot reach the server at http://127.0.0.1:9 (")


def test_a_reader_that_goes_away_ends_the_command_quietly() -> None:
    # qstore models | head -1, with a command whose output outlasts the pipe's buffer
    import subprocess
    import sys

    script = ("import app.cli, app.cli.models\n"
              "app.cli.models._models = lambda args: [print('row', i) for i in range(200_000)]\n"
              "app.cli.main(['models'])\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.readline() == b"row 0\n"
    proc.stdout.close()  # head exits
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


@pytest.mark.parametrize(("extra", "message"), [
    (["--slip", "0.1", "--algorithm", "dqn"],
     "qstore train: env grid-4-slip0.1 is stochastic, and a DQN trains on one next state"),
    (["--slip", "1.5"], "qstore train: bad grid: slip must be in [0, 1)"),
])
def test_train_refuses_a_slip_it_cannot_train_before_any_request(extra, message) -> None:
    with pytest.raises(SystemExit) as stopped:  # the discard port: a request would fail
        cli.main(["train", "--server", "http://127.0.0.1:9", "--size", "4", "--task", "path",
                  *extra])
    assert str(stopped.value.code).startswith(message)


def test_env_add_show_and_list_read_as_summaries_and_tables(server, new_name, capsys) -> None:
    """Fruit-tree at depth 7 (128 goals, six fruits): ``env add`` prints its summary in at most
    40 lines, ``env show`` the same with its models, ``env list`` a row; ``--json`` the
    server's answers as they are."""
    pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
    name = new_name("fruit7")
    base = ["--server", server.base_url]
    cli.main(["env", "add", name, "mo-gymnasium:fruit-tree-v0", "--kwargs", '{"depth": 7}',
              *base])
    added = capsys.readouterr().out
    cli.main(["env", "show", name, *base, "--json"])
    env = json.loads(capsys.readouterr().out)
    lines = added.splitlines()
    assert len(lines) <= 40
    assert lines[0] == f"{name}: mo-gymnasium fruit-tree-v0 " + '{"depth":7}'
    assert f"{len(env['goals'])} goals: {', '.join(map(str, env['goals'][:6]))}, … " \
           f"({len(env['goals'])} in all)" in added and len(env["goals"]) == 128
    assert f"reward components: {', '.join(env['reward_names'])}" in added
    assert f"dynamics {env['dynamics']}" in added and "models: none yet" in added
    cli.main(["record", "--env", name, "--episodes", "20", "--no-progress", *base, "--json"])
    model = json.loads(capsys.readouterr().out)
    cli.main(["env", "show", name, *base])
    shown = capsys.readouterr().out.splitlines()
    assert shown[:4] == lines[:4]
    header = next(i for i, line in enumerate(shown) if line.startswith("id "))
    assert shown[header - 1] == "1 model:"
    (row,) = (line.split() for line in shown[header + 2:])
    assert row[0] == str(model["id"]) and row[1:4] == ["explore", "1", "ready"]
    assert row[-2] == ",".join(env["reward_names"])
    cli.main(["env", "list", *base])
    listed = capsys.readouterr().out.splitlines()
    assert listed[0].split() == ["name", "kind", "id", "states", "actions", "dynamics",
                                 "components", "models"]
    mine = next(line.split() for line in listed if line.split()[:1] == [name])
    assert mine == [name, "mo-gymnasium", "fruit-tree-v0", str(env["n_states"]),
                    str(env["n_actions"]), env["dynamics"], ",".join(env["reward_names"]), "1"]
    cli.main(["env", "list", *base, "--json"])
    assert env in json.loads(capsys.readouterr().out)


def test_a_term_of_a_one_reward_model_needs_no_component(server, new_name, capsys) -> None:
    """A recorded FrozenLake (one reward, ``reward``): ``--term explore@latest`` composes it,
    in the CLI as in the API, and a front's term too; a vector-reward model still needs one."""
    pytest.importorskip("gymnasium", reason="the extra 'gym' is not installed")
    from app.sdk.client import Client

    name = new_name("lake")
    base = ["--server", server.base_url]
    cli.main(["env", "add", name, "gymnasium:FrozenLake-v1", "--kwargs",
              '{"is_slippery": false}', *base, "--json"])
    capsys.readouterr()
    cli.main(["record", "--env", name, "--episodes", "2000", "--no-progress", *base, "--json"])
    model = json.loads(capsys.readouterr().out)
    assert model["components"] == ["reward"]
    cli.main(["compose", "--env", name, "--term", "explore@latest", *base, "--json"])
    result = json.loads(capsys.readouterr().out)
    assert (result["return"], result["reached_goal"]) == (1.0, True)
    assert result["term_returns"][0]["component"] == "reward"
    with Client(server.base_url) as client:
        named = client.compose({"env": name, "terms": [
            {"model": model["id"], "component": "reward", "weight": 1.0}]})
        front = client.front({"env": name, "kind": "pareto", "terms": [
            {"model": model["id"]}, {"model": "explore@latest"}]})
    assert named["path"] == result["path"]
    assert [t["component"] for t in front["terms"]] == ["reward", "reward"]
    cli.main(["compose", "--env", name, "--term", "explore@latest", *base])
    assert capsys.readouterr().out.splitlines()[1].startswith("return 1   reached goal: yes")
