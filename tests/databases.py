"""Fresh databases for the tests: SQLite files, and PostgreSQL databases made and dropped here.

The PostgreSQL server is the one ``QSTORE_TEST_POSTGRES_URL`` names (a SQLAlchemy URL of a
role that may create databases, default ``postgresql+psycopg://qstore:qstore@127.0.0.1:5432/
postgres``). Each session makes its own ``qstore_test_<random>`` databases on it and drops
them at the end.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

from sqlalchemy.engine import make_url

from qstore_lab.bench_postgres import drop_database
from tests.helpers import libpq_url

DEFAULT_POSTGRES = "postgresql+psycopg://qstore:qstore@127.0.0.1:5432/postgres"
KINDS = ("sqlite", "postgresql")


def postgres_admin_url() -> str:
    return os.environ.get("QSTORE_TEST_POSTGRES_URL", DEFAULT_POSTGRES)


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def shown(url: str) -> str:
    """A URL fit for a message: host, port and database, no password."""
    return make_url(url).render_as_string(hide_password=True)


@cache
def postgres_problem() -> str | None:
    """Why PostgreSQL cannot be used for the tests, or ``None`` when it can (asked once)."""
    try:
        import psycopg
    except ImportError:  # pragma: no cover - the dev install has it
        return "psycopg is not installed (pip install -e '.[postgres]')"
    url = postgres_admin_url()
    try:
        with psycopg.connect(libpq_url(url), connect_timeout=5, autocommit=True) as pg:
            row = pg.execute(
                "SELECT rolcreatedb OR rolsuper FROM pg_roles WHERE rolname = current_user"
            ).fetchone()
    except psycopg.Error as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return f"PostgreSQL not reachable at {shown(url)} ({first})"
    if not row or not row[0]:
        return f"the role of {shown(url)} may not create databases"
    return None


def skip_reason() -> str:
    return f"{postgres_problem()}: skipped the postgresql half"


def create_postgres_database(prefix: str = "qstore_test") -> str:
    """A new, empty database on the test server; returns its SQLAlchemy URL."""
    import psycopg
    from psycopg import sql

    admin = make_url(postgres_admin_url())
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(libpq_url(str(admin.render_as_string(hide_password=False))),
                         autocommit=True) as pg:
        pg.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
    return admin.set(database=name).render_as_string(hide_password=False)


def drop_postgres_database(url: str) -> None:
    import psycopg

    name = make_url(url).database
    admin = postgres_admin_url()
    with psycopg.connect(libpq_url(admin), autocommit=True) as pg:
        drop_database(pg, name)


STALE_HOURS = 2


def drop_stale_postgres_databases(prefix: str = "qstore_test") -> list[str]:
    """Drop test databases that a killed session left behind: named ``<prefix>_…``, made
    over ``STALE_HOURS`` ago, with no connection. Needs the right to read the data
    directory's file dates (a superuser); otherwise drops nothing."""
    import psycopg

    with psycopg.connect(libpq_url(postgres_admin_url()), autocommit=True) as pg:
        try:
            rows = pg.execute(
                "SELECT d.datname FROM pg_database d WHERE d.datname LIKE %s"
                " AND NOT EXISTS (SELECT 1 FROM pg_stat_activity a WHERE a.datid = d.oid)"
                " AND (pg_stat_file('base/' || d.oid || '/PG_VERSION')).modification"
                "     < now() - make_interval(hours => %s)",
                (f"{prefix}\\_%", STALE_HOURS),
            ).fetchall()
        except psycopg.Error:
            return []
        for (name,) in rows:
            drop_database(pg, name)
    return [name for (name,) in rows]


@dataclass
class Databases:
    """Makes fresh databases of one kind; drops (PostgreSQL) what it made on ``close``."""

    kind: str
    directory: Path
    made: list[str] = field(default_factory=list)

    def new(self, label: str = "qstore") -> str:
        if self.kind == "sqlite":
            url = f"sqlite:///{self.directory / f'{label}-{len(self.made)}.db'}"
        else:
            url = create_postgres_database()
        self.made.append(url)
        return url

    def close(self) -> None:
        if self.kind != "postgresql":
            return
        for url in self.made:
            drop_postgres_database(url)
        self.made.clear()
