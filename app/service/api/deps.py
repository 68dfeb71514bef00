"""Dependencies shared by the routes."""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.service.config import Settings
from app.service.store.db import IMMEDIATE
from app.service.store.subgraph import GraphCache

# The accessors are async because they do no I/O: FastAPI runs a sync dependency in a worker
# thread, and the hop costs more than the lookup on the compose path.


async def get_engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def _sessions(request: Request) -> sessionmaker[Session]:
    factory: sessionmaker[Session] = request.app.state.sessions
    return factory


def get_session(request: Request) -> Iterator[Session]:
    with _sessions(request)() as session:
        yield session


def get_write_session(request: Request) -> Iterator[Session]:
    """A session whose transaction takes the write lock first (SQLite: BEGIN IMMEDIATE)."""
    with _sessions(request)() as session:
        session.connection(execution_options={IMMEDIATE: True})
        yield session


async def get_session_factory(request: Request) -> sessionmaker[Session]:
    return _sessions(request)


async def get_compose_pool(request: Request) -> ThreadPoolExecutor:
    pool: ThreadPoolExecutor = request.app.state.compose_pool
    return pool


async def get_cache(request: Request) -> GraphCache:
    cache: GraphCache = request.app.state.cache
    return cache


async def get_app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


SessionDep = Annotated[Session, Depends(get_session)]
WriteSessionDep = Annotated[Session, Depends(get_write_session)]
EngineDep = Annotated[Engine, Depends(get_engine)]
CacheDep = Annotated[GraphCache, Depends(get_cache)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(get_session_factory)]
ComposePoolDep = Annotated[ThreadPoolExecutor, Depends(get_compose_pool)]
