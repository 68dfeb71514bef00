"""qstore: serve, env add | list | show, train, record, compose, front, models, edges, demo,
reproduce, bench."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from app.core.mdp import EnvModel
    from app.sdk.client import Client

T = TypeVar("T")

DEFAULT_SERVER = "http://127.0.0.1:8000"


def _serve(args: argparse.Namespace) -> None:
    import uvicorn

    from app.service.api.http_protocol import PROTOCOL
    from app.service.config import get_settings
    from app.service.inflight import Supervisor
    from app.service.store.db import upgrade

    if args.database_url:
        os.environ["QSTORE_DATABASE_URL"] = args.database_url
    get_settings.cache_clear()
    upgrade(get_settings().database_url)
    # ws="none": the service has no WebSocket route, and an upgrade request is answered as
    # HTTP, a problem (the Guard), instead of by a WebSocket library's text/plain 403
    config = uvicorn.Config(
        "app.service.main:create_app", factory=True, host=args.host, port=args.port,
        log_level=args.log_level, workers=args.workers, http=PROTOCOL, ws="none",
        log_config=_log_config(args.log_level),
    )
    if config.workers > 1:
        Supervisor(config, sockets=[config.bind_socket()]).run()
    else:
        uvicorn.Server(config).run()


def _log_config(level: str) -> dict[str, Any]:
    """uvicorn's logging, with qstore's own loggers (``app.*``: env builds, cold graph
    builds, snapshots) on its handler at the same level; without this only their warnings
    reached stderr."""
    import copy

    from uvicorn.config import LOGGING_CONFIG

    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
    config["loggers"]["app"] = {"handlers": ["default"], "propagate": False,
                                "level": "DEBUG" if level == "trace" else level.upper()}
    return config


def _features(text: str | None) -> list[str] | None:
    """``--features``: a count (the built-in list's first N) or keywords separated by commas."""
    if text is None:
        return None
    from app.envs.kinds.query.model import features_for

    if text.strip().isdigit():
        return list(features_for(int(text)))
    return [f.strip() for f in text.split(",") if f.strip()]


def _target(text: str | None) -> int | str | None:
    """``--target``: a review's index in the corpus, or a product's asin."""
    if text is None:
        return None
    return int(text) if text.strip().isdigit() else text.strip()


def _query_kwargs(args: argparse.Namespace) -> dict[str, object]:
    return {
        "features": _features(args.features), "corpus": args.corpus,
        "target": _target(args.target), "actions": args.actions, "wrap": not args.no_wrap,
        "goal_threshold": args.goal_threshold, "coverage_threshold": args.coverage_threshold,
        "embeddings": args.embeddings,
    }


def _json_object(text: str | None, option: str) -> dict[str, Any]:
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"qstore: {option} is not JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise SystemExit(f"qstore: {option} must be a JSON object")
    return value


def _env_params(args: argparse.Namespace) -> dict[str, Any]:
    """The registry params of ``--env`` from its options."""
    if args.env == "query":
        return _query_kwargs(args)
    if args.env == "grid":
        return {"size": args.size, "moves": args.moves, "hazard_seed": args.hazard_seed,
                "slip": args.slip}
    if not args.id:
        raise SystemExit(f"qstore: --env {args.env} needs --id (a registered env id)")
    return {"id": args.id, "kwargs": _json_object(args.kwargs, "--kwargs")}


def _env_from(args: argparse.Namespace) -> EnvModel:
    from app.envs import registry

    return registry.build(args.env, _env_params(args)).model


def _train(args: argparse.Namespace) -> None:
    from app.rl.agents import TabularConfig
    from app.sdk.client import Client
    from app.sdk.worker import StreamConfig, train_and_stream

    try:
        mdp = _env_from(args)
    except ValueError as exc:  # a bad env setting, or a corpus that cannot be read
        raise SystemExit(f"qstore train: {exc}") from exc
    if args.algorithm == "dqn":
        _train_dqn(args, mdp)
        return
    config = TabularConfig(
        algorithm=args.algorithm, alpha=args.alpha, gamma=args.gamma, episodes=args.episodes,
        seed=args.seed, epsilon_decay=args.epsilon_decay,
    )
    with Client(args.server, token=args.token) as client:
        model = train_and_stream(
            client, mdp, args.task, config, StreamConfig(batch_edges=args.batch_edges),
            progress=not args.no_progress,
        )
    _print_model(args, model)


def _train_dqn(args: argparse.Namespace, mdp: EnvModel) -> None:
    """``qstore train --algorithm dqn``: a DQN (extra ``deep``) streamed as a model."""
    from app.core.mdp import TabularMDP

    if not isinstance(mdp, TabularMDP):
        raise SystemExit(f"qstore train: env {mdp.name} is stochastic, "
                         "and a DQN trains on one next state per action: train it with "
                         "--algorithm q-learning or sarsa")
    if args.task not in mdp.rewards:
        raise SystemExit(f"qstore train: env {mdp.name} has no task {args.task!r}; it has "
                         f"{', '.join(mdp.tasks)}")
    try:
        from app.rl.dqn import DQNConfig
    except ImportError as exc:
        raise SystemExit("qstore train --algorithm dqn needs the extra 'deep': "
                         "pip install -e \".[deep]\"") from exc
    from app.sdk.client import Client
    from app.sdk.worker import StreamConfig, train_dqn_and_stream

    defaults = DQNConfig()
    try:
        config = DQNConfig(
            total_timesteps=args.timesteps or defaults.total_timesteps, gamma=args.gamma,
            learning_rate=args.learning_rate or defaults.learning_rate, seed=args.seed,
            observation=args.observation,
        )
    except ValueError as exc:
        raise SystemExit(f"qstore train: {exc}") from exc
    with Client(args.server, token=args.token) as client:
        model = train_dqn_and_stream(
            client, mdp, args.task, config, StreamConfig(batch_edges=args.batch_edges),
            progress=not args.no_progress, edges=args.dqn_edges, curve_dir=args.curve,
        )
    _print_model(args, model)


def _print_model(args: argparse.Namespace, model: dict[str, Any], how: str = "") -> None:
    """A model the command stored: one line (``how``: what made its edges), or the server's
    JSON under ``--json``."""
    if args.json:
        print(json.dumps(model, indent=2))
        return
    components = ", ".join(model.get("components") or []) or "one reward"
    print(f"model {model['id']} ({model['task']} v{model['version']}, {model['status']}): "
          f"{model['n_edges']} edges{how}; components: {components}")


def _record(args: argparse.Namespace) -> None:
    try:
        from app.sdk.recording import RecordConfig, record
    except ImportError as exc:
        raise SystemExit("qstore record needs the extra 'gym': pip install -e \".[gym]\"") from exc
    try:
        config = RecordConfig(
            episodes=args.episodes, seed=args.seed, policy=args.policy, epsilon=args.epsilon,
            alpha=args.alpha, gamma=args.gamma, max_steps=args.max_steps,
            min_visits=args.min_visits,
            weights=tuple(float(w) for w in args.weights.split(",")) if args.weights else None)
    except ValueError as exc:
        raise SystemExit(f"qstore record: {exc}") from exc

    def run(client: Client) -> tuple[dict[str, Any], Any]:
        try:
            return record(client, args.env, config, task=args.task,
                          batch_edges=args.batch_edges, progress=not args.no_progress)
        except ValueError as exc:
            raise SystemExit(f"qstore record: {exc}") from exc

    model, result = _api_call(args, run)
    _print_model(args, model, f" from {result.steps} steps of {result.episodes} {args.policy} "
                              "episodes")
    if result.coverage is not None and not args.json:
        c = result.coverage
        print(f"cover: {c.covered} of {c.pairs} pairs of {c.states} states at "
              f"{c.min_visits} visit{'s' if c.min_visits > 1 else ''} in {result.steps} steps, "
              f"{result.episodes} episodes: " + (
                  "every reachable pair" if c.complete else f"stopped ({result.stopped})"))


def _model_term(text: str) -> dict[str, float | int | str]:
    """``MODEL_ID`` or ``TASK@ALIAS``, with ``/COMPONENT`` for one reward of a vector-reward
    model (``explore@latest/time``); raises ``ValueError``."""
    name, equals, rest = text.partition("=")
    model, slash, component = (rest if equals else text).partition("/")
    if (slash and not component) or (equals and not name):
        raise ValueError(text)
    term: dict[str, float | int | str] = {"model": model if "@" in model else int(model)}
    if component:
        term["component"] = component
    if equals:
        term["name"] = name
    return term


def _parse_term(text: str) -> dict[str, float | int | str]:
    """``--term`` of a compose: ``MODEL_ID[/COMPONENT][:WEIGHT]`` or
    ``TASK@ALIAS[/COMPONENT][:WEIGHT]`` (``path@latest:2``, ``explore@latest/time:-1``)."""
    named, _, weight = text.partition(":")
    try:
        # no weight: the server's default of 1, and none beside --reward or a utility
        return {**_model_term(named), **({"weight": float(weight)} if weight else {})}
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected [NAME=]MODEL_ID[/COMPONENT][:WEIGHT] or "
            f"[NAME=]TASK@ALIAS[/COMPONENT][:WEIGHT], got {text!r}") from None


def _numbers(text: str) -> list[float]:
    """``W1,W2,…`` of ``--chebyshev`` and ``--ref``."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0.5,0.5, got {text!r}"
                                         ) from None


def _nonlinear(args: argparse.Namespace) -> dict[str, object]:
    """``--reward``, ``--chebyshev [--ref]`` or ``--utility --monotone`` as the request's
    objective (docs/nonlinear.md)."""
    if args.ref is not None and args.chebyshev is None:
        raise SystemExit("qstore compose: --ref goes with --chebyshev")
    if args.reward is not None:
        return {"reward": args.reward}
    if args.chebyshev is not None:
        ref = {} if args.ref is None else {"ref": args.ref}
        return {"utility": {"kind": "chebyshev", "weights": args.chebyshev, **ref}}
    if args.utility is not None:
        return {"utility": args.utility, "monotone": args.monotone}
    return {}


def _compose(args: argparse.Namespace) -> None:
    from app.cli.summary import compose_summary

    body: dict[str, object] = {"env": args.env, "terms": args.term, "solver": args.solver,
                               "gamma": args.gamma, **_nonlinear(args)}
    for name in ("start", "horizon", "dynamics", "seed"):
        if getattr(args, name) is not None:
            body[name] = getattr(args, name)

    def ask(client: Client) -> tuple[dict[str, Any], dict[str, Any] | None]:
        result = client.compose(body)
        return result, None if args.json else client.get_env(args.env)

    result, env = _api_call(args, ask)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(compose_summary(result, env, max_steps=args.steps, steps_left=args.steps_left,
                              dynamics=args.dynamics or "recorded"))


def _parse_model(text: str) -> dict[str, float | int | str]:
    """``--term`` of a front: ``MODEL_ID[/COMPONENT]`` or ``TASK@ALIAS[/COMPONENT]``, no weight
    (terms are objectives)."""
    try:
        return _model_term(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected MODEL_ID[/COMPONENT] or TASK@ALIAS[/COMPONENT], got {text!r}") from None


def _front(args: argparse.Namespace) -> None:
    from pathlib import Path

    import numpy as np

    from app.plots.render_front import front_png

    body: dict[str, object] = {"env": args.env, "terms": args.term, "kind": args.kind,
                               "gamma": args.gamma}
    for name in ("start", "horizon", "max_points", "dynamics"):
        if getattr(args, name) is not None:
            body[name] = getattr(args, name)
    result = _api_call(args, lambda client: client.front(body))
    if args.json:
        print(json.dumps(result, indent=2))
        return
    names = [(t["ref"] or f"{t['task']} ({t['model']})")
             + (f"/{t['component']}" if t.get("component") else "") for t in result["terms"]]
    convex = result["kind"] == "convex"
    print_table(
        ["#", *names, "steps", *(["weight"] if convex else [])],
        [[i, *(f"{v:.6g}" for v in p["returns"]), len(p["path"]),
          *([" ".join(f"{w:.3g}" for w in p["weight"])] if convex else [])]
         for i, p in enumerate(result["points"])],
    )
    m, stats = result["metrics"], result["stats"]
    hv = "n/a" if m["hypervolume"] is None else f"{m['hypervolume']:.6g}"
    eum = "n/a" if m["eum"] is None else f"{m['eum']:.6g}"
    ref = ", ".join(f"{v:.6g}" for v in m["ref_point"])
    print(f"\n{result['kind']} front: {len(result['points'])} points; hypervolume {hv} "
          f"from ({ref}); EUM {eum} over {m['eum_weights']} weights; sparsity "
          f"{m['sparsity']:.6g}; solved in {stats['solve_ms']:.1f} ms")
    if m.get("note"):
        print(m["note"])
    print(result["guarantee"])
    if args.plot:
        points = np.array([p["returns"] for p in result["points"]], dtype=np.float64)
        title = f"{result['env']}: {result['kind']} front, γ = {result['gamma']:g}"
        print(f"picture: {front_png(points, names, Path(args.plot), title)}")


def print_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    from app.cli.summary import table

    print(table(headers, rows))


def _api_call(args: argparse.Namespace, call: Callable[[Client], T]) -> T:
    """Run ``call(client)``; a problem from the server goes to stderr, exit 1: as one
    paragraph, or as the server's JSON under ``--json``."""
    from app.cli.summary import problem_text
    from app.sdk.client import ApiError, Client

    with Client(args.server, token=args.token) as client:
        try:
            return call(client)
        except ApiError as exc:
            if getattr(args, "json", False):
                print(json.dumps(exc.problem, indent=2), file=sys.stderr)
            else:
                command = " ".join(filter(None, (args.command, getattr(args, "env_command", None))))
                print(f"qstore {command}: {problem_text(exc.problem)}", file=sys.stderr)
            raise SystemExit(1) from exc


def _models(args: argparse.Namespace) -> None:
    from itertools import islice

    def fetch(client: Client) -> list[dict[str, Any]]:
        found = client.iter_models(env=args.env, task=args.task, status=args.status)
        return list(islice(found, args.limit))

    from app.cli.summary import model_rows

    models = _api_call(args, fetch)
    if args.json:
        print(json.dumps(models, indent=2))
        return
    print_table(*model_rows(models, with_env=True))


def _edges(args: argparse.Namespace) -> None:
    from itertools import islice

    def fetch(client: Client) -> list[dict[str, Any]]:
        found = client.iter_edges(args.model, src=args.src, dst=args.dst,
                                  page_size=min(args.limit, 1000))
        return list(islice(found, args.limit))

    def number(v: float | list[float] | None) -> str | None:
        """A stored value as a cell: ``None`` where not stored, a reward vector as r1,…,rk."""
        if isinstance(v, list):
            return ",".join(f"{x:.6g}" for x in v)
        return None if v is None else f"{v:.6g}"

    edges = _api_call(args, fetch)
    if args.json:
        print(json.dumps(edges, indent=2))
        return
    print_table(["src", "action", "dst", "q", "reward", "visits"],
                [[e["src"], e["action"], e["dst"], number(e["q"]), number(e["reward"]),
                  e["visits"]] for e in edges])


def _env_add(args: argparse.Namespace) -> None:
    """``qstore env add NAME KIND[:ID]``: the server builds the env from its kind."""
    kind, _, env_id = args.spec.partition(":")
    params = _json_object(args.params, "--params")
    if env_id:
        params["id"] = env_id
    if args.kwargs is not None:
        params["kwargs"] = _json_object(args.kwargs, "--kwargs")
    body: dict[str, Any] = {"name": args.name, "kind": kind, "params": params}
    if args.horizon is not None:
        body["horizon"] = args.horizon
    env = _api_call(args, lambda client: client.request("POST", "/envs", json=body))
    if args.json:
        print(json.dumps(env, indent=2))
        return
    from app.cli.summary import env_summary

    print(env_summary(env, []))


def _env_list(args: argparse.Namespace) -> None:
    """``qstore env list``: every env, with how many models each has."""
    from collections import Counter

    from app.cli.summary import env_rows

    def fetch(client: Client) -> tuple[list[dict[str, Any]], Counter[str]]:
        envs = client.request("GET", "/envs")
        return envs, (Counter() if args.json else Counter(m["env"] for m in client.iter_models()))

    envs, models = _api_call(args, fetch)
    if args.json:
        print(json.dumps(envs, indent=2))
    else:
        print_table(*env_rows(envs, models))


def _env_show(args: argparse.Namespace) -> None:
    """``qstore env show NAME``: the env's summary and its models."""
    from app.cli.summary import env_summary

    def fetch(client: Client) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        env = client.get_env(args.name)
        return env, ([] if args.json else list(client.iter_models(env=args.name)))

    env, models = _api_call(args, fetch)
    print(json.dumps(env, indent=2) if args.json else env_summary(env, models))


def _reader_args(p: argparse.ArgumentParser, func: Callable[[argparse.Namespace], None]
                 ) -> None:
    """What a command that only reads a server takes besides its own options."""
    _server_arg(p)
    _json_arg(p)
    _token_arg(p, write=False)
    p.set_defaults(func=func)


def _json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true",
                   help="print the server's JSON answer as is (a refusal too, on stderr)")

def _token_arg(p: argparse.ArgumentParser, write: bool) -> None:
    env_names = ["QSTORE_API_TOKEN"] if write else ["QSTORE_READ_TOKEN", "QSTORE_API_TOKEN"]
    default = next((os.environ[n] for n in env_names if os.environ.get(n)), None)
    p.add_argument("--token", default=default,
                   help=f"bearer token for the server (default: {' or '.join(env_names)})")


def _objective_args(p: argparse.ArgumentParser) -> None:
    """What compose and front take of the objective besides its terms."""
    p.add_argument("--gamma", type=float, default=1.0,
                   help="the objective's discount (default 1: the cumulative reward)")
    p.add_argument("--start", type=int, help="start state (default: the env's)")
    p.add_argument("--horizon", type=int, help="at most this many steps (default: the env's)")
    p.add_argument("--dynamics", choices=["recorded", "true"],
                   help="recorded (the default): over the terms' stored edges; true: over the "
                        "env's own model, for an env whose kind the server builds (a stochastic "
                        "env's exact P)")


def _server_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=DEFAULT_SERVER, metavar="URL",
                   help=f"the qstore server (default {DEFAULT_SERVER})")


def _demo(args: argparse.Namespace) -> None:
    if args.env == "query":
        from qstore_lab.demo import run_query_demo

        try:
            run_query_demo(
                out_dir=args.out, episodes=args.episodes, seed=args.seed,
                epsilon_decay=args.epsilon_decay, **_query_kwargs(args),
            )
        except ValueError as exc:
            raise SystemExit(f"qstore demo: {exc}") from exc
        return
    from qstore_lab.demo import run_demo

    run_demo(size=args.size, out_dir=args.out, episodes=args.episodes, seed=args.seed,
             epsilon_decay=args.epsilon_decay)


def _reproduce(args: argparse.Namespace) -> None:
    from qstore_lab.run import run_reproduce

    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    try:
        run_reproduce(args.out, quick=args.quick, parts=parts)
    except ValueError as exc:
        raise SystemExit(f"qstore reproduce: {exc}") from exc


BENCHES = ("all", "compose", "graph", "ingest", "latency", "vector", "front", "scale",
           "partitions", "import", "stochastic", "explore")
"""What ``qstore bench`` runs (kept here so ``--help`` needs no heavy import)."""


def _bench(args: argparse.Namespace) -> None:
    from qstore_lab.run import run_bench

    run_bench(args.which, out_dir=args.out, quick=args.quick, pql=args.pql,
              scale={"sizes": args.sizes, "shapes": args.shapes, "databases": args.databases})


def _grid_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("grid (--env grid)")
    g.add_argument("--size", type=int, default=8, help="the grid's width W (default 8)")
    g.add_argument("--moves", type=int, default=2, choices=[2, 4],
                   help="2: right and down (a DAG); 4: every direction, a state also "
                        "remembers the golds collected (W ≤ 12)")
    g.add_argument("--hazard-seed", type=int, default=0,
                   help="seed of the hazard cells (task hazard)")
    g.add_argument("--slip", type=float, default=0.0, metavar="P",
                   help="the probability a move goes sideways instead (default 0); above 0 the "
                        "env is stochastic (grid-8-slip0.1): q-learning and sarsa only")


def _query_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("query refinement (--env query)")
    g.add_argument("--features", metavar="N|KW,KW,…",
                   help="how many of the built-in keywords (default 7: the paper's), or a "
                        "comma-separated keyword list (at most 11)")
    g.add_argument("--corpus", metavar="PATH",
                   help="reviews in the Amazon JSON-lines format, gzip or plain (default: the "
                        "shipped camera corpus)")
    g.add_argument("--target", metavar="INDEX|ASIN",
                   help="the target review: its index in the corpus, or a product whose medoid "
                        "review it is (default: the most-reviewed product's)")
    g.add_argument("--actions", default="add-change",
                   choices=["add-change", "add-only", "per-keyword"],
                   help="add or change a keyword (default), only add, or one action per "
                        "keyword")
    g.add_argument("--no-wrap", action="store_true",
                   help="add-change without wrap-around: the graph is a DAG")
    g.add_argument("--embeddings", choices=["tfidf", "minilm"],
                   help="default: QSTORE_EMBEDDINGS, else tfidf")
    g.add_argument("--goal-threshold", type=float,
                   help="similarity to the target a goal's review needs (tfidf 0.35, minilm 0.65)")
    g.add_argument("--coverage-threshold", type=float,
                   help="similarity a feature needs to count as covered (tfidf 0.1, minilm 0.5)")


def build_parser() -> argparse.ArgumentParser:
    from app.envs.registry import kind_names

    kinds = kind_names()
    parser = argparse.ArgumentParser(prog="qstore", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="what to do (qstore COMMAND --help for its options)")

    p = sub.add_parser("serve", help="run the API server (upgrades the schema first)")
    p.add_argument("--database-url", help="default: QSTORE_DATABASE_URL or sqlite:///./qstore.db")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port to listen on (default 8000)")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes on the one port (default 1); with 2 or more, one "
                   "that dies is replaced and the requests it had in flight logged")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug", "trace"],
                   help="uvicorn's and qstore's log level (default info)")
    p.set_defaults(func=_serve)

    p = sub.add_parser("env", help="register, list and show a server's envs")
    env_sub = p.add_subparsers(dest="env_command", required=True, metavar="add | list | show",
                               help="add: register an env the server builds from its kind; "
                                    "list: every env as a table; show: one env and its models")
    e = env_sub.add_parser("list", help="every env of a server, as a table")
    _reader_args(e, _env_list)
    e = env_sub.add_parser("show", help="an env's summary: its shape, goals, reward "
                           "components, dynamics and models")
    e.add_argument("name", metavar="NAME", help="the env's name in the store")
    _reader_args(e, _env_show)
    e = env_sub.add_parser("add", help="register an env the server builds from its kind: "
                           "qstore env add dst mo-gymnasium:deep-sea-treasure-v0")
    e.add_argument("name", metavar="NAME", help="the env's name in the store")
    e.add_argument("spec", metavar="KIND[:ID]",
                   help=f"an env kind ({', '.join(kinds)}), with a Gymnasium id after ':' "
                        "for gymnasium and mo-gymnasium")
    e.add_argument("--params", metavar="JSON", help="the kind's params as a JSON object "
                   "(grid: '{\"size\": 8}')")
    e.add_argument("--kwargs", metavar="JSON",
                   help="gymnasium.make's keyword arguments as a JSON object "
                        "('{\"is_slippery\": false}')")
    e.add_argument("--horizon", type=int, help="default: the env's registered time limit")
    _server_arg(e)
    _json_arg(e)
    _token_arg(e, write=True)
    e.set_defaults(func=_env_add)

    p = sub.add_parser("train", help="a worker: train one task and stream its edges")
    _server_arg(p)
    p.add_argument("--env", default="grid", choices=kinds,
                   help="the env's kind (its options below)")
    _grid_args(p)
    _query_args(p)
    g = p.add_argument_group("gymnasium, mo-gymnasium (--env gymnasium | mo-gymnasium)")
    g.add_argument("--id", help="a registered env id (deep-sea-treasure-v0); extra 'gym'")
    g.add_argument("--kwargs", metavar="JSON", help="gymnasium.make's keyword arguments")
    p.add_argument("--task", required=True,
                   help="grid: path, gold, hazard, step-cost; query: closeness, coverage; "
                        "gymnasium, mo-gymnasium: one of the env's reward components "
                        "(deep-sea-treasure: treasure, time; a scalar env: reward)")
    p.add_argument("--algorithm", default="q-learning", choices=["q-learning", "sarsa", "dqn"],
                   help="dqn needs the extra 'deep' (stable-baselines3, torch)")
    p.add_argument("--episodes", type=int, default=1000,
                   help="training episodes (default 1000; tabular only)")
    p.add_argument("--alpha", type=float, default=0.1, help="learning rate (default 0.1)")
    p.add_argument("--gamma", type=float, default=0.99, help="discount (default 0.99)")
    p.add_argument("--epsilon-decay", type=float, default=0.99,
                   help="ε is multiplied by this after every episode (the paper's code: 0.99)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
    p.add_argument("--batch-edges", type=int, default=5000,
                   help="send the changed edges once this many have changed (checked after "
                        "each episode; default 5000)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    d = p.add_argument_group("dqn (--algorithm dqn)")
    d.add_argument("--timesteps", type=int, help="environment steps (default 10000)")
    d.add_argument("--learning-rate", type=float, help="Adam's step size (default 1e-3)")
    d.add_argument("--observation", default="onehot", choices=["onehot", "embedding"],
                   help="one-hot states, or a vector per state (query: its TF-IDF embedding)")
    d.add_argument("--dqn-edges", default="available", choices=["available", "visited"],
                   help="export every available (s, a), or only those the replay buffer holds")
    d.add_argument("--curve", metavar="DIR",
                   help="write the learning curve there (CSV and PNG)")
    _json_arg(p)
    _token_arg(p, write=True)
    p.set_defaults(func=_train)

    p = sub.add_parser("record", help="run a policy in a registered env and record one "
                                      "model of its reward components")
    _server_arg(p)
    p.add_argument("--env", required=True,
                   help="a registered env imported by id (kind gymnasium or mo-gymnasium) "
                        "or of a built-in kind (grid, with or without slip; query)")
    p.add_argument("--episodes", type=int,
                   help="episodes to run (default 5000; cover: no cap, it stops by itself)")
    p.add_argument("--max-steps", type=int, help="a cap on env steps in all (default none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the env and the policy")
    p.add_argument("--policy", default="random", choices=["random", "epsilon-greedy", "cover"],
                   help="random: uniform actions; epsilon-greedy: Q-learning on the weighted "
                        "sum of the components, a uniform action with probability --epsilon; "
                        "cover: directed exploration, to every reachable (s, a) in the fewest "
                        "steps (docs/explore.md)")
    p.add_argument("--task", default="explore", help="the model's task name (default explore)")
    g = p.add_argument_group("cover")
    g.add_argument("--min-visits", type=int,
                   help="visits each (s, a) needs (default 1 on a deterministic env, "
                        "app.sdk.cover.STOCHASTIC_MIN_VISITS on a stochastic one)")
    g = p.add_argument_group("epsilon-greedy")
    g.add_argument("--epsilon", type=float, default=0.1,
                   help="probability of a uniform action (default 0.1)")
    g.add_argument("--alpha", type=float, default=0.1, help="learning rate (default 0.1)")
    g.add_argument("--gamma", type=float, default=0.99, help="discount (default 0.99)")
    g.add_argument("--weights", metavar="W1,W2,…",
                   help="the scalarization it learns, one weight a component (default all 1)")
    p.add_argument("--batch-edges", type=int, default=5000,
                   help="send the changed edges once this many have changed (default 5000)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _json_arg(p)
    _token_arg(p, write=True)
    p.set_defaults(func=_record)

    p = sub.add_parser("compose", help="ask a server for a composed policy (a summary, or "
                                       "--json)")
    _server_arg(p)
    p.add_argument("--env", required=True, help="the registered env's name")
    p.add_argument("--term", type=_parse_term, action="append", required=True,
                   metavar="[NAME=]MODEL[/COMPONENT][:WEIGHT]",
                   help="a model id or TASK@ALIAS (path@latest), /COMPONENT for one reward of "
                        "a vector-reward model (explore@latest/time; none where it has only "
                        "one), with an optional weight "
                        "(default 1; none with --reward or a utility) and NAME= the name "
                        "expressions call it (default: its component, else its task)")
    objective = p.add_mutually_exclusive_group()
    objective.add_argument("--reward", metavar="EXPR",
                           help="a per-step reward over the terms' names instead of weights: "
                                "min(cost, risk), a * b, where(a > 0, a, 2 * a)")
    objective.add_argument("--chebyshev", type=_numbers, metavar="W1,W2,…",
                           help="maximise the Chebyshev utility -max_i w_i (z_i - R_i) of the "
                                "returns over the exact Pareto front")
    objective.add_argument("--utility", metavar="EXPR",
                           help="maximise a utility of the terms' returns (by name) over the "
                                "exact Pareto front; needs --monotone")
    p.add_argument("--ref", type=_numbers, metavar="Z1,Z2,…",
                   help="--chebyshev's reference point (default: the front's utopia + 1)")
    p.add_argument("--monotone", action="store_true",
                   help="declare --utility non-decreasing in each return (checked on the "
                        "front)")
    p.add_argument("--solver", default="exact",
                   help="exact (default: optimal over the stored graph), greedy-k, gpi, … "
                        "(docs/reference/solvers.md)")
    _objective_args(p)
    p.add_argument("--seed", type=int,
                   help="a stochastic env: the seed of the rollout shown as the path (default 0)")
    _json_arg(p)
    p.add_argument("--steps", type=int, default=50, metavar="N",
                   help="path steps (and policy rows) the summary lists (default 50; 0: all)")
    p.add_argument("--steps-left", action="store_true",
                   help="a stochastic env: also list the policy's rows for few steps left")
    _token_arg(p, write=False)
    p.set_defaults(func=_compose)

    p = sub.add_parser("front", help="the Pareto front or the convex coverage set of some "
                       "models' returns, as a table (and a picture)")
    _server_arg(p)
    p.add_argument("--env", required=True, help="the registered env's name")
    p.add_argument("--term", type=_parse_model, action="append", required=True,
                   metavar="MODEL[/COMPONENT]",
                   help="an objective: a model id or TASK@ALIAS, /COMPONENT for one reward of a "
                        "vector-reward model (two or more)")
    p.add_argument("--kind", choices=["pareto", "convex"], default="pareto",
                   help="pareto: every Pareto-optimal return vector; convex: the convex "
                        "coverage set, each point with a weight where it is optimal")
    _objective_args(p)
    p.add_argument("--max-points", type=int, help="refuse (422) a larger front")
    p.add_argument("--plot", metavar="PNG", help="draw the front there (the CCS marked)")
    _json_arg(p)
    _token_arg(p, write=False)
    p.set_defaults(func=_front)

    p = sub.add_parser("models", help="list a server's models as a table")
    _server_arg(p)
    p.add_argument("--env", help="only this env's models")
    p.add_argument("--task", help="only this task's models")
    p.add_argument("--status", choices=["training", "ready"], help="only models in this state")
    p.add_argument("--limit", type=int, default=1000, help="at most this many (default 1000)")
    _json_arg(p)
    _token_arg(p, write=False)
    p.set_defaults(func=_models)

    p = sub.add_parser("edges", help="list a model's stored edges as a table")
    p.add_argument("model", type=int, metavar="MODEL", help="the model's id")
    _server_arg(p)
    p.add_argument("--src", type=int, help="only edges from this state")
    p.add_argument("--dst", type=int, help="only edges into this state")
    p.add_argument("--limit", type=int, default=100, help="at most this many (default 100)")
    _json_arg(p)
    _token_arg(p, write=False)
    p.set_defaults(func=_edges)

    p = sub.add_parser("demo", help="the whole loop on a fresh SQLite store")
    p.add_argument("--env", default="grid", choices=["grid", "query"],
                   help="grid: path + gold on Grid World; query: closeness + coverage on "
                        "Query Refinement")
    p.add_argument("--size", type=int, default=8, help="the grid's width W (default 8; grid only)")
    _query_args(p)
    p.add_argument("--episodes", type=int, default=1000,
                   help="training episodes of each worker (default 1000)")
    p.add_argument("--epsilon-decay", type=float, default=None,
                   help="default: 0.99 on the grid (the paper's), 0.998 on query (see the "
                        "demo's note)")
    p.add_argument("--seed", type=int, default=0, help="seed of the workers (default 0)")
    p.add_argument("--out", default="demo-out", help="where the picture goes (default demo-out)")
    p.set_defaults(func=_demo)

    p = sub.add_parser("reproduce", help="the paper's experiments (CSV files and plots)")
    p.add_argument("--out", default="reproduce-out",
                   help="where the CSV files, plots and summary.md go (default reproduce-out)")
    p.add_argument("--quick", action="store_true",
                   help="a small slice (about 30 s of CPU; the tests run it)")
    p.add_argument("--parts", default="grid,query,dqn,stochastic",
                   help="comma-separated: grid (RQ1–RQ4), query (RQ1–RQ3), dqn (Figs. 7, 11; "
                        "needs the extra 'deep', skipped without it), stochastic (regret on "
                        "the true P against episodes recorded: FrozenLake on ice, a slip grid)")
    p.set_defaults(func=_reproduce)

    p = sub.add_parser("bench", help="benchmarks (results as JSON and a table)")
    p.add_argument("which", nargs="?", default="all", choices=BENCHES,
                   help="which benchmark (default all)")
    p.add_argument("--out", default="bench/results",
                   help="where the JSON results go (default bench/results)")
    p.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    p.add_argument("--pql", action="store_true",
                   help="front: also against morl-baselines' Pareto Q-Learning on Deep Sea "
                        "Treasure (the extra 'pql' and morl-baselines installed --no-deps)")
    p.add_argument("--sizes", metavar="N,N,…",
                   help="scale: edges a term (default 10000,100000,1000000,10000000)")
    p.add_argument("--shapes", metavar="dag,cycles", help="scale: which graphs (default both)")
    p.add_argument("--databases", metavar="sqlite,postgresql",
                   help="scale: which databases (default both, PostgreSQL if reachable)")
    p.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
        sys.stdout.flush()  # a reader gone away shows here, not at the interpreter's exit
    except BrokenPipeError:
        # the output's reader went away (qstore models | head): stop quietly, as Unix tools
        # do, with stdout on /dev/null so that nothing tries to write to the pipe again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(141) from None  # 128 + SIGPIPE, what a shell reports for one
    except Exception as exc:
        import httpx  # only here: --help needs no heavy import

        if isinstance(exc, httpx.TransportError) and getattr(args, "server", None):
            # after the client's retries: one line, not a traceback
            raise SystemExit(f"qstore {args.command}: cannot reach the server at "
                             f"{args.server} ({exc})") from exc
        raise


if __name__ == "__main__":
    main()
