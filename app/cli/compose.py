"""``qstore compose`` (a composed policy, as a summary) and ``qstore front`` (the Pareto front
or the convex coverage set of some models' returns): one request's terms and objective each,
from the same options."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from app.cli.common import api_call, json_arg, print_json, print_table, server_arg, token_arg

if TYPE_CHECKING:
    from app.sdk.client import Client

Term = dict[str, float | int | str]


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("compose", help="ask a server for a composed policy (a summary, or "
                                       "--json)")
    _terms_args(p, _parse_term, "[NAME=]MODEL[/COMPONENT][:WEIGHT]",
                "a model id or TASK@ALIAS (path@latest), /COMPONENT for one reward of a "
                "vector-reward model (explore@latest/time; none where it has only one), with "
                "an optional weight (default 1; none with --reward or a utility) and NAME= the "
                "name expressions call it (default: its component, else its task)")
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
    json_arg(p)
    p.add_argument("--steps", type=int, default=50, metavar="N",
                   help="path steps (and policy rows) the summary lists (default 50; 0: all)")
    p.add_argument("--steps-left", action="store_true",
                   help="a stochastic env: also list the policy's rows for few steps left")
    token_arg(p, write=False)
    p.set_defaults(func=_compose)

    p = sub.add_parser("front", help="the Pareto front or the convex coverage set of some "
                       "models' returns, as a table (and a picture)")
    _terms_args(p, _parse_model, "MODEL[/COMPONENT]",
                "an objective: a model id or TASK@ALIAS, /COMPONENT for one reward of a "
                "vector-reward model (two or more)")
    p.add_argument("--kind", choices=["pareto", "convex"], default="pareto",
                   help="pareto: every Pareto-optimal return vector; convex: the convex "
                        "coverage set, each point with a weight where it is optimal")
    _objective_args(p)
    p.add_argument("--max-points", type=int, help="refuse (422) a larger front")
    p.add_argument("--plot", metavar="PNG", help="draw the front there (the CCS marked)")
    json_arg(p)
    token_arg(p, write=False)
    p.set_defaults(func=_front)


def _terms_args(p: argparse.ArgumentParser, parse: Callable[[str], Term], metavar: str,
                term_help: str) -> None:
    """The server, the env and its terms: what a compose and a front begin with."""
    server_arg(p)
    p.add_argument("--env", required=True, help="the registered env's name")
    p.add_argument("--term", type=parse, action="append", required=True, metavar=metavar,
                   help=term_help)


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


def _body(args: argparse.Namespace, *optional: str, **fields: object) -> dict[str, object]:
    """A request of the env, its terms and the discount, with ``fields`` and each option of
    ``optional`` given."""
    body: dict[str, object] = {"env": args.env, "terms": args.term, "gamma": args.gamma,
                               **fields}
    body.update({name: getattr(args, name) for name in optional
                 if getattr(args, name) is not None})
    return body


def _model_term(text: str) -> Term:
    """``MODEL_ID`` or ``TASK@ALIAS``, with ``/COMPONENT`` for one reward of a vector-reward
    model (``explore@latest/time``) and ``NAME=`` before it; raises ``ValueError``."""
    name, equals, rest = text.partition("=")
    model, slash, component = (rest if equals else text).partition("/")
    if (slash and not component) or (equals and not name):
        raise ValueError(text)
    term: Term = {"model": model if "@" in model else int(model)}
    if component:
        term["component"] = component
    if equals:
        term["name"] = name
    return term


def _parse_term(text: str) -> Term:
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


def _parse_model(text: str) -> Term:
    """``--term`` of a front: ``MODEL_ID[/COMPONENT]`` or ``TASK@ALIAS[/COMPONENT]``, no weight
    (terms are objectives)."""
    try:
        return _model_term(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected MODEL_ID[/COMPONENT] or TASK@ALIAS[/COMPONENT], got {text!r}") from None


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

    body = _body(args, "start", "horizon", "dynamics", "seed", solver=args.solver,
                 **_nonlinear(args))

    def ask(client: Client) -> tuple[dict[str, Any], dict[str, Any] | None]:
        result = client.compose(body)
        return result, None if args.json else client.get_env(args.env)

    result, env = api_call(args, ask)
    if args.json:
        print_json(result)
    else:
        print(compose_summary(result, env, max_steps=args.steps, steps_left=args.steps_left,
                              dynamics=args.dynamics or "recorded"))


def _front(args: argparse.Namespace) -> None:
    from pathlib import Path

    import numpy as np

    from app.plots.render_front import front_png

    body = _body(args, "start", "horizon", "max_points", "dynamics", kind=args.kind)
    result = api_call(args, lambda client: client.front(body))
    if args.json:
        print_json(result)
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
