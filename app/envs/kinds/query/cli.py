"""``qstore train --env query``'s options (``qstore demo --env query`` takes them too)."""

from __future__ import annotations

import argparse
from typing import Any

from app.envs.options import CliOptions


def _add(g: argparse._ArgumentGroup) -> None:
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


def params(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "features": _features(args.features), "corpus": args.corpus,
        "target": _target(args.target), "actions": args.actions, "wrap": not args.no_wrap,
        "goal_threshold": args.goal_threshold, "coverage_threshold": args.coverage_threshold,
        "embeddings": args.embeddings,
    }


OPTIONS = CliOptions(title="query refinement (--env query)",
                     tasks="query: closeness, coverage", add=_add, params=params, order=1)
