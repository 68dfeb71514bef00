"""A real server whose kernels check every index (``NUMBA_BOUNDSCHECK=1``, compiled into a
fresh numba cache: the default one would hand back kernels compiled without the checks) answers
the Pareto front over a tree of 4 096 goals — the request that overran the front's fixed
1 024-entry table and killed the process (heap corruption) — with 200 and the leaves'
non-dominated returns, on both databases."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.sdk.client import Client
from app.sdk.server_process import running_server
from tests.databases import Databases
from tests.helpers import Server
from tests.shapes import non_dominated, path_returns, post_shape, tree

WARM_UP = ("from app.core.graph import warm_up as g; "
           "from app.core.graph_stochastic import warm_up as s; "
           "from app.envs.true_model import warm_up as t; "
           "from app.solvers import warm_up as k; g(); s(); k(); t()")
"""What ``qstore serve`` compiles on start (:func:`app.service.main.lifespan`)."""

# Compiling every kernel with the checks takes minutes: this runs in the bounds-checked run
# (`make test-boundscheck`, which CI runs), where the run's own checked cache serves the server.
pytestmark = pytest.mark.skipif(
    os.environ.get("NUMBA_BOUNDSCHECK") != "1",
    reason="a bounds-checked server: runs with NUMBA_BOUNDSCHECK=1 (make test-boundscheck, in CI)")


@pytest.fixture(scope="module")
def checked_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Bounds checks on, and one fresh cache for the module, filled here first: compiling
    every kernel with the checks takes minutes on a loaded machine, more than a server is
    given to come up; both servers (one a database) then load them. Under ``make
    test-boundscheck`` the run's own checked cache serves (its kernels are compiled already)."""
    if os.environ.get("NUMBA_BOUNDSCHECK") == "1" and os.environ.get("NUMBA_CACHE_DIR"):
        return {"NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": os.environ["NUMBA_CACHE_DIR"]}
    env = {"NUMBA_BOUNDSCHECK": "1",
           "NUMBA_CACHE_DIR": str(tmp_path_factory.mktemp("numba-boundscheck"))}
    subprocess.run([sys.executable, "-c", WARM_UP], env={**os.environ, **env}, check=True,
                   timeout=900)
    return env


@pytest.fixture(scope="module")
def checked_server(databases: Databases, checked_env: dict[str, str]) -> Iterator[Server]:
    url = databases.new("boundscheck")
    with running_server(url, env=checked_env) as base_url:
        yield Server(base_url=base_url, database_url=url)


def test_pareto_front_over_4096_goals_on_a_bounds_checked_server(
        checked_server: Server, checked_env: dict[str, str]) -> None:
    # the kernels the server loaded are the checked ones compiled into the fresh cache
    assert any(Path(checked_env["NUMBA_CACHE_DIR"]).rglob("*.nbi"))
    shape = tree(np.random.default_rng(18), 2, branching=8, depth=4)
    with Client(checked_server.base_url, retries=0) as client:
        env, terms = post_shape(client.http, shape, vector=True)
        response = client.http.post("/front", json={"env": env, "terms": terms,
                                                    "kind": "pareto"}, timeout=120.0)
        assert response.status_code == 200, response.text
        front = response.json()
        assert {tuple(p["returns"]) for p in front["points"]} == non_dominated(
            path_returns(shape))
        assert front["stats"]["states"] == shape.n_states
        assert client.http.get("/health").status_code == 200  # and it is still up
