"""Dependencies shared by the routes."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.store.db import IMMEDIATE
from app.store.subgraph import GraphCache


def get_engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def get_sessions(request: Request) -> sessionmaker[Session]:
    factory: sessionmaker[Session] = request.app.state.sessions
    return factory


def get_session(request: Request) -> Iterator[Session]:
    with get_sessions(request)() as session:
        yield session


def get_write_session(request: Request) -> Iterator[Session]:
    """A session whose transaction takes the write lock first (SQLite: BEGIN IMMEDIATE)."""
    with get_sessions(request)() as session:
        session.connection(execution_options={IMMEDIATE: True})
        yield session


def get_cache(request: Request) -> GraphCache:
    cache: GraphCache = request.app.state.cache
    return cache


def get_app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


SessionDep = Annotated[Session, Depends(get_session)]
WriteSessionDep = Annotated[Session, Depends(get_write_session)]
EngineDep = Annotated[Engine, Depends(get_engine)]
CacheDep = Annotated[GraphCache, Depends(get_cache)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
