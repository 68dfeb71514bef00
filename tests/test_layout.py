"""The layout's promises: no import circle, a client side that loads no engine, and a solver
and an env kind added from outside the package (``tests/toys.py``) composable over HTTP."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.sdk.client import wait_until_up
from app.sdk.server_process import free_port
from tests.databases import Databases
from tests.helpers import NDJSON, unique_name

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("app", "qstore_lab")


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of ``known`` that ``path`` imports, anywhere in it (inside functions too);
    ``from pkg import name`` is the module ``pkg.name`` where there is one."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                found.add(full if full in known else node.module)
    return found & set(known)


def import_graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, known) - {name} for name, path in known.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return found


def test_the_circle_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_module_of_app_or_the_lab_imports_itself_back():
    graph = import_graph()
    assert len(graph) > 100 and sum(map(len, graph.values())) > 300  # the imports were read
    assert circles(graph) == []


def under(name: str, *packages: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def test_imports_point_one_way():
    graph = import_graph()
    engine = ("app.core", "app.solvers", "app.envs", "app.rl")
    above = ("app.service", "app.sdk", "app.cli", "qstore_lab")
    wrong = {(a, b) for a, deps in graph.items() for b in deps
             if (under(a, *engine) and under(b, *above))
             or (under(a, "app.contract") and not under(b, "app.contract"))
             or (under(a, "app") and under(b, "qstore_lab") and not under(a, "app.cli"))}
    assert wrong == set()


def test_the_client_side_loads_no_numba_and_no_solver():
    # the recorder's cover policy plans on its estimated MDP (app.core.mdp: numpy tables);
    # the graph builds and their compiled kernels stay on the server
    # the recorder wraps a Gymnasium env: without the extra 'gym' the rest is still checked
    recorder = ", app.sdk.recording" if importlib.util.find_spec("gymnasium") else ""
    script = ("import sys\n"
              f"import app.sdk.client{recorder}, app.contract.compose, "
              "app.contract.envs, app.contract.models, app.contract.aliases, "
              "app.contract.fronts\n"
              "print(sorted(m for m in sys.modules if m.split('.')[0] == 'numba' "
              "or m.startswith(('app.solvers', 'app.core.graph', 'app.service'))))\n")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, check=True)
    assert json.loads(done.stdout.replace("'", '"')) == []


KIND_BLIND = ("app.cli", "app.sdk", "app.service")
"""What serves every env kind alike: none of it compares anything with a kind's name."""


def kind_comparisons(source: str, kinds: frozenset[str]) -> list[str]:
    """Each comparison of a kind's name (a string literal, or one in a literal tuple, list or
    set) with something of a kind or an env — an operand naming ``kind`` or ``env`` (a
    variable, an attribute, a key) — as source text; ``loc in ("body", "query")`` is none."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        named, other = False, []
        for side in (node.left, *node.comparators):
            items = side.elts if isinstance(side, ast.Tuple | ast.List | ast.Set) else [side]
            if any(isinstance(i, ast.Constant) and i.value in kinds for i in items):
                named = True
            else:
                other.append(side)
        words = {w for side in other for n in ast.walk(side)
                 for w in [n.id if isinstance(n, ast.Name) else n.attr
                           if isinstance(n, ast.Attribute) else n.value
                           if isinstance(n, ast.Constant) and isinstance(n.value, str) else ""]}
        if named and any("kind" in w or w == "env" for w in words):
            found.append(ast.unparse(node))
    return found


def test_the_kind_comparison_finder_finds_one():
    kinds = frozenset({"grid", "query"})
    assert kind_comparisons('if args.env == "query": pass\n'
                            'x = env.get("kind") != "grid"\n'
                            'y = kind in ("grid", "query")\n'
                            'z = p not in ("body", "query", "path")\n'
                            'w = "grid" == spec.kind_name\n', kinds) == [
        "args.env == 'query'", "env.get('kind') != 'grid'", "kind in ('grid', 'query')",
        "'grid' == spec.kind_name"]


def test_nothing_outside_the_kinds_compares_a_kind_name():
    from app.envs.registry import kind_names

    kinds = frozenset(kind_names())
    assert {"grid", "query"} <= kinds
    found = {f"{name}: {text}" for name, path in modules().items() if under(name, *KIND_BLIND)
             for text in kind_comparisons(path.read_text(encoding="utf-8"), kinds)}
    assert found == set()


def test_a_kind_from_the_test_tree_brings_its_options_and_its_picture_to_the_cli():
    # in a process of its own: the toys stay out of this one (the last test here)
    script = (
        "import contextlib, io, json\n"
        "import tests.toys\n"
        "from app.cli import build_parser, main\n"
        "from app.cli.summary import env_summary, path_picture\n"
        "from app.cli.train import env_params\n"
        "args = build_parser().parse_args(['train', '--env', 'toy-chain', '--length', '3',"
        " '--task', 'near'])\n"
        "shown = io.StringIO()\n"
        "with contextlib.redirect_stdout(shown), contextlib.suppress(SystemExit):\n"
        "    main(['train', '--help'])\n"
        "env = {'name': 'c', 'kind': 'toy-chain', 'params': {'length': 5}, 'n_states': 5,"
        " 'n_actions': 2, 'dynamics': 'deterministic', 'start': 0, 'horizon': 5,"
        " 'goals': [4]}\n"
        "path = [{'state': 0, 'next_state': 2}, {'state': 2, 'next_state': 4}]\n"
        "print(json.dumps({'params': env_params(args), 'help': shown.getvalue(),"
        " 'picture': path_picture(env, path), 'summary': env_summary(env, [])}))\n")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, check=True)
    seen = json.loads(done.stdout)
    assert seen["params"] == {"length": 3}
    assert "toy chain (--env toy-chain):\n  --length LENGTH" in seen["help"]
    assert "toy-chain: near, far" in " ".join(seen["help"].split())
    assert seen["picture"] == "* · * · *"
    assert seen["summary"].startswith('c: toy-chain {"length":5}\n')


@pytest.fixture(scope="module")
def toy_server(databases: Databases) -> Iterator[str]:
    """``qstore serve`` in a process that imported ``tests.toys`` first."""
    port = free_port()
    script = "import tests.toys\nfrom app.cli import main\nmain()\n"
    proc = subprocess.Popen(
        [sys.executable, "-c", script, "serve", "--database-url", databases.new("toys"),
         "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(url, timeout=180.0)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_solver_and_an_env_kind_from_the_test_tree_compose_over_http(toy_server):
    with httpx.Client(base_url=toy_server, timeout=60) as http:
        enum = http.get("/openapi.json").json()["components"]["schemas"]["ComposeRequest"]
        assert "greedy-step" in enum["properties"]["solver"]["enum"]

        name = unique_name("chain")
        env = http.post("/envs", json={"name": name, "kind": "toy-chain",
                                       "params": {"length": 5}})
        assert env.status_code == 201, env.text
        assert {k: env.json()[k] for k in ("n_states", "n_actions", "action_names", "start",
                                           "goals", "horizon", "reward_names", "dynamics")} == {
            "n_states": 5, "n_actions": 2, "action_names": ["step", "leap"], "start": 0,
            "goals": [4], "horizon": 5, "reward_names": ["near", "far"],
            "dynamics": "deterministic"}

        model = http.post(f"/envs/{name}/models", json={
            "task": "explore", "algorithm": "external", "gamma": 1.0,
            "components": ["near", "far"]}).json()["id"]
        edges = [{"src": s, "action": a, "dst": s + 1 + a,
                  "reward": [1.0, 0.0] if a == 0 else [0.0, 1.5], "visits": 1}
                 for s in range(4) for a in (0, 1) if s + 1 + a <= 4]
        posted = http.post(f"/models/{model}/edges", headers={"content-type": NDJSON},
                           content="".join(json.dumps(e) + "\n" for e in edges))
        assert posted.json()["accepted"] == len(edges), posted.text
        assert http.post(f"/models/{model}/seal").status_code == 200

        terms = [{"model": model, "component": c, "weight": 1.0} for c in ("near", "far")]
        greedy = http.post("/compose", json={"env": name, "terms": terms,
                                             "solver": "greedy-step"})
        assert greedy.status_code == 200, greedy.text
        exact = http.post("/compose", json={"env": name, "terms": terms}).json()
    answer = greedy.json()
    # leaping earns 1.5 a step where stepping earns 1, so the myopic walk leaps twice …
    assert [s["action_name"] for s in answer["path"]] == ["leap", "leap"]
    assert answer["solver"] == "greedy-step" and answer["return"] == 3.0
    assert answer["reached_goal"] is True
    assert answer["stats"]["solver_stats"]["method"] == "greedy"
    assert answer["stats"]["solver_stats"]["steps"] == 2
    assert answer["guarantee"].startswith("none")
    # … and exact steps four times, 4 > 3
    assert [s["action_name"] for s in exact["path"]] == ["step"] * 4
    assert exact["return"] == 4.0


def test_the_toys_are_not_registered_in_this_process():
    from app.envs.registry import kind_names
    from app.solvers.registry import REGISTRY

    assert "greedy-step" not in REGISTRY and "toy-chain" not in kind_names()


def test_each_built_in_solver_is_one_module_with_both_dynamics_and_its_spec():
    import importlib

    from app.solvers.registry import BUILT_IN, REGISTRY

    assert [spec.name for spec in BUILT_IN] == list(REGISTRY)[:len(BUILT_IN)]
    homes = {}
    for spec in BUILT_IN:
        home = spec.stochastic.__module__ if spec.stochastic else spec.solve.__module__
        if spec.name == "ccs":  # its OLS and cache are the fronts' (POST /front shares them)
            assert spec.solve.__module__ == "app.solvers.fronts.ccs"
            home = "app.solvers.ccs"
        assert home.startswith("app.solvers."), spec.name
        assert importlib.import_module(home).SPEC is spec, spec.name
        if spec.name != "ccs":
            assert spec.solve.__module__ == home, spec.name
        homes[spec.name] = home
    assert len(set(homes.values())) == len(BUILT_IN)  # one module a solver
    graph = import_graph()
    # the registry reaches each solver through its SPEC alone; no solver module imports it
    assert set(homes.values()) <= graph["app.solvers.registry"]
    assert not any("app.solvers.registry" in graph[home] for home in homes.values())
