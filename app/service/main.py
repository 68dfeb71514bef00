"""The FastAPI application."""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager

from anyio import to_thread
from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from app.core.graph import warm_up as warm_up_graph
from app.core.graph_stochastic import warm_up as warm_up_stochastic_graph
from app.envs.true_model import warm_up as warm_up_true_model
from app.service import memory, offload
from app.service.api import aliases, compose, docs, envs, fronts, health, models, problems
from app.service.api.guard import DOCS_ASSETS, Guard
from app.service.api.large_reads import LargeReads
from app.service.config import MiB, Settings, get_settings
from app.service.inflight import NOTES_DIR, NoteRequests
from app.service.store.db import make_engine, session_factory
from app.service.store.subgraph import GraphCache
from app.solvers import warm_up
from app.ui import routes as ui

# uvicorn's own logger: its handler prints at the server's --log-level, beside "Started server"
log = logging.getLogger("uvicorn.error")


def _warm_up(done: threading.Event) -> None:
    """Compile the build's and the solvers' kernels, so that a compose does not pay for it.
    On a fresh kernel cache this takes most of a minute: it runs beside the server, and a
    compose that comes first compiles what it needs itself (numba's lock makes the two wait for
    each other, never compile one kernel twice)."""
    began = time.monotonic()
    log.info("qstore: compiling the kernels in the background (up to a minute on a fresh "
             "cache); /ready reports \"warming\" until they are done")
    try:
        warm_up_graph()
        warm_up_stochastic_graph()
        warm_up()
        warm_up_true_model()
    finally:
        done.set()
    log.info("qstore: kernels ready after %.1f s", time.monotonic() - began)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    # a daemon: a server stopped while compiling does not wait for the compiler
    threading.Thread(target=_warm_up, args=(app.state.warm,), name="qstore-warm-up",
                     daemon=True).start()
    # the threads sync routes run in: each one more contender for the GIL the event loop needs
    to_thread.current_default_thread_limiter().total_tokens = app.state.settings.worker_threads
    sys.setswitchinterval(app.state.settings.switch_interval)
    yield
    offload.shutdown()
    app.state.probe.close()
    app.state.compose_pool.shutdown(wait=True, cancel_futures=True)
    app.state.env_build_pool.shutdown(wait=True, cancel_futures=True)
    app.state.engine.dispose()


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    # /docs and /redoc load Swagger UI's and ReDoc's scripts from the service, not a CDN
    app = FastAPIOffline(
        static_url=DOCS_ASSETS,
        lifespan=lifespan,
        title="qstore",
        version="0.1.0",
        summary="Store trained RL models as a graph; compose new tasks without training.",
    )
    app.state.settings = settings
    app.state.warm = threading.Event()
    # before the compose threads start: each keeps the malloc arena it first allocates from
    memory.keep_freed_memory(settings.malloc_keep_mb * MiB)
    app.state.engine = make_engine(settings.database_url, settings.db_pool_size,
                                   settings.db_max_overflow, settings.db_pool_timeout)
    app.state.sessions = session_factory(app.state.engine)
    app.state.probe = health.Probe(settings)
    app.state.large_reads = LargeReads(settings)
    app.state.cache = GraphCache(settings.cache_max_edges)
    app.state.compose_pool = memory.GiveBackWhenIdle(settings.compose_workers,
                                                     settings.malloc_idle_s,
                                                     thread_name_prefix="qstore-compose")
    # imports that enumerate an env for a minute run here, one at a time (app/api/envs.py)
    app.state.env_build_pool = ThreadPoolExecutor(1, thread_name_prefix="qstore-env-build")
    problems.install(app)
    for module in (health, envs, models, aliases, compose, fronts, ui):
        app.include_router(module.router)
    ui.install(app)
    docs.install(app)
    app.add_middleware(Guard, settings=settings)
    notes = os.environ.get(NOTES_DIR)
    if notes:  # a worker of `qstore serve --workers N`
        app.add_middleware(NoteRequests, directory=notes)
    return app
