"""The FastAPI application."""

from __future__ import annotations

import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from anyio import to_thread
from fastapi import FastAPI
from fastapi_offline import FastAPIOffline
from starlette.concurrency import run_in_threadpool

from app import memory, offload
from app.api import aliases, compose, docs, envs, fronts, health, models, problems
from app.api.guard import DOCS_ASSETS, Guard
from app.config import MiB, Settings, get_settings
from app.graph import warm_up as warm_up_graph
from app.graph_stochastic import warm_up as warm_up_stochastic_graph
from app.inflight import NOTES_DIR, NoteRequests
from app.solvers import warm_up
from app.store.db import make_engine, session_factory
from app.store.subgraph import GraphCache


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    # the first compose should not pay for compiling the build's and the solvers' kernels
    await run_in_threadpool(warm_up_graph)
    await run_in_threadpool(warm_up_stochastic_graph)
    await run_in_threadpool(warm_up)
    # the threads sync routes run in: each one more contender for the GIL the event loop needs
    to_thread.current_default_thread_limiter().total_tokens = app.state.settings.worker_threads
    yield
    offload.shutdown()
    app.state.probe.close()
    app.state.compose_pool.shutdown(wait=True, cancel_futures=True)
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
    # before the compose threads start: each keeps the malloc arena it first allocates from
    memory.keep_freed_memory(settings.malloc_keep_mb * MiB)
    app.state.engine = make_engine(settings.database_url, settings.db_pool_size,
                                   settings.db_max_overflow, settings.db_pool_timeout)
    app.state.sessions = session_factory(app.state.engine)
    app.state.probe = health.Probe(settings)
    app.state.cache = GraphCache(settings.cache_max_edges)
    app.state.compose_pool = memory.GiveBackWhenIdle(settings.compose_workers,
                                                     settings.malloc_idle_s,
                                                     thread_name_prefix="qstore-compose")
    problems.install(app)
    for module in (health, envs, models, aliases, compose, fronts):
        app.include_router(module.router)
    docs.install(app)
    app.add_middleware(Guard, settings=settings)
    notes = os.environ.get(NOTES_DIR)
    if notes:  # a worker of `qstore serve --workers N`
        app.add_middleware(NoteRequests, directory=notes)
    return app
