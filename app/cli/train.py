"""``qstore train`` (a worker: train one task, stream its edges) and ``qstore record`` (run a
policy in a registered env, record one model of its reward components)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from app.cli.common import api_call, json_arg, print_model, server_arg, token_arg

if TYPE_CHECKING:
    from app.core.mdp import EnvModel
    from app.envs.options import CliOptions
    from app.sdk.client import Client


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    _add_train(sub)
    _add_record(sub)


def kind_options() -> list[CliOptions]:
    """Each env kind's options of ``--env``, once each (kinds may share theirs), in order."""
    from app.envs.registry import get_kind, kind_names

    found = {id(o): o for o in (get_kind(k).cli for k in kind_names()) if o is not None}
    return sorted(found.values(), key=lambda o: o.order)


def _add_train(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from app.envs.registry import kind_names

    options = kind_options()
    p = sub.add_parser("train", help="a worker: train one task and stream its edges")
    server_arg(p)
    p.add_argument("--env", default="grid", choices=kind_names(),
                   help="the env's kind (its options below)")
    for o in options:
        o.add(p.add_argument_group(o.title))
    p.add_argument("--task", required=True, help="; ".join(o.tasks for o in options))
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
    json_arg(p)
    token_arg(p, write=True)
    p.set_defaults(func=_train)


def _add_record(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("record", help="run a policy in a registered env and record one "
                                      "model of its reward components")
    server_arg(p)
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
    json_arg(p)
    token_arg(p, write=True)
    p.set_defaults(func=_record)


def env_params(args: argparse.Namespace) -> dict[str, Any]:
    """The registry params of ``--env`` from its kind's options (none: its defaults)."""
    from app.envs.options import OptionError
    from app.envs.registry import get_kind

    options = get_kind(args.env).cli
    try:
        return {} if options is None else options.params(args)
    except OptionError as exc:
        raise SystemExit(f"qstore: {exc}") from exc


def _env_from(args: argparse.Namespace) -> EnvModel:
    from app.envs import registry

    return registry.build(args.env, env_params(args)).model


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
    print_model(args, model)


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
    print_model(args, model)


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

    model, result = api_call(args, run)
    print_model(args, model, f" from {result.steps} steps of {result.episodes} {args.policy} "
                             "episodes")
    if result.coverage is not None and not args.json:
        c = result.coverage
        print(f"cover: {c.covered} of {c.pairs} pairs of {c.states} states at "
              f"{c.min_visits} visit{'s' if c.min_visits > 1 else ''} in {result.steps} steps, "
              f"{result.episodes} episodes: " + (
                  "every reachable pair" if c.complete else f"stopped ({result.stopped})"))
