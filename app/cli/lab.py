"""``qstore demo``, ``reproduce`` and ``bench``: what drives the product from outside
(:mod:`qstore_lab`, imported only when one of them runs)."""

from __future__ import annotations

import argparse

from app.envs.kinds.query.cli import OPTIONS as QUERY_OPTIONS

BENCHES = ("all", "compose", "graph", "ingest", "latency", "vector", "front", "scale",
           "partitions", "import", "stochastic", "explore")
"""What ``qstore bench`` runs (kept here so ``--help`` needs no heavy import)."""
DEMOS = ("grid", "query")
"""The lab's demos (:func:`qstore_lab.demo.run_named`)."""


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("demo", help="the whole loop on a fresh SQLite store")
    p.add_argument("--env", default="grid", choices=DEMOS,
                   help="grid: path + gold on Grid World; query: closeness + coverage on "
                        "Query Refinement")
    p.add_argument("--size", type=int, default=8, help="the grid's width W (default 8; grid only)")
    QUERY_OPTIONS.add(p.add_argument_group(QUERY_OPTIONS.title))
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


def _demo(args: argparse.Namespace) -> None:
    from qstore_lab.demo import run_named

    try:
        run_named(args.env, size=args.size, query=QUERY_OPTIONS.params(args), out_dir=args.out,
                  episodes=args.episodes, seed=args.seed, epsilon_decay=args.epsilon_decay)
    except ValueError as exc:
        raise SystemExit(f"qstore demo: {exc}") from exc


def _reproduce(args: argparse.Namespace) -> None:
    from qstore_lab.run import run_reproduce

    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    try:
        run_reproduce(args.out, quick=args.quick, parts=parts)
    except ValueError as exc:
        raise SystemExit(f"qstore reproduce: {exc}") from exc


def _bench(args: argparse.Namespace) -> None:
    from qstore_lab.run import run_bench

    run_bench(args.which, out_dir=args.out, quick=args.quick, pql=args.pql,
              scale={"sizes": args.sizes, "shapes": args.shapes, "databases": args.databases})
