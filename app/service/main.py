"""The FastAPI application."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline
from starlette.concurrency import run_in_threadpool

from app.core.graph import warm_up as warm_up_graph
from app.core.graph_stochastic import warm_up as warm_up_stochastic_graph
from app.service import memory, offload
from app.service.api import aliases, compose, docs, envs, fronts, health, models, problems
from app.service.api.guard import DOCS_ASSETS, Guard
from app.service.config import MiB, Settings, get_settings
from app.service.store.db import make_engine, session_factory
from app.service.store.subgraph import GraphCache
from app.solvers import warm_up


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    # the first compose should not pay for compiling the build's and the solvers' kernels
    await run_in_threadpool(warm_up_graph)
    await run_in_threadpool(warm_up_stochastic_graph)
    await run_in_threadpool(warm_up)
    yield
    offload.shutdown()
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
    app.state.cache = GraphCache(settings.cache_max_edges)
    app.state.compose_pool = memory.GiveBackWhenIdle(settings.compose_workers,
                                                     settings.malloc_idle_s,
                                                     thread_name_prefix="qstore-compose")
    problems.install(app)
    for module in (health, envs, models, aliases, compose, fronts):
        app.include_router(module.router)
    docs.install(app)
    app.add_middleware(Guard, settings=settings)
    return app
