"""``query``: the paper's Query Refinement env over a review corpus
(:mod:`app.envs.kinds.query.model`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.core.mdp import EnvModel, FloatArray
from app.envs.codec import DiscreteCodec
from app.envs.kinds.query.cli import OPTIONS
from app.envs.kinds.query.model import GOAL_BONUS, ActionSet, Start, build_query
from app.envs.registry import BuiltEnv, EnvBuildError, EnvKind, TooManyStates, register


@dataclass(frozen=True)
class QueryParams:
    features: tuple[str, ...] | None = None
    corpus: str | None = None
    """A JSON-lines review file; ``None``: the shipped corpus."""
    target: int | str | None = None
    actions: ActionSet = "add-change"
    wrap: bool = True
    goal_threshold: float | None = None
    coverage_threshold: float | None = None
    embeddings: str | None = None
    start: Start = "first"
    goal_bonus: float = GOAL_BONUS
    horizon: int | None = None
    corpus_digest: str | None = None
    """When set (as a built env reports it), the corpus must still be that one."""


class QueryKind(EnvKind[QueryParams]):
    name = "query"
    params_type = QueryParams
    cli = OPTIONS
    local_files = frozenset({"corpus"})
    derived = frozenset({"n_reviews", "target_asin", "target_reviewer", "is_dag",
                         "reachable_states", "n_goals"})

    def build(self, params: QueryParams, max_states: int | None = None) -> BuiltEnv:
        n_states = 1 << len(params.features or (0,) * 7)
        if max_states is not None and n_states > max_states:
            raise TooManyStates(
                f"the query env has {n_states} states, more than this server's limit of "
                f"{max_states} (QSTORE_MAX_ENV_STATES)", limit="max_env_states",
                field="params.features")
        try:
            env = build_query(
                features=params.features, corpus=params.corpus, target=params.target,
                actions=params.actions, wrap=params.wrap, goal_threshold=params.goal_threshold,
                coverage_threshold=params.coverage_threshold, embeddings=params.embeddings,
                start=params.start, goal_bonus=params.goal_bonus, horizon=params.horizon,
            )
        except (OSError, ValueError) as exc:
            raise EnvBuildError(f"bad query env: {exc}", field="params") from exc
        if params.corpus_digest is not None and env.corpus.digest != params.corpus_digest:
            raise EnvBuildError(f"the corpus {env.corpus.source} is not the one this env was "
                                "built on", field="params.corpus")
        return BuiltEnv(env.mdp, DiscreteCodec(env.mdp.n_states))

    def state_features(self, mdp: EnvModel, cache_dir: str | Path | None = None
                       ) -> FloatArray:
        """The embedding of each state's query — the vectors the env chose its reviews with —
        restricted to the dimensions some query uses (every other one is 0 for every state)."""
        from app.envs.kinds.query.corpus import load_corpus
        from app.envs.kinds.query.embeddings import embed, resolve_backend
        from app.envs.kinds.query.model import query_text

        params = mdp.params
        feats = tuple(params["features"])
        docs = load_corpus(params.get("corpus"))
        if params.get("corpus_digest") not in (None, docs.digest):
            raise ValueError(f"env {mdp.name} was built on another corpus than {docs.source}: "
                             "pass its embeddings as features=")
        texts = [*feats, *(query_text(feats, s) for s in range(1, mdp.n_states))]
        emb = embed(docs, texts, resolve_backend(params["embeddings"]), fit_extra=feats,
                    cache_dir=cache_dir)
        vectors = np.vstack([np.zeros((1, emb.texts.shape[1])), emb.texts[len(feats):]])
        used = np.abs(vectors).max(axis=0) > 0
        return np.asarray(vectors[:, used], dtype=np.float64)


register(QueryKind())
