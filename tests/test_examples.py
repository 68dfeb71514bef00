"""The example scripts run against a live server and end in a compose."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def needs_import_by_id() -> None:
    pytest.importorskip("app.envs.kinds.farama.importer",
                        reason="the importer of envs by id is not on this branch")


def run_example(name: str, *args: str) -> None:
    argv = sys.argv
    sys.argv = [name, *args]
    try:
        runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    finally:
        sys.argv = argv


def test_a_random_agent_on_deep_sea_treasure(server, new_name, capsys):
    pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
    needs_import_by_id()
    run_example("random_deep_sea_treasure.py", "--server", server.base_url,
                "--env", new_name("dst"), "--episodes", "5000")
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("model ") and "edges from" in out[0]
    rows = {line.split()[0]: line.split() for line in out[2:]}
    # all on treasure: the farthest treasure, 23.7 in 19 steps; all on time: the nearest
    assert rows["1.0"][1:3] == ["23.7", "-19"]
    assert rows["0.05"][1:3] == ["0.7", "-1"]
    assert len(rows["1.0"]) - 3 == 19  # the path, one action name a step


def test_stable_baselines3_dqn_on_cliffwalking(server, new_name, capsys, tmp_path,
                                               monkeypatch):
    pytest.importorskip("stable_baselines3", reason="the extra 'deep' is not installed")
    pytest.importorskip("gymnasium", reason="the extra 'gym' is not installed")
    needs_import_by_id()
    # the example uses SB3 as it comes, whose logger makes a folder at every learn()
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))
    run_example("sb3_cliffwalking.py", "--server", server.base_url, "--env", new_name("cliff"),
                "--timesteps", "6000")
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("model ") and "from 6000 DQN steps" in out[0]
    # the shortest safe path along the cliff, whatever the DQN itself has learned by then
    assert out[2] == "composed by qstore from its edges: return -13, reached the goal: True"
