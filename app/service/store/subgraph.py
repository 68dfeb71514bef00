"""Loading the graph a compose needs, and caching it by the models' revisions.

Every compose loads each model's snapshot (:mod:`app.service.store.snapshots`, the whole
model read at memory speed; rebuilt from the edge table when missing, stale or damaged), from
any start:
:func:`app.core.graph.build_graph` keeps exactly the part the start reaches over the common edges,
in one compiled pass. A recursive query for only what another start reaches (what this
did before) joins the edge table once per step of the walk: 28–56 s on a 2·10⁶-edge grid
(issue 18), outside the solver's work cap and deadline.

A cached graph is keyed by ``(start, (model id, revision), …)``. A sealed model's revision
never changes again and an ingest or seal bumps it, so a key can never name stale edges —
across API processes too; eviction on ingest only frees memory sooner.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
from sqlalchemy.orm import Session

from app.core.graph import ModelEdges
from app.core.graph_stochastic import AnyGraph, build_any_graph
from app.service.store import models as model_repo
from app.service.store import snapshots
from app.service.store.tables import Env

CacheKey = tuple[int, tuple[tuple[int, int, str | None], ...]]
"""``(start, ((model id, revision, component), …))``."""


class GraphCache:
    """A thread-safe LRU of graphs, bounded by their total number of edges."""

    def __init__(self, max_edges: int) -> None:
        self.max_edges = max_edges
        self.envs: dict[str, Env] = {}
        """Envs by name. An env is never changed once registered, so a copy is always
        current: the compose hot path reads only the models' rows."""
        self._graphs: OrderedDict[CacheKey, AnyGraph] = OrderedDict()
        self._edges = 0
        self._lock = threading.Lock()

    def get(self, key: CacheKey) -> AnyGraph | None:
        with self._lock:
            graph = self._graphs.get(key)
            if graph is not None:
                self._graphs.move_to_end(key)
            return graph

    def put(self, key: CacheKey, graph: AnyGraph) -> None:
        """Keep ``graph``, evicting the least recently used past the bound; a graph larger than
        the bound on its own is not kept (it was composed, streamed through)."""
        if graph.n_edges > self.max_edges:
            return
        with self._lock:
            if key in self._graphs:
                return
            self._graphs[key] = graph
            self._edges += graph.n_edges
            while self._edges > self.max_edges and self._graphs:
                _, old = self._graphs.popitem(last=False)
                self._edges -= old.n_edges

    def evict_model(self, model_id: int) -> None:
        with self._lock:
            for key in [k for k in self._graphs if any(t[0] == model_id for t in k[1])]:
                self._edges -= self._graphs.pop(key).n_edges

    def __len__(self) -> int:
        return len(self._graphs)


def cache_key(
    models: Sequence[model_repo.ModelRef], start: int,
    components: Sequence[str | None] | None = None,
) -> CacheKey:
    names = components or [None] * len(models)
    return start, tuple((m.id, m.revision, c) for m, c in zip(models, names, strict=True))


def load_terms(
    session: Session, env: Env, models: Sequence[model_repo.ModelRef], start: int,
    components: Sequence[str | None] | None = None,
) -> list[ModelEdges]:
    """Each term's edges: one term per model, composing ``components[i]`` of a vector-reward
    model; a model that several terms name (two components of one model) is loaded once,
    from its snapshot (whole: the graph's build keeps what ``start`` reaches)."""
    names = components or [None] * len(models)
    loaded: dict[int, ModelEdges] = {}
    terms = []
    for m, name in zip(models, names, strict=True):
        edges = loaded.get(m.id)
        if edges is None:
            edges = loaded[m.id] = snapshots.load(session, m)[0]
        terms.append(edges if name is None else edges.component(name))
    return terms


def load_graph(
    session: Session, env: Env, models: Sequence[model_repo.ModelRef], start: int,
    components: Sequence[str | None] | None = None,
) -> AnyGraph:
    """The common edges of ``models`` reachable from ``start``, built into a graph (a
    stochastic model's into a :class:`~app.core.graph_stochastic.StochasticGraph`)."""
    terms = load_terms(session, env, models, start, components)
    goals = np.asarray(sorted(env.goals), dtype=np.int64)
    return build_any_graph(terms, int(env.n_actions), start, goals)
