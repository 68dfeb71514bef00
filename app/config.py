"""Settings, read from the environment with the prefix ``QSTORE_``."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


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
    ingest_idle_timeout: float = Field(default=60.0, gt=0)
    """Seconds an ingest waits for the next piece of its body before answering 408."""


@lru_cache
def get_settings() -> Settings:
    return Settings()
