"""Settings, read from the environment with the prefix ``QSTORE_``.

Every cap a request can run into is one of these settings; the problem it gets back names the
setting in its ``limit`` member.
"""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

MiB = 2**20


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="QSTORE_", extra="ignore")

    database_url: str = "sqlite:///./qstore.db"
    """SQLAlchemy URL of the store: SQLite (embedded default) or ``postgresql+psycopg://``."""
    ingest_batch_lines: int = Field(default=20_000, ge=1)
    """NDJSON lines parsed and written per batch while a request streams in."""
    cache_max_edges: int = Field(default=20_000_000, ge=0)
    """The compose cache evicts least-recently-used graphs past this many edges in all."""
    max_horizon: int = Field(default=10_000, ge=1)
    """The longest path a compose may ask for (its cost on a graph with cycles is H·|E|)."""
    compose_workers: int = Field(default=2, ge=1)
    """Threads that run composes (their kernels release the GIL): two heavy composes use two
    cores, and the event loop and the other routes keep answering meanwhile. More composes
    than this wait their turn."""
    malloc_keep_mb: int = Field(default=2048, ge=0)
    """MiB of freed memory at the top of the heap the process keeps mapped for the next
    compose instead of giving it back to the kernel (glibc: one malloc arena for every thread,
    every block from its heap; 2048 and more: all of it; :mod:`app.service.memory`); ``0`` leaves
    glibc's defaults."""
    malloc_idle_s: float = Field(default=10.0, ge=0)
    """Seconds without a compose after which the process gives its free memory back to the
    kernel (``0``: never); composes closer together reuse it."""
    ingest_idle_timeout: float = Field(default=60.0, gt=0)
    """Seconds any request body may pause between two pieces before it is refused (408)."""
    body_timeout: float = Field(default=600.0, gt=0)
    """Seconds any request body has to arrive whole, from the request's start (408)."""
    max_spool_memory: int = Field(default=8 * MiB, ge=0)
    """Bytes of an ingest body held in memory while it arrives; the rest is spooled to a
    temporary file (``TMPDIR``), up to ``max_body_bytes``."""
    db_pool_size: int = Field(default=8, ge=1)
    """Database connections kept open per process."""
    db_max_overflow: int = Field(default=16, ge=0)
    """Connections opened past ``db_pool_size`` under load, closed when returned."""
    db_pool_timeout: float = Field(default=10.0, gt=0)
    """Seconds a request waits for a free connection before it is answered 503 with
    ``Retry-After``."""
    worker_threads: int = Field(default=40, ge=1)
    """Threads that run the sync routes (database reads and writes) at once; more requests
    wait their turn. Each one busy is one more contender for the GIL the event loop (and so
    ``/health``) needs: fewer answer the probes sooner under a load of large reads."""
    large_reads: int = Field(default=1, ge=1)
    """Large reads (``GET /models/{id}/edges``, ``GET /models``, ``GET /envs/{name}``) built
    at once, each in a worker thread; more wait their turn on the event loop, holding no
    thread, for up to ``db_pool_timeout`` seconds, then get a 503 with ``Retry-After``. Each
    one building holds the GIL that the event loop (and so ``/health``) needs."""
    switch_interval: float = Field(default=0.005, gt=0)
    """Seconds a thread holding the GIL runs before it must offer it to another that waits
    (:func:`sys.setswitchinterval`; Python's default 0.005): shorter, the event loop (and so
    ``/health``) gets it back sooner from threads rendering large pages."""
    ready_timeout: float = Field(default=2.0, gt=0)
    """Seconds ``GET /ready`` waits for the database to answer its query (on a connection of
    its own, outside the pool) before it answers 503."""

    # -- connections ---------------------------------------------------------------------------
    header_timeout: float = Field(default=10.0, gt=0)
    """Seconds a request's head (request line and headers) has to arrive whole, from the
    connection's start or the head's first byte; then the connection is closed (408)."""
    max_header_bytes: int = Field(default=64 * 1024, ge=1024)
    """Bytes of a request's head, counted as they arrive (431)."""
    max_header_line_bytes: int = Field(default=16 * 1024, ge=256)
    """Bytes of one header line (431) or of the request's target, its URL (414)."""
    max_connections: int = Field(default=0, ge=0)
    """Connections a process keeps open; past it, new connections close the longest-open idle
    ones, and while none is idle get 503s (``/health`` and ``/ready`` stay answered).
    ``0``: the process's soft limit on open files (``ulimit -n``) less 256."""
    write_timeout: float = Field(default=30.0, gt=0)
    """Seconds a client may read nothing of a response the server is sending before the
    connection is dropped and the response's memory freed."""

    # -- security ------------------------------------------------------------------------------
    api_token: SecretStr | None = None
    """When set, every write (POST, PUT, DELETE; not ``POST /compose`` or ``POST /front``,
    which change nothing) needs ``Authorization: Bearer <token>``."""
    read_token: SecretStr | None = None
    """When set, reads (GET, ``POST /compose``, ``POST /front``) need it or the API token, and
    so do writes while ``api_token`` is unset; ``/health``, ``/ready`` and the API docs stay
    open."""

    # -- limits --------------------------------------------------------------------------------
    max_body_bytes: int = Field(default=1024 * MiB, ge=0)
    """Bytes of one streamed ingest body (``POST /models/{id}/edges``), counted as they
    arrive (413)."""
    max_edges_per_request: int = Field(default=10_000_000, ge=1)
    """Edge lines of one ingest request, and edges of one Q-table upload (413)."""
    max_qtable_bytes: int = Field(default=256 * MiB, ge=0)
    """Bytes of one ``PUT /models/{id}/qtable`` body, which is held whole (413)."""
    max_qtable_entries: int = Field(default=10_000_000, ge=1)
    """Entries (``n_states × n_actions``) of a dense Q-table upload: past it the upload is
    refused (413) before anything is parsed or decompressed."""
    max_json_bytes: int = Field(default=16 * MiB, ge=0)
    """Bytes of any other request body (JSON, read whole) (413)."""
    max_terms: int = Field(default=64, ge=1)
    """Terms of one compose (422)."""
    max_k: int = Field(default=1024, ge=1)
    """The largest ``k`` of a greedy-k compose (422)."""
    max_candidates: int = Field(default=10_000_000, ge=1)
    """The largest enumeration budget (``max_candidates``) a compose may ask for (422)."""
    max_weights: int = Field(default=10_000, ge=1)
    """Weight vectors of one batch compose (``weights``, 422)."""
    max_response_bytes: int = Field(default=64 * MiB, ge=1)
    """Bytes of one compose or front answer: a batch is refused (422) once what its paths and
    policies must take at the least passes it, checked between chunks of its solves and
    before any JSON is made, and once what is made passes it (:mod:`app.service.response_size`)."""
    max_front_points: int = Field(default=10_000, ge=1)
    """Points of one front, and the largest ``max_points`` a front may ask for (422)."""
    max_front_work: int = Field(default=300_000_000, ge=1)
    """Units of work one front may do before it is refused (422), counted as it runs, so that
    a refusal comes within about two seconds on a quiet 2-core machine (six under load), and
    the largest front ``max_front_points`` allows, 10⁴ points over a star of as many goals
    (10⁸ dominance checks), answers: the Pareto front's states
    visited, edges scanned, candidate vectors and dominance checks (and a 64th of it in stored
    vectors, its memory); the convex coverage set's edge relaxations of its exact solves
    (each ``horizon × edges`` on a graph with cycles) and its corner weights, checked before
    each round of solves."""
    max_oracle_calls: int = Field(default=100_000, ge=1)
    """Exact solves OLS may make for one convex coverage set (422 ``max_oracle_calls``)."""
    max_solve_work: int = Field(default=1_000_000_000, ge=1)
    """The most work a compose's solver may be estimated to do before it starts (horizon ×
    edges for backward induction, the candidates budget for enumeration, episodes × steps
    for scratch): past it, a 422 naming the estimate instead of a long stall."""
    solver_timeout: float = Field(default=60.0, gt=0)
    """Seconds a solver may run before it is stopped with a 422 (checked inside the
    enumeration of ex-nonzero-discount, the training of scratch and the Pareto front's
    kernel, between OLS's rounds, and between phases)."""
    max_page_size: int = Field(default=10_000, ge=1)
    """The largest ``limit`` of a paginated listing (422)."""
    max_subgraph_edges: int = Field(default=100_000, ge=1)
    """Edges (labels) ``GET /envs/{name}/subgraph`` may return before refusing (422)."""
    max_subgraph_depth: int = Field(default=1_000, ge=1)
    """The largest ``depth`` of ``GET /envs/{name}/subgraph`` (422): its walk costs a query
    per step, whatever the step finds."""
    max_env_states: int = Field(default=1_000_000, ge=1)
    """States (state ids) of an env the server builds from its kind (``POST /envs`` without
    ``n_states``): an enumeration stops past it (422)."""


@lru_cache
def get_settings() -> Settings:
    return Settings()
