"""Query Refinement (paper Example 1, §5.1.1), offline: keyword queries over a review corpus.

**States.** A state is a subset of the feature keywords X (by default the paper's seven:
Camera, Wide Lens, Shutter, Digital, ISO, Lightweight, Affordable; up to
:data:`MAX_FEATURES`), numbered by its bitmask: bit i set means keyword ``X[i]`` is in the
query, so there are 2^|X| states (128 by default, 2048 with 11 keywords). A state's query is
its keywords joined by spaces in list order ("Camera Wide Lens ISO"); its *chosen review* is
the review whose embedding is most similar (cosine) to the query's, ties to the first in the
corpus. The empty state (0) has no review, and neither has a query that shares no word with
any review (a zero TF-IDF vector): their similarity to anything is 0 and they cover nothing.

**Actions** (deterministic, in place of the paper's LLM prompts). The *next keyword* of a query
is the first keyword after its last one (its highest index) in list order that it lacks,
wrapping around to the start of the list (with ``wrap=False``: only the keyword right after
its last one, with no wrap-around); for the empty query it is ``X[0]``.

- ``add-change`` (default; the paper's two actions):
  ``add word`` appends the next keyword; ``change word`` replaces the query's last keyword by
  the next keyword. Neither exists for the full query, and ``change word`` not for the empty
  one. With wrap-around, ``change word`` can come back to where it started
  ({ISO} → {Lightweight} → {Affordable} → {Camera} → …): the graph has cycles. With
  ``wrap=False`` every action raises the bitmask, so the graph is a DAG (a tree from
  {Camera}: a state's predecessor is unique). From {Camera} either reaches every non-empty
  query.
- ``add-only``: one action per keyword, ``add <kw>`` (unavailable if the query has it). The
  subset lattice: a DAG.
- ``per-keyword``: one action per keyword, ``toggle <kw>``: add it if absent, remove it if
  present; removing a query's only keyword is unavailable (the query never becomes empty).
  Cycles (toggle twice).

An unavailable action is ``-1`` in ``next_state``, never a self-loop, and so is every action of
a goal state (goals are absorbing). ``params["is_dag"]`` says whether the graph reachable from
the start has a cycle, computed from ``next_state``.

**Start**: the query "Camera" (the paper's; generally ``{X[0]}``), or ``start="empty"``.

**Target and goals.** The target review is a fixed review of the target product: by default
the most-reviewed product's (for the shipped corpus, the Falcon Pro 24 camera) medoid review,
the one with the highest total similarity to that product's other reviews; ``target`` may
instead name a product (its asin; its medoid review) or a review (its index in the corpus).
A state is a goal when its chosen review's similarity to the target is ≥ ``goal_threshold``:
by default 0.35 with TF-IDF and 0.65 with MiniLM — on the shipped corpus, just above the most
similar review of any *other* product, so a goal's chosen review is a review of the target
camera.

**Tasks** (rewards of a transition ``s → s'``):

- ``closeness``: ``cos(chosen(s'), target) − cos(chosen(s), target)``, plus
  :data:`GOAL_BONUS` on entering a goal. Signed so that getting closer is positive: the
  paper's formula, ``Cosine(s, s_target) − Cosine(s', s_target)``, has the opposite sign,
  which would reward moving away. It telescopes: any path to a goal earns
  ``cos(goal) − cos(start) + bonus``.
- ``coverage``: the number of features x whose similarity to the chosen review of ``s'`` is
  ≥ ``coverage_threshold`` (paper Example 2). 0.5 with MiniLM, the paper's value; with TF-IDF
  0.5 is never reached on the shipped corpus (a single-word feature's cosine with a review is
  that word's weight among all the review's words: 0.15–0.2 is typical for a review that
  mentions it, and no feature reaches 0.5 with any review), so the TF-IDF default is 0.1:
  the review uses the feature's word(s) with at least a tenth of its weight ("camera" in
  passing in a long review does not count).

**Horizon**: ``2·|X|`` steps. **Name**: ``query-7``; non-default settings add a suffix:
``-add`` / ``-pk`` for the action sets, ``-fwd`` without wrap-around, ``-minilm``, and an
8-hex digest of whatever else differs from the defaults (features, corpus, target,
thresholds, bonus, start, horizon), so that two different envs never share a name.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from app.core.mdp import FloatArray, IntArray, TabularMDP
from app.envs.kinds.query.corpus import Corpus, Review, load_corpus
from app.envs.kinds.query.embeddings import Backend, embed, resolve_backend

DEFAULT_FEATURES: tuple[str, ...] = (
    "Camera", "Wide Lens", "Shutter", "Digital", "ISO", "Lightweight", "Affordable",
)
"""The paper's X (Example 1)."""
EXTRA_FEATURES: tuple[str, ...] = ("Battery", "Zoom", "Autofocus", "Video")
"""Appended, in this order, for larger envs (:func:`features_for`); the shipped corpus mentions
them too."""
MAX_FEATURES = 11
"""2^11 = 2048 states."""
ActionSet = Literal["add-change", "add-only", "per-keyword"]
ACTION_SETS: tuple[ActionSet, ...] = ("add-change", "add-only", "per-keyword")
Start = Literal["first", "empty"]
TASKS = ("closeness", "coverage")
GOAL_BONUS = 10.0
GOAL_THRESHOLD: Mapping[str, float] = {"tfidf": 0.35, "minilm": 0.65}
COVERAGE_THRESHOLD: Mapping[str, float] = {"tfidf": 0.1, "minilm": 0.5}
_ACTION_TAG = {"add-change": "", "add-only": "-add", "per-keyword": "-pk"}


def features_for(n: int) -> tuple[str, ...]:
    """The first ``n`` of the paper's seven keywords followed by :data:`EXTRA_FEATURES`."""
    pool = DEFAULT_FEATURES + EXTRA_FEATURES
    if not 1 <= n <= len(pool):
        raise ValueError(f"the built-in feature list has 1..{len(pool)} keywords, not {n}")
    return pool[:n]


def default_horizon(n_features: int) -> int:
    return 2 * n_features


def keywords_of(features: Sequence[str], state: int) -> tuple[str, ...]:
    return tuple(f for i, f in enumerate(features) if state >> i & 1)


def query_text(features: Sequence[str], state: int) -> str:
    """The query of a state: its keywords joined in list order ("" for the empty state)."""
    return " ".join(keywords_of(features, state))


def next_keyword(state: int, n: int, wrap: bool = True) -> int:
    """The keyword ``add word`` appends and ``change word`` brings in; ``-1`` if none."""
    last = state.bit_length() - 1
    if not wrap:
        return last + 1 if last + 1 < n else -1
    for step in range(1, n + 1):
        j = (last + step) % n
        if not state >> j & 1:
            return j
    return -1


def transitions(n: int, actions: ActionSet, wrap: bool = True) -> tuple[IntArray, tuple[str, ...]]:
    """``next_state[2^n, n_actions]`` of the action set (before goals are made absorbing)."""
    if actions not in ACTION_SETS:
        raise ValueError(f"actions must be one of {', '.join(ACTION_SETS)}, got {actions!r}")
    n_states = 1 << n
    if actions == "add-change":
        nxt = np.full((n_states, 2), -1, dtype=np.int64)
        for s in range(n_states):
            j = next_keyword(s, n, wrap)
            if j < 0:
                continue
            nxt[s, 0] = s | 1 << j
            if s:
                last = s.bit_length() - 1
                nxt[s, 1] = (s & ~(1 << last)) | 1 << j
        return nxt, ("add word", "change word")
    states = np.arange(n_states, dtype=np.int64)[:, None]
    bits = np.int64(1) << np.arange(n, dtype=np.int64)[None, :]
    has = (states & bits) != 0
    if actions == "add-only":
        return np.where(has, -1, states | bits), ()
    toggled = states ^ bits
    return np.where((toggled == 0) & (states != 0), -1, toggled), ()


def reachable_is_dag(next_state: IntArray, start: int) -> tuple[bool, int]:
    """Whether the graph reachable from ``start`` is acyclic, and how many states it has."""
    n_states = next_state.shape[0]
    seen = np.zeros(n_states, dtype=bool)
    seen[start] = True
    frontier = [start]
    while frontier:
        nxt = next_state[frontier].ravel()
        nxt = np.unique(nxt[nxt >= 0])
        nxt = nxt[~seen[nxt]]
        seen[nxt] = True
        frontier = nxt.tolist()
    sub = np.where(seen[:, None], next_state, -1)
    indegree = np.bincount(sub[sub >= 0], minlength=n_states)
    ready = [s for s in np.flatnonzero(seen).tolist() if indegree[s] == 0]
    removed = 0
    while ready:
        s = ready.pop()
        removed += 1
        for d in sub[s][sub[s] >= 0].tolist():
            indegree[d] -= 1
            if indegree[d] == 0:
                ready.append(d)
    n_reachable = int(seen.sum())
    return removed == n_reachable, n_reachable


@dataclass(frozen=True)
class QueryEnv:
    """The env's model and what a person wants to see of its states."""

    mdp: TabularMDP
    corpus: Corpus
    features: tuple[str, ...]
    target: int
    """Index of the target review in the corpus."""
    chosen: IntArray
    """``[n_states]``: each state's chosen review (index into the corpus), ``-1`` for none."""
    similarity: FloatArray
    """``[n_states]``: cosine of each state's chosen review to the target (0 for none)."""
    covered: IntArray
    """``[n_states]``: bitmask of the features each state's chosen review covers."""

    def keywords(self, state: int) -> tuple[str, ...]:
        return keywords_of(self.features, state)

    def query(self, state: int) -> str:
        return query_text(self.features, state)

    def review(self, state: int) -> Review | None:
        i = int(self.chosen[state])
        return self.corpus.reviews[i] if i >= 0 else None

    @property
    def target_review(self) -> Review:
        return self.corpus.reviews[self.target]

    def coverage(self, state: int) -> int:
        return int(self.covered[state]).bit_count()

    def covered_features(self, state: int) -> tuple[str, ...]:
        return keywords_of(self.features, int(self.covered[state]))


@lru_cache(maxsize=1)
def _shipped_digest() -> str:
    return load_corpus().digest


def _medoid(vectors: FloatArray, members: list[int]) -> int:
    sub = vectors[members]
    return members[int(np.argmax((sub @ sub.T).sum(axis=1)))]


def resolve_target(corpus: Corpus, vectors: FloatArray, target: int | str | None) -> int:
    """The target review's index: a review index, an asin's medoid, or the default rule."""
    if isinstance(target, bool):
        raise ValueError("target must be a review index, an asin or None")
    if isinstance(target, int):
        if not 0 <= target < len(corpus):
            raise ValueError(f"target review {target} is out of range 0..{len(corpus) - 1}")
        return target
    asins = [r.asin for r in corpus.reviews]
    if target is None:
        counts: dict[str, int] = {}
        for a in asins:
            counts[a] = counts.get(a, 0) + 1
        asin = max(counts, key=lambda a: counts[a])  # first seen wins a tie
    else:
        asin = target
        if asin not in set(asins):
            raise ValueError(f"no review of a product {asin!r} in {corpus.source}")
    return _medoid(vectors, [i for i, a in enumerate(asins) if a == asin])


def query_name(
    n_features: int,
    actions: ActionSet = "add-change",
    wrap: bool = True,
    embeddings: str = "tfidf",
    others: Mapping[str, Any] | None = None,
) -> str:
    """``query-7``, plus the suffixes the module docstring lists."""
    name = f"query-{n_features}{_ACTION_TAG[actions]}"
    if not wrap and actions == "add-change":
        name += "-fwd"
    if embeddings != "tfidf":
        name += f"-{embeddings}"
    if others:
        blob = json.dumps(dict(others), sort_keys=True, ensure_ascii=False, default=str)
        name += "-" + hashlib.sha256(blob.encode()).hexdigest()[:8]
    return name


def build_query(
    features: Sequence[str] | None = None,
    corpus: Corpus | str | Path | None = None,
    target: int | str | None = None,
    actions: ActionSet = "add-change",
    wrap: bool = True,
    goal_threshold: float | None = None,
    coverage_threshold: float | None = None,
    embeddings: str | None = None,
    start: Start = "first",
    goal_bonus: float = GOAL_BONUS,
    horizon: int | None = None,
    cache_dir: str | Path | None = None,
) -> QueryEnv:
    """Build the env (see the module docstring); its ``mdp`` is the full model.

    ``corpus``: a :class:`Corpus`, a path to a JSON-lines file (gzip or plain), or ``None`` for
    the shipped one. ``embeddings``: ``tfidf`` or ``minilm`` (default ``QSTORE_EMBEDDINGS``,
    else ``tfidf``). Thresholds default per backend (:data:`GOAL_THRESHOLD`,
    :data:`COVERAGE_THRESHOLD`).
    """
    feats = tuple(DEFAULT_FEATURES if features is None else features)
    n = len(feats)
    if not 1 <= n <= MAX_FEATURES:
        raise ValueError(f"a query env has 1..{MAX_FEATURES} features, got {n}")
    if len(set(f.lower() for f in feats)) != n or not all(f.strip() for f in feats):
        raise ValueError("features must be distinct, non-empty keywords")
    if actions not in ACTION_SETS:
        raise ValueError(f"actions must be one of {', '.join(ACTION_SETS)}, got {actions!r}")
    if start not in ("first", "empty"):
        raise ValueError("start must be 'first' (the query of the first keyword) or 'empty'")
    backend: Backend = resolve_backend(embeddings)
    goal_th = GOAL_THRESHOLD[backend] if goal_threshold is None else float(goal_threshold)
    cover_th = (COVERAGE_THRESHOLD[backend] if coverage_threshold is None
                else float(coverage_threshold))
    h = default_horizon(n) if horizon is None else int(horizon)
    if h < 1:
        raise ValueError("horizon must be ≥ 1")
    corpus_path = None
    if isinstance(corpus, Corpus):
        docs = corpus
        if corpus.source != "memory" and not corpus.source.startswith("package:"):
            corpus_path = corpus.source
    else:
        docs = load_corpus(corpus)
        corpus_path = None if corpus is None else str(corpus)

    n_states = 1 << n
    texts = [*feats, *(query_text(feats, s) for s in range(1, n_states))]
    emb = embed(docs, texts, backend, fit_extra=feats, cache_dir=cache_dir)
    reviews = emb.documents
    target_index = resolve_target(docs, reviews, target)

    sims = emb.texts[n:] @ reviews.T  # [states 1.., reviews]
    best = np.argmax(sims, axis=1)
    top = sims[np.arange(len(best)), best]
    chosen = np.full(n_states, -1, dtype=np.int64)
    chosen[1:] = np.where(top > 0.0, best, -1)
    has_review = chosen >= 0
    pick = np.where(has_review, chosen, 0)

    to_target = reviews @ reviews[target_index]
    similarity = np.where(has_review, to_target[pick], 0.0)
    present = (reviews @ emb.texts[:n].T) >= cover_th  # [reviews, features]
    review_mask = present.astype(np.int64) @ (np.int64(1) << np.arange(n, dtype=np.int64))
    covered = np.where(has_review, review_mask[pick], 0)
    count = np.array([int(m).bit_count() for m in covered.tolist()], dtype=np.float64)

    goal = has_review & (similarity >= goal_th)
    start_state = 1 if start == "first" else 0
    if not goal.any():
        raise ValueError(
            f"no query's chosen review has similarity ≥ {goal_th} to the target review "
            f"{target_index}: the env has no goal; lower goal_threshold or pick another target"
        )
    if goal[start_state]:
        raise ValueError(
            f"the start query {query_text(feats, start_state)!r} is already a goal "
            f"(similarity {similarity[start_state]:.3f} ≥ {goal_th}); raise goal_threshold"
        )

    next_state, names = transitions(n, actions, wrap)
    if not names:
        verb = "add" if actions == "add-only" else "toggle"
        names = tuple(f"{verb} {f}" for f in feats)
    next_state[goal] = -1
    valid = next_state >= 0
    s2 = np.where(valid, next_state, 0)
    rewards: dict[str, FloatArray] = {
        "closeness": np.where(
            valid, similarity[s2] - similarity[:, None] + goal_bonus * goal[s2], 0.0
        ),
        "coverage": np.where(valid, count[s2], 0.0),
    }
    is_dag, n_reachable = reachable_is_dag(next_state, start_state)
    goals = np.flatnonzero(goal).astype(np.int64)

    others: dict[str, Any] = {}
    if feats != features_for(n):
        others["features"] = list(feats)
    if docs.digest != _shipped_digest():
        others["corpus"] = docs.digest
    if target_index != resolve_target(docs, reviews, None):
        others["target"] = target_index
    if goal_th != GOAL_THRESHOLD[backend]:
        others["goal_threshold"] = goal_th
    if cover_th != COVERAGE_THRESHOLD[backend]:
        others["coverage_threshold"] = cover_th
    if goal_bonus != GOAL_BONUS:
        others["goal_bonus"] = goal_bonus
    if start != "first":
        others["start"] = start
    if h != default_horizon(n):
        others["horizon"] = h
    target_review = docs.reviews[target_index]
    params: dict[str, Any] = {
        "features": list(feats),
        "corpus": corpus_path,
        "corpus_digest": docs.digest,
        "n_reviews": len(docs),
        "target": target_index,
        "target_asin": target_review.asin,
        "target_reviewer": target_review.reviewer_id,
        "actions": actions,
        "wrap": wrap,
        "start": start,
        "embeddings": backend,
        "goal_threshold": goal_th,
        "coverage_threshold": cover_th,
        "goal_bonus": goal_bonus,
        "horizon": h,
        "is_dag": is_dag,
        "reachable_states": n_reachable,
        "n_goals": len(goals),
    }
    mdp = TabularMDP(
        name=query_name(n, actions, wrap, backend, others),
        kind="query",
        next_state=next_state,
        rewards=rewards,
        start=start_state,
        goals=goals,
        horizon=h,
        action_names=names,
        params=params,
    )
    return QueryEnv(mdp, docs, feats, target_index, chosen, similarity, covered)


def query_from_params(params: Mapping[str, Any], cache_dir: str | Path | None = None) -> QueryEnv:
    """Rebuild an env from its ``params`` (as stored with it); the corpus must be unchanged."""
    env = build_query(
        features=params["features"],
        corpus=params.get("corpus"),
        target=int(params["target"]),
        actions=cast(ActionSet, params["actions"]),
        wrap=bool(params.get("wrap", True)),
        goal_threshold=float(params["goal_threshold"]),
        coverage_threshold=float(params["coverage_threshold"]),
        embeddings=str(params["embeddings"]),
        start=cast(Start, params.get("start", "first")),
        goal_bonus=float(params.get("goal_bonus", GOAL_BONUS)),
        horizon=int(params["horizon"]),
        cache_dir=cache_dir,
    )
    digest = params.get("corpus_digest")
    if digest is not None and env.corpus.digest != digest:
        raise ValueError(f"the corpus {env.corpus.source} is not the one this env was built on")
    return env
